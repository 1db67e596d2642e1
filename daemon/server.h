/* The control socket: a listening Unix stream socket (ours, or passed by
 * systemd socket activation) and its clients, framing one JSON request per
 * line. Each complete line goes to the request handler; the server knows
 * nothing of what requests mean. */
#ifndef FACETD_SERVER_H
#define FACETD_SERVER_H

#include <stddef.h>
#include <stdint.h>

#include <jansson.h>
#include <systemd/sd-event.h>

#include "common/err.h"
#include "config/config.h"

/* One request line -> reply object (the server sends and frees it), or
 * NULL with *wait_id set: the reply comes with facetd_server_complete(). */
typedef json_t *facetd_request_fn(void *user, const char *line, size_t len, uint64_t *wait_id);

struct facetd_server;

struct facetd_server_counters {
	uint64_t connections, requests, bad_requests, rejected_clients;
};

int facetd_server_new(sd_event *ev, const struct facet_daemon_cfg *dc, facetd_request_fn *handler,
		      void *user, struct facetd_server **out, struct facet_err *err);
void facetd_server_free(struct facetd_server *s);
/* Replies to every client waiting for measurement id. */
void facetd_server_complete(struct facetd_server *s, uint64_t id, json_t *reply);
/* Replies an error to every waiting client (shutdown). */
void facetd_server_fail_waiting(struct facetd_server *s, const char *why);
unsigned facetd_server_clients(const struct facetd_server *s);
/* Adds connections, clients, requests, bad_requests and rejected_clients
 * to a status "counters" object (s: struct facetd_server *). */
void facetd_server_counters_json(void *s, json_t *counters);

#endif
