/* Outputs of one measurement (SPEC §6): statistics, report.json, float32
 * TIFF maps and the preview. */
#include "io/output.h"

#include <errno.h>
#include <fcntl.h>
#include <jansson.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <limits.h>
#include <unistd.h>

#include <openssl/evp.h>

#include "common/version.h"
#include "io/colormap.h"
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

/* ---- preview ------------------------------------------------------------- */

struct canvas {
	uint8_t *rgb;
	int w, h, s;      /* s: font and line scale */
};

static void put(struct canvas *c, int x, int y, const uint8_t col[3])
{
	if (x >= 0 && y >= 0 && x < c->w && y < c->h)
		memcpy(c->rgb + 3 * ((size_t)y * (size_t)c->w + (size_t)x), col, 3);
}

static void rect(struct canvas *c, int x0, int y0, int w, int h, const uint8_t col[3])
{
	for (int y = y0; y < y0 + h; y++)
		for (int x = x0; x < x0 + w; x++)
			put(c, x, y, col);
}

/* p02..p98 of the finite values, widened when the map is (nearly) flat. */
static void auto_range(const float *sigma_rad, size_t n, double *lo, double *hi)
{
	float *a = malloc((n ? n : 1) * sizeof(float));
	size_t m = 0;

	*lo = 0;
	*hi = 1;
	if (!a)
		return;
	for (size_t i = 0; i < n; i++)
		if (isfinite(sigma_rad[i]))
			a[m++] = (float)(sigma_rad[i] * RAD2DEG);
	if (m > 0) {
		*lo = percentile(a, m, 0.02);
		*hi = percentile(a, m, 0.98);
	}
	free(a);
	if (!(*hi - *lo > 1e-6 * fmax(1.0, fabs(*hi)))) {
		double mid = 0.5 * (*lo + *hi);
		*lo = mid - 0.5;
		*hi = mid + 0.5;
	}
}

static double nice_step(double range)
{
	double raw = range / 5, mag = pow(10, floor(log10(raw))), f = raw / mag;
	return (f < 1.5 ? 1 : f < 3 ? 2 : f < 7 ? 5 : 10) * mag;
}

static void tick_label(double v, double step, char *buf, size_t size)
{
	int dec = step >= 1 ? 0 : (int)ceil(-log10(step) - 1e-9);
	if (fabs(v) < 0.5 * step * 1e-6)
		v = 0; /* no "-0" */
	snprintf(buf, size, "%.*f", dec > 6 ? 6 : dec, v);
}

struct legend {
	double lo, hi, step, first;
	int n_ticks, x0, bar_w, bar_top, bar_bot, label_w;
};

static void legend_plan(struct legend *L, int scale)
{
	char buf[32];

	L->step = nice_step(L->hi - L->lo);
	L->first = ceil(L->lo / L->step - 1e-9) * L->step;
	L->n_ticks = 0;
	L->label_w = facet_font_width("sigma", scale);
	for (double v = L->first; v <= L->hi + 1e-9 * L->step && L->n_ticks < 40; v += L->step) {
		tick_label(v, L->step, buf, sizeof(buf));
		int wl = facet_font_width(buf, scale);
		L->label_w = wl > L->label_w ? wl : L->label_w;
		L->n_ticks++;
	}
	L->bar_w = 14 * scale;
}

static int legend_width(const struct legend *L, int s)
{
	int ticks = L->bar_w + 4 * s + 3 * s + L->label_w;
	int title = facet_font_width("not fitted", s) + 12 * s;
	return 12 * s + (ticks > title ? ticks : title) + 8 * s;
}

static void draw_legend(struct canvas *c, struct legend *L)
{
	static const uint8_t black[3] = { 0, 0, 0 };
	int s = c->s, x = L->x0, bh = L->bar_bot - L->bar_top;
	uint8_t col[3];
	char buf[32];

	facet_font_draw(c->rgb, c->w, c->h, x, 6 * s, s, "sigma", black);
	facet_font_draw(c->rgb, c->w, c->h, x, 16 * s, s, "[deg]", black);
	for (int y = L->bar_top; y <= L->bar_bot; y++) {
		facet_viridis((double)(L->bar_bot - y) / bh, col);
		rect(c, x, y, L->bar_w, 1, col);
	}
	for (int i = 0; i < L->n_ticks; i++) {
		double v = L->first + i * L->step;
		int y = L->bar_bot - (int)lrint((v - L->lo) / (L->hi - L->lo) * bh);
		rect(c, x + L->bar_w, y - (s - 1) / 2, 4 * s, s, black);
		tick_label(v, L->step, buf, sizeof(buf));
		facet_font_draw(c->rgb, c->w, c->h, x + L->bar_w + 7 * s, y - 3 * s, s, buf, black);
	}
	/* the "not fitted" swatch, below the bar */
	int ys = L->bar_bot + 10 * s;
	rect(c, x, ys, 8 * s, 8 * s, facet_nan_grey);
	facet_font_draw(c->rgb, c->w, c->h, x + 11 * s, ys, s, "not fitted", black);
}

static void draw_map(struct canvas *c, const float *sigma_rad, int w, int h, double lo, double hi)
{
	uint8_t col[3];

	for (int y = 0; y < h; y++)
		for (int x = 0; x < w; x++) {
			double deg = sigma_rad[(size_t)y * (size_t)w + (size_t)x] * RAD2DEG;
			facet_viridis(isfinite(deg) ? (deg - lo) / (hi - lo) : NAN, col);
			put(c, x, y, col);
		}
}

int facet_preview_write(const char *path, const float *sigma_rad, int w, int h, double lo_deg,
			double hi_deg, struct facet_err *err)
{
	struct legend L = { .lo = lo_deg, .hi = hi_deg };
	struct canvas c;
	int r;

	if (w <= 0 || h <= 0 || w > 65536 || h > 65536)
		return facet_err_set(err, -EINVAL, "%s: bad preview size %dx%d", path, w, h);
	if (!isfinite(lo_deg) || !isfinite(hi_deg) || !(hi_deg > lo_deg))
		auto_range(sigma_rad, (size_t)w * (size_t)h, &L.lo, &L.hi);
	c.s = h >= 900 ? 3 : h >= 360 ? 2 : 1; /* legend stays legible on big sensors */
	legend_plan(&L, c.s);
	L.x0 = w + 12 * c.s;
	c.w = w + legend_width(&L, c.s);
	c.h = h > 150 * c.s ? h : 150 * c.s;
	L.bar_top = 30 * c.s;
	L.bar_bot = c.h - 26 * c.s;
	c.rgb = malloc((size_t)c.w * (size_t)c.h * 3);
	if (!c.rgb)
		return facet_err_set(err, -ENOMEM, "%s: out of memory", path);
	memset(c.rgb, 255, (size_t)c.w * (size_t)c.h * 3);
	draw_map(&c, sigma_rad, w, h, L.lo, L.hi);
	draw_legend(&c, &L);
	r = facet_image_write_png_rgb(path, c.w, c.h, c.rgb, err);
	free(c.rgb);
	return r;
}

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
	r = facet_image_write_tiff_meta(path, &img, true,
					&(struct facet_image_meta){
						.description = desc,
						.software = "facet " FACET_VERSION,
						.datetime = c->datetime[0] ? c->datetime : NULL,
						.pixel_mm = c->pixel_mm,
					},
					err);
	free(desc);
	return r;
}

static int write_maps(const struct map_ctx *c, const struct facet_fit_maps *m, struct facet_err *err)
{
	int w = m->width, h = m->height, r;

	if ((r = write_map(c, &map_specs[0], m->sigma, w, h, 1, err)) < 0 ||
	    (r = write_map(c, &map_specs[1], m->sigma_err, w, h, 1, err)) < 0 ||
	    (r = write_map(c, &map_specs[2], m->kd, w, h, 1, err)) < 0 ||
	    (r = write_map(c, &map_specs[3], m->ks, w, h, 1, err)) < 0 ||
	    (r = write_map(c, &map_specs[4], m->residual, w, h, 1, err)) < 0)
		return r;
	return m->normal ? write_map(c, &map_specs[5], m->normal, w, h, 3, err) : 0;
}

/* ---- report.json --------------------------------------------------------- */

#define REPORT_NOTES \
	"sigma_alpha is the Torrance-Sparrow facet-slope parameter fitted per pixel; " \
	"beta_rms_deg is the RMS facet tilt of that model and sdq = tan(beta_rms) is an " \
	"approximation of ISO 25178 Sdq derived from the reflectance model, not a " \
	"profilometer reading. k_d and k_s are in DN/s of the merged signal (camera scale " \
	"included). Statistics are over fitted pixels inside the ROI and mask; maps are " \
	"float32 TIFF, angles in radians, NaN where not fitted."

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

enum quantity { Q_SIGMA_DEG, Q_BETA_RMS_DEG, Q_SDQ, Q_KD, Q_KS, Q_RESIDUAL, Q_COUNT };

static const char *const q_names[Q_COUNT] = {
	"sigma_alpha_deg", "beta_rms_deg", "sdq", "k_d", "k_s", "residual_rel",
};

static float quantity(const struct facet_fit_maps *m, enum quantity q, size_t p)
{
	double s = m->sigma[p];

	switch (q) {
	case Q_SIGMA_DEG:
		return (float)(s * RAD2DEG);
	case Q_BETA_RMS_DEG:
		return (float)(facet_beta_rms(s) * RAD2DEG);
	case Q_SDQ:
		return (float)facet_sdq(s);
	case Q_KD:
		return m->kd[p];
	case Q_KS:
		return m->ks[p];
	default:
		return m->residual[p];
	}
}

/* Every quantity over the pixels with a fitted sigma. */
static json_t *stats_json(const struct facet_fit_maps *m)
{
	size_t npix = (size_t)m->width * (size_t)m->height, n;
	float *buf = malloc(npix * sizeof(float));
	json_t *o = json_object();
	struct facet_stat st;

	if (!buf || !o) {
		free(buf);
		json_decref(o);
		return NULL;
	}
	for (int q = 0; q < Q_COUNT; q++) {
		n = 0;
		for (size_t p = 0; p < npix; p++)
			if (isfinite(m->sigma[p]))
				buf[n++] = quantity(m, (enum quantity)q, p);
		facet_stat_compute(buf, n, &st);
		json_object_set_new(o, q_names[q], stat_json(&st, n));
	}
	free(buf);
	return o;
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
	char buf[160];

	for (size_t i = 0; a && info->warnings && i < info->n_warnings; i++)
		json_array_append_new(a, json_string(info->warnings[i]));
	if (a && m->n_pixels > 0 && 2 * m->n_fitted < m->n_pixels) {
		snprintf(buf, sizeof(buf), "only %zu of %zu pixels (%.1f%%) could be fitted",
			 m->n_fitted, m->n_pixels, 100.0 * (double)m->n_fitted / (double)m->n_pixels);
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
			 "s:{s:I,s:I},s:o,s:{s:s,s:s,s:s,s:s,s:s,s:s},s:o,s:o,s:o,s:s}",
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
			 "stats", stats_json(m),
			 "units", "sigma_alpha_deg", "deg", "beta_rms_deg", "deg", "sdq", "1",
			 "k_d", "DN/s", "k_s", "DN/s", "residual_rel", "1",
			 "usable_samples_per_light", per_light_json(cfg, m),
			 "warnings", warnings_json(m, info),
			 "files", files_json(m),
			 "notes", REPORT_NOTES);
}

/* A new file in the (still temporary) result directory, fsync'd. */
static int write_file_synced(const char *path, const char *data, size_t len, struct facet_err *err)
{
	int fd = open(path, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0666), e = 0;

	if (fd < 0)
		return facet_err_set(err, -errno, "%s: cannot create: %s", path, strerror(errno));
	for (size_t off = 0; off < len && !e;) {
		ssize_t n = write(fd, data + off, len - off);
		if (n < 0 && errno != EINTR)
			e = errno;
		else if (n > 0)
			off += (size_t)n;
	}
	if (!e && fsync(fd) != 0)
		e = errno;
	if (close(fd) != 0 && !e)
		e = errno;
	if (e) {
		unlink(path);
		return facet_err_set(err, -e, "%s: cannot write: %s", path, strerror(e));
	}
	return 0;
}

/* The configuration in force, as facet.conf in the result; its SHA-256
 * is the report's config_hash. */
static int write_config(const char *dir, const struct facet_config *cfg, char hash[65],
			struct facet_err *err)
{
	char path[FACET_PATH_MAX + 64], *text = NULL;
	unsigned char md[EVP_MAX_MD_SIZE];
	unsigned int mdlen = 0;
	size_t len = 0;
	FILE *mem = open_memstream(&text, &len);
	int r = mem ? facet_config_dump(cfg, mem) : -ENOMEM;

	if (mem && fclose(mem) != 0 && r == 0)
		r = -ENOMEM;
	if (r == 0 && !EVP_Digest(text, len, md, &mdlen, EVP_sha256(), NULL))
		r = -ENOMEM;
	if (r < 0) {
		free(text);
		return facet_err_set(err, r, "%s: cannot dump the configuration: %s", dir, strerror(-r));
	}
	for (unsigned int i = 0; i < mdlen && i < 32; i++)
		snprintf(hash + 2 * i, 3, "%02x", md[i]);
	snprintf(path, sizeof(path), "%s/facet.conf", dir);
	r = write_file_synced(path, text, len, err);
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
		r = facet_json_write_atomic(path, root, err);
	json_decref(root);
	return r;
}

int facet_output_write(const char *dir, const struct facet_config *cfg,
		       const struct facet_fit_maps *maps, const struct facet_report_info *info,
		       struct facet_err *err)
{
	char path[FACET_PATH_MAX + 64];
	int r;

	struct map_ctx mc;

	if (!maps || !maps->sigma || maps->width <= 0 || maps->height <= 0)
		return facet_err_set(err, -EINVAL, "%s: no fit maps to write", dir);
	map_ctx_init(&mc, dir, cfg, info);
	if ((r = write_maps(&mc, maps, err)) < 0)
		return r;
	snprintf(path, sizeof(path), "%s/preview.png", dir);
	if ((r = facet_preview_write(path, maps->sigma, maps->width, maps->height, NAN, NAN, err)) < 0)
		return r;
	return write_report(dir, cfg, maps, info, err);
}
