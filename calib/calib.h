/* Bench calibration: camera intrinsics and pose from chessboard
 * images, LED directions/positions from a mirror sphere, relative LED
 * intensities from a diffuse target. The logic is plain C; the OpenCV parts
 * (corner detection, calibrateCamera, solvePnP) go through calib/cv_shim.h
 * and return -ENOTSUP in a build without OpenCV. No logging: every function
 * returns a negative errno and one line in struct facet_err.
 * Conventions: docs/calibration.md. */
#ifndef FACET_CALIB_CALIB_H
#define FACET_CALIB_CALIB_H

#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>

#include "common/err.h"
#include "config/config.h"

/* ---- camera model used by the calibration (SPEC §3, OpenCV pinhole) ---- */

struct facet_calib_intrinsics {
	int width, height;
	double fx, fy, cx, cy;
	double dist[5];               /* k1 k2 p1 p2 k3 */
};

struct facet_calib_cam {
	struct facet_calib_intrinsics K;
	double R[9];                  /* world -> camera, row-major */
	double t[3];                  /* X_cam = R X_world + t */
	double centre[3];             /* camera centre in world = -R^T t */
	double f_number;
};

void facet_calib_rodrigues(const double rvec[3], double R[9]);
void facet_calib_rodrigues_inv(const double R[9], double rvec[3]);
void facet_calib_cam_init(struct facet_calib_cam *c, const struct facet_calib_intrinsics *K,
			  const double rvec[3], const double tvec[3]);
/* From a parsed [camera] group (rvec/tvec or position/look_at/up). Returns
 * 0 or -EINVAL (orthographic camera, degenerate look-at). */
int facet_calib_cam_from_config(const struct facet_camera_cfg *cc, struct facet_calib_cam *c,
				struct facet_err *err);
/* World point -> distorted pixel; -EDOM behind the camera. */
int facet_calib_project(const struct facet_calib_cam *c, const double X[3], double *u, double *v);
/* Unit ray direction in world through pixel (u, v), distortion removed;
 * it starts at c->centre. */
void facet_calib_ray(const struct facet_calib_cam *c, double u, double v, double dir[3]);

/* ---- chessboard: camera intrinsics and pose ---- */

struct facet_calib_board {
	int cols, rows;               /* inner corners */
	double square_mm;
};

/* "COLSxROWS" (inner corners, each 2..64). */
int facet_calib_parse_board(const char *s, struct facet_calib_board *b, struct facet_err *err);

/* One image, already 8-bit gray (see facet_calib_gray8). */
struct facet_calib_view {
	const char *name;             /* used in messages */
	int width, height;
	const uint8_t *gray;
};

/* Float samples -> 8 bits, stretched between the 0.5 and 99.5 percentiles
 * (chessboard detection wants contrast, not DN). NaN -> 0. */
void facet_calib_gray8(const float *img, int w, int h, uint8_t *out);

/* Corner detection with the first corner chosen deterministically: of the
 * two ends of the corner list, the one nearer the image's top-left
 * (docs/calibration.md). corners: 2*cols*rows. -ENOENT: board not found. */
int facet_calib_find_board(const struct facet_calib_view *v, const struct facet_calib_board *b,
			   double *corners, struct facet_err *err);

struct facet_calib_camera_result {
	struct facet_calib_intrinsics K;
	double rms_px;                /* overall reprojection RMS */
	int n_views, n_used;
	bool fit_k3;                  /* in: fit k3 too (default: k3 = 0) */
	bool *found;                  /* [n_views] */
	double *view_rms_px;          /* [n_views], NaN where not found */
};

/* Needs at least 3 views with the board found; all views must have the
 * same size. Views without a board are marked, not fatal. k3 is held at 0
 * unless res->fit_k3 is set on entry: with views that do not reach the
 * image corners it is poorly determined and extrapolates wildly. */
int facet_calib_camera(const struct facet_calib_view *views, int n, const struct facet_calib_board *b,
		       struct facet_calib_camera_result *res, struct facet_err *err);
void facet_calib_camera_result_free(struct facet_calib_camera_result *res);

struct facet_calib_pose_result {
	double rvec[3], tvec[3];      /* SPEC §3, world = sample frame */
	double rms_px;
	double centre[3];             /* camera centre in world, mm */
	double tilt_deg;              /* optical axis vs -z (0 = looking straight down) */
	/* 1-sigma uncertainties from the reprojection residual (Gauss-Newton
	 * covariance of the 6 pose parameters): largest rotation axis, deg,
	 * and the camera centre, mm. Face-on views of a small board have a
	 * large rotation/centre uncertainty: the figure says when. */
	double rot_sigma_deg, centre_sigma_mm;
};

/* Board lying on the sample, top face at z = +thickness_mm. World origin at
 * the first inner corner, x along the first row of corners, z towards the
 * camera (the sample normal), y = z x x. */
int facet_calib_pose(const struct facet_calib_view *v, const struct facet_calib_board *b,
		     const struct facet_calib_intrinsics *K, double thickness_mm,
		     struct facet_calib_pose_result *out, struct facet_err *err);

/* ---- mirror sphere: LED directions and positions ---- */

struct facet_calib_sphere {
	double centre[3], radius;     /* mm; resting on z = 0: centre z = radius */
};

/* The sphere whose centre projects to pixel (u, v), resting on z = 0. */
int facet_calib_sphere_at_pixel(const struct facet_calib_cam *c, double u, double v, double radius,
				struct facet_calib_sphere *s, struct facet_err *err);
/* Finds the sphere as the largest bright disc in img (mean of the LED
 * signals) and refines its centre on the silhouette. -ENOENT: not found. */
int facet_calib_sphere_detect(const struct facet_calib_cam *c, const float *img, double radius,
			      struct facet_calib_sphere *s, double *u, double *v, double *r_px,
			      struct facet_err *err);
/* mask[w*h] = 1 where the pixel's ray hits the sphere. */
void facet_calib_sphere_mask(const struct facet_calib_cam *c, const struct facet_calib_sphere *s,
			     uint8_t *mask);

/* Sub-pixel highlight in one LED's signal (dark-subtracted DN/s, NaN =
 * saturated/unusable) inside mask: intensity-weighted centroid of the
 * connected pixels above 5 % of the peak. -ERANGE: saturated (NaN in the
 * peak region); -ENOENT: no highlight above the noise. */
int facet_calib_highlight(const float *sig, const uint8_t *mask, int w, int h,
			  double *u, double *v, double *peak, struct facet_err *err);

/* Reflects pixel (u, v)'s viewing ray on the sphere: P = hit point,
 * d = unit direction from P towards the light. -EDOM: misses the sphere. */
int facet_calib_reflect(const struct facet_calib_cam *c, const struct facet_calib_sphere *s,
			double u, double v, double P[3], double d[3]);

/* Least-squares closest point X to n >= 2 lines (P_i, unit d_i); miss[i]
 * (may be NULL) = distance of X from line i. -EDOM: lines (near) parallel. */
int facet_calib_closest_point(int n, const double (*P)[3], const double (*d)[3], double X[3],
			      double *miss);

/* ---- diffuse target: relative intensities ---- */

struct facet_calib_intensity {
	double J;                     /* median of S / (cam E(J=1) cos theta_i) */
	double p05, p95;              /* of the same averaged over 8x8-pixel tiles
				       * (pixel noise removed), across the target */
	long n_pix;
};

/* S: one light's signal (DN/s, NaN unusable); mask: target pixels (NULL =
 * all); light geometry from lc (intensity ignored). */
int facet_calib_intensity_light(const struct facet_calib_cam *c, const struct facet_light_cfg *lc,
				const float *S, const uint8_t *mask, struct facet_calib_intensity *out,
				struct facet_err *err);

/* ---- facet.conf editing ---- */

struct facet_conf_kv {
	const char *key, *value;      /* value NULL: comment the key out */
};

/* Updates keys of [group] in place in the file at path: the value on an
 * existing key line is replaced (indentation and trailing comment kept),
 * a missing key is inserted after the group header, a missing group is
 * appended. Every other line is kept byte for byte. Written atomically
 * (temp file + rename). */
int facet_conf_update(const char *path, const char *group, const struct facet_conf_kv *kv, int n,
		      struct facet_err *err);



/* ---- synthetic targets (self-tests, docs/calibration.md) ---- */

/* Renders what camera c sees of a chessboard with cols x rows inner corners
 * (so cols+1 x rows+1 squares, corner square black), a white margin of one
 * square around it and mid grey beyond, into out[w*h] (values 0..1), with
 * ss*ss samples per pixel (n-rooks pattern) for anti-aliasing. The board lies in the plane
 * through O spanned by the unit vectors ex (along a row of corners) and ey
 * (down the columns): inner corner (c, r) is at O + s (c ex + r ey). */
void facet_calib_render_board(const struct facet_calib_cam *c, const struct facet_calib_board *b,
			      const double O[3], const double ex[3], const double ey[3], int ss,
			      float *out);

#endif
