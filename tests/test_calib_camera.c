/* Camera calibration against synthetic chessboard views rendered with known
 * intrinsics, distortion and poses (calib/synth.c): calibrateCamera must
 * recover fx, fy, cx, cy within 0.2 %. Also: boards that are not there,
 * images of another size. The views carry a lens blur (Gaussian PSF,
 * 0.8 px) and 1 DN of noise: cornerSubPix on perfectly sharp, box-filtered
 * edges is biased by up to 0.14 px under strong perspective (0.10 px with
 * the blur), which is what limits cx. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <cmocka.h>

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "calib/calib.h"

/* Chessboard detection, calibrateCamera and solvePnP need OpenCV. */
#ifdef FACET_HAVE_OPENCV
#define NEED_OPENCV() do { } while (0)
#else
#define NEED_OPENCV() do { printf("skip: built without OpenCV (no opencv2/calib3d.hpp)\n"); skip(); } while (0)
#endif

#define W 640
#define H 480
#define NV 10

static const struct facet_calib_intrinsics truth = {
	.width = W, .height = H, .fx = 820, .fy = 815, .cx = 322.4, .cy = 236.8,
	.dist = { -0.12, 0.05, 0.001, -0.0008, 0 },
};
static const struct facet_calib_board board = { .cols = 9, .rows = 6, .square_mm = 10 };

/* Deterministic noise (xorshift + Box-Muller), 1 DN in 255. */
static uint64_t rng = 88172645463325252ull;
static double gauss(void)
{
	double u[2];
	for (int i = 0; i < 2; i++) {
		rng ^= rng << 13;
		rng ^= rng >> 7;
		rng ^= rng << 17;
		u[i] = ((rng >> 11) + 0.5) / 9007199254740992.0;
	}
	return sqrt(-2 * log(u[0])) * cos(2 * M_PI * u[1]);
}

/* pose: tilt, azimuth, roll (deg), distance D (mm) from the board centre,
 * and the offset (mm) of the point looked at; board frame = world. */
static void view_camera(const double *pose, struct facet_calib_cam *c)
{
	double ctr[3] = { 40, 25, 0 }, D = pose[3];
	double th = pose[0] * M_PI / 180, az = pose[1] * M_PI / 180, ro = pose[2] * M_PI / 180;
	struct facet_camera_cfg cc;
	memset(&cc, 0, sizeof(cc));
	cc.width = W;
	cc.height = H;
	cc.fx = truth.fx;
	cc.fy = truth.fy;
	cc.cx = truth.cx;
	cc.cy = truth.cy;
	memcpy(cc.distortion, truth.dist, sizeof(truth.dist));
	cc.f_number = 4;
	cc.pose = FACET_POSE_LOOKAT;
	/* board frame: z into the board, camera on the -z side */
	double dir[3] = { sin(th) * cos(az), sin(th) * sin(az), -cos(th) };
	for (int i = 0; i < 3; i++) {
		cc.position[i] = ctr[i] + D * dir[i];
		cc.look_at[i] = ctr[i] + (i < 2 ? pose[4 + i] : 0);
	}
	cc.up[0] = sin(ro);
	cc.up[1] = -cos(ro);
	cc.up[2] = 0;
	assert_int_equal(facet_calib_cam_from_config(&cc, c, NULL), 0);
}

static void assert_board_inside(const struct facet_calib_cam *c)
{
	/* outer edge of the white margin */
	const double s = board.square_mm;
	for (int k = 0; k < 4; k++) {
		double X[3] = { (k & 1) ? (board.cols + 1) * s : -2 * s, (k & 2) ? (board.rows + 1) * s : -2 * s, 0 };
		double u, v;
		assert_int_equal(facet_calib_project(c, X, &u, &v), 0);
		if (u < 2 || v < 2 || u > W - 3 || v > H - 3)
			fail_msg("board corner %d outside the image at %.1f, %.1f", k, u, v);
	}
}

/* The lens's blur: a separable Gaussian PSF of sigma 0.8 px. */
static void blur(float *img)
{
	static float tmp[W * H];
	double kw[7], ks = 0;
	for (int k = -3; k <= 3; k++)
		ks += kw[k + 3] = exp(-k * k / (2 * 0.8 * 0.8));
	for (int pass = 0; pass < 2; pass++) {
		const float *src = pass ? tmp : img;
		float *dst = pass ? img : tmp;
		for (int y = 0; y < H; y++)
			for (int x = 0; x < W; x++) {
				double a = 0;
				for (int k = -3; k <= 3; k++) {
					int xx = pass ? x : x + k, yy = pass ? y + k : y;
					xx = xx < 0 ? 0 : xx >= W ? W - 1 : xx;
					yy = yy < 0 ? 0 : yy >= H ? H - 1 : yy;
					a += kw[k + 3] * src[yy * W + xx];
				}
				dst[y * W + x] = (float)(a / ks);
			}
	}
}

static void render_view(const struct facet_calib_cam *c, uint8_t *gray)
{
	static float img[W * H];
	double O[3] = { 0, 0, 0 }, ex[3] = { 1, 0, 0 }, ey[3] = { 0, 1, 0 };
	facet_calib_render_board(c, &board, O, ex, ey, 4, img);
	blur(img);
	for (int i = 0; i < W * H; i++) {
		double g = 255 * img[i] + gauss();
		gray[i] = (uint8_t)lround(fmin(255, fmax(0, g)));
	}
}

static void test_recovers_intrinsics(void **state)
{
	(void)state;
	NEED_OPENCV();
	static const double poses[NV][6] = {
		{ 0, 0, 0, 230, 0, 0 }, { 25, 0, 5, 240, 22, 12 }, { 25, 90, -5, 240, -22, 12 },
		{ 30, 180, 0, 250, 20, -14 }, { 30, 270, 10, 240, -20, -14 }, { 35, 45, 0, 260, 0, 15 },
		{ 35, 135, -8, 250, 22, 0 }, { 20, 225, 3, 220, -18, 0 }, { 40, 315, 0, 270, 0, -15 },
		{ 15, 200, 15, 220, 10, 8 },
	};
	uint8_t *gray = malloc((size_t)NV * W * H);
	struct facet_calib_view views[NV];
	char names[NV][32];
	assert_non_null(gray);
	for (int i = 0; i < NV; i++) {
		struct facet_calib_cam c;
		memset(&c, 0, sizeof(c));
		view_camera(poses[i], &c);
		assert_board_inside(&c);
		render_view(&c, gray + (size_t)i * W * H);
		snprintf(names[i], sizeof(names[i]), "view%d.png", i);
		views[i] = (struct facet_calib_view){ names[i], W, H, gray + (size_t)i * W * H };
	}
	struct facet_calib_camera_result res = { .fit_k3 = false }; /* the default: k3 = 0 */
	struct facet_err err = { "" };
	int rc = facet_calib_camera(views, NV, &board, &res, &err);
	if (rc)
		fail_msg("calibration failed: %s", err.msg);
	printf("fx %.3f (%.3f) fy %.3f (%.3f) cx %.3f (%.3f) cy %.3f (%.3f) k1 %.4f k2 %.4f rms %.4f px, %d/%d views\n",
	       res.K.fx, truth.fx, res.K.fy, truth.fy, res.K.cx, truth.cx, res.K.cy, truth.cy,
	       res.K.dist[0], res.K.dist[1], res.rms_px, res.n_used, res.n_views);
	printf("p1 %.5f (%.5f) p2 %.5f (%.5f) k3 %.4f\n", res.K.dist[2], truth.dist[2], res.K.dist[3],
	       truth.dist[3], res.K.dist[4]);
	assert_int_equal(res.n_used, NV);
	assert_true(fabs(res.K.fx / truth.fx - 1) < 0.002);
	assert_true(fabs(res.K.fy / truth.fy - 1) < 0.002);
	assert_true(fabs(res.K.cx / truth.cx - 1) < 0.002);
	assert_true(fabs(res.K.cy / truth.cy - 1) < 0.002);
	assert_true(fabs(res.K.dist[0] - truth.dist[0]) < 0.02);
	assert_true(res.K.dist[4] == 0);
	assert_true(res.rms_px > 0 && res.rms_px < 0.3);
	for (int i = 0; i < NV; i++)
		assert_true(res.view_rms_px[i] > 0 && res.view_rms_px[i] < 0.5);
	facet_calib_camera_result_free(&res);

	/* A blank image among the views is rejected by name, the rest still calibrate. */
	memset(gray + 3 * (size_t)W * H, 128, (size_t)W * H);
	rc = facet_calib_camera(views, NV, &board, &res, &err);
	assert_int_equal(rc, 0);
	assert_false(res.found[3]);
	assert_true(isnan(res.view_rms_px[3]));
	assert_int_equal(res.n_used, NV - 1);
	facet_calib_camera_result_free(&res);

	/* The wrong board size is found nowhere: a clear error, no crash. */
	struct facet_calib_board wrong = { 7, 4, 10 };
	rc = facet_calib_camera(views, 2, &wrong, &res, &err);
	assert_int_equal(rc, -EINVAL);
	assert_non_null(strstr(err.msg, "found in 0 of 2 images"));
	assert_non_null(strstr(err.msg, "(not found in: view0.png, view1.png)"));

	/* Views of different sizes: the message names the odd image. */
	views[2].width = 320;
	rc = facet_calib_camera(views, NV, &board, &res, &err);
	assert_int_equal(rc, -EINVAL);
	assert_non_null(strstr(err.msg, "view2.png: 320x480"));
	free(gray);
}

static void test_single_view_no_board(void **state)
{
	(void)state;
	NEED_OPENCV();
	uint8_t *g = calloc((size_t)W * H, 1);
	struct facet_calib_view v = { "empty.png", W, H, g };
	double corners[2 * 54];
	struct facet_err err = { "" };
	assert_int_equal(facet_calib_find_board(&v, &board, corners, &err), -ENOENT);
	assert_string_equal(err.msg, "empty.png: no 9x6 chessboard found");
	free(g);
}

static void test_parse_board(void **state)
{
	(void)state;
	struct facet_calib_board b;
	struct facet_err err;
	assert_int_equal(facet_calib_parse_board("9x6", &b, &err), 0);
	assert_int_equal(b.cols, 9);
	assert_int_equal(b.rows, 6);
	assert_int_equal(facet_calib_parse_board("9", &b, &err), -EINVAL);
	assert_int_equal(facet_calib_parse_board("1x6", &b, &err), -EINVAL);
	assert_int_equal(facet_calib_parse_board("9xz", &b, &err), -EINVAL);
	assert_int_equal(facet_calib_parse_board("", &b, &err), -EINVAL);
}

static void test_projection_roundtrip(void **state)
{
	(void)state;
	struct facet_calib_cam c;
	memset(&c, 0, sizeof(c));
	double rv[3] = { 2.9, 0.1, -0.2 }, tv[3] = { -30, 20, 300 }, R[9], rv2[3];
	facet_calib_cam_init(&c, &truth, rv, tv);
	facet_calib_rodrigues_inv(c.R, rv2);
	facet_calib_rodrigues(rv2, R);
	for (int i = 0; i < 9; i++)
		assert_true(fabs(R[i] - c.R[i]) < 1e-12);
	for (double u = 0; u < W; u += 79.5)
		for (double v = 0; v < H; v += 59.5) {
			double d[3], X[3], pu, pv;
			facet_calib_ray(&c, u, v, d);
			for (int k = 0; k < 3; k++)
				X[k] = c.centre[k] + 250 * d[k];
			assert_int_equal(facet_calib_project(&c, X, &pu, &pv), 0);
			assert_true(fabs(pu - u) < 1e-8 && fabs(pv - v) < 1e-8);
		}
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_parse_board),
		cmocka_unit_test(test_projection_roundtrip),
		cmocka_unit_test(test_single_view_no_board),
		cmocka_unit_test(test_recovers_intrinsics),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
