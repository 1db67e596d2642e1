/* The control protocol's requests (docs/protocol.md): one JSON object per
 * line in, one per line out, every reply {"ok":true,...} or
 * {"ok":false,"error":"..."}. */
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "common/clock.h"
#include "daemon/facetd.h"
#include "daemon/log.h"

json_t *facetd_error_reply(const char *fmt, ...)
{
	char msg[FACET_ERR_MAX + 128];
	va_list ap;

	va_start(ap, fmt);
	vsnprintf(msg, sizeof(msg), fmt, ap);
	va_end(ap);
	return json_pack("{s:b, s:s}", "ok", 0, "error", msg);
}

/* JSON has no NaN: a statistic over zero pixels is null. */
static json_t *num(double v)
{
	return isfinite(v) ? json_real(v) : json_null();
}

static json_t *str_or_null(const char *s)
{
	return s && *s ? json_string(s) : json_null();
}

json_t *facetd_result_json(const struct facetd_result *r)
{
	json_t *o = json_object();
	const struct facet_pipeline_summary *s = &r->summary;

	json_object_set_new(o, "id", json_integer((json_int_t)r->id));
	json_object_set_new(o, "sample", json_string(r->sample));
	json_object_set_new(o, "ok", json_boolean(r->ok));
	json_object_set_new(o, "aborted", json_boolean(r->aborted));
	json_object_set_new(o, "seconds", num(r->seconds));
	if (!r->ok) {
		json_object_set_new(o, "error", json_string(r->error));
		return o;
	}
	json_object_set_new(o, "path", json_string(r->path));
	json_object_set_new(o, "pixels", json_integer((json_int_t)s->pixels));
	json_object_set_new(o, "fitted", json_integer((json_int_t)s->fitted));
	json_object_set_new(o, "sigma_deg_median", num(s->sigma_deg.median));
	json_object_set_new(o, "sigma_deg_mean", num(s->sigma_deg.mean));
	json_object_set_new(o, "sigma_deg_p05", num(s->sigma_deg.p05));
	json_object_set_new(o, "sigma_deg_p95", num(s->sigma_deg.p95));
	json_object_set_new(o, "sdq_median", num(s->sdq.median));
	json_object_set_new(o, "kd_median", num(s->kd.median));
	json_object_set_new(o, "ks_median", num(s->ks.median));
	json_object_set_new(o, "residual_rel_median", num(s->residual_rel.median));
	return o;
}

static json_t *light_name(const struct facetd *d, bool known, int index)
{
	if (!known || index < 0 || index >= d->cfg->n_lights)
		return json_null();
	return json_string(d->cfg->lights[index].id);
}

static json_t *measurement_json(const struct facetd_snapshot *s)
{
	if (!s->current_id)
		return json_null();
	return json_pack("{s:I, s:s, s:s, s:I, s:I, s:o}", "id", (json_int_t)s->current_id,
			 "sample", s->current_sample, "stage", s->stage, "done", (json_int_t)s->done,
			 "total", (json_int_t)s->total, "progress", num(s->progress));
}

json_t *facetd_status_json(struct facetd *d)
{
	struct facetd_snapshot s;
	json_t *o, *counters;

	facetd_worker_snapshot(d->worker, &s);
	o = json_pack("{s:b, s:s, s:s, s:i, s:f, s:s}", "ok", 1, "state", facetd_state_name(s.state),
		      "version", FACETD_VERSION, "pid", (int)getpid(), "uptime_s",
		      (double)(facet_mono_us() - d->started_usec) / 1e6, "config", d->config_path);
	json_object_set_new(o, "drivers", str_or_null(s.describe));
	json_object_set_new(o, "fault", s.state == FACETD_FAULT ? json_string(s.fault) : json_null());
	/* "lights" is left out while a measurement sequences hardware LEDs
	 * (the loop cannot read them without racing the worker). */
	if (s.lights_known)
		json_object_set_new(o, "lights", light_name(d, true, s.light));
	json_object_set_new(o, "measurement", measurement_json(&s));
	json_object_set_new(o, "last", s.last.id ? facetd_result_json(&s.last) : json_null());
	counters = json_pack("{s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I}",
			     "measurements_ok", (json_int_t)s.n_ok,
			     "measurements_failed", (json_int_t)s.n_failed,
			     "measurements_aborted", (json_int_t)s.n_aborted,
			     "connections", (json_int_t)d->counters.connections,
			     "clients", (json_int_t)facetd_server_clients(d->server),
			     "requests", (json_int_t)d->counters.requests,
			     "bad_requests", (json_int_t)d->counters.bad_requests,
			     "rejected_clients", (json_int_t)d->counters.rejected_clients);
	json_object_set_new(o, "counters", counters);
	json_object_set_new(o, "reload_pending", json_boolean(d->pending_cfg != NULL));
	return o;
}

static bool sample_ok(const char *s)
{
	size_t n = strlen(s);

	if (n == 0 || n >= FACET_ID_MAX)
		return false;
	for (const unsigned char *p = (const unsigned char *)s; *p; p++)
		if (*p < 0x20 || *p == 0x7f)
			return false;
	return true;
}

static json_t *cmd_measure(struct facetd *d, json_t *req, uint64_t *wait_id)
{
	json_t *js = json_object_get(req, "sample"), *jw = json_object_get(req, "wait");
	const char *sample = NULL;
	struct facet_err err = { "" };
	uint64_t id = 0;
	bool wait = true;

	if (js && !json_is_null(js)) {
		if (!json_is_string(js))
			return facetd_error_reply("\"sample\" must be a string");
		sample = json_string_value(js);
		if (!sample_ok(sample))
			return facetd_error_reply("\"sample\" must be 1 to %d printable characters",
						  FACET_ID_MAX - 1);
	}
	if (jw) {
		if (!json_is_boolean(jw))
			return facetd_error_reply("\"wait\" must be true or false");
		wait = json_is_true(jw);
	}
	if (d->quitting)
		return facetd_error_reply("facetd is shutting down");
	if (facetd_worker_measure(d->worker, sample, &id, &err) < 0)
		return facetd_error_reply("%s", err.msg);
	/* The measurement switches the lights itself. */
	sd_event_source_set_enabled(d->lights_timer, SD_EVENT_OFF);
	if (wait) {
		*wait_id = id;
		return NULL;
	}
	return json_pack("{s:b, s:I, s:s}", "ok", 1, "id", (json_int_t)id, "state", "measuring");
}

static json_t *cmd_abort(struct facetd *d)
{
	bool running = facetd_worker_abort(d->worker);

	if (running)
		log_notice("abort requested over the control socket");
	return json_pack("{s:b, s:b}", "ok", 1, "aborted", running);
}

static json_t *lights_reply(struct facetd *d)
{
	struct facetd_snapshot s;
	json_t *o, *avail = json_array();

	facetd_worker_snapshot(d->worker, &s);
	for (int i = 0; i < d->cfg->n_lights; i++)
		json_array_append_new(avail, json_string(d->cfg->lights[i].id));
	o = json_pack("{s:b, s:o, s:i, s:o}", "ok", 1, "lights", light_name(d, s.lights_known, s.light),
		      "auto_off_s", d->cfg->daemon.lights_timeout_s, "available", avail);
	if (!s.lights_known)
		json_object_set_new(o, "sequencing", json_true());
	return o;
}

static json_t *cmd_lights(struct facetd *d, json_t *req)
{
	json_t *on;
	struct facet_err err = { "" };
	int index = -1;

	if (!json_object_get(req, "on"))
		return lights_reply(d);
	on = json_object_get(req, "on");
	if (json_is_string(on)) {
		const char *name = json_string_value(on);
		if (!strcmp(name, "off"))
			index = -1;
		else if ((index = facet_config_light_index(d->cfg, name)) < 0)
			return facetd_error_reply("no light named \"%s\" in %s", name,
						  d->config_path);
	} else if (!json_is_null(on)) {
		return facetd_error_reply("\"on\" must be a light name or null");
	}
	if (facetd_lights_set(d, index, &err) < 0)
		return facetd_error_reply("%s", err.msg);
	return lights_reply(d);
}

static json_t *cmd_reload(struct facetd *d)
{
	json_t *errors = NULL;
	int r = facetd_reload(d, &errors);

	if (r == -EINVAL) {
		json_t *o = facetd_error_reply("the new configuration has %zu error%s; the "
					       "old one stays in force",
					       json_array_size(errors),
					       json_array_size(errors) == 1 ? "" : "s");
		json_object_set_new(o, "errors", errors);
		return o;
	}
	json_decref(errors);
	if (r < 0)
		return facetd_error_reply("%s", strerror(-r));
	return json_pack("{s:b, s:s}", "ok", 1, "applied",
			 d->pending_cfg ? "after the running measurement" : "now");
}

json_t *facetd_handle_request(struct facetd *d, const char *line, size_t len, uint64_t *wait_id)
{
	json_error_t jerr;
	json_t *req = json_loadb(line, len, JSON_REJECT_DUPLICATES, &jerr), *reply;
	const char *cmd;

	if (!req)
		return facetd_error_reply("bad request: not JSON: %s (column %d)", jerr.text,
					  jerr.column);
	if (!json_is_object(req)) {
		json_decref(req);
		return facetd_error_reply("bad request: expected a JSON object");
	}
	cmd = json_string_value(json_object_get(req, "cmd"));
	if (!cmd)
		reply = facetd_error_reply("bad request: \"cmd\" (a string) is missing");
	else if (!strcmp(cmd, "status"))
		reply = facetd_status_json(d);
	else if (!strcmp(cmd, "measure"))
		reply = cmd_measure(d, req, wait_id);
	else if (!strcmp(cmd, "abort"))
		reply = cmd_abort(d);
	else if (!strcmp(cmd, "lights"))
		reply = cmd_lights(d, req);
	else if (!strcmp(cmd, "reload"))
		reply = cmd_reload(d);
	else
		reply = facetd_error_reply("bad request: unknown cmd \"%.64s\" (status, measure, "
					   "abort, lights, reload)", cmd);
	json_decref(req);
	return reply;
}
