#include "cli/cli_util.h"
#include "common/clock.h"

#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "cli/args.h"

int facet_cli_load_config(const char *path, struct facet_config **out)
{
	struct facet_config_errors errs = { 0 };
	int r = facet_config_load(path, out, &errs);

	if (r < 0) {
		json_t *list = json_array();
		for (size_t i = 0; i < errs.n; i++)
			json_array_append_new(list, json_string(errs.lines[i]));
		/* The first line carries the JSON object; the others follow it. */
		if (errs.n == 0)
			facet_fail(FACET_EXIT_FAILURE, "%s: %s", path, strerror(-r));
		else
			facet_fail_json(FACET_EXIT_FAILURE, json_pack("{s:o}", "errors", list), "%s",
					errs.lines[0]);
		if (errs.n == 0)
			json_decref(list);
		for (size_t i = 1; i < errs.n; i++)
			fprintf(stderr, "facet %s: %s\n", facet_cmd_name(), errs.lines[i]);
	}
	facet_config_errors_free(&errs);
	return r;
}

void facet_cli_print_summary(const struct facet_pipeline_summary *s, FILE *f)
{
	fprintf(f, "fitted %zu of %zu pixels in %.2f s (%.0f pixel fits/s; merge %.2f s)\n",
		s->fitted, s->pixels, s->fit_seconds,
		s->fit_seconds > 0 ? (double)s->pixels / s->fit_seconds : 0.0, s->merge_seconds);
	if (s->fitted == 0)
		return;
	fprintf(f, "sigma_alpha  median %.4f deg  (p05 %.4f, p95 %.4f, mean %.4f, std %.4f)\n",
		s->sigma_deg.median, s->sigma_deg.p05, s->sigma_deg.p95, s->sigma_deg.mean,
		s->sigma_deg.std);
	fprintf(f, "sdq          median %.5f  (RMS facet slope from the model, not a profilometer reading)\n",
		s->sdq.median);
	fprintf(f, "k_d          median %.6g   k_s median %.6g   residual_rel median %.4f\n",
		s->kd.median, s->ks.median, s->residual_rel.median);
}

static json_t *num(double v)
{
	return isfinite(v) ? json_real(v) : json_null();
}

static json_t *stat_json(const struct facet_stat *s)
{
	return json_pack("{s:o, s:o, s:o, s:o, s:o}", "mean", num(s->mean), "median", num(s->median),
			 "std", num(s->std), "p05", num(s->p05), "p95", num(s->p95));
}

json_t *facet_cli_summary_json(const struct facet_pipeline_summary *s, const char *dir)
{
	return json_pack("{s:b, s:s, s:I, s:I, s:o, s:o, s:o, s:o, s:o, s:o, s:o}", "ok", 1,
			 "path", dir, "pixels", (json_int_t)s->pixels, "fitted", (json_int_t)s->fitted,
			 "sigma_alpha_deg", stat_json(&s->sigma_deg), "sdq", stat_json(&s->sdq),
			 "k_d", stat_json(&s->kd), "k_s", stat_json(&s->ks),
			 "residual_rel", stat_json(&s->residual_rel),
			 "merge_seconds", num(s->merge_seconds), "fit_seconds", num(s->fit_seconds));
}

json_t *facet_cli_report_warnings(const char *dir)
{
	char path[FACET_PATH_MAX + 16];
	json_t *root, *w, *out;

	snprintf(path, sizeof(path), "%s/report.json", dir);
	root = json_load_file(path, 0, NULL);
	w = json_object_get(root, "warnings");
	out = json_is_array(w) ? json_incref(w) : json_array();
	json_decref(root);
	return out;
}

size_t facet_cli_print_warnings(const json_t *warnings)
{
	size_t i, n = 0;
	json_t *v;

	json_array_foreach(warnings, i, v)
		if (json_is_string(v)) {
			facet_warn("%s", json_string_value(v));
			n++;
		}
	return n;
}

/* ---- progress ------------------------------------------------------------ */

static struct {
	bool quiet, tty, active;
	char stage[32];
	double last_json;
	int last_pct;
} prog;

void facet_progress_start(bool quiet)
{
	memset(&prog, 0, sizeof(prog));
	prog.quiet = quiet;
	prog.tty = !facet_json() && isatty(STDERR_FILENO);
	prog.last_pct = -1;
}

static void progress_json(const char *stage, size_t done, size_t total, double overall)
{
	json_t *o = json_pack("{s:s, s:I, s:I}", "stage", stage, "done", (json_int_t)done, "total",
			      (json_int_t)total);
	char *text;

	if (overall >= 0)
		json_object_set_new(o, "progress", json_real(overall));
	text = json_dumps(o, JSON_COMPACT);
	if (text)
		fprintf(stderr, "%s\n", text);
	free(text);
	json_decref(o);
}

/* The fit's threads all report here: one at a time. */
static pthread_mutex_t prog_lock = PTHREAD_MUTEX_INITIALIZER;

static void progress_locked(const char *stage, size_t done, size_t total, double overall)
{
	bool new_stage = strcmp(stage, prog.stage) != 0;
	double frac = overall >= 0 ? overall : total ? (double)done / (double)total : 0;
	int pct = (int)floor(100.0 * frac);

	if (prog.quiet)
		return;
	if (new_stage)
		snprintf(prog.stage, sizeof(prog.stage), "%s", stage);
	if (facet_json()) {
		double now = (double)facet_mono_ns() / 1e9;
		if (new_stage || now - prog.last_json >= 1.0) {
			progress_json(stage, done, total, overall);
			prog.last_json = now;
		}
	} else if (prog.tty) {
		if (!new_stage && pct == prog.last_pct)
			return;
		if (total)
			fprintf(stderr, "\r\033[K%-7s %3d%%  [%zu/%zu]", stage, pct, done, total);
		else
			fprintf(stderr, "\r\033[K%-7s %3d%%", stage, pct);
		prog.active = true;
	} else if (new_stage) {
		fprintf(stderr, "facet %s: %s\n", facet_cmd_name(), stage);
	}
	prog.last_pct = pct;
	fflush(stderr);
}

void facet_progress(const char *stage, size_t done, size_t total, double overall)
{
	pthread_mutex_lock(&prog_lock);
	progress_locked(stage, done, total, overall);
	pthread_mutex_unlock(&prog_lock);
}

void facet_progress_end(void)
{
	if (prog.active)
		fprintf(stderr, "\r\033[K");
	prog.active = false;
	fflush(stderr);
}

int facet_cli_fit_progress(const char *stage, size_t done, size_t total, void *user)
{
	(void)user;
	if (!strcmp(stage, "fit") && total && done >= total)
		stage = "write";
	facet_progress(stage, done, total, -1);
	return 0;
}
