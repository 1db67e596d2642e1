/* Acquisition sequence; the rules are in core/sequencer.h and
 * docs/acquisition.md. Every LED switch and exposure change opens a new
 * "step": the frames of a step are kept only once they are provably
 * exposed under that step's state. */
#include <errno.h>
#include <math.h>
#include <string.h>
#include <time.h>

#include "common/clock.h"
#include "core/sequencer.h"

/* Assumptions where a driver and the configuration say nothing: both err
 * towards discarding (more than any sensor/driver here needs). */
#define SEQ_UNKNOWN_DEPTH 32       /* frames in flight, counting mode */
#define SEQ_DEFAULT_LATENCY 3      /* frames a sensor may latch an exposure late */

struct seq {
	struct facet_camera *cam;
	struct facet_lights *lights;
	const struct facet_config *cfg;
	const struct facet_seq_opts *opts;
	const struct facet_seq_sink *sink;
	const struct facet_acq_hooks *hooks;
	struct facet_acq_counters *c;
	struct facet_camera_caps caps;
	enum facet_ts_meaning ts;  /* START, END_OF_FRAME, TRIGGER or NONE */
	int depth;                 /* frames in flight (counting mode) */
	int latency;               /* exposure latch delay, frames */
	double readout_us;         /* declared readout, 0 unknown */
	int64_t max_interval_ns;   /* largest end-to-end interval of consecutive frames */
	bool have_prev_end;
	uint64_t prev_seq;
	int64_t prev_end_ns;
	int64_t t0_ns;
	bool have_seq;
	uint64_t last_seq;
	size_t done, total;
	double exposure_us;        /* in force on the camera */
	enum facet_acq_fault fault;
};

/* What the frames being captured must have been exposed under. */
struct step {
	int light;                 /* -1 all off */
	double exposure_us;
	int64_t not_before_ns;     /* LED switched + settled: exposure starts after */
	/* Exposure change not yet proven latched (changed_ns >= 0): frames
	 * starting before changed_ns, and the first `latency` frames starting
	 * after it (from first_seq on), may be at old_exposure_us. */
	int64_t changed_ns;
	double old_exposure_us;
	bool have_first;
	uint64_t first_seq;
	int discard;               /* frames still to discard (counting mode) */
};

static void sleep_ms(int ms)
{
	struct timespec ts = { .tv_sec = ms / 1000, .tv_nsec = (long)(ms % 1000) * 1000000 };
	while (nanosleep(&ts, &ts) < 0 && errno == EINTR)
		;
}

void facet_seq_opts_default(struct facet_seq_opts *o)
{
	o->reject_stale = true;
	o->max_stale = 200;
}

size_t facet_sequence_total(const struct facet_config *cfg)
{
	size_t per_state = (size_t)cfg->camera.n_exposures * (size_t)cfg->camera.frames_per_exposure;
	return per_state * ((size_t)cfg->n_lights + (cfg->acquisition.dark_frames ? 1 : 0));
}

static const char *step_name(const struct seq *s, const struct step *st)
{
	return st->light < 0 ? "dark" : s->cfg->lights[st->light].id;
}

static bool aborted(const struct seq *s)
{
	return s->hooks && s->hooks->abort && atomic_load(s->hooks->abort);
}

static void count_gap(struct seq *s, const struct facet_frame *f)
{
	if (s->have_seq && f->sequence > s->last_seq + 1)
		s->c->dropped += f->sequence - s->last_seq - 1;
	if (!s->have_seq || f->sequence > s->last_seq)
		s->last_seq = f->sequence;
	s->have_seq = true;
}

/* Exposure reported by the device for this frame differs from the
 * request by more than the rounding a sensor applies (line time): it was
 * exposed under an earlier setting. */
static bool wrong_exposure(const struct facet_frame *f, double want_us)
{
	if (!(f->exposure_us > 0))
		return true;
	return fabs(f->exposure_us - want_us) > fmax(0.1 * want_us, 20.0);
}

/* End-of-frame stamps: consecutive frames bound the readout from above
 * (a rolling shutter reads one frame before the next). */
static void note_interval(struct seq *s, const struct facet_frame *f)
{
	if (s->ts != FACET_TS_END_OF_FRAME || f->ts_end_ns < 0)
		return;
	if (s->have_prev_end && f->sequence == s->prev_seq + 1 && f->ts_end_ns > s->prev_end_ns &&
	    f->ts_end_ns - s->prev_end_ns > s->max_interval_ns)
		s->max_interval_ns = f->ts_end_ns - s->prev_end_ns;
	s->have_prev_end = true;
	s->prev_seq = f->sequence;
	s->prev_end_ns = f->ts_end_ns;
}

/* Earliest moment the first row of f can have begun exposing, or -1
 * when nothing bounds it. */
static int64_t earliest_start(const struct seq *s, const struct step *st, const struct facet_frame *f)
{
	double e_us = st->exposure_us, r_ns;

	if (s->ts == FACET_TS_START || s->ts == FACET_TS_TRIGGER)
		return f->ts_start_ns;
	if (s->ts != FACET_TS_END_OF_FRAME || f->ts_end_ns < 0)
		return -1;
	/* The longest exposure the frame can have had. */
	if (st->changed_ns >= 0)
		e_us = fmax(e_us, st->old_exposure_us);
	if (s->caps.exposure_metadata)
		e_us = fmax(e_us, f->exposure_us);
	r_ns = s->readout_us > 0 ? s->readout_us * 1000.0 : (double)s->max_interval_ns;
	if (!(r_ns > 0))
		return -1;
	return f->ts_end_ns - (int64_t)ceil(e_us * 1000.0 + r_ns);
}

/* Timestamp mode: exposed after the LED settled, and provably at the
 * new exposure after a change. */
static bool stale_by_time(const struct seq *s, struct step *st, const struct facet_frame *f)
{
	int64_t start = earliest_start(s, st, f);

	if (start < 0 || start < st->not_before_ns)
		return true;
	if (st->changed_ns < 0 || s->caps.exposure_metadata)
		return false;
	if (start < st->changed_ns)
		return true;
	if (!st->have_first) {
		st->have_first = true;
		st->first_seq = f->sequence;
	}
	if (f->sequence < st->first_seq + (uint64_t)s->latency)
		return true;
	st->changed_ns = -1;
	return false;
}

static bool is_stale(const struct seq *s, struct step *st, const struct facet_frame *f)
{
	if (!s->opts->reject_stale)
		return false;
	if (s->ts == FACET_TS_NONE && st->discard > 0) {
		st->discard--;
		return true;
	}
	if (f->light != -2 && f->light != st->light)
		return true;
	if (s->caps.exposure_metadata && wrong_exposure(f, st->exposure_us))
		return true;
	return s->ts != FACET_TS_NONE && stale_by_time(s, st, f);
}

static int keep(struct seq *s, const struct step *st, const struct facet_frame *f, struct facet_err *err)
{
	int64_t t = f->ts_start_ns >= 0 ? f->ts_start_ns : f->ts_end_ns;
	const char *id = st->light < 0 ? NULL : s->cfg->lights[st->light].id;
	int r;

	r = s->sink->frame(s->sink->user, id, st->exposure_us, s->cfg->camera.gain_db,
			   t >= s->t0_ns ? t - s->t0_ns : 0, f, err);
	if (r < 0) {
		s->fault = r == -ECANCELED ? FACET_ACQ_OTHER : FACET_ACQ_STORAGE;
		return r;
	}
	s->c->kept++;
	s->done++;
	if (s->hooks && s->hooks->progress && s->hooks->progress(s->done, s->total, s->hooks->user))
		return facet_err_set(err, -ECANCELED, "interrupted");
	return 0;
}

static int lost_error(struct seq *s, const struct step *st, int timeouts, int incomplete,
		      struct facet_err *err)
{
	s->fault = FACET_ACQ_CAMERA;
	if (!incomplete)
		return facet_err_set(err, -ETIMEDOUT, "%s at %g us: %d timeouts in a row (timeout %d ms)",
				     step_name(s, st), st->exposure_us, timeouts, s->cfg->camera.timeout_ms);
	return facet_err_set(err, -EIO, "%s at %g us: %d lost frames in a row (%d timeouts, %d incomplete)",
			     step_name(s, st), st->exposure_us, timeouts + incomplete, timeouts, incomplete);
}

/* Captures frames until one is kept. Lost frames (timeout, incomplete)
 * are retried max_retries times in a row; stale ones are discarded. */
static int capture_one(struct seq *s, struct step *st, struct facet_err *err)
{
	int timeouts = 0, incomplete = 0, stale = 0;
	int timeout_ms = s->cfg->camera.timeout_ms + (int)(st->exposure_us / 1000) + 1;
	int r;

	for (;;) {
		struct facet_frame f;

		if (aborted(s))
			return facet_err_set(err, -ECANCELED, "interrupted");
		if (facet_camera_can_trigger(s->cam) && (r = facet_camera_trigger(s->cam, err)) < 0)
			goto fault;
		r = facet_camera_get_frame(s->cam, timeout_ms, &f, err);
		if (r < 0)
			goto fault;
		if (f.status == FACET_FRAME_TIMEOUT) {
			s->c->timeouts++;
			timeouts++;
		} else {
			s->c->captured++;
			count_gap(s, &f);
			note_interval(s, &f);
			if (f.status == FACET_FRAME_INCOMPLETE) {
				s->c->incomplete++;
				incomplete++;
			} else if (is_stale(s, st, &f)) {
				f.status = FACET_FRAME_STALE;
				s->c->stale_rejected++;
				timeouts = incomplete = 0;
				if (++stale > s->opts->max_stale) {
					s->fault = FACET_ACQ_CAMERA;
					return facet_err_set(err, -EIO, "%s at %g us: %d frames in a row not exposed "
							     "under this state (LED or exposure not following)",
							     step_name(s, st), st->exposure_us, stale);
				}
				continue;
			} else
				return keep(s, st, &f, err);
		}
		if (timeouts + incomplete > s->cfg->acquisition.max_retries)
			return lost_error(s, st, timeouts, incomplete, err);
		s->c->retried++;
	}
fault:
	s->fault = FACET_ACQ_CAMERA;
	facet_err_prefix(err, "%s at %g us", step_name(s, st), st->exposure_us);
	return r;
}

/* A new exposure is set: frames that began before now are at the old one,
 * and so may be the next `latency` that begin after it. */
static void exposure_changed(struct seq *s, struct step *st, double old_us)
{
	st->changed_ns = facet_mono_ns();
	st->old_exposure_us = old_us;
	st->have_first = false;
	if (s->ts == FACET_TS_NONE) {
		int n = s->depth + (s->caps.exposure_metadata ? 0 : s->latency);
		if (st->discard < n)
			st->discard = n;
	}
}

static int run_exposures(struct seq *s, struct step *st, struct facet_err *err)
{
	const struct facet_camera_cfg *cc = &s->cfg->camera;
	int r;

	for (int e = 0; e < cc->n_exposures; e++) {
		st->exposure_us = cc->exposures_us[e];
		if (st->exposure_us != s->exposure_us) {
			double old_us = s->exposure_us;

			r = facet_camera_set_exposure(s->cam, st->exposure_us, cc->gain_db, err);
			if (r < 0) {
				s->fault = FACET_ACQ_CAMERA;
				facet_err_prefix(err, "%s at %g us", step_name(s, st), st->exposure_us);
				return r;
			}
			s->exposure_us = st->exposure_us;
			exposure_changed(s, st, old_us);
		}
		for (int k = 0; k < cc->frames_per_exposure; k++) {
			r = capture_one(s, st, err);
			if (r < 0)
				return r;
		}
	}
	return 0;
}

/* Switches to one state (a light, or all off) and captures its frames. */
static int run_state(struct seq *s, int light, struct facet_err *err)
{
	struct step st = { .light = light, .changed_ns = -1 };
	int64_t t_switch;
	int r;

	if (aborted(s))
		return facet_err_set(err, -ECANCELED, "interrupted");
	r = facet_lights_set(s->lights, light, err);
	if (r < 0) {
		s->fault = FACET_ACQ_LIGHTS;
		return r;
	}
	t_switch = facet_mono_ns();
	sleep_ms(s->cfg->acquisition.settle_ms);
	st.not_before_ns = t_switch + (int64_t)s->cfg->acquisition.settle_ms * 1000000;
	st.discard = s->ts == FACET_TS_NONE ? s->depth : 0;
	return run_exposures(s, &st, err);
}

/* What the freshness rule works from: the driver's declarations, with
 * the [camera] keys taking precedence, unknowns replaced by assumptions
 * that discard more (docs/acquisition.md). */
static void timing_model(struct seq *s)
{
	const struct facet_camera_cfg *cc = &s->cfg->camera;

	s->ts = s->caps.timestamps;
	if (s->ts == FACET_TS_ARRIVAL)
		s->ts = FACET_TS_NONE;     /* bounds the start from above only */
	s->depth = s->caps.pipeline_depth > 0 ? s->caps.pipeline_depth : SEQ_UNKNOWN_DEPTH;
	s->readout_us = cc->readout_us > 0 ? cc->readout_us : s->caps.readout_us;
	s->latency = cc->control_latency_frames >= 0 ? cc->control_latency_frames
		   : s->caps.control_latency_frames >= 0 ? s->caps.control_latency_frames
							  : SEQ_DEFAULT_LATENCY;
}

static int run_all(struct seq *s, struct facet_err *err)
{
	int r = facet_lights_set(s->lights, -1, err);

	if (r < 0) {
		s->fault = FACET_ACQ_LIGHTS;
		return r;
	}
	s->exposure_us = facet_camera_settings(s->cam)->exposure_us;
	r = facet_camera_start(s->cam, err);
	/* After start: drivers know the buffers they were granted only then. */
	if (r == 0)
		r = facet_camera_query(s->cam, &s->caps);
	if (r < 0) {
		s->fault = FACET_ACQ_CAMERA;
		return r;
	}
	timing_model(s);
	s->t0_ns = facet_mono_ns();
	if (s->cfg->acquisition.dark_frames && (r = run_state(s, -1, err)) < 0)
		return r;
	for (int i = 0; i < s->cfg->n_lights; i++)
		if ((r = run_state(s, i, err)) < 0)
			return r;
	return 0;
}

/* All LEDs off, tried twice: a line that does not follow is an error of
 * its own that outranks any other (the LED state is then unknown). */
static int all_off(struct facet_lights *lights, int *r, struct facet_err *err)
{
	struct facet_err e2 = { "" };
	char first[FACET_ERR_MAX];
	int r2 = facet_lights_set(lights, -1, &e2);

	if (r2 < 0)
		r2 = facet_lights_set(lights, -1, &e2);
	if (r2 == 0)
		return 0;
	snprintf(first, sizeof(first), "%s", *r < 0 && err ? err->msg : "");
	facet_err_set(err, r2, "all LEDs off failed: %s%s%s", e2.msg, first[0] ? "; before that: " : "",
		      first);
	*r = r2;
	return r2;
}

int facet_sequence_run(struct facet_camera *cam, struct facet_lights *lights,
		       const struct facet_config *cfg, const struct facet_seq_opts *opts,
		       const struct facet_seq_sink *sink, const struct facet_acq_hooks *hooks,
		       struct facet_acq_counters *counters, enum facet_acq_fault *fault,
		       struct facet_err *err)
{
	struct facet_seq_opts defaults;
	struct seq s = { .cam = cam, .lights = lights, .cfg = cfg, .sink = sink, .hooks = hooks,
			 .c = counters, .total = facet_sequence_total(cfg) };
	uint64_t st0[4], st1[4];
	int r;

	if (!opts) {
		facet_seq_opts_default(&defaults);
		opts = &defaults;
	}
	s.opts = opts;
	facet_camera_stats(cam, &st0[0], &st0[1], &st0[2], &st0[3]);
	r = run_all(&s, err);
	if (r < 0 && s.fault == FACET_ACQ_OK)
		s.fault = FACET_ACQ_OTHER;
	/* LEDs off and streaming stopped on every path, errors included. */
	if (all_off(lights, &r, err) < 0)
		s.fault = FACET_ACQ_LIGHTS;
	if (fault)
		*fault = s.fault;
	facet_camera_stop(cam);
	facet_camera_stats(cam, &st1[0], &st1[1], &st1[2], &st1[3]);
	counters->drv_completed += st1[0] - st0[0];
	counters->drv_failures += st1[1] - st0[1];
	counters->drv_underruns += st1[2] - st0[2];
	counters->drv_missing_packets += st1[3] - st0[3];
	return r;
}
