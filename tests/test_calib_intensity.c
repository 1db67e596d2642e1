/* Relative LED intensities from a rendered Lambertian target (k_s = 0):
 * the frames come from the model (model/reflectance.h) at true intensities
 * J_j, with 1 % pixel noise; the calibration must give J_j / J_1 within
 * 0.5 %, and a spread that grows when the light positions are wrong.
 * End to end: a bench rendered by core/render (board for the pose, a
 * mirror sphere at two places for the LED positions, a white card for the
 * intensities) is calibrated, and a measurement fitted with the calibrated
 * and with the true configuration must give sigma medians within 1 %. */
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

#include <sys/stat.h>

#include "calib/calib.h"
#include "config/config.h"
#include "common/fsutil.h"
#include "core/pipeline.h"
#include "core/render.h"
#include "io/frameset.h"
#include "io/merge.h"
#include "model/reflectance.h"

#define W 320
#define H 240
#define NL 6

static struct facet_calib_cam cam;
static struct facet_light_cfg lights[NL];
static const double J[NL] = { 1.0, 0.83, 1.21, 0.95, 1.07, 0.66 };

static uint64_t rng = 0x9E3779B97F4A7C15ull;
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

static void setup_bench(void)
{
	struct facet_camera_cfg cc;
	memset(&cc, 0, sizeof(cc));
	cc.width = W;
	cc.height = H;
	cc.fx = cc.fy = 400;
	cc.cx = 160.2;
	cc.cy = 119.7;
	cc.distortion[0] = -0.1;
	cc.f_number = 5.6;
	cc.pose = FACET_POSE_LOOKAT;
	cc.position[0] = 30;
	cc.position[1] = -60;
	cc.position[2] = 280;
	cc.up[1] = 1;
	memset(&cam, 0, sizeof(cam));
	assert_int_equal(facet_calib_cam_from_config(&cc, &cam, NULL), 0);
	for (int j = 0; j < NL; j++) {
		double az = j * 60 * M_PI / 180;
		struct facet_light_cfg *l = &lights[j];
		memset(l, 0, sizeof(*l));
		snprintf(l->id, sizeof(l->id), "L%d", j + 1);
		l->position[0] = 200 * cos(az);
		l->position[1] = 200 * sin(az);
		l->position[2] = 150 + 20 * j;
		l->emission_exponent = (j % 2) ? 1.5 : 0;
		l->intensity = 1;
		if (j == 5) {
			/* one distant light */
			l->distant = true;
			l->direction[0] = 0.3;
			l->direction[1] = -0.4;
			l->direction[2] = sqrt(1 - 0.25);
		}
	}
}

/* The model's I for light j at every pixel: cam E J k_d cos(theta_i). */
static void render(int j, float *S)
{
	const struct facet_ts_params p = { .sigma = 0.1, .kd = 50, .ks = 0, .eta_n = 1.5, .eta_k = 0 };
	const struct facet_light_cfg *lc = &lights[j];
	double axis_z[3] = { cam.R[6], cam.R[7], cam.R[8] };
	for (int y = 0; y < H; y++)
		for (int x = 0; x < W; x++) {
			double d[3], P[3], l[3], v[3], n[3] = { 0, 0, 1 }, E;
			facet_calib_ray(&cam, x, y, d);
			double t = -cam.centre[2] / d[2], r2 = 0;
			for (int i = 0; i < 3; i++) {
				P[i] = cam.centre[i] + t * d[i];
				v[i] = -d[i];
			}
			if (lc->distant) {
				memcpy(l, lc->direction, sizeof(l));
				E = J[j];
			} else {
				for (int i = 0; i < 3; i++) {
					l[i] = lc->position[i] - P[i];
					r2 += l[i] * l[i];
				}
				/* aimed at the origin: cos(phi) = (P_led . (P_led - P)) / (|P_led| r) */
				double pl = sqrt(lc->position[0] * lc->position[0] + lc->position[1] * lc->position[1] +
						 lc->position[2] * lc->position[2]);
				double cphi = (lc->position[0] * l[0] + lc->position[1] * l[1] + lc->position[2] * l[2]) /
					      (pl * sqrt(r2));
				E = J[j] * pow(cphi, lc->emission_exponent) / r2 * 1e5;
			}
			double cg = d[0] * axis_z[0] + d[1] * axis_z[1] + d[2] * axis_z[2];
			double camf = M_PI / 4 / (5.6 * 5.6) * pow(cg, 4);
			struct facet_ts_terms tt;
			assert_int_equal(facet_ts_eval(l, v, n, E, camf, &p, &tt), 0);
			S[(size_t)y * W + x] = (float)(tt.I * (1 + 0.01 * gauss()));
		}
}

static void test_relative_intensities(void **state)
{
	(void)state;
	float *S = malloc(sizeof(float) * W * H);
	struct facet_calib_intensity r[NL];
	struct facet_err err = { "" };
	assert_non_null(S);
	for (int j = 0; j < NL; j++) {
		render(j, S);
		int rc = facet_calib_intensity_light(&cam, &lights[j], S, NULL, &r[j], &err);
		if (rc)
			fail_msg("%s", err.msg);
	}
	/* the distant light's E has no 1e5 / r^2 scale: compare it on its own */
	double worst = 0;
	for (int j = 1; j < NL - 1; j++) {
		double rel = r[j].J / r[0].J, e = fabs(rel / (J[j] / J[0]) - 1);
		double spread = (r[j].p95 - r[j].p05) / r[j].J;
		printf("%s: J_rel %.5f (true %.5f), spread p95-p05 %.2f %%\n", lights[j].id, rel, J[j] / J[0], 100 * spread);
		worst = fmax(worst, e);
		assert_true(e < 0.005);
		assert_true(spread < 0.01); /* 1 % pixel noise, averaged over 8x8 tiles */
	}
	double kd_distant = r[NL - 1].J / J[NL - 1], kd_near = r[0].J / J[0] / 1e5;
	assert_true(fabs(kd_distant / kd_near - 1) < 0.005);
	printf("worst relative intensity error %.3f %%\n", 100 * worst);

	/* A light 15 mm from where the configuration says: the spread shows it. */
	struct facet_light_cfg wrong = lights[2];
	struct facet_calib_intensity rw;
	wrong.position[0] += 15;
	render(2, S);
	assert_int_equal(facet_calib_intensity_light(&cam, &wrong, S, NULL, &rw, &err), 0);
	printf("misplaced light: spread %.2f %% (right place %.2f %%)\n", 100 * (rw.p95 - rw.p05) / rw.J,
	       100 * (r[2].p95 - r[2].p05) / r[2].J);
	assert_true((rw.p95 - rw.p05) / rw.J > 5 * (r[2].p95 - r[2].p05) / r[2].J);

	/* Everything saturated (NaN): a clear error naming the light. */
	for (int i = 0; i < W * H; i++)
		S[i] = NAN;
	assert_int_equal(facet_calib_intensity_light(&cam, &lights[1], S, NULL, &rw, &err), -ENOENT);
	assert_non_null(strstr(err.msg, "light L2: only 0 usable target pixels"));
	free(S);
}

/* ---- end to end: calibrate a rendered bench, then fit with it ---- */

#define EW 320
#define EH 240
#define ENL 8

static const char *e2e_conf =
	"[camera]\n"
	"driver = replay\n"
	"device = .\n"
	"width = 320\n"
	"height = 240\n"
	"bit_depth = 12\n"
	"exposures_us = 1000, 8000\n"
	"fx = 600\n"
	"fy = 600\n"
	"cx = 159.5\n"
	"cy = 119.5\n"
	"f_number = 4\n"
	"position = 38, -23, 250\n"
	"look_at = 35, -20, 0\n"
	"up = 0.2079, 0.9781, 0\n"
	"[acquisition]\n"
	"light_driver = sim\n"
	"dark_frames = true\n"
	"[fit]\n"
	"min_samples = 4\n";

/* LEDs in a ring above the sample so that their specular lobes land in
 * the field of view; intensities deliberately unequal. */
static struct facet_config *e2e_true_config(const char *dir)
{
	char text[4096];
	size_t len = (size_t)snprintf(text, sizeof(text), "%s", e2e_conf);
	for (int j = 0; j < ENL; j++) {
		double az = j * 45 * M_PI / 180, r = 70 + 8 * j;
		len += (size_t)snprintf(text + len, sizeof(text) - len,
					"[light L%d]\nposition = %.6f, %.6f, %d\nintensity = %.2f\n", j + 1,
					35 + r * cos(az), -20 + r * sin(az), 200 + 6 * j, 0.8 + 0.05 * j);
	}
	struct facet_config *cfg = NULL;
	struct facet_config_errors errs = { 0 };
	int rc = facet_config_load_string(text, "e2e.conf", dir, &cfg, &errs);
	for (size_t i = 0; i < errs.n; i++)
		printf("%s\n", errs.lines[i]);
	facet_config_errors_free(&errs);
	assert_int_equal(rc, 0);
	return cfg;
}

static struct facet_signals *e2e_render_merge(const struct facet_config *cfg, const char *dir,
					      const struct facet_render_opts *o)
{
	struct facet_err err = { "" };
	struct facet_frameset *fs = NULL;
	struct facet_signals *s = NULL;
	if (facet_render_frameset(cfg, dir, o, &err) || facet_frameset_read(dir, &fs, &err) ||
	    facet_merge_frameset(fs, cfg, &s, NULL, NULL, &err))
		fail_msg("%s", err.msg);
	facet_frameset_free(fs);
	return s;
}

/* Pose from a rendered board: world origin at the board's first corner
 * (the true world's origin), board rows along -y. */
static void e2e_pose(const struct facet_config *truth, struct facet_calib_cam *cal)
{
	static uint8_t gray[EW * EH];
	static float img[EW * EH];
	struct facet_calib_cam tc;
	struct facet_calib_board b = { 8, 5, 10 };
	struct facet_calib_pose_result r;
	struct facet_err err = { "" };
	memset(&tc, 0, sizeof(tc));
	assert_int_equal(facet_calib_cam_from_config(&truth->camera, &tc, &err), 0);
	double O[3] = { 0, 0, 0 }, ex[3] = { 1, 0, 0 }, ey[3] = { 0, -1, 0 };
	facet_calib_render_board(&tc, &b, O, ex, ey, 4, img);
	for (int i = 0; i < EW * EH; i++)
		gray[i] = (uint8_t)lround(255 * img[i]);
	struct facet_calib_view v = { "board.png", EW, EH, gray };
	*cal = tc;
	if (facet_calib_pose(&v, &b, &tc.K, 0, &r, &err))
		fail_msg("%s", err.msg);
	facet_calib_cam_init(cal, &tc.K, r.rvec, r.tvec);
	printf("e2e pose: camera centre off by %.3f mm\n",
	       sqrt(pow(cal->centre[0] - tc.centre[0], 2) + pow(cal->centre[1] - tc.centre[1], 2) +
		    pow(cal->centre[2] - tc.centre[2], 2)));
}

/* One sphere position: rays towards every LED. The sphere's centre pixel
 * is where the true camera sees it (a user clicking it exactly). */
static void e2e_sphere_rays(const struct facet_config *truth, const struct facet_calib_cam *cal,
			    const char *dir, double X, double Y, double (*P)[3], double (*d)[3])
{
	const double R = 20;
	struct facet_render_opts o;
	struct facet_calib_cam tc;
	struct facet_calib_sphere s;
	struct facet_err err = { "" };
	double u, v, C[3] = { X, Y, R };
	facet_render_opts_defaults(&o);
	o.surface = FACET_SURFACE_SPHERE;
	o.sphere_radius = R;
	memcpy(o.sphere_centre, C, sizeof(C));
	o.sigma_deg = 0.5;
	o.kd = 0;
	o.ks = 5e11;
	struct facet_signals *sig = e2e_render_merge(truth, dir, &o);
	memset(&tc, 0, sizeof(tc));
	assert_int_equal(facet_calib_cam_from_config(&truth->camera, &tc, &err), 0);
	assert_int_equal(facet_calib_project(&tc, C, &u, &v), 0);
	assert_int_equal(facet_calib_sphere_at_pixel(cal, u, v, R, &s, &err), 0);
	uint8_t *mask = malloc(sig->npix);
	assert_non_null(mask);
	facet_calib_sphere_mask(cal, &s, mask);
	for (int j = 0; j < sig->n_lights; j++) {
		double hu, hv, pk;
		if (facet_calib_highlight(sig->S + (size_t)j * facet_signals_plane(sig), mask, EW, EH, &hu, &hv, &pk, &err))
			fail_msg("light %s: %s", truth->lights[j].id, err.msg);
		assert_int_equal(facet_calib_reflect(cal, &s, hu, hv, P[j], d[j]), 0);
	}
	free(mask);
	facet_signals_free(sig);
}

static double e2e_fit_median(const char *frames, const struct facet_config *cfg, const char *out)
{
	struct facet_pipeline_summary sum;
	struct facet_err err = { "" };
	assert_int_equal(mkdir(out, 0700), 0);
	if (facet_pipeline_fit_into(frames, cfg, out, NULL, &sum, &err))
		fail_msg("fit: %s", err.msg);
	printf("fit %s: %zu of %zu pixels, sigma median %.4f deg\n", out, sum.fitted, sum.pixels, sum.sigma_deg.median);
	assert_true(sum.fitted > sum.pixels / 2);
	return sum.sigma_deg.median;
}

static void test_end_to_end(void **state)
{
	(void)state;
#ifndef FACET_HAVE_OPENCV
	printf("skip: the pose step needs OpenCV, not in this build\n");
	skip();
#endif
	char dir[] = "/tmp/facet-calib-e2e-XXXXXX", p[4][128];
	assert_non_null(mkdtemp(dir));
	struct facet_config *truth = e2e_true_config(dir), *cal = facet_config_dup(truth);
	assert_non_null(cal);
	struct facet_calib_cam cc;
	e2e_pose(truth, &cc);
	cal->camera.pose = FACET_POSE_RVEC;
	facet_calib_rodrigues_inv(cc.R, cal->camera.rvec);
	memcpy(cal->camera.tvec, cc.t, sizeof(cc.t));

	/* lights: two sphere positions */
	double P1[ENL][3], d1[ENL][3], P2[ENL][3], d2[ENL][3], worst = 0;
	for (int k = 0; k < 4; k++)
		snprintf(p[k], sizeof(p[k]), "%s/%d", dir, k);
	e2e_sphere_rays(truth, &cc, p[0], 5, -42, P1, d1);
	e2e_sphere_rays(truth, &cc, p[1], 68, 4, P2, d2);
	for (int j = 0; j < ENL; j++) {
		double P[2][3], d[2][3], X[3];
		memcpy(P[0], P1[j], sizeof(P[0]));
		memcpy(P[1], P2[j], sizeof(P[1]));
		memcpy(d[0], d1[j], sizeof(d[0]));
		memcpy(d[1], d2[j], sizeof(d[1]));
		assert_int_equal(facet_calib_closest_point(2, (const double (*)[3])P, (const double (*)[3])d, X, NULL), 0);
		double e = 0;
		for (int i = 0; i < 3; i++)
			e += pow(X[i] - truth->lights[j].position[i], 2);
		worst = fmax(worst, sqrt(e));
		memcpy(cal->lights[j].position, X, sizeof(X));
	}
	printf("e2e lights: worst position error %.3f mm\n", worst);
	assert_true(worst < 3);

	/* intensities: Lambertian card, with the calibrated geometry */
	struct facet_render_opts o;
	facet_render_opts_defaults(&o);
	o.kd = 2e11;
	o.ks = 0;
	struct facet_signals *sig = e2e_render_merge(truth, p[2], &o);
	double J0 = 0, worst_j = 0;
	struct facet_err err = { "" };
	for (int j = 0; j < ENL; j++) {
		struct facet_calib_intensity r;
		if (facet_calib_intensity_light(&cc, &cal->lights[j], sig->S + (size_t)j * facet_signals_plane(sig), NULL, &r, &err))
			fail_msg("%s", err.msg);
		if (j == 0)
			J0 = r.J;
		cal->lights[j].intensity = truth->lights[0].intensity * r.J / J0;
		worst_j = fmax(worst_j, fabs(cal->lights[j].intensity / truth->lights[j].intensity - 1));
	}
	facet_signals_free(sig);
	printf("e2e intensities: worst relative error %.3f %%\n", 100 * worst_j);
	/* J absorbs what the position error does to 1/r^2 on the card: ~2 dr / r */
	assert_true(worst_j < 0.03);

	/* the measurement, fitted with the true and the calibrated bench */
	facet_render_opts_defaults(&o);
	o.sigma_deg = 8;
	o.kd = 2e10;
	o.ks = 3e11;
	struct facet_err e2 = { "" };
	if (facet_render_frameset(truth, p[3], &o, &e2))
		fail_msg("%s", e2.msg);
	char out1[160], out2[160];
	snprintf(out1, sizeof(out1), "%s/fit-true", dir);
	snprintf(out2, sizeof(out2), "%s/fit-cal", dir);
	double m_true = e2e_fit_median(p[3], truth, out1), m_cal = e2e_fit_median(p[3], cal, out2);
	printf("e2e: sigma median %.4f deg (true bench) vs %.4f deg (calibrated): %.3f %% apart\n", m_true, m_cal,
	       100 * fabs(m_cal / m_true - 1));
	assert_true(fabs(m_true / 8 - 1) < 0.02);
	assert_true(fabs(m_cal / m_true - 1) < 0.01);
	/* Control: a typed-in bench (LEDs measured with a ruler, 10 mm off in
	 * height, camera tilt ignored) shows that the check can fail. */
	struct facet_config *guess = facet_config_dup(truth);
	assert_non_null(guess);
	for (int j = 0; j < ENL; j++)
		guess->lights[j].position[2] += 10;
	guess->camera.look_at[0] = guess->camera.position[0];
	guess->camera.look_at[1] = guess->camera.position[1];
	char out3[160];
	snprintf(out3, sizeof(out3), "%s/fit-guess", dir);
	double m_guess = e2e_fit_median(p[3], guess, out3);
	printf("e2e control: typed-in bench gives %.4f deg (%.2f %% off)\n", m_guess, 100 * fabs(m_guess / m_true - 1));
	assert_true(fabs(m_guess / m_true - 1) > 0.01);
	facet_config_free(guess);
	facet_config_free(truth);
	facet_config_free(cal);
	assert_int_equal(facet_rmtree(dir), 0);
}

int main(void)
{
	setup_bench();
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_relative_intensities),
		cmocka_unit_test(test_end_to_end),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
