/* The JSON endpoints (docs/http.md): each builds the control protocol's
 * request object and runs it through commands.c, so the socket and HTTP
 * share one implementation of every command; plus the measurements and
 * the Prometheus exposition. */
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "daemon/commands.h"
#include "daemon/http_int.h"
#include "daemon/measurements.h"

static enum MHD_Result run_command(struct facetd_http *h, struct MHD_Connection *c, json_t *req,
				   unsigned ok_status)
{
	uint64_t wait_id = 0;
	int rc;
	json_t *reply = facetd_command(h->ctl, req, "HTTP", &wait_id, &rc);

	json_decref(req);
	if (!reply)   /* wait is always false here */
		return http_error(c, MHD_HTTP_INTERNAL_SERVER_ERROR, "no reply");
	return http_json(c, rc < 0 ? http_status_of(rc) : ok_status, reply);
}

/* The body as a JSON object ({} when empty); NULL after answering 400. */
static json_t *body_object(struct MHD_Connection *c, const struct http_req *rq,
			   enum MHD_Result *ret)
{
	json_error_t jerr;
	json_t *o;

	if (!rq->len)
		return json_object();
	o = json_loadb(rq->body, rq->len, JSON_REJECT_DUPLICATES, &jerr);
	if (!o || !json_is_object(o)) {
		json_decref(o);
		*ret = http_error(c, MHD_HTTP_BAD_REQUEST, "bad request: the body must be a JSON "
				  "object%s%s", o ? "" : ": ", o ? "" : jerr.text);
		return NULL;
	}
	return o;
}

static enum MHD_Result status(struct facetd_http *h, struct MHD_Connection *c)
{
	json_t *o = facetd_status_json(h->ctl);

	if (h->live)
		json_object_set_new(o, "live", facetd_live_stats_json(h->live));
	return http_json(c, MHD_HTTP_OK, o);
}

static enum MHD_Result measure(struct facetd_http *h, struct MHD_Connection *c,
			       const struct http_req *rq)
{
	enum MHD_Result ret = MHD_NO;
	json_t *body = body_object(c, rq, &ret), *req;

	if (!body)
		return ret;
	req = json_pack("{s:s, s:b}", "cmd", "measure", "wait", 0);
	if (json_object_get(body, "sample"))
		json_object_set(req, "sample", json_object_get(body, "sample"));
	json_decref(body);
	return run_command(h, c, req, MHD_HTTP_ACCEPTED);
}

static enum MHD_Result lights(struct facetd_http *h, struct MHD_Connection *c,
			      const struct http_req *rq, bool set)
{
	enum MHD_Result ret = MHD_NO;
	json_t *body, *req = json_pack("{s:s}", "cmd", "lights"), *light;

	if (!set)
		return run_command(h, c, req, MHD_HTTP_OK);
	if (!(body = body_object(c, rq, &ret))) {
		json_decref(req);
		return ret;
	}
	light = json_object_get(body, "light");
	if (!light) {
		json_decref(body);
		json_decref(req);
		return http_error(c, MHD_HTTP_BAD_REQUEST, "bad request: \"light\" (a name or "
				  "\"off\") is missing");
	}
	json_object_set(req, "on", light);
	json_decref(body);
	return run_command(h, c, req, MHD_HTTP_OK);
}

static int query_int(struct MHD_Connection *c, const char *key, int def, int lo, int hi, bool *bad)
{
	const char *v = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, key);
	char *end;
	long n;

	if (!v)
		return def;
	errno = 0;
	n = strtol(v, &end, 10);
	if (errno || !*v || *end || n < lo || n > hi)
		*bad = true;
	return (int)n;
}

/* The archive's history (the command `facet history` runs), newest first. */
static enum MHD_Result list(struct facetd_http *h, struct MHD_Connection *c)
{
	const char *sample = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, "sample");
	bool bad = false;
	int limit = query_int(c, "limit", FACETD_LIST_DEFAULT, 1, FACETD_LIST_MAX, &bad), rc;
	uint64_t wait_id = 0;
	json_t *req, *reply;
	enum MHD_Result ret;

	if (bad)
		return http_error(c, MHD_HTTP_BAD_REQUEST, "limit must be 1 to %d", FACETD_LIST_MAX);
	req = json_pack("{s:s, s:i}", "cmd", "history", "limit", limit);
	if (sample && *sample)
		json_object_set_new(req, "sample", json_string(sample));
	reply = facetd_command(h->ctl, req, "HTTP", &wait_id, &rc);
	json_decref(req);
	if (!reply)
		return http_error(c, MHD_HTTP_INTERNAL_SERVER_ERROR, "no reply");
	if (json_is_true(json_object_get(reply, "ok")))
		return http_json(c, MHD_HTTP_OK, reply);
	ret = http_error(c, MHD_HTTP_SERVICE_UNAVAILABLE, "%s",
			 json_string_value(json_object_get(reply, "error")) ?: "history failed");
	json_decref(reply);
	return ret;
}

/* /api/v1/measurements/ID[/NAME]: NAME is one plain file of that result. */
static enum MHD_Result result_file(struct facetd_http *h, struct MHD_Connection *c, const char *rest)
{
	const char *slash = strchr(rest, '/'), *name = slash ? slash + 1 : "report.json";
	const char *type = http_file_type(name);
	struct facet_err err = { "" };
	char id[256];
	struct stat st;
	int dfd, fd;

	if ((slash ? (size_t)(slash - rest) : strlen(rest)) >= sizeof(id))
		return http_error(c, MHD_HTTP_NOT_FOUND, "no such measurement");
	snprintf(id, sizeof(id), "%.*s", slash ? (int)(slash - rest) : (int)strlen(rest), rest);
	if (strstr(name, "..") || strchr(name, '/') || name[0] == '.' || !name[0])
		return http_error(c, MHD_HTTP_BAD_REQUEST, "a file of a measurement is a plain name "
				  "(no \"/\", no \"..\")");
	dfd = facetd_measurement_open(facetd_ctl_archive(h->ctl),
				      facetd_ctl_config(h->ctl)->output.directory, id, &err);
	if (dfd < 0)
		return http_error(c, MHD_HTTP_NOT_FOUND, "%s", err.msg);
	fd = facetd_measurement_file(dfd, name);
	close(dfd);
	if (fd < 0)
		return http_error(c, MHD_HTTP_NOT_FOUND, "measurement %.200s has no file %.200s", id,
				  name);
	if (fstat(fd, &st) < 0) {
		close(fd);
		return MHD_NO;
	}
	return http_fd(c, fd, (uint64_t)st.st_size, type ? type : "application/octet-stream", true);
}

enum MHD_Result http_api(struct facetd_http *h, struct MHD_Connection *c, const char *url,
			 const char *method, struct http_req *rq)
{
	static const char mprefix[] = "/api/v1/measurements/";
	bool get = !strcmp(method, "GET") || !strcmp(method, "HEAD");
	bool post = !strcmp(method, "POST");
	const char *allowed = NULL;

	if (!strcmp(url, "/api/v1/status")) {
		if (get)
			return status(h, c);
		allowed = "GET";
	} else if (!strcmp(url, "/api/v1/measure")) {
		if (post)
			return measure(h, c, rq);
		allowed = "POST";
	} else if (!strcmp(url, "/api/v1/abort")) {
		if (post)
			return run_command(h, c, json_pack("{s:s}", "cmd", "abort"), MHD_HTTP_OK);
		allowed = "POST";
	} else if (!strcmp(url, "/api/v1/reload")) {
		if (post)
			return run_command(h, c, json_pack("{s:s}", "cmd", "reload"), MHD_HTTP_OK);
		allowed = "POST";
	} else if (!strcmp(url, "/api/v1/lights")) {
		if (get || post)
			return lights(h, c, rq, post);
		allowed = "GET, POST";
	} else if (!strcmp(url, "/api/v1/measurements")) {
		if (get)
			return list(h, c);
		allowed = "GET";
	} else if (!strncmp(url, mprefix, sizeof(mprefix) - 1) && url[sizeof(mprefix) - 1]) {
		if (get)
			return result_file(h, c, url + sizeof(mprefix) - 1);
		allowed = "GET";
	} else if (!strcmp(url, "/api/v1/events") || !strcmp(url, "/api/v1/live.mjpg") ||
		   !strcmp(url, "/api/v1/snapshot.png")) {
		allowed = "GET";
	}
	if (!allowed)
		return http_error(c, MHD_HTTP_NOT_FOUND, "no such endpoint: %.200s", url);
	return http_error(c, MHD_HTTP_METHOD_NOT_ALLOWED, "%.200s: only %s", url, allowed);
}

/* --- /metrics ------------------------------------------------------------------ */

static void metric(FILE *f, const char *name, const char *type, const char *help)
{
	fprintf(f, "# HELP facet_%s %s\n# TYPE facet_%s %s\n", name, help, name, type);
}

static uint64_t counter_of(json_t *status, const char *key)
{
	return (uint64_t)json_integer_value(json_object_get(json_object_get(status, "counters"), key));
}

enum MHD_Result http_metrics(struct facetd_http *h, struct MHD_Connection *c)
{
	static const char *const states[] = { "opening", "idle", "measuring", "fitting", "fault" };
	struct facetd_snapshot s;
	json_t *st = facetd_status_json(h->ctl);
	char *buf = NULL;
	size_t len = 0;
	FILE *f = open_memstream(&buf, &len);

	if (!f) {
		json_decref(st);
		return MHD_NO;
	}
	facetd_ctl_snapshot(h->ctl, &s);
	metric(f, "up", "gauge", "1 while facetd runs");
	fprintf(f, "facet_up 1\n");
	metric(f, "uptime_seconds", "gauge", "seconds since facetd started");
	fprintf(f, "facet_uptime_seconds %.3f\n", facetd_ctl_uptime_s(h->ctl));
	metric(f, "state", "gauge", "1 for the daemon's current state");
	for (size_t i = 0; i < sizeof(states) / sizeof(states[0]); i++)
		fprintf(f, "facet_state{state=\"%s\"} %d\n", states[i],
			!strcmp(states[i], facetd_state_name(s.state)));
	metric(f, "measurements_total", "counter", "measurements ended, by outcome");
	fprintf(f, "facet_measurements_total{outcome=\"ok\"} %llu\n", (unsigned long long)s.n_ok);
	fprintf(f, "facet_measurements_total{outcome=\"failed\"} %llu\n",
		(unsigned long long)s.n_failed);
	fprintf(f, "facet_measurements_total{outcome=\"aborted\"} %llu\n",
		(unsigned long long)s.n_aborted);
	metric(f, "measurement_duration_seconds", "summary",
	       "record + fit time of successful measurements");
	fprintf(f, "facet_measurement_duration_seconds_sum %.3f\n", s.seconds_ok);
	fprintf(f, "facet_measurement_duration_seconds_count %llu\n", (unsigned long long)s.n_ok);
	metric(f, "measurement_progress_ratio", "gauge", "progress of the running measurement, 0..1");
	fprintf(f, "facet_measurement_progress_ratio %.4f\n", s.current_id ? s.progress : 0.0);
	metric(f, "frames_captured_total", "counter", "frames received from the camera");
	fprintf(f, "facet_frames_captured_total %llu\n", (unsigned long long)s.acq.captured);
	metric(f, "frames_kept_total", "counter", "frames written to frame sets");
	fprintf(f, "facet_frames_kept_total %llu\n", (unsigned long long)s.acq.kept);
	metric(f, "frames_dropped_total", "counter", "sequence gaps reported by the camera driver");
	fprintf(f, "facet_frames_dropped_total %llu\n", (unsigned long long)s.acq.dropped);
	metric(f, "frames_stale_rejected_total", "counter",
	       "frames exposed before an LED switch settled, discarded");
	fprintf(f, "facet_frames_stale_rejected_total %llu\n",
		(unsigned long long)s.acq.stale_rejected);
	metric(f, "frames_incomplete_total", "counter", "short or corrupt frames, discarded");
	fprintf(f, "facet_frames_incomplete_total %llu\n", (unsigned long long)s.acq.incomplete);
	metric(f, "frame_timeouts_total", "counter", "frames that did not arrive in time");
	fprintf(f, "facet_frame_timeouts_total %llu\n", (unsigned long long)s.acq.timeouts);
	metric(f, "led_on_seconds_total", "counter", "seconds an alignment light was on");
	fprintf(f, "facet_led_on_seconds_total{use=\"alignment\"} %.3f\n",
		facetd_ctl_alignment_on_s(h->ctl));
	metric(f, "clients", "gauge", "connected clients, by front end");
	fprintf(f, "facet_clients{frontend=\"socket\"} %llu\n",
		(unsigned long long)counter_of(st, "clients"));
	fprintf(f, "facet_clients{frontend=\"http\"} %u\n", h->clients);
	fprintf(f, "facet_clients{frontend=\"events\"} %u\n", h->n_events);
	fprintf(f, "facet_clients{frontend=\"live\"} %u\n", h->n_live);
	metric(f, "socket_requests_total", "counter", "control-socket requests");
	fprintf(f, "facet_socket_requests_total %llu\n",
		(unsigned long long)counter_of(st, "requests"));
	metric(f, "http_requests_total", "counter", "HTTP requests");
	fprintf(f, "facet_http_requests_total %llu\n", (unsigned long long)h->requests);
	metric(f, "http_errors_total", "counter", "HTTP answers with a 4xx or 5xx status");
	fprintf(f, "facet_http_errors_total{class=\"4xx\"} %llu\n",
		(unsigned long long)h->responses_4xx);
	fprintf(f, "facet_http_errors_total{class=\"5xx\"} %llu\n",
		(unsigned long long)h->responses_5xx);
	metric(f, "http_unauthorized_total", "counter", "HTTP requests without a valid token");
	fprintf(f, "facet_http_unauthorized_total %llu\n", (unsigned long long)h->unauthorized);
	metric(f, "live_frames_total", "counter", "live-view frames encoded");
	fprintf(f, "facet_live_frames_total %llu\n",
		(unsigned long long)(h->live ? facetd_live_frames(h->live) : 0));
	fclose(f);
	json_decref(st);
	return http_buffer(c, MHD_HTTP_OK, "text/plain; version=0.0.4; charset=utf-8", buf, len, true);
}
