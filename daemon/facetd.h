/* facetd's state shared by the event loop's parts (main.c: lifecycle,
 * signals, reload, reopen back-off, alignment-light timer; server.c:
 * control socket; commands.c: the protocol's requests). Everything here is
 * touched by the event-loop thread only; the worker has its own state. */
#ifndef FACETD_FACETD_H
#define FACETD_FACETD_H

#include <stdbool.h>
#include <stdint.h>

#include <jansson.h>
#include <systemd/sd-event.h>

#include "config/config.h"
#include "daemon/worker.h"

#define FACETD_VERSION "0.1"
#define FACETD_DEFAULT_CONFIG "/etc/facet/facet.conf"

struct facetd_server;
struct facet_archive;
struct facetd_mqtt;

struct facetd_counters {
	uint64_t connections, requests, bad_requests, rejected_clients;
};

struct facetd {
	sd_event *ev;
	char config_path[FACET_PATH_MAX];
	struct facet_config *cfg;          /* configuration in force */
	struct facet_config *pending_cfg;  /* reloaded while busy: applied when idle */
	struct facetd_worker *worker;
	struct facetd_server *server;
	struct facet_archive *archive;     /* SPEC §9; NULL when it cannot be opened */
	struct facetd_mqtt *mqtt;          /* SPEC §10; NULL without [mqtt] broker */
	uint64_t started_usec;             /* CLOCK_MONOTONIC */
	struct facetd_counters counters;
	/* Worker news already handled by the loop. */
	uint64_t seen_result_id, seen_open_seq;
	/* Camera fault handling: one log line per fault, retries with back-off. */
	sd_event_source *reopen_timer;
	unsigned backoff_s;
	bool fault_logged;
	/* Alignment light: automatic off. */
	sd_event_source *lights_timer;
	/* STATUS= throttling. */
	char last_status[256];
	uint64_t last_status_usec;
	bool quitting;
};

/* main.c */
int facetd_reload(struct facetd *d, json_t **errors_out);
int facetd_lights_set(struct facetd *d, int index, struct facet_err *err);

/* commands.c: one request line -> reply object. Returns NULL and sets
 * *wait_id when the reply comes later (measure with wait=true). */
json_t *facetd_handle_request(struct facetd *d, const char *line, size_t len, uint64_t *wait_id);
json_t *facetd_status_json(struct facetd *d);
json_t *facetd_result_json(const struct facetd_result *r);
json_t *facetd_error_reply(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

/* server.c */
int facetd_server_new(struct facetd *d, struct facetd_server **out, struct facet_err *err);
void facetd_server_free(struct facetd_server *s);
/* Replies to every client waiting for measurement id. */
void facetd_server_complete(struct facetd_server *s, uint64_t id, json_t *reply);
/* Replies an error to every waiting client (shutdown). */
void facetd_server_fail_waiting(struct facetd_server *s, const char *why);
unsigned facetd_server_clients(const struct facetd_server *s);

#endif
