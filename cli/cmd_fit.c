/* facet fit -i FRAMESET -o OUTDIR [-c FILE] [--quiet]: fits a recorded or
 * rendered frame set and writes the outputs of SPEC §6 atomically. */
#include <errno.h>
#include <getopt.h>
#include <signal.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>

#include "cli/commands.h"
#include "cli/cli_util.h"
#include "config/config.h"
#include "core/pipeline.h"

/* Lock-free, so a signal handler may store to it (C11 7.14.1.1). */
static atomic_int fit_abort;

static void on_signal(int sig)
{
	(void)sig;
	fit_abort = 1;
}

static int usage_fit(void)
{
	fprintf(stderr, "usage: facet fit -i FRAMESET -o OUTDIR [-c FILE] [--sample ID] [--quiet]\n");
	return 2;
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

int facet_cli_progress(const char *stage, size_t done, size_t total, void *user)
{
	static atomic_int last_pct = -1;   /* the fit's threads all report here */
	(void)user;
	if (fit_abort)
		return 1;
	if (!isatty(STDERR_FILENO) || total == 0)
		return 0;
	int pct = (int)(100.0 * (double)done / (double)total);
	if (atomic_exchange(&last_pct, pct) != pct) {
		fprintf(stderr, "\r%-6s %3d%%", stage, pct);
		if (done >= total)
			fprintf(stderr, "\r            \r");
		fflush(stderr);
	}
	return 0;
}

int facet_cmd_fit(int argc, char **argv)
{
	static const struct option longopts[] = {
		{ "input", required_argument, NULL, 'i' },
		{ "output", required_argument, NULL, 'o' },
		{ "config", required_argument, NULL, 'c' },
		{ "sample", required_argument, NULL, 's' },
		{ "quiet", no_argument, NULL, 'q' },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	const char *in = NULL, *out = NULL, *conf = NULL, *sample = NULL;
	int quiet = 0, c;
	struct facet_config *cfg = NULL;
	struct facet_err err = { "" };
	struct facet_pipeline_summary sum;

	optind = 1;
	while ((c = getopt_long(argc, argv, "i:o:c:qh", longopts, NULL)) != -1) {
		switch (c) {
		case 'i': in = optarg; break;
		case 'o': out = optarg; break;
		case 'c': conf = optarg; break;
		case 's': sample = optarg; break;
		case 'q': quiet = 1; break;
		case 'h': usage_fit(); return 0;
		default: return usage_fit();
		}
	}
	if (!in || !out || optind != argc)
		return usage_fit();
	if (conf && facet_cli_load_config("facet fit", conf, &cfg) < 0)
		return 1;

	struct sigaction sa = { .sa_handler = on_signal };
	sigaction(SIGINT, &sa, NULL);
	sigaction(SIGTERM, &sa, NULL);
	struct facet_pipeline_opts opts = {
		.sample_id = sample,
		.progress = quiet ? NULL : facet_cli_progress,
		.abort = &fit_abort,
	};
	int r = facet_pipeline_fit(in, cfg, out, &opts, &sum, &err);
	facet_config_free(cfg);
	if (r < 0) {
		fprintf(stderr, "facet fit: %s\n", err.msg[0] ? err.msg : strerror(-r));
		return 1;
	}
	if (!quiet) {
		facet_cli_print_summary(&sum, stdout);
		printf("results in %s\n", out);
	}
	return 0;
}
