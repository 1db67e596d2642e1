/* Long-lived answers: the event stream (text/event-stream) and the live
 * view (multipart/x-mixed-replace JPEG). A stream with nothing to send
 * suspends its connection; news resumes it. Each stream has a bounded
 * backlog: a client that does not read is dropped, never waited for. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "common/buf.h"
#include "daemon/commands.h"
#include "daemon/http_int.h"
#include "daemon/log.h"

#define MAX_BACKLOG (2 * 1024 * 1024)
#define KEEPALIVE_USEC (15 * 1000000ULL)
#define PAUSED_PERIOD_USEC 1000000ULL
#define LIVE_EVENT_USEC 1000000ULL
#define BOUNDARY "facetframe"

enum stream_kind { STREAM_EVENTS, STREAM_LIVE };

struct http_stream {
	struct facetd_http *h;
	struct MHD_Connection *c;
	enum stream_kind kind;
	bool suspended, overflow, overlay;
	char *buf;
	size_t len, off, cap;
	uint64_t last_seq;
	struct http_stream *prev, *next;
};

static uint64_t mono_usec(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (uint64_t)ts.tv_sec * 1000000ULL + (uint64_t)ts.tv_nsec / 1000;
}

static void stream_append(struct http_stream *s, const void *data, size_t n)
{
	if (s->overflow)
		return;
	if (s->off > 0 && s->off == s->len)
		s->off = s->len = 0;
	if (s->len - s->off + n > MAX_BACKLOG) {
		s->overflow = true;   /* not reading: ends at the next read */
		return;
	}
	if (s->len + n > s->cap) {
		if (s->off > 0) {
			memmove(s->buf, s->buf + s->off, s->len - s->off);
			s->len -= s->off;
			s->off = 0;
		}
		if (facet_buf_reserve(&s->buf, &s->cap, s->len + n, 65536) < 0) {
			s->overflow = true;
			return;
		}
	}
	memcpy(s->buf + s->len, data, n);
	s->len += n;
}

static void stream_wake(struct http_stream *s)
{
	if (s->suspended) {
		s->suspended = false;
		MHD_resume_connection(s->c);
		http_kick(s->h);
	}
}

/* A live part from the newest frame when this stream has not sent it. */
static void live_fill(struct http_stream *s)
{
	struct facetd_live_frame *f = facetd_live_latest(s->h->live, s->overlay);
	const struct facet_config *cfg = facetd_ctl_config(s->h->ctl);
	char head[512];
	int n;

	if (!f)
		return;
	if (f->seq != s->last_seq) {
		n = snprintf(head, sizeof(head),
			     "--" BOUNDARY "\r\nContent-Type: image/jpeg\r\nContent-Length: %zu\r\n"
			     "X-Facet-Frame: %llu\r\nX-Facet-State: %s\r\nX-Facet-Light: %s\r\n\r\n",
			     f->len, (unsigned long long)f->seq, f->paused ? "paused" : "live",
			     f->light >= 0 && f->light < cfg->n_lights ? cfg->lights[f->light].id : "off");
		stream_append(s, head, (size_t)n);
		stream_append(s, f->jpeg, f->len);
		stream_append(s, "\r\n", 2);
		s->last_seq = f->seq;
	}
	facetd_live_frame_unref(f);
}

static ssize_t stream_read(void *cls, uint64_t pos, char *out, size_t max)
{
	struct http_stream *s = cls;
	size_t n;

	(void)pos;
	if (s->h->stopping)
		return MHD_CONTENT_READER_END_OF_STREAM;
	if (s->overflow)
		return MHD_CONTENT_READER_END_WITH_ERROR;
	if (s->off == s->len && s->kind == STREAM_LIVE && s->h->live)
		live_fill(s);
	if (s->off == s->len) {
		s->suspended = true;
		MHD_suspend_connection(s->c);
		return 0;
	}
	n = s->len - s->off < max ? s->len - s->off : max;
	memcpy(out, s->buf + s->off, n);
	s->off += n;
	return (ssize_t)n;
}

static void update_live_timer(struct facetd_http *h);

static void stream_free(void *cls)
{
	struct http_stream *s = cls;
	struct facetd_http *h = s->h;

	if (s->prev)
		s->prev->next = s->next;
	else
		h->streams = s->next;
	if (s->next)
		s->next->prev = s->prev;
	if (s->kind == STREAM_EVENTS) {
		h->n_events--;
	} else {
		h->n_live--;
		h->n_live_overlay -= s->overlay;
	}
	if (!h->stopping)
		update_live_timer(h);
	free(s->buf);
	free(s);
}

static enum MHD_Result stream_start(struct facetd_http *h, struct MHD_Connection *c,
				    struct http_stream *s, const char *type)
{
	struct MHD_Response *r = MHD_create_response_from_callback(MHD_SIZE_UNKNOWN, 64 * 1024,
								   stream_read, s, stream_free);
	enum MHD_Result ret;

	if (!r) {
		free(s->buf);
		free(s);
		return MHD_NO;
	}
	s->h = h;
	s->c = c;
	s->next = h->streams;
	if (h->streams)
		h->streams->prev = s;
	h->streams = s;
	if (s->kind == STREAM_EVENTS) {
		h->n_events++;
	} else {
		h->n_live++;
		h->n_live_overlay += s->overlay;
	}
	MHD_add_response_header(r, "X-Accel-Buffering", "no");
	ret = http_queue(c, MHD_HTTP_OK, r, type, true);
	update_live_timer(h);
	return ret;
}

/* --- events ------------------------------------------------------------------ */

static void event_to(struct http_stream *s, const char *name, const char *data)
{
	char head[64];
	int n = snprintf(head, sizeof(head), "event: %s\ndata: ", name);

	stream_append(s, head, (size_t)n);
	stream_append(s, data, strlen(data));
	stream_append(s, "\n\n", 2);
}

static void broadcast(struct facetd_http *h, const char *name, json_t *data)
{
	char *text;

	if (!h->n_events) {
		json_decref(data);
		return;
	}
	text = json_dumps(data, JSON_COMPACT | JSON_ENSURE_ASCII);
	json_decref(data);
	if (!text)
		return;
	for (struct http_stream *s = h->streams; s; s = s->next)
		if (s->kind == STREAM_EVENTS) {
			event_to(s, name, text);
			stream_wake(s);
		}
	free(text);
}

enum MHD_Result http_events(struct facetd_http *h, struct MHD_Connection *c)
{
	struct http_stream *s = calloc(1, sizeof(*s));
	json_t *st;
	char *text;

	if (!s)
		return MHD_NO;
	s->kind = STREAM_EVENTS;
	stream_append(s, "retry: 2000\n\n", 13);
	st = facetd_status_json(h->ctl);
	text = json_dumps(st, JSON_COMPACT | JSON_ENSURE_ASCII);
	json_decref(st);
	if (text) {
		event_to(s, "state", text);
		free(text);
	}
	return stream_start(h, c, s, "text/event-stream");
}

static json_t *progress_json(const struct facetd_snapshot *s)
{
	return json_pack("{s:I, s:s, s:s, s:s, s:I, s:I, s:f}", "id", (json_int_t)s->current_id,
			 "sample", s->current_sample, "state", facetd_state_name(s->state), "stage",
			 s->stage, "done", (json_int_t)s->done, "total", (json_int_t)s->total,
			 "progress", s->progress);
}

void http_on_changed(void *user, const struct facetd_snapshot *s)
{
	struct facetd_http *h = user;

	if ((int)s->state != h->last_state || !s->current_id) {
		json_t *st = facetd_status_json(h->ctl);
		if ((int)s->state != h->last_state && h->live_timer)   /* pause or resume at once */
			sd_event_source_set_time_relative(h->live_timer, 0);
		h->last_state = (int)s->state;
		broadcast(h, "state", st);
	}
	if (s->current_id && s->progress != h->last_progress)
		broadcast(h, "progress", progress_json(s));
	h->last_progress = s->current_id ? s->progress : -1;
	update_live_timer(h);
}

void http_on_result(void *user, const struct facetd_result *r)
{
	struct facetd_http *h = user;
	json_t *o = facetd_result_reply(r);
	const char *slash = strrchr(r->path, '/');

	/* The measurement's id in /api/v1/measurements/ID. */
	json_object_set_new(o, "measurement", r->ok && slash ? json_string(slash + 1) : json_null());
	broadcast(h, "result", o);
}

static int on_keepalive(sd_event_source *src, uint64_t usec, void *user)
{
	struct facetd_http *h = user;

	for (struct http_stream *s = h->streams; s; s = s->next)
		if (s->kind == STREAM_EVENTS) {
			stream_append(s, ": keep-alive\n\n", 14);
			stream_wake(s);
		}
	sd_event_source_set_time(src, usec + KEEPALIVE_USEC);
	return 0;
}

/* --- live view ------------------------------------------------------------------- */

static bool measuring(const struct facetd_snapshot *s)
{
	return s->state == FACETD_MEASURING || s->state == FACETD_FITTING;
}

static void update_live_timer(struct facetd_http *h)
{
	if (!h->live_timer)
		return;
	sd_event_source_set_enabled(h->live_timer, h->n_live ? SD_EVENT_ON : SD_EVENT_OFF);
}

static int on_live_tick(sd_event_source *src, uint64_t usec, void *user)
{
	struct facetd_http *h = user;
	struct facetd_snapshot s;
	bool paused;

	facetd_ctl_snapshot(h->ctl, &s);
	paused = measuring(&s) || !s.lights_known;
	facetd_live_request(h->live, s.lights_known ? s.light : -1, paused, h->n_live_overlay > 0);
	/* Fixed rate, no drift: the next tick counts from this one's due time. */
	sd_event_source_set_time(src, usec + (paused ? PAUSED_PERIOD_USEC : h->live_period_usec));
	return 0;
}

static void on_live_frame(void *user)
{
	struct facetd_http *h = user;
	uint64_t now = mono_usec();

	for (struct http_stream *s = h->streams; s; s = s->next)
		if (s->kind == STREAM_LIVE)
			stream_wake(s);
	if (h->n_events && now - h->last_live_event_usec >= LIVE_EVENT_USEC) {
		h->last_live_event_usec = now;
		broadcast(h, "live", facetd_live_stats_json(h->live));
	}
}

enum MHD_Result http_live(struct facetd_http *h, struct MHD_Connection *c)
{
	const char *ov = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, "overlay");
	struct http_stream *s;

	if (!h->live)
		return http_error(c, MHD_HTTP_SERVICE_UNAVAILABLE, "no live view: %s", h->live_error);
	if (ov && strcmp(ov, "saturation") && strcmp(ov, "none"))
		return http_error(c, MHD_HTTP_BAD_REQUEST, "overlay must be saturation or none");
	if (!(s = calloc(1, sizeof(*s))))
		return MHD_NO;
	s->kind = STREAM_LIVE;
	s->overlay = ov && !strcmp(ov, "saturation");
	return stream_start(h, c, s, "multipart/x-mixed-replace; boundary=" BOUNDARY);
}

enum MHD_Result http_snapshot(struct facetd_http *h, struct MHD_Connection *c)
{
	const char *name = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, "light");
	const struct facet_config *cfg = facetd_ctl_config(h->ctl);
	struct facet_err err = { "" };
	struct facetd_snapshot s;
	unsigned char *png;
	size_t len;
	int light;

	if (!h->live)
		return http_error(c, MHD_HTTP_SERVICE_UNAVAILABLE, "no snapshot: %s", h->live_error);
	facetd_ctl_snapshot(h->ctl, &s);
	light = s.lights_known ? s.light : -1;
	if (name && strcmp(name, "off") && (light = facet_config_light_index(cfg, name)) < 0)
		return http_error(c, MHD_HTTP_NOT_FOUND, "no light named \"%.64s\"", name);
	if (name && !strcmp(name, "off"))
		light = -1;
	if (facetd_live_snapshot_png(h->live, light, &png, &len, &err) < 0)
		return http_error(c, MHD_HTTP_INTERNAL_SERVER_ERROR, "%s", err.msg);
	return http_buffer(c, MHD_HTTP_OK, "image/png", png, len, true);
}

/* --- lifecycle ------------------------------------------------------------------- */

int http_streams_start(struct facetd_http *h, struct facet_err *err)
{
	const struct facet_config *cfg = facetd_ctl_config(h->ctl);
	struct facet_err lerr = { "" };
	struct facetd_ctl_listener l = { http_on_changed, http_on_result, h };
	int r;

	h->live_period_usec = (uint64_t)(1e6 / cfg->http.live_fps);
	if ((r = facetd_ctl_add_listener(h->ctl, &l)) < 0)
		return facet_err_set(err, r, "too many controller listeners");
	if ((r = sd_event_add_time_relative(h->ev, &h->keepalive_timer, CLOCK_MONOTONIC,
					    KEEPALIVE_USEC, 0, on_keepalive, h)) < 0 ||
	    (r = sd_event_source_set_enabled(h->keepalive_timer, SD_EVENT_ON)) < 0)
		return facet_err_set(err, r, "sd-event: %s", strerror(-r));
	if (facetd_live_new(h->ev, cfg, on_live_frame, h, &h->live, &lerr) < 0) {
		snprintf(h->live_error, sizeof(h->live_error), "%s", lerr.msg);
		log_notice("HTTP: %s", lerr.msg);
		return 0;
	}
	if ((r = sd_event_add_time_relative(h->ev, &h->live_timer, CLOCK_MONOTONIC, 0, 1,
					    on_live_tick, h)) < 0)
		return facet_err_set(err, r, "sd-event: %s", strerror(-r));
	update_live_timer(h);
	return 0;
}

void http_streams_stop(struct facetd_http *h)
{
	for (struct http_stream *s = h->streams; s; s = s->next)
		stream_wake(s);
}

void http_streams_free(struct facetd_http *h)
{
	sd_event_source_disable_unref(h->live_timer);
	sd_event_source_disable_unref(h->keepalive_timer);
	h->live_timer = h->keepalive_timer = NULL;
	facetd_live_free(h->live);
	h->live = NULL;
}
