/* facet fit -i FRAMESET -o OUTDIR [-c FILE]: fits a recorded or rendered
 * frame set and writes the outputs of SPEC §6 atomically, then prints a
 * summary and the report's warnings. */
#include <errno.h>
#include <pthread.h>
#include <signal.h>
#include <stdio.h>
#include <string.h>

#include "cli/args.h"
#include "cli/cli_util.h"
#include "cli/commands.h"
#include "config/config.h"
#include "core/pipeline.h"
#include "io/preview.h"

/* Lock-free, so a signal handler may store to it (C11 7.14.1.1). */
static atomic_int fit_abort;

static void on_signal(int sig)
{
	(void)sig;
	fit_abort = 1;
}

/* The pipeline names the real stage: merge (frames decoded and merged),
 * fit, then write while the outputs are written. */
static int fit_progress(const char *stage, size_t done, size_t total, void *user)
{
	(void)user;
	facet_progress(stage, done, total, -1);
	return 0;
}

enum { OPT_SAMPLE = 256 };

static const struct facet_opt fit_opts[] = {
	{ "input", 'i', "FRAMESET", "the frame set directory to fit (required)" },
	{ "output", 'o', "OUTDIR", "result directory to create; must not exist (required)" },
	{ "config", 'c', "FILE", "configuration to fit with (default: the frame set's own facet.conf)" },
	{ "sample", OPT_SAMPLE, "ID", "sample id written into report.json" },
	{ "quiet", 'q', NULL, "no progress, no summary (warnings and errors still on stderr)" },
	{ 0 },
};

static const struct facet_cmd fit_cmd = {
	.name = "fit",
	.synopsis = "-i FRAMESET -o OUTDIR [-c FILE] [--sample ID] [--quiet] [--json]",
	.summary = "Fit the reflectance model to every pixel of a frame set and write report.json,\n"
		   "the float32 TIFF maps and preview.png into OUTDIR (created atomically).",
	.opts = fit_opts,
	.details = "Progress goes to stderr: one updating line on a terminal, one line per stage\n"
		   "(merge, fit, write) otherwise, JSON lines with --json. Ctrl-C stops the fit and\n"
		   "leaves no OUTDIR.\n",
	.flags = FACET_ARGS_JSON,
};

struct fit_args {
	const char *in, *out, *conf, *sample;
	bool quiet;
};

static int on_opt(void *ctx, const struct facet_opt *o, const char *arg)
{
	struct fit_args *a = ctx;

	switch (o->key) {
	case 'i': a->in = arg; return 0;
	case 'o': a->out = arg; return 0;
	case 'c': a->conf = arg; return 0;
	case OPT_SAMPLE: a->sample = arg; return facet_arg_text(o, arg);
	case 'q': a->quiet = true; return 0;
	}
	return facet_args_bad_option(o);
}

static int report(const struct facet_pipeline_summary *sum, const char *out, bool quiet)
{
	json_t *warnings = facet_cli_report_warnings(out);

	if (facet_json()) {
		json_t *o = facet_cli_summary_json(sum, out);
		json_object_set(o, "warnings", warnings);
		facet_json_print(o);
		json_decref(o);
	} else if (!quiet) {
		facet_cli_print_summary(sum, stdout);
		printf("results in %s\n", out);
		fflush(stdout);
	}
	facet_cli_print_warnings(warnings);
	json_decref(warnings);
	return FACET_EXIT_OK;
}

/* Everything after the configuration is loaded: the fit, its summary. */
static int run_fit(const struct fit_args *a, const struct facet_config *cfg)
{
	struct facet_err err = { "" };
	struct facet_pipeline_summary sum;
	struct sigaction sa = { .sa_handler = on_signal };
	int r;

	sigaction(SIGINT, &sa, NULL);
	sigaction(SIGTERM, &sa, NULL);
	struct facet_pipeline_opts opts = {
		.sample_id = a->sample,
		.progress = fit_progress,
		.abort = &fit_abort,
	};
	facet_progress_start(a->quiet);
	r = facet_pipeline_fit(a->in, cfg, a->out, &opts, &sum, &err);
	facet_progress_end();
	if (r == -ECANCELED || (r < 0 && fit_abort))
		return facet_fail(FACET_EXIT_ABORTED, "interrupted; %s not written", a->out);
	if (r < 0)
		return facet_fail(FACET_EXIT_FAILURE, "%s", err.msg[0] ? err.msg : strerror(-r));
	return report(&sum, a->out, a->quiet);
}

static void *prepare_outputs(void *unused)
{
	(void)unused;
	facet_preview_prepare();
	return NULL;
}

int facet_cmd_fit(int argc, char **argv)
{
	struct fit_args a = { 0 };
	struct facet_config *cfg = NULL;
	int next, r = facet_args_parse(&fit_cmd, argc, argv, on_opt, &a, &next);

	if (r != FACET_ARGS_CONTINUE)
		return r;
	if (next < argc)
		return facet_usage_error("unexpected argument '%s'", argv[next]);
	if (!a.in || !a.out)
		return facet_usage_error("%s is required", !a.in ? "-i FRAMESET" : "-o OUTDIR");
	if (!a.in[0] || !a.out[0])   /* refused before any work, not after the fit */
		return facet_usage_error("%s: empty path", !a.in[0] ? "-i" : "-o");
	/* The preview's fonts open beside the reading of the configuration
	 * and the frame set, while the second core is idle
	 * (facet_preview_prepare); joined before any exit. */
	pthread_t prep;
	bool preparing = pthread_create(&prep, NULL, prepare_outputs, NULL) == 0;
	if (a.conf && facet_cli_load_config(a.conf, &cfg) < 0)
		r = FACET_EXIT_FAILURE;
	else
		r = run_fit(&a, cfg);
	if (preparing)
		pthread_join(prep, NULL);
	facet_config_free(cfg);
	return r;
}
