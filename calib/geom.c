/* Camera geometry for calibration (SPEC §3): Rodrigues, projection with
 * OpenCV distortion, and back-projection. calib/ keeps its own small copy
 * so the calibration does not depend on the fit's camera code paths. */
#include "calib/calib.h"

#include <errno.h>
#include <math.h>
#include <string.h>

static void mat_vec(const double M[9], const double x[3], double y[3])
{
	for (int i = 0; i < 3; i++)
		y[i] = M[3 * i] * x[0] + M[3 * i + 1] * x[1] + M[3 * i + 2] * x[2];
}

static void mat_t_vec(const double M[9], const double x[3], double y[3])
{
	for (int i = 0; i < 3; i++)
		y[i] = M[i] * x[0] + M[3 + i] * x[1] + M[6 + i] * x[2];
}

static double norm3(const double a[3])
{
	return sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
}

void facet_calib_rodrigues(const double rvec[3], double R[9])
{
	double th = norm3(rvec);
	if (th < 1e-15) {
		static const double I[9] = { 1, 0, 0, 0, 1, 0, 0, 0, 1 };
		memcpy(R, I, sizeof(I));
		return;
	}
	double k[3] = { rvec[0] / th, rvec[1] / th, rvec[2] / th };
	double c = cos(th), s = sin(th), C = 1 - c;
	R[0] = c + k[0] * k[0] * C;
	R[1] = k[0] * k[1] * C - k[2] * s;
	R[2] = k[0] * k[2] * C + k[1] * s;
	R[3] = k[1] * k[0] * C + k[2] * s;
	R[4] = c + k[1] * k[1] * C;
	R[5] = k[1] * k[2] * C - k[0] * s;
	R[6] = k[2] * k[0] * C - k[1] * s;
	R[7] = k[2] * k[1] * C + k[0] * s;
	R[8] = c + k[2] * k[2] * C;
}

void facet_calib_rodrigues_inv(const double R[9], double rvec[3])
{
	double tr = R[0] + R[4] + R[8];
	double c = fmax(-1.0, fmin(1.0, (tr - 1) / 2));
	double th = acos(c);
	double w[3] = { R[7] - R[5], R[2] - R[6], R[3] - R[1] };
	if (th < 1e-12) {
		rvec[0] = rvec[1] = rvec[2] = 0;
		return;
	}
	if (th < 3.14159265358979323846 - 1e-6) {
		double s = th / (2 * sin(th));
		for (int i = 0; i < 3; i++)
			rvec[i] = w[i] * s;
		return;
	}
	/* Near pi: axis from the diagonal of (R + I) / 2 = k k^T. */
	double k[3];
	for (int i = 0; i < 3; i++)
		k[i] = sqrt(fmax(0.0, (R[4 * i] + 1) / 2));
	if (R[1] + R[3] < 0)
		k[1] = -k[1];
	if (R[2] + R[6] < 0)
		k[2] = -k[2];
	for (int i = 0; i < 3; i++)
		rvec[i] = k[i] * th;
}

void facet_calib_cam_init(struct facet_calib_cam *c, const struct facet_calib_intrinsics *K,
			  const double rvec[3], const double tvec[3])
{
	c->K = *K;
	facet_calib_rodrigues(rvec, c->R);
	memcpy(c->t, tvec, sizeof(c->t));
	mat_t_vec(c->R, c->t, c->centre);
	for (int i = 0; i < 3; i++)
		c->centre[i] = -c->centre[i];
	if (!(c->f_number > 0))
		c->f_number = 4;
}

static void cross3(const double a[3], const double b[3], double o[3])
{
	o[0] = a[1] * b[2] - a[2] * b[1];
	o[1] = a[2] * b[0] - a[0] * b[2];
	o[2] = a[0] * b[1] - a[1] * b[0];
}

/* position/look_at/up -> R, t: camera +z towards look_at, -y along up. */
static int lookat_pose(const struct facet_camera_cfg *cc, double R[9], double t[3])
{
	double z[3], x[3], y[3], up[3];
	for (int i = 0; i < 3; i++) {
		z[i] = cc->look_at[i] - cc->position[i];
		up[i] = cc->up[i];
	}
	double nz = norm3(z);
	if (nz < 1e-12)
		return -EINVAL;
	for (int i = 0; i < 3; i++)
		z[i] /= nz;
	/* -y = up projected: y = -(up - (up.z) z); x = y cross z. */
	double uz = up[0] * z[0] + up[1] * z[1] + up[2] * z[2];
	for (int i = 0; i < 3; i++)
		y[i] = -(up[i] - uz * z[i]);
	double ny = norm3(y);
	if (ny < 1e-9)
		return -EINVAL;
	for (int i = 0; i < 3; i++)
		y[i] /= ny;
	cross3(y, z, x);
	for (int i = 0; i < 3; i++) {
		R[i] = x[i];
		R[3 + i] = y[i];
		R[6 + i] = z[i];
	}
	mat_vec(R, cc->position, t);
	for (int i = 0; i < 3; i++)
		t[i] = -t[i];
	return 0;
}

int facet_calib_cam_from_config(const struct facet_camera_cfg *cc, struct facet_calib_cam *c,
				struct facet_err *err)
{
	if (cc->projection == FACET_PROJ_ORTHOGRAPHIC)
		return facet_err_set(err, -EINVAL,
			"[camera] projection = orthographic: calibration needs a perspective camera");
	struct facet_calib_intrinsics K = {
		.width = cc->width, .height = cc->height,
		.fx = cc->fx, .fy = cc->fy, .cx = cc->cx, .cy = cc->cy,
	};
	memcpy(K.dist, cc->distortion, sizeof(K.dist));
	if (!(K.fx > 0 && K.fy > 0))
		return facet_err_set(err, -EINVAL, "[camera] fx, fy: must be > 0");
	double zero[3] = { 0, 0, 0 };
	c->f_number = cc->f_number;
	facet_calib_cam_init(c, &K, zero, zero);
	if (cc->pose == FACET_POSE_RVEC) {
		facet_calib_cam_init(c, &K, cc->rvec, cc->tvec);
		return 0;
	}
	if (lookat_pose(cc, c->R, c->t))
		return facet_err_set(err, -EINVAL,
			"[camera] position/look_at/up: degenerate (look_at = position or up along the view)");
	mat_t_vec(c->R, c->t, c->centre);
	for (int i = 0; i < 3; i++)
		c->centre[i] = -c->centre[i];
	return 0;
}

static void distort(const double *d, double x, double y, double *xd, double *yd)
{
	double r2 = x * x + y * y;
	double rad = 1 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 * r2 * r2;
	*xd = x * rad + 2 * d[2] * x * y + d[3] * (r2 + 2 * x * x);
	*yd = y * rad + d[2] * (r2 + 2 * y * y) + 2 * d[3] * x * y;
}

int facet_calib_project(const struct facet_calib_cam *c, const double X[3], double *u, double *v)
{
	double Xc[3];
	mat_vec(c->R, X, Xc);
	for (int i = 0; i < 3; i++)
		Xc[i] += c->t[i];
	if (Xc[2] <= 1e-12)
		return -EDOM;
	double xd, yd;
	distort(c->K.dist, Xc[0] / Xc[2], Xc[1] / Xc[2], &xd, &yd);
	*u = c->K.fx * xd + c->K.cx;
	*v = c->K.fy * yd + c->K.cy;
	return 0;
}

/* Undistortion by Newton iterations on the forward model (numerical
 * Jacobian): converges to 1e-12 for the distortions lenses have, where the
 * fixed-point scheme OpenCV uses can stall near the corners. */
static void undistort(const double *d, double xd, double yd, double *x, double *y)
{
	double px = xd, py = yd;
	for (int it = 0; it < 20; it++) {
		double fx, fy, ax, ay, bx, by, h = 1e-7;
		distort(d, px, py, &fx, &fy);
		double ex = fx - xd, ey = fy - yd;
		if (fabs(ex) + fabs(ey) < 1e-14)
			break;
		distort(d, px + h, py, &ax, &ay);
		distort(d, px, py + h, &bx, &by);
		double j11 = (ax - fx) / h, j21 = (ay - fy) / h, j12 = (bx - fx) / h, j22 = (by - fy) / h;
		double det = j11 * j22 - j12 * j21;
		if (fabs(det) < 1e-12)
			break;
		px -= (j22 * ex - j12 * ey) / det;
		py -= (-j21 * ex + j11 * ey) / det;
	}
	*x = px;
	*y = py;
}

void facet_calib_ray(const struct facet_calib_cam *c, double u, double v, double dir[3])
{
	double x, y;
	undistort(c->K.dist, (u - c->K.cx) / c->K.fx, (v - c->K.cy) / c->K.fy, &x, &y);
	double dc[3] = { x, y, 1 };
	mat_t_vec(c->R, dc, dir);
	double n = norm3(dir);
	for (int i = 0; i < 3; i++)
		dir[i] /= n;
}
