/* Perceptual colour map and a tiny bitmap font for previews. */
#ifndef FACET_IO_COLORMAP_H
#define FACET_IO_COLORMAP_H

#include <stdint.h>

/* viridis (matplotlib's perceptually uniform map, dark blue -> yellow) at
 * t in [0, 1] (clamped; NaN gives the grey used for "not fitted"). */
void facet_viridis(double t, uint8_t rgb[3]);

/* Grey drawn where a map has no value: not a viridis colour. */
extern const uint8_t facet_nan_grey[3];

/* 5x7 font, one column of spacing: each character is 6*scale wide and
 * 7*scale tall. Digits, '.', '-', '+', '[', ']', '(', ')', '/', '=', ' '
 * and the letters a c d e f g h i l m n o p r s t u x N; others draw blank. */
int facet_font_width(const char *text, int scale);
/* Draws text with its top-left corner at (x, y) into an RGB image of
 * w x h, clipping at the edges. */
void facet_font_draw(uint8_t *rgb, int w, int h, int x, int y, int scale, const char *text,
		     const uint8_t color[3]);

#endif
