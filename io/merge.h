/* Dark subtraction, saturation and HDR merge (SPEC §5) of a frame set into
 * one signal per light and pixel, in DN/s.
 *
 * Merge rule (docs/physics.md): for light j at a pixel, over every frame f of
 * every exposure e whose raw DN is below saturation,
 *     S_j = sum_f (DN_f - dark_e) / sum_f t_e        (t in seconds)
 * i.e. the exposure-weighted mean of (DN - dark)/t, which is the maximum-
 * likelihood merge under shot noise. dark_e is the mean of the dark frames
 * of exposure e, else black_level. A sample with no unsaturated frame is
 * unusable (S = NaN). The result is the fit's struct facet_signals
 * (model/fit_types.h).
 *
 * Frames are accumulated one by one as they arrive (struct facet_merger):
 * from the camera (facet_rig_record_merged) or decoded from a frame set by
 * a small pool of threads (facet_merge_frameset_masked). Only the pixels of
 * a fit mask are stored; no frame is kept once it has been added. */
#ifndef FACET_IO_MERGE_H
#define FACET_IO_MERGE_H

#include <stddef.h>
#include <stdint.h>

#include "common/err.h"
#include "config/config.h"
#include "io/frameset.h"
#include "model/fit_types.h"

/* progress(done, total, user) is called after each light (may be NULL);
 * a non-zero return from it aborts with -ECANCELED. */
typedef int (*facet_progress_fn)(size_t done, size_t total, void *user);

/* Full-frame merge (every pixel stored, signals->index NULL). */
int facet_merge_frameset(const struct facet_frameset *fs, const struct facet_config *cfg,
			 struct facet_signals **out, facet_progress_fn progress, void *user,
			 struct facet_err *err);

/* Same, storing only the pixels where mask (width * height, non-zero =
 * keep; NULL = all) is set; the stored values are bit-identical to the
 * full-frame merge's. Frames are decoded in parallel (at most
 * FACET_MERGE_MAX_THREADS threads, each with one frame buffer and one set
 * of accumulators): the darks added in the full-frame merge's order, then
 * each light merged whole by one thread. */
#define FACET_MERGE_MAX_THREADS 4
int facet_merge_frameset_masked(const struct facet_frameset *fs, const struct facet_config *cfg,
				const uint8_t *mask, struct facet_signals **out,
				facet_progress_fn progress, void *user, struct facet_err *err);

/* The accumulators. name prefixes messages (a frame set directory, or
 * "recording"); mask as above, copied. Frames: dark ones (light -1) first,
 * then every light's frames together (the sequencer's order); exposure is
 * the index into [camera] exposures_us; the first frames_per_exposure of
 * each (light, exposure) count, later ones are ignored. what names the
 * frame in errors (its file, or "L3 at 1000 us"). A light is complete
 * when all its frames are in; a frame of another light before that is an
 * error, as is a dark frame after a lit one. */
struct facet_merger;
int facet_merger_new(const struct facet_config *cfg, const char *name, int width, int height,
		     int bit_depth, const uint8_t *mask, struct facet_merger **out,
		     struct facet_err *err);
int facet_merger_add_u16(struct facet_merger *m, int light, int exposure, const uint16_t *px,
			 const char *what, struct facet_err *err);
int facet_merger_add_f32(struct facet_merger *m, int light, int exposure, const float *px,
			 const char *what, struct facet_err *err);
/* Adds every frame of fs (checked against the configuration beforehand:
 * facet_frameset_check_config), decoded in parallel as
 * facet_merge_frameset_masked does; the mask given to facet_merger_new may
 * be freed before (only the merger's list of stored pixels is kept). */
int facet_merger_add_frameset(struct facet_merger *m, const struct facet_frameset *fs,
			      facet_progress_fn progress, void *user, struct facet_err *err);
/* Lights completed so far. */
int facet_merger_lights_done(const struct facet_merger *m);
/* Checks that every light is complete and hands the signals over. */
int facet_merger_finish(struct facet_merger *m, struct facet_signals **out, struct facet_err *err);
void facet_merger_free(struct facet_merger *m);

void facet_signals_free(struct facet_signals *s);

/* The pixels to fit: [sample] roi intersected with [sample] mask (non-zero
 * where the sample is; must be width x height). *out is npix bytes, 1 = fit.
 * Errors name the mask file or the roi field. */
int facet_pixel_mask_load(const struct facet_config *cfg, int width, int height,
			  uint8_t **out, struct facet_err *err);

#endif
