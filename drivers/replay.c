/* "replay" camera: a frame set (SPEC §5) served as if it were a camera.
 *
 * Each frame is chosen by the LED that is on at exposure time (read from
 * the sim light driver) and the exposure then in force, never by the
 * order of requests: a sequencer that reads a frame while the wrong LED is
 * on gets that LED's image, exactly as on the bench. Options on the device
 * path emulate a real camera, e.g. "/data/set?latency=2&drop=0.05":
 *   latency=N      frames in flight: a frame delivered shows the state of
 *                  N exposures ago (buffers + sensor pipeline)
 *   period_ms=X    frame period (free-running rate); 0 = as fast as asked
 *   drop=P         probability a frame is lost (a sequence-number gap)
 *   incomplete=P   probability a frame is delivered short (unusable)
 *   jitter_us=X    timestamp noise, uniform in [-X, +X]
 *   stall_after=N  after N exposures the camera stops sending (timeouts)
 *   timestamps=0   no exposure-start timestamps (caps say untrustworthy)
 *   light=0        do not report the LED state in frames (like hardware)
 *   seed=N         random seed (default 1): runs are reproducible */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "common/clock.h"
#include "common/parse.h"
#include "drivers/camera.h"
#include "drivers/light.h"
#include "io/frameset.h"
#include "io/image.h"

#define REPLAY_MAX_LATENCY 64

struct replay_opts {
	long latency;
	double period_ms;
	double drop, incomplete;
	double jitter_us;
	long stall_after;            /* 0 = never */
	bool timestamps, report_light;
	unsigned long long seed;
};

/* One exposure that happened and is still in the pipeline. */
struct replay_event {
	uint64_t sequence;
	int light;                   /* -1 all off */
	double exposure_us;
	int64_t t_ns;                /* true exposure start */
};

struct replay {
	struct replay_opts opt;
	char dir[FACET_PATH_MAX];
	char text[FACET_PATH_MAX + 32];
	struct facet_frameset *fs;
	int *frame_light;            /* per frame: config light index, -1 dark */
	uint16_t **cache;            /* per frame: pixels, loaded on first use */
	unsigned *repeat;            /* per frame group key: times served */
	uint16_t *out;               /* the buffer handed out */
	double black_level;
	int n_lights;
	double exposure_us, gain_db;
	bool streaming;
	struct replay_event fifo[REPLAY_MAX_LATENCY + 1];
	int fifo_n;
	uint64_t next_seq;
	long events;
	int64_t last_event_ns;
	unsigned long long rng;
};

static void sleep_until_ns(int64_t t)
{
	struct timespec ts = { .tv_sec = t / 1000000000, .tv_nsec = t % 1000000000 };
	while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR)
		;
}

/* splitmix64: small, seedable, good enough for emulated faults. */
static double rand01(struct replay *r)
{
	uint64_t z = (r->rng += 0x9e3779b97f4a7c15ULL);
	z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
	z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
	z ^= z >> 31;
	return (double)(z >> 11) / 9007199254740992.0;
}

static int parse_prob(const char *v, double *out)
{
	if (facet_parse_double(v, out) < 0 || *out < 0 || *out >= 1)
		return -EINVAL;
	return 0;
}

static int parse_count(const char *v, long lo, long hi, long *out)
{
	if (facet_parse_long(v, out) < 0 || *out < lo || *out > hi)
		return -EINVAL;
	return 0;
}

static int parse_option(struct replay_opts *o, const char *key, const char *v, struct facet_err *err)
{
	long n;
	int r = -EINVAL;

	if (!strcmp(key, "latency"))
		r = parse_count(v, 0, REPLAY_MAX_LATENCY, &o->latency);
	else if (!strcmp(key, "period_ms"))
		r = facet_parse_double(v, &o->period_ms) < 0 || o->period_ms < 0 || o->period_ms > 10000 ? -EINVAL : 0;
	else if (!strcmp(key, "drop"))
		r = parse_prob(v, &o->drop);
	else if (!strcmp(key, "incomplete"))
		r = parse_prob(v, &o->incomplete);
	else if (!strcmp(key, "jitter_us"))
		r = facet_parse_double(v, &o->jitter_us) < 0 || o->jitter_us < 0 || o->jitter_us > 1e6 ? -EINVAL : 0;
	else if (!strcmp(key, "stall_after"))
		r = parse_count(v, 1, 1000000000L, &o->stall_after);
	else if (!strcmp(key, "seed")) {
		r = parse_count(v, 0, 2147483647L, &n);
		o->seed = (unsigned long long)n;
	} else if (!strcmp(key, "timestamps") || !strcmp(key, "light")) {
		bool b = false;
		r = facet_parse_bool(v, &b) < 0 ? -EINVAL : 0;
		if (!strcmp(key, "timestamps"))
			o->timestamps = b;
		else
			o->report_light = b;
	} else
		return facet_err_set(err, -EINVAL,
				     "camera device: unknown replay option '%s' (latency, period_ms, drop, "
				     "incomplete, jitter_us, stall_after, timestamps, light, seed)", key);
	if (r < 0)
		return facet_err_set(err, -EINVAL, "camera device: replay option %s=%s: bad value "
				     "(latency 0..%d, probabilities in [0, 1), stall_after >= 1)",
				     key, v, REPLAY_MAX_LATENCY);
	return 0;
}

/* Splits "dir?k=v&k=v" into dir and options. */
static int parse_device(const char *device, char *dir, size_t len, struct replay_opts *o, struct facet_err *err)
{
	char buf[FACET_PATH_MAX];
	char *q, *save = NULL, *tok;

	*o = (struct replay_opts){ .timestamps = true, .report_light = true, .seed = 1 };
	if (snprintf(buf, sizeof(buf), "%s", device) >= (int)sizeof(buf))
		return facet_err_set(err, -ENAMETOOLONG, "camera device: path too long");
	q = strchr(buf, '?');
	if (q)
		*q++ = '\0';
	if (!buf[0])
		return facet_err_set(err, -EINVAL, "camera device: replay needs a frame-set directory");
	snprintf(dir, len, "%s", buf);
	for (tok = q ? strtok_r(q, "&", &save) : NULL; tok; tok = strtok_r(NULL, "&", &save)) {
		char *eq = strchr(tok, '=');
		int r;
		if (!eq)
			return facet_err_set(err, -EINVAL, "camera device: replay option '%s' needs =value", tok);
		*eq = '\0';
		r = parse_option(o, tok, eq + 1, err);
		if (r < 0)
			return r;
	}
	return 0;
}

static void replay_close(void *priv)
{
	struct replay *r = priv;

	if (!r)
		return;
	if (r->cache && r->fs)
		for (size_t i = 0; i < r->fs->n_frames; i++)
			free(r->cache[i]);
	free(r->cache);
	free(r->repeat);
	free(r->frame_light);
	free(r->out);
	facet_frameset_free(r->fs);
	free(r);
}

static int map_lights(struct replay *r, const struct facet_config *cfg, struct facet_err *err)
{
	size_t n = r->fs->n_frames;

	r->frame_light = calloc(n ? n : 1, sizeof(int));
	r->cache = calloc(n ? n : 1, sizeof(uint16_t *));
	r->repeat = calloc(n ? n : 1, sizeof(unsigned));
	r->out = malloc((size_t)r->fs->width * (size_t)r->fs->height * sizeof(uint16_t));
	if (!r->frame_light || !r->cache || !r->repeat || !r->out)
		return facet_err_set(err, -ENOMEM, "replay: out of memory");
	for (size_t i = 0; i < n; i++) {
		const char *id = r->fs->frames[i].light;
		r->frame_light[i] = id[0] ? facet_config_light_index(cfg, id) : -1;
		if (id[0] && r->frame_light[i] < 0)
			return facet_err_set(err, -EINVAL, "%s/%s: frames[%zu].light: '%s' is not a light of "
					     "the configuration", r->dir, FACET_FRAMESET_MANIFEST, i, id);
	}
	return 0;
}

static int replay_open(const struct facet_config *cfg, void **priv, struct facet_err *err)
{
	struct replay *r = calloc(1, sizeof(*r));
	int rc;

	if (!r)
		return facet_err_set(err, -ENOMEM, "replay: out of memory");
	rc = parse_device(cfg->camera.device, r->dir, sizeof(r->dir), &r->opt, err);
	if (rc == 0)
		rc = facet_frameset_read(r->dir, &r->fs, err);
	if (rc == 0)
		rc = facet_frameset_check_config(r->fs, cfg, err);
	if (rc == 0)
		rc = map_lights(r, cfg, err);
	if (rc < 0) {
		replay_close(r);
		return rc;
	}
	r->rng = r->opt.seed;
	r->black_level = cfg->camera.black_level;
	r->n_lights = cfg->n_lights;
	r->exposure_us = r->fs->n_frames ? r->fs->frames[0].exposure_us : 0;
	snprintf(r->text, sizeof(r->text), "replay (frame set %s)", r->dir);
	*priv = r;
	return 0;
}

static int replay_query(void *priv, struct facet_camera_caps *caps)
{
	struct replay *r = priv;
	double lo = INFINITY, hi = 0;

	for (size_t i = 0; i < r->fs->n_frames; i++) {
		lo = fmin(lo, r->fs->frames[i].exposure_us);
		hi = fmax(hi, r->fs->frames[i].exposure_us);
	}
	caps->min_width = caps->max_width = r->fs->width;
	caps->min_height = caps->max_height = r->fs->height;
	caps->min_exposure_us = isfinite(lo) ? lo : 0;
	caps->max_exposure_us = hi;
	caps->has_exposure = true;
	caps->has_gain = false;
	caps->has_trigger = false;
	/* Frames report their exposure start, exposure and LED state. */
	caps->timestamps = r->opt.timestamps ? FACET_TS_START : FACET_TS_NONE;
	caps->exposure_metadata = true;
	caps->control_latency_frames = 0;
	caps->pipeline_depth = r->opt.latency > 0 ? (int)r->opt.latency : 1;
	/* The replayed images are luminance already, whatever the sensor was. */
	caps->formats = 1u << FACET_PIXFMT_MONO8 | 1u << FACET_PIXFMT_MONO16 |
			1u << FACET_PIXFMT_BAYER_RGGB8 | 1u << FACET_PIXFMT_BAYER_RGGB16;
	return 0;
}

static bool same_exposure(double a, double b)
{
	return fabs(a - b) <= 1e-6 * fmax(fabs(a), fabs(b));
}

static bool exposure_in_set(const struct replay *r, double e)
{
	for (size_t i = 0; i < r->fs->n_frames; i++)
		if (same_exposure(r->fs->frames[i].exposure_us, e))
			return true;
	return false;
}

static int replay_set_exposure(void *priv, double exposure_us, double gain_db, struct facet_err *err)
{
	struct replay *r = priv;

	if (!exposure_in_set(r, exposure_us))
		return facet_err_set(err, -EINVAL, "replay: exposure %g us is not in frame set %s",
				     exposure_us, r->dir);
	r->exposure_us = exposure_us;
	r->gain_db = gain_db;
	return 0;
}

static int replay_configure(void *priv, struct facet_camera_settings *s, struct facet_err *err)
{
	struct replay *r = priv;

	/* A frame set has one size: report it, the caller refuses a mismatch. */
	s->width = r->fs->width;
	s->height = r->fs->height;
	if (s->bit_depth != r->fs->bit_depth)
		return facet_err_set(err, -EINVAL, "replay: bit_depth %d but frame set %s has %d",
				     s->bit_depth, r->dir, r->fs->bit_depth);
	return replay_set_exposure(r, s->exposure_us, s->gain_db, err);
}

static int replay_start(void *priv, struct facet_err *err)
{
	struct replay *r = priv;

	(void)err;
	r->streaming = true;
	r->fifo_n = 0;
	r->last_event_ns = 0;
	memset(r->repeat, 0, r->fs->n_frames * sizeof(unsigned));
	return 0;
}

static int replay_stop(void *priv)
{
	struct replay *r = priv;
	r->streaming = false;
	r->fifo_n = 0;
	return 0;
}

/* One exposure happens now (after the frame period, if any). */
static void expose(struct replay *r)
{
	struct replay_event *e = &r->fifo[r->fifo_n++];
	int64_t t = facet_mono_ns();

	if (r->opt.period_ms > 0 && r->last_event_ns) {
		int64_t due = r->last_event_ns + (int64_t)(r->opt.period_ms * 1e6);
		if (due > t) {
			sleep_until_ns(due);
			t = due;
		}
	}
	r->last_event_ns = t;
	e->t_ns = t;
	e->light = facet_sim_lights_current();
	e->exposure_us = r->exposure_us;
	e->sequence = r->next_seq++;
	r->events++;
}

static bool stalled(const struct replay *r)
{
	return r->opt.stall_after > 0 && r->events >= r->opt.stall_after;
}

/* Takes the oldest event out of the pipeline, refilling it first;
 * false when the camera has stalled. */
static bool next_event(struct replay *r, struct replay_event *out)
{
	while (r->fifo_n < r->opt.latency + 1) {
		if (stalled(r))
			return false;
		expose(r);
	}
	*out = r->fifo[0];
	memmove(r->fifo, r->fifo + 1, (size_t)(r->fifo_n - 1) * sizeof(r->fifo[0]));
	r->fifo_n--;
	return true;
}

static int load_frame(struct replay *r, size_t i, struct facet_err *err)
{
	char path[FACET_PATH_MAX + 300];
	struct facet_image img = { 0 };
	size_t n = (size_t)r->fs->width * (size_t)r->fs->height;
	int rc;

	snprintf(path, sizeof(path), "%s/%s", r->dir, r->fs->frames[i].file);
	rc = facet_frameset_read_frame(r->fs, i, &img, err);   /* openat, no symlinks, no FIFOs */
	if (rc < 0)
		return rc;
	if (img.width != r->fs->width || img.height != r->fs->height || img.channels != 1) {
		facet_image_free(&img);
		return facet_err_set(err, -EINVAL, "%s: %dx%d, frame set says %dx%d", path, img.width,
				     img.height, r->fs->width, r->fs->height);
	}
	r->cache[i] = malloc(n * sizeof(uint16_t));
	if (!r->cache[i]) {
		facet_image_free(&img);
		return facet_err_set(err, -ENOMEM, "replay: out of memory");
	}
	for (size_t k = 0; k < n; k++) {
		double v = img.type == FACET_SAMPLE_U8 ? ((const uint8_t *)img.data)[k]
			 : img.type == FACET_SAMPLE_U16 ? ((const uint16_t *)img.data)[k]
						       : ((const float *)img.data)[k];
		r->cache[i][k] = (uint16_t)fmin(65535, fmax(0, lrint(v)));
	}
	facet_image_free(&img);
	return 0;
}

/* The k-th frame served for a light and exposure is the (k mod n)-th of
 * the set's frames for them; the count lives on the group's first frame. */
static int pick_frame(struct replay *r, int light, double exposure_us, ssize_t *out)
{
	size_t first = 0, n = 0, k;

	for (size_t i = 0; i < r->fs->n_frames; i++)
		if (r->frame_light[i] == light && same_exposure(r->fs->frames[i].exposure_us, exposure_us)) {
			if (n++ == 0)
				first = i;
		}
	if (n == 0) {
		*out = -1;
		return 0;
	}
	k = r->repeat[first]++ % n;
	for (size_t i = first; i < r->fs->n_frames; i++)
		if (r->frame_light[i] == light && same_exposure(r->fs->frames[i].exposure_us, exposure_us) &&
		    k-- == 0) {
			*out = (ssize_t)i;
			return 0;
		}
	return -EFAULT;
}

static int fill_pixels(struct replay *r, const struct replay_event *e, struct facet_err *err)
{
	size_t n = (size_t)r->fs->width * (size_t)r->fs->height;
	ssize_t i;
	int rc = pick_frame(r, e->light, e->exposure_us, &i);

	if (rc < 0)
		return facet_err_set(err, rc, "replay: internal error picking a frame");
	if (i < 0) {
		/* No dark frame at this exposure: what the sensor gives with no
		 * light is its black level. A light without frames cannot occur,
		 * facet_frameset_check_config() refused that at open. */
		uint16_t black = (uint16_t)fmin(65535, fmax(0, lrint(r->black_level)));
		for (size_t k = 0; k < n; k++)
			r->out[k] = black;
		return 0;
	}
	if (!r->cache[i] && (rc = load_frame(r, (size_t)i, err)) < 0)
		return rc;
	memcpy(r->out, r->cache[i], n * sizeof(uint16_t));
	return 0;
}

static int64_t jitter_ns(struct replay *r)
{
	if (r->opt.jitter_us <= 0)
		return 0;
	return (int64_t)((rand01(r) * 2 - 1) * r->opt.jitter_us * 1000);
}

static int replay_get_frame(void *priv, int timeout_ms, struct facet_frame *f, struct facet_err *err)
{
	struct replay *r = priv;
	struct replay_event e;
	int rc;

	for (;;) {
		if (!next_event(r, &e)) {
			sleep_until_ns(facet_mono_ns() + (int64_t)timeout_ms * 1000000);
			f->status = FACET_FRAME_TIMEOUT;
			return 0;
		}
		if (r->opt.drop > 0 && rand01(r) < r->opt.drop)
			continue;           /* lost on the wire: the sequence shows a gap */
		break;
	}
	f->sequence = e.sequence;
	f->exposure_us = e.exposure_us;
	f->gain_db = r->gain_db;
	f->light = r->opt.report_light ? e.light : -2;
	f->width = r->fs->width;
	f->height = r->fs->height;
	f->pixels = r->out;
	f->ts_start_ns = r->opt.timestamps ? e.t_ns + jitter_ns(r) : -1;
	f->ts_end_ns = e.t_ns + (int64_t)(e.exposure_us * 1000) + jitter_ns(r);
	if (r->opt.incomplete > 0 && rand01(r) < r->opt.incomplete) {
		f->status = FACET_FRAME_INCOMPLETE;
		return 0;
	}
	rc = fill_pixels(r, &e, err);
	if (rc < 0)
		return rc;
	f->status = FACET_FRAME_OK;
	return 0;
}

static const char *replay_describe(void *priv)
{
	struct replay *r = priv;
	return r->text;
}

const struct facet_camera_ops facet_camera_replay_ops = {
	.name = "replay",
	.open = replay_open,
	.query = replay_query,
	.configure = replay_configure,
	.set_exposure = replay_set_exposure,
	.start = replay_start,
	.get_frame = replay_get_frame,
	.trigger = NULL,
	.stop = replay_stop,
	.close = replay_close,
	.stats = NULL,
	.describe = replay_describe,
};
