/* Camera pose from one synthetic view of a chessboard lying on the sample
 * (top face at z = +thickness): solvePnP + the sample-frame convention of
 * docs/calibration.md must give rvec/tvec within 0.1 deg and 0.2 mm. */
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
#include <unistd.h>

#include "calib/calib.h"

/* Chessboard detection, calibrateCamera and solvePnP need OpenCV. */
#ifdef FACET_HAVE_OPENCV
#define NEED_OPENCV() do { } while (0)
#else
#define NEED_OPENCV() do { printf("skip: built without OpenCV (no opencv2/calib3d.hpp)\n"); skip(); } while (0)
#endif

#define W 640
#define H 480

static const struct facet_calib_intrinsics K = {
	.width = W, .height = H, .fx = 900, .fy = 900, .cx = 318.2, .cy = 241.7,
	.dist = { -0.08, 0.02, 0, 0, 0 },
};
static const struct facet_calib_board board = { .cols = 10, .rows = 7, .square_mm = 15 };

/* The camera looks down at the sample (world +z up, image right = +x,
 * image down = -y), so the board's first corner (0,0) is the top-left one
 * and rows run towards -y: board corner (c, r) at (c s, -r s, thickness). */
static void truth_camera(const double pos[3], const double at[3], double roll_deg,
			 struct facet_calib_cam *c)
{
	struct facet_camera_cfg cc;
	memset(&cc, 0, sizeof(cc));
	cc.width = W;
	cc.height = H;
	cc.fx = K.fx;
	cc.fy = K.fy;
	cc.cx = K.cx;
	cc.cy = K.cy;
	memcpy(cc.distortion, K.dist, sizeof(K.dist));
	cc.f_number = 4;
	cc.pose = FACET_POSE_LOOKAT;
	memcpy(cc.position, pos, sizeof(cc.position));
	memcpy(cc.look_at, at, sizeof(cc.look_at));
	cc.up[0] = sin(roll_deg * M_PI / 180);
	cc.up[1] = cos(roll_deg * M_PI / 180);
	memset(c, 0, sizeof(*c));
	assert_int_equal(facet_calib_cam_from_config(&cc, c, NULL), 0);
}

static void render(const struct facet_calib_cam *c, double thickness, uint8_t *gray)
{
	static float img[W * H];
	double O[3] = { 0, 0, thickness }, ex[3] = { 1, 0, 0 }, ey[3] = { 0, -1, 0 };
	facet_calib_render_board(c, &board, O, ex, ey, 4, img);
	for (int i = 0; i < W * H; i++)
		gray[i] = (uint8_t)lround(255 * img[i]);
}

static double rot_angle_deg(const double A[9], const double B[9])
{
	/* angle of A B^T */
	double tr = 0;
	for (int i = 0; i < 3; i++)
		for (int k = 0; k < 3; k++)
			tr += A[3 * i + k] * B[3 * i + k];
	return acos(fmax(-1, fmin(1, (tr - 1) / 2))) * 180 / M_PI;
}

static void check_pose(const double pos[3], const double at[3], double roll, double thickness)
{
	static uint8_t gray[W * H];
	struct facet_calib_cam c;
	truth_camera(pos, at, roll, &c);
	render(&c, thickness, gray);
	struct facet_calib_view v = { "pose.png", W, H, gray };
	struct facet_calib_pose_result r;
	struct facet_err err = { "" };
	int rc = facet_calib_pose(&v, &board, &K, thickness, &r, &err);
	if (rc)
		fail_msg("pose failed: %s", err.msg);
	double R[9], dt = 0, dc = 0;
	facet_calib_rodrigues(r.rvec, R);
	for (int i = 0; i < 3; i++) {
		dt = fmax(dt, fabs(r.tvec[i] - c.t[i]));
		dc = fmax(dc, fabs(r.centre[i] - c.centre[i]));
	}
	double da = rot_angle_deg(R, c.R);
	printf("thickness %.1f: rotation error %.4f deg (sigma %.4f), tvec error %.4f mm, centre error %.4f mm (sigma %.4f), rms %.3f px, tilt %.1f deg\n",
	       thickness, da, r.rot_sigma_deg, dt, dc, r.centre_sigma_mm, r.rms_px, r.tilt_deg);
	/* the reported uncertainty must be of the size of the actual error */
	assert_true(r.rot_sigma_deg > 0 && r.rot_sigma_deg < 0.1);
	assert_true(da < 5 * r.rot_sigma_deg + 0.005);
	assert_true(da < 0.1);
	assert_true(dt < 0.2);
	assert_true(r.rms_px < 0.2);
	/* Ignoring the thickness moves the world by exactly that along z. */
	if (thickness > 0) {
		struct facet_calib_pose_result r0;
		assert_int_equal(facet_calib_pose(&v, &board, &K, 0, &r0, &err), 0);
		assert_true(fabs((r.centre[2] - r0.centre[2]) - thickness) < 1e-6);
	}
}

static void test_straight_down(void **state)
{
	(void)state;
	NEED_OPENCV();
	double pos[3] = { 70, -48, 330 }, at[3] = { 68, -45, 0 };
	check_pose(pos, at, 12, 0);
}

static void test_tilted_thick_board(void **state)
{
	(void)state;
	NEED_OPENCV();
	double pos[3] = { -40, -140, 330 }, at[3] = { 68, -45, 0 };
	check_pose(pos, at, 8, 3.0);
	double pos2[3] = { 200, 10, 320 }, at2[3] = { 70, -45, 0 };
	check_pose(pos2, at2, -10, 5.0);
}

static void test_bad_input(void **state)
{
	(void)state;
	NEED_OPENCV();
	static uint8_t gray[W * H];
	struct facet_calib_view v = { "blank.png", W, H, gray };
	struct facet_calib_pose_result r;
	struct facet_err err = { "" };
	memset(gray, 200, sizeof(gray));
	assert_int_equal(facet_calib_pose(&v, &board, &K, 0, &r, &err), -ENOENT);
	assert_string_equal(err.msg, "blank.png: no 10x7 chessboard found");
	v.width = 320;
	v.height = 240;
	assert_int_equal(facet_calib_pose(&v, &board, &K, 0, &r, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "blank.png: 320x240 pixels, but the camera is 640x480"));
}

static char *slurp(const char *path)
{
	FILE *f = fopen(path, "r");
	static char buf[4096];
	size_t n;
	assert_non_null(f);
	n = fread(buf, 1, sizeof(buf) - 1, f);
	buf[n] = '\0';
	fclose(f);
	return buf;
}

/* --write-config: values replaced on their lines, comments and unrelated
 * lines kept byte for byte, missing keys inserted after the header,
 * conflicting pose keys commented out, missing groups appended. */
static void test_write_config(void **state)
{
	(void)state;
	char dir[] = "/tmp/facet-calib-XXXXXX", path[64];
	assert_non_null(mkdtemp(dir));
	snprintf(path, sizeof(path), "%s/facet.conf", dir);
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs("# bench 3, calibrated by hand\n"
	      "[camera]\n"
	      "driver = replay   # recorded data\n"
	      "  fx = 1200  # a guess\n"
	      "position = 0, 0, 300\n"
	      "look_at = 0, 0, 0\n"
	      "\n"
	      "[ light  L1 ]\n"
	      "position = 120, 0, 150\n", f);
	fclose(f);
	struct facet_conf_kv cam[] = {
		{ "fx", "1234.5" }, { "rvec", "0.1, 0.2, 0.3" }, { "position", NULL }, { "look_at", NULL },
	};
	struct facet_conf_kv l1[] = { { "direction", "0, 0, 1" }, { "position", NULL } };
	struct facet_conf_kv l2[] = { { "intensity", "0.9" } };
	struct facet_err err = { "" };
	assert_int_equal(facet_conf_update(path, "camera", cam, 4, &err), 0);
	assert_int_equal(facet_conf_update(path, "light L1", l1, 2, &err), 0);
	assert_int_equal(facet_conf_update(path, "light L2", l2, 1, &err), 0);
	assert_string_equal(slurp(path),
		"# bench 3, calibrated by hand\n"
		"[camera]\n"
		"rvec = 0.1, 0.2, 0.3\n"
		"driver = replay   # recorded data\n"
		"  fx = 1234.5  # a guess\n"
		"# position = 0, 0, 300\n"
		"# look_at = 0, 0, 0\n"
		"\n"
		"[ light  L1 ]\n"
		"direction = 0, 0, 1\n"
		"# position = 120, 0, 150\n"
		"\n"
		"[light L2]\n"
		"intensity = 0.9\n");
	/* A missing file is a clear error naming it. */
	char missing[80];
	snprintf(missing, sizeof(missing), "%s/nope.conf", dir);
	assert_int_equal(facet_conf_update(missing, "camera", cam, 1, &err), -ENOENT);
	assert_non_null(strstr(err.msg, "nope.conf"));
	unlink(path);
	assert_int_equal(rmdir(dir), 0);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_straight_down),
		cmocka_unit_test(test_tilted_thick_board),
		cmocka_unit_test(test_bad_input),
		cmocka_unit_test(test_write_config),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
