/* Tests of core/render: rendered DN against the model evaluated here from
 * a hand-worked bench geometry, clipping, dark frames, noise statistics,
 * the sphere, and failure leaving nothing behind. */
#include <errno.h>
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include <cmocka.h>

#include "tests/helpers/tmpdir.h"
#include <tiffio.h>

#include "config/config.h"
#include "core/render.h"
#include "io/frameset.h"
#include "io/image.h"

#define PI 3.14159265358979323846


/* 64 x 48 camera 300 mm above the origin looking straight down, three
 * point LEDs and two exposures. */
#define BENCH_CONF \
	"[camera]\n" \
	"driver = replay\n" \
	"device = frames\n" \
	"width = 64\nheight = 48\n" \
	"bit_depth = 12\n" \
	"exposures_us = 1000, 8000\n" \
	"frames_per_exposure = %d\n" \
	"fx = 150\nfy = 150\ncx = 31.5\ncy = 23.5\n" \
	"f_number = 4\n" \
	"position = 0, 0, 300\nlook_at = 0, 0, 0\nup = 0, 1, 0\n" \
	"%s" \
	"[sample]\nrefractive_index = 1.5\nextinction = 0\n" \
	"[light L1]\nposition = 120, 0, 150\nintensity = 1.0\n" \
	"[light L2]\nposition = -50, 60, 200\nintensity = 2.0\n" \
	"[light L3]\nposition = 10, -90, 250\nintensity = 0.5\n" \
	"[acquisition]\ndark_frames = %s\n" \
	"[fit]\nmin_samples = 3\n"

static struct facet_config *load_conf(const char *text)
{
	struct facet_config *cfg = NULL;
	struct facet_config_errors errs = { 0 };
	int r = facet_config_load_string(text, "test.conf", facet_test_tmpdir, &cfg, &errs);
	for (size_t i = 0; i < errs.n; i++)
		print_error("config: %s\n", errs.lines[i]);
	facet_config_errors_free(&errs);
	assert_int_equal(r, 0);
	return cfg;
}

static struct facet_config *bench(int fpe, const char *extra_camera, bool dark)
{
	char text[4096];
	snprintf(text, sizeof(text), BENCH_CONF, fpe, extra_camera, dark ? "true" : "false");
	return load_conf(text);
}

static void out_path(char *buf, size_t n, const char *name)
{
	snprintf(buf, n, "%s/%s", facet_test_tmpdir, name);
}

static void read_frame(const char *dir, const struct facet_frame_info *fi, struct facet_image *img)
{
	char path[8192];
	struct facet_err err;
	snprintf(path, sizeof(path), "%s/%s", dir, fi->file);
	if (facet_image_read(path, img, &err) < 0) {
		print_error("%s\n", err.msg);
		fail();
	}
}

static double px(const struct facet_image *img, int x, int y)
{
	if (img->type == FACET_SAMPLE_U16)
		return ((const uint16_t *)img->data)[(size_t)y * img->width + x];
	if (img->type == FACET_SAMPLE_U8)
		return ((const uint8_t *)img->data)[(size_t)y * img->width + x];
	return ((const float *)img->data)[(size_t)y * img->width + x];
}

/* SPEC §2 written out for a dielectric, with the bench geometry of the
 * straight-down camera worked by hand: pixel (u, v) sees
 * P = ((u - cx) H / fx, -(v - cy) H / fy, 0). */
static double model_dn_per_s(double u, double v, const double L[3], double J, double sigma,
			     double kd, double ks, double eta)
{
	const double H = 300, f = 150, cx = 31.5, cy = 23.5, N = 4;
	double P[3] = { (u - cx) * H / f, -(v - cy) * H / f, 0 };
	double lv[3] = { L[0] - P[0], L[1] - P[1], L[2] - P[2] };
	double cv[3] = { -P[0], -P[1], H - P[2] };
	double r2 = lv[0] * lv[0] + lv[1] * lv[1] + lv[2] * lv[2];
	double rl = sqrt(r2), rc = sqrt(cv[0] * cv[0] + cv[1] * cv[1] + cv[2] * cv[2]);
	double l[3], vv[3], h[3], hl = 0;
	for (int i = 0; i < 3; i++) {
		l[i] = lv[i] / rl;
		vv[i] = cv[i] / rc;
		h[i] = l[i] + vv[i];
		hl += h[i] * h[i];
	}
	hl = sqrt(hl);
	for (int i = 0; i < 3; i++)
		h[i] /= hl;
	double nl = l[2], nv = vv[2], nh = h[2];
	double vh = vv[0] * h[0] + vv[1] * h[1] + vv[2] * h[2];
	double cosg = H / rc;
	double cam = PI / 4 / (N * N) * pow(cosg, 4);
	double E = J / r2;
	/* Fresnel, dielectric: Snell's law */
	double ci = vh, st = sqrt(1 - ci * ci) / eta, ct = sqrt(1 - st * st);
	double rs = (ci - eta * ct) / (ci + eta * ct), rp = (eta * ci - ct) / (eta * ci + ct);
	double F = 0.5 * (rs * rs + rp * rp);
	double G = fmin(1, fmin(2 * nh * nv / vh, 2 * nh * nl / vh));
	double c = 1 / (sigma * sqrt(PI / 2) * erf(PI / (2 * sqrt(2) * sigma)));
	double alpha = acos(nh);
	if (nl <= 0)
		return 0;
	return cam * E * (kd * nl + ks * c * F * G / (4 * nv) * exp(-alpha * alpha / (2 * sigma * sigma)));
}

static struct facet_frameset *read_set(const char *dir)
{
	struct facet_frameset *fs = NULL;
	struct facet_err err;
	if (facet_frameset_read(dir, &fs, &err) < 0) {
		print_error("%s\n", err.msg);
		fail();
	}
	return fs;
}

static void test_noise_free_values(void **state)
{
	struct facet_config *cfg = bench(1, "", false);
	struct facet_render_opts o;
	struct facet_err err;
	char dir[512];
	(void)state;
	facet_render_opts_defaults(&o);
	o.sigma_deg = 7;
	o.kd = 1.2e10;
	o.ks = 3e10;
	out_path(dir, sizeof(dir), "plain");
	assert_int_equal(facet_render_frameset(cfg, dir, &o, &err), 0);
	struct facet_frameset *fs = read_set(dir);
	assert_int_equal(fs->n_frames, 6);
	static const double L[3][3] = { { 120, 0, 150 }, { -50, 60, 200 }, { 10, -90, 250 } };
	static const double J[3] = { 1, 2, 0.5 };
	static const char *const ids[3] = { "L1", "L2", "L3" };
	static const int pts[][2] = { { 0, 0 }, { 31, 23 }, { 63, 47 }, { 10, 40 }, { 50, 5 }, { 40, 24 } };
	int checked = 0;
	for (size_t f = 0; f < fs->n_frames; f++) {
		const struct facet_frame_info *fi = &fs->frames[f];
		int li = f / 2;
		double t = (f % 2 ? 8000 : 1000) * 1e-6;
		struct facet_image img;
		assert_string_equal(fi->light, ids[li]);
		assert_true(fi->exposure_us == (f % 2 ? 8000 : 1000));
		read_frame(dir, fi, &img);
		for (size_t p = 0; p < sizeof(pts) / sizeof(pts[0]); p++) {
			double want = model_dn_per_s(pts[p][0], pts[p][1], L[li], J[li], 7 * PI / 180,
						     1.2e10, 3e10, 1.5) * t;
			double got = px(&img, pts[p][0], pts[p][1]);
			if (want < 4094) {
				if (!(fabs(got - want) <= 0.5 + 1e-6)) {
					print_error("frame %zu pixel (%d,%d): DN %g, model %g\n", f,
						    pts[p][0], pts[p][1], got, want);
					fail();
				}
				if (want > 20)
					checked++;
			} else
				assert_true(got == 4095);
		}
		facet_image_free(&img);
	}
	assert_true(checked >= 12);
	facet_frameset_free(fs);
	facet_config_free(cfg);
}

static void test_saturation_and_dark(void **state)
{
	struct facet_config *cfg = bench(2, "", true);
	struct facet_render_opts o;
	struct facet_err err;
	char dir[512];
	(void)state;
	facet_render_opts_defaults(&o);
	o.kd = 1e15;    /* far beyond full scale */
	o.ks = 1e15;
	o.ambient_dn = 37.3;
	out_path(dir, sizeof(dir), "sat");
	assert_int_equal(facet_render_frameset(cfg, dir, &o, &err), 0);
	struct facet_frameset *fs = read_set(dir);
	/* 2 exposures x 2 frames of dark, then 3 lights x 2 exposures x 2 */
	assert_int_equal(fs->n_frames, 4 + 12);
	for (size_t f = 0; f < fs->n_frames; f++) {
		struct facet_image img;
		read_frame(dir, &fs->frames[f], &img);
		double lo = 1e9, hi = -1;
		for (int y = 0; y < 48; y++)
			for (int x = 0; x < 64; x++) {
				lo = fmin(lo, px(&img, x, y));
				hi = fmax(hi, px(&img, x, y));
			}
		if (f < 4) {
			assert_string_equal(fs->frames[f].light, "");
			assert_true(lo == 37 && hi == 37);
		} else {
			assert_true(fs->frames[f].light[0] == 'L');
			assert_true(lo == 4095 && hi == 4095);
		}
		facet_image_free(&img);
	}
	/* timestamps increase */
	for (size_t f = 1; f < fs->n_frames; f++)
		assert_true(fs->frames[f].timestamp_ns > fs->frames[f - 1].timestamp_ns);
	facet_frameset_free(fs);
	facet_config_free(cfg);
}

/* Orthographic camera, distant light: every pixel has the same signal, so
 * the frame's mean and variance test the noise model directly. */
static const char *flat_conf =
	"[camera]\ndriver = replay\ndevice = frames\n"
	"width = 200\nheight = 150\nbit_depth = 12\n"
	"exposures_us = 10000\n"
	"read_noise_dn = 3\nelectrons_per_dn = 2.5\n"
	"fx = 1000\nfy = 1000\ncx = 99.5\ncy = 74.5\nf_number = 4\n"
	"projection = orthographic\npixel_mm = 0.1\n"
	"position = 0, 0, 300\nlook_at = 0, 0, 0\nup = 0, 1, 0\n"
	"[sample]\nrefractive_index = 1.5\n"
	"[light D]\ndirection = 0.5, 0, 1\nintensity = 1\n"
	"[light D2]\ndirection = 0, 0.5, 1\nintensity = 1\n"
	"[light D3]\ndirection = -0.5, 0, 1\nintensity = 1\n"
	"[acquisition]\ndark_frames = true\n"
	"[fit]\nmin_samples = 3\n";

static void frame_stats(const char *dir, const struct facet_frame_info *fi, double *mean, double *var)
{
	struct facet_image img;
	double s = 0, s2 = 0;
	int n = 200 * 150;
	read_frame(dir, fi, &img);
	for (int y = 0; y < 150; y++)
		for (int x = 0; x < 200; x++) {
			double d = px(&img, x, y);
			s += d;
			s2 += d * d;
		}
	*mean = s / n;
	*var = s2 / n - *mean * *mean;
	facet_image_free(&img);
}

static void test_noise_statistics(void **state)
{
	struct facet_config *cfg = load_conf(flat_conf);
	struct facet_render_opts o;
	struct facet_err err;
	char dir[512], dir2[512], dir3[512];
	(void)state;
	facet_render_opts_defaults(&o);
	o.sigma_deg = 10;
	o.kd = 2e4;
	o.ks = 0;
	o.noise = true;
	o.ambient_dn = 50;
	o.seed = 42;
	out_path(dir, sizeof(dir), "noise");
	assert_int_equal(facet_render_frameset(cfg, dir, &o, &err), 0);
	struct facet_frameset *fs = read_set(dir);
	assert_int_equal(fs->n_frames, 4);
	assert_string_equal(fs->frames[1].light, "D");
	/* lit: I = cam E kd cos(theta_i), cam = pi/64, cos = 1/sqrt(1.25) */
	double I = PI / 64 * 1.0 * 2e4 / sqrt(1.25);
	double S = I * 0.01 + 50;                       /* DN */
	double var_want = S / 2.5 + 9 + 1.0 / 12;       /* shot + read + quantisation */
	double m, v, n = 200 * 150;
	frame_stats(dir, &fs->frames[1], &m, &v);
	assert_true(fabs(m - S) < 4 * sqrt(var_want / n));
	assert_true(fabs(v / var_want - 1) < 0.05);
	/* dark: ambient only, with its shot noise */
	frame_stats(dir, &fs->frames[0], &m, &v);
	double dvar = 50 / 2.5 + 9 + 1.0 / 12;
	assert_true(fabs(m - 50) < 4 * sqrt(dvar / n));
	assert_true(fabs(v / dvar - 1) < 0.05);
	/* same seed, same frames; another seed, other frames */
	out_path(dir2, sizeof(dir2), "noise2");
	assert_int_equal(facet_render_frameset(cfg, dir2, &o, &err), 0);
	o.seed = 43;
	out_path(dir3, sizeof(dir3), "noise3");
	assert_int_equal(facet_render_frameset(cfg, dir3, &o, &err), 0);
	struct facet_image a, b, c;
	read_frame(dir, &fs->frames[1], &a);
	read_frame(dir2, &fs->frames[1], &b);
	read_frame(dir3, &fs->frames[1], &c);
	assert_memory_equal(a.data, b.data, 200 * 150 * 2);
	assert_true(memcmp(a.data, c.data, 200 * 150 * 2) != 0);
	facet_image_free(&a);
	facet_image_free(&b);
	facet_image_free(&c);
	facet_frameset_free(fs);
	facet_config_free(cfg);
}

/* io/image.h reads single-channel images only; the 3-channel normal map is
 * read with libtiff directly. */
static float *read_rgb_float_tiff(const char *path, int w, int h)
{
	TIFF *tif = TIFFOpen(path, "r");
	uint32_t tw = 0, th = 0;
	uint16_t spp = 0, bps = 0, fmt = 0;
	assert_non_null(tif);
	TIFFGetField(tif, TIFFTAG_IMAGEWIDTH, &tw);
	TIFFGetField(tif, TIFFTAG_IMAGELENGTH, &th);
	TIFFGetField(tif, TIFFTAG_SAMPLESPERPIXEL, &spp);
	TIFFGetField(tif, TIFFTAG_BITSPERSAMPLE, &bps);
	TIFFGetField(tif, TIFFTAG_SAMPLEFORMAT, &fmt);
	assert_true(tw == (uint32_t)w && th == (uint32_t)h && spp == 3 && bps == 32 &&
		    fmt == SAMPLEFORMAT_IEEEFP);
	assert_true(TIFFScanlineSize(tif) == (tmsize_t)w * 3 * 4);
	float *buf = malloc((size_t)w * h * 3 * sizeof(float));
	assert_non_null(buf);
	for (int y = 0; y < h; y++)
		assert_true(TIFFReadScanline(tif, buf + (size_t)y * w * 3, (uint32_t)y, 0) == 1);
	TIFFClose(tif);
	return buf;
}

static void test_sphere_and_truth(void **state)
{
	struct facet_config *cfg = bench(1, "", false);
	struct facet_render_opts o;
	struct facet_err err;
	char dir[512], path[1024];
	struct facet_image img;
	(void)state;
	facet_render_opts_defaults(&o);
	o.surface = FACET_SURFACE_SPHERE;
	o.sphere_radius = 20;
	o.sphere_centre[2] = 20;
	o.kd = 1e10;
	o.ks = 1e10;
	o.write_truth = true;
	double regions[2] = { 4, 12 };
	o.region_sigma_deg = regions;
	o.n_regions = 2;
	out_path(dir, sizeof(dir), "sphere");
	if (facet_render_frameset(cfg, dir, &o, &err) < 0) {
		print_error("%s\n", err.msg);
		fail();
	}
	snprintf(path, sizeof(path), "%s/truth_normal.tiff", dir);
	float *nm = read_rgb_float_tiff(path, 64, 48);
	/* the top of the sphere sits under the principal point (31.5, 23.5):
	 * its four neighbouring pixel centres see normals tilted symmetrically */
	size_t i = (size_t)23 * 64 + 31;
	assert_true(nm[3 * i + 2] > 0.99);
	/* a pixel 7.5 px right of centre (the sphere spans about +-10.7 px): ray from (0,0,300) through image x,
	 * hitting the sphere of radius 20 centred at (0,0,20) */
	{
		double x = (39 - 31.5) / 150, y = (23 - 23.5) / 150;
		double d[3] = { x, -y, -1 }, dl = sqrt(x * x + y * y + 1);
		for (int k = 0; k < 3; k++)
			d[k] /= dl;
		double oc[3] = { 0, 0, 280 };
		double b = d[2] * oc[2], cc = oc[2] * oc[2] - 400;
		double s = -b - sqrt(b * b - cc);
		double X[3] = { s * d[0], s * d[1], 300 + s * d[2] };
		size_t j = (size_t)23 * 64 + 39;
		assert_true(fabs(nm[3 * j] - X[0] / 20) < 1e-6);
		assert_true(fabs(nm[3 * j + 1] - X[1] / 20) < 1e-6);
		assert_true(fabs(nm[3 * j + 2] - (X[2] - 20) / 20) < 1e-6);
	}
	/* corners miss the sphere and see the plane */
	assert_true(fabs(nm[2] - 1) < 1e-7 && nm[0] == 0);
	free(nm);
	snprintf(path, sizeof(path), "%s/truth_sigma.tiff", dir);
	assert_int_equal(facet_image_read(path, &img, &err), 0);
	const float *sg = img.data;
	assert_true(fabs(sg[5] - 4 * PI / 180) < 1e-7);
	assert_true(fabs(sg[31] - 4 * PI / 180) < 1e-7);
	assert_true(fabs(sg[32] - 12 * PI / 180) < 1e-7);
	assert_true(fabs(sg[63 + 64 * 47] - 12 * PI / 180) < 1e-7);
	facet_image_free(&img);
	snprintf(path, sizeof(path), "%s/truth_kd.tiff", dir);
	assert_int_equal(facet_image_read(path, &img, &err), 0);
	assert_true(((const float *)img.data)[100] == (float)1e10);
	facet_image_free(&img);
	facet_config_free(cfg);
}

static void test_config_copy_replays(void **state)
{
	struct facet_config *cfg = bench(1, "distortion = -0.1, 0.01, 0, 0, 0\n", true);
	struct facet_config *back = NULL;
	struct facet_config_errors errs = { 0 };
	struct facet_render_opts o;
	struct facet_err err;
	char dir[512], path[1024];
	double kd, ks;
	(void)state;
	facet_render_opts_defaults(&o);
	/* auto k: the brightest diffuse pixel at 25% of 4095 at 8 ms */
	assert_int_equal(facet_render_auto_k(cfg, &o, &kd, &ks, &err), 0);
	assert_true(kd > 0 && kd == ks);
	out_path(dir, sizeof(dir), "copy");
	assert_int_equal(facet_render_frameset(cfg, dir, &o, &err), 0);
	snprintf(path, sizeof(path), "%s/facet.conf", dir);
	assert_int_equal(facet_config_load(path, &back, &errs), 0);
	facet_config_errors_free(&errs);
	assert_string_equal(back->camera.driver, "replay");
	char real[4096];
	assert_non_null(realpath(dir, real));
	assert_true(strstr(back->camera.device, real) == back->camera.device);
	assert_int_equal(back->n_lights, 3);
	assert_true(back->camera.distortion[0] == -0.1);
	struct facet_frameset *fs = read_set(dir);
	assert_int_equal(facet_frameset_check_config(fs, back, &err), 0);
	/* the brightest pixel of the longest lit exposure is about 1024 DN */
	double hi = 0;
	for (size_t f = 0; f < fs->n_frames; f++) {
		if (!fs->frames[f].light[0] || fs->frames[f].exposure_us != 8000)
			continue;
		struct facet_image img;
		read_frame(dir, &fs->frames[f], &img);
		for (int k = 0; k < 64 * 48; k++)
			hi = fmax(hi, ((const uint16_t *)img.data)[k]);
		facet_image_free(&img);
	}
	assert_true(hi >= 1023 && hi < 4095);
	facet_frameset_free(fs);
	facet_config_free(back);
	facet_config_free(cfg);
}

static void test_failures_leave_nothing(void **state)
{
	struct facet_config *cfg = bench(1, "", false);
	struct facet_render_opts o;
	struct facet_err err;
	char dir[512];
	struct stat st;
	(void)state;
	facet_render_opts_defaults(&o);
	o.kd = o.ks = 1e10;
	out_path(dir, sizeof(dir), "exists");
	assert_int_equal(mkdir(dir, 0755), 0);
	assert_int_equal(facet_render_frameset(cfg, dir, &o, &err), -EEXIST);
	assert_non_null(strstr(err.msg, "exists"));
	out_path(dir, sizeof(dir), "badmap");
	o.sigma_map = "/nonexistent/sigma.tiff";
	assert_true(facet_render_frameset(cfg, dir, &o, &err) < 0);
	assert_non_null(strstr(err.msg, "/nonexistent/sigma.tiff"));
	assert_int_equal(stat(dir, &st), -1);
	/* a sigma map of the wrong size */
	char mp[600];
	float small[4] = { 0.1f, 0.1f, 0.1f, 0.1f };
	struct facet_image im = { 2, 2, 1, FACET_SAMPLE_F32, small };
	out_path(mp, sizeof(mp), "small.tiff");
	assert_int_equal(facet_image_write_tiff(mp, &im, &err), 0);
	o.sigma_map = mp;
	assert_true(facet_render_frameset(cfg, dir, &o, &err) < 0);
	assert_int_equal(stat(dir, &st), -1);
	o.sigma_map = NULL;
	o.sigma_deg = -3;
	assert_int_equal(facet_render_frameset(cfg, dir, &o, &err), -EINVAL);
	assert_int_equal(stat(dir, &st), -1);
	facet_config_free(cfg);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_noise_free_values),
		cmocka_unit_test(test_saturation_and_dark),
		cmocka_unit_test(test_noise_statistics),
		cmocka_unit_test(test_sphere_and_truth),
		cmocka_unit_test(test_config_copy_replays),
		cmocka_unit_test(test_failures_leave_nothing),
	};
	return cmocka_run_group_tests(tests, facet_test_tmpdir_setup, facet_test_tmpdir_teardown);
}
