/* facet calibrate camera|pose|lights|intensity: bench calibration
 * (docs/calibration.md). This file only parses arguments, reads images and
 * frame sets, prints what was found and writes snippets; the work is in
 * calib/. */
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "calib/calib.h"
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
	fprintf(stderr, "facet calibrate %s: %s\n", sub, msg);
	return 1;
}

static int usage_calibrate(void)
{
	fprintf(stderr,
		"usage: facet calibrate camera --board COLSxROWS --square MM [--fit-k3] [-o SNIPPET] [--write-config FILE] IMAGES...\n"
		"       facet calibrate pose --board COLSxROWS --square MM [--thickness MM] [-c FILE] [-o SNIPPET] [--write-config FILE] IMAGE\n"
		"       facet calibrate lights --sphere-radius MM [--centre U,V[,R_PX] | --sphere-image FILE] [-c FILE]\n"
		"                              [-o SNIPPET] [--write-config FILE] FRAMESET\n"
		"                              [FRAMESET2 [--centre2 U,V[,R_PX] | --sphere2-image FILE | --sphere2-offset X,Y,Z]]\n"
		"       facet calibrate intensity [-c FILE] [--normalise first|mean] [-o SNIPPET] [--write-config FILE] FRAMESET\n");
	return 2;
}

static int parse_num(const char *sub, const char *opt, const char *s, double *out, bool positive)
{
	if (facet_parse_double(s, out) || (positive && !(*out > 0))) {
		fprintf(stderr, "facet calibrate %s: %s '%s': must be a number%s\n", sub, opt, s,
			positive ? " > 0" : "");
		return -EINVAL;
	}
	return 0;
}

static int parse_vec(const char *sub, const char *opt, const char *s, double *out, int min, int max)
{
	int n = facet_parse_double_list(s, out, (size_t)max);
	if (n < min) {
		fprintf(stderr, "facet calibrate %s: %s '%s': expected %d%s comma-separated numbers\n", sub, opt, s,
			min, max > min ? " or more" : "");
		return -EINVAL;
	}
	return n;
}

static int parse_opts(const char *sub, int argc, char **argv, struct cal_opts *o)
{
	static const struct option lo[] = {
		{ "board", required_argument, NULL, 'b' },
		{ "square", required_argument, NULL, 's' },
		{ "thickness", required_argument, NULL, 't' },
		{ "config", required_argument, NULL, 'c' },
		{ "output", required_argument, NULL, 'o' },
		{ "write-config", required_argument, NULL, 'w' },
		{ "sphere-radius", required_argument, NULL, 'r' },
		{ "centre", required_argument, NULL, 'C' },
		{ "center", required_argument, NULL, 'C' },
		{ "centre2", required_argument, NULL, 'D' },
		{ "sphere-image", required_argument, NULL, 'I' },
		{ "sphere2-image", required_argument, NULL, 'J' },
		{ "sphere2-offset", required_argument, NULL, 'O' },
		{ "normalise", required_argument, NULL, 'n' },
		{ "fit-k3", no_argument, NULL, 'k' },
		{ "help", no_argument, NULL, 'h' },
		{ 0 },
	};
	int c;
	optind = 1;
	opterr = 1;
	while ((c = getopt_long(argc, argv, "c:o:h", lo, NULL)) != -1) {
		double tmp[3];
		switch (c) {
		case 'b': o->board = optarg; break;
		case 's': if (parse_num(sub, "--square", optarg, &o->square_mm, true)) return -EINVAL; break;
		case 't': if (parse_num(sub, "--thickness", optarg, &o->thickness_mm, false)) return -EINVAL; break;
		case 'r': if (parse_num(sub, "--sphere-radius", optarg, &o->radius_mm, true)) return -EINVAL; break;
		case 'c': o->conf = optarg; break;
		case 'o': o->snippet = optarg; break;
		case 'w': o->write_config = optarg; break;
		case 'I': o->sphere_image = optarg; break;
		case 'J': o->sphere2_image = optarg; break;
		case 'n': o->normalise = optarg; break;
		case 'k': o->fit_k3 = true; break;
		case 'C':
		case 'D':
			if (parse_vec(sub, c == 'C' ? "--centre" : "--centre2", optarg, tmp, 2, 3) < 0)
				return -EINVAL;
			memcpy(c == 'C' ? o->centre : o->centre2, tmp, sizeof(tmp));
			*(c == 'C' ? &o->has_centre : &o->has_centre2) = true;
			break;
		case 'O':
			if (parse_vec(sub, "--sphere2-offset", optarg, o->offset2, 3, 3) < 0)
				return -EINVAL;
			o->has_offset2 = true;
			break;
		default:
			return -EINVAL;
		}
	}
	o->nargs = argc - optind;
	o->args = argv + optind;
	return 0;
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

static int emit(const char *sub, const struct cal_opts *o, const struct snippet *s, int n)
{
	if (o->snippet) {
		FILE *f = fopen(o->snippet, "we");
		if (!f) {
			fprintf(stderr, "facet calibrate %s: %s: %s\n", sub, o->snippet, strerror(errno));
			return 1;
		}
		snip_print(s, n, f);
		if (fclose(f)) {
			fprintf(stderr, "facet calibrate %s: %s: %s\n", sub, o->snippet, strerror(errno));
			return 1;
		}
		printf("snippet written to %s\n", o->snippet);
	} else if (!o->write_config) {
		printf("\n");
		snip_print(s, n, stdout);
	}
	if (o->write_config) {
		for (int g = 0; g < n; g++) {
			struct facet_err err = { "" };
			if (facet_conf_update(o->write_config, s[g].group, s[g].kv, s[g].n, &err))
				return fail(sub, err.msg);
		}
		printf("updated %s (other lines and comments kept)\n", o->write_config);
	}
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
	char who[64];
	snprintf(who, sizeof(who), "facet calibrate %s", sub);
	return facet_cli_load_config(who, path, cfg) ? 1 : 0;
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
	printf("fx %.3f  fy %.3f  cx %.3f  cy %.3f (pixels)\n", K->fx, K->fy, K->cx, K->cy);
	printf("distortion k1 %.6f  k2 %.6f  p1 %.6f  p2 %.6f  k3 %.6f\n", K->dist[0], K->dist[1], K->dist[2],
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
	printf("chessboard %dx%d inner corners, %g mm squares: found in %d of %d images\n", b->cols, b->rows,
	       b->square_mm, res.n_used, res.n_views);
	for (int i = 0; i < nv; i++)
		if (!res.found[i])
			printf("  rejected %s: no %dx%d chessboard found\n", v[i].name, b->cols, b->rows);
		else
			printf("  %s: reprojection RMS %.3f px\n", v[i].name, res.view_rms_px[i]);
	print_intrinsics(&res.K);
	printf("reprojection RMS %.3f px over %d views (below 0.5 px is good; above 1 px: blur, a bent board or a wrong --square)\n",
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
	printf("board %dx%d found in %s; world origin at its first inner corner, x along the first row, z towards the camera\n",
	       b->cols, b->rows, v.name);
	printf("camera centre %.2f, %.2f, %.2f mm; optical axis %.2f deg from straight down; reprojection RMS %.3f px\n",
	       r.centre[0], r.centre[1], r.centre[2], r.tilt_deg, r.rms_px);
	printf("uncertainty from the residual (1 sigma): rotation %.3f deg, camera centre %.2f mm\n", r.rot_sigma_deg,
	       r.centre_sigma_mm);
	if (r.rot_sigma_deg > 0.05)
		printf("warning: the pose is poorly determined (board small in the image or seen face-on): use a bigger "
		       "board that fills more of the image, or tilt the camera a little\n");
	if (o->thickness_mm > 0)
		printf("corrected for a %.3g mm thick board: z = 0 is the sample surface\n", o->thickness_mm);
	if (r.rms_px > 0.5)
		printf("warning: reprojection RMS above 0.5 px: check the intrinsics ([camera] fx.. distortion) or the board\n");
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
			float x = s->S[(size_t)j * s->npix + i];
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
		printf("%s: sphere centre given at pixel %.2f, %.2f -> %.3f, %.3f, %.3f mm\n", which, centre[0], centre[1],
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
	printf("%s: sphere found at pixel %.2f, %.2f (radius %.1f px) -> centre %.3f, %.3f, %.3f mm%s\n", which, u, v,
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
		if (facet_calib_highlight(s->S + (size_t)j * s->npix, mask, s->width, s->height, &u, &v, &pk, &err)) {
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
			printf("light %s: direction %.5f, %.5f, %.5f (%.2f deg from the configured one)\n", lc->id,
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
		printf("light %s: position %.2f, %.2f, %.2f mm; rays miss each other by %.3f mm%s", lc->id, X[0], X[1], X[2],
		       miss[0] + miss[1], lc->distant ? "\n" : "");
		if (!lc->distant)
			printf(" (%.2f mm from the configured position)\n", sqrt(dx * dx + dy * dy + dz * dz));
		worst = fmax(worst, miss[0] + miss[1]);
		light_snippet(&s[j], lc, "position", X);
	}
	if (two)
		printf("largest ray miss distance %.3f mm (a few tenths of a mm is good; more: sphere radius, "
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
			printf("%s: sphere centre %.3f, %.3f, %.3f mm (first position + --sphere2-offset)\n", o->args[1],
			       sph2.centre[0], sph2.centre[1], sph2.centre[2]);
		} else if (find_sphere(o->args[1], &cam, s2, o->radius_mm, o->centre2, o->has_centre2, o->sphere2_image,
				       &sph2)) {
			goto out;
		}
		bad += sphere_rays(o->args[1], cfg, &cam, s2, &sph2, r2.P, r2.d, r2.ok);
	}
	if (bad > 0) {
		fprintf(stderr, "facet calibrate lights: %d highlight%s not usable (see above); nothing written\n", bad,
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
		if (facet_calib_intensity_light(&cam, &cfg->lights[j], sig->S + (size_t)j * sig->npix, mask, &res[j], &err)) {
			fail("intensity", err.msg);
			goto out;
		}
		ref += mean ? res[j].J / cfg->n_lights : (j == 0 ? res[j].J : 0);
	}
	printf("relative intensities (normalised to %s), Lambertian target over %ld pixels:\n",
	       mean ? "the mean of all lights" : cfg->lights[0].id, res[0].n_pix);
	for (int j = 0; j < cfg->n_lights; j++) {
		double J = res[j].J / ref, spread = (res[j].p95 - res[j].p05) / res[j].J;
		printf("light %s: intensity %.4f  (spread across the target p95-p05 %.2f %%%s)\n", cfg->lights[j].id, J,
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
	if (argc < 2)
		return usage_calibrate();
	const char *sub = argv[1];
	if (!strcmp(sub, "-h") || !strcmp(sub, "--help")) {
		usage_calibrate();
		return 0;
	}
	bool board = !strcmp(sub, "camera") || !strcmp(sub, "pose");
	if (!board && strcmp(sub, "lights") && strcmp(sub, "intensity")) {
		fprintf(stderr, "facet calibrate: unknown target '%s' (camera, pose, lights or intensity)\n", sub);
		return 2;
	}
	if (parse_opts(sub, argc - 1, argv + 1, &o))
		return usage_calibrate();
	if (board) {
#ifndef FACET_HAVE_OPENCV
		return fail(sub, "not available in this build (needs the OpenCV calib3d headers at build time)");
#else
		if (check_board(sub, &o, &b))
			return 2;
		if (o.nargs < 1)
			return fail(sub, "no images given");
		return !strcmp(sub, "camera") ? run_camera(&o, &b) : run_pose(&o, &b);
#endif
	}
	(void)b;
	return !strcmp(sub, "lights") ? run_lights(&o) : run_intensity(&o);
}
