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

#include "daemon/commands.h"
#include "daemon/archive.h"
#include "common/parse.h"
#include "common/clock.h"
#include "daemon/facetd.h"
#include "daemon/log.h"
#include "drivers/light.h"   /* FACET_LIGHT_UNKNOWN */

json_t *facetd_internal_error_reply(void)
{
	json_t *o = json_object();

	if (o && (json_object_set_new(o, "ok", json_false()) ||
		  json_object_set_new(o, "error", json_string("internal error: cannot build the reply")))) {
		json_decref(o);
		o = NULL;
	}
	return o;
}

/* Cannot fail but for memory: the message is made valid UTF-8 (bytes that
 * are not become \xNN; a cut never splits a character), and a reply that
 * still cannot be built is the internal-error reply. */
json_t *facetd_error_reply(const char *fmt, ...)
{
	char raw[FACET_ERR_MAX + 128], msg[FACET_ERR_MAX + 128];
	va_list ap;
	json_t *o;
	int n;

	va_start(ap, fmt);
	n = vsnprintf(raw, sizeof(raw), fmt, ap);
	va_end(ap);
	if (n < 0)
		return facetd_internal_error_reply();
	n = n >= (int)sizeof(raw) ? (int)facet_utf8_prefix(raw, sizeof(raw) - 1) : n;
	facet_escape_text(raw, (size_t)n, msg, sizeof(msg));
	o = json_pack("{s:b, s:s}", "ok", 0, "error", msg);
	return o ? o : facetd_internal_error_reply();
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

json_t *facetd_result_reply(const struct facetd_result *r)
{
	json_t *wrap = json_pack("{s:b, s:I, s:o}", "ok", r->ok, "id", (json_int_t)r->id, "result",
				 facetd_result_json(r));

	if (!r->ok)
		json_object_set_new(wrap, "error", json_string(r->error));
	return wrap;
}

static json_t *light_name(const struct facet_config *cfg, bool known, int index)
{
	/* A line that cannot be read, or a failed switch: say so, never "off". */
	if (known && index == FACET_LIGHT_UNKNOWN)
		return json_string("unknown");
	if (!known || index < 0 || index >= cfg->n_lights)
		return json_null();
	return json_string(cfg->lights[index].id);
}

static json_t *measurement_json(const struct facetd_snapshot *s)
{
	if (!s->current_id)
		return json_null();
	return json_pack("{s:I, s:s, s:s, s:I, s:I, s:o}", "id", (json_int_t)s->current_id,
			 "sample", s->current_sample, "stage", s->stage, "done", (json_int_t)s->done,
			 "total", (json_int_t)s->total, "progress", num(s->progress));
}

json_t *facetd_status_json(struct facetd_ctl *d)
{
	struct facetd_snapshot s;
	json_t *o, *counters;

	facetd_ctl_snapshot(d, &s);
	o = json_pack("{s:b, s:s, s:s, s:i, s:f, s:s}", "ok", 1, "state", facetd_state_name(s.state),
		      "version", FACETD_VERSION, "pid", (int)getpid(), "uptime_s",
		      facetd_ctl_uptime_s(d), "config", facetd_ctl_config_path(d));
	json_object_set_new(o, "drivers", str_or_null(s.describe));
	json_object_set_new(o, "fault", s.state == FACETD_FAULT ? json_string(s.fault) : json_null());
	/* "lights" is left out while a measurement sequences hardware LEDs
	 * (the loop cannot read them without racing the worker). */
	if (s.lights_known)
		json_object_set_new(o, "lights", light_name(facetd_ctl_config(d), true, s.light));
	json_object_set_new(o, "measurement", measurement_json(&s));
	json_object_set_new(o, "last", s.last.id ? facetd_result_json(&s.last) : json_null());
	counters = json_pack("{s:I, s:I, s:I}",
			     "measurements_ok", (json_int_t)s.n_ok,
			     "measurements_failed", (json_int_t)s.n_failed,
			     "measurements_aborted", (json_int_t)s.n_aborted);
	/* The front ends' own counters (connections, requests, ...). */
	facetd_ctl_counters_json(d, counters);
	json_object_set_new(o, "counters", counters);
	json_object_set_new(o, "reload_pending", json_boolean(facetd_ctl_reload_pending(d)));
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

static json_t *cmd_measure(struct facetd_ctl *d, json_t *req, uint64_t *wait_id, int *rc)
{
	json_t *js = json_object_get(req, "sample"), *jw = json_object_get(req, "wait");
	const char *sample = NULL;
	struct facet_err err = { "" };
	uint64_t id = 0;
	bool wait = true;

	*rc = -EINVAL;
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
	if ((*rc = facetd_ctl_measure(d, sample, &id, &err)) < 0)
		return facetd_error_reply("%s", err.msg);
	if (wait) {
		*wait_id = id;
		return NULL;
	}
	return json_pack("{s:b, s:I, s:s}", "ok", 1, "id", (json_int_t)id, "state", "measuring");
}

static json_t *cmd_abort(struct facetd_ctl *d, const char *who)
{
	bool running = facetd_ctl_abort(d, who);

	return json_pack("{s:b, s:b}", "ok", 1, "aborted", running);
}

static json_t *lights_reply(struct facetd_ctl *d)
{
	const struct facet_config *cfg = facetd_ctl_config(d);
	struct facetd_snapshot s;
	json_t *o, *avail = json_array();

	facetd_ctl_snapshot(d, &s);
	for (int i = 0; i < cfg->n_lights; i++)
		json_array_append_new(avail, json_string(cfg->lights[i].id));
	o = json_pack("{s:b, s:o, s:i, s:o}", "ok", 1, "lights",
		      light_name(cfg, s.lights_known, s.light), "auto_off_s",
		      cfg->daemon.lights_timeout_s, "available", avail);
	if (!s.lights_known)
		json_object_set_new(o, "sequencing", json_true());
	return o;
}

static json_t *cmd_lights(struct facetd_ctl *d, json_t *req, int *rc)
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
		else if ((index = facet_config_light_index(facetd_ctl_config(d), name)) < 0)
			return *rc = -ENOENT, facetd_error_reply("no light named \"%s\" in %s", name,
								 facetd_ctl_config_path(d));
	} else if (!json_is_null(on)) {
		return *rc = -EINVAL, facetd_error_reply("\"on\" must be a light name or null");
	}
	if ((*rc = facetd_ctl_lights_set(d, index, &err)) < 0)
		return facetd_error_reply("%s", err.msg);
	return lights_reply(d);
}

static json_t *cmd_reload(struct facetd_ctl *d, int *rc)
{
	json_t *errors = NULL;
	int r = *rc = facetd_ctl_reload(d, &errors);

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
			 facetd_ctl_reload_pending(d) ? "after the running measurement" : "now");
}

/* history and show: the archive (SPEC §9). */
static json_t *no_archive(void)
{
	return facetd_error_reply("no archive: [output] database could not be opened (see the log)");
}

static json_t *cmd_history(struct facet_archive *a, json_t *req)
{
	struct facet_archive_query q = { 0 };
	struct facet_err err = { "" };
	json_t *js = json_object_get(req, "sample"), *jt = json_object_get(req, "since");
	json_t *jl = json_object_get(req, "limit"), *out;

	if (!a)
		return no_archive();
	if (js && !json_is_null(js) && !(q.sample = json_string_value(js)))
		return facetd_error_reply("\"sample\" must be a string");
	if (jt && !json_is_null(jt) &&
	    (!json_is_string(jt) || facet_archive_parse_time(json_string_value(jt), &q.since_unix_ms) < 0))
		return facetd_error_reply("\"since\" must be an ISO 8601 time (2026-12-16T05:42:00Z)");
	if (jl && !json_is_null(jl)) {
		if (!json_is_integer(jl) || json_integer_value(jl) < 1 ||
		    json_integer_value(jl) > FACET_ARCHIVE_MAX_LIMIT)
			return facetd_error_reply("\"limit\" must be an integer between 1 and %d",
						  FACET_ARCHIVE_MAX_LIMIT);
		q.limit = (int)json_integer_value(jl);
	}
	if (facet_archive_history(a, &q, &out, &err) < 0)
		return facetd_error_reply("%s", err.msg);
	json_object_set_new(out, "ok", json_true());
	return out;
}

static json_t *cmd_show(struct facet_archive *a, json_t *req)
{
	json_t *jid = json_object_get(req, "id"), *m;
	struct facet_err err = { "" };

	if (!a)
		return no_archive();
	if (!json_is_integer(jid) || json_integer_value(jid) < 1)
		return facetd_error_reply("\"id\" must be a measurement number (>= 1)");
	if (facet_archive_show(a, (uint64_t)json_integer_value(jid), &m, &err) < 0)
		return facetd_error_reply("%s", err.msg);
	return json_pack("{s:b, s:o}", "ok", 1, "measurement", m);
}

json_t *facetd_command(struct facetd_ctl *d, json_t *req, const char *who, uint64_t *wait_id,
		       int *rc)
{
	const char *cmd = json_string_value(json_object_get(req, "cmd"));
	json_t *reply;

	*rc = 0;
	if (!cmd)
		reply = facetd_error_reply("bad request: \"cmd\" (a string) is missing");
	else if (!strcmp(cmd, "status"))
		reply = facetd_status_json(d);
	else if (!strcmp(cmd, "measure"))
		reply = cmd_measure(d, req, wait_id, rc);
	else if (!strcmp(cmd, "abort"))
		reply = cmd_abort(d, who);
	else if (!strcmp(cmd, "lights"))
		reply = cmd_lights(d, req, rc);
	else if (!strcmp(cmd, "reload"))
		reply = cmd_reload(d, rc);
	else if (!strcmp(cmd, "history"))
		reply = cmd_history(facetd_ctl_archive(d), req);
	else if (!strcmp(cmd, "show"))
		reply = cmd_show(facetd_ctl_archive(d), req);
	else
		reply = facetd_error_reply("bad request: unknown cmd \"%.*s\" (status, measure, "
					   "abort, lights, reload, history, show)",
					   (int)facet_utf8_prefix(cmd, 64), cmd);
	if (!cmd || (reply && json_is_false(json_object_get(reply, "ok")) && *rc == 0))
		*rc = -EINVAL;
	return reply;
}

json_t *facetd_handle_request(void *ctl, const char *line, size_t len, uint64_t *wait_id)
{
	json_error_t jerr;
	json_t *req = json_loadb(line, len, JSON_REJECT_DUPLICATES, &jerr), *reply;
	int rc;

	if (!req)
		return facetd_error_reply("bad request: not JSON: %s (column %d)", jerr.text,
					  jerr.column);
	if (!json_is_object(req)) {
		json_decref(req);
		return facetd_error_reply("bad request: expected a JSON object");
	}
	reply = facetd_command(ctl, req, "the control socket", wait_id, &rc);
	json_decref(req);
	return reply;
}
