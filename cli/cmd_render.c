/* facet render -c FILE -o DIR ...: synthesises the frame set the bench of
 * FILE would record of a sample described by the options (SPEC §7). */
#include <errno.h>
#include <getopt.h>
#include <stdio.h>
#include <string.h>

#include "cli/cli_util.h"
#include "cli/commands.h"
#include "common/parse.h"
#include "config/config.h"
#include "core/render.h"
#include "model/reflectance.h"

#define RENDER_MAX_REGIONS 64
#define DEFAULT_CONFIG "/etc/facet/facet.conf"

static int render_usage(void)
{
	fprintf(stderr,
		"usage: facet render -c FILE -o DIR [--sigma-deg S | --sigma-map TIFF | --sigma-regions A,B,...]\n"
		"                    [--kd X] [--ks Y] [--noise] [--ambient DN] [--seed N] [--sphere R] [--truth]\n"
		"  --sigma-regions: equal-width vertical stripes, degrees; --sigma-map: float32 TIFF, radians\n"
		"  --kd/--ks: DN/s per unit E*cam (default: brightest diffuse pixel at 25%% of full scale)\n"
		"  --sphere R: a sphere of radius R mm resting on the plane at the origin\n");
	return 2;
}

struct render_args {
	const char *config, *out;
	struct facet_render_opts o;
	double regions[RENDER_MAX_REGIONS];
	int n_sigma_choices;
};

static int number_arg(const char *opt, const char *s, double *out)
{
	if (facet_parse_double(s, out) < 0) {
		fprintf(stderr, "facet render: %s: not a finite number: '%s'\n", opt, s);
		return -EINVAL;
	}
	return 0;
}

static int parse_one(struct render_args *a, int c, const char *arg)
{
	long seed;
	int n;

	switch (c) {
	case 'c': a->config = arg; return 0;
	case 'o': a->out = arg; return 0;
	case 's': a->n_sigma_choices++; return number_arg("--sigma-deg", arg, &a->o.sigma_deg);
	case 'm': a->n_sigma_choices++; a->o.sigma_map = arg; return 0;
	case 'r':
		a->n_sigma_choices++;
		n = facet_parse_double_list(arg, a->regions, RENDER_MAX_REGIONS);
		if (n < 1) {
			fprintf(stderr, "facet render: --sigma-regions: expected 1 to %d comma-separated degrees\n",
				RENDER_MAX_REGIONS);
			return -EINVAL;
		}
		a->o.region_sigma_deg = a->regions;
		a->o.n_regions = n;
		return 0;
	case 'd': return number_arg("--kd", arg, &a->o.kd);
	case 'k': return number_arg("--ks", arg, &a->o.ks);
	case 'n': a->o.noise = true; return 0;
	case 'a': return number_arg("--ambient", arg, &a->o.ambient_dn);
	case 'e':
		if (facet_parse_long(arg, &seed) < 0 || seed < 0) {
			fprintf(stderr, "facet render: --seed: expected a non-negative integer: '%s'\n", arg);
			return -EINVAL;
		}
		a->o.seed = (uint64_t)seed;
		return 0;
	case 'S':
		a->o.surface = FACET_SURFACE_SPHERE;
		if (number_arg("--sphere", arg, &a->o.sphere_radius) < 0)
			return -EINVAL;
		a->o.sphere_centre[0] = a->o.sphere_centre[1] = 0.0;
		a->o.sphere_centre[2] = a->o.sphere_radius;
		return 0;
	case 't': a->o.write_truth = true; return 0;
	default:
		fprintf(stderr, "facet render: unknown or incomplete option\n");
		return -EINVAL;
	}
}

static int parse_render_args(int argc, char **argv, struct render_args *a)
{
	static const struct option longopts[] = {
		{ "config", required_argument, NULL, 'c' },
		{ "output", required_argument, NULL, 'o' },
		{ "sigma-deg", required_argument, NULL, 's' },
		{ "sigma-map", required_argument, NULL, 'm' },
		{ "sigma-regions", required_argument, NULL, 'r' },
		{ "kd", required_argument, NULL, 'd' },
		{ "ks", required_argument, NULL, 'k' },
		{ "noise", no_argument, NULL, 'n' },
		{ "ambient", required_argument, NULL, 'a' },
		{ "seed", required_argument, NULL, 'e' },
		{ "sphere", required_argument, NULL, 'S' },
		{ "truth", no_argument, NULL, 't' },
		{ NULL, 0, NULL, 0 },
	};
	int c;

	memset(a, 0, sizeof(*a));
	facet_render_opts_defaults(&a->o);
	a->config = DEFAULT_CONFIG;
	optind = 1;
	opterr = 0;
	while ((c = getopt_long(argc, argv, "c:o:", longopts, NULL)) != -1) {
		if (c == '?' || c == ':') {
			fprintf(stderr, "facet render: unknown option or missing value: '%s'\n",
				argv[optind - 1]);
			return render_usage();
		}
		if (parse_one(a, c, optarg) < 0)
			return render_usage();
	}
	if (optind < argc) {
		fprintf(stderr, "facet render: unexpected argument '%s'\n", argv[optind]);
		return render_usage();
	}
	if (!a->out) {
		fprintf(stderr, "facet render: -o DIR is required\n");
		return render_usage();
	}
	if (a->n_sigma_choices > 1) {
		fprintf(stderr, "facet render: give only one of --sigma-deg, --sigma-map, --sigma-regions\n");
		return render_usage();
	}
	return 0;
}

static long frame_count(const struct facet_config *cfg)
{
	long per_light = (long)cfg->camera.n_exposures * cfg->camera.frames_per_exposure;
	return per_light * (cfg->n_lights + (cfg->acquisition.dark_frames ? 1 : 0));
}

int facet_cmd_render(int argc, char **argv)
{
	struct render_args a;
	struct facet_config *cfg = NULL;
	struct facet_err err = { "" };
	int rc = parse_render_args(argc, argv, &a);

	if (rc)
		return rc;
	if (facet_cli_load_config("facet render", a.config, &cfg) < 0)
		return 1;
	if (facet_render_auto_k(cfg, &a.o, &a.o.kd, &a.o.ks, &err) < 0 ||
	    facet_render_frameset(cfg, a.out, &a.o, &err) < 0) {
		fprintf(stderr, "facet render: %s\n", err.msg);
		facet_config_free(cfg);
		return 1;
	}
	printf("rendered %ld frames (%dx%d, %d bits) to %s; k_d = %.9g, k_s = %.9g DN/s per unit E*cam\n",
	       frame_count(cfg), cfg->camera.width, cfg->camera.height, cfg->camera.bit_depth, a.out,
	       a.o.kd, a.o.ks);
	facet_config_free(cfg);
	return 0;
}
