/* Unit tests of model/geometry (SPEC §3) against poses and projections
 * worked out by hand. */
#include <errno.h>
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include <cmocka.h>

#include "core/fit_setup.h"
#include "model/geometry.h"
#include "model/reflectance.h"

static void assert_near(double got, double want, double tol, const char *what)
{
	if (!(fabs(got - want) <= tol)) {
		print_error("%s: got %.17g want %.17g (diff %.3g > %.3g)\n", what, got, want,
			    fabs(got - want), tol);
		fail();
	}
}

static uint64_t rng_state = 0x2545F4914F6CDD1Dull;
static double urand(void)
{
	rng_state ^= rng_state << 13;
	rng_state ^= rng_state >> 7;
	rng_state ^= rng_state << 17;
	return (double)(rng_state >> 11) / 9007199254740992.0;
}

static void base_cfg(struct facet_camera_cfg *cc)
{
	memset(cc, 0, sizeof(*cc));
	cc->width = 640;
	cc->height = 480;
	cc->fx = 1200;
	cc->fy = 1180;
	cc->cx = 319.5;
	cc->cy = 239.5;
	cc->f_number = 4;
	cc->projection = FACET_PROJ_PERSPECTIVE;
	cc->pose = FACET_POSE_LOOKAT;
}

static void lookat(struct facet_camera_cfg *cc, double px, double py, double pz, double ax,
		   double ay, double az, double ux, double uy, double uz)
{
	cc->pose = FACET_POSE_LOOKAT;
	cc->position[0] = px, cc->position[1] = py, cc->position[2] = pz;
	cc->look_at[0] = ax, cc->look_at[1] = ay, cc->look_at[2] = az;
	cc->up[0] = ux, cc->up[1] = uy, cc->up[2] = uz;
}

static void compare_rays(const struct facet_camera_model *a, const struct facet_camera_model *b)
{
	for (double u = -0.5; u < 640; u += 79.3)
		for (double v = -0.5; v < 480; v += 61.7) {
			double oa[3], da[3], ob[3], db[3];
			facet_camera_ray(a, u, v, oa, da);
			facet_camera_ray(b, u, v, ob, db);
			for (int i = 0; i < 3; i++) {
				assert_near(oa[i], ob[i], 1e-12 * 300, "ray origin");
				assert_near(da[i], db[i], 1e-12, "ray direction");
			}
		}
}

/* Straight down from 300 mm with up = +y: camera x = world +x, camera
 * y = world -y, z = world -z: a rotation by pi about x, so OpenCV would
 * report rvec = (pi, 0, 0), tvec = (0, 0, 300). */
static void test_pose_forms_straight_down(void **state)
{
	struct facet_camera_cfg a, b;
	struct facet_camera_model ca, cb;
	(void)state;
	base_cfg(&a);
	lookat(&a, 0, 0, 300, 0, 0, 0, 0, 1, 0);
	base_cfg(&b);
	b.pose = FACET_POSE_RVEC;
	b.rvec[0] = FACET_PI;
	b.tvec[2] = 300;
	assert_int_equal(facet_camera_from_config(&a, &ca), 0);
	assert_int_equal(facet_camera_from_config(&b, &cb), 0);
	static const double want[9] = { 1, 0, 0, 0, -1, 0, 0, 0, -1 };
	for (int i = 0; i < 9; i++) {
		assert_near(ca.R[i], want[i], 1e-15, "R lookat");
		assert_near(cb.R[i], want[i], 1e-15, "R rvec");
	}
	assert_near(ca.t[2], 300, 1e-12, "t");
	assert_near(cb.centre[2], 300, 1e-12, "centre");
	compare_rays(&ca, &cb);
	double rv[3];
	facet_matrix_to_rodrigues(ca.R, rv);
	assert_near(fabs(rv[0]), FACET_PI, 1e-12, "rvec x");
	assert_near(rv[1], 0, 1e-12, "rvec y");
	assert_near(rv[2], 0, 1e-12, "rvec z");
}

/* An oblique pose: the rvec/tvec form computed by hand from the look-at
 * axes (R rows = camera axes in world, t = -R C) gives the same rays. */
static void test_pose_forms_oblique(void **state)
{
	struct facet_camera_cfg a, b;
	struct facet_camera_model ca, cb;
	(void)state;
	for (int it = 0; it < 50; it++) {
		base_cfg(&a);
		a.distortion[0] = -0.2, a.distortion[1] = 0.05, a.distortion[2] = 1e-3;
		a.distortion[3] = -5e-4, a.distortion[4] = 0.01;
		double C[3] = { 400 * (urand() - 0.5), 400 * (urand() - 0.5), 100 + 300 * urand() };
		double T[3] = { 20 * (urand() - 0.5), 20 * (urand() - 0.5), 0 };
		lookat(&a, C[0], C[1], C[2], T[0], T[1], T[2], urand() - 0.5, 1, 0.3);
		assert_int_equal(facet_camera_from_config(&a, &ca), 0);
		/* independent: axes by hand */
		double z[3], up[3] = { a.up[0], a.up[1], a.up[2] }, y[3], x[3];
		double zl = 0, yl = 0;
		for (int i = 0; i < 3; i++)
			z[i] = T[i] - C[i], zl += z[i] * z[i];
		zl = sqrt(zl);
		for (int i = 0; i < 3; i++)
			z[i] /= zl;
		double uz = up[0] * z[0] + up[1] * z[1] + up[2] * z[2];
		for (int i = 0; i < 3; i++)
			y[i] = -(up[i] - uz * z[i]), yl += y[i] * y[i];
		yl = sqrt(yl);
		for (int i = 0; i < 3; i++)
			y[i] /= yl;
		x[0] = y[1] * z[2] - y[2] * z[1];
		x[1] = y[2] * z[0] - y[0] * z[2];
		x[2] = y[0] * z[1] - y[1] * z[0];
		double R[9] = { x[0], x[1], x[2], y[0], y[1], y[2], z[0], z[1], z[2] };
		b = a;
		b.pose = FACET_POSE_RVEC;
		facet_matrix_to_rodrigues(R, b.rvec);
		for (int i = 0; i < 3; i++)
			b.tvec[i] = -(R[3 * i] * C[0] + R[3 * i + 1] * C[1] + R[3 * i + 2] * C[2]);
		assert_int_equal(facet_camera_from_config(&b, &cb), 0);
		for (int i = 0; i < 9; i++)
			assert_near(cb.R[i], R[i], 1e-13, "R via rvec");
		compare_rays(&ca, &cb);
		/* the look-at point is on the optical axis: it projects to (cx, cy)
		 * without distortion ... */
		struct facet_camera_cfg nd = a;
		struct facet_camera_model cn;
		memset(nd.distortion, 0, sizeof(nd.distortion));
		assert_int_equal(facet_camera_from_config(&nd, &cn), 0);
		double u, v;
		assert_int_equal(facet_camera_project(&cn, T, &u, &v), 0);
		assert_near(u, nd.cx, 1e-9, "look_at u");
		assert_near(v, nd.cy, 1e-9, "look_at v");
		/* ... and a point moved along up appears higher in the image */
		double Tu[3] = { T[0] + up[0], T[1] + up[1], T[2] + up[2] };
		assert_int_equal(facet_camera_project(&cn, Tu, &u, &v), 0);
		assert_true(v < nd.cy - 0.1);
	}
}

static void test_rodrigues(void **state)
{
	(void)state;
	/* closed form: rotation about z */
	double rz[3] = { 0, 0, 0.7 }, R[9];
	facet_rodrigues_to_matrix(rz, R);
	assert_near(R[0], cos(0.7), 1e-15, "Rz00");
	assert_near(R[1], -sin(0.7), 1e-15, "Rz01");
	assert_near(R[3], sin(0.7), 1e-15, "Rz10");
	assert_near(R[8], 1, 1e-15, "Rz22");
	/* round trips, including near 0 and near pi */
	static const double angles[] = { 0, 1e-9, 1e-4, 0.3, 1.5, 2.9, FACET_PI - 1e-5,
					  FACET_PI - 1e-8, FACET_PI };
	for (size_t a = 0; a < sizeof(angles) / sizeof(angles[0]); a++)
		for (int it = 0; it < 20; it++) {
			double k[3] = { urand() - 0.5, urand() - 0.5, urand() - 0.5 };
			double kl = sqrt(k[0] * k[0] + k[1] * k[1] + k[2] * k[2]);
			double rv[3], back[3], R2[9];
			for (int i = 0; i < 3; i++)
				rv[i] = k[i] / kl * angles[a];
			facet_rodrigues_to_matrix(rv, R);
			/* orthonormal, det +1 */
			for (int i = 0; i < 3; i++)
				for (int j = 0; j < 3; j++) {
					double d = R[3 * i] * R[3 * j] + R[3 * i + 1] * R[3 * j + 1] +
						   R[3 * i + 2] * R[3 * j + 2];
					assert_near(d, i == j, 1e-14, "R R^T");
				}
			facet_matrix_to_rodrigues(R, back);
			facet_rodrigues_to_matrix(back, R2);
			for (int i = 0; i < 9; i++)
				assert_near(R2[i], R[i], 1e-9, "R round trip");
			if (angles[a] < 3.0)
				for (int i = 0; i < 3; i++)
					assert_near(back[i], rv[i], 1e-9, "rvec round trip");
		}
}

static void test_project_round_trip_distortion(void **state)
{
	struct facet_camera_cfg cc;
	struct facet_camera_model cam;
	double worst = 0;
	(void)state;
	base_cfg(&cc);
	lookat(&cc, 30, -80, 250, 0, 0, 0, 0, 1, 0);
	cc.distortion[0] = -0.35, cc.distortion[1] = 0.12, cc.distortion[2] = 2e-3;
	cc.distortion[3] = -1.5e-3, cc.distortion[4] = 0.03;
	assert_int_equal(facet_camera_from_config(&cc, &cam), 0);
	assert_true(cam.has_dist);
	for (double u = 0; u <= 639; u += 17.9)
		for (double v = 0; v <= 479; v += 13.1) {
			double o[3], d[3], X[3], pu, pv;
			facet_camera_ray(&cam, u, v, o, d);
			for (int i = 0; i < 3; i++)
				X[i] = o[i] + 123.4 * d[i];
			assert_int_equal(facet_camera_project(&cam, X, &pu, &pv), 0);
			worst = fmax(worst, fmax(fabs(pu - u), fabs(pv - v)));
		}
	assert_true(worst < 1e-10);
	/* distortion is really applied: the corner ray differs from the pinhole one */
	struct facet_camera_cfg nd = cc;
	struct facet_camera_model cn;
	memset(nd.distortion, 0, sizeof(nd.distortion));
	assert_int_equal(facet_camera_from_config(&nd, &cn), 0);
	double o1[3], d1[3], o2[3], d2[3];
	facet_camera_ray(&cam, 0, 0, o1, d1);
	facet_camera_ray(&cn, 0, 0, o2, d2);
	assert_true(fabs(d1[0] - d2[0]) + fabs(d1[1] - d2[1]) > 1e-3);
}

static void test_principal_point_straight_down(void **state)
{
	struct facet_camera_cfg cc;
	struct facet_camera_model cam;
	struct facet_pixel_geom g;
	(void)state;
	base_cfg(&cc);
	lookat(&cc, 12, -7, 300, 12, -7, 0, 0, 1, 0);
	assert_int_equal(facet_camera_from_config(&cc, &cam), 0);
	assert_int_equal(facet_camera_pixel(&cam, cc.cx, cc.cy, &g), 0);
	assert_near(g.P[0], 12, 1e-12, "P.x");
	assert_near(g.P[1], -7, 1e-12, "P.y");
	assert_near(g.P[2], 0, 0, "P.z");
	assert_near(g.v[2], 1, 1e-15, "v");
	assert_near(g.cos_gamma, 1, 1e-15, "cos gamma");
	assert_near(g.cam, FACET_PI / 4 / 16, 1e-15, "cam");
	/* off axis: image x = world x, image y = world -y, scaled by H / f */
	double u = 500, v = 100, x = (u - cc.cx) / cc.fx, y = (v - cc.cy) / cc.fy;
	assert_int_equal(facet_camera_pixel(&cam, u, v, &g), 0);
	assert_near(g.P[0], 12 + 300 * x, 1e-10, "P.x off axis");
	assert_near(g.P[1], -7 - 300 * y, 1e-10, "P.y off axis");
	double cg = 1 / sqrt(1 + x * x + y * y);
	assert_near(g.cos_gamma, cg, 1e-15, "cos gamma off axis");
	assert_near(g.cam, FACET_PI / 4 / 16 * pow(cg, 4), 1e-15, "cam off axis");
	double dv[3] = { 12 - g.P[0], -7 - g.P[1], 300 };
	double dl = sqrt(dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2]);
	for (int i = 0; i < 3; i++)
		assert_near(g.v[i], dv[i] / dl, 1e-14, "v towards camera");
}

static void test_degenerate_and_misses(void **state)
{
	struct facet_camera_cfg cc;
	struct facet_camera_model cam;
	struct facet_pixel_geom g;
	(void)state;
	base_cfg(&cc);
	lookat(&cc, 0, 0, 300, 0, 0, 300, 0, 1, 0);
	assert_int_equal(facet_camera_from_config(&cc, &cam), -EINVAL);
	lookat(&cc, 0, 0, 300, 0, 0, 0, 0, 0, 5);
	assert_int_equal(facet_camera_from_config(&cc, &cam), -EINVAL);
	lookat(&cc, 0, 0, 300, 0, 0, 0, 0, 1, 0);
	cc.f_number = 0;
	assert_int_equal(facet_camera_from_config(&cc, &cam), -EINVAL);
	/* a camera looking up never sees the plane */
	base_cfg(&cc);
	lookat(&cc, 0, 0, 300, 0, 0, 600, 0, 1, 0);
	assert_int_equal(facet_camera_from_config(&cc, &cam), 0);
	assert_int_equal(facet_camera_pixel(&cam, 320, 240, &g), -EDOM);
	/* a point behind the camera does not project */
	double X[3] = { 0, 0, 0 }, u, v;
	assert_int_equal(facet_camera_project(&cam, X, &u, &v), -EDOM);
}

static void test_point_light(void **state)
{
	struct facet_light_cfg lc;
	struct facet_light_model lm;
	double P[3] = { 30, 40, 0 }, l[3], E;
	(void)state;
	memset(&lc, 0, sizeof(lc));
	lc.position[2] = 100;
	lc.intensity = 2;
	facet_light_from_config(&lc, &lm);
	double O[3] = { 0, 0, 0 };
	facet_light_at(&lm, O, l, &E);
	assert_near(E, 2.0 / 1e4, 1e-18, "E below");
	assert_near(l[2], 1, 1e-15, "l below");
	facet_light_at(&lm, P, l, &E);
	double r2 = 30 * 30 + 40 * 40 + 100 * 100, r = sqrt(r2);
	assert_near(E, 2.0 / r2, 1e-18, "E inverse square");
	assert_near(l[0], -30 / r, 1e-15, "l.x");
	assert_near(l[1], -40 / r, 1e-15, "l.y");
	assert_near(l[2], 100 / r, 1e-15, "l.z");
	/* twice as far: a quarter */
	lc.position[2] = 200;
	facet_light_from_config(&lc, &lm);
	double E2;
	facet_light_at(&lm, O, l, &E2);
	assert_near(E2, 2.0 / 4e4, 1e-18, "E twice as far");
}

static void test_emission_exponent(void **state)
{
	struct facet_light_cfg lc;
	struct facet_light_model lm;
	double l[3], E;
	(void)state;
	memset(&lc, 0, sizeof(lc));
	lc.position[0] = 50, lc.position[2] = 100;
	lc.intensity = 3;
	lc.emission_exponent = 4;
	facet_light_from_config(&lc, &lm);   /* aimed at the origin by default */
	double O[3] = { 0, 0, 0 };
	facet_light_at(&lm, O, l, &E);
	assert_near(E, 3.0 / (50 * 50 + 100 * 100), 1e-18, "on axis");
	/* at P = (50, 0, 0): phi between (-50, 0, -100) and (0, 0, -100) */
	double P[3] = { 50, 0, 0 };
	facet_light_at(&lm, P, l, &E);
	double ax[3] = { -50, 0, -100 }, al = sqrt(50 * 50 + 100 * 100);
	double cphi = (ax[2] * -100) / al / 100;
	assert_near(E, 3.0 * pow(cphi, 4) / 1e4, 1e-18, "off axis");
	/* explicit aim */
	lc.has_aim = true;
	lc.aim[0] = 50, lc.aim[1] = 0, lc.aim[2] = 0;
	facet_light_from_config(&lc, &lm);
	facet_light_at(&lm, P, l, &E);
	assert_near(E, 3.0 / 1e4, 1e-18, "aimed");
	/* behind the LED: nothing */
	double B[3] = { 50, 0, 200 };
	facet_light_at(&lm, B, l, &E);
	assert_near(E, 0, 0, "behind");
}

static void test_distant_light(void **state)
{
	struct facet_light_cfg lc;
	struct facet_light_model lm;
	double l[3], E, P[3] = { 123, -45, 0 };
	(void)state;
	memset(&lc, 0, sizeof(lc));
	lc.distant = true;
	lc.direction[0] = 3, lc.direction[2] = 4;
	lc.intensity = 0.7;
	facet_light_from_config(&lc, &lm);
	facet_light_at(&lm, P, l, &E);
	assert_near(E, 0.7, 0, "E = J");
	assert_near(l[0], 0.6, 1e-15, "l.x");
	assert_near(l[1], 0, 0, "l.y");
	assert_near(l[2], 0.8, 1e-15, "l.z");
}

static void test_orthographic(void **state)
{
	struct facet_camera_cfg cc;
	struct facet_camera_model cam;
	struct facet_pixel_geom g, g0;
	(void)state;
	base_cfg(&cc);
	cc.projection = FACET_PROJ_ORTHOGRAPHIC;
	cc.pixel_mm = 0.05;
	/* tilted 30 deg from vertical in the x-z plane */
	double th = 30 * FACET_DEG;
	lookat(&cc, 200 * sin(th), 0, 200 * cos(th), 0, 0, 0, 0, 1, 0);
	assert_int_equal(facet_camera_from_config(&cc, &cam), 0);
	assert_int_equal(facet_camera_pixel(&cam, cc.cx, cc.cy, &g0), 0);
	for (int i = 0; i < 3; i++)
		assert_near(g0.P[i], 0, 1e-12, "centre pixel on look_at");
	for (double u = 0; u < 640; u += 100)
		for (double v = 0; v < 480; v += 100) {
			assert_int_equal(facet_camera_pixel(&cam, u, v, &g), 0);
			assert_near(g.v[0], sin(th), 1e-15, "v const x");
			assert_near(g.v[1], 0, 1e-15, "v const y");
			assert_near(g.v[2], cos(th), 1e-15, "v const z");
			assert_near(g.cos_gamma, 1, 0, "gamma 0");
			assert_near(g.cam, FACET_PI / 4 / 16, 1e-15, "cam");
			/* image rows: world -y at pixel_mm; columns: camera x,
			 * foreshortened by cos(th) on the plane */
			assert_near(g.P[1], -(v - cc.cy) * 0.05, 1e-12, "P.y");
			assert_near(g.P[0], (u - cc.cx) * 0.05 / cos(th), 1e-12, "P.x");
			double pu, pv;
			assert_int_equal(facet_camera_project(&cam, g.P, &pu, &pv), 0);
			assert_near(pu, u, 1e-9, "ortho project u");
			assert_near(pv, v, 1e-9, "ortho project v");
		}
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_pose_forms_straight_down),
		cmocka_unit_test(test_pose_forms_oblique),
		cmocka_unit_test(test_rodrigues),
		cmocka_unit_test(test_project_round_trip_distortion),
		cmocka_unit_test(test_principal_point_straight_down),
		cmocka_unit_test(test_degenerate_and_misses),
		cmocka_unit_test(test_point_light),
		cmocka_unit_test(test_emission_exponent),
		cmocka_unit_test(test_distant_light),
		cmocka_unit_test(test_orthographic),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
