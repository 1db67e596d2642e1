/* facet record -c FILE -o DIR [--fit]: one frame set without the daemon
 * (SPEC §7), fitted into DIR/result with --fit. SIGINT/SIGTERM only set
 * a flag; the sequencer polls it between frames, switches the LEDs off
 * and the half-written set is removed. */
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <string.h>

#include "cli/args.h"
#include "cli/cli_util.h"
#include "cli/commands.h"
#include "config/config.h"
#include "core/pipeline.h"
#include "core/rig.h"

static atomic_int stop_requested;     /* lock-free: safe in a handler */

static void on_signal(int sig)
{
	(void)sig;
	stop_requested = 1;
}

static void install_signals(void)
{
	struct sigaction sa;

	memset(&sa, 0, sizeof(sa));
	sa.sa_handler = on_signal;
	sigemptyset(&sa.sa_mask);
	sigaction(SIGINT, &sa, NULL);
	sigaction(SIGTERM, &sa, NULL);
}

static const struct facet_opt record_opts[] = {
	{ "config", 'c', "FILE", "bench configuration (default " FACET_DEFAULT_CONFIG ")" },
	{ "output", 'o', "DIR", "frame set directory to create; must not exist (required)" },
	{ "fit", 'f', NULL, "fit the recorded set into DIR/result as well" },
	{ "quiet", 'q', NULL, "no progress lines" },
	{ 0 },
};

static const struct facet_cmd record_cmd = {
	.name = "record",
	.synopsis = "-c FILE -o DIR [--fit] [--quiet] [--json]",
	.summary = "Record one frame set with the camera and lights of FILE, without facetd\n"
		   "(stop facetd first: the two would fight over the camera).",
	.opts = record_opts,
	.details = "Progress (frames recorded, then merge/fit/write with --fit) goes to stderr.\n"
		   "Ctrl-C switches every LED off and leaves no DIR.\n",
	.flags = FACET_ARGS_JSON,
};

struct record_args {
	const char *conf, *dir;
	bool fit, quiet;
};

static int on_opt(void *ctx, const struct facet_opt *o, const char *arg)
{
	struct record_args *a = ctx;

	switch (o->key) {
	case 'c': a->conf = arg; return 0;
	case 'o': a->dir = arg; return 0;
	case 'f': a->fit = true; return 0;
	case 'q': a->quiet = true; return 0;
	}
	return facet_args_bad_option(o);
}

static json_t *counters_json(const struct facet_acq_counters *c)
{
	return json_pack("{s:I, s:I, s:I, s:I, s:I, s:I, s:I}", "kept", (json_int_t)c->kept,
			 "captured", (json_int_t)c->captured, "dropped", (json_int_t)c->dropped,
			 "stale_rejected", (json_int_t)c->stale_rejected,
			 "incomplete", (json_int_t)c->incomplete, "timeouts", (json_int_t)c->timeouts,
			 "retried", (json_int_t)c->retried);
}

static void print_counters(const char *dir, const struct facet_acq_counters *c)
{
	printf("recorded %llu frames into %s (captured %llu, dropped %llu, stale rejected %llu, "
	       "incomplete %llu, timeouts %llu, retried %llu)\n",
	       (unsigned long long)c->kept, dir, (unsigned long long)c->captured,
	       (unsigned long long)c->dropped, (unsigned long long)c->stale_rejected,
	       (unsigned long long)c->incomplete, (unsigned long long)c->timeouts,
	       (unsigned long long)c->retried);
	fflush(stdout);
}

static int acq_progress(size_t done, size_t total, void *user)
{
	(void)user;
	facet_progress("record", done, total, -1);
	return 0;
}

/* Fits DIR into DIR/result; fills *result (JSON) with the summary. */
static int fit(const char *dir, const struct facet_config *cfg, const struct facet_acq_counters *c,
	       json_t **result)
{
	struct facet_pipeline_opts opts = { .progress = facet_cli_fit_progress };
	struct facet_pipeline_summary sum;
	struct facet_err err = { "" };
	char out[FACET_PATH_MAX + 16], acq[1024];
	json_t *warnings;
	int r;

	snprintf(out, sizeof(out), "%s/result", dir);
	if (facet_acq_counters_json(c, acq, sizeof(acq)) == 0)
		opts.acquisition_json = acq;
	opts.abort = &stop_requested;
	r = facet_pipeline_fit(dir, cfg, out, &opts, &sum, &err);
	facet_progress_end();
	if (r < 0 && (r == -ECANCELED || stop_requested))
		return facet_fail(FACET_EXIT_ABORTED, "fit interrupted; the frame set %s is kept", dir);
	if (r < 0)
		return facet_fail(FACET_EXIT_FAILURE, "fit: %s", err.msg[0] ? err.msg : strerror(-r));
	warnings = facet_cli_report_warnings(out);
	*result = facet_cli_summary_json(&sum, out);
	json_object_set(*result, "warnings", warnings);
	if (!facet_json()) {
		facet_cli_print_summary(&sum, stdout);
		printf("results in %s\n", out);
		fflush(stdout);
	}
	facet_cli_print_warnings(warnings);
	json_decref(warnings);
	return FACET_EXIT_OK;
}

static int record_fit(const struct facet_config *cfg, const struct record_args *a)
{
	struct facet_rig *rig = NULL;
	struct facet_acq_counters c;
	struct facet_acq_hooks hooks = { .progress = acq_progress, .abort = &stop_requested };
	struct facet_err err = { "" };
	json_t *result = NULL, *out;
	int r;

	facet_progress_start(a->quiet);
	r = facet_rig_open(cfg, &rig, &err);
	if (r == 0) {
		const char *notes = facet_rig_notes(rig);
		if (notes[0])
			facet_note("%s", notes);
		r = facet_rig_record(rig, a->dir, &hooks, &c, &err);
	}
	facet_rig_close(rig);
	facet_progress_end();
	/* A signal that came after the last frame does not undo a complete
	 * recording; one during it gives -ECANCELED and nothing on disk. */
	if (r < 0 && (r == -ECANCELED || stop_requested))
		return facet_fail(FACET_EXIT_ABORTED, "interrupted; %s not written", a->dir);
	if (r < 0)
		return facet_fail(FACET_EXIT_FAILURE, "%s", err.msg[0] ? err.msg : strerror(-r));
	if (!facet_json())
		print_counters(a->dir, &c);
	r = a->fit ? fit(a->dir, cfg, &c, &result) : FACET_EXIT_OK;
	if (r == FACET_EXIT_OK && facet_json()) {
		out = json_pack("{s:b, s:s, s:o}", "ok", 1, "path", a->dir, "acquisition", counters_json(&c));
		if (result)
			json_object_set(out, "result", result);
		facet_json_print(out);
		json_decref(out);
	}
	json_decref(result);
	return r;
}

int facet_cmd_record(int argc, char **argv)
{
	struct record_args a = { .conf = FACET_DEFAULT_CONFIG };
	struct facet_config *cfg = NULL;
	int next, r;

	/* First: a Ctrl-C while the configuration loads still ends cleanly. */
	install_signals();
	r = facet_args_parse(&record_cmd, argc, argv, on_opt, &a, &next);

	if (r != FACET_ARGS_CONTINUE)
		return r;
	if (next < argc)
		return facet_usage_error("unexpected argument '%s'", argv[next]);
	if (!a.dir)
		return facet_usage_error("-o DIR is required");
	/* From here a signal aborts the recording cleanly (nothing on disk). */
	install_signals();
	if (facet_cli_load_config(a.conf, &cfg) < 0)
		return FACET_EXIT_FAILURE;
	r = record_fit(cfg, &a);
	facet_config_free(cfg);
	return r;
}
