/* The fit on curved samples rendered by the real renderer (core/render.c)
 * and merged by the real merge (io/merge.c), judged against the rule of
 * docs/fit.md: a pixel gets a roughness only where lights sample its lobe.
 *
 * Bench: an orthographic camera looking straight down, 96 distant lights
 * spread evenly over the hemisphere (zenith angles up to 80 deg), 16-bit,
 * two exposures, shot and read noise, a glossy sphere (sigma 2.5 deg) on a
 * glossy plane. With the view along +z the half vector of a light at zenith
 * angle z has tilt z/2, so normals tilted beyond ~40 deg (the sphere's rim)
 * have no sample near their lobe and must get no sigma. The same bench
 * with a broad sheen added (a second lobe: model mismatch), with a band of
 * mixed sphere/plane pixels at the silhouette, and with a per-light
 * calibration error (random misfit, not a second lobe). */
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
#include "core/fit_setup.h"
#include "core/render.h"
#include "helpers/tmpdir.h"
#include "io/frameset.h"
#include "io/image.h"
#include "io/merge.h"
#include "model/fit.h"
#include "model/geometry.h"
#include "model/reflectance.h"

#define W 128
#define H 128
#define N_LIGHTS 96
#define SIGMA_DEG 2.5
#define KD 400000.0
#define KS 8000000.0

static struct facet_config *dome_config(void)
{
	size_t cap = 65536, n;
	char *s = malloc(cap);
	struct facet_config *cfg = NULL;
	struct facet_config_errors errs = { 0 };

	n = (size_t)snprintf(s, cap,
			     "[camera]\ndriver = replay\ndevice = .\nwidth = %d\nheight = %d\n"
			     "pixel_format = mono16\nbit_depth = 16\nexposures_us = 2000, 20000\n"
			     "frames_per_exposure = 1\nread_noise_dn = 3\nelectrons_per_dn = 2\n"
			     "fx = 1000\nfy = 1000\ncx = %g\ncy = %g\nf_number = 4\n"
			     "projection = orthographic\npixel_mm = 0.1\n"
			     "position = 0, 0, 300\nlook_at = 0, 0, 0\nup = 0, 1, 0\n"
			     "[sample]\nrefractive_index = 1.5\nextinction = 0\n"
			     "[acquisition]\nlight_driver = sim\nsettle_ms = 0\ndark_frames = true\n"
			     "[fit]\nsigma_min_deg = 0.5\nsigma_max_deg = 30\nmin_samples = 8\n"
			     "fit_normals = true\nthreads = 2\n",
			     W, H, (W - 1) / 2.0, (H - 1) / 2.0);
	/* Fibonacci spiral over the cap of zenith angles 0..80 deg: equal
	 * solid angle per light. */
	double zmax = 80 * FACET_DEG, ga = FACET_PI * (3 - sqrt(5.0));
	for (int i = 0; i < N_LIGHTS; i++) {
		double cz = 1 - (1 - cos(zmax)) * (i + 0.5) / N_LIGHTS, sz = sqrt(1 - cz * cz);
		double az = ga * i;
		n += (size_t)snprintf(s + n, cap - n,
				      "[light L%d]\ndirection = %.12f, %.12f, %.12f\nintensity = %.9g\n",
				      i + 1, sz * cos(az), sz * sin(az), cz,
				      1e6 / (400.0 * 400.0) * (1 + 0.05 * sin(1.7 * i)));
	}
	int r = facet_config_load_string(s, "dome96.conf", facet_test_tmpdir, &cfg, &errs);
	for (size_t i = 0; r < 0 && i < errs.n; i++)
		fprintf(stderr, "%s\n", errs.lines[i]);
	assert_int_equal(r, 0);
	facet_config_errors_free(&errs);
	free(s);
	return cfg;
}

/* Renders with opts into tmpdir/name and merges the set. */
static struct facet_signals *render_merge(const struct facet_config *cfg, const char *name,
					  const struct facet_render_opts *opts)
{
	char dir[512];
	struct facet_err err = { "" };
	struct facet_frameset *fs = NULL;
	struct facet_signals *sig = NULL;

	snprintf(dir, sizeof(dir), "%s/%s", facet_test_tmpdir, name);
	if (facet_render_frameset(cfg, dir, opts, &err) < 0)
		fail_msg("render: %s", err.msg);
	if (facet_frameset_read(dir, &fs, &err) < 0 || facet_merge_frameset(fs, cfg, &sig, NULL, NULL, &err) < 0)
		fail_msg("merge: %s", err.msg);
	facet_frameset_free(fs);
	return sig;
}

static float *truth_normals(const char *name)
{
	char path[600];
	struct facet_image img;
	struct facet_err err = { "" };
	snprintf(path, sizeof(path), "%s/%s/truth_normal.tiff", facet_test_tmpdir, name);
	if (facet_map_read(path, &img, &err) < 0)
		fail_msg("%s", err.msg);
	assert_int_equal(img.channels, 3);
	return img.data;
}

static void sphere_opts(struct facet_render_opts *o, uint64_t seed)
{
	facet_render_opts_defaults(o);
	o->sigma_deg = SIGMA_DEG;
	o->kd = KD;
	o->ks = KS;
	o->noise = true;
	o->seed = seed;
	o->surface = FACET_SURFACE_SPHERE;
	o->sphere_radius = 5.0;          /* 50 pixels */
	o->sphere_centre[0] = o->sphere_centre[1] = 0;
	o->sphere_centre[2] = 5.0;
	o->write_truth = true;
}

/* Lights whose half vector lies within lim of the normal (lit ones only). */
static int lights_near(const struct facet_config *cfg, const float nf[3], const double v[3], double lim)
{
	int k = 0;
	for (int j = 0; j < cfg->n_lights; j++) {
		struct facet_light_model lm;
		facet_light_from_config(&cfg->lights[j], &lm);
		double h[3] = { lm.dir[0] + v[0], lm.dir[1] + v[1], lm.dir[2] + v[2] };
		double hl = sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
		double nh = (nf[0] * h[0] + nf[1] * h[1] + nf[2] * h[2]) / hl;
		double nl = nf[0] * lm.dir[0] + nf[1] * lm.dir[1] + nf[2] * lm.dir[2];
		k += nl > 0 && acos(fmin(1.0, nh)) <= lim;
	}
	return k;
}

static double angle_deg(const float *a, const float *b)
{
	double cx = a[1] * b[2] - a[2] * b[1], cy = a[2] * b[0] - a[0] * b[2], cz = a[0] * b[1] - a[1] * b[0];
	double d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
	return atan2(sqrt(cx * cx + cy * cy + cz * cz), d) / FACET_DEG;
}

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return x < y ? -1 : x > y;
}

struct verdict {
	size_t far, far_sigma;        /* no light within 4 sigma; of those, with a sigma */
	size_t good, good_sigma;      /* two or more within 1.5 sigma; of those, with a sigma */
	size_t good_off;              /* of those with a sigma, off the truth by > 10% */
	double good_median_err;       /* median |relative error| of sigma there */
	double all_median_err, all_p90_err;  /* over every pixel with a sigma */
	size_t fitted;
	double normal_mean_deg;       /* over fitted pixels */
	size_t sigma_any, sigma_off;  /* pixels with a sigma; of those off the truth by > 10% */
	size_t ks_bad;                /* k_s not finite where sigma is */
	size_t status[FACET_PX_STATUS_COUNT];
	size_t good_nan_status[FACET_PX_STATUS_COUNT];
};

static void judge(const struct facet_config *cfg, const struct facet_fit_maps *m, const float *tn,
		  const uint8_t *only, struct verdict *v)
{
	const double s = SIGMA_DEG * FACET_DEG, view[3] = { 0, 0, 1 };
	double *errs = malloc((size_t)W * H * sizeof(double)), nsum = 0;
	double *all = malloc((size_t)W * H * sizeof(double));
	size_t ne = 0, na = 0;

	memset(v, 0, sizeof(*v));
	for (size_t p = 0; p < (size_t)W * H; p++) {
		if (only && !only[p])
			continue;
		const float *n = tn + 3 * p;
		int has = isfinite(m->sigma[p]);
		double rel = has ? fabs(m->sigma[p] - s) / s : NAN;
		v->status[m->status[p]]++;
		if (isfinite(m->kd[p])) {
			v->fitted++;
			nsum += angle_deg(m->normal + 3 * p, n);
		}
		if (has) {
			v->sigma_any++;
			all[na++] = rel;
			v->sigma_off += rel > 0.1;
			v->ks_bad += !isfinite(m->ks[p]) || !isfinite(m->sigma_err[p]);
		}
		if (lights_near(cfg, n, view, 4 * s) == 0) {
			v->far++;
			v->far_sigma += has;
		}
		if (lights_near(cfg, n, view, 1.5 * s) >= 2) {
			v->good++;
			v->good_sigma += has;
			v->good_off += has && rel > 0.1;
			if (has)
				errs[ne++] = rel;
			else
				v->good_nan_status[m->status[p]]++;
		}
	}
	qsort(errs, ne, sizeof(double), cmp_double);
	v->good_median_err = ne ? errs[ne / 2] : NAN;
	qsort(all, na, sizeof(double), cmp_double);
	v->all_median_err = na ? all[na / 2] : NAN;
	v->all_p90_err = na ? all[na * 9 / 10] : NAN;
	free(all);
	v->normal_mean_deg = v->fitted ? nsum / (double)v->fitted : NAN;
	free(errs);
}

static void print_verdict(const char *what, const struct verdict *v)
{
	printf("%s: far (no light within 4 sigma) %zu, with sigma %zu (%.1f%%); good (>= 2 within 1.5 sigma) %zu, "
	       "with sigma %zu (%.1f%%), median |rel err| %.2f%%; fitted %zu, mean normal error %.3f deg; "
	       "sigma off by > 10%%: %zu of %zu (|rel err| median %.2f%%, p90 %.2f%%)\n",
	       what, v->far, v->far_sigma, v->far ? 100.0 * v->far_sigma / v->far : 0.0, v->good,
	       v->good_sigma, v->good ? 100.0 * v->good_sigma / v->good : 0.0, 100 * v->good_median_err,
	       v->fitted, v->normal_mean_deg, v->sigma_off, v->sigma_any, 100 * v->all_median_err,
	       100 * v->all_p90_err);
	printf("  status: too_few %zu no_signal %zu bad_normal %zu no_lobe %zu not_sampled %zu at_bound %zu "
	       "mismatch %zu defined %zu; good pixels without sigma: not_sampled %zu at_bound %zu mismatch %zu no_lobe %zu\n",
	       v->status[FACET_PX_TOO_FEW], v->status[FACET_PX_NO_SIGNAL], v->status[FACET_PX_BAD_NORMAL],
	       v->status[FACET_PX_NO_LOBE], v->status[FACET_PX_NOT_SAMPLED], v->status[FACET_PX_AT_BOUND],
	       v->status[FACET_PX_MISMATCH], v->status[FACET_PX_SIGMA_DEFINED],
	       v->good_nan_status[FACET_PX_NOT_SAMPLED], v->good_nan_status[FACET_PX_AT_BOUND],
	       v->good_nan_status[FACET_PX_MISMATCH], v->good_nan_status[FACET_PX_NO_LOBE]);
}

static struct facet_fit_maps *fit(const struct facet_config *cfg, const struct facet_signals *sig)
{
	struct facet_fit_setup setup;
	struct facet_fit_maps *m = NULL;
	assert_int_equal(facet_fit_setup_from_config(cfg, &setup), 0);
	assert_int_equal(facet_fit_run(&setup, sig, &m), 0);
	free((void *)setup.lights);
	return m;
}

/* Every map NaN-consistent (SPEC §6) and float32-finite. */
static void check_nan_rules(const struct facet_fit_maps *m)
{
	for (size_t p = 0; p < (size_t)W * H; p++) {
		int st = m->status[p];
		int fitted = st >= FACET_PX_NO_LOBE && st <= FACET_PX_SIGMA_DEFINED;
		int def = st == FACET_PX_SIGMA_DEFINED;
		assert_int_equal(isfinite(m->kd[p]), fitted);
		assert_int_equal(isfinite(m->residual[p]), fitted);
		assert_int_equal(isfinite(m->normal[3 * p]), fitted);
		assert_int_equal(isfinite(m->sigma[p]), def);
		assert_int_equal(isfinite(m->sigma_err[p]), def);
		assert_int_equal(isfinite(m->ks[p]), def);
		assert_false(isinf(m->kd[p]) || isinf(m->ks[p]) || isinf(m->sigma_err[p]));
	}
}

/* Done when (1): the sphere under 96 hemisphere lights. */
static void test_sphere_96_lights(void **state)
{
	(void)state;
	struct facet_config *cfg = dome_config();
	struct facet_render_opts o;
	struct verdict v;
	sphere_opts(&o, 7);
	struct facet_signals *sig = render_merge(cfg, "sphere", &o);
	float *tn = truth_normals("sphere");
	struct facet_fit_maps *m = fit(cfg, sig);
	check_nan_rules(m);
	judge(cfg, m, tn, NULL, &v);
	print_verdict("sphere, 96 lights, sigma 2.5 deg", &v);
	assert_true(v.far > 1000 && v.good > 100);
	assert_true(v.far_sigma <= v.far * 5 / 100);
	assert_true(v.good_sigma >= v.good * 90 / 100);
	assert_true(v.good_median_err <= 0.03);
	assert_true(v.normal_mean_deg <= 0.6);
	/* One lobe: the mismatch tests stay quiet (5 of 16384 measured). */
	assert_true(v.status[FACET_PX_MISMATCH] * 200 <= v.fitted);
	assert_int_equal(v.ks_bad, 0);
	facet_fit_maps_free(m);
	free(tn);
	facet_signals_free(sig);
	facet_config_free(cfg);
}

/* Real-data-like: a fixed per-light calibration error (the fit believes
 * the configured intensities, the signals are off by a few percent per
 * light, the same for every pixel). Random misfit, not a second lobe. */
static void test_calibration_error(void **state)
{
	(void)state;
	struct facet_config *cfg = dome_config();
	struct facet_render_opts o;
	struct verdict v;
	sphere_opts(&o, 41);
	struct facet_signals *sig = render_merge(cfg, "calib", &o);
	float *tn = truth_normals("calib");
	double rms = 0;
	for (int j = 0; j < sig->n_lights; j++) {
		/* Deterministic, uncorrelated with the light's position. */
		double e = 0.06 * sin(12.9898 * (j + 1) + 78.233 * sin(j + 3.0));
		rms += e * e;
		for (size_t p = 0; p < sig->npix; p++)
			sig->S[(size_t)j * facet_signals_plane(sig) + p] *= (float)(1 + e);
	}
	printf("  calibration error %.2f%% rms\n", 100 * sqrt(rms / sig->n_lights));
	struct facet_fit_maps *m = fit(cfg, sig);
	check_nan_rules(m);
	judge(cfg, m, tn, NULL, &v);
	print_verdict("sphere with per-light calibration error", &v);
	/* The second-lobe test is normalised by the scatter the residuals
	 * have: a misfit that is not a lobe flags few pixels (172 of 16384
	 * measured, 109 without the test), and the floor keeps most of the
	 * well-sampled ones (87 of 109, median error 4.3%). */
	assert_true(v.status[FACET_PX_MISMATCH] * 50 <= v.fitted);
	assert_true(v.far_sigma <= v.far * 5 / 100);
	assert_true(v.good_sigma >= v.good * 75 / 100);
	assert_true(v.good_median_err <= 0.05);
	assert_int_equal(v.ks_bad, 0);
	facet_fit_maps_free(m);
	free(tn);
	facet_signals_free(sig);
	facet_config_free(cfg);
}

/* No sigma anywhere within 1e-6 of a bound; the bound pixels are NaN. */
static void no_value_on_bound(const struct facet_config *cfg, const struct facet_fit_maps *m)
{
	double lo = cfg->fit.sigma_min_deg * FACET_DEG, hi = cfg->fit.sigma_max_deg * FACET_DEG;
	for (size_t p = 0; p < (size_t)W * H; p++) {
		if (m->status[p] == FACET_PX_AT_BOUND)
			assert_true(isnan(m->sigma[p]));
		if (isfinite(m->sigma[p]))
			assert_true(m->sigma[p] > lo * (1 + 1e-6) && m->sigma[p] < hi * (1 - 1e-6));
	}
}

/* Adds b's signals to a's (both usable, same exposures), a = a + scale b. */
static void add_signals(struct facet_signals *a, const struct facet_signals *b, const uint8_t *where)
{
	for (int j = 0; j < a->n_lights; j++)
		for (size_t p = 0; p < a->npix; p++) {
			size_t i = (size_t)j * facet_signals_plane(a) + p;
			if (where && !where[p])
				continue;
			if (a->used[i] != b->used[i] || !isfinite(b->S[i])) {
				a->used[i] = 0;
				a->S[i] = NAN;
			} else {
				a->S[i] += b->S[i];
			}
		}
}

/* Done when (2a): a narrow lobe plus a broad sheen (two renders summed):
 * sigma is the narrow lobe's or NaN, never a number on a bound. */
static void test_two_component(void **state)
{
	(void)state;
	struct facet_config *cfg = dome_config();
	struct facet_render_opts o;
	struct verdict v;
	sphere_opts(&o, 21);
	struct facet_signals *sig = render_merge(cfg, "narrow", &o);
	o.seed = 22;
	o.kd = 0;
	o.ks = 10000000;
	o.sigma_deg = 40;
	struct facet_signals *broad = render_merge(cfg, "broad", &o);
	add_signals(sig, broad, NULL);
	float *tn = truth_normals("narrow");
	struct facet_fit_maps *m = fit(cfg, sig);
	check_nan_rules(m);
	judge(cfg, m, tn, NULL, &v);
	print_verdict("narrow + broad sheen", &v);
	/* Never a number from a bound; far from every light no number at
	 * all; a sigma is the narrow lobe's (within 10%) or NaN: where the
	 * narrow lobe is sampled, NaN says "model mismatch" (the second-lobe
	 * test of docs/fit.md; without it 655 of 875 sigmas were off by more
	 * than 10%). */
	no_value_on_bound(cfg, m);
	assert_true(v.far_sigma <= v.far * 5 / 100);
	assert_true(v.sigma_off * 20 <= v.sigma_any);
	assert_true(v.good_sigma - v.good_off + v.good_nan_status[FACET_PX_MISMATCH] >= v.good * 95 / 100);
	assert_true(v.good_nan_status[FACET_PX_AT_BOUND] == 0);
	assert_true(v.status[FACET_PX_MISMATCH] >= v.fitted * 85 / 100);
	assert_int_equal(v.ks_bad, 0);
	facet_fit_maps_free(m);

	/* The planar fit, same rule, on the plane around the sphere (normal +z). */
	uint8_t *plane = calloc((size_t)W * H, 1);
	size_t nplane = 0, pdef = 0, poff = 0, pmis = 0;
	for (int y = 0; y < H; y++)
		for (int x = 0; x < W; x++)
			nplane += plane[y * W + x] = hypot(x - (W - 1) / 2.0, y - (H - 1) / 2.0) > 53;
	cfg->fit.fit_normals = false;
	m = fit(cfg, sig);
	for (size_t p = 0; p < (size_t)W * H; p++) {
		if (!plane[p])
			continue;
		pdef += isfinite(m->sigma[p]);
		poff += isfinite(m->sigma[p]) && fabs(m->sigma[p] / (SIGMA_DEG * FACET_DEG) - 1) > 0.1;
		pmis += m->status[p] == FACET_PX_MISMATCH;
	}
	printf("  planar fit, plane pixels: %zu, sigma-defined %zu, off by > 10%% %zu, model mismatch %zu\n",
	       nplane, pdef, poff, pmis);
	no_value_on_bound(cfg, m);
	assert_true(poff * 20 <= pdef);
	assert_true(pmis >= nplane * 95 / 100);
	free(plane);
	facet_fit_maps_free(m);
	free(tn);
	facet_signals_free(broad);
	facet_signals_free(sig);
	facet_config_free(cfg);
}

/* Done when (2b): a band of pixels around the silhouette that see half
 * sphere, half plane (the mean of a sphere and a plane render). */
static void test_edge_band(void **state)
{
	(void)state;
	struct facet_config *cfg = dome_config();
	struct facet_render_opts o;
	struct verdict v;
	sphere_opts(&o, 31);
	struct facet_signals *sig = render_merge(cfg, "edge-sphere", &o);
	o.seed = 32;
	o.surface = FACET_SURFACE_PLANE;
	o.write_truth = false;
	struct facet_signals *plane = render_merge(cfg, "edge-plane", &o);
	float *tn = truth_normals("edge-sphere");
	uint8_t *band = calloc((size_t)W * H, 1);
	size_t nband = 0;
	for (int y = 0; y < H; y++)
		for (int x = 0; x < W; x++) {
			double r = hypot(x - (W - 1) / 2.0, y - (H - 1) / 2.0);
			band[y * W + x] = fabs(r - 50) <= 2;
			nband += band[y * W + x];
		}
	add_signals(sig, plane, band);
	for (int j = 0; j < sig->n_lights; j++)
		for (size_t p = 0; p < sig->npix; p++)
			if (band[p])
				sig->S[(size_t)j * facet_signals_plane(sig) + p] *= 0.5f;
	struct facet_fit_maps *m = fit(cfg, sig);
	check_nan_rules(m);
	judge(cfg, m, tn, band, &v);
	print_verdict("edge band", &v);
	printf("  band: %zu pixels\n", nband);
	no_value_on_bound(cfg, m);
	assert_int_equal(v.status[FACET_PX_AT_BOUND] + v.sigma_off, 0);
	assert_int_equal(v.ks_bad, 0);
	free(band);
	facet_fit_maps_free(m);
	free(tn);
	facet_signals_free(plane);
	facet_signals_free(sig);
	facet_config_free(cfg);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_sphere_96_lights),
		cmocka_unit_test(test_two_component),
		cmocka_unit_test(test_edge_band),
		cmocka_unit_test(test_calibration_error),
	};
	return cmocka_run_group_tests(tests, facet_test_tmpdir_setup, facet_test_tmpdir_teardown);
}
