/* facetd's side of the measurement archive (see archive.h). */
#include "daemon/archive.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "daemon/facetd.h"
#include "daemon/log.h"

struct facet_archive *facetd_archive_open(const struct facet_config *cfg)
{
	struct facet_archive *a = NULL;
	struct facet_err err = { "" };
	char path[FACET_PATH_MAX];
	uint64_t max_id = 0;
	int r;

	if (facet_archive_path(cfg, path, sizeof(path)) < 0) {
		log_err("archive: [output] database: path too long");
		return NULL;
	}
	/* Result directories are group-readable: so is their parent. */
	if ((r = facetd_mkdir_p(cfg->output.directory, 0750)) < 0) {
		log_err("archive: %s: cannot create: %s; measurements are not archived",
			cfg->output.directory, strerror(-r));
		return NULL;
	}
	if (facet_archive_open(path, false, &a, &err) < 0) {
		log_err("archive: %s; measurements are not archived", err.msg);
		return NULL;
	}
	facet_archive_max_id(a, &max_id, NULL);
	log_info("archive %s (schema %d, last measurement %llu)", path, facet_archive_schema(a),
		 (unsigned long long)max_id);
	return a;
}

static const char *result_state(const struct facetd_result *r)
{
	return r->ok ? "done" : r->aborted ? "aborted" : "failed";
}

json_t *facetd_measurement_json(const struct facetd_result *r)
{
	char started[40], finished[40];
	double median = r->ok ? r->summary.sigma_deg.median : NAN;

	facet_archive_format_time(r->started_unix_ms, started, sizeof(started));
	facet_archive_format_time(r->finished_unix_ms, finished, sizeof(finished));
	return json_pack("{s:I, s:s, s:s, s:s, s:s, s:f, s:o, s:o, s:b, s:o, s:o}", "id",
			 (json_int_t)r->id, "sample", r->sample, "state", result_state(r), "started",
			 started, "finished", finished, "seconds", r->seconds,
			 "sigma_alpha_deg_median", isfinite(median) ? json_real(median) : json_null(),
			 "path", r->ok ? json_string(r->path) : json_null(), "pruned", 0, "error",
			 r->ok ? json_null() : json_string(r->error), "summary",
			 facetd_result_json(r));
}

void facetd_archive_record(struct facet_archive *a, const struct facetd_result *r)
{
	json_t *summary = facetd_result_json(r);
	struct facet_err err = { "" };
	struct facet_archive_row row = {
		.id = r->id,
		.sample = r->sample,
		.state = result_state(r),
		.started_unix_ms = r->started_unix_ms,
		.finished_unix_ms = r->finished_unix_ms,
		.path = r->ok ? r->path : NULL,
		.error = r->ok ? NULL : r->error,
		.sigma_median_deg = r->ok ? r->summary.sigma_deg.median : NAN,
		.summary = summary,
	};

	if (a && facet_archive_insert(a, &row, &err) < 0)
		log_err("archive: measurement %llu not archived: %s", (unsigned long long)r->id,
			err.msg);
	json_decref(summary);
}

void facetd_archive_pruned(const char *path, void *user)
{
	struct facet_err err = { "" };

	if (user && facet_archive_mark_pruned(user, path, &err) < 0)
		log_warn("archive: %s", err.msg);
}

static json_t *no_archive(void)
{
	return facetd_error_reply("no archive: [output] database could not be opened (see the log)");
}

json_t *facetd_cmd_history(struct facet_archive *a, json_t *req)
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

json_t *facetd_cmd_show(struct facet_archive *a, json_t *req)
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
