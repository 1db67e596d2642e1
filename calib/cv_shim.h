/* Thin C interface over the OpenCV calib3d/imgproc calls used by calib/:
 * a table of functions in the module facet-opencv (calib/cv_shim.cpp), which
 * facet_cv() loads on first use, so that only calibration loads OpenCV.
 * Only built when OpenCV headers exist (FACET_HAVE_OPENCV); callers guard
 * with #if FACET_HAVE_OPENCV. No C++ types or exceptions cross this header:
 * every function catches cv::Exception and returns a negative errno. */
#ifndef FACET_CALIB_CV_SHIM_H
#define FACET_CALIB_CV_SHIM_H

#include <stdint.h>

#include "common/err.h"
#include "common/module.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Pinhole intrinsics in OpenCV's convention; dist = k1 k2 p1 p2 k3. */
struct facet_cv_intrinsics {
	double fx, fy, cx, cy;
	double dist[5];
};

struct facet_cv_ops {
	/* Finds the cols x rows inner corners of a chessboard in an 8-bit gray
	 * image (row-major, stride = w) and refines them with cornerSubPix.
	 * corners receives 2*cols*rows doubles (u, v), in OpenCV's order.
	 * Returns 0, -ENOENT when the board is not found, -EINVAL on bad args. */
	int (*find_chessboard)(const uint8_t *gray, int w, int h, int cols, int rows,
			       double *corners);

	/* calibrateCamera over n_views views of the same n_pts planar object points
	 * (obj: 3*n_pts, img: n_views*n_pts*2). Fills cam, rvecs/tvecs (3*n_views
	 * each, may be NULL), per-view RMS reprojection error (n_views, may be NULL)
	 * and returns the overall RMS in *rms. fix_k3 != 0 keeps k3 = 0 (OpenCV's
	 * CALIB_FIX_K3). Returns 0 or -EINVAL. */
	int (*calibrate)(int n_views, int n_pts, const double *obj, const double *img, int w, int h,
			 int fix_k3, struct facet_cv_intrinsics *cam, double *rvecs, double *tvecs,
			 double *per_view_rms, double *rms);

	/* solvePnP (iterative, refined) for n >= 4 points; *rms gets the
	 * reprojection RMS in pixels. Returns 0 or -EINVAL. */
	int (*solve_pnp)(int n, const double *obj, const double *img,
			 const struct facet_cv_intrinsics *cam, double rvec[3], double tvec[3],
			 double *rms);
};

/* OpenCV's table (facet-opencv), loaded on the first call; NULL with err
 * set ("camera calibration: cannot load .../facet-opencv.so: ...") when the
 * module cannot be loaded. */
const struct facet_cv_ops *facet_cv(const char *what, struct facet_err *err);

/* The table itself, exported by the module. */
extern FACET_MODULE_EXPORT const struct facet_cv_ops facet_cv_opencv;

#ifdef __cplusplus
}
#endif

#endif
