/* facet record -c FILE -o DIR [--fit]: one frame set without the daemon
 * (SPEC §7), fitted into DIR/result with --fit. SIGINT/SIGTERM only set
 * a flag; the sequencer polls it between frames, switches the LEDs off
 * and the half-written set is removed. */
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <string.h>

#include "cli/commands.h"
#include "config/config.h"
#include "core/pipeline.h"
#include "core/rig.h"

/* Written by the core engineer; weak so `facet` links before it lands
 * (record without --fit works, --fit says it is missing). */
#pragma weak facet_pipeline_fit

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

static int usage(void)
{
	fprintf(stderr, "usage: facet record -c FILE -o DIR [--fit]\n");
	return 2;
}

static int load_config(const char *path, struct facet_config **cfg)
{
	struct facet_config_errors errs = { 0 };
	int r = facet_config_load(path, cfg, &errs);

	if (r < 0) {
		for (size_t i = 0; i < errs.n; i++)
			fprintf(stderr, "%s\n", errs.lines[i]);
		if (errs.n == 0)
			fprintf(stderr, "facet record: %s: %s\n", path, strerror(-r));
	}
	facet_config_errors_free(&errs);
	return r;
}

static void print_counters(const char *dir, const struct facet_acq_counters *c)
{
	printf("recorded %llu frames into %s (captured %llu, dropped %llu, stale rejected %llu, "
	       "incomplete %llu, timeouts %llu, retried %llu)\n",
	       (unsigned long long)c->kept, dir, (unsigned long long)c->captured,
	       (unsigned long long)c->dropped, (unsigned long long)c->stale_rejected,
	       (unsigned long long)c->incomplete, (unsigned long long)c->timeouts,
	       (unsigned long long)c->retried);
}

static int fit(const char *dir, const struct facet_config *cfg, const struct facet_acq_counters *c)
{
	struct facet_pipeline_opts opts = { 0 };
	struct facet_pipeline_summary sum;
	struct facet_err err = { "" };
	char out[FACET_PATH_MAX + 16], acq[1024];
	int r;

	if (!facet_pipeline_fit) {
		fprintf(stderr, "facet record: --fit: the fit is not available in this build\n");
		return 1;
	}
	snprintf(out, sizeof(out), "%s/result", dir);
	if (facet_acq_counters_json(c, acq, sizeof(acq)) == 0)
		opts.acquisition_json = acq;
	opts.abort = &stop_requested;
	r = facet_pipeline_fit(dir, cfg, out, &opts, &sum, &err);
	if (r < 0) {
		fprintf(stderr, "facet record: fit: %s\n", r == -ECANCELED ? "interrupted" : err.msg);
		return 1;
	}
	if (sum.fitted == 0) {
		printf("fitted 0 of %zu pixels into %s: no pixel had enough usable samples (see report.json "
		       "warnings)\n", sum.pixels, out);
		return 0;
	}
	printf("fitted %zu of %zu pixels into %s: sigma_alpha median %.3f deg (p05 %.3f, p95 %.3f), "
	       "residual_rel median %.4f\n", sum.fitted, sum.pixels, out, sum.sigma_deg.median,
	       sum.sigma_deg.p05, sum.sigma_deg.p95, sum.residual_rel.median);
	return 0;
}

static int record(const char *conf, const char *dir, int with_fit)
{
	struct facet_config *cfg = NULL;
	struct facet_rig *rig = NULL;
	struct facet_acq_counters c;
	struct facet_acq_hooks hooks = { .abort = &stop_requested };
	struct facet_err err = { "" };
	int r;

	if (load_config(conf, &cfg) < 0)
		return 1;
	install_signals();
	r = facet_rig_open(cfg, &rig, &err);
	if (r == 0) {
		const char *notes = facet_rig_notes(rig);
		if (notes[0])
			fprintf(stderr, "facet record: note: %s\n", notes);
		r = facet_rig_record(rig, dir, &hooks, &c, &err);
	}
	facet_rig_close(rig);
	/* A signal that came after the last frame does not undo a complete
	 * recording; one during it gives -ECANCELED and nothing on disk. */
	if (r < 0) {
		fprintf(stderr, "facet record: %s\n", r == -ECANCELED || stop_requested ? "interrupted" : err.msg);
		facet_config_free(cfg);
		return 1;
	}
	print_counters(dir, &c);
	r = with_fit ? fit(dir, cfg, &c) : 0;
	facet_config_free(cfg);
	return r;
}

int facet_cmd_record(int argc, char **argv)
{
	const char *conf = "/etc/facet/facet.conf", *dir = NULL;
	int with_fit = 0;

	for (int i = 1; i < argc; i++) {
		if (!strcmp(argv[i], "-c") && i + 1 < argc)
			conf = argv[++i];
		else if (!strcmp(argv[i], "-o") && i + 1 < argc)
			dir = argv[++i];
		else if (!strcmp(argv[i], "--fit"))
			with_fit = 1;
		else if (!strcmp(argv[i], "-h") || !strcmp(argv[i], "--help")) {
			printf("usage: facet record -c FILE -o DIR [--fit]\n");
			return 0;
		} else {
			fprintf(stderr, "facet record: unknown argument '%s'\n", argv[i]);
			return usage();
		}
	}
	if (!dir)
		return usage();
	return record(conf, dir, with_fit);
}
