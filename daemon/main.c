/* facetd: the unattended measurement service (docs/daemon.md). main wires
 * the parts onto one event loop (sd-event): the controller (state, timers,
 * the worker thread that owns the rig), the control socket and the HTTP
 * server; it also handles signals and systemd notifications. */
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
#include "common/hugemem.h"
#include "daemon/archive.h"
#include "daemon/commands.h"
#include "daemon/controller.h"
#include "daemon/facetd.h"
#include "daemon/http.h"
#include "daemon/log.h"
#include "daemon/mqtt.h"
#include "daemon/notify.h"
#include "daemon/results.h"
#include "daemon/server.h"
#include "drivers/light.h"   /* FACET_LIGHT_UNKNOWN */

/* What main wires together; each part owns its own state. */
struct facetd {
	sd_event *ev;
	char config_path[FACET_PATH_MAX];
	struct facetd_ctl *ctl;
	struct facetd_server *server;
	struct facetd_http *http;
	struct facetd_mqtt *mqtt;          /* NULL without [mqtt] broker */
	bool quitting;
};

static int check_config(const char *path)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	int r = facet_config_load(path, &cfg, &errs);

	if (r < 0)
		facetd_print_config_errors(stderr, &errs, path, r, false);
	else
		printf("configuration OK\n");
	facet_config_errors_free(&errs);
	facet_config_free(cfg);
	return r < 0 ? 1 : 0;
}

/* --- wiring ------------------------------------------------------------ */

/* A measurement ended: answer the socket clients that waited for it. */
static void on_result(void *user, const struct facetd_result *r)
{
	struct facetd *d = user;
	json_t *reply = facetd_result_reply(r);

	facetd_server_complete(d->server, r->id, reply);
	json_decref(reply);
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
		   facetd_ctl_quit(d->ctl) ? "; aborting the running measurement" : "");
	facetd_notify_stopping();
	sd_event_exit(d->ev, 0);
	return 0;
}

static int on_hup(sd_event_source *src, const struct signalfd_siginfo *si, void *user)
{
	(void)src;
	(void)si;
	log_info("SIGHUP: reloading %s", ((struct facetd *)user)->config_path);
	facetd_ctl_reload(((struct facetd *)user)->ctl, NULL);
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
	    (r = sd_event_add_signal(d->ev, NULL, SIGHUP, on_hup, d)) < 0)
		return r;
	return 0;
}

/* --- MQTT (SPEC §10): a listener of the controller ------------------------ */

static void on_mqtt_state(void *user, const struct facetd_snapshot *s)
{
	facetd_mqtt_state(user, s);   /* retained TOPIC/state when it changed */
}

static void on_mqtt_result(void *user, const struct facetd_result *r)
{
	json_t *msg = facetd_measurement_json(r);

	facetd_mqtt_measurement(user, msg);   /* queued, QoS 1 */
	json_decref(msg);
}

static void mqtt_counters(void *user, json_t *counters)
{
	json_object_set_new(counters, "mqtt", facetd_mqtt_status_json(user));
}

static int start_mqtt(struct facetd *d)
{
	const struct facet_config *cfg = facetd_ctl_config(d->ctl);
	struct facetd_ctl_listener l = { on_mqtt_state, on_mqtt_result, NULL };

	/* A broker that is down is not an error: the client retries. */
	if (facetd_mqtt_new(d->ev, cfg, &d->mqtt) < 0) {
		log_err("mqtt: cannot set up the client for %s", cfg->mqtt.broker);
		return -EINVAL;
	}
	if (!d->mqtt)
		return 0;
	l.user = d->mqtt;
	facetd_ctl_add_listener(d->ctl, &l);
	facetd_ctl_add_counters(d->ctl, mqtt_counters, d->mqtt);
	return 0;
}

static int run(struct facetd *d, struct facet_config *cfg)
{
	static const struct facetd_ctl_listener waiters = { .result = on_result };
	struct facetd_ctl_listener l = waiters;
	struct facet_err err = { "" };
	uint64_t t_stop;
	int r, before, sim_after;

	raise_fd_limit();
	if ((r = setup_loop(d)) < 0) {
		facet_config_free(cfg);
		log_err("event loop setup: %s", strerror(-r));
		return 1;
	}
	/* The worker thread starts here: after setup_loop blocked the signals. */
	if (facetd_ctl_new(d->ev, d->config_path, cfg, &d->ctl, &err) < 0) {
		log_err("worker: %s", err.msg);
		return 1;
	}
	if (facetd_server_new(d->ev, &facetd_ctl_config(d->ctl)->daemon, facetd_handle_request,
			      d->ctl, &d->server, &err) < 0) {
		log_err("control socket: %s", err.msg);
		return 1;
	}
	/* One facetd per output directory: a second one stops here. */
	if (facetd_output_lock(facetd_ctl_config(d->ctl)->output.directory, &err) == -EBUSY) {
		log_err("%s", err.msg);
		facetd_server_free(d->server);
		d->server = NULL;
		return 1;
	}
	l.user = d;
	facetd_ctl_add_listener(d->ctl, &l);
	facetd_ctl_add_counters(d->ctl, facetd_server_counters_json, d->server);
	if (facetd_http_new(d->ev, d->ctl, &d->http, &err) < 0) {
		log_err("HTTP: %s", err.msg);
		return 1;
	}
	if (start_mqtt(d) < 0)
		return 1;
	facetd_notify_watchdog_setup(d->ev);
	facetd_ctl_start(d->ctl);
	facetd_notify_ready("starting: opening the rig");
	log_info("facetd %s ready (config %s)", FACETD_VERSION, d->config_path);

	r = sd_event_loop(d->ev);
	t_stop = facet_mono_us();
	facetd_server_fail_waiting(d->server, "facetd is shutting down; measurement aborted");
	facetd_server_free(d->server);
	d->server = NULL;
	facetd_http_free(d->http);   /* before the controller: it listens to it */
	d->http = NULL;
	/* Joins the worker: the measurement stops at its next abort check,
	 * its temporary directory is removed and every LED is switched off. */
	before = facetd_ctl_stop(d->ctl, &sim_after);
	facetd_ctl_free(d->ctl);
	d->ctl = NULL;
	facetd_mqtt_free(d->mqtt);   /* retained "offline", then disconnect */
	d->mqtt = NULL;
	if (before == FACET_LIGHT_UNKNOWN && sim_after < 0) {
		log_err("stopped in %.2f s, but the LED state could not be read back: check that "
			"every LED is off", (double)(facet_mono_us() - t_stop) / 1e6);
		return 1;
	}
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
	struct facet_config *cfg = NULL;
	const char *path = FACETD_DEFAULT_CONFIG;
	bool check = false;
	int c, r;

	facet_malloc_policy();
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
	r = facet_config_load(d.config_path, &cfg, &errs);
	if (r < 0) {
		facetd_print_config_errors(stderr, &errs, path, r, true);
		log_err("not starting: fix %s (facetd --check-config -c %s lists every error)", path,
			path);
		facet_config_errors_free(&errs);
		return 1;
	}
	facet_config_errors_free(&errs);
	r = run(&d, cfg);
	facetd_http_free(d.http);
	facetd_server_free(d.server);
	facetd_ctl_free(d.ctl);
	sd_event_unref(d.ev);
	return r;
}
