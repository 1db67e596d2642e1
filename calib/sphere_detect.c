/* Finding the mirror sphere in an image: the largest bright disc, then its
 * centre refined so that the sphere's silhouette cone (tangent rays from
 * the camera centre) matches the sub-pixel edge of the disc. */
#include "calib/calib.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

struct edge_pts {
	double (*p)[2];
	int n, cap;
};

static int edge_add(struct edge_pts *e, double u, double v)
{
	if (e->n == e->cap) {
		int cap = e->cap ? 2 * e->cap : 256;
		void *q = realloc(e->p, (size_t)cap * sizeof(*e->p));
		if (!q)
			return -ENOMEM;
		e->p = q;
		e->cap = cap;
	}
	e->p[e->n][0] = u;
	e->p[e->n][1] = v;
	e->n++;
	return 0;
}

/* Largest 4-connected component above thr: label image, returns its size
 * and bounding box. */
static long largest_blob(const float *img, int w, int h, double thr, uint8_t *blob, int box[4])
{
	size_t n = (size_t)w * (size_t)h;
	int *lab = calloc(n, sizeof(*lab)), *stack = malloc(n * sizeof(*stack));
	long best = 0;
	int best_lab = 0, next = 0;
	if (!lab || !stack)
		goto out;
	for (size_t s = 0; s < n; s++) {
		if (lab[s] || !(img[s] > thr))
			continue;
		long size = 0;
		int top = 0;
		lab[s] = ++next;
		stack[top++] = (int)s;
		while (top) {
			int p = stack[--top], x = p % w, y = p / w;
			size++;
			const int nb[4][2] = { { x - 1, y }, { x + 1, y }, { x, y - 1 }, { x, y + 1 } };
			for (int k = 0; k < 4; k++) {
				int xx = nb[k][0], yy = nb[k][1];
				if (xx < 0 || yy < 0 || xx >= w || yy >= h)
					continue;
				int q = yy * w + xx;
				if (!lab[q] && img[q] > thr) {
					lab[q] = next;
					stack[top++] = q;
				}
			}
		}
		if (size > best) {
			best = size;
			best_lab = next;
		}
	}
	box[0] = w;
	box[1] = h;
	box[2] = box[3] = -1;
	for (size_t p = 0; p < n; p++) {
		blob[p] = best_lab && lab[p] == best_lab;
		if (blob[p]) {
			int x = (int)(p % (size_t)w), y = (int)(p / (size_t)w);
			box[0] = x < box[0] ? x : box[0];
			box[1] = y < box[1] ? y : box[1];
			box[2] = x > box[2] ? x : box[2];
			box[3] = y > box[3] ? y : box[3];
		}
	}
out:
	free(lab);
	free(stack);
	return best;
}

/* Sub-pixel threshold crossings on the outer edge of the blob, along rows
 * and columns. */
static int blob_edges(const float *img, const uint8_t *blob, int w, int h, const int box[4], double thr,
		      struct edge_pts *e)
{
	for (int y = box[1]; y <= box[3]; y++)
		for (int x = box[0] - 1; x <= box[2]; x++) {
			int a = x >= 0 && blob[(size_t)y * w + x], b = x + 1 < w && blob[(size_t)y * w + x + 1];
			if (a == b || x < 0 || x + 1 >= w)
				continue;
			double va = img[(size_t)y * w + x], vb = img[(size_t)y * w + x + 1];
			if (edge_add(e, x + (thr - va) / (vb - va), y))
				return -ENOMEM;
		}
	for (int x = box[0]; x <= box[2]; x++)
		for (int y = box[1] - 1; y <= box[3]; y++) {
			int a = y >= 0 && blob[(size_t)y * w + x], b = y + 1 < h && blob[(size_t)(y + 1) * w + x];
			if (a == b || y < 0 || y + 1 >= h)
				continue;
			double va = img[(size_t)y * w + x], vb = img[(size_t)(y + 1) * w + x];
			if (edge_add(e, x, y + (thr - va) / (vb - va)))
				return -ENOMEM;
		}
	return 0;
}

/* Sum of squared silhouette residuals for a sphere centre (X, Y, R):
 * angle between each edge ray and the centre direction minus the cone's
 * half angle asin(R / distance). */
static double cone_cost(const struct facet_calib_cam *c, const double (*rays)[3], int n,
			double X, double Y, double R)
{
	double q[3] = { X - c->centre[0], Y - c->centre[1], R - c->centre[2] };
	double D = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]);
	double half = asin(fmin(1.0, R / D)), s = 0;
	for (int i = 0; i < n; i++) {
		double cs = (rays[i][0] * q[0] + rays[i][1] * q[1] + rays[i][2] * q[2]) / D;
		double r = acos(fmax(-1.0, fmin(1.0, cs))) - half;
		s += r * r;
	}
	return s;
}

/* Gauss-Newton would need residual vectors; a small Newton step on the
 * 2-parameter cost with finite differences is enough and short. */
static void refine_centre(const struct facet_calib_cam *c, const double (*rays)[3], int n,
			  struct facet_calib_sphere *s)
{
	double X = s->centre[0], Y = s->centre[1], R = s->radius, hstep = 1e-3 * R;
	for (int it = 0; it < 30; it++) {
		double f0 = cone_cost(c, rays, n, X, Y, R);
		double fxp = cone_cost(c, rays, n, X + hstep, Y, R), fxm = cone_cost(c, rays, n, X - hstep, Y, R);
		double fyp = cone_cost(c, rays, n, X, Y + hstep, R), fym = cone_cost(c, rays, n, X, Y - hstep, R);
		double fpp = cone_cost(c, rays, n, X + hstep, Y + hstep, R);
		double gx = (fxp - fxm) / (2 * hstep), gy = (fyp - fym) / (2 * hstep);
		double hxx = (fxp - 2 * f0 + fxm) / (hstep * hstep), hyy = (fyp - 2 * f0 + fym) / (hstep * hstep);
		double hxy = (fpp - fxp - fyp + f0) / (hstep * hstep);
		double det = hxx * hyy - hxy * hxy;
		if (!(det > 0) || !(hxx > 0))
			break;
		double dx = -(hyy * gx - hxy * gy) / det, dy = -(-hxy * gx + hxx * gy) / det;
		/* damp: never move more than a radius per step */
		double len = hypot(dx, dy);
		if (len > R) {
			dx *= R / len;
			dy *= R / len;
		}
		if (cone_cost(c, rays, n, X + dx, Y + dy, R) > f0)
			break;
		X += dx;
		Y += dy;
		if (len < 1e-6 * R)
			break;
	}
	s->centre[0] = X;
	s->centre[1] = Y;
}

static int cmp_float(const void *a, const void *b)
{
	float x = *(const float *)a, y = *(const float *)b;
	return (x > y) - (x < y);
}

static double percentile(const float *img, size_t n, double q)
{
	float *v = malloc(n * sizeof(*v));
	size_t m = 0;
	double r = NAN;
	if (!v)
		return NAN;
	for (size_t i = 0; i < n; i++)
		if (isfinite(img[i]))
			v[m++] = img[i];
	if (m) {
		qsort(v, m, sizeof(*v), cmp_float);
		r = v[(size_t)(q * (double)(m - 1))];
	}
	free(v);
	return r;
}

int facet_calib_sphere_detect(const struct facet_calib_cam *c, const float *img, double radius,
			      struct facet_calib_sphere *s, double *u, double *v, double *r_px,
			      struct facet_err *err)
{
	int w = c->K.width, h = c->K.height, box[4], rc;
	size_t n = (size_t)w * (size_t)h;
	double lo = percentile(img, n, 0.05), hi = percentile(img, n, 0.99);
	if (!(hi > lo) || !(hi > 0))
		return facet_err_set(err, -ENOENT,
			"sphere not found: no lit disc in the image (a mirror sphere under the LEDs shows only its highlights: give --sphere-image with an evenly lit view, or --centre U,V)");
	double thr = 0.5 * (lo + hi);
	uint8_t *blob = malloc(n);
	struct edge_pts e = { 0 };
	double (*rays)[3] = NULL;
	if (!blob)
		return facet_err_set(err, -ENOMEM, "out of memory");
	long area = largest_blob(img, w, h, thr, blob, box);
	double rp = sqrt((double)area / 3.14159265358979323846);
	if (area < 50 || box[0] <= 0 || box[1] <= 0 || box[2] >= w - 1 || box[3] >= h - 1 ||
	    area < 0.6 * 3.14159265358979323846 * 0.25 * (box[2] - box[0] + 1) * (box[3] - box[1] + 1)) {
		rc = facet_err_set(err, -ENOENT,
			"sphere not found: no round bright disc inside the image (largest bright region %ld pixels); give --centre U,V,R_PX",
			area);
		goto out;
	}
	if ((rc = blob_edges(img, blob, w, h, box, thr, &e)) ||
	    !(rays = malloc((size_t)e.n * sizeof(*rays)))) {
		rc = facet_err_set(err, -ENOMEM, "out of memory");
		goto out;
	}
	double su = 0, sv = 0;
	for (int i = 0; i < e.n; i++) {
		facet_calib_ray(c, e.p[i][0], e.p[i][1], rays[i]);
		su += e.p[i][0];
		sv += e.p[i][1];
	}
	if ((rc = facet_calib_sphere_at_pixel(c, su / e.n, sv / e.n, radius, s, err)))
		goto out;
	refine_centre(c, (const double (*)[3])rays, e.n, s);
	if ((rc = facet_calib_project(c, s->centre, u, v)))
		rc = facet_err_set(err, -ENOENT, "sphere not found: the fitted centre is behind the camera");
	*r_px = rp;
out:
	free(blob);
	free(e.p);
	free(rays);
	return rc;
}
