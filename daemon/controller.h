/* The daemon's controller: the one owner of facetd's state — the
 * configuration in force (and one reloaded while busy), the measurement
 * worker, the camera re-open back-off, the alignment light's auto-off timer
 * and the STATUS= line. Front ends (the control socket through commands.c,
 * the HTTP server) act only through these functions and hear about changes
 * through listeners; the controller calls nothing of theirs by name.
 * Everything here runs on the event-loop thread. */
#ifndef FACETD_CONTROLLER_H
#define FACETD_CONTROLLER_H

#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>

#include <jansson.h>
#include <systemd/sd-event.h>

#include "common/err.h"
#include "config/config.h"
#include "daemon/worker.h"

struct facetd_ctl;

/* Told about worker news on the loop thread. changed: state or progress
 * (at most every 50 ms during a measurement); result: a measurement ended
 * (done, failed or aborted), before the changed call of the same wake-up.
 * changed also follows an alignment light switched on or off. */
struct facetd_ctl_listener {
	void (*changed)(void *user, const struct facetd_snapshot *s);
	void (*result)(void *user, const struct facetd_result *r);
	void *user;
};

/* Adds a front end's counters to an object (the status "counters"). */
typedef void facetd_counters_fn(void *user, json_t *counters);

/* Takes cfg (also on error). config_path is the file reload reads. */
int facetd_ctl_new(sd_event *ev, const char *config_path, struct facet_config *cfg,
		   struct facetd_ctl **out, struct facet_err *err);
/* Removes stale temporaries and starts opening the rig. */
void facetd_ctl_start(struct facetd_ctl *c);
/* Asks a running measurement to stop and refuses new ones (shutdown);
 * true when one was running. */
bool facetd_ctl_quit(struct facetd_ctl *c);
/* Joins the worker and closes the rig: see facetd_worker_stop(). */
int facetd_ctl_stop(struct facetd_ctl *c, int *sim_after);
void facetd_ctl_free(struct facetd_ctl *c);   /* accepts NULL */

int facetd_ctl_add_listener(struct facetd_ctl *c, const struct facetd_ctl_listener *l);
int facetd_ctl_add_counters(struct facetd_ctl *c, facetd_counters_fn *fn, void *user);
void facetd_ctl_counters_json(struct facetd_ctl *c, json_t *counters);

/* State for answers. */
void facetd_ctl_snapshot(struct facetd_ctl *c, struct facetd_snapshot *s);
const struct facet_config *facetd_ctl_config(const struct facetd_ctl *c);
const char *facetd_ctl_config_path(const struct facetd_ctl *c);
double facetd_ctl_uptime_s(const struct facetd_ctl *c);
bool facetd_ctl_reload_pending(const struct facetd_ctl *c);
bool facetd_ctl_busy(struct facetd_ctl *c);
/* The measurement archive (SPEC §9), opened by facetd_ctl_start(); NULL
 * when it could not be opened. */
struct facet_archive *facetd_ctl_archive(struct facetd_ctl *c);
/* Seconds an alignment light has been on since start. */
double facetd_ctl_alignment_on_s(const struct facetd_ctl *c);

/* Actions; negative errno with err filled: -EBUSY (a job runs), -ENODEV
 * (no rig), -ESHUTDOWN (stopping). */
int facetd_ctl_measure(struct facetd_ctl *c, const char *sample, uint64_t *id,
		       struct facet_err *err);
bool facetd_ctl_abort(struct facetd_ctl *c, const char *who);
/* Alignment light: index into the lights or -1 for off; auto-off timer. */
int facetd_ctl_lights_set(struct facetd_ctl *c, int index, struct facet_err *err);
/* Re-reads the configuration file. -EINVAL with *errors_out (may be NULL)
 * an array of error lines; the old configuration stays in force. */
int facetd_ctl_reload(struct facetd_ctl *c, json_t **errors_out);

/* Prints "FILE:LINE: key: reason" lines (or path: strerror(-r)) to f, or
 * logs them with as_log. */
void facetd_print_config_errors(FILE *f, const struct facet_config_errors *errs, const char *path,
				int r, bool as_log);

#endif
