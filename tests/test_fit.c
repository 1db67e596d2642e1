/* The per-pixel fit (model/fit.c) against ground truth synthesised in
 * memory with the reference model (model/reflectance.c), which shares no
 * code with the fit's own kernels. */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "config/config.h"
#include "io/merge.h"
#include "core/fit_setup.h"
#include "model/fit.h"
#include "model/fit_kernel.h"
#include "model/geometry.h"
#include "model/reflectance.h"

/* ---- the fit's kernels against libm and the reference model -------- */

/* Relative error of fk_exp_neg at x against expl (at least the 64-bit
 * mantissa of x87 long double: the reference's own error is negligible). */
static double exp_rel_error(double x)
{
	fk_vd in = fk_splat(x), v;
	in[1] = x * 0.5;
	v = fk_exp_neg(in);
	long double ref = expl((long double)x);
	/* The first lane of x and the last one. */
	return fmax((double)fabsl((v[2] - ref) / ref), (double)fabsl((v[FK_LANES - 1] - ref) / ref));
}

static void test_exp_kernel(void **state)
{
	(void)state;
	double worst = 0;
	/* A regular sweep of the whole range, then points spread over every
	 * residual of the range reduction (|r| <= ln2/2). */
	for (double x = -299.0; x <= 0.0; x += 0.00137)
		worst = fmax(worst, exp_rel_error(x));
	srand(12);
	for (int i = 0; i < 100000; i++)
		worst = fmax(worst, exp_rel_error(-0.75 * rand() / RAND_MAX));
	printf("exp kernel: worst relative error %.2e\n", worst);
	assert_true(worst < 1e-15);
	static const double ex[4] = { -301.0, -1e6, 0.0, -299.0 };
	fk_vd in = { 0 };
	for (int l = 0; l < FK_LANES; l++)
		in[l] = ex[l % 4];
	fk_vd edge = fk_exp_neg(in);
	for (int l = 0; l < FK_LANES; l += 4)
		assert_true(edge[l] == 0.0 && edge[l + 1] == 0.0 && edge[l + 2] == 1.0 && edge[l + 3] > 0.0);
}

/* The acos kernel against libm. */
static void test_acos_rat_kernel(void **state)
{
	(void)state;
	double worst = 0;
	for (double x = -1.0; x <= 1.0; x += 1.0 / 4096) {
		double d = fabs(fk_acos_rat(x) - acos(x));
		worst = d > worst ? d : worst;
	}
	/* Near x = 1 (the specular peak) the error must stay relative. */
	for (double a = 1e-6; a < 0.5; a *= 1.1)
		assert_true(fabs(fk_acos_rat(cos(a)) - acos(cos(a))) <= 1e-15 + 1e-12 * a);
	assert_true(worst < 1e-15);
	assert_true(fk_acos_rat(1.0) == 0.0);
	assert_true(fabs(fk_acos_rat(-1.0) - M_PI) <= 1e-15);
}

static void test_fresnel_kernel_matches_model(void **state)
{
	(void)state;
	static const double nk[][2] = { { 1.5, 0 }, { 1.33, 0 }, { 2.4, 0 }, { 0.2, 3.4 },
					{ 1.1, 6.8 }, { 2.9, 3.0 }, { 1.5, 0.01 } };
	for (size_t i = 0; i < sizeof(nk) / sizeof(nk[0]); i++)
		for (double c = 0.0; c <= 1.0; c += 1.0 / 64) {
			double a = fk_fresnel(c, nk[i][0], nk[i][1]);
			double b = facet_fresnel(c, nk[i][0], nk[i][1], NULL, NULL);
			assert_true(fabs(a - b) <= 1e-12 * fmax(1.0, b));
		}
}

/* ---- synthetic frame data ------------------------------------------ */

struct synth {
	struct facet_config *cfg;
	struct facet_signals sig;
	double *truth_sigma;   /* per pixel, radians */
	double kd, ks;
	double truth_n[3];
};

static const char *planar_conf =
	"[camera]\ndriver = replay\ndevice = .\nwidth = 48\nheight = 32\n"
	"pixel_format = mono16\nbit_depth = 12\nexposures_us = 1000, 8000\n"
	"fx = 400\nfy = 400\ncx = 23.5\ncy = 15.5\nf_number = 4\n"
	"position = 0, -192.8, 229.8\nlook_at = 0, 0, 0\nup = 0, 1, 0\n"
	"[sample]\nrefractive_index = 1.5\nextinction = 0\n"
	"[fit]\nsigma_min_deg = 0.5\nsigma_max_deg = 30\nmin_samples = 6\n";

static char *conf_with_dome(const char *head, bool distant)
{
	size_t cap = 65536;
	char *s = malloc(cap);
	size_t n = (size_t)snprintf(s, cap, "%s", head);
	/* Rings around the mirror direction (0, sin 40, cos 40). */
	static const double offs[] = { 0, 4, 4, 4, 4, 4, 4, 8, 8, 8, 8, 8, 8, 8, 8, 12, 12, 12, 12,
				       12, 12, 12, 12, 18, 18, 18, 18, 18, 18, 18, 18, 26, 26, 26, 26,
				       26, 26, 26, 36, 36 };
	int count[64] = { 0 };
	for (int i = 0; i < 40; i++) {
		double off = offs[i] * FACET_DEG, tilt = 40 * FACET_DEG;
		int ring = (int)offs[i];
		double az = 2 * FACET_PI * count[ring]++ / 8.0 + ring * 0.1;
		/* Direction at angle off from the mirror, azimuth az about it. */
		double m[3] = { 0, sin(tilt), cos(tilt) }, u[3] = { 1, 0, 0 };
		double w[3] = { m[1] * u[2] - m[2] * u[1], m[2] * u[0] - m[0] * u[2], m[0] * u[1] - m[1] * u[0] };
		double d[3];
		for (int k = 0; k < 3; k++)
			d[k] = cos(off) * m[k] + sin(off) * (cos(az) * u[k] + sin(az) * w[k]);
		if (distant)
			n += (size_t)snprintf(s + n, cap - n, "[light L%d]\ndirection = %.12f, %.12f, %.12f\nintensity = %g\n",
					      i + 1, d[0], d[1], d[2], 1e6 / (400.0 * 400.0) * (1 + 0.05 * sin(i)));
		else
			n += (size_t)snprintf(s + n, cap - n, "[light L%d]\nposition = %.9f, %.9f, %.9f\nintensity = %g\n",
					      i + 1, 400 * d[0], 400 * d[1], 400 * d[2], 1e6 * (1 + 0.05 * sin(i)));
	}
	return s;
}

static uint64_t rng_state = 88172645463325252ULL;
static double urand(void)
{
	rng_state ^= rng_state << 13;
	rng_state ^= rng_state >> 7;
	rng_state ^= rng_state << 17;
	return (double)(rng_state >> 11) / 9007199254740992.0;
}
static double gauss(void)
{
	double u = urand(), v = urand();
	return sqrt(-2 * log(u + 1e-300)) * cos(2 * FACET_PI * v);
}

/* Signals from the reference model. Noise: Gaussian with the variance the
 * fit's noise model states (shot + read), so the standard errors can be
 * checked statistically. Saturation is not simulated here (the round-trip
 * shell test covers it with the real renderer and merge). */
static void synth_make(struct synth *sy, const char *conf, double (*sigma_at)(int x, int y),
		       const double normal[3], double noise_scale)
{
	struct facet_config_errors errs = { 0 };
	struct facet_camera_model cam;
	int r = facet_config_load_string(conf, "test.conf", ".", &sy->cfg, &errs);
	if (r < 0)
		for (size_t i = 0; i < errs.n; i++)
			fprintf(stderr, "%s\n", errs.lines[i]);
	assert_int_equal(r, 0);
	facet_config_errors_free(&errs);
	assert_int_equal(facet_camera_from_config(&sy->cfg->camera, &cam), 0);
	int w = sy->cfg->camera.width, h = sy->cfg->camera.height, nl = sy->cfg->n_lights;
	size_t npix = (size_t)w * (size_t)h;
	memset(&sy->sig, 0, sizeof(sy->sig));
	sy->sig.width = w;
	sy->sig.height = h;
	sy->sig.npix = npix;
	sy->sig.n_lights = nl;
	sy->sig.S = calloc(npix * (size_t)nl, sizeof(float));
	sy->sig.used = calloc(npix * (size_t)nl, 1);
	sy->sig.n_exposures = 2;
	sy->sig.exposure_s[0] = 0.001;
	sy->sig.exposure_s[1] = 0.008;
	sy->sig.frames_per_exposure = 1;
	sy->sig.read_var_dn2 = 4;
	sy->sig.electrons_per_dn = 1;
	sy->truth_sigma = calloc(npix, sizeof(double));
	memcpy(sy->truth_n, normal, sizeof(sy->truth_n));
	for (int y = 0; y < h; y++)
		for (int x = 0; x < w; x++) {
			size_t p = (size_t)y * (size_t)w + (size_t)x;
			struct facet_pixel_geom g;
			assert_int_equal(facet_camera_pixel(&cam, x, y, &g), 0);
			sy->truth_sigma[p] = sigma_at(x, y);
			struct facet_ts_params tp = { sy->truth_sigma[p], sy->kd, sy->ks, 1.5, 0 };
			for (int j = 0; j < nl; j++) {
				struct facet_light_model lm;
				struct facet_ts_terms t;
				double l[3], E;
				facet_light_from_config(&sy->cfg->lights[j], &lm);
				facet_light_at(&lm, g.P, l, &E);
				facet_ts_eval(l, g.v, normal, E, g.cam, &tp, &t);
				double T = 0.009, var = (t.I * T + 2 * 4) / (T * T);
				double S = t.I + noise_scale * sqrt(var) * gauss();
				sy->sig.S[(size_t)j * npix + p] = (float)S;
				sy->sig.used[(size_t)j * npix + p] = 3;
			}
		}
}

static void synth_free(struct synth *sy)
{
	free(sy->sig.S);
	free(sy->sig.used);
	free(sy->truth_sigma);
	facet_config_free(sy->cfg);
}

static double four_regions(int x, int y)
{
	(void)y;
	static const double deg[] = { 3, 6, 10, 16 };
	return deg[x * 4 / 48] * FACET_DEG;
}

static double constant_8deg(int x, int y)
{
	(void)x;
	(void)y;
	return 8 * FACET_DEG;
}

static struct facet_fit_maps *run_fit(struct synth *sy, const uint8_t *mask)
{
	struct facet_fit_setup setup;
	struct facet_fit_maps *maps = NULL;
	assert_int_equal(facet_fit_setup_from_config(sy->cfg, &setup), 0);
	setup.pixel_mask = mask;
	setup.threads = 2;
	assert_int_equal(facet_fit_run(&setup, &sy->sig, &maps), 0);
	free((void *)setup.lights);
	return maps;
}

/* Noise-free: every parameter recovered to float precision of the signal. */
static void test_planar_noise_free(void **state)
{
	(void)state;
	static const double up[3] = { 0, 0, 1 };
	struct synth sy = { .kd = 400000, .ks = 8000000 };
	char *conf = conf_with_dome(planar_conf, false);
	synth_make(&sy, conf, four_regions, up, 0.0);
	struct facet_fit_maps *m = run_fit(&sy, NULL);
	double worst_s = 0, worst_kd = 0, worst_ks = 0;
	assert_int_equal(m->n_fitted, sy.sig.npix);
	for (size_t p = 0; p < sy.sig.npix; p++) {
		assert_true(isfinite(m->sigma[p]));
		worst_s = fmax(worst_s, fabs(m->sigma[p] - sy.truth_sigma[p]) / sy.truth_sigma[p]);
		worst_kd = fmax(worst_kd, fabs(m->kd[p] - sy.kd) / sy.kd);
		worst_ks = fmax(worst_ks, fabs(m->ks[p] - sy.ks) / sy.ks);
		assert_true(m->residual[p] < 1e-6);
	}
	printf("noise-free worst relative error: sigma %.2e, kd %.2e, ks %.2e\n", worst_s, worst_kd, worst_ks);
	assert_true(worst_s < 5e-5);   /* float32 signals limit this */
	assert_true(worst_kd < 5e-5);
	assert_true(worst_ks < 5e-5);
	facet_fit_maps_free(m);
	synth_free(&sy);
	free(conf);
}

/* Scatter of the fitted sigma about the truth over the pixels with a
 * sigma and a standard error: rms, mean error (bias) and the mean reported
 * standard error. Returns the number of such pixels. */
static size_t sigma_scatter(const struct synth *sy, const struct facet_fit_maps *m, double *rms,
			    double *bias, double *err_mean)
{
	double sum = 0, sum2 = 0, err = 0;
	size_t n = 0;
	for (size_t p = 0; p < sy->sig.npix; p++) {
		if (!isfinite(m->sigma[p]) || !isfinite(m->sigma_err[p]))
			continue;
		double d = m->sigma[p] - sy->truth_sigma[p];
		sum += d;
		sum2 += d * d;
		err += m->sigma_err[p];
		n++;
	}
	*rms = n ? sqrt(sum2 / (double)n) : NAN;
	*bias = n ? sum / (double)n : NAN;
	*err_mean = n ? err / (double)n : NAN;
	return n;
}

/* With noise: the reported standard error matches the actual scatter. */
static void test_standard_error_is_honest(void **state)
{
	(void)state;
	static const double up[3] = { 0, 0, 1 };
	struct synth sy = { .kd = 400000, .ks = 8000000 };
	char *conf = conf_with_dome(planar_conf, false);
	synth_make(&sy, conf, constant_8deg, up, 1.0);
	struct facet_fit_maps *m = run_fit(&sy, NULL);
	double rms, bias, err_mean;
	size_t n = sigma_scatter(&sy, m, &rms, &bias, &err_mean);
	printf("sigma 8 deg with noise: rms error %.3e rad, mean reported std error %.3e rad, bias %.2e rad (n=%zu)\n",
	       rms, err_mean, bias, n);
	assert_true(n > sy.sig.npix * 99 / 100);
	assert_true(err_mean > 0.75 * rms && err_mean < 1.33 * rms);
	assert_true(fabs(bias) < 4 * rms / sqrt((double)n) + 1e-4 * 8 * FACET_DEG);
	facet_fit_maps_free(m);
	synth_free(&sy);
	free(conf);
}

/* Too few samples, masked pixels, and roughness beyond the bounds. */
static void test_min_samples_mask_and_bounds(void **state)
{
	(void)state;
	static const double up[3] = { 0, 0, 1 };
	struct synth sy = { .kd = 400000, .ks = 8000000 };
	char *conf = conf_with_dome(planar_conf, false);
	synth_make(&sy, conf, constant_8deg, up, 0.0);
	uint8_t *mask = calloc(sy.sig.npix, 1);
	for (size_t p = 0; p < sy.sig.npix; p += 2)
		mask[p] = 1;
	/* Pixel 0: all but 5 samples unusable (min_samples = 6). */
	for (int j = 5; j < sy.sig.n_lights; j++)
		sy.sig.used[(size_t)j * sy.sig.npix + 0] = 0;
	struct facet_fit_maps *m = run_fit(&sy, mask);
	assert_true(isnan(m->sigma[0]) && isnan(m->kd[0]));
	assert_int_equal(m->n_status[FACET_PX_TOO_FEW], 1);
	assert_int_equal(m->status[0], FACET_PX_TOO_FEW);
	for (size_t p = 1; p < sy.sig.npix; p++) {
		if (mask[p])
			assert_true(fabs(m->sigma[p] - 8 * FACET_DEG) < 1e-4 * 8 * FACET_DEG);
		else
			assert_true(isnan(m->sigma[p]) && isnan(m->sigma_err[p]));
	}
	assert_int_equal(m->n_pixels, sy.sig.npix / 2);
	facet_fit_maps_free(m);

	/* Bounds tighter than the truth: sigma would land on the bound; a
	 * bound is not a measurement, so sigma, its error and k_s are NaN
	 * there, k_d and the residual are still written, and the count says why. */
	sy.cfg->fit.sigma_max_deg = 7.6;
	m = run_fit(&sy, NULL);
	assert_true(isnan(m->sigma[5]) && isnan(m->sigma_err[5]) && isnan(m->ks[5]));
	assert_true(isfinite(m->kd[5]) && isfinite(m->residual[5]));
	assert_int_equal(m->status[5], FACET_PX_AT_BOUND);
	assert_true(m->n_at_sigma_max > sy.sig.npix / 2);
	assert_int_equal(m->n_at_sigma_min, 0);
	assert_int_equal(m->n_at_sigma_max, m->n_status[FACET_PX_AT_BOUND]);
	facet_fit_maps_free(m);
	free(mask);
	synth_free(&sy);
	free(conf);
}

/* No specular reflection at all (k_s = 0): roughness undefined, NaN. */
static void test_pure_diffuse(void **state)
{
	(void)state;
	static const double up[3] = { 0, 0, 1 };
	struct synth sy = { .kd = 400000, .ks = 0 };
	char *conf = conf_with_dome(planar_conf, false);
	synth_make(&sy, conf, constant_8deg, up, 0.0);
	struct facet_fit_maps *m = run_fit(&sy, NULL);
	assert_int_equal(m->n_fitted, sy.sig.npix);
	assert_int_equal(m->n_sigma_defined, 0);
	assert_int_equal(m->n_status[FACET_PX_NO_LOBE], sy.sig.npix);
	assert_true(isnan(m->sigma[7]) && isnan(m->sigma_err[7]) && isnan(m->ks[7]));
	assert_true(fabs(m->kd[7] - 400000) < 1);
	assert_true(isfinite(m->residual[7]));
	facet_fit_maps_free(m);
	synth_free(&sy);
	free(conf);
}

/* Orthographic camera (telecentric lens) for the fit_normals tests; the
 * distant LEDs come from conf_with_dome(..., true). */
static void ortho_head(char *buf, size_t len, int w, int h)
{
	snprintf(buf, len,
		 "[camera]\ndriver = replay\ndevice = .\nwidth = %d\nheight = %d\n"
		 "pixel_format = mono16\nbit_depth = 12\nexposures_us = 1000, 8000\n"
		 "fx = 400\nfy = 400\ncx = %g\ncy = %g\nf_number = 4\nprojection = orthographic\npixel_mm = 0.1\n"
		 "position = 0, -192.8, 229.8\nlook_at = 0, 0, 0\nup = 0, 1, 0\n"
		 "[sample]\nrefractive_index = 1.5\nextinction = 0\n"
		 "[fit]\nsigma_min_deg = 0.5\nsigma_max_deg = 30\nmin_samples = 6\nfit_normals = true\n",
		 w, h, (w - 1) / 2.0, (h - 1) / 2.0);
}

/* fit_normals on a tilted plane seen by an orthographic camera with
 * distant lights: normal and roughness recovered. */
static void test_normals_tilted(void **state)
{
	(void)state;
	char ortho[1024];
	ortho_head(ortho, sizeof(ortho), 12, 10);
	double n[3] = { sin(6 * FACET_DEG) * cos(0.7), sin(6 * FACET_DEG) * sin(0.7), cos(6 * FACET_DEG) };
	struct synth sy = { .kd = 400000, .ks = 8000000 };
	char *conf = conf_with_dome(ortho, true);
	synth_make(&sy, conf, constant_8deg, n, 0.0);
	struct facet_fit_maps *m = run_fit(&sy, NULL);
	double worst_ang = 0, worst_s = 0;
	for (size_t p = 0; p < sy.sig.npix; p++) {
		const float *f = m->normal + 3 * p;
		assert_true(isfinite(f[0]) && isfinite(m->sigma[p]));
		/* atan2 of |a x b| and a.b resolves angles far below acos's 0.02 deg in float. */
		double cx = f[1] * n[2] - f[2] * n[1], cy = f[2] * n[0] - f[0] * n[2], cz = f[0] * n[1] - f[1] * n[0];
		double d = f[0] * n[0] + f[1] * n[1] + f[2] * n[2];
		worst_ang = fmax(worst_ang, atan2(sqrt(cx * cx + cy * cy + cz * cz), d) / FACET_DEG);
		worst_s = fmax(worst_s, fabs(m->sigma[p] - 8 * FACET_DEG) / (8 * FACET_DEG));
	}
	printf("normals noise-free: worst angle %.2e deg, worst sigma rel error %.2e\n", worst_ang, worst_s);
	assert_true(worst_ang < 0.01);
	assert_true(worst_s < 1e-4);
	facet_fit_maps_free(m);
	synth_free(&sy);
	free(conf);
}

/* fit_normals with noise: the reported standard error of sigma (from the
 * 5-parameter normal matrix) matches the actual scatter. */
static void test_normals_standard_error(void **state)
{
	(void)state;
	char ortho[1024];
	ortho_head(ortho, sizeof(ortho), 40, 30);
	double n[3] = { sin(4 * FACET_DEG) * cos(2.0), sin(4 * FACET_DEG) * sin(2.0), cos(4 * FACET_DEG) };
	struct synth sy = { .kd = 400000, .ks = 8000000 };
	char *conf = conf_with_dome(ortho, true);
	synth_make(&sy, conf, constant_8deg, n, 1.0);
	struct facet_fit_maps *m = run_fit(&sy, NULL);
	double rms, bias, err_mean;
	size_t k = sigma_scatter(&sy, m, &rms, &bias, &err_mean);
	printf("normals with noise: rms sigma error %.3e rad, mean reported std error %.3e rad (n=%zu)\n",
	       rms, err_mean, k);
	assert_true(k > sy.sig.npix * 99 / 100);
	assert_true(err_mean > 0.75 * rms && err_mean < 1.33 * rms);
	facet_fit_maps_free(m);
	synth_free(&sy);
	free(conf);
}

/* The builds of the per-pixel fit (x86-64-v4, v3 and the default one,
 * model/fit_internal.h; FACET_FIT_ISA picks a lower one) against the
 * 4-lane fused one (v3, whose bits aarch64 gives: make check-arm64): the
 * 8-lane AVX-512 one adds its sums in another order and the default one
 * does not fuse its multiply-adds (fk_fma), so they must agree to
 * rounding (sigma, k_d, k_s to 1e-5 relative, the same status
 * everywhere); v3 run again gives the same bits. Planar and with
 * fit_normals, with noise. On a CPU without AVX-512 the v4 run is the v3
 * build again. */
static void assert_close(const float *a, const float *b, size_t n, double rel)
{
	for (size_t i = 0; i < n; i++) {
		if (isnan(a[i]) || isnan(b[i])) {
			assert_true(isnan(a[i]) && isnan(b[i]));
			continue;
		}
		double d = fabs((double)a[i] - (double)b[i]), m = fmax(fabs((double)a[i]), 1e-30);
		if (!(d <= rel * m))
			fail_msg("map value %zu: %.9g against %.9g", i, (double)a[i], (double)b[i]);
	}
}

static void run_each_build(struct synth *sy, size_t n_planes)
{
	static const char *const builds[] = { "v3", "v3", "default", "v4" };
	struct facet_fit_maps *ref = NULL;
	for (int b = 0; b < 4; b++) {
		assert_int_equal(setenv("FACET_FIT_ISA", builds[b], 1), 0);
		struct facet_fit_maps *m = run_fit(sy, NULL);
		const size_t n = sy->sig.npix;
		if (!ref) {
			ref = m;
			continue;
		}
		const float *pr[] = { ref->sigma, ref->sigma_err, ref->kd, ref->ks, ref->residual,
				      ref->chi2_red, ref->normal };
		const float *pm[] = { m->sigma, m->sigma_err, m->kd, m->ks, m->residual, m->chi2_red,
				      m->normal };
		assert_memory_equal(ref->status, m->status, n);
		for (size_t k = 0; k < n_planes; k++) {
			size_t len = (k == 6 ? 3 : 1) * n;
			if (b == 1)
				assert_memory_equal(pr[k], pm[k], len * sizeof(float));
			else
				assert_close(pr[k], pm[k], len, k == 1 || k >= 4 ? 1e-3 : 1e-5);
		}
		facet_fit_maps_free(m);
	}
	unsetenv("FACET_FIT_ISA");
	facet_fit_maps_free(ref);
}

static void test_builds_agree(void **state)
{
	(void)state;
	static const double up[3] = { 0, 0, 1 };
	struct synth sy = { .kd = 400000, .ks = 8000000 };
	char *conf = conf_with_dome(planar_conf, false);
	synth_make(&sy, conf, four_regions, up, 1.0);
	run_each_build(&sy, 6);
	synth_free(&sy);
	free(conf);

	char ortho[1024];
	ortho_head(ortho, sizeof(ortho), 12, 10);
	double n[3] = { sin(6 * FACET_DEG) * cos(0.7), sin(6 * FACET_DEG) * sin(0.7), cos(6 * FACET_DEG) };
	struct synth sn = { .kd = 400000, .ks = 8000000 };
	conf = conf_with_dome(ortho, true);
	synth_make(&sn, conf, constant_8deg, n, 1.0);
	run_each_build(&sn, 7);
	synth_free(&sn);
	free(conf);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_exp_kernel),
		cmocka_unit_test(test_acos_rat_kernel),
		cmocka_unit_test(test_fresnel_kernel_matches_model),
		cmocka_unit_test(test_planar_noise_free),
		cmocka_unit_test(test_standard_error_is_honest),
		cmocka_unit_test(test_min_samples_mask_and_bounds),
		cmocka_unit_test(test_pure_diffuse),
		cmocka_unit_test(test_normals_tilted),
		cmocka_unit_test(test_normals_standard_error),
		cmocka_unit_test(test_builds_agree),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
