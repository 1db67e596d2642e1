/* Perceptual colour map for previews (text is drawn with cairo, io/preview.c). */
#ifndef FACET_IO_COLORMAP_H
#define FACET_IO_COLORMAP_H

#include <stdint.h>

/* viridis (matplotlib's perceptually uniform map, dark blue -> yellow) at
 * t in [0, 1] (clamped; NaN gives the grey used for "not fitted"). */
void facet_viridis(double t, uint8_t rgb[3]);

/* Grey drawn where a map has no value: not a viridis colour. */
extern const uint8_t facet_nan_grey[3];

#endif
