/* libcamera camera driver, C side, over the shim of drivers/libcamera_shim.h.
 *
 * libcamera applies controls several frames after the request that carried
 * them, so the exposure a frame was taken with is read from its metadata:
 * a frame is accepted only when metadata ExposureTime (and AnalogueGain)
 * match what facet asked for, within the sensor's quantisation (the larger
 * of LC_EXPOSURE_TOL_REL and LC_EXPOSURE_TOL_US; gains within
 * LC_GAIN_TOL_REL). Earlier frames are given back and counted
 * (facet_libcamera_rejected()). The frame reports the exposure and gain
 * from its metadata, not the requested ones.
 *
 * Timestamps: libcamera documents SensorTimestamp as the start of exposure
 * on CLOCK_BOOTTIME; some pipelines give the V4L2 start-of-frame stamp on
 * CLOCK_MONOTONIC instead. The stamp is moved to CLOCK_MONOTONIC
 * (BOOTTIME - MONOTONIC subtracted: zero unless the machine suspended) and
 * ts_start_ns is the earliest the exposure can have begun (stamp minus one
 * exposure), ts_end_ns the latest it can have ended (stamp plus one): both
 * readings of the stamp fall inside, so a frame is never taken as exposed
 * later than it was.
 *
 * Formats: raw Rn (mono) and S{RGGB,GRBG,GBRG,BGGR}n, n = 8, 10, 12, 16,
 * unpacked (16-bit LE, LSB-aligned) or MIPI CSI-2 packed (_CSI2P: RAW10 =
 * 4 pixels in 5 bytes, RAW12 = 2 in 3). Bayer -> luminance by
 * facet_bayer_to_luminance(): (R + 2G + B) / 4 for every Bayer order. */
#include "common/clock.h"
#include "common/module.h"
#include "drivers/libcamera_shim.h"

#if defined(FACET_HAVE_LIBCAMERA) && FACET_HAVE_LIBCAMERA

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define LC_EXPOSURE_TOL_REL 0.02
#define LC_EXPOSURE_TOL_US 25.0
#define LC_GAIN_TOL_REL 0.02

struct lc_layout {
	bool bayer;
	int bit_depth;
	bool packed;
};

struct lc_cam {
	const struct facet_lc_shim_ops *so;
	void *shim;
	char id[FACET_PATH_MAX];
	struct facet_lc_limits lim;
	struct facet_lc_format fmt;
	struct lc_layout lay;
	bool configured, streaming;
	double want_exposure_us, want_gain;   /* gain linear */
	uint16_t *pixels, *raw;
	uint64_t rejected;
	char desc[256];
};

static const struct facet_lc_shim_ops *current_shim;

void facet_libcamera_shim_set(const struct facet_lc_shim_ops *ops)
{
	current_shim = ops;
}

uint64_t facet_libcamera_rejected(void *priv)
{
	return priv ? ((struct lc_cam *)priv)->rejected : 0;
}

static int shim_fail(struct lc_cam *c, int r, const char *msg, struct facet_err *err)
{
	if (r == -ENODEV)
		return facet_err_set(err, r, "libcamera %.200s: device disappeared", c->id);
	return facet_err_set(err, r, "libcamera %.200s: %s", c->id, msg[0] ? msg : strerror(-r));
}

/* "SRGGB10_CSI2P" -> bayer, 10 bits, packed. */
static int parse_layout(const char *name, struct lc_layout *l)
{
	const char *p = name;
	static const char *const orders[] = { "SRGGB", "SGRBG", "SGBRG", "SBGGR" };
	l->bayer = false;
	for (size_t i = 0; i < 4; i++) {
		if (!strncmp(p, orders[i], 5)) {
			l->bayer = true;
			p += 5;
		}
	}
	if (!l->bayer) {
		if (*p != 'R')
			return -ENOTSUP;
		p++;
	}
	if (!strncmp(p, "8", 1) && (p[1] == '\0'))
		l->bit_depth = 8;
	else if (!strncmp(p, "10", 2) || !strncmp(p, "12", 2) || !strncmp(p, "16", 2))
		l->bit_depth = (p[0] - '0') * 10 + (p[1] - '0');
	else
		return -ENOTSUP;
	p += l->bit_depth == 8 ? 1 : 2;
	l->packed = !strcmp(p, "_CSI2P");
	if (!l->packed && *p)
		return -ENOTSUP;
	if (l->packed && l->bit_depth != 10 && l->bit_depth != 12)
		return -ENOTSUP;
	return 0;
}

/* Bytes a line of w pixels needs in this layout. */
static size_t line_bytes(const struct lc_layout *l, int w)
{
	size_t n = (size_t)w;
	if (!l->packed)
		return n * (l->bit_depth == 8 ? 1 : 2);
	return l->bit_depth == 10 ? (n + 3) / 4 * 5 : (n + 1) / 2 * 3;
}

static void unpack_line(const struct lc_layout *l, const uint8_t *s, int w, uint16_t *d)
{
	uint16_t mask = (uint16_t)((1u << l->bit_depth) - 1u);
	if (!l->packed && l->bit_depth == 8) {
		for (int x = 0; x < w; x++)
			d[x] = s[x];
	} else if (!l->packed) {
		for (int x = 0; x < w; x++)
			d[x] = (uint16_t)((s[2 * x] | (s[2 * x + 1] << 8)) & mask);
	} else if (l->bit_depth == 10) {
		for (int x = 0; x < w; x++) {
			const uint8_t *g = s + (size_t)(x / 4) * 5;
			int k = x % 4;
			d[x] = (uint16_t)((g[k] << 2) | ((g[4] >> (2 * k)) & 3));
		}
	} else {
		for (int x = 0; x < w; x++) {
			const uint8_t *g = s + (size_t)(x / 2) * 3;
			d[x] = (uint16_t)(x % 2 ? (g[1] << 4) | (g[2] >> 4) : (g[0] << 4) | (g[2] & 15));
		}
	}
}

static void lc_close(void *priv);

static int lc_open(const struct facet_config *cfg, void **priv, struct facet_err *err)
{
	char msg[256] = "";
	struct lc_cam *c;
	const void *so;
	int r;

	*priv = NULL;
	if (!cfg->camera.device[0])
		return facet_err_set(err, -EINVAL, "camera: device: required for the libcamera "
				     "driver (a libcamera camera id, see `cam -l`)");
	c = calloc(1, sizeof(*c));
	if (!c)
		return facet_err_set(err, -ENOMEM, "libcamera: out of memory");
	if (current_shim) {
		c->so = current_shim;
	} else if ((r = facet_module_sym("facet-libcamera", "facet_lc_shim_libcamera",
					  "camera driver libcamera", &so, err)) < 0) {
		free(c);
		return r;
	} else {
		c->so = so;
	}
	snprintf(c->id, sizeof(c->id), "%s", cfg->camera.device);
	if ((r = c->so->open(c->id, &c->shim, msg, sizeof(msg))) < 0) {
		/* ENODEV here is "no such camera", not "disappeared" */
		r = facet_err_set(err, r, "libcamera %.200s: %s", c->id, msg[0] ? msg : strerror(-r));
		free(c);
		return r;
	}
	if ((r = c->so->limits(c->shim, &c->lim)) < 0) {
		lc_close(c);
		return facet_err_set(err, r, "libcamera %.200s: cannot read its controls", c->id);
	}
	snprintf(c->desc, sizeof(c->desc), "libcamera %.200s", c->so->describe(c->shim));
	*priv = c;
	return 0;
}

static int lc_query(void *priv, struct facet_camera_caps *caps)
{
	struct lc_cam *c = priv;
	memset(caps, 0, sizeof(*caps));
	caps->min_width = c->lim.min_width;
	caps->max_width = c->lim.max_width;
	caps->min_height = c->lim.min_height;
	caps->max_height = c->lim.max_height;
	caps->has_exposure = c->lim.has_exposure;
	caps->min_exposure_us = (double)c->lim.min_exposure_us;
	caps->max_exposure_us = (double)c->lim.max_exposure_us;
	caps->has_gain = c->lim.has_gain;
	if (c->lim.has_gain && c->lim.min_gain > 0) {
		caps->min_gain_db = 20.0 * log10(c->lim.min_gain);
		caps->max_gain_db = 20.0 * log10(c->lim.max_gain);
	}
	/* ts_start_ns bounds the first row's exposure start from below, and
	 * every frame reports the exposure it was taken with (metadata). */
	caps->timestamps = FACET_TS_START;
	caps->exposure_metadata = true;
	caps->control_latency_frames = 0;
	if (c->lim.offers_mono)
		caps->formats |= (1u << FACET_PIXFMT_MONO8) | (1u << FACET_PIXFMT_MONO16);
	if (c->lim.offers_bayer)
		caps->formats |= (1u << FACET_PIXFMT_BAYER_RGGB8) | (1u << FACET_PIXFMT_BAYER_RGGB16);
	return 0;
}

static int check_controls(struct lc_cam *c, double exposure_us, double gain_db,
			  struct facet_err *err)
{
	if (!c->lim.has_exposure)
		return facet_err_set(err, -ENOTSUP, "libcamera %.200s: exposure %g us: the camera "
				     "has no ExposureTime control", c->id, exposure_us);
	if (!c->lim.has_gain && fabs(gain_db) > 1e-9)
		return facet_err_set(err, -ENOTSUP, "libcamera %.200s: gain %g dB: the camera has "
				     "no AnalogueGain control", c->id, gain_db);
	if (exposure_us < (double)c->lim.min_exposure_us ||
	    exposure_us > (double)c->lim.max_exposure_us)
		return facet_err_set(err, -ERANGE, "libcamera %.200s: exposure %g us: must be "
				     "between %lld and %lld us", c->id, exposure_us,
				     (long long)c->lim.min_exposure_us,
				     (long long)c->lim.max_exposure_us);
	return 0;
}

static int lc_configure(void *priv, struct facet_camera_settings *s, struct facet_err *err)
{
	struct lc_cam *c = priv;
	char msg[256] = "";
	int r;

	if (c->streaming)
		return facet_err_set(err, -EBUSY, "libcamera %.200s: configure while streaming", c->id);
	if ((r = check_controls(c, s->exposure_us, s->gain_db, err)) < 0)
		return r;
	memset(&c->fmt, 0, sizeof(c->fmt));
	c->fmt.width = s->width;
	c->fmt.height = s->height;
	c->fmt.mono = s->format == FACET_PIXFMT_MONO8 || s->format == FACET_PIXFMT_MONO16;
	c->fmt.bit_depth = s->bit_depth;
	if ((r = c->so->configure(c->shim, &c->fmt, msg, sizeof(msg))) < 0)
		return shim_fail(c, r, msg, err);
	if (parse_layout(c->fmt.name, &c->lay) < 0 || c->lay.bayer == c->fmt.mono)
		return facet_err_set(err, -ENOTSUP, "libcamera %.200s: camera chose format %s, "
				     "which facet cannot read as %s", c->id, c->fmt.name,
				     c->fmt.mono ? "mono" : "bayer");
	if (c->fmt.width < (c->lay.bayer ? 2 : 1) || c->fmt.height < (c->lay.bayer ? 2 : 1) ||
	    c->fmt.stride < line_bytes(&c->lay, c->fmt.width))
		return facet_err_set(err, -EINVAL, "libcamera %.200s: camera set an unusable "
				     "layout %dx%d stride %u (%s)", c->id, c->fmt.width,
				     c->fmt.height, c->fmt.stride, c->fmt.name);
	size_t npix = (size_t)c->fmt.width * (size_t)c->fmt.height;
	free(c->pixels);
	free(c->raw);
	c->pixels = malloc(npix * sizeof(uint16_t));
	c->raw = c->lay.bayer ? malloc(npix * sizeof(uint16_t)) : NULL;
	if (!c->pixels || (c->lay.bayer && !c->raw))
		return facet_err_set(err, -ENOMEM, "libcamera %.200s: out of memory", c->id);
	s->width = c->fmt.width;
	s->height = c->fmt.height;
	s->bit_depth = c->lay.bit_depth;
	s->format = c->lay.bayer ? (c->lay.bit_depth == 8 ? FACET_PIXFMT_BAYER_RGGB8
							  : FACET_PIXFMT_BAYER_RGGB16)
				 : (c->lay.bit_depth == 8 ? FACET_PIXFMT_MONO8 : FACET_PIXFMT_MONO16);
	c->want_exposure_us = s->exposure_us;
	c->want_gain = pow(10.0, s->gain_db / 20.0);
	c->configured = true;
	snprintf(c->desc, sizeof(c->desc), "libcamera %.150s, %s %dx%d",
		 c->so->describe(c->shim), c->fmt.name, c->fmt.width, c->fmt.height);
	return 0;
}

static int lc_set_exposure(void *priv, double exposure_us, double gain_db, struct facet_err *err)
{
	struct lc_cam *c = priv;
	int r = check_controls(c, exposure_us, gain_db, err);
	if (r < 0)
		return r;
	/* carried by every request queued from now on; frames are accepted
	 * once their metadata shows it */
	c->want_exposure_us = exposure_us;
	c->want_gain = pow(10.0, gain_db / 20.0);
	return 0;
}

static int lc_start(void *priv, struct facet_err *err)
{
	struct lc_cam *c = priv;
	char msg[256] = "";
	int r;
	if (!c->configured)
		return facet_err_set(err, -EINVAL, "libcamera %.200s: start before configure", c->id);
	if (c->streaming)
		return 0;
	if ((r = c->so->start(c->shim, c->want_exposure_us, c->want_gain, msg, sizeof(msg))) < 0)
		return shim_fail(c, r, msg, err);
	c->streaming = true;
	return 0;
}

static bool exposure_matches(const struct lc_cam *c, const struct facet_lc_frame *f)
{
	double tol = fmax(LC_EXPOSURE_TOL_REL * c->want_exposure_us, LC_EXPOSURE_TOL_US);
	if (f->exposure_us < 0)
		return false;   /* without metadata there is no telling */
	if (fabs(f->exposure_us - c->want_exposure_us) > tol)
		return false;
	if (c->lim.has_gain && f->gain > 0 &&
	    fabs(f->gain - c->want_gain) > LC_GAIN_TOL_REL * c->want_gain)
		return false;
	return true;
}

static void fill_frame(struct lc_cam *c, const struct facet_lc_frame *lf, struct facet_frame *f)
{
	f->sequence = lf->sequence;
	f->exposure_us = lf->exposure_us;
	f->gain_db = lf->gain > 0 ? 20.0 * log10(lf->gain) : 20.0 * log10(c->want_gain);
	f->width = c->fmt.width;
	f->height = c->fmt.height;
	if (lf->sensor_ts_ns >= 0) {
		int64_t boot_minus_mono = facet_clock_ns(CLOCK_BOOTTIME) - facet_mono_ns();
		int64_t ts = lf->sensor_ts_ns - (boot_minus_mono > 0 ? boot_minus_mono : 0);
		int64_t exp_ns = (int64_t)llround(lf->exposure_us * 1000.0);
		f->ts_start_ns = ts - exp_ns;
		f->ts_end_ns = ts + exp_ns;
	}
	if (!lf->ok || !lf->data ||
	    lf->bytes < (size_t)c->fmt.stride * (size_t)(c->fmt.height - 1) +
			line_bytes(&c->lay, c->fmt.width)) {
		f->status = FACET_FRAME_INCOMPLETE;
		return;
	}
	uint16_t *out = c->lay.bayer ? c->raw : c->pixels;
	for (int y = 0; y < c->fmt.height; y++)
		unpack_line(&c->lay, lf->data + (size_t)y * c->fmt.stride, c->fmt.width,
			    out + (size_t)y * (size_t)c->fmt.width);
	if (c->lay.bayer)
		facet_bayer_to_luminance(c->raw, c->fmt.width, c->fmt.height, c->pixels);
	f->pixels = c->pixels;
	f->status = FACET_FRAME_OK;
}

/* Timed out. If every frame lacked ExposureTime metadata, waiting longer
 * will not help: say why instead of timing out again and again. */
static int no_metadata_error(const struct lc_cam *c, unsigned seen, unsigned no_metadata,
			     struct facet_err *err)
{
	if (seen > 0 && no_metadata == seen)
		return facet_err_set(err, -ENOTSUP, "libcamera %.200s: frames carry no ExposureTime "
				     "metadata, so facet cannot tell which exposure they had",
				     c->id);
	return 0;   /* FACET_FRAME_TIMEOUT */
}

static int lc_get_frame(void *priv, int timeout_ms, struct facet_frame *f, struct facet_err *err)
{
	struct lc_cam *c = priv;
	int64_t deadline = facet_mono_ns() + (int64_t)(timeout_ms > 0 ? timeout_ms : 0) * 1000000;
	char msg[256] = "";
	unsigned no_metadata = 0, seen = 0;

	memset(f, 0, sizeof(*f));
	f->status = FACET_FRAME_TIMEOUT;
	f->ts_start_ns = f->ts_end_ns = -1;
	f->light = -2;
	if (!c->streaming)
		return facet_err_set(err, -EINVAL, "libcamera %.200s: get_frame while not streaming",
				     c->id);
	for (;;) {
		struct facet_lc_frame lf;
		int64_t left = deadline - facet_mono_ns();
		int r = c->so->wait(c->shim, left > 0 ? (int)((left + 999999) / 1000000) : 0, &lf, msg,
				    sizeof(msg));
		if (r == -ETIMEDOUT)
			return no_metadata_error(c, seen, no_metadata, err);
		if (r < 0)
			return shim_fail(c, r, msg, err);
		seen++;
		if (lf.ok && lf.exposure_us < 0)
			no_metadata++;
		bool use = !lf.ok || exposure_matches(c, &lf);
		if (use)
			fill_frame(c, &lf, f);
		else
			c->rejected++;
		r = c->so->requeue(c->shim, lf.request, c->want_exposure_us, c->want_gain, msg,
				   sizeof(msg));
		if (r < 0)
			return shim_fail(c, r, msg, err);
		if (use)
			return 0;
		if (left <= 0)
			return no_metadata_error(c, seen, no_metadata, err);
	}
}

static int lc_stop(void *priv)
{
	struct lc_cam *c = priv;
	if (!c->streaming)
		return 0;
	c->streaming = false;
	return c->so->stop(c->shim);
}

static void lc_close(void *priv)
{
	struct lc_cam *c = priv;
	if (!c)
		return;
	lc_stop(c);
	c->so->close(c->shim);
	free(c->pixels);
	free(c->raw);
	free(c);
}

static const char *lc_describe(void *priv)
{
	return ((struct lc_cam *)priv)->desc;
}

const struct facet_camera_ops facet_camera_libcamera_ops = {
	.name = "libcamera",
	.open = lc_open,
	.query = lc_query,
	.configure = lc_configure,
	.set_exposure = lc_set_exposure,
	.start = lc_start,
	.get_frame = lc_get_frame,
	.trigger = NULL,
	.stop = lc_stop,
	.close = lc_close,
	.stats = NULL,
	.describe = lc_describe,
};

#endif /* FACET_HAVE_LIBCAMERA */
