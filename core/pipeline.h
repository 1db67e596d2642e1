/* Frame set -> result directory: merge, fit, outputs (SPEC §5, §6).
 * Used by `facet fit`, `facet record --fit` and facetd. */
#ifndef FACET_CORE_PIPELINE_H
#define FACET_CORE_PIPELINE_H

#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>

#include "common/err.h"
#include "config/config.h"
#include "io/output.h"

struct facet_pipeline_opts {
	const char *sample_id;          /* NULL: [sample] id, else "unnamed" */
	const char *acquisition_json;   /* counters of the recording, or NULL */
	const char *camera;             /* the open camera's description for report.json, or NULL */
	/* stage: "merge", "fit" or "write" (0 of 1 while the outputs are
	 * written, 1 of 1 when they are); done/total within the stage.
	 * Non-zero aborts. */
	int (*progress)(const char *stage, size_t done, size_t total, void *user);
	void *user;
	const atomic_int *abort;        /* set from any thread or a signal handler */
};

/* Summary of a finished fit (for status and the CLI). */
struct facet_pipeline_summary {
	size_t pixels, fitted, sigma_defined;
	/* facet_fit_stats_compute(): the sets of report.json */
	struct facet_stat sigma_deg, sdq, kd, ks, residual_rel;
	double merge_seconds, fit_seconds;
};

/* Fits frameset_dir with cfg (NULL: the frame set's own facet.conf) and
 * writes report.json and the maps into out_dir, which must already exist
 * (a temporary directory owned by the caller). */
int facet_pipeline_fit_into(const char *frameset_dir, const struct facet_config *cfg,
			    const char *out_dir, const struct facet_pipeline_opts *opts,
			    struct facet_pipeline_summary *summary, struct facet_err *err);

struct facet_signals;
/* The fit and outputs of signals already merged (facet_merger_finish),
 * for the daemon's measurement path: sig is taken (freed once the fit is
 * done, before the outputs are written); mask as facet_pixel_mask_load
 * gives it, or NULL: the pixels the signals store (a masked merge stores
 * exactly its mask's); frameset = the kept frame set for report.json, or
 * NULL. */
int facet_pipeline_fit_signals(struct facet_signals *sig, const uint8_t *mask,
			       const struct facet_config *cfg, const char *frameset,
			       const char *out_dir, const struct facet_pipeline_opts *opts,
			       int64_t started_unix_ns, double merge_seconds,
			       struct facet_pipeline_summary *summary, struct facet_err *err);

/* Same, but creates out_dir atomically (common/fsutil.h): written as a
 * hidden sibling ".NAME.tmp-fit-XXXXXX" and renamed to out_dir when complete; on any failure
 * the temporary directory is removed and out_dir does not exist. out_dir
 * must not exist beforehand (-EEXIST). */
int facet_pipeline_fit(const char *frameset_dir, const struct facet_config *cfg,
		       const char *out_dir, const struct facet_pipeline_opts *opts,
		       struct facet_pipeline_summary *summary, struct facet_err *err);

#endif
