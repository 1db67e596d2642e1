#include "io/colormap.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

/* viridis sampled at t = 0, 0.1, ..., 1 (the published hex values);
 * linear interpolation between them stays within a few DN of the 256-entry
 * table, far below what a preview needs. */
static const uint8_t viridis11[11][3] = {
	{ 68, 1, 84 },    { 72, 36, 117 },  { 65, 68, 135 },  { 53, 95, 141 },
	{ 42, 120, 142 }, { 33, 145, 140 }, { 34, 168, 132 }, { 68, 191, 112 },
	{ 122, 209, 81 }, { 189, 223, 38 }, { 253, 231, 37 },
};

const uint8_t facet_nan_grey[3] = { 128, 128, 128 };

void facet_viridis(double t, uint8_t rgb[3])
{
	if (isnan(t)) {
		memcpy(rgb, facet_nan_grey, 3);
		return;
	}
	t = t < 0 ? 0 : t > 1 ? 1 : t;
	double x = t * 10.0;
	int i = (int)x;
	if (i >= 10)
		i = 9;
	double f = x - i;
	for (int c = 0; c < 3; c++)
		rgb[c] = (uint8_t)lrint(viridis11[i][c] + f * (viridis11[i + 1][c] - viridis11[i][c]));
}
