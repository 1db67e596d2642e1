/* Chessboard calibration: camera intrinsics (calibrateCamera over views)
 * and the camera pose from one view of a board lying on the sample. */
#include "calib/calib.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "common/parse.h"
#ifdef FACET_HAVE_OPENCV
#include "calib/cv_shim.h"
#endif

int facet_calib_parse_board(const char *s, struct facet_calib_board *b, struct facet_err *err)
{
	char buf[64];
	const char *x = s ? strchr(s, 'x') : NULL;
	long c, r;
	if (!x || (size_t)(x - s) >= sizeof(buf))
		return facet_err_set(err, -EINVAL, "--board '%s': expected COLSxROWS (inner corners), e.g. 9x6",
				     s ? s : "");
	memcpy(buf, s, (size_t)(x - s));
	buf[x - s] = '\0';
	if (facet_parse_long(buf, &c) || facet_parse_long(x + 1, &r) || c < 2 || r < 2 || c > 64 || r > 64)
		return facet_err_set(err, -EINVAL,
				     "--board '%s': inner corners per row and column must be between 2 and 64", s);
	b->cols = (int)c;
	b->rows = (int)r;
	return 0;
}

static int cmp_float(const void *a, const void *b)
{
	float x = *(const float *)a, y = *(const float *)b;
	return (x > y) - (x < y);
}

void facet_calib_gray8(const float *img, int w, int h, uint8_t *out)
{
	size_t n = (size_t)w * (size_t)h, m = 0;
	float *tmp = malloc(n * sizeof(*tmp));
	float lo = 0, hi = 1;
	if (tmp) {
		for (size_t i = 0; i < n; i++)
			if (isfinite(img[i]))
				tmp[m++] = img[i];
		if (m) {
			qsort(tmp, m, sizeof(*tmp), cmp_float);
			lo = tmp[(size_t)(0.005 * (double)(m - 1))];
			hi = tmp[(size_t)(0.995 * (double)(m - 1))];
		}
		free(tmp);
	}
	if (!(hi > lo))
		hi = lo + 1;
	for (size_t i = 0; i < n; i++) {
		double g = isfinite(img[i]) ? 255.0 * (img[i] - lo) / (hi - lo) : 0;
		out[i] = (uint8_t)lround(fmin(255.0, fmax(0.0, g)));
	}
}

#ifdef FACET_HAVE_OPENCV
/* Board-frame object points: corner (c, r) at (c s, r s, 0). */
static double *board_points(const struct facet_calib_board *b)
{
	int n = b->cols * b->rows;
	double *obj = malloc((size_t)n * 3 * sizeof(*obj));
	if (!obj)
		return NULL;
	for (int r = 0; r < b->rows; r++)
		for (int c = 0; c < b->cols; c++) {
			double *p = obj + 3 * (r * b->cols + c);
			p[0] = c * b->square_mm;
			p[1] = r * b->square_mm;
			p[2] = 0;
		}
	return obj;
}
#endif

int facet_calib_find_board(const struct facet_calib_view *v, const struct facet_calib_board *b,
			   double *corners, struct facet_err *err)
{
#ifdef FACET_HAVE_OPENCV
	int n = b->cols * b->rows;
	const struct facet_cv_ops *cv = facet_cv("chessboard detection (OpenCV)", err);
	if (!cv)
		return -ELIBACC;
	int rc = cv->find_chessboard(v->gray, v->width, v->height, b->cols, b->rows, corners);
	if (rc == -ENOENT)
		return facet_err_set(err, rc, "%s: no %dx%d chessboard found", v->name, b->cols, b->rows);
	if (rc)
		return facet_err_set(err, rc, "%s: chessboard detection failed", v->name);
	/* Reversing the list is the same grid turned by 180 degrees; pick the
	 * order whose first corner is nearer the image's top-left. */
	double *l = corners + 2 * (n - 1);
	if (corners[0] + corners[1] > l[0] + l[1]) {
		for (int i = 0, j = n - 1; i < j; i++, j--)
			for (int k = 0; k < 2; k++) {
				double t = corners[2 * i + k];
				corners[2 * i + k] = corners[2 * j + k];
				corners[2 * j + k] = t;
			}
	}
	return 0;
#else
	(void)corners;
	(void)b;
	return facet_err_set(err, -ENOTSUP, "%s: chessboard detection needs OpenCV (not in this build)", v->name);
#endif
}

void facet_calib_camera_result_free(struct facet_calib_camera_result *res)
{
	if (!res)
		return;
	free(res->found);
	free(res->view_rms_px);
	res->found = NULL;
	res->view_rms_px = NULL;
}

#ifdef FACET_HAVE_OPENCV
static int check_sizes(const struct facet_calib_view *views, int n, struct facet_err *err)
{
	for (int i = 1; i < n; i++)
		if (views[i].width != views[0].width || views[i].height != views[0].height)
			return facet_err_set(err, -EINVAL, "%s: %dx%d pixels, but %s is %dx%d (all images must have one size)",
					     views[i].name, views[i].width, views[i].height,
					     views[0].name, views[0].width, views[0].height);
	return 0;
}

static int run_calibration(const struct facet_calib_board *b, const double *obj, const double *img,
			   struct facet_calib_camera_result *res, struct facet_err *err)
{
	int npts = b->cols * b->rows;
	struct facet_cv_intrinsics ci;
	double *vrms = malloc((size_t)res->n_used * sizeof(*vrms));
	if (!vrms)
		return facet_err_set(err, -ENOMEM, "out of memory");
	const struct facet_cv_ops *cv = facet_cv("camera calibration (OpenCV)", err);
	if (!cv) {
		free(vrms);
		return -ELIBACC;
	}
	int rc = cv->calibrate(res->n_used, npts, obj, img, res->K.width, res->K.height,
			       !res->fit_k3, &ci, NULL, NULL, vrms, &res->rms_px);
	if (rc) {
		free(vrms);
		return facet_err_set(err, rc, "calibrateCamera failed (views too similar or degenerate?)");
	}
	res->K.fx = ci.fx;
	res->K.fy = ci.fy;
	res->K.cx = ci.cx;
	res->K.cy = ci.cy;
	memcpy(res->K.dist, ci.dist, sizeof(ci.dist));
	for (int i = 0, k = 0; i < res->n_views; i++)
		res->view_rms_px[i] = res->found[i] ? vrms[k++] : NAN;
	free(vrms);
	return 0;
}
#endif

int facet_calib_camera(const struct facet_calib_view *views, int n, const struct facet_calib_board *b,
		       struct facet_calib_camera_result *res, struct facet_err *err)
{
	bool fit_k3 = res->fit_k3;
	memset(res, 0, sizeof(*res));
	res->fit_k3 = fit_k3;
#ifdef FACET_HAVE_OPENCV
	int npts = b->cols * b->rows, rc;
	if (n < 1)
		return facet_err_set(err, -EINVAL, "no images given");
	if ((rc = check_sizes(views, n, err)))
		return rc;
	res->n_views = n;
	res->K.width = views[0].width;
	res->K.height = views[0].height;
	res->found = calloc((size_t)n, sizeof(*res->found));
	res->view_rms_px = calloc((size_t)n, sizeof(*res->view_rms_px));
	double *img = malloc((size_t)n * (size_t)npts * 2 * sizeof(*img));
	double *obj = board_points(b);
	if (!res->found || !res->view_rms_px || !img || !obj) {
		rc = facet_err_set(err, -ENOMEM, "out of memory");
		goto out;
	}
	for (int i = 0; i < n; i++) {
		double *c = img + (size_t)res->n_used * npts * 2;
		struct facet_err e2;
		rc = facet_calib_find_board(&views[i], b, c, &e2);
		if (rc == -ENOENT)
			continue;
		if (rc) {
			*err = e2;
			goto out;
		}
		res->found[i] = true;
		res->n_used++;
	}
	if (res->n_used < 3) {
		char names[256] = "";
		size_t len = 0;
		for (int i = 0; i < n && len < sizeof(names); i++)
			if (!res->found[i]) {
				int k = snprintf(names + len, sizeof(names) - len, "%s%s", len ? ", " : "", views[i].name);
				len += k > 0 ? (size_t)k : 0;
			}
		rc = facet_err_set(err, -EINVAL, "chessboard found in %d of %d images; at least 3 views are needed (not found in: %s)",
				   res->n_used, n, names);
		goto out;
	}
	rc = run_calibration(b, obj, img, res, err);
out:
	free(img);
	free(obj);
	if (rc)
		facet_calib_camera_result_free(res);
	return rc;
#else
	(void)views;
	(void)n;
	(void)b;
	return facet_err_set(err, -ENOTSUP, "camera calibration needs OpenCV (not in this build)");
#endif
}

#ifdef FACET_HAVE_OPENCV
/* Inverts the symmetric positive 6x6 matrix A in place (Gauss-Jordan
 * with partial pivoting); -EDOM when singular. */
static int invert6(double A[36])
{
	double M[6][12];
	for (int i = 0; i < 6; i++)
		for (int j = 0; j < 12; j++)
			M[i][j] = j < 6 ? A[6 * i + j] : (j - 6 == i);
	for (int c = 0; c < 6; c++) {
		int p = c;
		for (int r = c + 1; r < 6; r++)
			if (fabs(M[r][c]) > fabs(M[p][c]))
				p = r;
		if (fabs(M[p][c]) < 1e-300)
			return -EDOM;
		for (int j = 0; j < 12; j++) {
			double t = M[c][j];
			M[c][j] = M[p][j];
			M[p][j] = t;
		}
		double d = M[c][c];
		for (int j = 0; j < 12; j++)
			M[c][j] /= d;
		for (int r = 0; r < 6; r++)
			if (r != c) {
				double f = M[r][c];
				for (int j = 0; j < 12; j++)
					M[r][j] -= f * M[c][j];
			}
	}
	for (int i = 0; i < 6; i++)
		for (int j = 0; j < 6; j++)
			A[6 * i + j] = M[i][j + 6];
	return 0;
}

/* Projects object point X with pose (rvec, tvec) through K. */
static void project_pose(const struct facet_calib_intrinsics *K, const double p[6], const double X[3],
			 double *u, double *v)
{
	struct facet_calib_cam c;
	memset(&c, 0, sizeof(c));
	facet_calib_cam_init(&c, K, p, p + 3);
	if (facet_calib_project(&c, X, u, v))
		*u = *v = NAN;
}

/* Pose covariance sigma^2 (J^T J)^-1 with numerical J; reports the
 * largest rotation sigma and the camera-centre sigma (propagated through
 * C = -R^T t to first order). The residual of a good image is partly
 * systematic, so read these as the scale of the error, not a bound. */
static void pose_uncertainty(const struct facet_calib_intrinsics *K, const double rvec[3], const double tvec[3],
			     const double *obj, int n, double rms, struct facet_calib_pose_result *out)
{
	double p0[6] = { rvec[0], rvec[1], rvec[2], tvec[0], tvec[1], tvec[2] }, JtJ[36] = { 0 };
	const double h[6] = { 1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4 };
	for (int i = 0; i < n; i++) {
		double g[2][6], u0, v0;
		project_pose(K, p0, obj + 3 * i, &u0, &v0);
		for (int k = 0; k < 6; k++) {
			double p[6], u, v;
			memcpy(p, p0, sizeof(p));
			p[k] += h[k];
			project_pose(K, p, obj + 3 * i, &u, &v);
			g[0][k] = (u - u0) / h[k];
			g[1][k] = (v - v0) / h[k];
		}
		for (int a = 0; a < 6; a++)
			for (int b = 0; b < 6; b++)
				JtJ[6 * a + b] += g[0][a] * g[0][b] + g[1][a] * g[1][b];
	}
	out->rot_sigma_deg = out->centre_sigma_mm = NAN;
	if (invert6(JtJ))
		return;
	double s2 = rms * rms / 2; /* per image coordinate */
	double rmax = 0;
	for (int k = 0; k < 3; k++)
		rmax = fmax(rmax, JtJ[7 * k]);
	out->rot_sigma_deg = sqrt(s2 * rmax) * 180 / 3.14159265358979323846;
	/* centre C(p) = -R(r)^T t: var(C_i) = g_i^T Cov g_i */
	double var = 0;
	for (int i = 0; i < 3; i++) {
		double gi[6], q = 0;
		for (int k = 0; k < 6; k++) {
			double p[6], R0[9], R1[9], c0 = 0, c1 = 0;
			memcpy(p, p0, sizeof(p));
			p[k] += h[k];
			facet_calib_rodrigues(p0, R0);
			facet_calib_rodrigues(p, R1);
			for (int j = 0; j < 3; j++) {
				c0 -= R0[3 * j + i] * p0[3 + j];
				c1 -= R1[3 * j + i] * p[3 + j];
			}
			gi[k] = (c1 - c0) / h[k];
		}
		for (int a = 0; a < 6; a++)
			for (int b = 0; b < 6; b++)
				q += gi[a] * JtJ[6 * a + b] * gi[b];
		var += q;
	}
	out->centre_sigma_mm = sqrt(s2 * var);
}

/* solvePnP's board frame has z into the board (away from a camera that sees
 * the corners in reading order); the sample frame has +z towards the camera.
 * Turning by 180 degrees about x maps one to the other; then the board top
 * at z = +thickness is shifted down to the sample surface. */
static void board_to_sample(double R[9], double t[3], double thickness)
{
	double C[3];
	for (int i = 0; i < 3; i++)
		C[i] = -(R[i] * t[0] + R[3 + i] * t[1] + R[6 + i] * t[2]);
	if (C[2] < 0)
		for (int i = 0; i < 3; i++) {
			R[3 * i + 1] = -R[3 * i + 1];
			R[3 * i + 2] = -R[3 * i + 2];
		}
	/* X_cam = R (X_s - th e_z) + t */
	for (int i = 0; i < 3; i++)
		t[i] -= thickness * R[3 * i + 2];
}
#endif

int facet_calib_pose(const struct facet_calib_view *v, const struct facet_calib_board *b,
		     const struct facet_calib_intrinsics *K, double thickness_mm,
		     struct facet_calib_pose_result *out, struct facet_err *err)
{
	memset(out, 0, sizeof(*out));
#ifdef FACET_HAVE_OPENCV
	int npts = b->cols * b->rows, rc;
	if (v->width != K->width || v->height != K->height)
		return facet_err_set(err, -EINVAL, "%s: %dx%d pixels, but the camera is %dx%d ([camera] width/height)",
				     v->name, v->width, v->height, K->width, K->height);
	double *img = malloc((size_t)npts * 2 * sizeof(*img));
	double *obj = board_points(b);
	if (!img || !obj) {
		rc = facet_err_set(err, -ENOMEM, "out of memory");
		goto out;
	}
	if ((rc = facet_calib_find_board(v, b, img, err)))
		goto out;
	struct facet_cv_intrinsics ci = { K->fx, K->fy, K->cx, K->cy, { 0 } };
	memcpy(ci.dist, K->dist, sizeof(ci.dist));
	double rvec[3], R[9];
	const struct facet_cv_ops *cv = facet_cv("pose calibration (OpenCV)", err);
	if (!cv) {
		rc = -ELIBACC;
		goto out;
	}
	if ((rc = cv->solve_pnp(npts, obj, img, &ci, rvec, out->tvec, &out->rms_px))) {
		rc = facet_err_set(err, rc, "%s: solvePnP failed", v->name);
		goto out;
	}
	pose_uncertainty(K, rvec, out->tvec, obj, npts, out->rms_px, out);
	facet_calib_rodrigues(rvec, R);
	board_to_sample(R, out->tvec, thickness_mm);
	facet_calib_rodrigues_inv(R, out->rvec);
	for (int i = 0; i < 3; i++)
		out->centre[i] = -(R[i] * out->tvec[0] + R[3 + i] * out->tvec[1] + R[6 + i] * out->tvec[2]);
	/* optical axis in world = third row of R; looking down = (0, 0, -1) */
	out->tilt_deg = acos(fmax(-1.0, fmin(1.0, -R[8]))) * 180.0 / 3.14159265358979323846;
out:
	free(img);
	free(obj);
	return rc;
#else
	(void)v;
	(void)b;
	(void)K;
	(void)thickness_mm;
	return facet_err_set(err, -ENOTSUP, "pose calibration needs OpenCV (not in this build)");
#endif
}
