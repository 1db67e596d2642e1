/* io/output: statistics against known arrays, report.json parsed back,
 * maps read back with libtiff (the preview: tests/test_preview.c). */
#include <errno.h>
#include <jansson.h>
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

#include "io/output.h"

#define DEG (3.14159265358979323846 / 180.0)


static const char *tpath(const char *name)
{
	static char buf[4][600];
	static int k;
	k = (k + 1) % 4;
	snprintf(buf[k], sizeof(buf[k]), "%s/%s", facet_test_tmpdir, name);
	return buf[k];
}

static void assert_near(double got, double want, double tol)
{
	if (!(fabs(got - want) <= tol))
		fail_msg("got %.9g, want %.9g (tol %g)", got, want, tol);
}

static void test_stats_known(void **state)
{
	(void)state;
	float v[13] = { 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, NAN, INFINITY, -INFINITY };
	struct facet_stat s;

	facet_stat_compute(v, 13, &s);
	assert_near(s.mean, 5.5, 1e-12);
	assert_near(s.median, 5.5, 1e-12);
	assert_near(s.std, sqrt(8.25), 1e-12); /* population std of 1..10 */
	assert_near(s.p05, 1.45, 1e-6);          /* 1 + 0.05 * 9 */
	assert_near(s.p95, 9.55, 1e-6);

	facet_stat_compute(v, 0, &s);
	assert_true(isnan(s.mean) && isnan(s.median) && isnan(s.std) && isnan(s.p05) && isnan(s.p95));
	facet_stat_compute(v + 10, 1, &s); /* only NaN */
	assert_true(isnan(s.mean));

	float one = 5;
	facet_stat_compute(&one, 1, &s);
	assert_true(s.mean == 5 && s.median == 5 && s.std == 0 && s.p05 == 5 && s.p95 == 5);

	float *c = malloc(100000 * sizeof(float));
	for (int i = 0; i < 100000; i++)
		c[i] = 3.25f;
	facet_stat_compute(c, 100000, &s); /* constant: must stay fast and exact */
	assert_true(s.median == 3.25 && s.p05 == 3.25 && s.p95 == 3.25 && s.std == 0);
	free(c);
}

static int cmpf(const void *a, const void *b)
{
	float x = *(const float *)a, y = *(const float *)b;
	return (x > y) - (x < y);
}

/* Against percentiles read off a sorted copy. */
static void test_stats_random(void **state)
{
	(void)state;
	const size_t n = 20001;
	float *v = malloc(n * sizeof(float)), *sorted = malloc(n * sizeof(float));
	uint32_t rng = 7;
	struct facet_stat s;
	double sum = 0;

	for (size_t i = 0; i < n; i++) {
		rng = rng * 1664525u + 1013904223u;
		v[i] = (float)(rng >> 8) / 65536.0f - (i % 7 == 0 ? 100 : 0); /* with repeats of shape */
		if (i % 11 == 0)
			v[i] = 42; /* many ties */
		sorted[i] = v[i];
		sum += v[i];
	}
	qsort(sorted, n, sizeof(float), cmpf);
	facet_stat_compute(v, n, &s);
	assert_near(s.mean, sum / n, 1e-9 * fabs(sum / n) + 1e-9);
	assert_true(s.median == sorted[10000]);
	/* p05 at position 0.05 * 20000 = 1000 exactly; p95 at 19000 */
	assert_true(s.p05 == sorted[1000]);
	assert_true(s.p95 == sorted[19000]);
	free(v);
	free(sorted);
}

/* numpy's linear interpolation at q, read off a sorted copy. */
static double sorted_percentile(const float *sorted, size_t n, double q)
{
	double pos = q * (double)(n - 1);
	size_t k = (size_t)pos;
	double f = pos - (double)k, v = sorted[k];
	return f <= 0 || k + 1 >= n ? v : v + f * ((double)sorted[k + 1] - v);
}

/* The three percentiles of v[0..n) equal those of a sorted copy, exactly. */
static void assert_percentiles_sorted(const float *v, size_t n)
{
	float *sorted = malloc(n * sizeof(float));
	struct facet_stat s;

	assert_non_null(sorted);
	memcpy(sorted, v, n * sizeof(float));
	qsort(sorted, n, sizeof(float), cmpf);
	facet_stat_compute(v, n, &s);
	assert_true(s.median == sorted_percentile(sorted, n, 0.5));
	assert_true(s.p05 == sorted_percentile(sorted, n, 0.05));
	assert_true(s.p95 == sorted_percentile(sorted, n, 0.95));
	free(sorted);
}

/* Maps whose values crowd into one histogram bin at every level (a
 * geometric spread over 2^-120..2, a narrow bulk with outliers at 1e30,
 * ties and -0/+0). */
static void test_stats_crowded(void **state)
{
	(void)state;
	const size_t n = 100003;
	float *v = malloc(n * sizeof(float));
	uint32_t rng = 3;

	assert_non_null(v);
	for (int shape = 0; shape < 2; shape++) {
		for (size_t i = 0; i < n; i++) {
			rng = rng * 1664525u + 1013904223u;
			if (shape == 0)
				v[i] = ldexpf(1.0f + (float)(rng >> 24) / 256.0f, -(int)(rng % 121));
			else if (i % 97 == 0)
				v[i] = (i % 2 ? 1e30f : -1e30f);
			else
				v[i] = i % 13 == 0 ? (i % 2 ? 0.0f : -0.0f) : 5.0f + (float)(rng >> 8) * 1e-12f;
		}
		assert_percentiles_sorted(v, n);
	}
	free(v);
}

/* Every size from 1 to 300 (tiny sets where p05 or p95 share the median's
 * position, interpolated positions, heavy ties). */
static void test_stats_every_size(void **state)
{
	(void)state;
	float v[300];
	uint32_t rng = 11;

	for (size_t n = 1; n <= 300; n++) {
		for (size_t i = 0; i < n; i++) {
			rng = rng * 1664525u + 1013904223u;
			v[i] = (float)(rng >> 20) * (n % 3 == 0 ? 1.0f : 0.001f);   /* ties when n % 3 */
		}
		assert_percentiles_sorted(v, n);
	}
}

/* beta_rms by direct numeric integration (Simpson), independent of model/. */
static double beta_rms_numeric(double sigma)
{
	const int N = 2000;
	double h = (3.14159265358979323846 / 2) / N, num = 0, den = 0;
	for (int i = 0; i <= N; i++) {
		double b = i * h, w = (i == 0 || i == N) ? 1 : (i % 2 ? 4 : 2);
		double r = exp(-b * b / (2 * sigma * sigma));
		num += w * b * b * r;
		den += w * r;
	}
	return sqrt(num / den);
}

struct fixture {
	float sigma[32], err[32], kd[32], ks[32], res[32], chi2[32], normal[96];
	uint8_t status[32];
	int usable[2];
	struct facet_fit_maps maps;
	struct facet_config cfg;
	struct facet_light_cfg lights[2];
};

/* Pixels 0..n_sigma-1 sigma-defined, up to n_fitted-1 fitted without a
 * lobe, the rest with too few samples. */
static void fixture_init(struct fixture *f, size_t n_sigma, size_t n_fitted)
{
	memset(f, 0, sizeof(*f));
	facet_config_defaults(&f->cfg);
	for (int p = 0; p < 32; p++) {
		bool def = (size_t)p < n_sigma, fitted = (size_t)p < n_fitted;
		f->sigma[p] = def ? (float)((1 + 0.1 * p) * DEG) : NAN;
		f->err[p] = def ? 0.001f : NAN;
		f->ks[p] = def ? 2.0f * p : NAN;
		f->kd[p] = fitted ? (float)p : NAN;
		f->res[p] = fitted ? 0.01f * p : NAN;
		f->chi2[p] = fitted ? 1.0f : NAN;
		f->status[p] = def ? FACET_PX_SIGMA_DEFINED : fitted ? FACET_PX_NO_LOBE : FACET_PX_TOO_FEW;
		f->normal[3 * p + 2] = 1;
	}
	f->usable[0] = 100;
	f->usable[1] = 200;
	f->maps = (struct facet_fit_maps){ .width = 8, .height = 4, .sigma = f->sigma,
					   .sigma_err = f->err, .kd = f->kd, .ks = f->ks,
					   .residual = f->res, .chi2_red = f->chi2, .normal = f->normal,
					   .status = f->status, .n_pixels = 32, .n_fitted = n_fitted,
					   .n_sigma_defined = n_sigma, .usable_per_light = f->usable };
	f->maps.n_status[FACET_PX_SIGMA_DEFINED] = n_sigma;
	f->maps.n_status[FACET_PX_NO_LOBE] = n_fitted - n_sigma;
	f->maps.n_status[FACET_PX_TOO_FEW] = 32 - n_fitted;
	snprintf(f->lights[0].id, sizeof(f->lights[0].id), "L1");
	snprintf(f->lights[1].id, sizeof(f->lights[1].id), "north");
	f->cfg.lights = f->lights;
	f->cfg.n_lights = 2;
	snprintf(f->cfg.path, sizeof(f->cfg.path), "/etc/facet/facet.conf");
	snprintf(f->cfg.sample.id, sizeof(f->cfg.sample.id), "from-config");
}

static json_t *load_report(const char *dir)
{
	char path[700];
	json_error_t jerr;
	snprintf(path, sizeof(path), "%s/report.json", dir);
	json_t *r = json_load_file(path, 0, &jerr);
	if (!r)
		fail_msg("%s:%d: %s", path, jerr.line, jerr.text);
	return r;
}

static double jget(json_t *root, const char *a, const char *b, const char *c)
{
	json_t *v = json_object_get(json_object_get(json_object_get(root, a), b), c);
	if (!json_is_number(v))
		fail_msg("%s.%s.%s is not a number", a, b, c);
	return json_number_value(v);
}

static void check_tiff(const char *path, const float *want, int spp)
{
	TIFF *t = TIFFOpen(path, "r");
	uint32_t w = 0, h = 0;
	uint16_t s = 0, bps = 0, fmt = 0;
	float row[8 * 3];

	assert_non_null(t);
	TIFFGetField(t, TIFFTAG_IMAGEWIDTH, &w);
	TIFFGetField(t, TIFFTAG_IMAGELENGTH, &h);
	TIFFGetField(t, TIFFTAG_SAMPLESPERPIXEL, &s);
	TIFFGetField(t, TIFFTAG_BITSPERSAMPLE, &bps);
	TIFFGetField(t, TIFFTAG_SAMPLEFORMAT, &fmt);
	assert_int_equal(w, 8);
	assert_int_equal(h, 4);
	assert_int_equal(s, spp);
	assert_int_equal(bps, 32);
	assert_int_equal(fmt, SAMPLEFORMAT_IEEEFP);
	for (uint32_t y = 0; y < h; y++) {
		assert_true(TIFFReadScanline(t, row, y, 0) >= 0);
		assert_memory_equal(row, want + y * 8 * spp, 8 * spp * sizeof(float)); /* NaN bits too */
	}
	TIFFClose(t);
}

static void test_report(void **state)
{
	(void)state;
	struct fixture f;
	const char *warn[] = { "light L1 was dim" };
	struct facet_report_info info = {
		.sample_id = "S-17", .frameset = "/data/fs1",
		.started_unix_ns = 1700000000123456789LL, .finished_unix_ns = 1700000005000000000LL,
		.fit_seconds = 1.25, .acquisition_json = "{\"frames\": 82, \"retries\": 0}",
		.warnings = warn, .n_warnings = 1,
	};
	struct facet_err err = { "" };
	const char *dir = tpath("r1");
	char path[700];

	mkdir(dir, 0755);
	fixture_init(&f, 24, 28);
	assert_int_equal(facet_output_write(dir, &f.cfg, &f.maps, &info, &err), 0);
	json_t *r = load_report(dir);
	assert_string_equal(json_string_value(json_object_get(r, "format")), "facet-report/1");
	assert_string_equal(json_string_value(json_object_get(r, "sample_id")), "S-17");
	/* The hash is of the dump written beside the report, not info's. */
	assert_int_equal(strlen(json_string_value(json_object_get(r, "config_hash"))), 64);
	snprintf(path, sizeof(path), "%s/facet.conf", dir);
	assert_int_equal(access(path, R_OK), 0);
	/* Only paths that exist: /data/fs1 does not, the config file neither. */
	assert_true(json_is_null(json_object_get(r, "frameset")));
	assert_true(json_is_null(json_object_get(r, "config_path")));
	assert_string_equal(json_string_value(json_object_get(r, "started")), "2023-11-14T22:13:20.123Z");
	assert_int_equal(json_integer_value(json_object_get(r, "started_unix_ns")), 1700000000123456789LL);
	assert_string_equal(json_string_value(json_object_get(r, "finished")), "2023-11-14T22:13:25.000Z");
	assert_int_equal(json_integer_value(json_object_get(json_object_get(r, "counts"), "pixels")), 32);
	json_t *counts = json_object_get(r, "counts");
	assert_int_equal(json_integer_value(json_object_get(counts, "fitted")), 28);
	assert_int_equal(json_integer_value(json_object_get(counts, "sigma_defined")), 24);
	json_t *why = json_object_get(counts, "nan_reasons");
	assert_int_equal(json_integer_value(json_object_get(why, "no_lobe")), 4);
	assert_int_equal(json_integer_value(json_object_get(why, "too_few_samples")), 4);
	assert_int_equal(json_integer_value(json_object_get(why, "model_mismatch")), 0);

	/* sigma_deg = 1 + 0.1 p over p = 0..23 */
	assert_near(jget(r, "stats", "sigma_alpha_deg", "mean"), 2.15, 1e-5);
	assert_near(jget(r, "stats", "sigma_alpha_deg", "median"), 2.15, 1e-5);
	assert_near(jget(r, "stats", "sigma_alpha_deg", "p05"), 1.115, 1e-5);
	assert_near(jget(r, "stats", "sigma_alpha_deg", "p95"), 1 + 0.1 * 21.85, 1e-5);
	assert_near(jget(r, "stats", "sigma_alpha_deg", "std"), 0.1 * sqrt((24.0 * 24 - 1) / 12), 1e-5);
	/* k_d and residual_rel over the 28 fitted pixels, k_s over the 24
	 * sigma-defined ones (SPEC §6), and the same sets in the summary
	 * routine every other consumer uses. */
	assert_near(jget(r, "stats", "k_d", "mean"), 13.5, 1e-9);
	assert_int_equal(jget(r, "stats", "k_d", "n"), 28);
	assert_near(jget(r, "stats", "k_s", "median"), 23, 1e-9);
	assert_int_equal(jget(r, "stats", "k_s", "n"), 24);
	assert_near(jget(r, "stats", "residual_rel", "p95"), 0.2565, 1e-6);
	struct facet_fit_stats st;
	assert_int_equal(facet_fit_stats_compute(&f.maps, &st), 0);
	assert_int_equal(st.n_fitted, 28);
	assert_int_equal(st.n_sigma, 24);
	assert_near(st.kd.mean, 13.5, 1e-9);
	assert_near(st.sigma_deg.median, jget(r, "stats", "sigma_alpha_deg", "median"), 1e-12);
	assert_near(st.residual_rel.p95, 0.2565, 1e-6);
	double sdq = 0, brms = 0;
	for (int p = 0; p < 24; p++) {
		double b = beta_rms_numeric((1 + 0.1 * p) * DEG);
		sdq += tan(b) / 24;
		brms += b / DEG / 24;
	}
	assert_near(jget(r, "stats", "sdq", "mean"), sdq, 1e-5 * sdq);
	assert_near(jget(r, "stats", "beta_rms_deg", "mean"), brms, 1e-5 * brms);

	json_t *pl = json_object_get(r, "usable_samples_per_light");
	assert_int_equal(json_integer_value(json_object_get(pl, "L1")), 100);
	assert_int_equal(json_integer_value(json_object_get(pl, "north")), 200);
	json_t *w = json_object_get(r, "warnings");
	assert_int_equal(json_array_size(w), 1);
	assert_string_equal(json_string_value(json_array_get(w, 0)), "light L1 was dim");
	assert_int_equal(json_integer_value(json_object_get(json_object_get(r, "acquisition"), "frames")), 82);
	assert_non_null(strstr(json_string_value(json_object_get(r, "notes")), "not a profilometer reading"));
	json_decref(r);

	snprintf(path, sizeof(path), "%s/sigma_alpha.tiff", dir);
	check_tiff(path, f.sigma, 1);
	snprintf(path, sizeof(path), "%s/sigma_alpha_err.tiff", dir);
	check_tiff(path, f.err, 1);
	snprintf(path, sizeof(path), "%s/k_d.tiff", dir);
	check_tiff(path, f.kd, 1);
	snprintf(path, sizeof(path), "%s/k_s.tiff", dir);
	check_tiff(path, f.ks, 1);
	snprintf(path, sizeof(path), "%s/residual.tiff", dir);
	check_tiff(path, f.res, 1);
	snprintf(path, sizeof(path), "%s/normal.tiff", dir);
	check_tiff(path, f.normal, 3);
	snprintf(path, sizeof(path), "%s/preview.png", dir);
	assert_int_equal(access(path, R_OK), 0);
}

static void test_report_edge_cases(void **state)
{
	(void)state;
	struct fixture f;
	struct facet_report_info info = { .acquisition_json = NULL };
	struct facet_err err = { "" };
	const char *dir = tpath("r2");
	char path[700];

	mkdir(dir, 0755);
	fixture_init(&f, 0, 0); /* nothing fitted: stats are null, a warning says so */
	f.maps.normal = NULL;
	assert_int_equal(facet_output_write(dir, &f.cfg, &f.maps, &info, &err), 0);
	json_t *r = load_report(dir);
	assert_string_equal(json_string_value(json_object_get(r, "sample_id")), "from-config");
	assert_true(json_is_null(json_object_get(json_object_get(json_object_get(r, "stats"), "sdq"), "mean")));
	assert_true(json_is_null(json_object_get(r, "frameset")));
	assert_true(json_is_null(json_object_get(r, "started")));
	assert_null(json_object_get(r, "acquisition"));
	json_t *w = json_object_get(r, "warnings");
	assert_int_equal(json_array_size(w), 1);
	assert_non_null(strstr(json_string_value(json_array_get(w, 0)), "only 0 of 32 pixels"));
	json_decref(r);
	snprintf(path, sizeof(path), "%s/normal.tiff", dir);
	assert_int_equal(access(path, F_OK), -1);

	info.acquisition_json = "[1, 2]";
	assert_int_equal(facet_output_write(dir, &f.cfg, &f.maps, &info, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "acquisition"));
	f.maps.kd = NULL;
	assert_int_equal(facet_output_write(dir, &f.cfg, &f.maps, &info, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "no k_d.tiff map"));
	assert_int_equal(facet_output_write(tpath("no/such/dir"), &f.cfg, &f.maps, &info, &err) < 0, 1);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_stats_known),
		cmocka_unit_test(test_stats_random),
		cmocka_unit_test(test_stats_every_size),
		cmocka_unit_test(test_stats_crowded),
		cmocka_unit_test(test_report),
		cmocka_unit_test(test_report_edge_cases),
	};
	return cmocka_run_group_tests(tests, facet_test_tmpdir_setup, facet_test_tmpdir_teardown);
}
