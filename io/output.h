/* Outputs of one measurement (SPEC §6), written into a directory that the
 * caller created under a temporary name (a facet_tmpdir: its commit
 * fsyncs every file once and renames it when complete; nothing is synced
 * here), and the one statistics routine every summary uses. */
#ifndef FACET_IO_OUTPUT_H
#define FACET_IO_OUTPUT_H

#include <stdint.h>

#include "common/err.h"
#include "config/config.h"
#include "model/fit_types.h"

struct facet_stat {
	double mean, median, std, p05, p95;
};

struct facet_report_info {
	const char *sample_id;
	const char *frameset;          /* source frame set path, may be NULL */
	const char *camera;            /* the open camera's description (facetd), may be NULL */
	int64_t started_unix_ns, finished_unix_ns;
	double fit_seconds;
	/* Acquisition counters (NULL when fitting a recorded set). */
	const char *acquisition_json;  /* a JSON object text, inserted as "acquisition" */
	const char *const *warnings;
	size_t n_warnings;
	/* Where to copy the statistics of report.json (facet_fit_stats_compute()
	 * of the maps, computed on the writing thread while the preview is
	 * drawn beside it), or NULL: the pipeline's summary takes them from
	 * there (one computation, off the critical path). */
	struct facet_fit_stats *stats_out;
};

/* Statistics over finite values (NaN skipped); n = 0 gives NaNs. */
void facet_stat_compute(const float *v, size_t n, struct facet_stat *out);

/* The statistics of one fit, as report.json, the daemon's answers and
 * every printed summary give them (SPEC §6): sigma_deg, beta_rms_deg, sdq
 * and ks over the sigma-defined pixels, kd and residual_rel over the
 * fitted pixels. n_sigma and n_fitted are the sizes of those two sets. */
struct facet_fit_stats {
	size_t pixels, n_fitted, n_sigma;
	struct facet_stat sigma_deg, beta_rms_deg, sdq, ks, kd, residual_rel;
};

/* Returns 0 or -ENOMEM (then every statistic is NaN). */
int facet_fit_stats_compute(const struct facet_fit_maps *m, struct facet_fit_stats *out);

/* report.json, facet.conf (the configuration in force, hashed into
 * report.json), the float32 TIFF maps, preview.png. */
int facet_output_write(const char *dir, const struct facet_config *cfg,
		       const struct facet_fit_maps *maps, const struct facet_report_info *info,
		       struct facet_err *err);

/* Writes the preview alone (perceptual colour map + legend in degrees). */
int facet_preview_write(const char *path, const float *sigma_rad, int w, int h,
			double lo_deg, double hi_deg, struct facet_err *err);

#endif
