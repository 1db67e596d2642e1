/* Outputs of one measurement (SPEC §6): statistics, report.json, float32
 * TIFF maps and the preview. */
#include "io/output.h"

#include <errno.h>
#include <jansson.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "io/preview.h"
#include "io/image.h"
#include "io/jsonfile.h"
#include "model/reflectance.h"

#define RAD2DEG (180.0 / 3.14159265358979323846)

/* ---- statistics ---------------------------------------------------------- */

static void swapf(float *a, float *b)
{
	float t = *a;
	*a = *b;
	*b = t;
}

/* k-th smallest of a[0..n) (reorders a). Three-way partition so constant
 * or heavily repeated maps stay linear. */
static float select_kth(float *a, size_t n, size_t k)
{
	size_t lo = 0, hi = n; /* the answer lies in a[lo..hi) */

	while (hi - lo > 1) {
		size_t mid = lo + (hi - lo) / 2;
		float x = a[lo], y = a[mid], z = a[hi - 1];
		float pivot = (x < y) ? ((y < z) ? y : (x < z ? z : x)) : ((x < z) ? x : (y < z ? z : y));
		size_t lt = lo, i = lo, gt = hi;
		while (i < gt) {
			if (a[i] < pivot)
				swapf(&a[lt++], &a[i++]);
			else if (a[i] > pivot)
				swapf(&a[i], &a[--gt]);
			else
				i++;
		}
		if (k < lt)
			hi = lt;
		else if (k >= gt)
			lo = gt;
		else
			return pivot;
	}
	return a[lo];
}

/* Linear interpolation between order statistics (numpy's default):
 * position q (n - 1). a is reordered. */
static double percentile(float *a, size_t n, double q)
{
	double pos = q * (double)(n - 1);
	size_t k = (size_t)pos;
	double f = pos - (double)k, v = select_kth(a, n, k), next;

	if (f <= 0 || k + 1 >= n)
		return v;
	/* after selection, a[k+1..n) holds the values >= a[k]: take their minimum */
	next = a[k + 1];
	for (size_t i = k + 2; i < n; i++)
		if (a[i] < next)
			next = a[i];
	return v + f * (next - v);
}

void facet_stat_compute(const float *v, size_t n, struct facet_stat *out)
{
	float *a = malloc((n ? n : 1) * sizeof(float));
	size_t m = 0;
	double sum = 0, ss = 0, mean;

	out->mean = out->median = out->std = out->p05 = out->p95 = NAN;
	if (!a)
		return;
	for (size_t i = 0; i < n; i++)
		if (isfinite(v[i]))
			a[m++] = v[i];
	if (m > 0) {
		for (size_t i = 0; i < m; i++)
			sum += a[i];
		mean = sum / (double)m;
		for (size_t i = 0; i < m; i++)
			ss += (a[i] - mean) * (a[i] - mean);
		out->mean = mean;
		out->std = sqrt(ss / (double)m); /* of the map itself: population form */
		out->median = percentile(a, m, 0.5);
		out->p05 = percentile(a, m, 0.05);
		out->p95 = percentile(a, m, 0.95);
	}
	free(a);
}

/* The preview is drawn by io/preview.c. */

/* ---- maps ---------------------------------------------------------------- */

static int write_map(const char *dir, const char *name, const float *data, int w, int h,
		     int channels, struct facet_err *err)
{
	char path[FACET_PATH_MAX + 64];
	struct facet_image img = { .width = w, .height = h, .channels = channels,
				   .type = FACET_SAMPLE_F32, .data = (void *)data };

	if (!data)
		return facet_err_set(err, -EINVAL, "%s: no %s map to write", dir, name);
	snprintf(path, sizeof(path), "%s/%s", dir, name);
	return facet_image_write_tiff(path, &img, err);
}

static int write_maps(const char *dir, const struct facet_fit_maps *m, struct facet_err *err)
{
	int w = m->width, h = m->height, r;

	if ((r = write_map(dir, "sigma_alpha.tiff", m->sigma, w, h, 1, err)) < 0 ||
	    (r = write_map(dir, "sigma_alpha_err.tiff", m->sigma_err, w, h, 1, err)) < 0 ||
	    (r = write_map(dir, "k_d.tiff", m->kd, w, h, 1, err)) < 0 ||
	    (r = write_map(dir, "k_s.tiff", m->ks, w, h, 1, err)) < 0 ||
	    (r = write_map(dir, "residual.tiff", m->residual, w, h, 1, err)) < 0)
		return r;
	return m->normal ? write_map(dir, "normal.tiff", m->normal, w, h, 3, err) : 0;
}

/* ---- report.json --------------------------------------------------------- */

#define REPORT_NOTES \
	"sigma_alpha is the Torrance-Sparrow facet-slope parameter fitted per pixel; " \
	"beta_rms_deg is the RMS facet tilt of that model and sdq = tan(beta_rms) is an " \
	"approximation of ISO 25178 Sdq derived from the reflectance model, not a " \
	"profilometer reading. k_d and k_s are in DN/s of the merged signal (camera scale " \
	"included). Statistics of sigma_alpha_deg, beta_rms_deg, sdq and k_s are over " \
	"sigma-defined pixels, those of k_d and residual_rel over fitted pixels; maps are " \
	"float32 TIFF, angles in radians, NaN where the quantity is not determined."

static json_t *jnum(double v)
{
	return isfinite(v) ? json_real(v) : json_null(); /* JSON has no NaN */
}

static json_t *jstr(const char *s)
{
	return s && *s ? json_string(s) : json_null();
}

static json_t *stat_json(const struct facet_stat *s, size_t n)
{
	return json_pack("{s:o,s:o,s:o,s:o,s:o,s:I}", "mean", jnum(s->mean), "median",
			 jnum(s->median), "std", jnum(s->std), "p05", jnum(s->p05), "p95",
			 jnum(s->p95), "n", (json_int_t)n);
}

static json_t *iso_time(int64_t ns)
{
	char buf[48], date[32];
	time_t t = (time_t)(ns / 1000000000);
	struct tm tm;

	if (ns <= 0 || !gmtime_r(&t, &tm) || !strftime(date, sizeof(date), "%Y-%m-%dT%H:%M:%S", &tm))
		return json_null();
	snprintf(buf, sizeof(buf), "%s.%03dZ", date, (int)(ns % 1000000000 / 1000000));
	return json_string(buf);
}

static int is_fitted(uint8_t st)
{
	return st >= FACET_PX_NO_LOBE && st <= FACET_PX_SIGMA_DEFINED;
}

/* Values of one quantity over one set of pixels into buf; returns the count. */
enum quantity { Q_SIGMA_DEG, Q_BETA_RMS_DEG, Q_SDQ, Q_KS, Q_KD, Q_RESIDUAL, Q_COUNT };

static size_t gather(const struct facet_fit_maps *m, enum quantity q, float *buf)
{
	size_t npix = (size_t)m->width * (size_t)m->height, n = 0;

	for (size_t p = 0; p < npix; p++) {
		uint8_t st = m->status[p];
		double s = m->sigma[p];
		if (q <= Q_KS ? st != FACET_PX_SIGMA_DEFINED : !is_fitted(st))
			continue;
		switch (q) {
		case Q_SIGMA_DEG:
			buf[n++] = (float)(s * RAD2DEG);
			break;
		case Q_BETA_RMS_DEG:
			buf[n++] = (float)(facet_beta_rms(s) * RAD2DEG);
			break;
		case Q_SDQ:
			buf[n++] = (float)facet_sdq(s);
			break;
		case Q_KS:
			buf[n++] = m->ks[p];
			break;
		case Q_KD:
			buf[n++] = m->kd[p];
			break;
		default:
			buf[n++] = m->residual[p];
			break;
		}
	}
	return n;
}

int facet_fit_stats_compute(const struct facet_fit_maps *m, struct facet_fit_stats *out)
{
	size_t npix = (size_t)m->width * (size_t)m->height;
	float *buf = malloc((npix ? npix : 1) * sizeof(float));
	struct facet_stat *dst[Q_COUNT] = { &out->sigma_deg, &out->beta_rms_deg, &out->sdq,
					    &out->ks, &out->kd, &out->residual_rel };

	memset(out, 0, sizeof(*out));
	out->pixels = m->n_pixels;
	for (int q = 0; q < Q_COUNT; q++)
		facet_stat_compute(NULL, 0, dst[q]);
	if (!buf)
		return -ENOMEM;
	for (int q = 0; q < Q_COUNT; q++) {
		size_t n = gather(m, (enum quantity)q, buf);
		facet_stat_compute(buf, n, dst[q]);
		if (q == Q_SIGMA_DEG)
			out->n_sigma = n;
		if (q == Q_KD)
			out->n_fitted = n;
	}
	free(buf);
	return 0;
}

static json_t *stats_json(const struct facet_fit_maps *m)
{
	struct facet_fit_stats st;
	json_t *o;

	if (facet_fit_stats_compute(m, &st) < 0)
		return NULL;
	o = json_object();
	json_object_set_new(o, "sigma_alpha_deg", stat_json(&st.sigma_deg, st.n_sigma));
	json_object_set_new(o, "beta_rms_deg", stat_json(&st.beta_rms_deg, st.n_sigma));
	json_object_set_new(o, "sdq", stat_json(&st.sdq, st.n_sigma));
	json_object_set_new(o, "k_d", stat_json(&st.kd, st.n_fitted));
	json_object_set_new(o, "k_s", stat_json(&st.ks, st.n_sigma));
	json_object_set_new(o, "residual_rel", stat_json(&st.residual_rel, st.n_fitted));
	return o;
}

/* Why pixels inside ROI and mask carry NaN (docs/fit.md). */
static json_t *nan_reasons_json(const struct facet_fit_maps *m)
{
	const size_t *c = m->n_status;
	return json_pack("{s:I,s:I,s:I,s:I,s:I,s:I,s:I}",
			 "too_few_samples", (json_int_t)c[FACET_PX_TOO_FEW],
			 "no_signal", (json_int_t)c[FACET_PX_NO_SIGNAL],
			 "normal_not_determined", (json_int_t)c[FACET_PX_BAD_NORMAL],
			 "no_lobe", (json_int_t)c[FACET_PX_NO_LOBE],
			 "lobe_not_sampled", (json_int_t)c[FACET_PX_NOT_SAMPLED],
			 "sigma_on_bound", (json_int_t)c[FACET_PX_AT_BOUND],
			 "model_mismatch", (json_int_t)c[FACET_PX_MISMATCH]);
}

static json_t *per_light_json(const struct facet_config *cfg, const struct facet_fit_maps *m)
{
	json_t *o = json_object();

	for (int j = 0; o && m->usable_per_light && j < cfg->n_lights; j++)
		json_object_set_new(o, cfg->lights[j].id, json_integer(m->usable_per_light[j]));
	return o;
}

static json_t *warnings_json(const struct facet_fit_maps *m, const struct facet_report_info *info)
{
	json_t *a = json_array();
	char buf[320];

	for (size_t i = 0; a && info->warnings && i < info->n_warnings; i++)
		json_array_append_new(a, json_string(info->warnings[i]));
	if (a && m->n_pixels > 0 && 2 * m->n_fitted < m->n_pixels) {
		snprintf(buf, sizeof(buf), "only %zu of %zu pixels (%.1f%%) could be fitted",
			 m->n_fitted, m->n_pixels, 100.0 * (double)m->n_fitted / (double)m->n_pixels);
		json_array_append_new(a, json_string(buf));
	}
	if (a && m->n_fitted > 0 && m->n_status[FACET_PX_MISMATCH] > 0) {
		snprintf(buf, sizeof(buf),
			 "%.1f%% of fitted pixels (%zu) fit the model poorly (reduced chi2 > %g with "
			 "model_error %g): their roughness is NaN (see chi2 in docs/fit.md)",
			 100.0 * (double)m->n_status[FACET_PX_MISMATCH] / (double)m->n_fitted,
			 m->n_status[FACET_PX_MISMATCH], m->max_chi2_red, m->model_error);
		json_array_append_new(a, json_string(buf));
	}
	return a;
}

static json_t *files_json(const struct facet_fit_maps *m)
{
	json_t *o = json_pack("{s:s,s:s,s:s,s:s,s:s,s:s}", "sigma_alpha", "sigma_alpha.tiff",
			      "sigma_alpha_err", "sigma_alpha_err.tiff", "k_d", "k_d.tiff", "k_s",
			      "k_s.tiff", "residual", "residual.tiff", "preview", "preview.png");
	if (o && m->normal)
		json_object_set_new(o, "normal", json_string("normal.tiff"));
	return o;
}

static int add_acquisition(json_t *root, const struct facet_report_info *info,
			   struct facet_err *err)
{
	json_error_t jerr;
	json_t *acq;

	if (!info->acquisition_json)
		return 0;
	acq = json_loads(info->acquisition_json, 0, &jerr);
	if (!json_is_object(acq)) {
		json_decref(acq);
		return facet_err_set(err, -EINVAL, "report: acquisition counters are not a JSON object");
	}
	json_object_set_new(root, "acquisition", acq);
	return 0;
}

static json_t *report_json(const struct facet_config *cfg, const struct facet_fit_maps *m,
			   const struct facet_report_info *info)
{
	const char *id = info->sample_id && *info->sample_id ? info->sample_id : cfg->sample.id;

	return json_pack("{s:s,s:o,s:o,s:I,s:o,s:I,s:o,s:o,s:o,s:o,s:i,s:i,"
			 "s:{s:I,s:I,s:I,s:o},s:o,s:{s:s,s:s,s:s,s:s,s:s,s:s},s:o,s:o,s:o,s:s}",
			 "format", "facet-report/1",
			 "sample_id", jstr(id),
			 "started", iso_time(info->started_unix_ns),
			 "started_unix_ns", (json_int_t)info->started_unix_ns,
			 "finished", iso_time(info->finished_unix_ns),
			 "finished_unix_ns", (json_int_t)info->finished_unix_ns,
			 "fit_seconds", jnum(info->fit_seconds),
			 "config_hash", jstr(info->config_hash),
			 "config_path", jstr(cfg->path),
			 "frameset", jstr(info->frameset),
			 "width", m->width, "height", m->height,
			 "counts", "pixels", (json_int_t)m->n_pixels, "fitted", (json_int_t)m->n_fitted,
			 "sigma_defined", (json_int_t)m->n_sigma_defined,
			 "nan_reasons", nan_reasons_json(m),
			 "stats", stats_json(m),
			 "units", "sigma_alpha_deg", "deg", "beta_rms_deg", "deg", "sdq", "1",
			 "k_d", "DN/s", "k_s", "DN/s", "residual_rel", "1",
			 "usable_samples_per_light", per_light_json(cfg, m),
			 "warnings", warnings_json(m, info),
			 "files", files_json(m),
			 "notes", REPORT_NOTES);
}

static int write_report(const char *dir, const struct facet_config *cfg,
			const struct facet_fit_maps *m, const struct facet_report_info *info,
			struct facet_err *err)
{
	char path[FACET_PATH_MAX + 64];
	json_t *root = report_json(cfg, m, info);
	int r;

	if (!root)
		return facet_err_set(err, -ENOMEM, "%s: cannot build report.json", dir);
	snprintf(path, sizeof(path), "%s/report.json", dir);
	r = add_acquisition(root, info, err);
	if (r == 0)
		r = facet_json_write_atomic(path, root, err);
	json_decref(root);
	return r;
}

static int write_preview(const char *path, const struct facet_config *cfg,
			 const struct facet_fit_maps *m, const struct facet_report_info *info,
			 struct facet_err *err)
{
	char bench[FACET_PATH_MAX + 64];
	struct facet_preview_info pi = {
		.sample_id = info->sample_id && *info->sample_id ? info->sample_id : cfg->sample.id,
		.bench = bench, .time_unix_ns = info->finished_unix_ns,
		.pixel_mm = facet_pixel_size_mm(cfg), .n_pixels = m->n_pixels, .kd = m->kd,
		.lo_deg = NAN, .hi_deg = NAN,
	};

	facet_preview_bench(cfg, bench, sizeof(bench));
	return facet_preview_render(path, m->sigma, m->width, m->height, &pi, err);
}

int facet_output_write(const char *dir, const struct facet_config *cfg,
		       const struct facet_fit_maps *maps, const struct facet_report_info *info,
		       struct facet_err *err)
{
	char path[FACET_PATH_MAX + 64];
	int r;

	if (!maps || !maps->sigma || !maps->status || maps->width <= 0 || maps->height <= 0)
		return facet_err_set(err, -EINVAL, "%s: no fit maps to write", dir);
	if ((r = write_maps(dir, maps, err)) < 0)
		return r;
	snprintf(path, sizeof(path), "%s/preview.png", dir);
	if ((r = write_preview(path, cfg, maps, info, err)) < 0)
		return r;
	return write_report(dir, cfg, maps, info, err);
}
