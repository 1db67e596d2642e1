/* Dark subtraction, saturation and HDR merge (SPEC §5) of a frame set into
 * one signal per light and pixel, in DN/s.
 *
 * Merge rule (docs/physics.md): for light j at a pixel, over every frame f of
 * every exposure e whose raw DN is below saturation,
 *     S_j = sum_f (DN_f - dark_e) / sum_f t_e        (t in seconds)
 * i.e. the exposure-weighted mean of (DN - dark)/t, which is the maximum-
 * likelihood merge under shot noise. dark_e is the mean of the dark frames
 * of exposure e, else black_level. A sample with no unsaturated frame is
 * unusable (S = NaN). Frames are streamed: only one light's frames are held
 * at a time. */
#ifndef FACET_IO_MERGE_H
#define FACET_IO_MERGE_H

#include <stddef.h>
#include <stdint.h>

#include "common/err.h"
#include "config/config.h"
#include "io/frameset.h"

struct facet_signals {
	int width, height;
	int n_lights;                   /* = cfg->n_lights, same order */
	size_t npix;                    /* width * height */
	float *S;                       /* [n_lights][npix], DN/s, NaN = unusable */
	/* Which exposures of the bracket contributed to each sample (bit e set:
	 * exposure e, all of its frames_per_exposure frames unsaturated; an
	 * exposure with any saturated frame at that pixel is dropped whole).
	 * 0 = unusable. With T = frames_per_exposure * sum_{e in mask} t_e (s),
	 * N = frames_per_exposure * popcount(mask), g = electrons_per_dn, the
	 * fit weights each sample by 1/var(S):
	 *   var(S) = (max(S,0) * T / g + N * read_var_dn2) / T^2.
	 * One byte per sample keeps peak memory low (docs/fit.md, speed). */
	uint8_t *used;                  /* [n_lights][npix] */
	double exposure_s[FACET_MAX_EXPOSURES];
	int n_exposures;
	int frames_per_exposure;
	double read_var_dn2;            /* read^2 + variance of the dark estimate */
	double electrons_per_dn;
};

/* progress(done, total, user) is called after each light (may be NULL);
 * a non-zero return from it aborts with -ECANCELED. */
typedef int (*facet_progress_fn)(size_t done, size_t total, void *user);

int facet_merge_frameset(const struct facet_frameset *fs, const struct facet_config *cfg,
			 struct facet_signals **out, facet_progress_fn progress, void *user,
			 struct facet_err *err);

void facet_signals_free(struct facet_signals *s);

/* The pixels to fit: [sample] roi intersected with [sample] mask (non-zero
 * where the sample is; must be width x height). *out is npix bytes, 1 = fit.
 * Errors name the mask file or the roi field. */
int facet_pixel_mask_load(const struct facet_config *cfg, int width, int height,
			  uint8_t **out, struct facet_err *err);

#endif
