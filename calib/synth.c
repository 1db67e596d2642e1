/* Synthetic calibration targets for the self-tests: a chessboard rendered
 * by casting rays from every sub-pixel sample onto the board plane. */
#include "calib/calib.h"

#include <math.h>
#include <stdlib.h>

static double dot3(const double a[3], const double b[3])
{
	return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static float board_value(const struct facet_calib_board *b, double xb, double yb)
{
	double s = b->square_mm;
	/* square (i, j), i = 0..cols along ex; inner corner (0,0) is the
	 * top-left corner of square (1,1) */
	double fi = floor(xb / s) + 1, fj = floor(yb / s) + 1;
	if (fi >= 0 && fi <= b->cols && fj >= 0 && fj <= b->rows)
		return ((long)(fi + fj) % 2 == 0) ? 0.08f : 0.92f;
	if (fi >= -1 && fi <= b->cols + 1 && fj >= -1 && fj <= b->rows + 1)
		return 0.92f;
	return 0.5f;
}

/* A step near 0.618 ns with gcd(step, ns) = 1: k -> k * step mod ns is
 * then a permutation that scatters the rows. */
static int coprime_step(int ns)
{
	for (int c = (int)(0.618 * ns); c < ns; c++) {
		int x = c, y = ns;
		while (y) {
			int t = x % y;
			x = y;
			y = t;
		}
		if (x == 1)
			return c;
	}
	return 1;
}

void facet_calib_render_board(const struct facet_calib_cam *c, const struct facet_calib_board *b,
			      const double O[3], const double ex[3], const double ey[3], int ss,
			      float *out)
{
	int w = c->K.width, h = c->K.height;
	/* Rays at pixel corners, interpolated inside each pixel: distortion
	 * is smooth on the scale of a pixel, and this needs one
	 * undistortion per pixel instead of ss^2. */
	double (*ray)[3] = malloc((size_t)(w + 1) * (size_t)(h + 1) * sizeof(*ray));
	double n[3] = { ex[1] * ey[2] - ex[2] * ey[1], ex[2] * ey[0] - ex[0] * ey[2],
			ex[0] * ey[1] - ex[1] * ey[0] };
	double OC[3] = { O[0] - c->centre[0], O[1] - c->centre[1], O[2] - c->centre[2] };
	double on = dot3(OC, n);
	/* ss*ss samples in an n-rooks pattern (every sample has its own row
	 * and column): an edge parallel to the pixel grid then moves the pixel
	 * value in steps of 1/ss^2 of a pixel, not 1/ss, which would bias the
	 * corners by up to 1/(2 ss) px. */
	int ns = ss * ss, step = coprime_step(ns);
	if (!ray)
		return;
	for (int y = 0; y <= h; y++)
		for (int x = 0; x <= w; x++)
			facet_calib_ray(c, x - 0.5, y - 0.5, ray[(size_t)y * (w + 1) + x]);
	for (int y = 0; y < h; y++)
		for (int x = 0; x < w; x++) {
			const double *r00 = ray[(size_t)y * (w + 1) + x], *r10 = r00 + 3;
			const double *r01 = ray[(size_t)(y + 1) * (w + 1) + x], *r11 = r01 + 3;
			double acc = 0;
			for (int q = 0; q < ns; q++) {
				double a = (q + 0.5) / ns, bb = ((q * step) % ns + 0.5) / ns, d[3];
				for (int k = 0; k < 3; k++)
					d[k] = (1 - a) * (1 - bb) * r00[k] + a * (1 - bb) * r10[k]
					     + (1 - a) * bb * r01[k] + a * bb * r11[k];
				double dn = dot3(d, n);
				double t = fabs(dn) > 1e-12 ? on / dn : -1;
				if (t <= 0) {
					acc += 0.5;
					continue;
				}
				double X[3] = { t * d[0] - OC[0], t * d[1] - OC[1], t * d[2] - OC[2] };
				acc += board_value(b, dot3(X, ex), dot3(X, ey));
			}
			out[(size_t)y * w + x] = (float)(acc / ns);
		}
	free(ray);
}
