/* preview.png (SPEC §6): the sigma_alpha map in viridis with a title
 * (sample, date, bench), a colour bar in degrees, the "not fitted" and
 * "undefined" swatches, key statistics and a scale bar from the pixel size,
 * drawn with cairo (anti-aliased text). */
#ifndef FACET_IO_PREVIEW_H
#define FACET_IO_PREVIEW_H

#include <stddef.h>
#include <stdint.h>

#include "common/err.h"
#include "config/config.h"

struct facet_preview_info {
	const char *sample_id;       /* NULL: no sample line */
	const char *bench;           /* e.g. "bench.conf: replay 128x96, 8 lights"; NULL: none */
	int64_t time_unix_ns;        /* 0: no date */
	double pixel_mm;             /* one map pixel on the sample, mm; NAN: no scale bar */
	size_t n_pixels;             /* pixels considered (ROI and mask); 0: w * h */
	const float *kd;             /* finite where fitted; NULL: every NaN sigma "not fitted" */
	double lo_deg, hi_deg;       /* colour range; NAN: p02..p98 of the map */
	/* Stored pixels only (struct facet_fit_maps): sigma_rad and kd hold
	 * n_stored values, at frame pixels pix[] (ascending), every other
	 * pixel not fitted. NULL: w x h values. */
	const uint32_t *pix;
	size_t n_stored;
};

/* Writes path (PNG). sigma_rad: w x h (or info->n_stored) values, radians,
 * NaN where undefined. */
int facet_preview_render(const char *path, const float *sigma_rad, int w, int h,
			 const struct facet_preview_info *info, struct facet_err *err);

/* Size of one camera pixel on the sample plane z = 0 at the image centre,
 * mm: [camera] pixel_mm when orthographic, else the distance along the
 * optical axis to the plane over fx. NAN when the pose does not give one. */
double facet_pixel_size_mm(const struct facet_config *cfg);

/* Opens the preview's fonts now (once per process; facet_preview_render
 * does it otherwise): `facet fit` has it done on a thread of its own while
 * it reads the configuration and the frame set, with the second core
 * idle, rather than in the output stage, where both are busy. */
void facet_preview_prepare(void);

/* "bench.conf: replay 128x96, 8 lights" into buf. */
void facet_preview_bench(const struct facet_config *cfg, char *buf, size_t len);

#endif
