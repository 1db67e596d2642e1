/* Outputs of one measurement (SPEC §6): statistics, report.json, float32
 * TIFF maps and the preview. */
#include "io/output.h"

#include <errno.h>
#include <fcntl.h>
#include <jansson.h>
#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <limits.h>
#include <unistd.h>


#include "common/fsutil.h"
#include "common/hugemem.h"
#include "common/version.h"
#include "io/colormap.h"
#include "io/preview.h"
#include "io/image.h"
#include "io/jsonfile.h"
#include "model/fit.h"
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

/* Order statistics by histogram: the bin of a value, (v - lo) * scale
 * rounded down, never decreases as v grows, so each bin holds consecutive
 * order statistics and the k-th smallest value is the (k - first)-th of
 * its bin. One pass counts the bins, one copies out the few bins that
 * hold a wanted rank, and the search goes on in those alone: two
 * branch-free passes instead of the mispredicted compares and swaps of
 * quickselect over the whole map (6 ms of a 320x240 fit's statistics). */
#define STAT_BINS 4096
#define STAT_DIRECT 256         /* at most this many values: select_kth */

static void order_stats(float *a, size_t n, const size_t *rank, int nr, float *out, int depth);

/* Copies the bins holding the wanted ranks out of a and searches on in
 * each; rank/out of those in bin b are searched in b's copy. */
static void order_stats_bins(const float *a, size_t n, double lo, double scale, const uint32_t *count,
			     const size_t *first, const size_t *rank, int nr, float *out, int depth)
{
	uint8_t tag[STAT_BINS] = { 0 };
	size_t bin_of[8], at[8], total = 0;
	int nb = 0;

	for (int r = 0; r < nr; r++) {
		size_t b = 0, hi = STAT_BINS;   /* the last bin whose first rank is <= rank[r] */
		while (hi - b > 1) {
			size_t mid = b + (hi - b) / 2;
			if (first[mid] <= rank[r])
				b = mid;
			else
				hi = mid;
		}
		bin_of[r] = b;
		if (!tag[b]) {
			tag[b] = (uint8_t)++nb;
			at[nb - 1] = total;
			total += count[b];
		}
	}
	float *buf = malloc(total * sizeof(float));
	size_t end[8];
	if (!buf) {
		for (int r = 0; r < nr; r++)
			out[r] = NAN;
		return;
	}
	for (int t = 0; t < nb; t++)
		end[t] = at[t];
	for (size_t i = 0; i < n; i++) {
		size_t b = (size_t)(((double)a[i] - lo) * scale);
		b = b < STAT_BINS ? b : STAT_BINS - 1;
		if (tag[b])
			buf[end[tag[b] - 1]++] = a[i];
	}
	for (int r = 0; r < nr; r++) {
		size_t b = bin_of[r], k = rank[r] - first[b];
		order_stats(buf + at[tag[b] - 1], count[b], &k, 1, &out[r], depth + 1);
	}
	free(buf);
}

/* out[r] = the rank[r]-th smallest of a[0..n) (each rank < n, at most
 * 8); a may be reordered. */
static void order_stats(float *a, size_t n, const size_t *rank, int nr, float *out, int depth)
{
	float mn = a[0], mx = a[0];

	if (n <= STAT_DIRECT || depth >= 4) {
		for (int r = 0; r < nr; r++)
			out[r] = select_kth(a, n, rank[r]);
		return;
	}
	for (size_t i = 1; i < n; i++) {
		mn = a[i] < mn ? a[i] : mn;
		mx = a[i] > mx ? a[i] : mx;
	}
	if (!(mx > mn)) {
		for (int r = 0; r < nr; r++)
			out[r] = mn;
		return;
	}
	uint32_t *count = calloc(STAT_BINS, sizeof(uint32_t));
	size_t *first = malloc(STAT_BINS * sizeof(size_t));
	if (count && first) {
		const double lo = mn, scale = STAT_BINS / ((double)mx - lo);
		for (size_t i = 0; i < n; i++) {
			size_t b = (size_t)(((double)a[i] - lo) * scale);
			count[b < STAT_BINS ? b : STAT_BINS - 1]++;
		}
		first[0] = 0;
		for (size_t b = 1; b < STAT_BINS; b++)
			first[b] = first[b - 1] + count[b - 1];
		order_stats_bins(a, n, lo, scale, count, first, rank, nr, out, depth);
	} else {
		for (int r = 0; r < nr; r++)
			out[r] = select_kth(a, n, rank[r]);
	}
	free(count);
	free(first);
}

/* Mean, std and the percentiles 5, 50 and 95 of the m finite values
 * a[0..m) (reordered), interpolated linearly between order statistics as
 * numpy's default does: position q (m - 1). */
static void stat_of_finite(float *a, size_t m, struct facet_stat *out)
{
	static const double q[3] = { 0.5, 0.05, 0.95 };
	double sum = 0, ss = 0, mean, *dst[3] = { &out->median, &out->p05, &out->p95 };
	size_t rank[6];
	float v[6];
	int nr = 0, at[3];

	out->mean = out->median = out->std = out->p05 = out->p95 = NAN;
	if (m == 0)
		return;
	for (size_t i = 0; i < m; i++)
		sum += a[i];
	mean = sum / (double)m;
	for (size_t i = 0; i < m; i++)
		ss += (a[i] - mean) * (a[i] - mean);
	out->mean = mean;
	out->std = sqrt(ss / (double)m); /* of the map itself: population form */
	for (int i = 0; i < 3; i++) {
		size_t k = (size_t)(q[i] * (double)(m - 1));
		at[i] = nr;
		rank[nr++] = k;
		rank[nr++] = k + 1 < m ? k + 1 : k;
	}
	order_stats(a, m, rank, nr, v, 0);
	for (int i = 0; i < 3; i++) {
		double pos = q[i] * (double)(m - 1), f = pos - (double)rank[at[i]], lo = v[at[i]];
		*dst[i] = f <= 0 || rank[at[i]] + 1 >= m ? lo : lo + f * (v[at[i] + 1] - lo);
	}
}

/* Copies the finite values of v[0..n) to a (a may be v: in place);
 * returns how many. */
static size_t keep_finite(const float *v, size_t n, float *a)
{
	size_t m = 0;

	for (size_t i = 0; i < n; i++)
		if (isfinite(v[i]))
			a[m++] = v[i];
	return m;
}

void facet_stat_compute(const float *v, size_t n, struct facet_stat *out)
{
	float *a = malloc((n ? n : 1) * sizeof(float));

	out->mean = out->median = out->std = out->p05 = out->p95 = NAN;
	if (!a)
		return;
	stat_of_finite(a, keep_finite(v, n, a), out);
	free(a);
}

/* The preview is drawn by io/preview.c. */

/* ---- maps ---------------------------------------------------------------- */

static json_t *jstr(const char *s);

/* What every map says about itself (SPEC §6): TIFF ImageDescription JSON
 * {"quantity", "unit", ...}, Software, DateTime, pixel size. */
struct map_ctx {
	const char *dir, *sample_id;
	char datetime[24];            /* TIFF "YYYY:MM:DD HH:MM:SS", UTC */
	double pixel_mm;              /* orthographic projection only; else 0 */
};

struct map_spec {
	const char *file, *quantity, *unit, *about;
};

static const struct map_spec map_specs[] = {
	{ "sigma_alpha.tiff", "sigma_alpha", "rad", "Torrance-Sparrow facet-slope parameter; NaN where not sigma-defined" },
	{ "sigma_alpha_err.tiff", "sigma_alpha_err", "rad", "standard error of sigma_alpha; NaN where not sigma-defined" },
	{ "k_d.tiff", "k_d", "DN/s", "diffuse (Lambertian) coefficient of the merged signal; NaN where not fitted" },
	{ "k_s.tiff", "k_s", "DN/s", "specular coefficient of the merged signal; NaN where not sigma-defined" },
	{ "residual.tiff", "residual_rel", "1", "rms residual over mean signal; NaN where not fitted" },
	{ "normal.tiff", "normal", "1", "unit surface normal x, y, z (world frame); NaN where not fitted" },
};

static void map_ctx_init(struct map_ctx *c, const char *dir, const struct facet_config *cfg,
			 const struct facet_report_info *info)
{
	int64_t ns = info->finished_unix_ns > 0 ? info->finished_unix_ns : (int64_t)time(NULL) * 1000000000LL;
	time_t t = (time_t)(ns / 1000000000);
	struct tm tm;

	c->dir = dir;
	c->sample_id = info->sample_id && *info->sample_id ? info->sample_id : cfg->sample.id;
	c->datetime[0] = '\0';
	if (gmtime_r(&t, &tm))
		strftime(c->datetime, sizeof(c->datetime), "%Y:%m:%d %H:%M:%S", &tm);
	c->pixel_mm = cfg->camera.projection == FACET_PROJ_ORTHOGRAPHIC ? cfg->camera.pixel_mm : 0;
}

/* Whether deflate pays for a map: where at least a quarter of its values
 * are NaN (the pixels without the quantity: sigma and k_s off the
 * sigma-defined pixels, everything outside a mask), those runs compress
 * 4x. Measured values themselves do not compress: their low mantissa bits
 * are noise (k_d and residual of the 320x240 bench set shrink to 78 % and
 * 87 %, for 1.8 ms of deflate each), so a mostly finite map is stored
 * uncompressed. */
static bool map_deflates(const float *data, size_t n)
{
	size_t nan = 0;

	for (size_t i = 0; i < n; i++)
		nan += data[i] != data[i];
	return nan >= n / 4;
}

static int write_map(const struct map_ctx *c, const struct map_spec *ms, const float *data, int w,
		     int h, int channels, struct facet_err *err)
{
	char path[FACET_PATH_MAX + 64], *desc;
	struct facet_image img = { .width = w, .height = h, .channels = channels,
				   .type = FACET_SAMPLE_F32, .data = (void *)data };
	json_t *d;
	int r;

	if (!data)
		return facet_err_set(err, -EINVAL, "%s: no %s map to write", c->dir, ms->file);
	d = json_pack("{s:s, s:s, s:s, s:o, s:s, s:s}", "quantity", ms->quantity, "unit", ms->unit,
		      "description", ms->about, "sample_id", jstr(c->sample_id), "report",
		      "report.json", "software", "facet " FACET_VERSION);
	if (d && c->pixel_mm > 0)
		json_object_set_new(d, "pixel_mm", json_real(c->pixel_mm));
	desc = d ? json_dumps(d, JSON_COMPACT) : NULL;
	json_decref(d);
	if (!desc)
		return facet_err_set(err, -ENOMEM, "%s: out of memory", c->dir);
	snprintf(path, sizeof(path), "%s/%s", c->dir, ms->file);
	r = facet_image_write_tiff_meta(path, &img,
					map_deflates(data, (size_t)w * (size_t)h * (size_t)channels),
					&(struct facet_image_meta){
						.description = desc,
						.software = "facet " FACET_VERSION,
						.datetime = c->datetime[0] ? c->datetime : NULL,
						.pixel_mm = c->pixel_mm,
					},
					err);
	free(desc);
	if (r == 0)
		facet_file_start_writeback(path);
	return r;
}

/* Maps of a result: 5, or 6 with the normals. */
static int map_count(const struct facet_fit_maps *m)
{
	return m->normal ? 6 : 5;
}

/* Map i of m; masked maps are scattered into frame (npix values, times 3
 * for the normals) first. */
static int write_map_i(const struct map_ctx *c, const struct facet_fit_maps *m, int i, float *frame,
		       struct facet_err *err)
{
	const float *src[] = { m->sigma, m->sigma_err, m->kd, m->ks, m->residual, m->normal };
	size_t npix = (size_t)m->width * (size_t)m->height;
	int ch = i == 5 ? 3 : 1;
	const float *data = src[i];

	if (m->pix && data) {
		facet_fit_maps_scatter(m, data, ch, 0, npix, frame);
		data = frame;
	}
	return write_map(c, &map_specs[i], data, m->width, m->height, ch, err);
}

/* The maps, taken one at a time by the thread that writes the report
 * and, for an unmasked result, by the preview's once the preview is
 * written: the deflate of the maps, the longest part, then runs on both
 * cores whatever the preview costs. Masked maps are full-frame files (NaN
 * outside the stored pixels) scattered into a frame buffer that only the
 * report's thread has (the 5 Mpx memory figure): allocated once for the
 * largest (three channels with normals), on huge pages (3.8 MB of a
 * 612x512 normal map faulted in page by page cost 5-8 ms). */
struct map_queue {
	const struct map_ctx *mc;
	const struct facet_fit_maps *maps;
	atomic_int next;
	int r[6];
	struct facet_err err[6];
};

/* frame: the scatter buffer of masked maps, NULL for unmasked ones. */
static void write_queued_maps(struct map_queue *q, float *frame)
{
	int i;

	while ((i = atomic_fetch_add(&q->next, 1)) < map_count(q->maps))
		q->r[i] = write_map_i(q->mc, q->maps, i, frame, &q->err[i]);
}

/* The first failure in the maps' order. */
static int queued_maps_result(const struct map_queue *q, struct facet_err *err)
{
	for (int i = 0; i < map_count(q->maps); i++)
		if (q->r[i] < 0) {
			if (err)
				*err = q->err[i];
			return q->r[i];
		}
	return 0;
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

static size_t stored(const struct facet_fit_maps *m)
{
	return m->pix ? m->n : (size_t)m->width * (size_t)m->height;
}

static size_t gather(const struct facet_fit_maps *m, enum quantity q, float *buf)
{
	size_t npix = stored(m), n = 0;

	/* stored pixels in frame order: the full-frame order of the sums */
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
	size_t npix = stored(m);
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
		size_t n = gather(m, (enum quantity)q, buf), k = keep_finite(buf, n, buf);
		stat_of_finite(buf, k, dst[q]);
		if (q == Q_SIGMA_DEG)
			out->n_sigma = n;
		if (q == Q_KD)
			out->n_fitted = n;
	}
	free(buf);
	return 0;
}

static json_t *stats_json(const struct facet_fit_maps *m, struct facet_fit_stats *out)
{
	struct facet_fit_stats st;
	json_t *o;

	if (facet_fit_stats_compute(m, &st) < 0)
		return NULL;
	if (out)
		*out = st;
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
			 "model_error %g, residuals ordered along the lobe, or a second, broader lobe "
			 "with F > %g): their roughness is NaN (see model mismatch in docs/fit.md)",
			 100.0 * (double)m->n_status[FACET_PX_MISMATCH] / (double)m->n_fitted,
			 m->n_status[FACET_PX_MISMATCH], m->max_chi2_red, m->model_error, m->max_second_lobe_f);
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

/* Camera identity and exposures: the configured camera and, when the rig
 * was open, what its driver says it is. */
static json_t *camera_json(const struct facet_config *cfg, const struct facet_report_info *info)
{
	const struct facet_camera_cfg *c = &cfg->camera;
	const char *q = strchr(c->device, '?');
	char device[FACET_PATH_MAX];
	json_t *exp = json_array(), *o;

	for (int i = 0; i < c->n_exposures; i++)
		json_array_append_new(exp, json_real(c->exposures_us[i]));
	/* A replay device is "FRAMESET?options": the path alone is a path. */
	snprintf(device, sizeof(device), "%.*s", q ? (int)(q - c->device) : (int)strlen(c->device),
		 c->device);
	o = json_pack("{s:s, s:o, s:o, s:i, s:i, s:i, s:f, s:i, s:o}", "driver", c->driver,
			 "device", jstr(device), "description", jstr(info->camera), "width",
			 c->width, "height", c->height, "bit_depth", c->bit_depth, "gain_db",
			 c->gain_db, "frames_per_exposure", c->frames_per_exposure, "exposures_us",
			 exp);
	if (o && q)
		json_object_set_new(o, "device_options", json_string(q + 1));
	return o;
}

static json_t *report_json(const struct facet_config *cfg, const struct facet_fit_maps *m,
			   const struct facet_report_info *info, const char *config_hash,
			   const char *frameset)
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
			 "config_hash", jstr(config_hash),
			 "config_path", jstr(cfg->path[0] && access(cfg->path, F_OK) == 0 ? cfg->path : NULL),
			 "frameset", jstr(frameset),
			 "width", m->width, "height", m->height,
			 "counts", "pixels", (json_int_t)m->n_pixels, "fitted", (json_int_t)m->n_fitted,
			 "sigma_defined", (json_int_t)m->n_sigma_defined,
			 "nan_reasons", nan_reasons_json(m),
			 "stats", stats_json(m, info->stats_out),
			 "units", "sigma_alpha_deg", "deg", "beta_rms_deg", "deg", "sdq", "1",
			 "k_d", "DN/s", "k_s", "DN/s", "residual_rel", "1",
			 "usable_samples_per_light", per_light_json(cfg, m),
			 "warnings", warnings_json(m, info),
			 "files", files_json(m),
			 "notes", REPORT_NOTES);
}

/* The configuration in force, as facet.conf in the result; its SHA-256
 * is the report's config_hash. */
static int write_config(const char *dir, const struct facet_config *cfg, char hash[65],
			struct facet_err *err)
{
	char path[FACET_PATH_MAX + 64], *text = NULL;
	size_t len = 0;
	FILE *mem = open_memstream(&text, &len);
	int r = mem ? facet_config_dump(cfg, mem) : -ENOMEM;

	if (mem && fclose(mem) != 0 && r == 0)
		r = -ENOMEM;
	if (r < 0) {
		free(text);
		return facet_err_set(err, r, "%s: cannot dump the configuration: %s", dir, strerror(-r));
	}
	facet_sha256_hex(text, len, hash);
	snprintf(path, sizeof(path), "%s/facet.conf", dir);
	r = facet_file_write_new(path, text, len, err);
	free(text);
	return r;
}

/* The frame set the report names (SPEC §6: only paths that exist): one
 * recorded into the result is "frames" (relative to the result directory)
 * when [output] save_frames keeps it, else none; any other by its
 * absolute path. */
static void frameset_ref(const char *dir, const struct facet_config *cfg, const char *frameset,
			 char *out, size_t len)
{
	size_t n = strlen(dir);

	out[0] = '\0';
	if (!frameset || !*frameset)
		return;
	if (!strncmp(frameset, dir, n) && frameset[n] == '/') {
		if (cfg->output.save_frames)
			snprintf(out, len, "%s", frameset + n + 1);
		return;
	}
	if (!realpath(frameset, out))
		out[0] = '\0';
}

static int write_report(const char *dir, const struct facet_config *cfg,
			const struct facet_fit_maps *m, const struct facet_report_info *info,
			struct facet_err *err)
{
	char path[FACET_PATH_MAX + 64], hash[65] = "", frameset[PATH_MAX];
	json_t *root;
	int r;

	if ((r = write_config(dir, cfg, hash, err)) < 0)
		return r;
	frameset_ref(dir, cfg, info->frameset, frameset, sizeof(frameset));
	root = report_json(cfg, m, info, hash, frameset);
	if (!root)
		return facet_err_set(err, -ENOMEM, "%s: cannot build report.json", dir);
	json_object_set_new(root, "facet_version", json_string(FACET_VERSION));
	json_object_set_new(root, "camera", camera_json(cfg, info));
	json_object_set_new(json_object_get(root, "files"), "config", json_string("facet.conf"));
	snprintf(path, sizeof(path), "%s/report.json", dir);
	r = add_acquisition(root, info, err);
	if (r == 0)
		r = facet_json_write_new(path, root, err);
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
		.lo_deg = NAN, .hi_deg = NAN, .pix = m->pix, .n_stored = m->n,
	};

	facet_preview_bench(cfg, bench, sizeof(bench));
	return facet_preview_render(path, m->sigma, m->width, m->height, &pi, err);
}

struct preview_job {
	const char *dir;
	const struct facet_config *cfg;
	const struct facet_fit_maps *maps;
	const struct facet_report_info *info;
	struct map_queue *queue;      /* maps to share once the preview is done, or NULL */
	struct facet_err err;
	int r;
};

static void *preview_thread(void *arg)
{
	struct preview_job *j = arg;
	char path[FACET_PATH_MAX + 64];

	snprintf(path, sizeof(path), "%s/preview.png", j->dir);
	j->r = write_preview(path, j->cfg, j->maps, j->info, &j->err);
	if (j->r == 0)
		facet_file_start_writeback(path);
	if (j->queue)
		write_queued_maps(j->queue, NULL);
	return NULL;
}

/* The preview (cairo drawing and PNG encoding) is drawn on a thread of
 * its own while this one writes the report and the maps (unmasked maps
 * are shared with the preview's thread once it is done: map_queue); all
 * of them only read the maps. The first error in the order maps,
 * preview, report is the one reported. */
int facet_output_write(const char *dir, const struct facet_config *cfg,
		       const struct facet_fit_maps *maps, const struct facet_report_info *info,
		       struct facet_err *err)
{
	struct preview_job job = { .dir = dir, .cfg = cfg, .maps = maps, .info = info };
	struct map_ctx mc;
	struct map_queue q = { .mc = &mc, .maps = maps };
	struct facet_err err_report = { 0 };
	size_t npix = (size_t)maps->width * (size_t)maps->height;
	float *frame = NULL;
	pthread_t tid;
	bool threaded;
	int r, r_report;

	if (!maps || !maps->sigma || !maps->status || maps->width <= 0 || maps->height <= 0)
		return facet_err_set(err, -EINVAL, "%s: no fit maps to write", dir);
	map_ctx_init(&mc, dir, cfg, info);
	atomic_init(&q.next, 0);
	if (!maps->pix)
		job.queue = &q;
	else if (!(frame = facet_alloc_huge(npix * (maps->normal ? 3 : 1) * sizeof(float))))
		return facet_err_set(err, -ENOMEM, "%s: out of memory", dir);
	threaded = pthread_create(&tid, NULL, preview_thread, &job) == 0;
	r_report = write_report(dir, cfg, maps, info, &err_report);
	write_queued_maps(&q, frame);
	if (!threaded)
		preview_thread(&job);
	else
		pthread_join(tid, NULL);
	free(frame);
	r = queued_maps_result(&q, err);
	if (r < 0)
		return r;
	if (job.r < 0) {
		if (err)
			*err = job.err;
		return job.r;
	}
	if (r_report < 0 && err)
		*err = err_report;
	return r_report;
}
