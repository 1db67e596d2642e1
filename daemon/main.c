/* facetd: the unattended measurement service (SPEC §7, docs/daemon.md).
 * The event loop (sd-event) serves the control socket, signals, timers and
 * systemd notifications; one worker thread owns the rig and runs one
 * measurement at a time. */
#include <errno.h>
#include <getopt.h>
#include <locale.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>

#include <systemd/sd-daemon.h>

#include "common/clock.h"
#include "daemon/facetd.h"
#include "daemon/log.h"
#include "daemon/notify.h"
#include "daemon/results.h"

#define BACKOFF_MAX_S 60

static void print_errors(FILE *f, const struct facet_config_errors *errs, const char *path, int r,
			 bool as_log)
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

static int check_config(const char *path)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	int r = facet_config_load(path, &cfg, &errs);

	if (r < 0)
		print_errors(stderr, &errs, path, r, false);
	else
		printf("configuration OK\n");
	facet_config_errors_free(&errs);
	facet_config_free(cfg);
	return r < 0 ? 1 : 0;
}

/* --- alignment light -------------------------------------------------- */

static int on_lights_timeout(sd_event_source *src, uint64_t usec, void *user)
{
	struct facetd *d = user;
	struct facet_err err = { "" };
	int r;

	(void)src;
	(void)usec;
	r = facetd_worker_light(d->worker, -1, &err);
	if (r == 0)
		log_info("alignment light switched off after %d s", d->cfg->daemon.lights_timeout_s);
	else if (r != -EBUSY)   /* busy: a measurement owns the lights now */
		log_warn("alignment light auto-off failed: %s", err.msg);
	return 0;
}

int facetd_lights_set(struct facetd *d, int index, struct facet_err *err)
{
	int r = facetd_worker_light(d->worker, index, err);

	if (r < 0)
		return r;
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

static void open_rig(struct facetd *d)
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

static void handle_open_result(struct facetd *d, const struct facetd_snapshot *s)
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

static void apply_config(struct facetd *d, struct facet_config *cfg)
{
	if (strcmp(cfg->daemon.socket, d->cfg->daemon.socket))
		log_warn("[daemon] socket changed to %s: takes effect at the next restart",
			 cfg->daemon.socket);
	facet_config_free(d->cfg);
	d->cfg = cfg;
	sd_event_source_set_enabled(d->lights_timer, SD_EVENT_OFF);
	sd_event_source_set_enabled(d->reopen_timer, SD_EVENT_OFF);
	d->backoff_s = 0;
	d->fault_logged = false;
	open_rig(d);
	log_info("configuration %s reloaded", d->config_path);
}

int facetd_reload(struct facetd *d, json_t **errors_out)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	int r = facet_config_load(d->config_path, &cfg, &errs);

	if (r < 0) {
		json_t *arr = json_array();
		log_err("reload: %s has errors; keeping the configuration in force", d->config_path);
		print_errors(stderr, &errs, d->config_path, r, true);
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

static void update_status(struct facetd *d, const struct facetd_snapshot *s)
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
	struct facetd *d = user;
	struct facetd_snapshot s;

	(void)src;
	(void)fd;
	(void)revents;
	facetd_worker_drain(d->worker);
	facetd_worker_snapshot(d->worker, &s);
	if (s.last.id != d->seen_result_id) {
		json_t *reply = facetd_result_json(&s.last);
		json_t *wrap = json_pack("{s:b, s:I, s:o}", "ok", s.last.ok, "id",
					 (json_int_t)s.last.id, "result", reply);
		if (!s.last.ok)
			json_object_set_new(wrap, "error", json_string(s.last.error));
		d->seen_result_id = s.last.id;
		facetd_server_complete(d->server, s.last.id, wrap);
		json_decref(wrap);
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
	return 0;
}

/* --- signals ----------------------------------------------------------- */

static int on_term(sd_event_source *src, const struct signalfd_siginfo *si, void *user)
{
	struct facetd *d = user;

	(void)src;
	if (d->quitting)
		return 0;
	d->quitting = true;
	log_notice("%s: stopping%s", strsignal((int)si->ssi_signo),
		   facetd_worker_abort(d->worker) ? "; aborting the running measurement" : "");
	facetd_notify_stopping();
	sd_event_exit(d->ev, 0);
	return 0;
}

static int on_hup(sd_event_source *src, const struct signalfd_siginfo *si, void *user)
{
	(void)src;
	(void)si;
	log_info("SIGHUP: reloading %s", ((struct facetd *)user)->config_path);
	facetd_reload(user, NULL);
	return 0;
}

/* --- setup ------------------------------------------------------------- */

/* Room for MAX_CLIENTS control connections plus the rig: the soft limit
 * of open files is often 1024; raise it to the hard limit (capped). */
static void raise_fd_limit(void)
{
	struct rlimit rl;

	if (getrlimit(RLIMIT_NOFILE, &rl) < 0 || rl.rlim_cur >= 4096)
		return;
	rl.rlim_cur = rl.rlim_max < 4096 ? rl.rlim_max : 4096;
	if (setrlimit(RLIMIT_NOFILE, &rl) < 0)
		log_debug("setrlimit(RLIMIT_NOFILE): %s", strerror(errno));
}

static int setup_loop(struct facetd *d)
{
	sigset_t ss;
	int r;

	/* Blocked before the worker thread exists, so it inherits the mask
	 * and only the loop's signalfd sees them. */
	sigemptyset(&ss);
	sigaddset(&ss, SIGTERM);
	sigaddset(&ss, SIGINT);
	sigaddset(&ss, SIGHUP);
	if (pthread_sigmask(SIG_BLOCK, &ss, NULL) != 0)
		return -errno;
	signal(SIGPIPE, SIG_IGN);
	if ((r = sd_event_default(&d->ev)) < 0 ||
	    (r = sd_event_add_signal(d->ev, NULL, SIGTERM, on_term, d)) < 0 ||
	    (r = sd_event_add_signal(d->ev, NULL, SIGINT, on_term, d)) < 0 ||
	    (r = sd_event_add_signal(d->ev, NULL, SIGHUP, on_hup, d)) < 0 ||
	    (r = sd_event_add_time_relative(d->ev, &d->reopen_timer, CLOCK_MONOTONIC, 1000000, 0,
					    on_reopen, d)) < 0 ||
	    (r = sd_event_add_time_relative(d->ev, &d->lights_timer, CLOCK_MONOTONIC, 1000000, 0,
					    on_lights_timeout, d)) < 0)
		return r;
	sd_event_source_set_enabled(d->reopen_timer, SD_EVENT_OFF);
	sd_event_source_set_enabled(d->lights_timer, SD_EVENT_OFF);
	return 0;
}

static int run(struct facetd *d)
{
	struct facet_err err = { "" };
	uint64_t t_stop;
	int r, n, before, sim_after;

	raise_fd_limit();
	if ((r = setup_loop(d)) < 0) {
		log_err("event loop setup: %s", strerror(-r));
		return 1;
	}
	if (facetd_server_new(d, &d->server, &err) < 0) {
		log_err("control socket: %s", err.msg);
		return 1;
	}
	if (facetd_output_lock(d->cfg->output.directory, &err) == -EBUSY) {
		log_err("%s", err.msg);
		facetd_server_free(d->server);
		return 1;
	}
	if (facetd_worker_new(&d->worker, &err) < 0 ||
	    sd_event_add_io(d->ev, NULL, facetd_worker_fd(d->worker), EPOLLIN, on_worker, d) < 0) {
		log_err("worker: %s", err.msg[0] ? err.msg : "cannot watch its eventfd");
		return 1;
	}
	if ((n = facetd_remove_stale_tmp(d->cfg->output.directory)) > 0)
		log_notice("removed %d unfinished result director%s left by an earlier run", n,
			   n == 1 ? "y" : "ies");
	facetd_notify_watchdog_setup(d->ev);
	open_rig(d);
	facetd_notify_ready("starting: opening the rig");
	log_info("facetd %s ready (config %s)", FACETD_VERSION, d->config_path);

	r = sd_event_loop(d->ev);
	t_stop = facet_mono_us();
	facetd_server_fail_waiting(d->server, "facetd is shutting down; measurement aborted");
	facetd_server_free(d->server);
	d->server = NULL;
	/* Joins the worker: the measurement stops at its next abort check,
	 * its temporary directory is removed and every LED is switched off. */
	before = facetd_worker_stop(d->worker, &sim_after);
	facetd_worker_free(d->worker);
	d->worker = NULL;
	if (before != -1 || sim_after >= 0) {
		log_err("stopped in %.2f s, but a light was still on (state %d, sim %d)",
			(double)(facet_mono_us() - t_stop) / 1e6, before, sim_after);
		return 1;
	}
	log_info("stopped in %.2f s; all lights off%s", (double)(facet_mono_us() - t_stop) / 1e6,
		 sim_after == -1 ? " (sim bench: all off)" : "");
	return r < 0 ? 1 : 0;
}

static void usage(FILE *f)
{
	fprintf(f, "usage: facetd [-c FILE] [--check-config]\n"
		   "  -c, --config FILE   configuration (default %s)\n"
		   "      --check-config  print every error of FILE (or \"configuration OK\") and exit\n"
		   "  -h, --help          this text\n"
		   "      --version       print the version\n",
		FACETD_DEFAULT_CONFIG);
}

int main(int argc, char **argv)
{
	static const struct option opts[] = {
		{ "config", required_argument, NULL, 'c' },
		{ "check-config", no_argument, NULL, 'C' },
		{ "help", no_argument, NULL, 'h' },
		{ "version", no_argument, NULL, 'V' },
		{ NULL, 0, NULL, 0 },
	};
	static struct facetd d;
	struct facet_config_errors errs = { 0 };
	const char *path = FACETD_DEFAULT_CONFIG;
	bool check = false;
	int c, r;

	setlocale(LC_ALL, "C");
	if (getenv("FACETD_DEBUG"))
		facetd_log_set_max(LOG_DEBUG);
	while ((c = getopt_long(argc, argv, "c:h", opts, NULL)) != -1) {
		switch (c) {
		case 'c': path = optarg; break;
		case 'C': check = true; break;
		case 'h': usage(stdout); return 0;
		case 'V': printf("facetd %s\n", FACETD_VERSION); return 0;
		default: usage(stderr); return 2;
		}
	}
	if (optind < argc) {
		fprintf(stderr, "facetd: unexpected argument '%s'\n", argv[optind]);
		usage(stderr);
		return 2;
	}
	if (check)
		return check_config(path);

	/* Absolute, so that status names it unambiguously and reload finds it. */
	if (!realpath(path, d.config_path))
		snprintf(d.config_path, sizeof(d.config_path), "%s", path);
	d.started_usec = facet_mono_us();
	r = facet_config_load(d.config_path, &d.cfg, &errs);
	if (r < 0) {
		print_errors(stderr, &errs, path, r, true);
		log_err("not starting: fix %s (facetd --check-config -c %s lists every error)", path,
			path);
		facet_config_errors_free(&errs);
		return 1;
	}
	facet_config_errors_free(&errs);
	r = run(&d);
	facet_config_free(d.pending_cfg);
	facet_config_free(d.cfg);
	sd_event_source_disable_unref(d.reopen_timer);
	sd_event_source_disable_unref(d.lights_timer);
	sd_event_unref(d.ev);
	return r;
}
