#include "daemon/worker.h"

#include <errno.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <sys/resource.h>
#include <time.h>
#include <unistd.h>

#include "common/clock.h"
#include "common/fsutil.h"
#include "core/rig.h"
#include "io/merge.h"
#include "daemon/archive.h"
#include "daemon/log.h"
#include "drivers/light.h"

#define WORKER_NICE 10

enum job {
	JOB_NONE,
	JOB_OPEN,
	JOB_MEASURE,
};

struct facetd_worker {
	pthread_t thread;
	bool started;
	pthread_mutex_t mtx;
	pthread_cond_t cond;
	int efd;
	/* Guarded by mtx. "running" is set by the poster and cleared by the
	 * worker: while it is set, only the worker touches rig and cfg. */
	enum job job;
	bool running, quit;
	struct facet_config *open_cfg;   /* argument of JOB_OPEN */
	char job_sample[FACET_ID_MAX];
	uint64_t job_id, next_id;
	struct facetd_snapshot snap;
	bool sim_lights;
	/* Owned by the worker thread while running, by whoever holds mtx otherwise. */
	struct facet_config *cfg;
	struct facet_rig *rig;
	atomic_int abort_flag;
	int64_t last_wake_ns;
	struct facet_archive *archive;   /* not owned; may be NULL */
};

const char *facetd_state_name(enum facetd_state s)
{
	switch (s) {
	case FACETD_OPENING: return "opening";
	case FACETD_IDLE: return "idle";
	case FACETD_MEASURING: return "measuring";
	case FACETD_FITTING: return "fitting";
	case FACETD_FAULT: return "fault";
	}
	return "unknown";
}

static int64_t unix_ms(void)
{
	return facet_real_ns() / 1000000;
}

static void wake(struct facetd_worker *w)
{
	uint64_t one = 1;

	w->last_wake_ns = facet_mono_ns();
	/* EAGAIN only when the counter is saturated: the loop wakes anyway. */
	if (write(w->efd, &one, sizeof(one)) < 0 && errno != EAGAIN)
		log_warn("worker: eventfd write failed: %s", strerror(errno));
}

/* Progress comes per frame and per fitted row: wake the loop at most
 * every 50 ms unless the stage changed. */
static void set_progress(struct facetd_worker *w, enum facetd_state st, const char *stage,
			 size_t done, size_t total, double lo, double hi)
{
	bool changed;

	pthread_mutex_lock(&w->mtx);
	changed = strcmp(w->snap.stage, stage) != 0 || w->snap.state != st;
	w->snap.state = st;
	snprintf(w->snap.stage, sizeof(w->snap.stage), "%s", stage);
	w->snap.done = done;
	w->snap.total = total;
	w->snap.progress = lo + (hi - lo) * (total ? (double)done / (double)total : 0.0);
	if (changed || facet_mono_ns() - w->last_wake_ns > 50000000LL)
		wake(w);
	if (changed && w->snap.current_id && strcmp(stage, "record"))
		facetd_log_meas(LOG_INFO, &(struct facetd_log_meas){ FACETD_MSGID_STAGE,
				w->snap.current_id, w->snap.current_sample, stage, NULL },
				"measurement %llu: %s", (unsigned long long)w->snap.current_id, stage);
	pthread_mutex_unlock(&w->mtx);
}

static int acq_progress(size_t done, size_t total, void *user)
{
	set_progress(user, FACETD_MEASURING, "record", done, total, 0.0, 0.5);
	return 0;
}

static int fit_progress(const char *stage, size_t done, size_t total, void *user)
{
	bool merge = !strcmp(stage, "merge"), write = !strcmp(stage, "write");

	/* The fit's last row done: the outputs are written next. */
	if (write || (!merge && total && done >= total)) {
		set_progress(user, FACETD_FITTING, "write", write ? done : 0, 1, 1.0, 1.0);
		return 0;
	}
	set_progress(user, FACETD_FITTING, merge ? "merge" : "fit", done, total, merge ? 0.5 : 0.6,
		     merge ? 0.6 : 1.0);
	return 0;
}

/* Publishes the end of a job: with the snapshot of the same critical
 * section, so that nobody sees "idle" while a new job is still refused. */
static void finish_locked(struct facetd_worker *w)
{
	w->job = JOB_NONE;
	w->running = false;
	wake(w);
}

/* Which failures mean the rig must go (core/rig.h says which part
 * failed, so a full results disk is not taken for a lost camera): the
 * camera (reopen it), or the LEDs in an unknown state (a fault until a
 * reopen switches them all off). Storage and other errors keep the rig. */
static bool rig_must_go(const struct facet_rig *rig)
{
	enum facet_acq_fault f = facet_rig_fault(rig);
	return f == FACET_ACQ_CAMERA || f == FACET_ACQ_LIGHTS ||
	       facet_rig_light_state(rig) == FACET_LIGHT_UNKNOWN;
}

/* Drops the rig after a fault (w->mtx held, no job using it): closing
 * switches every LED off once more; the loop reopens with back-off. */
static void drop_rig(struct facetd_worker *w, const char *reason)
{
	bool lights = facet_rig_fault(w->rig) == FACET_ACQ_LIGHTS ||
		      facet_rig_light_state(w->rig) == FACET_LIGHT_UNKNOWN;

	facet_rig_close(w->rig);
	w->rig = NULL;
	w->snap.state = FACETD_FAULT;
	snprintf(w->snap.fault, sizeof(w->snap.fault), "%s%.480s", lights ? "lights: " : "", reason);
	w->snap.describe[0] = '\0';
	w->snap.open_seq++;
	wake(w);
}

static void run_open(struct facetd_worker *w)
{
	struct facet_rig *old_rig, *rig = NULL;
	struct facet_config *old_cfg, *cfg;
	struct facet_err err = { "" };
	int r;

	pthread_mutex_lock(&w->mtx);
	old_rig = w->rig;
	old_cfg = w->cfg;
	w->rig = NULL;
	w->cfg = cfg = w->open_cfg;
	w->open_cfg = NULL;
	w->sim_lights = cfg->acquisition.light_driver == FACET_LIGHTS_SIM;
	w->snap.state = FACETD_OPENING;
	w->snap.describe[0] = '\0';
	wake(w);
	pthread_mutex_unlock(&w->mtx);

	facet_rig_close(old_rig);
	facet_config_free(old_cfg);
	r = facet_rig_open(cfg, &rig, &err);

	pthread_mutex_lock(&w->mtx);
	if (r == 0) {
		w->rig = rig;
		w->snap.state = FACETD_IDLE;
		w->snap.fault[0] = '\0';
		snprintf(w->snap.describe, sizeof(w->snap.describe), "%s", facet_rig_describe(rig));
	} else {
		w->snap.state = FACETD_FAULT;
		snprintf(w->snap.fault, sizeof(w->snap.fault), "%s",
			 err.msg[0] ? err.msg : strerror(-r));
	}
	w->snap.open_seq++;
	finish_locked(w);
	pthread_mutex_unlock(&w->mtx);
}

static void add_counters(struct facetd_worker *w, const struct facet_acq_counters *c)
{
	struct facet_acq_counters *t = &w->snap.acq;

	pthread_mutex_lock(&w->mtx);
	t->captured += c->captured;
	t->kept += c->kept;
	t->dropped += c->dropped;
	t->stale_rejected += c->stale_rejected;
	t->incomplete += c->incomplete;
	t->timeouts += c->timeouts;
	t->retried += c->retried;
	pthread_mutex_unlock(&w->mtx);
}

/* Record straight into the merge (and, with save_frames, into TMP/frames),
 * fit into TMP, commit TMP as FINAL. */
static int measure_into(struct facetd_worker *w, const char *sample, struct facet_tmpdir *tmp,
			struct facetd_result *res, bool *in_record, struct facet_err *err)
{
	const struct facet_config *cfg = w->cfg;
	const struct facet_camera_cfg *cc = &cfg->camera;
	struct facet_acq_hooks hooks = { .progress = acq_progress, .user = w, .abort = &w->abort_flag };
	struct facet_pipeline_opts opts = {
		.sample_id = sample, .progress = fit_progress, .user = w, .abort = &w->abort_flag,
		.camera = facet_rig_describe(w->rig),
	};
	struct facet_acq_counters counters;
	struct facet_merger *merger = NULL;
	struct facet_signals *sig = NULL;
	uint8_t *mask = NULL;
	char frames[FACET_PATH_MAX + 16], acq_json[2048];
	const char *kept = cfg->output.save_frames ? frames : NULL;
	int64_t started = facet_real_ns();
	int r;

	memset(&counters, 0, sizeof(counters));
	snprintf(frames, sizeof(frames), "%s/frames", tmp->path);
	/* Only the pixels to fit are merged and kept. */
	r = facet_pixel_mask_load(cfg, cc->width, cc->height, &mask, err);
	if (r == 0)
		r = facet_merger_new(cfg, "recording", cc->width, cc->height, cc->bit_depth, mask,
				     &merger, err);
	/* The merger keeps the list of the mask's pixels and the signals store
	 * exactly those: the frame-sized mask is not held while recording. */
	free(mask);
	mask = NULL;
	if (r < 0)
		goto out;
	r = facet_rig_record_merged(w->rig, merger, kept, &hooks, &counters, err);
	add_counters(w, &counters);
	if (r < 0) {
		*in_record = true;     /* facet_rig_fault() says which part */
		goto out;
	}
	if ((r = facet_merger_finish(merger, &sig, err)) < 0)
		goto out;
	if (facet_acq_counters_json(&counters, acq_json, sizeof(acq_json)) == 0)
		opts.acquisition_json = acq_json;
	r = facet_pipeline_fit_signals(sig, NULL, cfg, kept, tmp->path, &opts, started, 0.0,
				       &res->summary, err);
	sig = NULL;     /* taken */
	if (r == 0 && atomic_load(&w->abort_flag))
		r = facet_err_set(err, -ECANCELED, "aborted");
	if (r == 0) {
		set_progress(w, FACETD_FITTING, "write", 1, 1, 1.0, 1.0);
		r = facet_tmpdir_commit(tmp, err);
	}
out:
	facet_signals_free(sig);
	facet_merger_free(merger);
	return r;
}

static void apply_retention(const struct facet_config *cfg, struct facet_archive *archive)
{
	struct facet_err err = { "" };
	int removed = 0;

	/* Removed result directories keep their archive rows, marked pruned. */
	if (facetd_retention_apply_cb(cfg->output.directory, cfg->output.keep_last,
				      cfg->output.max_bytes, facetd_archive_pruned, archive,
				      &removed, &err) < 0)
		log_warn("retention: %s", err.msg);
	else if (removed)
		log_info("retention: removed %d old result director%s", removed,
			 removed == 1 ? "y" : "ies");
}

static void run_measure(struct facetd_worker *w)
{
	const struct facet_config *cfg = w->cfg;
	struct facetd_result res;
	struct facet_err err = { "" };
	struct facet_tmpdir tmp = { .fd = -1 };
	char final[FACET_PATH_MAX];
	int64_t t0 = facet_mono_ns();
	bool lost = false, in_record = false, lights_fault = false;
	int r;

	memset(&res, 0, sizeof(res));
	pthread_mutex_lock(&w->mtx);
	res.id = w->job_id;
	snprintf(res.sample, sizeof(res.sample), "%s", w->job_sample);
	pthread_mutex_unlock(&w->mtx);
	res.started_unix_ms = unix_ms();
	facetd_log_meas(LOG_INFO, &(struct facetd_log_meas){ FACETD_MSGID_START, res.id, res.sample,
							    "record", NULL },
			"measurement %llu (sample %s) started", (unsigned long long)res.id, res.sample);
	set_progress(w, FACETD_MEASURING, "record", 0, 0, 0.0, 0.5);

	r = facetd_mkdir_p(cfg->output.directory, 0750);
	if (r < 0)
		facet_err_set(&err, r, "%s: cannot create: %s", cfg->output.directory, strerror(-r));
	if (r == 0)
		r = facetd_result_path(cfg->output.directory, res.sample, time(NULL), final,
				       sizeof(final), &err);
	if (r == 0)
		r = facet_tmpdir_create(&tmp, final, FACETD_TMP_PRODUCER, &err);
	if (r == 0) {
		r = measure_into(w, res.sample, &tmp, &res, &in_record, &err);
		facet_tmpdir_discard(&tmp);
	}
	res.seconds = (double)(facet_mono_ns() - t0) / 1e9;
	res.finished_unix_ms = unix_ms();
	res.ok = r == 0;
	res.aborted = r == -ECANCELED || (r < 0 && atomic_load(&w->abort_flag));
	if (res.ok) {
		snprintf(res.path, sizeof(res.path), "%s", final);
		facetd_log_meas(LOG_INFO, &(struct facetd_log_meas){ FACETD_MSGID_FINISH, res.id,
								    res.sample, "done", final },
				"measurement %llu done: %s, sigma median %.3f deg, %zu of %zu pixels "
				"fitted, %.2f s", (unsigned long long)res.id, final,
				res.summary.sigma_deg.median, res.summary.fitted, res.summary.pixels,
				res.seconds);
	} else if (res.aborted) {
		snprintf(res.error, sizeof(res.error), "aborted");
		facetd_log_meas(LOG_NOTICE, &(struct facetd_log_meas){ FACETD_MSGID_ABORT, res.id,
								      res.sample, "aborted", NULL },
				"measurement %llu aborted after %.2f s; no result kept",
				(unsigned long long)res.id, res.seconds);
	} else {
		/* A write error outside the recording (fit outputs, commit) on
		 * the results filesystem: say how much room is left there. */
		if (!in_record && facet_storage_errno(r))
			facet_storage_note(&err, cfg->output.directory);
		snprintf(res.error, sizeof(res.error), "%s", err.msg[0] ? err.msg : strerror(-r));
		facetd_log_meas(LOG_ERR, &(struct facetd_log_meas){ FACETD_MSGID_FAULT, res.id,
								   res.sample, "failed", NULL },
				"measurement %llu failed: %s", (unsigned long long)res.id, res.error);
		lost = in_record && rig_must_go(w->rig);
		lights_fault = lost && (facet_rig_fault(w->rig) == FACET_ACQ_LIGHTS ||
					 facet_rig_light_state(w->rig) == FACET_LIGHT_UNKNOWN);
	}
	/* The device went away: drop the rig (the loop reopens it). Closed
	 * before the lock: while the job runs, only this thread touches it,
	 * and the loop never waits for a close. */
	if (lost) {
		facet_rig_close(w->rig);
		w->rig = NULL;
	}
	/* Archive row first (SPEC §9), so that whoever sees the result can
	 * find it in the history; then retention, which may mark old rows. */
	facetd_archive_record(w->archive, &res);
	if (res.ok)
		apply_retention(cfg, w->archive);

	pthread_mutex_lock(&w->mtx);
	w->snap.last = res;
	w->snap.current_id = 0;
	w->snap.current_sample[0] = '\0';
	w->snap.stage[0] = '\0';
	w->snap.done = w->snap.total = 0;
	w->snap.progress = 0;
	w->snap.state = FACETD_IDLE;
	if (res.ok) {
		w->snap.n_ok++;
		w->snap.seconds_ok += res.seconds;
	} else if (res.aborted) {
		w->snap.n_aborted++;
	} else {
		w->snap.n_failed++;
	}
	if (lost) {
		w->snap.state = FACETD_FAULT;
		snprintf(w->snap.fault, sizeof(w->snap.fault), "%s%.480s", lights_fault ? "lights: " : "",
			 res.error);
		w->snap.describe[0] = '\0';
		w->snap.open_seq++;
	}
	finish_locked(w);
	pthread_mutex_unlock(&w->mtx);
}

static void *worker_main(void *arg)
{
	struct facetd_worker *w = arg;

	/* Measurements run at a lower CPU priority than the event loop (the
	 * fit's threads inherit it), so status answers at once even when the
	 * fit keeps every core busy. Lowering one's own priority needs no
	 * privilege; on failure the loop is merely less protected. */
	if (setpriority(PRIO_PROCESS, (id_t)gettid(), WORKER_NICE) < 0)
		log_debug("worker: setpriority: %s", strerror(errno));
	pthread_mutex_lock(&w->mtx);
	for (;;) {
		enum job job;
		while (!w->quit && w->job == JOB_NONE)
			pthread_cond_wait(&w->cond, &w->mtx);
		if (w->quit)
			break;
		job = w->job;
		pthread_mutex_unlock(&w->mtx);
		if (job == JOB_OPEN)
			run_open(w);
		else
			run_measure(w);
		pthread_mutex_lock(&w->mtx);
	}
	pthread_mutex_unlock(&w->mtx);
	return NULL;
}

int facetd_worker_new(struct facetd_worker **out, struct facet_err *err)
{
	struct facetd_worker *w = calloc(1, sizeof(*w));
	int r;

	if (!w)
		return facet_err_set(err, -ENOMEM, "out of memory");
	pthread_mutex_init(&w->mtx, NULL);
	pthread_cond_init(&w->cond, NULL);
	w->next_id = 1;
	w->snap.state = FACETD_FAULT;
	snprintf(w->snap.fault, sizeof(w->snap.fault), "no configuration loaded");
	w->efd = eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
	if (w->efd < 0) {
		r = -errno;
		facetd_worker_free(w);
		return facet_err_set(err, r, "eventfd: %s", strerror(-r));
	}
	r = -pthread_create(&w->thread, NULL, worker_main, w);
	if (r < 0) {
		facetd_worker_free(w);
		return facet_err_set(err, r, "cannot start the worker thread: %s", strerror(-r));
	}
	w->started = true;
	*out = w;
	return 0;
}

int facetd_worker_stop(struct facetd_worker *w, int *sim_after)
{
	int before = -1;

	if (sim_after)
		*sim_after = -2;
	if (w->started) {
		pthread_mutex_lock(&w->mtx);
		atomic_store(&w->abort_flag, 1);
		w->quit = true;
		pthread_cond_signal(&w->cond);
		pthread_mutex_unlock(&w->mtx);
		pthread_join(w->thread, NULL);
		w->started = false;
	}
	if (w->rig) {
		before = facet_rig_light_state(w->rig);
		facet_rig_close(w->rig);
		w->rig = NULL;
	}
	if (sim_after && w->sim_lights)
		*sim_after = facet_sim_lights_current();
	return before;
}

void facetd_worker_free(struct facetd_worker *w)
{
	if (!w)
		return;
	facetd_worker_stop(w, NULL);
	facet_config_free(w->cfg);
	facet_config_free(w->open_cfg);
	if (w->efd >= 0)
		close(w->efd);
	pthread_cond_destroy(&w->cond);
	pthread_mutex_destroy(&w->mtx);
	free(w);
}

int facetd_worker_fd(const struct facetd_worker *w)
{
	return w->efd;
}

void facetd_worker_drain(struct facetd_worker *w)
{
	uint64_t v;

	while (read(w->efd, &v, sizeof(v)) > 0)
		;
}

int facetd_worker_open(struct facetd_worker *w, struct facet_config *cfg)
{
	int r = 0;

	pthread_mutex_lock(&w->mtx);
	if (w->running) {
		r = -EBUSY;
		facet_config_free(cfg);
	} else {
		w->open_cfg = cfg;
		w->job = JOB_OPEN;
		w->running = true;
		w->snap.state = FACETD_OPENING;
		pthread_cond_signal(&w->cond);
	}
	pthread_mutex_unlock(&w->mtx);
	return r;
}

int facetd_worker_measure(struct facetd_worker *w, const char *sample, uint64_t *id,
			  struct facet_err *err)
{
	int r = 0;

	pthread_mutex_lock(&w->mtx);
	if (w->running && w->job == JOB_MEASURE) {
		r = facet_err_set(err, -EBUSY, "busy: measurement %llu is running",
				  (unsigned long long)w->job_id);
	} else if (w->running) {
		r = facet_err_set(err, -EBUSY, "busy: the camera is being opened");
	} else if (!w->rig) {
		r = facet_err_set(err, -ENODEV, "no camera: %s", w->snap.fault);
	} else {
		const char *s = sample && *sample ? sample : w->cfg->sample.id[0] ? w->cfg->sample.id : "unnamed";
		w->job_id = w->next_id++;
		snprintf(w->job_sample, sizeof(w->job_sample), "%s", s);
		atomic_store(&w->abort_flag, 0);
		w->job = JOB_MEASURE;
		w->running = true;
		w->snap.state = FACETD_MEASURING;
		w->snap.current_id = w->job_id;
		snprintf(w->snap.current_sample, sizeof(w->snap.current_sample), "%s", s);
		snprintf(w->snap.stage, sizeof(w->snap.stage), "start");
		w->snap.done = w->snap.total = 0;
		w->snap.progress = 0;
		*id = w->job_id;
		pthread_cond_signal(&w->cond);
	}
	pthread_mutex_unlock(&w->mtx);
	return r;
}

bool facetd_worker_abort(struct facetd_worker *w)
{
	bool running;

	pthread_mutex_lock(&w->mtx);
	running = w->running && w->job == JOB_MEASURE;
	if (running)
		atomic_store(&w->abort_flag, 1);
	pthread_mutex_unlock(&w->mtx);
	return running;
}

int facetd_worker_light(struct facetd_worker *w, int index, struct facet_err *err)
{
	int r;

	pthread_mutex_lock(&w->mtx);
	if (w->running)
		r = facet_err_set(err, -EBUSY, "busy: lights are switched by the running %s",
				  w->job == JOB_MEASURE ? "measurement" : "camera open");
	else if (!w->rig)
		r = facet_err_set(err, -ENODEV, "no rig: %s", w->snap.fault);
	else if ((r = facet_rig_light(w->rig, index, err)) < 0 && rig_must_go(w->rig))
		drop_rig(w, err ? err->msg : "switching failed");    /* LED state unknown: a fault, retried by reopening */
	pthread_mutex_unlock(&w->mtx);
	return r;
}

bool facetd_worker_busy(struct facetd_worker *w)
{
	bool b;

	pthread_mutex_lock(&w->mtx);
	b = w->running;
	pthread_mutex_unlock(&w->mtx);
	return b;
}

void facetd_worker_set_archive(struct facetd_worker *w, struct facet_archive *a, uint64_t next_id)
{
	pthread_mutex_lock(&w->mtx);
	w->archive = a;
	if (next_id > w->next_id)
		w->next_id = next_id;
	pthread_mutex_unlock(&w->mtx);
}

void facetd_worker_snapshot(struct facetd_worker *w, struct facetd_snapshot *s)
{
	pthread_mutex_lock(&w->mtx);
	*s = w->snap;
	if (!w->running) {
		/* No rig: its lines were released with every LED off. */
		s->lights_known = true;
		s->light = w->rig ? facet_rig_light_state(w->rig) : -1;   /* may be FACET_LIGHT_UNKNOWN */
	} else if (w->sim_lights) {
		s->lights_known = true;
		s->light = facet_sim_lights_current();
	} else {
		s->lights_known = false;
		s->light = -1;
	}
	pthread_mutex_unlock(&w->mtx);
}
