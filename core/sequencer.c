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

/* Assumed pipeline depth for a driver that does not say. */
#define SEQ_DEFAULT_DEPTH 4

struct seq {
	struct facet_camera *cam;
	struct facet_lights *lights;
	const struct facet_config *cfg;
	const struct facet_seq_opts *opts;
	const struct facet_seq_sink *sink;
	const struct facet_acq_hooks *hooks;
	struct facet_acq_counters *c;
	struct facet_camera_caps caps;
	int depth;
	int64_t t0_ns;
	bool have_seq;
	uint64_t last_seq;
	size_t done, total;
	double exposure_us;        /* in force on the camera */
};

/* What the frames being captured must have been exposed under. */
struct step {
	int light;                 /* -1 all off */
	double exposure_us;
	int64_t not_before_ns;     /* exposure must start at or after this */
	int discard;               /* frames still to discard (no timestamps) */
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

/* Exposure reported by the driver differs from the request by more than
 * the rounding a sensor applies (line time): it was exposed under an
 * earlier setting (e.g. controls applied late). */
static bool wrong_exposure(const struct facet_frame *f, double want_us)
{
	if (!(f->exposure_us > 0))
		return false;
	return fabs(f->exposure_us - want_us) > fmax(0.1 * want_us, 20.0);
}

static bool is_stale(const struct seq *s, struct step *st, const struct facet_frame *f)
{
	int64_t start = f->ts_start_ns;

	if (!s->opts->reject_stale)
		return false;
	if (st->discard > 0) {
		st->discard--;
		return true;
	}
	if (s->caps.trustworthy_timestamps) {
		if (start < 0 && f->ts_end_ns >= 0)
			start = f->ts_end_ns - (int64_t)(f->exposure_us * 1000);
		if (start < st->not_before_ns)
			return true;
	}
	if (f->light != -2 && f->light != st->light)
		return true;
	return wrong_exposure(f, st->exposure_us);
}

static int keep(struct seq *s, const struct step *st, const struct facet_frame *f, struct facet_err *err)
{
	int64_t t = f->ts_start_ns >= 0 ? f->ts_start_ns : f->ts_end_ns;
	const char *id = st->light < 0 ? NULL : s->cfg->lights[st->light].id;
	int r;

	r = s->sink->frame(s->sink->user, id, st->exposure_us, s->cfg->camera.gain_db,
			   t >= s->t0_ns ? t - s->t0_ns : 0, f, err);
	if (r < 0)
		return r;
	s->c->kept++;
	s->done++;
	if (s->hooks && s->hooks->progress && s->hooks->progress(s->done, s->total, s->hooks->user))
		return facet_err_set(err, -ECANCELED, "interrupted");
	return 0;
}

static int lost_error(const struct seq *s, const struct step *st, int timeouts, int incomplete,
		      struct facet_err *err)
{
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
			if (f.status == FACET_FRAME_INCOMPLETE) {
				s->c->incomplete++;
				incomplete++;
			} else if (is_stale(s, st, &f)) {
				s->c->stale_rejected++;
				timeouts = incomplete = 0;
				if (++stale > s->opts->max_stale)
					return facet_err_set(err, -EIO, "%s at %g us: %d frames in a row not exposed "
							     "under this state (LED or exposure not following)",
							     step_name(s, st), st->exposure_us, stale);
				continue;
			} else
				return keep(s, st, &f, err);
		}
		if (timeouts + incomplete > s->cfg->acquisition.max_retries)
			return lost_error(s, st, timeouts, incomplete, err);
		s->c->retried++;
	}
fault:
	facet_err_prefix(err, "%s at %g us", step_name(s, st), st->exposure_us);
	return r;
}

static int run_exposures(struct seq *s, struct step *st, struct facet_err *err)
{
	const struct facet_camera_cfg *cc = &s->cfg->camera;
	int64_t settled = st->not_before_ns;
	int r;

	for (int e = 0; e < cc->n_exposures; e++) {
		st->exposure_us = cc->exposures_us[e];
		if (st->exposure_us != s->exposure_us) {
			r = facet_camera_set_exposure(s->cam, st->exposure_us, cc->gain_db, err);
			if (r < 0) {
				facet_err_prefix(err, "%s at %g us", step_name(s, st), st->exposure_us);
				return r;
			}
			s->exposure_us = st->exposure_us;
			/* Frames exposed before the change are at the old exposure. */
			st->not_before_ns = facet_mono_ns();
			if (st->not_before_ns < settled)
				st->not_before_ns = settled;
			st->discard = s->caps.trustworthy_timestamps ? 0 : s->depth;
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
	struct step st = { .light = light };
	int64_t t_switch;
	int r;

	if (aborted(s))
		return facet_err_set(err, -ECANCELED, "interrupted");
	r = facet_lights_set(s->lights, light, err);
	if (r < 0)
		return r;
	t_switch = facet_mono_ns();
	sleep_ms(s->cfg->acquisition.settle_ms);
	st.not_before_ns = t_switch + (int64_t)s->cfg->acquisition.settle_ms * 1000000;
	st.discard = s->caps.trustworthy_timestamps ? 0 : s->depth;
	return run_exposures(s, &st, err);
}

static int run_all(struct seq *s, struct facet_err *err)
{
	int r = facet_lights_set(s->lights, -1, err);

	if (r == 0)
		r = facet_camera_query(s->cam, &s->caps);
	if (r < 0)
		return r;
	s->depth = s->caps.pipeline_depth > 0 ? s->caps.pipeline_depth : SEQ_DEFAULT_DEPTH;
	s->exposure_us = facet_camera_settings(s->cam)->exposure_us;
	r = facet_camera_start(s->cam, err);
	if (r < 0)
		return r;
	s->t0_ns = facet_mono_ns();
	if (s->cfg->acquisition.dark_frames && (r = run_state(s, -1, err)) < 0)
		return r;
	for (int i = 0; i < s->cfg->n_lights; i++)
		if ((r = run_state(s, i, err)) < 0)
			return r;
	return facet_lights_set(s->lights, -1, err);
}

int facet_sequence_run(struct facet_camera *cam, struct facet_lights *lights,
		       const struct facet_config *cfg, const struct facet_seq_opts *opts,
		       const struct facet_seq_sink *sink, const struct facet_acq_hooks *hooks,
		       struct facet_acq_counters *counters, struct facet_err *err)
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
	/* LEDs off and streaming stopped on every path, errors included. */
	facet_lights_set(lights, -1, NULL);
	facet_camera_stop(cam);
	facet_camera_stats(cam, &st1[0], &st1[1], &st1[2], &st1[3]);
	counters->drv_completed += st1[0] - st0[0];
	counters->drv_failures += st1[1] - st0[1];
	counters->drv_underruns += st1[2] - st0[2];
	counters->drv_missing_packets += st1[3] - st0[3];
	return r;
}
