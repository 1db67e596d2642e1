#include "daemon/controller.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "common/clock.h"
#include "daemon/archive.h"
#include "daemon/log.h"
#include "daemon/notify.h"
#include "daemon/results.h"

#define BACKOFF_MAX_S 60
#define MAX_LISTENERS 8
#define MAX_COUNTERS 4

struct counters_src {
	facetd_counters_fn *fn;
	void *user;
};

struct facetd_ctl {
	sd_event *ev;
	char config_path[FACET_PATH_MAX];
	struct facet_config *cfg;          /* configuration in force */
	struct facet_config *pending_cfg;  /* reloaded while busy: applied when idle */
	struct facetd_worker *worker;
	sd_event_source *worker_src;
	struct facet_archive *archive;     /* NULL when it cannot be opened */
	uint64_t started_usec;             /* CLOCK_MONOTONIC */
	/* Worker news already handled by the loop. */
	uint64_t seen_result_id, seen_open_seq;
	/* Camera fault handling: one log line per fault, retries with back-off. */
	sd_event_source *reopen_timer;
	unsigned backoff_s;
	bool fault_logged;
	/* Alignment light: automatic off, and its on-time. */
	sd_event_source *lights_timer;
	int align_light;
	uint64_t align_since_usec;
	double align_on_s;
	/* STATUS= throttling. */
	char last_status[256];
	uint64_t last_status_usec;
	bool quitting;
	struct facetd_ctl_listener listeners[MAX_LISTENERS];
	int n_listeners;
	struct counters_src counters[MAX_COUNTERS];
	int n_counters;
};

void facetd_print_config_errors(FILE *f, const struct facet_config_errors *errs, const char *path,
				int r, bool as_log)
{
	if (errs->n == 0) {
		if (as_log)
			log_err("%s: %s", path, strerror(-r));
		else
			fprintf(f, "%s: %s\n", path, strerror(-r));
	}
	for (size_t i = 0; i < errs->n; i++) {
		if (as_log)
			log_err("%s", errs->lines[i]);
		else
			fprintf(f, "%s\n", errs->lines[i]);
	}
}

/* --- alignment light -------------------------------------------------- */

static void notify_changed(struct facetd_ctl *d)
{
	struct facetd_snapshot s;

	facetd_worker_snapshot(d->worker, &s);
	for (int i = 0; i < d->n_listeners; i++)
		if (d->listeners[i].changed)
			d->listeners[i].changed(d->listeners[i].user, &s);
}

/* The alignment light now on (-1: none): adds up the on-time. */
static void account_light(struct facetd_ctl *d, int index)
{
	uint64_t now = facet_mono_us();

	if (d->align_light >= 0)
		d->align_on_s += (double)(now - d->align_since_usec) / 1e6;
	d->align_light = index;
	d->align_since_usec = now;
}

static int on_lights_timeout(sd_event_source *src, uint64_t usec, void *user)
{
	struct facetd_ctl *d = user;
	struct facet_err err = { "" };
	int r;

	(void)src;
	(void)usec;
	r = facetd_worker_light(d->worker, -1, &err);
	if (r == 0) {
		account_light(d, -1);
		notify_changed(d);
	}
	if (r == 0)
		log_info("alignment light switched off after %d s", d->cfg->daemon.lights_timeout_s);
	else if (r != -EBUSY)   /* busy: a measurement owns the lights now */
		log_warn("alignment light auto-off failed: %s", err.msg);
	return 0;
}

int facetd_ctl_lights_set(struct facetd_ctl *d, int index, struct facet_err *err)
{
	int r = facetd_worker_light(d->worker, index, err);

	if (r < 0)
		return r;
	account_light(d, index);
	notify_changed(d);
	if (index >= 0 && d->cfg->daemon.lights_timeout_s > 0) {
		sd_event_source_set_time_relative(d->lights_timer,
						  (uint64_t)d->cfg->daemon.lights_timeout_s * 1000000ULL);
		sd_event_source_set_enabled(d->lights_timer, SD_EVENT_ONESHOT);
		log_info("alignment light %s on (auto-off in %d s)", d->cfg->lights[index].id,
			 d->cfg->daemon.lights_timeout_s);
	} else {
		sd_event_source_set_enabled(d->lights_timer, SD_EVENT_OFF);
		if (index < 0)
			log_info("alignment lights off");
	}
	return 0;
}

/* --- rig open, faults, back-off --------------------------------------- */

static void open_rig(struct facetd_ctl *d)
{
	struct facet_config *dup = facet_config_dup(d->cfg);

	if (!dup) {
		log_err("out of memory copying the configuration");
		return;
	}
	if (facetd_worker_open(d->worker, dup) < 0)
		log_debug("open deferred: worker busy");
}

static int on_reopen(sd_event_source *src, uint64_t usec, void *user)
{
	(void)src;
	(void)usec;
	open_rig(user);
	return 0;
}

static void handle_open_result(struct facetd_ctl *d, const struct facetd_snapshot *s)
{
	if (s->state != FACETD_FAULT) {
		if (d->fault_logged)
			log_notice("camera back: %s", s->describe);
		else
			log_info("rig open: %s", s->describe);
		d->fault_logged = false;
		d->backoff_s = 0;
		return;
	}
	/* Log a fault once, not at every retry. */
	d->backoff_s = d->backoff_s ? d->backoff_s * 2 : 1;
	if (d->backoff_s > BACKOFF_MAX_S)
		d->backoff_s = BACKOFF_MAX_S;
	if (!d->fault_logged)
		log_err("camera fault: %s; retrying with back-off (1 s doubling to %d s)", s->fault,
			BACKOFF_MAX_S);
	d->fault_logged = true;
	if (d->quitting)
		return;
	sd_event_source_set_time_relative(d->reopen_timer, (uint64_t)d->backoff_s * 1000000ULL);
	sd_event_source_set_enabled(d->reopen_timer, SD_EVENT_ONESHOT);
}

/* --- reload ------------------------------------------------------------ */

static bool http_changed(const struct facet_http_cfg *a, const struct facet_http_cfg *b)
{
	return strcmp(a->listen, b->listen) || strcmp(a->token_file, b->token_file) ||
	       strcmp(a->tls_cert, b->tls_cert) || strcmp(a->tls_key, b->tls_key) ||
	       strcmp(a->web_dir, b->web_dir) || a->live_fps != b->live_fps ||
	       a->max_connections != b->max_connections;
}

static void apply_config(struct facetd_ctl *d, struct facet_config *cfg)
{
	if (strcmp(cfg->daemon.socket, d->cfg->daemon.socket))
		log_warn("[daemon] socket changed to %s: takes effect at the next restart",
			 cfg->daemon.socket);
	if (http_changed(&cfg->http, &d->cfg->http) || strcmp(cfg->camera.device, d->cfg->camera.device))
		log_warn("[http] or the replay frame set changed: the HTTP server and live view "
			 "take it at the next restart");
	facet_config_free(d->cfg);
	d->cfg = cfg;
	account_light(d, -1);   /* the rig is reopened with every LED off */
	sd_event_source_set_enabled(d->lights_timer, SD_EVENT_OFF);
	sd_event_source_set_enabled(d->reopen_timer, SD_EVENT_OFF);
	d->backoff_s = 0;
	d->fault_logged = false;
	open_rig(d);
	log_info("configuration %s reloaded", d->config_path);
}

int facetd_ctl_reload(struct facetd_ctl *d, json_t **errors_out)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	int r = facet_config_load(d->config_path, &cfg, &errs);

	if (r < 0) {
		json_t *arr = json_array();
		log_err("reload: %s has errors; keeping the configuration in force", d->config_path);
		facetd_print_config_errors(stderr, &errs, d->config_path, r, true);
		for (size_t i = 0; i < errs.n; i++)
			json_array_append_new(arr, json_string(errs.lines[i]));
		if (errs.n == 0)
			json_array_append_new(arr, json_sprintf("%s: %s", d->config_path, strerror(-r)));
		facet_config_errors_free(&errs);
		if (errors_out)
			*errors_out = arr;
		else
			json_decref(arr);
		return -EINVAL;
	}
	facet_config_errors_free(&errs);
	if (facetd_worker_busy(d->worker)) {
		facet_config_free(d->pending_cfg);
		d->pending_cfg = cfg;
		log_info("reload: configuration valid; applied after the running job");
		return 0;
	}
	apply_config(d, cfg);
	return 0;
}

/* --- worker news ------------------------------------------------------- */

static void update_status(struct facetd_ctl *d, const struct facetd_snapshot *s)
{
	char text[256];
	uint64_t now = facet_mono_us();

	switch (s->state) {
	case FACETD_MEASURING:
	case FACETD_FITTING:
		snprintf(text, sizeof(text), "%s %s: %s %zu/%zu (%.0f%%)", facetd_state_name(s->state),
			 s->current_sample, s->stage, s->done, s->total, 100.0 * s->progress);
		break;
	case FACETD_FAULT:
		snprintf(text, sizeof(text), "fault: %.200s", s->fault);
		break;
	default:
		snprintf(text, sizeof(text), "%s; %llu measurements done", facetd_state_name(s->state),
			 (unsigned long long)s->n_ok);
	}
	/* Progress at most twice a second; state changes at once. */
	if (!strcmp(text, d->last_status))
		return;
	if (strncmp(text, d->last_status, 8) == 0 && now - d->last_status_usec < 500000)
		return;
	snprintf(d->last_status, sizeof(d->last_status), "%s", text);
	d->last_status_usec = now;
	facetd_notify_status(text);
}

static int on_worker(sd_event_source *src, int fd, uint32_t revents, void *user)
{
	struct facetd_ctl *d = user;
	struct facetd_snapshot s;

	(void)src;
	(void)fd;
	(void)revents;
	facetd_worker_drain(d->worker);
	facetd_worker_snapshot(d->worker, &s);
	if (s.last.id != d->seen_result_id) {
		d->seen_result_id = s.last.id;
		for (int i = 0; i < d->n_listeners; i++)
			if (d->listeners[i].result)
				d->listeners[i].result(d->listeners[i].user, &s.last);
	}
	if (s.open_seq != d->seen_open_seq && s.state != FACETD_OPENING) {
		d->seen_open_seq = s.open_seq;
		handle_open_result(d, &s);
	}
	if (d->pending_cfg && !facetd_worker_busy(d->worker)) {
		struct facet_config *cfg = d->pending_cfg;
		d->pending_cfg = NULL;
		apply_config(d, cfg);
	}
	update_status(d, &s);
	for (int i = 0; i < d->n_listeners; i++)
		if (d->listeners[i].changed)
			d->listeners[i].changed(d->listeners[i].user, &s);
	return 0;
}

/* --- lifecycle ---------------------------------------------------------- */

int facetd_ctl_new(sd_event *ev, const char *config_path, struct facet_config *cfg,
		   struct facetd_ctl **out, struct facet_err *err)
{
	struct facetd_ctl *d = calloc(1, sizeof(*d));
	int r;

	if (!d) {
		facet_config_free(cfg);
		return facet_err_set(err, -ENOMEM, "out of memory");
	}
	d->ev = sd_event_ref(ev);
	d->cfg = cfg;
	d->started_usec = facet_mono_us();
	d->align_light = -1;
	snprintf(d->config_path, sizeof(d->config_path), "%s", config_path);
	if ((r = sd_event_add_time_relative(ev, &d->reopen_timer, CLOCK_MONOTONIC, 1000000, 0,
					    on_reopen, d)) < 0 ||
	    (r = sd_event_add_time_relative(ev, &d->lights_timer, CLOCK_MONOTONIC, 1000000, 0,
					    on_lights_timeout, d)) < 0) {
		facetd_ctl_free(d);
		return facet_err_set(err, r, "timers: %s", strerror(-r));
	}
	sd_event_source_set_enabled(d->reopen_timer, SD_EVENT_OFF);
	sd_event_source_set_enabled(d->lights_timer, SD_EVENT_OFF);
	if ((r = facetd_worker_new(&d->worker, err)) < 0) {
		facetd_ctl_free(d);
		return r;
	}
	if ((r = sd_event_add_io(ev, &d->worker_src, facetd_worker_fd(d->worker), EPOLLIN, on_worker,
				 d)) < 0) {
		facetd_ctl_free(d);
		return facet_err_set(err, r, "worker: cannot watch its eventfd: %s", strerror(-r));
	}
	*out = d;
	return 0;
}

void facetd_ctl_start(struct facetd_ctl *d)
{
	int n;

	/* The worker writes a row as each measurement ends; ids continue
	 * from the last one archived. Measurements run without an archive. */
	if ((d->archive = facetd_archive_open(d->cfg))) {
		uint64_t last = 0;
		facet_archive_max_id(d->archive, &last, NULL);
		facetd_worker_set_archive(d->worker, d->archive, last + 1);
	}
	if ((n = facetd_remove_stale_tmp(d->cfg->output.directory)) > 0)
		log_notice("removed %d unfinished result director%s left by an earlier run", n,
			   n == 1 ? "y" : "ies");
	open_rig(d);
}

bool facetd_ctl_quit(struct facetd_ctl *d)
{
	d->quitting = true;
	sd_event_source_set_enabled(d->reopen_timer, SD_EVENT_OFF);
	return facetd_worker_abort(d->worker);
}

int facetd_ctl_stop(struct facetd_ctl *d, int *sim_after)
{
	int r = facetd_worker_stop(d->worker, sim_after);

	/* The worker thread is joined: nothing writes rows any more. */
	facetd_worker_set_archive(d->worker, NULL, 0);
	facet_archive_close(d->archive);
	d->archive = NULL;
	return r;
}

void facetd_ctl_free(struct facetd_ctl *d)
{
	if (!d)
		return;
	sd_event_source_disable_unref(d->worker_src);
	facetd_worker_free(d->worker);
	facet_archive_close(d->archive);   /* after the worker that writes to it */
	sd_event_source_disable_unref(d->reopen_timer);
	sd_event_source_disable_unref(d->lights_timer);
	facet_config_free(d->pending_cfg);
	facet_config_free(d->cfg);
	sd_event_unref(d->ev);
	free(d);
}

int facetd_ctl_add_listener(struct facetd_ctl *d, const struct facetd_ctl_listener *l)
{
	if (d->n_listeners >= MAX_LISTENERS)
		return -ENOSPC;
	d->listeners[d->n_listeners++] = *l;
	return 0;
}

int facetd_ctl_add_counters(struct facetd_ctl *d, facetd_counters_fn *fn, void *user)
{
	if (d->n_counters >= MAX_COUNTERS)
		return -ENOSPC;
	d->counters[d->n_counters++] = (struct counters_src){ fn, user };
	return 0;
}

void facetd_ctl_counters_json(struct facetd_ctl *d, json_t *counters)
{
	for (int i = 0; i < d->n_counters; i++)
		d->counters[i].fn(d->counters[i].user, counters);
}

/* --- queries and actions ------------------------------------------------ */

void facetd_ctl_snapshot(struct facetd_ctl *d, struct facetd_snapshot *s)
{
	facetd_worker_snapshot(d->worker, s);
}

struct facet_archive *facetd_ctl_archive(struct facetd_ctl *d)
{
	return d->archive;
}

const struct facet_config *facetd_ctl_config(const struct facetd_ctl *d)
{
	return d->cfg;
}

const char *facetd_ctl_config_path(const struct facetd_ctl *d)
{
	return d->config_path;
}

double facetd_ctl_uptime_s(const struct facetd_ctl *d)
{
	return (double)(facet_mono_us() - d->started_usec) / 1e6;
}

bool facetd_ctl_reload_pending(const struct facetd_ctl *d)
{
	return d->pending_cfg != NULL;
}

double facetd_ctl_alignment_on_s(const struct facetd_ctl *d)
{
	return d->align_on_s +
	       (d->align_light >= 0 ? (double)(facet_mono_us() - d->align_since_usec) / 1e6 : 0);
}

bool facetd_ctl_busy(struct facetd_ctl *d)
{
	return facetd_worker_busy(d->worker);
}

int facetd_ctl_measure(struct facetd_ctl *d, const char *sample, uint64_t *id,
		       struct facet_err *err)
{
	int r;

	if (d->quitting)
		return facet_err_set(err, -ESHUTDOWN, "facetd is shutting down");
	if ((r = facetd_worker_measure(d->worker, sample, id, err)) < 0)
		return r;
	/* The measurement switches the lights itself. */
	sd_event_source_set_enabled(d->lights_timer, SD_EVENT_OFF);
	account_light(d, -1);
	return 0;
}

bool facetd_ctl_abort(struct facetd_ctl *d, const char *who)
{
	bool running = facetd_worker_abort(d->worker);

	if (running)
		log_notice("abort requested over %s", who);
	return running;
}
