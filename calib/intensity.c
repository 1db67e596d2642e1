/* Relative LED intensities from a flat Lambertian target on z = 0: with
 * k_s = 0 the model is S = cam E k_d cos(theta_i), E = J cos^m(phi) / r^2,
 * so S / (cam E(J=1) cos(theta_i)) = J k_d at every target pixel. */
#include "calib/calib.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static double dot3(const double a[3], const double b[3])
{
	return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* cam * E(J=1) * cos(theta_i) at world point P seen along a ray with
 * cos(gamma) = cg; 0 where the light is below the surface. */
static double lambert_factor(const struct facet_calib_cam *c, const struct facet_light_cfg *lc,
			     const double P[3], double cg)
{
	double l[3], E;
	if (lc->distant) {
		double n = sqrt(dot3(lc->direction, lc->direction));
		for (int i = 0; i < 3; i++)
			l[i] = lc->direction[i] / n;
		E = 1;
	} else {
		double r2 = 0;
		for (int i = 0; i < 3; i++) {
			l[i] = lc->position[i] - P[i];
			r2 += l[i] * l[i];
		}
		double r = sqrt(r2);
		for (int i = 0; i < 3; i++)
			l[i] /= r;
		E = 1 / r2;
		if (lc->emission_exponent > 0) {
			double aim[3] = { 0, 0, 0 }, ax[3];
			if (lc->has_aim)
				memcpy(aim, lc->aim, sizeof(aim));
			for (int i = 0; i < 3; i++)
				ax[i] = aim[i] - lc->position[i];
			double an = sqrt(dot3(ax, ax));
			double cphi = an > 0 ? -dot3(ax, l) / an : 1;
			E *= cphi > 0 ? pow(cphi, lc->emission_exponent) : 0;
		}
	}
	double nl = l[2];
	if (nl <= 0)
		return 0;
	double fn = c->f_number > 0 ? c->f_number : 4;
	double cam = (3.14159265358979323846 / 4) / (fn * fn) * pow(cg, 4);
	return cam * E * nl;
}

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return (x > y) - (x < y);
}

/* Per-pixel S / (cam E(J=1) cos theta_i); NaN where unusable. */
static long ratio_map(const struct facet_calib_cam *c, const struct facet_light_cfg *lc, const float *S,
		      const uint8_t *mask, double *q)
{
	int w = c->K.width, h = c->K.height;
	long m = 0;
	for (int y = 0; y < h; y++)
		for (int x = 0; x < w; x++) {
			size_t i = (size_t)y * w + x;
			double d[3];
			q[i] = NAN;
			if ((mask && !mask[i]) || !isfinite(S[i]))
				continue;
			facet_calib_ray(c, x, y, d);
			if (d[2] >= -1e-9)
				continue;
			double t = -c->centre[2] / d[2], P[3];
			for (int k = 0; k < 3; k++)
				P[k] = c->centre[k] + t * d[k];
			/* optical axis in world = third row of R */
			double cg = d[0] * c->R[6] + d[1] * c->R[7] + d[2] * c->R[8];
			double f = lambert_factor(c, lc, P, cg);
			if (f > 0) {
				q[i] = S[i] / f;
				m++;
			}
		}
	return m;
}

/* Means over BLOCK x BLOCK tiles with at least half their pixels usable:
 * averaging removes pixel noise, so the spread of the tile means shows
 * what is wrong across the target (geometry, card), not the shot noise. */
#define BLOCK 8
static size_t tile_means(const double *q, int w, int h, double *out)
{
	size_t n = 0;
	for (int by = 0; by + BLOCK <= h; by += BLOCK)
		for (int bx = 0; bx + BLOCK <= w; bx += BLOCK) {
			double s = 0;
			int k = 0;
			for (int y = by; y < by + BLOCK; y++)
				for (int x = bx; x < bx + BLOCK; x++) {
					double v = q[(size_t)y * w + x];
					if (isfinite(v)) {
						s += v;
						k++;
					}
				}
			if (2 * k >= BLOCK * BLOCK)
				out[n++] = s / k;
		}
	return n;
}

static double pick(const double *v, size_t n, double f)
{
	return v[(size_t)(f * (double)(n - 1))];
}

int facet_calib_intensity_light(const struct facet_calib_cam *c, const struct facet_light_cfg *lc,
				const float *S, const uint8_t *mask, struct facet_calib_intensity *out,
				struct facet_err *err)
{
	int w = c->K.width, h = c->K.height;
	size_t n = (size_t)w * (size_t)h, m = 0;
	double *q = malloc(n * sizeof(*q)), *v = malloc(n * sizeof(*v));
	int rc = 0;
	if (!q || !v) {
		rc = facet_err_set(err, -ENOMEM, "out of memory");
		goto out;
	}
	out->n_pix = ratio_map(c, lc, S, mask, q);
	if (out->n_pix < 10) {
		rc = facet_err_set(err, -ENOENT, "light %s: only %ld usable target pixels (saturated, unlit or outside the mask)",
				   lc->id, out->n_pix);
		goto out;
	}
	for (size_t i = 0; i < n; i++)
		if (isfinite(q[i]))
			v[m++] = q[i];
	qsort(v, m, sizeof(*v), cmp_double);
	out->J = v[m / 2];
	if (!(out->J > 0)) {
		rc = facet_err_set(err, -ENOENT, "light %s: no signal on the target (median %.3g)", lc->id, out->J);
		goto out;
	}
	size_t nt = tile_means(q, w, h, v);
	if (nt < 2) {
		/* target too small for tiles: spread of the pixels themselves */
		m = 0;
		for (size_t i = 0; i < n; i++)
			if (isfinite(q[i]))
				v[m++] = q[i];
		nt = m;
	}
	qsort(v, nt, sizeof(*v), cmp_double);
	out->p05 = pick(v, nt, 0.05);
	out->p95 = pick(v, nt, 0.95);
out:
	free(q);
	free(v);
	return rc;
}
