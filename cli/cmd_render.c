/* facet render -c FILE -o DIR ...: synthesises the frame set the bench of
 * FILE would record of a sample described by the options (SPEC §7). */
#include <errno.h>
#include <stdio.h>
#include <string.h>

#include "cli/args.h"
#include "cli/cli_util.h"
#include "cli/commands.h"
#include "common/parse.h"
#include "config/config.h"
#include "core/render.h"
#include "model/reflectance.h"

#define RENDER_MAX_REGIONS 64

enum {
	OPT_SIGMA_DEG = 256, OPT_SIGMA_MAP, OPT_REGIONS, OPT_KD, OPT_KS, OPT_NOISE, OPT_AMBIENT,
	OPT_SEED, OPT_SPHERE, OPT_TRUTH,
};

static const struct facet_opt render_opts[] = {
	{ "config", 'c', "FILE", "bench configuration: camera, lights, exposures (default "
	  FACET_DEFAULT_CONFIG ")" },
	{ "output", 'o', "DIR", "frame set directory to create; must not exist (required)" },
	{ "sigma-deg", OPT_SIGMA_DEG, "S", "one roughness sigma_alpha everywhere, degrees (default 5)" },
	{ "sigma-map", OPT_SIGMA_MAP, "TIFF", "sigma_alpha per pixel: float32 TIFF in radians, camera size" },
	{ "sigma-regions", OPT_REGIONS, "A,B,...", "equal-width vertical stripes of sigma_alpha, degrees" },
	{ "kd", OPT_KD, "X", "diffuse k_d, DN/s per unit E*cam (default: the brightest diffuse pixel at 25% of full scale)" },
	{ "ks", OPT_KS, "Y", "specular k_s, DN/s per unit E*cam (default: the same as k_d)" },
	{ "noise", OPT_NOISE, NULL, "shot and read noise from [camera] electrons_per_dn, read_noise_dn" },
	{ "ambient", OPT_AMBIENT, "DN", "constant ambient light added to every frame, DN" },
	{ "seed", OPT_SEED, "N", "noise seed (default 1)" },
	{ "sphere", OPT_SPHERE, "R", "a sphere of radius R mm resting on the plane at the origin" },
	{ "truth", OPT_TRUTH, NULL, "write the true maps beside the frames (truth_*.tiff)" },
	{ 0 },
};

static const struct facet_cmd render_cmd = {
	.name = "render",
	.synopsis = "-c FILE -o DIR [--sigma-deg S | --sigma-map TIFF | --sigma-regions A,B,...]\n"
		    "                    [--kd X] [--ks Y] [--noise] [--ambient DN] [--seed N] [--sphere R]\n"
		    "                    [--truth] [--json]",
	.summary = "Synthesise, from the reflectance model, the frame set the bench of FILE would\n"
		   "record of a flat (or spherical) sample; 'facet fit -i DIR' fits it back.",
	.opts = render_opts,
	.details = "Give at most one of --sigma-deg, --sigma-map, --sigma-regions. Progress (frames\n"
		   "written) goes to stderr.\n",
	.flags = FACET_ARGS_JSON,
};

struct render_args {
	const char *config, *out;
	struct facet_render_opts o;
	double regions[RENDER_MAX_REGIONS];
	int n_sigma_choices;
};

static int on_opt(void *ctx, const struct facet_opt *opt, const char *arg)
{
	struct render_args *a = ctx;
	long seed;
	int n;

	switch (opt->key) {
	case 'c': a->config = arg; return 0;
	case 'o': a->out = arg; return 0;
	case OPT_SIGMA_DEG:
		a->n_sigma_choices++;
		return facet_arg_double(opt, arg, &a->o.sigma_deg);
	case OPT_SIGMA_MAP: a->n_sigma_choices++; a->o.sigma_map = arg; return 0;
	case OPT_REGIONS:
		a->n_sigma_choices++;
		n = facet_parse_double_list(arg, a->regions, RENDER_MAX_REGIONS);
		if (n < 1)
			return facet_usage_error("--sigma-regions: expected 1 to %d comma-separated "
						 "degrees: '%s'", RENDER_MAX_REGIONS, arg);
		a->o.region_sigma_deg = a->regions;
		a->o.n_regions = n;
		return 0;
	case OPT_KD: return facet_arg_double(opt, arg, &a->o.kd);
	case OPT_KS: return facet_arg_double(opt, arg, &a->o.ks);
	case OPT_NOISE: a->o.noise = true; return 0;
	case OPT_AMBIENT: return facet_arg_double(opt, arg, &a->o.ambient_dn);
	case OPT_SEED:
		if (facet_arg_long(opt, arg, 0, __LONG_MAX__, &seed))
			return FACET_EXIT_USAGE;
		a->o.seed = (uint64_t)seed;
		return 0;
	case OPT_SPHERE:
		a->o.surface = FACET_SURFACE_SPHERE;
		if (facet_arg_double_range(opt, arg, 1e-6, 1e6, &a->o.sphere_radius))
			return FACET_EXIT_USAGE;
		a->o.sphere_centre[0] = a->o.sphere_centre[1] = 0.0;
		a->o.sphere_centre[2] = a->o.sphere_radius;
		return 0;
	case OPT_TRUTH: a->o.write_truth = true; return 0;
	}
	return facet_args_bad_option(opt);
}

static long frame_count(const struct facet_config *cfg)
{
	long per_light = (long)cfg->camera.n_exposures * cfg->camera.frames_per_exposure;
	return per_light * (cfg->n_lights + (cfg->acquisition.dark_frames ? 1 : 0));
}

static void on_frame(size_t done, size_t total, void *user)
{
	(void)user;
	facet_progress("render", done, total, -1);
}

static int print_result(const struct render_args *a, const struct facet_config *cfg)
{
	if (facet_json()) {
		json_t *o = json_pack("{s:b, s:s, s:I, s:i, s:i, s:i, s:f, s:f}", "ok", 1, "path", a->out,
				      "frames", (json_int_t)frame_count(cfg), "width", cfg->camera.width,
				      "height", cfg->camera.height, "bit_depth", cfg->camera.bit_depth,
				      "kd", a->o.kd, "ks", a->o.ks);
		facet_json_print(o);
		json_decref(o);
		return FACET_EXIT_OK;
	}
	printf("rendered %ld frames (%dx%d, %d bits) to %s; k_d = %.9g, k_s = %.9g DN/s per unit E*cam\n",
	       frame_count(cfg), cfg->camera.width, cfg->camera.height, cfg->camera.bit_depth, a->out,
	       a->o.kd, a->o.ks);
	return FACET_EXIT_OK;
}

int facet_cmd_render(int argc, char **argv)
{
	struct render_args a;
	struct facet_config *cfg = NULL;
	struct facet_err err = { "" };
	int next, rc;

	memset(&a, 0, sizeof(a));
	facet_render_opts_defaults(&a.o);
	a.config = FACET_DEFAULT_CONFIG;
	rc = facet_args_parse(&render_cmd, argc, argv, on_opt, &a, &next);
	if (rc != FACET_ARGS_CONTINUE)
		return rc;
	if (next < argc)
		return facet_usage_error("unexpected argument '%s'", argv[next]);
	if (!a.out)
		return facet_usage_error("-o DIR is required");
	if (a.n_sigma_choices > 1)
		return facet_usage_error("give only one of --sigma-deg, --sigma-map, --sigma-regions");
	if (facet_cli_load_config(a.config, &cfg) < 0)
		return FACET_EXIT_FAILURE;
	a.o.progress = on_frame;
	facet_progress_start(false);
	if (facet_render_auto_k(cfg, &a.o, &a.o.kd, &a.o.ks, &err) < 0 ||
	    facet_render_frameset(cfg, a.out, &a.o, &err) < 0) {
		facet_progress_end();
		facet_config_free(cfg);
		return facet_fail(FACET_EXIT_FAILURE, "%s", err.msg);
	}
	facet_progress_end();
	rc = print_result(&a, cfg);
	facet_config_free(cfg);
	return rc;
}
