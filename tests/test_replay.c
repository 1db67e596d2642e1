/* Replay camera and sim lights as seen by a driver user: the frame served
 * is the one for the LED on at exposure time, and each emulated camera
 * fault (latency, drops, incomplete frames, stall, jitter) behaves as
 * specified. */
#include <errno.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <time.h>

#include <cmocka.h>

#include "config/config.h"
#include "drivers/camera.h"
#include "drivers/light.h"
#include "tests/helpers/acq_fixture.h"

struct env {
	char *tmp;
	char src[4200], conf[4200];
	struct acq_fixture fx;
	struct facet_config *cfg;
	struct facet_camera *cam;
	struct facet_lights *lights;
};

static int setup(void **state)
{
	struct env *e = calloc(1, sizeof(*e));
	struct facet_err err;

	assert_non_null(e);
	e->tmp = acq_fixture_tmpdir();
	assert_non_null(e->tmp);
	acq_fixture_default(&e->fx);
	snprintf(e->src, sizeof(e->src), "%s/src", e->tmp);
	snprintf(e->conf, sizeof(e->conf), "%s/facet.conf", e->tmp);
	if (acq_fixture_write_set(e->src, &e->fx, &err) < 0)
		fail_msg("fixture: %s", err.msg);
	*state = e;
	return 0;
}

static int teardown(void **state)
{
	struct env *e = *state;
	facet_camera_close(e->cam);
	facet_lights_close(e->lights);
	facet_config_free(e->cfg);
	acq_fixture_rmtree(e->tmp);
	free(e->tmp);
	free(e);
	return 0;
}

/* Opens lights and the replay camera (configured at exposure 0, started). */
static int open_cam(struct env *e, const char *opts, struct facet_err *err)
{
	struct facet_config_errors errs = { 0 };
	struct facet_camera_settings s;
	char dev[4400];
	int r;

	snprintf(dev, sizeof(dev), "%s%s%s", e->src, *opts ? "?" : "", opts);
	if (acq_fixture_write_conf(e->conf, &e->fx, "replay", dev, 0, NULL, err) < 0)
		fail_msg("%s", err->msg);
	if (facet_config_load(e->conf, &e->cfg, &errs) < 0)
		fail_msg("config: %s", errs.n ? errs.lines[0] : "?");
	facet_config_errors_free(&errs);
	if (facet_lights_open(e->cfg, &e->lights, err) < 0)
		fail_msg("lights: %s", err->msg);
	r = facet_camera_open(e->cfg, &e->cam, err);
	if (r < 0)
		return r;
	s = (struct facet_camera_settings){ .width = e->fx.width, .height = e->fx.height,
					    .format = FACET_PIXFMT_MONO16, .bit_depth = e->fx.bit_depth,
					    .exposure_us = e->fx.exposures_us[0] };
	r = facet_camera_configure(e->cam, &s, err);
	if (r == 0)
		r = facet_camera_start(e->cam, err);
	return r;
}

static void get(struct env *e, struct facet_frame *f)
{
	struct facet_err err = { "" };
	if (facet_camera_get_frame(e->cam, 100, f, &err) < 0)
		fail_msg("get_frame: %s", err.msg);
}

/* Which (light, exposure index) the pixels are, by the fixture's pattern. */
static void assert_content(const struct env *e, const struct facet_frame *f, int light, int ei)
{
	assert_int_equal(f->status, FACET_FRAME_OK);
	for (int y = 0; y < e->fx.height; y += 5)
		for (int x = 0; x < e->fx.width; x += 3)
			assert_int_equal(f->pixels[y * e->fx.width + x],
					 acq_fixture_pixel(&e->fx, light, ei, 0, x, y));
}

static void test_serves_frame_of_led_on(void **state)
{
	struct env *e = *state;
	struct facet_err err = { "" };
	struct facet_frame f;
	unsigned long sw = facet_sim_lights_switches();

	assert_int_equal(open_cam(e, "", &err), 0);
	get(e, &f);
	assert_int_equal(f.light, -1);
	assert_content(e, &f, -1, 0);
	for (int l = 0; l < e->fx.n_lights; l++) {
		assert_int_equal(facet_lights_set(e->lights, l, &err), 0);
		assert_int_equal(facet_lights_state(e->lights), l);
		get(e, &f);
		assert_int_equal(f.light, l);
		assert_content(e, &f, l, 0);
	}
	assert_int_equal(facet_camera_set_exposure(e->cam, 8000, 0, &err), 0);
	get(e, &f);
	assert_content(e, &f, 3, 1);
	assert_true(f.exposure_us == 8000);
	assert_int_equal(facet_sim_lights_switches() - sw, 4);
	/* An exposure that is not in the set is refused, not approximated. */
	assert_int_equal(facet_camera_set_exposure(e->cam, 500, 0, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "500 us is not in frame set"));
	assert_int_equal(facet_lights_set(e->lights, 4, &err), -EINVAL);
	assert_int_equal(facet_lights_set(e->lights, -1, &err), 0);
	assert_int_equal(facet_sim_lights_current(), -1);
}

static void test_latency(void **state)
{
	struct env *e = *state;
	struct facet_err err = { "" };
	struct facet_frame f;

	assert_int_equal(open_cam(e, "latency=2", &err), 0);
	get(e, &f);                      /* exposes 3 frames, all dark */
	assert_int_equal(facet_lights_set(e->lights, 1, &err), 0);
	get(e, &f);
	assert_int_equal(f.light, -1);   /* in flight before the switch */
	assert_content(e, &f, -1, 0);
	get(e, &f);
	assert_int_equal(f.light, -1);
	get(e, &f);
	assert_int_equal(f.light, 1);    /* the first frame exposed after it */
	assert_content(e, &f, 1, 0);
	assert_int_equal(f.sequence, 3);
}

static void test_drop_rate_and_gaps(void **state)
{
	struct env *e = *state;
	struct facet_err err = { "" };
	struct facet_frame f;
	uint64_t last = 0, gaps = 0;
	const int n = 4000;

	assert_int_equal(open_cam(e, "drop=0.05&seed=9", &err), 0);
	for (int i = 0; i < n; i++) {
		get(e, &f);
		if (i > 0)
			gaps += f.sequence - last - 1;
		last = f.sequence;
	}
	/* Binomial: mean 0.05/(1-0.05) per delivered frame = 210, sd ~14. */
	print_message("%llu sequence gaps in %d frames\n", (unsigned long long)gaps, n);
	assert_true(gaps > 150 && gaps < 270);
}

static void test_incomplete_and_jitter(void **state)
{
	struct env *e = *state;
	struct facet_err err = { "" };
	struct facet_frame f;
	int incomplete = 0, n = 0;
	double max_dev = 0, sum2 = 0;
	int64_t t0 = 0, t_last = 0;

	assert_int_equal(open_cam(e, "incomplete=0.2&jitter_us=300&period_ms=1&seed=4", &err), 0);
	for (int i = 0; i < 400; i++) {
		get(e, &f);
		incomplete += f.status == FACET_FRAME_INCOMPLETE;
		/* Start and end carry independent jitters in [-300, 300] us
		 * around a true gap of exactly the exposure (1000 us): their
		 * difference is triangular on [-600, 600] us, sd 245 us. This
		 * holds however late the scheduler ran us. */
		double d = (double)(f.ts_end_ns - f.ts_start_ns) / 1000 - 1000;
		max_dev = fmax(max_dev, fabs(d));
		sum2 += d * d;
		n++;
		if (i == 0)
			t0 = f.ts_start_ns;
		t_last = f.ts_start_ns;
	}
	double sd = sqrt(sum2 / n);
	double period_ms = (double)(t_last - t0) / 399 / 1e6;
	print_message("%d incomplete of 400; end-start-exposure: max %.0f us, sd %.0f us; period %.3f ms\n",
		      incomplete, max_dev, sd, period_ms);
	assert_true(incomplete > 50 && incomplete < 115);   /* binomial(400, 0.2): 80 +- 8 */
	assert_true(max_dev <= 600);
	assert_true(sd > 180 && sd < 310);
	/* The frame period is a floor: never faster than 1 ms per frame. */
	assert_true(period_ms >= 0.998);
}

static void test_stall(void **state)
{
	struct env *e = *state;
	struct facet_err err = { "" };
	struct facet_frame f;

	assert_int_equal(open_cam(e, "stall_after=5", &err), 0);
	for (int i = 0; i < 5; i++) {
		get(e, &f);
		assert_int_equal(f.status, FACET_FRAME_OK);
	}
	get(e, &f);
	assert_int_equal(f.status, FACET_FRAME_TIMEOUT);
}

static void test_no_timestamps_no_light(void **state)
{
	struct env *e = *state;
	struct facet_err err = { "" };
	struct facet_camera_caps caps;
	struct facet_frame f;

	assert_int_equal(open_cam(e, "timestamps=false&light=0&latency=4", &err), 0);
	assert_int_equal(facet_camera_query(e->cam, &caps), 0);
	assert_int_equal(caps.timestamps, FACET_TS_NONE);
	assert_int_equal(caps.pipeline_depth, 4);
	assert_int_equal(caps.min_width, e->fx.width);
	assert_true(caps.min_exposure_us == 1000 && caps.max_exposure_us == 8000);
	get(e, &f);
	assert_int_equal(f.light, -2);
	assert_true(f.ts_start_ns == -1);
}

static void test_errors(void **state)
{
	struct env *e = *state;
	struct facet_err err = { "" };

	assert_int_equal(open_cam(e, "drop=1.5", &err), -EINVAL);
	assert_non_null(strstr(err.msg, "drop=1.5"));
	assert_null(e->cam);
}

static void test_missing_set(void **state)
{
	struct env *e = *state;
	struct facet_err err = { "" };

	acq_fixture_rmtree(e->src);
	assert_true(open_cam(e, "", &err) < 0);
	print_message("missing set: %s\n", err.msg);
	assert_non_null(strstr(err.msg, "src"));
}

static void test_state_checks(void **state)
{
	struct env *e = *state;
	struct facet_err err = { "" };
	struct facet_frame f;

	assert_int_equal(open_cam(e, "", &err), 0);
	assert_int_equal(facet_camera_stop(e->cam), 0);
	assert_int_equal(facet_camera_get_frame(e->cam, 10, &f, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "not streaming"));
	assert_null(facet_camera_driver("nonesuch"));
	assert_non_null(facet_camera_driver("replay"));
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test_setup_teardown(test_serves_frame_of_led_on, setup, teardown),
		cmocka_unit_test_setup_teardown(test_latency, setup, teardown),
		cmocka_unit_test_setup_teardown(test_drop_rate_and_gaps, setup, teardown),
		cmocka_unit_test_setup_teardown(test_incomplete_and_jitter, setup, teardown),
		cmocka_unit_test_setup_teardown(test_stall, setup, teardown),
		cmocka_unit_test_setup_teardown(test_no_timestamps_no_light, setup, teardown),
		cmocka_unit_test_setup_teardown(test_errors, setup, teardown),
		cmocka_unit_test_setup_teardown(test_missing_set, setup, teardown),
		cmocka_unit_test_setup_teardown(test_state_checks, setup, teardown),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
