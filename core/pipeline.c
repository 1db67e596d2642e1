/* Frame set -> result directory (SPEC §5, §6): read the manifest, check it
 * against the configuration, merge, fit, write the outputs. Nothing here
 * logs; every failure comes back as one line in struct facet_err. */
#include "core/pipeline.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "common/clock.h"
#include "common/fsutil.h"
#include "io/frameset.h"
#include "io/merge.h"
#include "core/fit_setup.h"
#include "model/fit.h"
#include "model/reflectance.h"

/* ---- the pipeline -------------------------------------------------- */

struct progress_ctx {
	const struct facet_pipeline_opts *opts;
	const char *stage;
};

static int progress_bridge(size_t done, size_t total, void *user)
{
	struct progress_ctx *pc = user;
	if (pc->opts->abort && atomic_load(pc->opts->abort))
		return 1;
	if (pc->opts->progress)
		return pc->opts->progress(pc->stage, done, total, pc->opts->user);
	return 0;
}

static int load_frameset_config(const char *frameset_dir, struct facet_config **out,
				struct facet_err *err)
{
	char path[FACET_PATH_MAX];
	struct facet_config_errors errs = { 0 };
	int r;

	snprintf(path, sizeof(path), "%s/%s", frameset_dir, FACET_FRAMESET_CONF);
	r = facet_config_load(path, out, &errs);
	if (r < 0) {
		if (errs.n > 0)
			facet_err_set(err, r, "%s%s", errs.lines[0],
				      errs.n > 1 ? " (and more errors)" : "");
		else
			facet_err_set(err, r, "%s: cannot load: %s", path, strerror(-r));
	}
	facet_config_errors_free(&errs);
	return r;
}

/* The summary carries the statistics of report.json: computed once, by
 * the output writer (beside the preview), and copied here. */
static void summarise(const struct facet_fit_maps *m, struct facet_pipeline_summary *s,
		      const struct facet_fit_stats *st)
{
	s->pixels = m->n_pixels;
	s->fitted = m->n_fitted;
	s->sigma_defined = m->n_sigma_defined;
	s->sigma_deg = st->sigma_deg;
	s->sdq = st->sdq;
	s->kd = st->kd;
	s->ks = st->ks;
	s->residual_rel = st->residual_rel;
}

/* Warnings that a metrologist should see in report.json; each says what
 * would help, and advice is given only where it would. */
static size_t collect_warnings(const struct facet_config *cfg, const struct facet_fit_maps *m,
			       char warn[][256], size_t max)
{
	const size_t *c = m->n_status;
	size_t n = 0;
	if (m->n_pixels > 0 && m->n_fitted == 0 && n < max)
		snprintf(warn[n++], 256, "no pixel could be fitted (check exposure, geometry and min_samples)");
	/* Widening a bound helps only where the lobe is sampled and the fit is
	 * good (both are checked before the bound), and only up to the model's
	 * range: sigma_min can go down to 0.05 deg, sigma_max up to 45 deg. */
	if (m->n_at_sigma_min > 0 && n < max)
		snprintf(warn[n++], 256, "%zu fitted pixels have sigma_alpha on sigma_min_deg = %g: NaN there%s",
			 m->n_at_sigma_min, cfg->fit.sigma_min_deg,
			 cfg->fit.sigma_min_deg > 0.05 ? "; lower [fit] sigma_min_deg to measure them" : "");
	if (m->n_at_sigma_max > 0 && n < max)
		snprintf(warn[n++], 256, "%zu fitted pixels have sigma_alpha on sigma_max_deg = %g: NaN there%s",
			 m->n_at_sigma_max, cfg->fit.sigma_max_deg,
			 cfg->fit.sigma_max_deg < 45 ? "; raise [fit] sigma_max_deg to measure them" : "");
	if (c[FACET_PX_NO_LOBE] > 0 && n < max)
		snprintf(warn[n++], 256, "%zu pixels show no significant specular reflection: roughness undefined there (NaN)",
			 c[FACET_PX_NO_LOBE]);
	if (c[FACET_PX_NOT_SAMPLED] > 0 && n < max)
		snprintf(warn[n++], 256,
			 "%zu pixels have a specular lobe that fewer than 2 lights sample near its peak: roughness NaN there (lights closer to those mirror directions would measure them)",
			 c[FACET_PX_NOT_SAMPLED]);
	if (c[FACET_PX_TOO_FEW] > 0 && n < max)
		snprintf(warn[n++], 256, "%zu pixels have fewer than %d usable samples (saturated or unlit): not fitted",
			 c[FACET_PX_TOO_FEW], cfg->fit.min_samples);
	if (c[FACET_PX_NO_SIGNAL] > 0 && n < max)
		snprintf(warn[n++], 256, "%zu pixels have no sample above noise: not fitted%s",
			 c[FACET_PX_NO_SIGNAL], cfg->sample.mask[0] ? "" : " (a [sample] mask would leave them out)");
	if (c[FACET_PX_BAD_NORMAL] > 0 && n < max)
		snprintf(warn[n++], 256, "%zu pixels: the normal could not be determined (or faces away from the camera): not fitted",
			 c[FACET_PX_BAD_NORMAL]);
	for (int j = 0; j < cfg->n_lights && n < max; j++)
		if (m->usable_per_light[j] == 0 && m->n_pixels > 0)
			snprintf(warn[n++], 256, "light %s gave no usable sample (saturated, unlit or missing)",
				 cfg->lights[j].id);
	return n;
}

/* The fit of merged signals (freed here, as soon as the fit is done) and
 * the outputs, with stage "fit" then "write" (0 of 1 before the outputs,
 * 1 of 1 once they are written). */
static int fit_and_write(struct facet_signals *sig, const uint8_t *mask,
			 const struct facet_config *cfg, const char *frameset, const char *out_dir,
			 struct progress_ctx *pc, int64_t started, double merge_s,
			 struct facet_pipeline_summary *summary, struct facet_err *err)
{
	const struct facet_pipeline_opts *opts = pc->opts;
	struct facet_fit_maps *maps = NULL;
	struct facet_fit_setup setup;
	char warn[16][256];
	const char *warn_ptr[16];
	double t1 = 1e-9 * (double)facet_mono_ns(), t2;
	int r;

	memset(&setup, 0, sizeof(setup));
	r = facet_fit_setup_from_config(cfg, &setup);
	if (r < 0) {
		facet_err_set(err, r, "%s: [camera]: invalid camera pose or intrinsics", cfg->path);
		goto out;
	}
	setup.pixel_mask = mask;
	pc->stage = "fit";
	setup.progress = progress_bridge;
	setup.user = pc;
	r = facet_fit_run(&setup, sig, &maps);
	/* The signals are not needed past the fit: not held while writing. */
	facet_signals_free(sig);
	sig = NULL;
	if (r == -ECANCELED) {
		facet_err_set(err, r, "%s: fit aborted", frameset ? frameset : "measurement");
		goto out;
	}
	if (r < 0) {
		facet_err_set(err, r, "%s: fit failed: %s", frameset ? frameset : "measurement",
			      strerror(-r));
		goto out;
	}
	t2 = 1e-9 * (double)facet_mono_ns();
	struct facet_fit_stats stats;
	summary->merge_seconds = merge_s;
	summary->fit_seconds = t2 - t1;

	size_t nw = collect_warnings(cfg, maps, warn, 16);
	for (size_t i = 0; i < nw; i++)
		warn_ptr[i] = warn[i];
	struct facet_report_info info = {
		.sample_id = opts->sample_id ? opts->sample_id
			     : cfg->sample.id[0] ? cfg->sample.id : "unnamed",
		.frameset = frameset,
		.started_unix_ns = started,
		.finished_unix_ns = facet_real_ns(),
		.fit_seconds = t2 - t1,
		.acquisition_json = opts->acquisition_json,
		.camera = opts->camera,
		.warnings = warn_ptr,
		.n_warnings = nw,
		.stats_out = &stats,
	};
	pc->stage = "write";
	if (progress_bridge(0, 1, pc)) {
		r = facet_err_set(err, -ECANCELED, "%s: aborted", out_dir);
		goto out;
	}
	r = facet_output_write(out_dir, cfg, maps, &info, err);
	if (r == 0) {
		summarise(maps, summary, &stats);
		progress_bridge(1, 1, pc);
	}
out:
	facet_signals_free(sig);
	free((void *)setup.lights);
	facet_fit_maps_free(maps);
	return r;
}

int facet_pipeline_fit_signals(struct facet_signals *sig, const uint8_t *mask,
			       const struct facet_config *cfg, const char *frameset,
			       const char *out_dir, const struct facet_pipeline_opts *opts_in,
			       int64_t started_unix_ns, double merge_seconds,
			       struct facet_pipeline_summary *summary, struct facet_err *err)
{
	static const struct facet_pipeline_opts no_opts;
	struct progress_ctx pc = { opts_in ? opts_in : &no_opts, "fit" };
	struct facet_pipeline_summary local;

	if (!summary)
		summary = &local;
	memset(summary, 0, sizeof(*summary));
	return fit_and_write(sig, mask, cfg, frameset, out_dir, &pc, started_unix_ns,
			     merge_seconds, summary, err);
}

/* The masked merge of fs. The frame-sized mask is freed (*mask = NULL) as
 * soon as the merger has its list of stored pixels, before any frame is
 * decoded; the signals store exactly the mask's pixels, so the fit needs
 * no mask. */
static int merge(const struct facet_frameset *fs, const struct facet_config *cfg, uint8_t **mask,
		 struct facet_signals **sig, struct progress_ctx *pc, struct facet_err *err)
{
	struct facet_merger *m = NULL;
	int r = facet_merger_new(cfg, fs->dir, fs->width, fs->height, fs->bit_depth, *mask, &m, err);

	free(*mask);
	*mask = NULL;
	if (r == 0)
		r = facet_merger_add_frameset(m, fs, progress_bridge, pc, err);
	if (r == 0)
		r = facet_merger_finish(m, sig, err);
	facet_merger_free(m);
	return r;
}

int facet_pipeline_fit_into(const char *frameset_dir, const struct facet_config *cfg_in,
			    const char *out_dir, const struct facet_pipeline_opts *opts_in,
			    struct facet_pipeline_summary *summary, struct facet_err *err)
{
	static const struct facet_pipeline_opts no_opts;
	const struct facet_pipeline_opts *opts = opts_in ? opts_in : &no_opts;
	struct facet_config *own_cfg = NULL;
	const struct facet_config *cfg = cfg_in;
	struct facet_frameset *fs = NULL;
	struct facet_signals *sig = NULL;
	uint8_t *mask = NULL;
	struct progress_ctx pc = { opts, "merge" };
	struct facet_pipeline_summary local;
	int64_t started = facet_real_ns();
	double t0;
	int r;

	if (!summary)
		summary = &local;
	memset(summary, 0, sizeof(*summary));
	if (!cfg) {
		r = load_frameset_config(frameset_dir, &own_cfg, err);
		if (r < 0)
			return r;
		cfg = own_cfg;
	}
	r = facet_frameset_read(frameset_dir, &fs, err);
	if (r < 0)
		goto out;
	r = facet_frameset_check_config(fs, cfg, err);
	if (r < 0)
		goto out;
	t0 = 1e-9 * (double)facet_mono_ns();
	/* Only the pixels to fit are merged and kept. */
	r = facet_pixel_mask_load(cfg, fs->width, fs->height, &mask, err);
	if (r < 0)
		goto out;
	r = merge(fs, cfg, &mask, &sig, &pc, err);
	if (r < 0)
		goto out;
	r = fit_and_write(sig, NULL, cfg, frameset_dir, out_dir, &pc, started,
			  1e-9 * (double)facet_mono_ns() - t0, summary, err);
	sig = NULL;
out:
	free(mask);
	facet_signals_free(sig);
	facet_frameset_free(fs);
	facet_config_free(own_cfg);
	return r;
}

int facet_pipeline_fit(const char *frameset_dir, const struct facet_config *cfg,
		       const char *out_dir, const struct facet_pipeline_opts *opts,
		       struct facet_pipeline_summary *summary, struct facet_err *err)
{
	struct facet_tmpdir tmp;
	int r = facet_tmpdir_create(&tmp, out_dir, "fit", err);
	if (r < 0)
		return r;
	r = facet_pipeline_fit_into(frameset_dir, cfg, tmp.path, opts, summary, err);
	if (r == 0)
		r = facet_tmpdir_commit(&tmp, err);
	facet_tmpdir_discard(&tmp);
	return r;
}
