/* facetd's side of the measurement archive (see archive.h). */
#include "daemon/archive.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <string.h>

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

/* JSON has no NaN: a statistic over zero pixels is null. */
static json_t *num(double v)
{
	return isfinite(v) ? json_real(v) : json_null();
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
	json_object_set_new(o, "sigma_defined", json_integer((json_int_t)s->sigma_defined));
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
