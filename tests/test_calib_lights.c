/* LED directions and positions from a mirror sphere. The test renders its
 * own frames: rays from every sub-pixel sample hit a sphere resting on the
 * sample plane, and the Torrance-Sparrow model (model/reflectance.h) with
 * sigma = 0.3 deg gives the LED's highlight. 16 LEDs at known places:
 * directions within 0.3 deg (distant LEDs, one sphere), positions within
 * 2 mm (near LEDs, two sphere positions). */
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
#include "model/reflectance.h"

#define W 640
#define H 480
#define NL 16
#define SS 3
#define SIGMA_DEG 0.3
#define RADIUS 25.0

static struct facet_calib_cam cam;
static double led_pos[NL][3], led_dir[NL][3];

static void setup_bench(void)
{
	static const struct facet_calib_intrinsics K = {
		.width = W, .height = H, .fx = 1100, .fy = 1100, .cx = 321.3, .cy = 238.9,
		.dist = { -0.05, 0.01, 0, 0, 0 },
	};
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
	cc.position[0] = 8;
	cc.position[1] = -12;
	cc.position[2] = 300;
	cc.up[1] = 1;
	memset(&cam, 0, sizeof(cam));
	assert_int_equal(facet_calib_cam_from_config(&cc, &cam, NULL), 0);
	/* two rings of 8: elevation 35 and 60 deg, 180..320 mm away */
	for (int j = 0; j < NL; j++) {
		double el = (j < 8 ? 35 : 60) * M_PI / 180, az = (j * 45 + (j >= 8) * 22.5) * M_PI / 180;
		double r = 180 + 10 * j;
		led_dir[j][0] = cos(el) * cos(az);
		led_dir[j][1] = cos(el) * sin(az);
		led_dir[j][2] = sin(el);
		for (int i = 0; i < 3; i++)
			led_pos[j][i] = r * led_dir[j][i];
	}
}

/* Pixels that can see the sphere: around its projected centre, within
 * 1.3 times the apparent radius (distortion margin). */
static void sphere_box(const struct facet_calib_sphere *s, int box[4])
{
	double u, v, D = 0;
	assert_int_equal(facet_calib_project(&cam, s->centre, &u, &v), 0);
	for (int i = 0; i < 3; i++)
		D += pow(cam.centre[i] - s->centre[i], 2);
	double r = 1.3 * cam.K.fx * s->radius / sqrt(D - s->radius * s->radius) + 3;
	box[0] = (int)fmax(0, u - r);
	box[1] = (int)fmax(0, v - r);
	box[2] = (int)fmin(W - 1, u + r);
	box[3] = (int)fmin(H - 1, v + r);
}

/* A uniformly lit disc (the sphere against a dark background under room
 * light): 1 inside the silhouette, anti-aliased. */
static void render_disc(const struct facet_calib_sphere *s, float *out)
{
	int box[4];
	sphere_box(s, box);
	memset(out, 0, sizeof(float) * W * H);
	for (int y = box[1]; y <= box[3]; y++)
		for (int x = box[0]; x <= box[2]; x++) {
			int hits = 0;
			for (int b = 0; b < 4; b++)
				for (int a = 0; a < 4; a++) {
					double d[3], oc[3];
					facet_calib_ray(&cam, x - 0.5 + (a + 0.5) / 4, y - 0.5 + (b + 0.5) / 4, d);
					for (int i = 0; i < 3; i++)
						oc[i] = cam.centre[i] - s->centre[i];
					double bb = oc[0] * d[0] + oc[1] * d[1] + oc[2] * d[2];
					hits += bb * bb - (oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - s->radius * s->radius) >= 0;
				}
			out[(size_t)y * W + x] = hits / 16.0f;
		}
}

/* Renders light j's signal (DN/s) of the sphere s: near (point) or distant LED. */
static void render(const struct facet_calib_sphere *s, int j, bool distant, float *out)
{
	const struct facet_ts_params p = { .sigma = SIGMA_DEG * FACET_DEG, .kd = 0.02, .ks = 1,
					   .eta_n = 1.8, .eta_k = 3.5 };
	const double cutoff = 8 * p.sigma;
	int box[4];
	sphere_box(s, box);
	memset(out, 0, sizeof(float) * W * H);
	for (int y = box[1]; y <= box[3]; y++)
		for (int x = box[0]; x <= box[2]; x++) {
			double acc = 0;
			for (int b = 0; b < SS; b++)
				for (int a = 0; a < SS; a++) {
					double d[3], oc[3];
					facet_calib_ray(&cam, x - 0.5 + (a + 0.5) / SS, y - 0.5 + (b + 0.5) / SS, d);
					for (int i = 0; i < 3; i++)
						oc[i] = cam.centre[i] - s->centre[i];
					double bb = oc[0] * d[0] + oc[1] * d[1] + oc[2] * d[2];
					double disc = bb * bb - (oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - s->radius * s->radius);
					if (disc < 0)
						continue;
					double t = -bb - sqrt(disc), P[3], n[3], v[3], l[3], hv[3], E = 1e5;
					for (int i = 0; i < 3; i++) {
						P[i] = cam.centre[i] + t * d[i];
						n[i] = (P[i] - s->centre[i]) / s->radius;
						v[i] = -d[i];
						l[i] = distant ? led_dir[j][i] : led_pos[j][i] - P[i];
					}
					double ln = sqrt(l[0] * l[0] + l[1] * l[1] + l[2] * l[2]);
					if (!distant)
						E = 1e5 * 250.0 * 250.0 / (ln * ln);
					for (int i = 0; i < 3; i++)
						hv[i] = l[i] / ln + v[i];
					double hn = sqrt(hv[0] * hv[0] + hv[1] * hv[1] + hv[2] * hv[2]);
					double nh = (n[0] * hv[0] + n[1] * hv[1] + n[2] * hv[2]) / hn;
					double nl = (n[0] * l[0] + n[1] * l[1] + n[2] * l[2]) / ln;
					if (nl <= 0)
						continue;
					/* far from the highlight only the diffuse part is left
					 * (the lobe is below exp(-32) there) */
					if (acos(fmin(1, nh)) > cutoff) {
						acc += E * p.kd * nl;
						continue;
					}
					struct facet_ts_terms tt;
					assert_int_equal(facet_ts_eval(l, v, n, E, 1, &p, &tt), 0);
					acc += tt.I;
				}
			out[(size_t)y * W + x] = (float)(acc / (SS * SS));
		}
}

static double angle_deg(const double a[3], const double b[3])
{
	double c = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) /
		   sqrt((a[0] * a[0] + a[1] * a[1] + a[2] * a[2]) * (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]));
	return acos(fmax(-1, fmin(1, c))) * 180 / M_PI;
}

/* Highlight -> reflected ray for light j. */
static void led_ray(const struct facet_calib_sphere *s, const uint8_t *mask, const float *sig,
		    double P[3], double d[3])
{
	double u, v, pk;
	struct facet_err err = { "" };
	int rc = facet_calib_highlight(sig, mask, W, H, &u, &v, &pk, &err);
	if (rc)
		fail_msg("highlight: %s", err.msg);
	assert_int_equal(facet_calib_reflect(&cam, s, u, v, P, d), 0);
}

static void test_directions(void **state)
{
	(void)state;
	float *sig = malloc(sizeof(float) * W * H), *mean = calloc(W * H, sizeof(float));
	uint8_t *mask = malloc(W * H);
	struct facet_calib_sphere truth = { { -10, 6, RADIUS }, RADIUS }, s;
	double worst = 0, u, v, rpx;
	struct facet_err err = { "" };
	assert_non_null(sig);
	assert_non_null(mean);
	assert_non_null(mask);
	/* The given-centre path: the true centre's pixel gives the true sphere. */
	assert_int_equal(facet_calib_project(&cam, truth.centre, &u, &v), 0);
	assert_int_equal(facet_calib_sphere_at_pixel(&cam, u, v, RADIUS, &s, &err), 0);
	for (int i = 0; i < 3; i++)
		assert_true(fabs(s.centre[i] - truth.centre[i]) < 1e-6);
	facet_calib_sphere_mask(&cam, &s, mask);
	for (int j = 0; j < NL; j++) {
		double P[3], d[3];
		render(&truth, j, true, sig);
		for (int i = 0; i < W * H; i++)
			mean[i] += sig[i] / NL;
		led_ray(&s, mask, sig, P, d);
		double e = angle_deg(d, led_dir[j]);
		worst = fmax(worst, e);
		if (e >= 0.3)
			fail_msg("LED %d: direction off by %.3f deg", j, e);
	}
	printf("16 distant LEDs, given centre: worst direction error %.4f deg\n", worst);
	/* Detection from the mean image (the diffuse part makes a lit disc). */
	assert_int_equal(facet_calib_sphere_detect(&cam, mean, RADIUS, &s, &u, &v, &rpx, &err), 0);
	double dc = hypot(s.centre[0] - truth.centre[0], s.centre[1] - truth.centre[1]);
	printf("detected sphere centre off by %.3f mm (%.1f px radius)\n", dc, rpx);
	assert_true(dc < 1.0);
	/* A uniformly lit disc pins the centre down far better. */
	render_disc(&truth, mean);
	assert_int_equal(facet_calib_sphere_detect(&cam, mean, RADIUS, &s, &u, &v, &rpx, &err), 0);
	dc = hypot(s.centre[0] - truth.centre[0], s.centre[1] - truth.centre[1]);
	printf("detected sphere centre from a uniform disc off by %.4f mm\n", dc);
	assert_true(dc < 0.05);
	/* Blank images: "sphere not found". */
	memset(mean, 0, sizeof(float) * W * H);
	assert_int_equal(facet_calib_sphere_detect(&cam, mean, RADIUS, &s, &u, &v, &rpx, &err), -ENOENT);
	assert_non_null(strstr(err.msg, "sphere not found"));
	free(sig);
	free(mean);
	free(mask);
}

static void test_positions(void **state)
{
	(void)state;
	float *sig = malloc(sizeof(float) * W * H);
	uint8_t *m1 = malloc(W * H), *m2 = malloc(W * H);
	struct facet_calib_sphere s1 = { { -48, -30, RADIUS }, RADIUS }, s2 = { { 50, 28, RADIUS }, RADIUS };
	double worst = 0, worst_miss = 0;
	assert_non_null(sig);
	facet_calib_sphere_mask(&cam, &s1, m1);
	facet_calib_sphere_mask(&cam, &s2, m2);
	for (int j = 0; j < NL; j++) {
		double P[2][3], d[2][3], X[3], miss[2];
		render(&s1, j, false, sig);
		led_ray(&s1, m1, sig, P[0], d[0]);
		render(&s2, j, false, sig);
		led_ray(&s2, m2, sig, P[1], d[1]);
		assert_int_equal(facet_calib_closest_point(2, (const double (*)[3])P, (const double (*)[3])d, X, miss), 0);
		double e = sqrt(pow(X[0] - led_pos[j][0], 2) + pow(X[1] - led_pos[j][1], 2) + pow(X[2] - led_pos[j][2], 2));
		worst = fmax(worst, e);
		worst_miss = fmax(worst_miss, miss[0] + miss[1]);
		if (e >= 2.0)
			fail_msg("LED %d: position off by %.3f mm", j, e);
	}
	printf("16 near LEDs, two spheres: worst position error %.3f mm, worst ray miss %.3f mm\n", worst, worst_miss);
	free(sig);
	free(m1);
	free(m2);
}

static void test_bad_highlights(void **state)
{
	(void)state;
	float *sig = malloc(sizeof(float) * W * H);
	uint8_t *mask = malloc(W * H);
	struct facet_calib_sphere s = { { 0, 0, RADIUS }, RADIUS };
	double u, v, pk;
	struct facet_err err = { "" };
	facet_calib_sphere_mask(&cam, &s, mask);
	/* LED off: only noise-free flat background */
	for (int i = 0; i < W * H; i++)
		sig[i] = 3.0f + (float)(i % 7) * 0.01f;
	assert_int_equal(facet_calib_highlight(sig, mask, W, H, &u, &v, &pk, &err), -ENOENT);
	assert_non_null(strstr(err.msg, "no highlight"));
	/* saturated in every exposure: NaN on the sphere */
	render(&s, 3, true, sig);
	for (int i = 0; i < W * H; i++)
		if (mask[i] && sig[i] > 1e4)
			sig[i] = NAN;
	assert_int_equal(facet_calib_highlight(sig, mask, W, H, &u, &v, &pk, &err), -ERANGE);
	assert_non_null(strstr(err.msg, "saturated"));
	/* two parallel rays have no closest point */
	double P[2][3] = { { 0, 0, 0 }, { 1, 0, 0 } }, d[2][3] = { { 0, 0, 1 }, { 0, 0, 1 } }, X[3];
	assert_int_equal(facet_calib_closest_point(2, (const double (*)[3])P, (const double (*)[3])d, X, NULL), -EDOM);
	free(sig);
	free(mask);
}

int main(void)
{
	setup_bench();
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_bad_highlights),
		cmocka_unit_test(test_directions),
		cmocka_unit_test(test_positions),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
