/* Bench geometry (SPEC §3). Conventions: OpenCV pinhole camera,
 * X_cam = R X_world + t, pixel centres at integer (u, v); see
 * docs/physics.md. */
#include "model/geometry.h"

#include <errno.h>
#include <math.h>
#include <string.h>

#include "model/reflectance.h"

/* Undistortion stops when the re-distorted point is this close to the
 * measured one, in pixels. */
#define UNDIST_TOL_PX 1e-13
#define UNDIST_MAX_ITER 100

static double dot3(const double a[3], const double b[3])
{
	return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static void cross3(const double a[3], const double b[3], double out[3])
{
	double r[3] = { a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
			a[0] * b[1] - a[1] * b[0] };
	memcpy(out, r, sizeof(r));
}

static double normalize3(double a[3])
{
	double len = sqrt(dot3(a, a));
	if (len > 0.0)
		for (int i = 0; i < 3; i++)
			a[i] /= len;
	return len;
}

/* y = R x, and y = R^T x. */
static void mat_vec(const double R[9], const double x[3], double y[3])
{
	double r[3];
	for (int i = 0; i < 3; i++)
		r[i] = R[3 * i] * x[0] + R[3 * i + 1] * x[1] + R[3 * i + 2] * x[2];
	memcpy(y, r, sizeof(r));
}

static void mat_t_vec(const double R[9], const double x[3], double y[3])
{
	double r[3];
	for (int i = 0; i < 3; i++)
		r[i] = R[i] * x[0] + R[3 + i] * x[1] + R[6 + i] * x[2];
	memcpy(y, r, sizeof(r));
}

void facet_rodrigues_to_matrix(const double rvec[3], double R[9])
{
	double theta = sqrt(dot3(rvec, rvec));
	double k[3], c, s, C;

	if (theta < 1e-300) {
		static const double id[9] = { 1, 0, 0, 0, 1, 0, 0, 0, 1 };
		memcpy(R, id, sizeof(id));
		return;
	}
	for (int i = 0; i < 3; i++)
		k[i] = rvec[i] / theta;
	c = cos(theta);
	s = sin(theta);
	C = 1.0 - c;
	/* R = c I + (1 - c) k k^T + s [k]_x */
	R[0] = c + C * k[0] * k[0];
	R[1] = C * k[0] * k[1] - s * k[2];
	R[2] = C * k[0] * k[2] + s * k[1];
	R[3] = C * k[1] * k[0] + s * k[2];
	R[4] = c + C * k[1] * k[1];
	R[5] = C * k[1] * k[2] - s * k[0];
	R[6] = C * k[2] * k[0] - s * k[1];
	R[7] = C * k[2] * k[1] + s * k[0];
	R[8] = c + C * k[2] * k[2];
}

void facet_matrix_to_rodrigues(const double R[9], double rvec[3])
{
	/* Axis from the antisymmetric part, angle from atan2(sin, cos); near
	 * pi the antisymmetric part vanishes and the axis comes from the
	 * symmetric part instead (as cv::Rodrigues does). */
	double ax[3] = { R[7] - R[5], R[2] - R[6], R[3] - R[1] };
	double s2 = sqrt(dot3(ax, ax));          /* 2 sin(theta) */
	double c = 0.5 * (R[0] + R[4] + R[8] - 1.0);
	double theta = atan2(0.5 * s2, c);

	if (s2 > 1e-6 || c > 0.0) {
		for (int i = 0; i < 3; i++)
			rvec[i] = s2 > 0.0 ? ax[i] / s2 * theta : 0.0;
		return;
	}
	/* theta near pi: the symmetric part R = c I + (1 - c) k k^T gives
	 * k_i^2 = (R_ii - c)/(1 - c) and k_i k_j = (R_ij + R_ji)/(2 (1 - c)). */
	{
		double d[3], k[3], w = 1.0 - c;
		for (int i = 0; i < 3; i++)
			d[i] = sqrt(fmax(0.0, (R[4 * i] - c) / w));
		int big = d[0] >= d[1] && d[0] >= d[2] ? 0 : (d[1] >= d[2] ? 1 : 2);
		k[big] = d[big];
		for (int i = 0; i < 3; i++)
			if (i != big)
				k[i] = (R[3 * big + i] + R[3 * i + big]) / (2.0 * w * d[big]);
		normalize3(k);
		/* pick the sign that matches the residual antisymmetric part */
		if (dot3(k, ax) < 0.0)
			for (int i = 0; i < 3; i++)
				k[i] = -k[i];
		for (int i = 0; i < 3; i++)
			rvec[i] = k[i] * theta;
	}
}

/* Rows of R are the camera axes in world: x right, y down, z forward. */
int facet_camera_set_lookat(struct facet_camera_model *cam, const double position[3],
			    const double look_at[3], const double up[3])
{
	double z[3], y[3], x[3], upp[3];

	for (int i = 0; i < 3; i++)
		z[i] = look_at[i] - position[i];
	if (!(normalize3(z) > 0.0))
		return -EINVAL;
	/* -y along the projection of up onto the image plane */
	double uz = dot3(up, z);
	for (int i = 0; i < 3; i++)
		upp[i] = up[i] - uz * z[i];
	double ulen = sqrt(dot3(up, up)), plen = normalize3(upp);
	if (!(plen > 1e-9 * ulen) || !(ulen > 0.0))
		return -EINVAL;
	for (int i = 0; i < 3; i++)
		y[i] = -upp[i];
	cross3(y, z, x);
	for (int i = 0; i < 3; i++) {
		cam->R[i] = x[i];
		cam->R[3 + i] = y[i];
		cam->R[6 + i] = z[i];
		cam->centre[i] = position[i];
	}
	mat_vec(cam->R, cam->centre, cam->t);
	for (int i = 0; i < 3; i++)
		cam->t[i] = -cam->t[i];
	return 0;
}

void facet_camera_set_rvec(struct facet_camera_model *cam, const double rvec[3], const double tvec[3])
{
	facet_rodrigues_to_matrix(rvec, cam->R);
	memcpy(cam->t, tvec, sizeof(cam->t));
	mat_t_vec(cam->R, cam->t, cam->centre);
	for (int i = 0; i < 3; i++)
		cam->centre[i] = -cam->centre[i];
}

int facet_camera_check(struct facet_camera_model *cam)
{
	cam->has_dist = false;
	for (int i = 0; i < 5; i++)
		if (cam->dist[i] != 0.0)
			cam->has_dist = true;
	if (!(cam->f_number > 0.0))
		return -EINVAL;
	if (cam->orthographic ? !(cam->pixel_mm > 0.0) : !(cam->fx > 0.0 && cam->fy > 0.0))
		return -EINVAL;
	return 0;
}

void facet_light_model_init(struct facet_light_model *lm, bool distant, double J, double m,
			    const double pos[3], const double dir[3], const double *aim)
{
	memset(lm, 0, sizeof(*lm));
	lm->distant = distant;
	lm->J = J;
	lm->m = m;
	memcpy(lm->pos, pos, sizeof(lm->pos));
	memcpy(lm->dir, dir, sizeof(lm->dir));
	normalize3(lm->dir);
	for (int i = 0; i < 3; i++)
		lm->axis[i] = (aim ? aim[i] : 0.0) - pos[i];
	/* An LED sitting on its own aim point has no axis; point it down. */
	if (!(normalize3(lm->axis) > 0.0)) {
		lm->axis[0] = lm->axis[1] = 0.0;
		lm->axis[2] = -1.0;
	}
}

/* OpenCV's distortion model on normalised coordinates. */
static void distort(const double k[5], double x, double y, double *xd, double *yd)
{
	double r2 = x * x + y * y;
	double rad = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[4]));
	*xd = x * rad + 2.0 * k[2] * x * y + k[3] * (r2 + 2.0 * x * x);
	*yd = y * rad + k[2] * (r2 + 2.0 * y * y) + 2.0 * k[3] * x * y;
}

/* Inverts distort() by Newton's method from the distorted point (the
 * fixed-point iteration of cv::undistortPoints converges to the same root
 * but slowly at the image corners). */
static void undistort(const struct facet_camera_model *cam, double xd, double yd,
		      double *x, double *y)
{
	const double *k = cam->dist;
	double px = xd, py = yd;
	double tol = UNDIST_TOL_PX / fmax(cam->fx, cam->fy);

	for (int it = 0; it < UNDIST_MAX_ITER; it++) {
		double fx, fy, r2 = px * px + py * py;
		distort(k, px, py, &fx, &fy);
		double ex = fx - xd, ey = fy - yd;
		if (fabs(ex) <= tol && fabs(ey) <= tol)
			break;
		double rad = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[4]));
		double drad = k[0] + r2 * (2.0 * k[1] + 3.0 * r2 * k[4]);
		double a = rad + 2.0 * px * px * drad + 2.0 * k[2] * py + 6.0 * k[3] * px;
		double b = 2.0 * px * py * drad + 2.0 * k[2] * px + 2.0 * k[3] * py;
		double d = rad + 2.0 * py * py * drad + 6.0 * k[2] * py + 2.0 * k[3] * px;
		double det = a * d - b * b;
		if (!(fabs(det) > 1e-300))
			break;
		px -= (d * ex - b * ey) / det;
		py -= (a * ey - b * ex) / det;
	}
	*x = px;
	*y = py;
}

void facet_camera_ray(const struct facet_camera_model *cam, double u, double v,
		      double origin[3], double dir[3])
{
	static const double zaxis[3] = { 0, 0, 1 };

	if (cam->orthographic) {
		double off[3] = { (u - cam->cx) * cam->pixel_mm, (v - cam->cy) * cam->pixel_mm, 0 };
		mat_t_vec(cam->R, off, origin);
		for (int i = 0; i < 3; i++)
			origin[i] += cam->centre[i];
		mat_t_vec(cam->R, zaxis, dir);
		return;
	}
	double x = (u - cam->cx) / cam->fx, y = (v - cam->cy) / cam->fy;
	if (cam->has_dist)
		undistort(cam, x, y, &x, &y);
	double dc[3] = { x, y, 1.0 };
	normalize3(dc);
	mat_t_vec(cam->R, dc, dir);
	memcpy(origin, cam->centre, 3 * sizeof(double));
}

int facet_camera_pixel(const struct facet_camera_model *cam, double u, double v,
		       struct facet_pixel_geom *out)
{
	double o[3], d[3], axis[3];
	static const double zaxis[3] = { 0, 0, 1 };

	facet_camera_ray(cam, u, v, o, d);
	if (!(fabs(d[2]) > 1e-300))
		return -EDOM;
	double s = -o[2] / d[2];
	if (!(s > 0.0) || !isfinite(s))
		return -EDOM;
	for (int i = 0; i < 3; i++) {
		out->P[i] = o[i] + s * d[i];
		out->v[i] = -d[i];
	}
	out->P[2] = 0.0;
	mat_t_vec(cam->R, zaxis, axis);
	out->cos_gamma = cam->orthographic ? 1.0 : fmin(1.0, dot3(d, axis));
	double cg2 = out->cos_gamma * out->cos_gamma;
	out->cam = 0.25 * FACET_PI / (cam->f_number * cam->f_number) * cg2 * cg2;
	return 0;
}

int facet_camera_project(const struct facet_camera_model *cam, const double X[3],
			 double *u, double *v)
{
	double Xc[3], x, y;

	mat_vec(cam->R, X, Xc);
	for (int i = 0; i < 3; i++)
		Xc[i] += cam->t[i];
	if (cam->orthographic) {
		*u = Xc[0] / cam->pixel_mm + cam->cx;
		*v = Xc[1] / cam->pixel_mm + cam->cy;
		return Xc[2] > 0.0 ? 0 : -EDOM;
	}
	if (!(Xc[2] > 0.0))
		return -EDOM;
	x = Xc[0] / Xc[2];
	y = Xc[1] / Xc[2];
	if (cam->has_dist)
		distort(cam->dist, x, y, &x, &y);
	*u = cam->fx * x + cam->cx;
	*v = cam->fy * y + cam->cy;
	return 0;
}

void facet_light_at(const struct facet_light_model *lm, const double P[3],
		    double l[3], double *E)
{
	if (lm->distant) {
		memcpy(l, lm->dir, 3 * sizeof(double));
		*E = lm->J;
		return;
	}
	for (int i = 0; i < 3; i++)
		l[i] = lm->pos[i] - P[i];
	double r2 = dot3(l, l);
	if (!(r2 > 0.0)) {
		l[0] = l[1] = 0.0;
		l[2] = 1.0;
		*E = 0.0;
		return;
	}
	normalize3(l);
	*E = lm->J / r2;
	if (lm->m != 0.0) {
		/* phi: angle between the LED axis and the direction LED -> P */
		double cphi = -dot3(lm->axis, l);
		*E = cphi > 0.0 ? *E * pow(cphi, lm->m) : 0.0;
	}
}
