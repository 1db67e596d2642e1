/* Internals shared by http.c (server, routing, security), http_api.c (the
 * JSON endpoints and /metrics) and http_stream.c (events and live view). */
#ifndef FACETD_HTTP_INT_H
#define FACETD_HTTP_INT_H

#include <stdbool.h>
#include <stdint.h>

#include <jansson.h>
#include <microhttpd.h>

#include "daemon/controller.h"
#include "daemon/http.h"
#include "daemon/live.h"

#define HTTP_MAX_BODY 16384

struct http_stream;

struct facetd_http {
	sd_event *ev;
	struct facetd_ctl *ctl;
	struct MHD_Daemon *mhd;
	sd_event_source *io, *timer;
	unsigned char token_sha[32];
	bool have_token;
	char web_dir[FACET_PATH_MAX];
	/* Streams (events and live), for waking and ending them. */
	struct http_stream *streams;
	unsigned n_events, n_live, n_live_overlay;
	sd_event_source *live_timer, *keepalive_timer;
	struct facetd_live *live;
	char live_error[FACET_ERR_MAX];
	uint64_t live_period_usec;
	bool stopping;
	/* What the last events told, to send only changes. */
	int last_state;
	double last_progress;
	uint64_t last_live_event_usec;
	/* Counters. */
	uint64_t requests, responses_4xx, responses_5xx, unauthorized, connections;
	unsigned clients;
	double led_on_s;
};

/* Request context (con_cls): the body as it arrives. */
struct http_req {
	char *body;
	size_t len;
	bool too_big;
};

/* Sets Content-Type and the headers every answer carries; no-store on the
 * API, the page's Content-Security-Policy otherwise. */
void http_headers(struct MHD_Response *r, const char *type, bool api);
/* Adds the headers, queues and drops the caller's reference. */
enum MHD_Result http_queue(struct MHD_Connection *c, unsigned status, struct MHD_Response *r,
			   const char *type, bool api);
/* 200 with the file fd (closed in every case). */
enum MHD_Result http_fd(struct MHD_Connection *c, int fd, uint64_t size, const char *type,
			bool api);
/* Content-Type by file name ending, NULL when unknown. */
const char *http_file_type(const char *name);
enum MHD_Result http_json(struct MHD_Connection *c, unsigned status, json_t *o);
enum MHD_Result http_error(struct MHD_Connection *c, unsigned status, const char *fmt, ...)
	__attribute__((format(printf, 3, 4)));
enum MHD_Result http_buffer(struct MHD_Connection *c, unsigned status, const char *type,
			    void *data, size_t len, bool api);
unsigned http_status_of(int rc);
/* Runs MHD from the loop soon (after resuming a connection). */
void http_kick(struct facetd_http *h);

/* http_api.c */
enum MHD_Result http_api(struct facetd_http *h, struct MHD_Connection *c, const char *url,
			 const char *method, struct http_req *rq);
enum MHD_Result http_metrics(struct facetd_http *h, struct MHD_Connection *c);

/* http_stream.c */
enum MHD_Result http_events(struct facetd_http *h, struct MHD_Connection *c);
enum MHD_Result http_live(struct facetd_http *h, struct MHD_Connection *c);
enum MHD_Result http_snapshot(struct facetd_http *h, struct MHD_Connection *c);
int http_streams_start(struct facetd_http *h, struct facet_err *err);
/* Ends every stream (resumes the suspended ones) before MHD stops; the
 * timers and the live view go after it, with http_streams_free. */
void http_streams_stop(struct facetd_http *h);
void http_streams_free(struct facetd_http *h);
/* Controller news for the event streams. */
void http_on_changed(void *user, const struct facetd_snapshot *s);
void http_on_result(void *user, const struct facetd_result *r);

#endif
