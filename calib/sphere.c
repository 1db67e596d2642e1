/* Mirror-sphere light calibration: where the sphere is, where each LED's
 * highlight is, and which way (and from where) the light came. */
#include "calib/calib.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static double dot3(const double a[3], const double b[3])
{
	return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

int facet_calib_sphere_at_pixel(const struct facet_calib_cam *c, double u, double v, double radius,
				struct facet_calib_sphere *s, struct facet_err *err)
{
	double d[3];
	if (!(radius > 0))
		return facet_err_set(err, -EINVAL, "--sphere-radius: must be > 0 mm");
	facet_calib_ray(c, u, v, d);
	/* the centre of a sphere resting on z = 0 lies on z = radius */
	if (fabs(d[2]) < 1e-9 || (radius - c->centre[2]) / d[2] <= 0)
		return facet_err_set(err, -EDOM, "sphere centre pixel %.1f,%.1f: its ray does not reach the plane z = %g mm",
				     u, v, radius);
	double t = (radius - c->centre[2]) / d[2];
	for (int i = 0; i < 3; i++)
		s->centre[i] = c->centre[i] + t * d[i];
	s->centre[2] = radius;
	s->radius = radius;
	return 0;
}

/* Distance along unit ray d from the camera centre to the first sphere hit,
 * or -1 on a miss. */
static double ray_sphere(const struct facet_calib_cam *c, const struct facet_calib_sphere *s,
			 const double d[3])
{
	double oc[3] = { c->centre[0] - s->centre[0], c->centre[1] - s->centre[1], c->centre[2] - s->centre[2] };
	double b = dot3(oc, d), q = dot3(oc, oc) - s->radius * s->radius;
	double disc = b * b - q;
	if (disc < 0)
		return -1;
	double t = -b - sqrt(disc);
	return t > 0 ? t : -1;
}

void facet_calib_sphere_mask(const struct facet_calib_cam *c, const struct facet_calib_sphere *s,
			     uint8_t *mask)
{
	int w = c->K.width, h = c->K.height;
	double u0, v0;
	memset(mask, 0, (size_t)w * (size_t)h);
	if (facet_calib_project(c, s->centre, &u0, &v0))
		return;
	/* Bounding box from the apparent angular radius, with a margin for
	 * distortion; rays are only cast inside it. */
	double dist = sqrt(pow(c->centre[0] - s->centre[0], 2) + pow(c->centre[1] - s->centre[1], 2) +
			   pow(c->centre[2] - s->centre[2], 2));
	double rpx = 1.3 * fmax(c->K.fx, c->K.fy) * s->radius / sqrt(fmax(1e-9, dist * dist - s->radius * s->radius)) + 3;
	int x0 = (int)fmax(0, floor(u0 - rpx)), x1 = (int)fmin(w - 1, ceil(u0 + rpx));
	int y0 = (int)fmax(0, floor(v0 - rpx)), y1 = (int)fmin(h - 1, ceil(v0 + rpx));
	for (int y = y0; y <= y1; y++)
		for (int x = x0; x <= x1; x++) {
			double d[3];
			facet_calib_ray(c, x, y, d);
			mask[(size_t)y * w + x] = ray_sphere(c, s, d) > 0;
		}
}

int facet_calib_reflect(const struct facet_calib_cam *c, const struct facet_calib_sphere *s,
			double u, double v, double P[3], double d[3])
{
	double r[3], n[3];
	facet_calib_ray(c, u, v, r);
	double t = ray_sphere(c, s, r);
	if (t < 0)
		return -EDOM;
	for (int i = 0; i < 3; i++) {
		P[i] = c->centre[i] + t * r[i];
		n[i] = (P[i] - s->centre[i]) / s->radius;
	}
	double rn = dot3(r, n);
	for (int i = 0; i < 3; i++)
		d[i] = r[i] - 2 * rn * n[i];
	double len = sqrt(dot3(d, d));
	for (int i = 0; i < 3; i++)
		d[i] /= len;
	return 0;
}

/* Flood fill from the peak over 8-connected pixels of the mask above thr;
 * accumulates the weighted centroid. Returns -ERANGE when the region
 * touches a NaN (saturated) pixel. */
static int peak_region(const float *sig, const uint8_t *mask, int w, int h, int p0, double bg,
		       double thr, double *su, double *sv, double *sw)
{
	size_t n = (size_t)w * (size_t)h;
	int *stack = malloc(n * sizeof(*stack));
	uint8_t *seen = calloc(n, 1);
	int top = 0, rc = 0;
	if (!stack || !seen) {
		free(stack);
		free(seen);
		return -ENOMEM;
	}
	stack[top++] = p0;
	seen[p0] = 1;
	*su = *sv = *sw = 0;
	while (top > 0) {
		int p = stack[--top], x = p % w, y = p / w;
		double wt = sig[p] - bg;
		*su += wt * x;
		*sv += wt * y;
		*sw += wt;
		for (int dy = -1; dy <= 1; dy++)
			for (int dx = -1; dx <= 1; dx++) {
				int xx = x + dx, yy = y + dy, q = yy * w + xx;
				if (xx < 0 || yy < 0 || xx >= w || yy >= h || seen[q] || !mask[q])
					continue;
				seen[q] = 1;
				if (isnan(sig[q]))
					rc = -ERANGE;
				else if (sig[q] > thr)
					stack[top++] = q;
			}
	}
	free(stack);
	free(seen);
	return rc;
}

static int cmp_float(const void *a, const void *b)
{
	float x = *(const float *)a, y = *(const float *)b;
	return (x > y) - (x < y);
}

/* Median and MAD-based noise of the masked, finite signal. */
static int background(const float *sig, const uint8_t *mask, size_t n, double *med, double *noise)
{
	float *v = malloc(n * sizeof(*v));
	size_t m = 0;
	if (!v)
		return -ENOMEM;
	for (size_t i = 0; i < n; i++)
		if (mask[i] && isfinite(sig[i]))
			v[m++] = sig[i];
	if (!m) {
		free(v);
		*med = 0;
		*noise = 0;
		return 0;
	}
	qsort(v, m, sizeof(*v), cmp_float);
	*med = v[m / 2];
	for (size_t i = 0; i < m; i++)
		v[i] = (float)fabs(v[i] - *med);
	qsort(v, m, sizeof(*v), cmp_float);
	*noise = 1.4826 * v[m / 2];
	free(v);
	return 0;
}

int facet_calib_highlight(const float *sig, const uint8_t *mask, int w, int h,
			  double *u, double *v, double *peak, struct facet_err *err)
{
	size_t n = (size_t)w * (size_t)h;
	long best = -1;
	for (size_t i = 0; i < n; i++) {
		if (!mask[i])
			continue;
		if (isnan(sig[i]))
			return facet_err_set(err, -ERANGE,
				"highlight saturated at pixel %zu,%zu in every exposure (shorten the exposure or dim the LED)",
				i % (size_t)w, i / (size_t)w);
		if (best < 0 || sig[i] > sig[best])
			best = (long)i;
	}
	if (best < 0)
		return facet_err_set(err, -ENOENT, "no pixel of the sphere in the image");
	double med, noise;
	if (background(sig, mask, n, &med, &noise))
		return facet_err_set(err, -ENOMEM, "out of memory");
	double pk = sig[best] - med;
	*peak = sig[best];
	if (!(pk > 10 * noise) || !(pk > 0))
		return facet_err_set(err, -ENOENT,
			"no highlight on the sphere (peak %.3g above the background, noise %.3g): LED off, wrong sphere centre, or its reflection not on the sphere?",
			pk, noise);
	double su, sv, sw;
	/* Weights above the background over the whole spot down to 5 % of its
	 * peak: a cut near the top would leave a pixel or two for a spot
	 * narrower than a pixel and lock the centroid to the pixel grid. */
	int rc = peak_region(sig, mask, w, h, (int)best, med, med + 0.05 * pk, &su, &sv, &sw);
	if (rc == -ENOMEM)
		return facet_err_set(err, rc, "out of memory");
	if (rc)
		return facet_err_set(err, rc, "highlight at pixel %ld,%ld touches saturated pixels",
				     best % w, best / w);
	*u = su / sw;
	*v = sv / sw;
	return 0;
}

int facet_calib_closest_point(int n, const double (*P)[3], const double (*d)[3], double X[3],
			      double *miss)
{
	double A[9] = { 0 }, b[3] = { 0 };
	if (n < 2)
		return -EDOM;
	for (int k = 0; k < n; k++)
		for (int i = 0; i < 3; i++)
			for (int j = 0; j < 3; j++) {
				double m = (i == j) - d[k][i] * d[k][j];
				A[3 * i + j] += m;
				b[i] += m * P[k][j];
			}
	/* Cramer's rule on the symmetric 3x3 system. */
	double c0 = A[4] * A[8] - A[5] * A[7], c1 = A[5] * A[6] - A[3] * A[8], c2 = A[3] * A[7] - A[4] * A[6];
	double det = A[0] * c0 + A[1] * c1 + A[2] * c2;
	double scale = A[0] * A[4] * A[8] + 1e-300;
	if (fabs(det) < 1e-10 * fabs(scale) || fabs(det) < 1e-14)
		return -EDOM;
	for (int col = 0; col < 3; col++) {
		double M[9];
		memcpy(M, A, sizeof(M));
		for (int i = 0; i < 3; i++)
			M[3 * i + col] = b[i];
		X[col] = (M[0] * (M[4] * M[8] - M[5] * M[7]) - M[1] * (M[3] * M[8] - M[5] * M[6]) +
			  M[2] * (M[3] * M[7] - M[4] * M[6])) / det;
	}
	if (miss)
		for (int k = 0; k < n; k++) {
			double q[3] = { X[0] - P[k][0], X[1] - P[k][1], X[2] - P[k][2] };
			double t = dot3(q, d[k]);
			for (int i = 0; i < 3; i++)
				q[i] -= t * d[k][i];
			miss[k] = sqrt(dot3(q, q));
		}
	return 0;
}
