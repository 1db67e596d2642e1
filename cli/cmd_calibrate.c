/* facet calibrate camera|pose|lights|intensity: bench calibration
 * (docs/calibration.md). This file only parses arguments, reads images and
 * frame sets, prints what was found and writes snippets; the work is in
 * calib/. */
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "calib/calib.h"
#include "cli/args.h"
#include "cli/cli_util.h"
#include "cli/commands.h"
#include "common/parse.h"
#include "config/config.h"
#include "io/frameset.h"
#include "io/image.h"
#include "io/merge.h"

#define DEFAULT_CONF "/etc/facet/facet.conf"

/* Options shared by the four commands; each uses what it needs. */
struct cal_opts {
	const char *board, *conf, *snippet, *write_config;
	const char *sphere_image, *sphere2_image, *normalise;
	double square_mm, thickness_mm, radius_mm;
	double centre[3], centre2[3], offset2[3];
	bool has_centre, has_centre2, has_offset2, fit_k3;
	int nargs;
	char **args;
};

static int fail(const char *sub, const char *msg)
{
	(void)sub;  /* the current command, "calibrate SUB", names it */
	return facet_fail(FACET_EXIT_FAILURE, "%s", msg);
}

/* The findings: on stdout, or on stderr with --json (stdout is the JSON). */
static void info(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
static void info(const char *fmt, ...)
{
	va_list ap;

	va_start(ap, fmt);
	vfprintf(facet_json() ? stderr : stdout, fmt, ap);
	va_end(ap);
}

enum {
	K_BOARD = 256, K_SQUARE, K_THICKNESS, K_WRITE, K_RADIUS, K_CENTRE, K_CENTER, K_CENTRE2,
	K_SIMAGE, K_S2IMAGE, K_S2OFFSET, K_NORMALISE, K_FITK3,
};

#define O_BOARD { "board", K_BOARD, "COLSxROWS", "inner corners of the chessboard, e.g. 9x6" }
#define O_SQUARE { "square", K_SQUARE, "MM", "chessboard square size, mm" }
#define O_CONFIG { "config", 'c', "FILE", "bench configuration (default " DEFAULT_CONF ")" }
#define O_OUTPUT { "output", 'o', "SNIPPET", "write the facet.conf lines found to SNIPPET (default: stdout)" }
#define O_WRITE { "write-config", K_WRITE, "FILE", "update those keys in FILE in place (comments kept)" }

static const struct facet_opt camera_opts[] = {
	O_BOARD, O_SQUARE,
	{ "fit-k3", K_FITK3, NULL, "fit the third radial distortion term too" },
	O_OUTPUT, O_WRITE, { 0 },
};
static const struct facet_opt pose_opts[] = {
	O_BOARD, O_SQUARE,
	{ "thickness", K_THICKNESS, "MM", "board thickness above the sample plane, mm (default 0)" },
	O_CONFIG, O_OUTPUT, O_WRITE, { 0 },
};
static const struct facet_opt lights_opts[] = {
	{ "sphere-radius", K_RADIUS, "MM", "radius of the mirror sphere, mm (required)" },
	{ "centre", K_CENTRE, "U,V[,R_PX]", "sphere centre (and radius) in the image, pixels" },
	{ "center", K_CENTER, "U,V[,R_PX]", NULL },
	{ "sphere-image", K_SIMAGE, "FILE", "find the sphere in this image instead of --centre" },
	{ "centre2", K_CENTRE2, "U,V[,R_PX]", "the same for FRAMESET2 (sphere moved)" },
	{ "sphere2-image", K_S2IMAGE, "FILE", "find the moved sphere in this image" },
	{ "sphere2-offset", K_S2OFFSET, "X,Y,Z", "how far the sphere moved for FRAMESET2, mm" },
	O_CONFIG, O_OUTPUT, O_WRITE, { 0 },
};
static const struct facet_opt intensity_opts[] = {
	{ "normalise", K_NORMALISE, "first|mean", "relative to the first light (default) or the mean" },
	O_CONFIG, O_OUTPUT, O_WRITE, { 0 },
};

#define CAL_DETAILS "See docs/calibration.md for the procedure. With --json the snippet is printed\n" \
	"as {\"ok\":true,\"groups\":{\"camera\":{\"fx\":\"...\",...}}} and the findings go to stderr.\n"

static const struct facet_cmd cal_cmds[] = {
	{ "calibrate camera", "--board COLSxROWS --square MM [--fit-k3] [-o SNIPPET] [--write-config FILE]\n"
	  "                          [--json] IMAGES...",
	  "Camera intrinsics (fx, fy, cx, cy, distortion) from images of a chessboard.", camera_opts,
	  CAL_DETAILS, FACET_ARGS_JSON },
	{ "calibrate pose", "--board COLSxROWS --square MM [--thickness MM] [-c FILE] [-o SNIPPET]\n"
	  "                        [--write-config FILE] [--json] IMAGE",
	  "Camera pose (rvec, tvec) from one image of a chessboard lying on the sample plane.", pose_opts,
	  CAL_DETAILS, FACET_ARGS_JSON },
	{ "calibrate lights", "--sphere-radius MM [--centre U,V[,R_PX] | --sphere-image FILE] [-c FILE]\n"
	  "                          [-o SNIPPET] [--write-config FILE] [--json] FRAMESET\n"
	  "                          [FRAMESET2 [--centre2 U,V[,R_PX] | --sphere2-image FILE |\n"
	  "                          --sphere2-offset X,Y,Z]]",
	  "LED positions from the highlights on a mirror sphere (one frame set: directions;\n"
	  "two with the sphere moved: positions).", lights_opts, CAL_DETAILS, FACET_ARGS_JSON },
	{ "calibrate intensity", "[-c FILE] [--normalise first|mean] [-o SNIPPET] [--write-config FILE]\n"
	  "                             [--json] FRAMESET",
	  "Relative LED intensities from a frame set of a flat diffuse (Lambertian) target.",
	  intensity_opts, CAL_DETAILS, FACET_ARGS_JSON },
};

static int usage_calibrate(FILE *f)
{
	fprintf(f, "usage: facet calibrate camera|pose|lights|intensity [OPTIONS] ARGS...\n"
		   "Bench calibration; 'facet calibrate TARGET --help' lists the options of each:\n");
	for (size_t i = 0; i < sizeof(cal_cmds) / sizeof(cal_cmds[0]); i++)
		fprintf(f, "  %-22s %s\n", cal_cmds[i].name + 10, cal_cmds[i].summary);
	return f == stdout ? FACET_EXIT_OK : FACET_EXIT_USAGE;
}

static int parse_num(const char *sub, const char *opt, const char *s, double *out, bool positive)
{
	if (facet_parse_double(s, out) || (positive && !(*out > 0))) {
		(void)sub;
		facet_usage_error("%s '%s': must be a number%s", opt, s, positive ? " > 0" : "");
		return -EINVAL;
	}
	return 0;
}

static int parse_vec(const char *sub, const char *opt, const char *s, double *out, int min, int max)
{
	int n = facet_parse_double_list(s, out, (size_t)max);
	if (n < min) {
		(void)sub;
		facet_usage_error("%s '%s': expected %d%s comma-separated numbers", opt, s, min,
				  max > min ? " or more" : "");
		return -EINVAL;
	}
	return n;
}

struct cal_ctx {
	const char *sub;
	struct cal_opts *o;
};

static int on_opt(void *ctx, const struct facet_opt *opt, const char *arg)
{
	struct cal_ctx *cc = ctx;
	struct cal_opts *o = cc->o;
	const char *sub = cc->sub;
	double tmp[3];
	bool second;

	switch (opt->key) {
	case K_BOARD: o->board = arg; return 0;
	case K_SQUARE: return parse_num(sub, "--square", arg, &o->square_mm, true) ? 2 : 0;
	case K_THICKNESS: return parse_num(sub, "--thickness", arg, &o->thickness_mm, false) ? 2 : 0;
	case K_RADIUS: return parse_num(sub, "--sphere-radius", arg, &o->radius_mm, true) ? 2 : 0;
	case 'c': o->conf = arg; return 0;
	case 'o': o->snippet = arg; return 0;
	case K_WRITE: o->write_config = arg; return 0;
	case K_SIMAGE: o->sphere_image = arg; return 0;
	case K_S2IMAGE: o->sphere2_image = arg; return 0;
	case K_NORMALISE: o->normalise = arg; return 0;
	case K_FITK3: o->fit_k3 = true; return 0;
	case K_CENTRE:
	case K_CENTER:
	case K_CENTRE2:
		second = opt->key == K_CENTRE2;
		if (parse_vec(sub, second ? "--centre2" : "--centre", arg, tmp, 2, 3) < 0)
			return 2;
		memcpy(second ? o->centre2 : o->centre, tmp, sizeof(tmp));
		*(second ? &o->has_centre2 : &o->has_centre) = true;
		return 0;
	case K_S2OFFSET:
		if (parse_vec(sub, "--sphere2-offset", arg, o->offset2, 3, 3) < 0)
			return 2;
		o->has_offset2 = true;
		return 0;
	}
	return facet_args_bad_option(opt);
}

/* Returns FACET_ARGS_CONTINUE or the exit status. */
static int parse_opts(const char *sub, int argc, char **argv, struct cal_opts *o)
{
	struct cal_ctx cc = { sub, o };
	const struct facet_cmd *cmd = NULL;
	int next, rc;

	for (size_t i = 0; i < sizeof(cal_cmds) / sizeof(cal_cmds[0]); i++)
		if (!strcmp(cal_cmds[i].name + 10, sub))
			cmd = &cal_cmds[i];
	rc = facet_args_parse(cmd, argc, argv, on_opt, &cc, &next);
	o->nargs = argc - next;
	o->args = argv + next;
	return rc;
}

/* ---- output: snippet file / stdout, and in-place config update ---- */

struct snippet {
	char group[FACET_ID_MAX + 8];
	struct facet_conf_kv kv[8];
	char val[8][160];
	int n;
};

/* prec >= 0: %.*f with prec decimals; prec < 0: %.*g with -prec digits. */
static void snip_set(struct snippet *s, const char *key, int prec, const double *v, int n)
{
	char *p = s->val[s->n];
	size_t len = 0, cap = sizeof(s->val[0]);
	p[0] = '\0';
	for (int i = 0; i < n && len < cap; i++) {
		const char *sep = i ? ", " : "";
		int k = prec >= 0 ? snprintf(p + len, cap - len, "%s%.*f", sep, prec, v[i])
				  : snprintf(p + len, cap - len, "%s%.*g", sep, -prec, v[i]);
		len += k > 0 ? (size_t)k : 0;
	}
	s->kv[s->n].key = key;
	s->kv[s->n].value = p;
	s->n++;
}

static void snip_remove(struct snippet *s, const char *key)
{
	s->kv[s->n].key = key;
	s->kv[s->n].value = NULL;
	s->n++;
}

static void snip_print(const struct snippet *s, int n, FILE *f)
{
	for (int g = 0; g < n; g++) {
		fprintf(f, "%s[%s]\n", g ? "\n" : "", s[g].group);
		for (int i = 0; i < s[g].n; i++)
			if (s[g].kv[i].value)
				fprintf(f, "%s = %s\n", s[g].kv[i].key, s[g].kv[i].value);
	}
}

/* {"ok":true, "groups":{"camera":{"fx":"812.3", ...}, ...}}: values as
 * written to facet.conf, null for a key the snippet removes. */
static void snip_json(const struct snippet *s, int n)
{
	json_t *groups = json_object(), *o;

	for (int g = 0; g < n; g++) {
		json_t *kv = json_object();
		for (int i = 0; i < s[g].n; i++)
			json_object_set_new(kv, s[g].kv[i].key, s[g].kv[i].value ?
					    json_string(s[g].kv[i].value) : json_null());
		json_object_set_new(groups, s[g].group, kv);
	}
	o = json_pack("{s:b, s:o}", "ok", 1, "groups", groups);
	facet_json_print(o);
	json_decref(o);
}

static int emit(const char *sub, const struct cal_opts *o, const struct snippet *s, int n)
{
	(void)sub;
	if (o->snippet) {
		FILE *f = fopen(o->snippet, "we");
		if (!f)
			return facet_fail(FACET_EXIT_FAILURE, "%s: %s", o->snippet, strerror(errno));
		snip_print(s, n, f);
		if (fclose(f))
			return facet_fail(FACET_EXIT_FAILURE, "%s: %s", o->snippet, strerror(errno));
		info("snippet written to %s\n", o->snippet);
	} else if (!o->write_config && !facet_json()) {
		info("\n");
		snip_print(s, n, stdout);
	}
	if (o->write_config) {
		for (int g = 0; g < n; g++) {
			struct facet_err err = { "" };
			if (facet_conf_update(o->write_config, s[g].group, s[g].kv, s[g].n, &err))
				return fail(sub, err.msg);
		}
		info("updated %s (other lines and comments kept)\n", o->write_config);
	}
	if (facet_json())
		snip_json(s, n);
	return 0;
}

/* ---- images ---- */

/* Reads any single-channel image into floats (DN). */
static int read_float_image(const char *path, float **out, int *w, int *h, struct facet_err *err)
{
	struct facet_image img = { 0 };
	int rc = facet_image_read(path, &img, err);
	if (rc)
		return rc;
	size_t n = (size_t)img.width * (size_t)img.height;
	float *f = malloc(n * sizeof(*f));
	if (!f) {
		facet_image_free(&img);
		return facet_err_set(err, -ENOMEM, "out of memory");
	}
	for (size_t i = 0; i < n; i++)
		f[i] = img.type == FACET_SAMPLE_U8 ? ((const uint8_t *)img.data)[i]
		     : img.type == FACET_SAMPLE_U16 ? ((const uint16_t *)img.data)[i]
		     : ((const float *)img.data)[i];
	*w = img.width;
	*h = img.height;
	*out = f;
	facet_image_free(&img);
	return 0;
}

static int load_conf(const char *sub, const char *path, struct facet_config **cfg)
{
	(void)sub;
	return facet_cli_load_config(path, cfg) ? 1 : 0;
}

#ifdef FACET_HAVE_OPENCV
static int read_gray_view(const char *path, struct facet_calib_view *v, struct facet_err *err)
{
	float *f;
	int rc = read_float_image(path, &f, &v->width, &v->height, err);
	if (rc)
		return rc;
	uint8_t *g = malloc((size_t)v->width * (size_t)v->height);
	if (!g) {
		free(f);
		return facet_err_set(err, -ENOMEM, "out of memory");
	}
	facet_calib_gray8(f, v->width, v->height, g);
	free(f);
	v->name = path;
	v->gray = g;
	return 0;
}

static int check_board(const char *sub, const struct cal_opts *o, struct facet_calib_board *b)
{
	struct facet_err err = { "" };
	if (!o->board || !(o->square_mm > 0))
		return fail(sub, "--board COLSxROWS and --square MM are required") ? -EINVAL : 0;
	if (facet_calib_parse_board(o->board, b, &err))
		return fail(sub, err.msg) ? -EINVAL : 0;
	b->square_mm = o->square_mm;
	return 0;
}

/* ---- camera ---- */

static void print_intrinsics(const struct facet_calib_intrinsics *K)
{
	info("fx %.3f  fy %.3f  cx %.3f  cy %.3f (pixels)\n", K->fx, K->fy, K->cx, K->cy);
	info("distortion k1 %.6f  k2 %.6f  p1 %.6f  p2 %.6f  k3 %.6f\n", K->dist[0], K->dist[1], K->dist[2],
	       K->dist[3], K->dist[4]);
}

static int run_camera(const struct cal_opts *o, const struct facet_calib_board *b)
{
	struct facet_calib_view *v = calloc((size_t)o->nargs, sizeof(*v));
	struct facet_calib_camera_result res = { .fit_k3 = o->fit_k3 };
	struct facet_err err = { "" };
	int rc = 1, nv = 0;
	if (!v)
		return fail("camera", "out of memory");
	for (; nv < o->nargs; nv++)
		if (read_gray_view(o->args[nv], &v[nv], &err)) {
			fail("camera", err.msg);
			goto out;
		}
	if (facet_calib_camera(v, nv, b, &res, &err)) {
		fail("camera", err.msg);
		goto out;
	}
	info("chessboard %dx%d inner corners, %g mm squares: found in %d of %d images\n", b->cols, b->rows,
	       b->square_mm, res.n_used, res.n_views);
	for (int i = 0; i < nv; i++)
		if (!res.found[i])
			info("  rejected %s: no %dx%d chessboard found\n", v[i].name, b->cols, b->rows);
		else
			info("  %s: reprojection RMS %.3f px\n", v[i].name, res.view_rms_px[i]);
	print_intrinsics(&res.K);
	info("reprojection RMS %.3f px over %d views (below 0.5 px is good; above 1 px: blur, a bent board or a wrong --square)\n",
	       res.rms_px, res.n_used);
	struct snippet s = { .group = "camera" };
	double wh[2] = { res.K.width, res.K.height };
	snip_set(&s, "width", 0, wh, 1);
	snip_set(&s, "height", 0, wh + 1, 1);
	snip_set(&s, "fx", 4, &res.K.fx, 1);
	snip_set(&s, "fy", 4, &res.K.fy, 1);
	snip_set(&s, "cx", 4, &res.K.cx, 1);
	snip_set(&s, "cy", 4, &res.K.cy, 1);
	snip_set(&s, "distortion", -8, res.K.dist, 5);
	rc = emit("camera", o, &s, 1);
	facet_calib_camera_result_free(&res);
out:
	for (int i = 0; i < nv; i++)
		free((void *)v[i].gray);
	free(v);
	return rc;
}


static void intrinsics_from(const struct facet_camera_cfg *cc, struct facet_calib_intrinsics *K)
{
	K->width = cc->width;
	K->height = cc->height;
	K->fx = cc->fx;
	K->fy = cc->fy;
	K->cx = cc->cx;
	K->cy = cc->cy;
	memcpy(K->dist, cc->distortion, sizeof(K->dist));
}

static int run_pose(const struct cal_opts *o, const struct facet_calib_board *b)
{
	struct facet_config *cfg = NULL;
	struct facet_calib_view v = { 0 };
	struct facet_calib_pose_result r;
	struct facet_calib_intrinsics K;
	struct facet_err err = { "" };
	int rc = 1;
	if (o->nargs != 1)
		return fail("pose", "expected exactly one IMAGE of the board lying on the sample");
	if (load_conf("pose", o->conf ? o->conf : DEFAULT_CONF, &cfg))
		return 1;
	intrinsics_from(&cfg->camera, &K);
	if (read_gray_view(o->args[0], &v, &err) || facet_calib_pose(&v, b, &K, o->thickness_mm, &r, &err)) {
		fail("pose", err.msg);
		goto out;
	}
	info("board %dx%d found in %s; world origin at its first inner corner, x along the first row, z towards the camera\n",
	       b->cols, b->rows, v.name);
	info("camera centre %.2f, %.2f, %.2f mm; optical axis %.2f deg from straight down; reprojection RMS %.3f px\n",
	       r.centre[0], r.centre[1], r.centre[2], r.tilt_deg, r.rms_px);
	info("uncertainty from the residual (1 sigma): rotation %.3f deg, camera centre %.2f mm\n", r.rot_sigma_deg,
	       r.centre_sigma_mm);
	if (r.rot_sigma_deg > 0.05)
		info("warning: the pose is poorly determined (board small in the image or seen face-on): use a bigger "
		       "board that fills more of the image, or tilt the camera a little\n");
	if (o->thickness_mm > 0)
		info("corrected for a %.3g mm thick board: z = 0 is the sample surface\n", o->thickness_mm);
	if (r.rms_px > 0.5)
		info("warning: reprojection RMS above 0.5 px: check the intrinsics ([camera] fx.. distortion) or the board\n");
	struct snippet s = { .group = "camera" };
	snip_set(&s, "rvec", 8, r.rvec, 3);
	snip_set(&s, "tvec", 5, r.tvec, 3);
	snip_remove(&s, "position");
	snip_remove(&s, "look_at");
	snip_remove(&s, "up");
	rc = emit("pose", o, &s, 1);
out:
	free((void *)v.gray);
	facet_config_free(cfg);
	return rc;
}

#endif

/* ---- frame sets (lights, intensity) ---- */

static int load_signals(const char *sub, const struct cal_opts *o, const char *dir, struct facet_config **cfg,
			struct facet_signals **sig, struct facet_calib_cam *cam)
{
	char path[FACET_PATH_MAX];
	struct facet_frameset *fs = NULL;
	struct facet_err err = { "" };
	if (!*cfg) {
		if (o->conf)
			snprintf(path, sizeof(path), "%s", o->conf);
		else
			snprintf(path, sizeof(path), "%s/%s", dir, FACET_FRAMESET_CONF);
		if (load_conf(sub, path, cfg))
			return -EINVAL;
		if ((*cfg)->n_lights < 1)
			return fail(sub, "the configuration has no [light ...] groups") ? -EINVAL : 0;
		memset(cam, 0, sizeof(*cam));
		if (facet_calib_cam_from_config(&(*cfg)->camera, cam, &err))
			return fail(sub, err.msg) ? -EINVAL : 0;
	}
	int rc = facet_frameset_read(dir, &fs, &err);
	if (!rc)
		rc = facet_merge_frameset(fs, *cfg, sig, NULL, NULL, &err);
	facet_frameset_free(fs);
	if (rc)
		return fail(sub, err.msg) ? rc : rc;
	return 0;
}

/* Mean over lights of the finite signal: the sphere as a disc. */
static float *mean_signal(const struct facet_signals *s)
{
	float *m = calloc(s->npix, sizeof(*m));
	if (!m)
		return NULL;
	for (int j = 0; j < s->n_lights; j++)
		for (size_t i = 0; i < s->npix; i++) {
			float x = s->S[(size_t)j * facet_signals_plane(s) + i];
			if (isfinite(x))
				m[i] += x / (float)s->n_lights;
		}
	return m;
}

static int find_sphere(const char *which, const struct facet_calib_cam *c, const struct facet_signals *s,
		       double radius, const double *centre, bool has_centre, const char *image,
		       struct facet_calib_sphere *sph)
{
	struct facet_err err = { "" };
	double u, v, rpx = NAN;
	float *img = NULL;
	int w = 0, h = 0, rc;
	if (has_centre) {
		if ((rc = facet_calib_sphere_at_pixel(c, centre[0], centre[1], radius, sph, &err)))
			return fail("lights", err.msg) ? rc : rc;
		info("%s: sphere centre given at pixel %.2f, %.2f -> %.3f, %.3f, %.3f mm\n", which, centre[0], centre[1],
		       sph->centre[0], sph->centre[1], sph->centre[2]);
		return 0;
	}
	if (image) {
		if ((rc = read_float_image(image, &img, &w, &h, &err)))
			return fail("lights", err.msg) ? rc : rc;
		if (w != c->K.width || h != c->K.height) {
			free(img);
			fprintf(stderr, "facet calibrate lights: %s: %dx%d pixels, but the camera is %dx%d\n", image, w, h,
				c->K.width, c->K.height);
			return -EINVAL;
		}
	} else if (!(img = mean_signal(s))) {
		return fail("lights", "out of memory") ? -ENOMEM : 0;
	}
	rc = facet_calib_sphere_detect(c, img, radius, sph, &u, &v, &rpx, &err);
	free(img);
	if (rc) {
		fprintf(stderr, "facet calibrate lights: %s: %s\n", which, err.msg);
		return rc;
	}
	info("%s: sphere found at pixel %.2f, %.2f (radius %.1f px) -> centre %.3f, %.3f, %.3f mm%s\n", which, u, v,
	       rpx, sph->centre[0], sph->centre[1], sph->centre[2],
	       image ? "" : " (from the LED frames: give --sphere-image with an evenly lit view for the best centre)");
	return 0;
}

/* Highlight -> reflected ray for every light; ok[j] false where it failed
 * (the reason is printed, naming the light). */
static int sphere_rays(const char *which, const struct facet_config *cfg, const struct facet_calib_cam *c,
		       const struct facet_signals *s, const struct facet_calib_sphere *sph,
		       double (*P)[3], double (*d)[3], bool *ok)
{
	uint8_t *mask = malloc(s->npix);
	int bad = 0;
	if (!mask)
		return -ENOMEM;
	facet_calib_sphere_mask(c, sph, mask);
	for (int j = 0; j < s->n_lights; j++) {
		struct facet_err err = { "" };
		double u, v, pk;
		ok[j] = false;
		if (facet_calib_highlight(s->S + (size_t)j * facet_signals_plane(s), mask, s->width, s->height, &u, &v, &pk, &err)) {
			fprintf(stderr, "facet calibrate lights: %s: light %s: %s\n", which, cfg->lights[j].id, err.msg);
			bad++;
			continue;
		}
		if (facet_calib_reflect(c, sph, u, v, P[j], d[j])) {
			fprintf(stderr, "facet calibrate lights: %s: light %s: highlight at %.2f, %.2f is off the sphere\n",
				which, cfg->lights[j].id, u, v);
			bad++;
			continue;
		}
		ok[j] = true;
	}
	free(mask);
	return bad;
}

static double angle_deg(const double a[3], const double b[3])
{
	double na = sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]), nb = sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2]);
	double c = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) / (na * nb);
	return acos(fmax(-1.0, fmin(1.0, c))) * 180 / 3.14159265358979323846;
}

struct light_rays {
	double (*P)[3], (*d)[3];
	bool *ok;
};

static int alloc_rays(struct light_rays *r, int n)
{
	r->P = calloc((size_t)n, sizeof(*r->P));
	r->d = calloc((size_t)n, sizeof(*r->d));
	r->ok = calloc((size_t)n, sizeof(*r->ok));
	return r->P && r->d && r->ok ? 0 : -ENOMEM;
}

static void free_rays(struct light_rays *r)
{
	free(r->P);
	free(r->d);
	free(r->ok);
}

static void light_snippet(struct snippet *s, const struct facet_light_cfg *lc, const char *key, const double v[3])
{
	memset(s, 0, sizeof(*s));
	snprintf(s->group, sizeof(s->group), "light %s", lc->id);
	snip_set(s, key, strcmp(key, "direction") ? 3 : 6, v, 3);
	snip_remove(s, strcmp(key, "direction") ? "direction" : "position");
}

static int report_lights(const struct cal_opts *o, const struct facet_config *cfg, const struct light_rays *r1,
			 const struct light_rays *r2, bool two)
{
	int n = cfg->n_lights, rc;
	struct snippet *s = calloc((size_t)n, sizeof(*s));
	double worst = 0;
	if (!s)
		return fail("lights", "out of memory");
	for (int j = 0; j < n; j++) {
		const struct facet_light_cfg *lc = &cfg->lights[j];
		if (!two) {
			double cfgdir[3];
			for (int i = 0; i < 3; i++)
				cfgdir[i] = lc->distant ? lc->direction[i] : lc->position[i] - r1->P[j][i];
			info("light %s: direction %.5f, %.5f, %.5f (%.2f deg from the configured one)\n", lc->id,
			       r1->d[j][0], r1->d[j][1], r1->d[j][2], angle_deg(r1->d[j], cfgdir));
			light_snippet(&s[j], lc, "direction", r1->d[j]);
			continue;
		}
		double P[2][3], d[2][3], X[3], miss[2];
		memcpy(P[0], r1->P[j], sizeof(P[0]));
		memcpy(P[1], r2->P[j], sizeof(P[1]));
		memcpy(d[0], r1->d[j], sizeof(d[0]));
		memcpy(d[1], r2->d[j], sizeof(d[1]));
		if (facet_calib_closest_point(2, (const double (*)[3])P, (const double (*)[3])d, X, miss)) {
			free(s);
			fprintf(stderr, "facet calibrate lights: light %s: the two rays are parallel (LED too far away, "
					"or the sphere positions too close): use its direction instead\n", lc->id);
			return 1;
		}
		double dx = X[0] - lc->position[0], dy = X[1] - lc->position[1], dz = X[2] - lc->position[2];
		info("light %s: position %.2f, %.2f, %.2f mm; rays miss each other by %.3f mm%s", lc->id, X[0], X[1], X[2],
		       miss[0] + miss[1], lc->distant ? "\n" : "");
		if (!lc->distant)
			info(" (%.2f mm from the configured position)\n", sqrt(dx * dx + dy * dy + dz * dz));
		worst = fmax(worst, miss[0] + miss[1]);
		light_snippet(&s[j], lc, "position", X);
	}
	if (two)
		info("largest ray miss distance %.3f mm (a few tenths of a mm is good; more: sphere radius, "
		       "sphere centre or camera pose off)\n", worst);
	rc = emit("lights", o, s, n);
	free(s);
	return rc;
}

static int run_lights(const struct cal_opts *o)
{
	struct facet_config *cfg = NULL;
	struct facet_signals *s1 = NULL, *s2 = NULL;
	struct facet_calib_cam cam;
	struct facet_calib_sphere sph1, sph2;
	struct light_rays r1 = { 0 }, r2 = { 0 };
	bool two = o->nargs == 2;
	int rc = 1, bad;
	if (!(o->radius_mm > 0))
		return fail("lights", "--sphere-radius MM is required");
	if (o->nargs < 1 || o->nargs > 2)
		return fail("lights", "expected FRAMESET [FRAMESET2]");
	if (two && !o->has_centre2 && !o->sphere2_image && !o->has_offset2)
		fprintf(stderr, "facet calibrate lights: note: no --centre2/--sphere2-image/--sphere2-offset: "
				"finding the second sphere in its LED frames\n");
	if (load_signals("lights", o, o->args[0], &cfg, &s1, &cam))
		goto out;
	if (find_sphere(o->args[0], &cam, s1, o->radius_mm, o->centre, o->has_centre, o->sphere_image, &sph1))
		goto out;
	if (alloc_rays(&r1, cfg->n_lights) || alloc_rays(&r2, cfg->n_lights)) {
		fail("lights", "out of memory");
		goto out;
	}
	bad = sphere_rays(o->args[0], cfg, &cam, s1, &sph1, r1.P, r1.d, r1.ok);
	if (two) {
		if (load_signals("lights", o, o->args[1], &cfg, &s2, &cam))
			goto out;
		if (s2->width != s1->width || s2->height != s1->height) {
			fail("lights", "the two frame sets have different image sizes");
			goto out;
		}
		if (o->has_offset2 && !o->has_centre2 && !o->sphere2_image) {
			sph2 = sph1;
			for (int i = 0; i < 3; i++)
				sph2.centre[i] += o->offset2[i];
			info("%s: sphere centre %.3f, %.3f, %.3f mm (first position + --sphere2-offset)\n", o->args[1],
			       sph2.centre[0], sph2.centre[1], sph2.centre[2]);
		} else if (find_sphere(o->args[1], &cam, s2, o->radius_mm, o->centre2, o->has_centre2, o->sphere2_image,
				       &sph2)) {
			goto out;
		}
		bad += sphere_rays(o->args[1], cfg, &cam, s2, &sph2, r2.P, r2.d, r2.ok);
	}
	if (bad > 0) {
		facet_fail(FACET_EXIT_FAILURE, "%d highlight%s not usable (see above); nothing written", bad,
			   bad > 1 ? "s" : "");
		goto out;
	}
	rc = report_lights(o, cfg, &r1, &r2, two);
out:
	free_rays(&r1);
	free_rays(&r2);
	facet_signals_free(s1);
	facet_signals_free(s2);
	facet_config_free(cfg);
	return rc;
}

static int run_intensity(const struct cal_opts *o)
{
	struct facet_config *cfg = NULL;
	struct facet_signals *sig = NULL;
	struct facet_calib_cam cam;
	struct facet_calib_intensity *res = NULL;
	struct snippet *sn = NULL;
	uint8_t *mask = NULL;
	struct facet_err err = { "" };
	int rc = 1;
	bool mean = o->normalise && !strcmp(o->normalise, "mean");
	if (o->normalise && !mean && strcmp(o->normalise, "first"))
		return fail("intensity", "--normalise: expected first or mean");
	if (o->nargs != 1)
		return fail("intensity", "expected one FRAMESET of the diffuse target");
	if (load_signals("intensity", o, o->args[0], &cfg, &sig, &cam))
		goto out;
	if (facet_pixel_mask_load(cfg, sig->width, sig->height, &mask, &err)) {
		fail("intensity", err.msg);
		goto out;
	}
	res = calloc((size_t)cfg->n_lights, sizeof(*res));
	sn = calloc((size_t)cfg->n_lights, sizeof(*sn));
	if (!res || !sn) {
		fail("intensity", "out of memory");
		goto out;
	}
	double ref = 0;
	for (int j = 0; j < cfg->n_lights; j++) {
		if (facet_calib_intensity_light(&cam, &cfg->lights[j], sig->S + (size_t)j * facet_signals_plane(sig), mask, &res[j], &err)) {
			fail("intensity", err.msg);
			goto out;
		}
		ref += mean ? res[j].J / cfg->n_lights : (j == 0 ? res[j].J : 0);
	}
	info("relative intensities (normalised to %s), Lambertian target over %ld pixels:\n",
	       mean ? "the mean of all lights" : cfg->lights[0].id, res[0].n_pix);
	for (int j = 0; j < cfg->n_lights; j++) {
		double J = res[j].J / ref, spread = (res[j].p95 - res[j].p05) / res[j].J;
		info("light %s: intensity %.4f  (spread across the target p95-p05 %.2f %%%s)\n", cfg->lights[j].id, J,
		       100 * spread, spread > 0.05 ? ": large - check the light position, target flatness or mask" : "");
		snprintf(sn[j].group, sizeof(sn[j].group), "light %s", cfg->lights[j].id);
		snip_set(&sn[j], "intensity", 5, &J, 1);
	}
	rc = emit("intensity", o, sn, cfg->n_lights);
out:
	free(res);
	free(sn);
	free(mask);
	facet_signals_free(sig);
	facet_config_free(cfg);
	return rc;
}

int facet_cmd_calibrate(int argc, char **argv)
{
	struct cal_opts o = { 0 };
	struct facet_calib_board b;
	const char *sub;
	int rc;

	facet_args_begin("calibrate");
	if (argc < 2)
		return usage_calibrate(stderr);
	sub = argv[1];
	if (!strcmp(sub, "-h") || !strcmp(sub, "--help"))
		return usage_calibrate(stdout);
	if (!strcmp(sub, "--version")) {
		info("facet %s\n", FACET_CLI_VERSION);
		return FACET_EXIT_OK;
	}
	bool board = !strcmp(sub, "camera") || !strcmp(sub, "pose");
	if (!board && strcmp(sub, "lights") && strcmp(sub, "intensity"))
		return facet_usage_error("unknown target '%s' (camera, pose, lights or intensity)", sub);
	if ((rc = parse_opts(sub, argc - 1, argv + 1, &o)) != FACET_ARGS_CONTINUE)
		return rc;
	if (board) {
#ifndef FACET_HAVE_OPENCV
		return fail(sub, "not available in this build (needs the OpenCV calib3d headers at build time)");
#else
		if (check_board(sub, &o, &b))
			return FACET_EXIT_USAGE;
		if (o.nargs < 1)
			return facet_usage_error("no images given");
		return !strcmp(sub, "camera") ? run_camera(&o, &b) : run_pose(&o, &b);
#endif
	}
	(void)b;
	return !strcmp(sub, "lights") ? run_lights(&o) : run_intensity(&o);
}
