/* The aravis driver over real GigE Vision on 127.0.0.1, against Aravis's
 * own fake camera running in this process. Its fill-pattern callback
 * paints, at exposure time, the fixture image of the sim LED that is on,
 * so the whole acquisition runs over the real protocol and any mix-up of
 * LED and frame shows in the recorded pixels. Skips (77) where aravis is
 * not built or the fake camera cannot listen (port 3956 taken). */
#include <stdio.h>

#if !defined(FACET_HAVE_ARAVIS)
int main(void)
{
	printf("SKIP: aravis-0.8 not built into this facet\n");
	return 77;
}
#else
#include <arv.h>
#include <errno.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>

#include <cmocka.h>

#include "config/config.h"
#include "core/rig.h"
#include "drivers/camera.h"
#include "drivers/light.h"
#include "tests/helpers/acq_fixture.h"

#define W 640
#define H 480

struct env {
	char *tmp;
	char src[4200], conf[4200], out[4200];
	struct acq_fixture fx;
	ArvGvFakeCamera *gv;
	ArvFakeCamera *fake;
	int kill_after;              /* progress count at which to stop the camera */
	int late_every, late_ms;     /* every late_every-th frame leaves late_ms late */
	/* What the fake produced: frames and the times of the first and last. */
	volatile int fills;
	volatile double first_fill, last_fill;
	int cached_light, cached_e;
	uint16_t *cache;             /* W*H wire values for cached_light/e */
	double killed_at;
};

static double now_s(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

/* Runs in the fake camera's thread at "exposure": paints what the sensor
 * would see under the LED that is on now. 12-bit values in Mono16, MSB-
 * aligned as a 12-bit camera sends them. */
static void fill(ArvBuffer *buffer, void *user, guint32 exposure_us, guint32 gain, ArvPixelFormat pf)
{
	struct env *e = user;
	/* received_size is still 0 here: the fake sends the payload it
	 * allocated from Width x Height x bytes per pixel. */
	uint8_t *d = (uint8_t *)arv_buffer_get_data(buffer, NULL);
	int light = facet_sim_lights_current();
	int ei = exposure_us >= 4000 ? 1 : 0;
	double t = now_s();

	(void)gain;
	if (pf != ARV_PIXEL_FORMAT_MONO_16 || arv_buffer_get_image_width(buffer) != W ||
	    arv_buffer_get_image_height(buffer) != H)
		return;
	if (light != e->cached_light || ei != e->cached_e) {
		for (int y = 0; y < H; y++)
			for (int x = 0; x < W; x++) {
				uint16_t v = (uint16_t)(acq_fixture_pixel(&e->fx, light, ei, 0, x, y) << 4);
				uint8_t *p = (uint8_t *)&e->cache[y * W + x];
				p[0] = (uint8_t)(v & 0xff);    /* little-endian on the wire */
				p[1] = (uint8_t)(v >> 8);
			}
		e->cached_light = light;
		e->cached_e = ei;
	}
	memcpy(d, e->cache, (size_t)W * H * 2);
	if (e->fills++ == 0)
		e->first_fill = t;
	e->last_fill = t;
	/* Exposed now, under this LED; delivered late_ms later (the fake
	 * camera's thread, and so every later trigger, waits too). */
	if (e->late_every && e->fills % e->late_every == 0) {
		struct timespec ts = { 0, (long)e->late_ms * 1000000L };
		nanosleep(&ts, NULL);
	}
}

static int setup(void **state)
{
	struct env *e = calloc(1, sizeof(*e));

	assert_non_null(e);
	acq_fixture_default(&e->fx);
	e->fx.width = W;
	e->fx.height = H;
	e->fx.n_lights = 16;
	e->gv = arv_gv_fake_camera_new("127.0.0.1", "FACET01");
	if (!e->gv || !arv_gv_fake_camera_is_running(e->gv)) {
		if (e->gv)
			g_object_unref(e->gv);
		free(e);
		*state = NULL;
		return 0;
	}
	e->cache = malloc((size_t)W * H * 2);
	assert_non_null(e->cache);
	e->cached_light = -99;
	e->fake = arv_gv_fake_camera_get_fake_camera(e->gv);
	arv_fake_camera_set_fill_pattern(e->fake, fill, e);
	/* Software triggers are served on the next 1 ms tick. */
	arv_fake_camera_set_trigger_frequency(e->fake, 1000.0);
	e->tmp = acq_fixture_tmpdir();
	assert_non_null(e->tmp);
	snprintf(e->src, sizeof(e->src), "%s/src", e->tmp);
	snprintf(e->conf, sizeof(e->conf), "%s/facet.conf", e->tmp);
	snprintf(e->out, sizeof(e->out), "%s/rec", e->tmp);
	*state = e;
	return 0;
}

static int teardown(void **state)
{
	struct env *e = *state;

	if (!e)
		return 0;
	if (e->gv)
		g_object_unref(e->gv);
	acq_fixture_rmtree(e->tmp);
	free(e->tmp);
	free(e->cache);
	free(e);
	return 0;
}

static struct env *need_camera(void **state)
{
	if (!*state) {
		print_message("fake GigE camera did not start on 127.0.0.1\n");
		skip();
	}
	return *state;
}

static struct facet_config *load(struct env *e, const char *device, int timeout_ms)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	struct facet_err err;

	if (acq_fixture_write_conf(e->conf, &e->fx, "aravis", device, 5, NULL, &err) < 0)
		fail_msg("%s", err.msg);
	if (facet_config_load(e->conf, &cfg, &errs) < 0)
		fail_msg("config: %s", errs.n ? errs.lines[0] : "?");
	facet_config_errors_free(&errs);
	cfg->camera.timeout_ms = timeout_ms;
	return cfg;
}

static void test_16_led_measurement_triggered(void **state)
{
	struct env *e = need_camera(state);
	struct facet_config *cfg = load(e, "127.0.0.1", 1000);
	struct facet_rig *rig = NULL;
	struct facet_acq_counters c;
	struct facet_err err = { "" };
	char why[512] = "";
	double t0;
	int r;

	if (acq_fixture_write_set(e->src, &e->fx, &err) < 0)
		fail_msg("fixture: %s", err.msg);
	if (facet_rig_open(cfg, &rig, &err) < 0)
		fail_msg("open: %s", err.msg);
	print_message("%s\n", facet_rig_describe(rig));
	t0 = now_s();
	r = facet_rig_record(rig, e->out, NULL, &c, &err);
	if (r < 0)
		fail_msg("record: %s", err.msg);
	print_message("17 states x 2 exposures in %.2f s: kept %llu captured %llu stale %llu dropped %llu "
		      "timeouts %llu; aravis completed %llu failures %llu underruns %llu missing packets %llu\n",
		      now_s() - t0, (unsigned long long)c.kept, (unsigned long long)c.captured,
		      (unsigned long long)c.stale_rejected, (unsigned long long)c.dropped,
		      (unsigned long long)c.timeouts, (unsigned long long)c.drv_completed,
		      (unsigned long long)c.drv_failures, (unsigned long long)c.drv_underruns,
		      (unsigned long long)c.drv_missing_packets);
	assert_int_equal(facet_sim_lights_current(), -1);
	facet_rig_close(rig);
	facet_config_free(cfg);
	/* Every frame is the fixture image of its own LED and exposure. */
	r = acq_fixture_compare(e->src, e->out, why, sizeof(why));
	if (r != 0)
		fail_msg("recorded set differs: %s", why);
	assert_int_equal(c.kept, 17 * 2);
	assert_true(c.drv_completed >= c.captured);
}

static void test_free_running_rate(void **state)
{
	struct env *e = need_camera(state);
	struct facet_config *cfg = load(e, "127.0.0.1?trigger=off&buffers=8", 1000);
	struct facet_camera *cam = NULL;
	struct facet_camera_caps caps;
	struct facet_camera_settings s = { .width = W, .height = H, .format = FACET_PIXFMT_MONO16,
					   .bit_depth = 12, .exposure_us = 1000 };
	struct facet_err err = { "" };
	uint64_t first_seq = 0, last_seq = 0, incomplete = 0, done = 0, fail = 0, under = 0, miss = 0;
	int64_t t_first = 0, t_last = 0;
	const double period_us = 10000;    /* fake camera at 100 fps */
	double t_end, rate, fake_rate;
	int fills0 = 0, fills1 = 0;
	double fill_t0 = 0, fill_t1 = 0;
	uint64_t lost;
	int n = 0;

	arv_fake_camera_write_register(e->fake, ARV_FAKE_CAMERA_REGISTER_ACQUISITION_FRAME_PERIOD_US,
				       (guint32)period_us);
	if (facet_camera_open(cfg, &cam, &err) < 0)
		fail_msg("open: %s", err.msg);
	assert_int_equal(facet_camera_query(cam, &caps), 0);
	assert_int_equal(caps.timestamps, FACET_TS_ARRIVAL);
	assert_int_equal(caps.pipeline_depth, 12);   /* 8 buffers + 2 in the camera + 2 */
	if (facet_camera_configure(cam, &s, &err) < 0 || facet_camera_start(cam, &err) < 0)
		fail_msg("start: %s", err.msg);
	t_end = now_s() + 3.0;
	while (now_s() < t_end) {
		struct facet_frame f;
		if (facet_camera_get_frame(cam, 1000, &f, &err) < 0)
			fail_msg("get_frame: %s", err.msg);
		if (f.status == FACET_FRAME_TIMEOUT)
			fail_msg("timeout while free-running");
		if (f.status != FACET_FRAME_OK) {
			incomplete++;
			continue;
		}
		if (n++ == 0) {
			first_seq = f.sequence;
			t_first = f.ts_end_ns;
			fills0 = e->fills;
			fill_t0 = e->last_fill;
		}
		fills1 = e->fills;
		fill_t1 = e->last_fill;
		last_seq = f.sequence;
		t_last = f.ts_end_ns;
		/* Mono16 of a 12-bit camera comes back LSB-aligned. */
		assert_int_equal(f.pixels[123], acq_fixture_pixel(&e->fx, -1, 0, 0, 123, 0));
	}
	facet_camera_stats(cam, &done, &fail, &under, &miss);
	facet_camera_close(cam);
	facet_config_free(cfg);
	rate = (double)(n - 1) / ((double)(t_last - t_first) * 1e-9);
	/* The fake's own output over the same stretch (it runs ahead of the
	 * receiver by the frames in flight, which does not change the rate). */
	fake_rate = (double)(fills1 - fills0) / (fill_t1 - fill_t0);
	lost = (last_seq - first_seq + 1) - (uint64_t)n;
	print_message("free-running 640x480 Mono16: %.2f fps received, fake camera sent %.2f fps (set to "
		      "%.0f); %d frames, %llu lost (sequence gaps), %llu incomplete; aravis completed %llu "
		      "failures %llu underruns %llu missing packets %llu\n", rate, fake_rate, 1e6 / period_us, n,
		      (unsigned long long)lost, (unsigned long long)incomplete, (unsigned long long)done,
		      (unsigned long long)fail, (unsigned long long)under, (unsigned long long)miss);
	assert_true(rate >= 0.95 * fake_rate);
	assert_int_equal(lost, 0);
	assert_int_equal(incomplete, 0);
	assert_int_equal(fail, 0);
	assert_int_equal(miss, 0);
}

/* Free-running (no trigger): freshness only by counting pipeline_depth
 * frames after each change; still every frame must match its LED. */
static void test_16_led_measurement_free_running(void **state)
{
	struct env *e = need_camera(state);
	struct facet_config *cfg;
	struct facet_rig *rig = NULL;
	struct facet_acq_counters c;
	struct facet_err err = { "" };
	char why[512] = "";

	e->fx.n_exposures = 1;
	cfg = load(e, "127.0.0.1?trigger=off", 1000);
	arv_fake_camera_write_register(e->fake, ARV_FAKE_CAMERA_REGISTER_ACQUISITION_FRAME_PERIOD_US, 10000);
	if (acq_fixture_write_set(e->src, &e->fx, &err) < 0)
		fail_msg("fixture: %s", err.msg);
	if (facet_rig_open(cfg, &rig, &err) < 0)
		fail_msg("open: %s", err.msg);
	if (facet_rig_record(rig, e->out, NULL, &c, &err) < 0)
		fail_msg("record: %s", err.msg);
	print_message("free-running, 17 states: kept %llu captured %llu stale %llu dropped %llu\n",
		      (unsigned long long)c.kept, (unsigned long long)c.captured,
		      (unsigned long long)c.stale_rejected, (unsigned long long)c.dropped);
	facet_rig_close(rig);
	facet_config_free(cfg);
	if (acq_fixture_compare(e->src, e->out, why, sizeof(why)) != 0)
		fail_msg("recorded set differs: %s", why);
	assert_int_equal(c.kept, 17);
	/* buffers (4) + camera_frames (2) + 2 discarded after each of the 17
	 * changes. */
	assert_int_equal(c.stale_rejected, 17 * 8);
}

/* Triggered frames that arrive after their wait timed out. Every frame
 * 150 ms late against a 60 ms timeout: taking frames in arrival order
 * (the old rule) kept each step's frame from the previous trigger, i.e.
 * the previous LED or exposure; matched by frame id, each is its own.
 * Every 3rd frame 250 ms late: the frame of the trigger repeated after 3
 * waits arrives in the next step and is rejected by its trigger time. The
 * recording must equal the source bit for bit either way. */
static void late_run(struct env *e, int every, int late_ms, struct facet_acq_counters *c)
{
	struct facet_config *cfg = load(e, "127.0.0.1", 60);
	struct facet_rig *rig = NULL;
	struct facet_err err = { "" };
	char why[512] = "";

	cfg->acquisition.max_retries = 20;
	e->late_every = every;
	e->late_ms = late_ms;
	e->fills = 0;
	acq_fixture_rmtree(e->out);
	if (facet_rig_open(cfg, &rig, &err) < 0)
		fail_msg("open: %s", err.msg);
	if (facet_rig_record(rig, e->out, NULL, c, &err) < 0)
		fail_msg("record: %s", err.msg);
	e->late_every = 0;
	print_message("every %d. frame %d ms late, 17 states x 2 exposures: kept %llu captured %llu "
		      "stale %llu timeouts %llu\n", every, late_ms, (unsigned long long)c->kept,
		      (unsigned long long)c->captured, (unsigned long long)c->stale_rejected,
		      (unsigned long long)c->timeouts);
	facet_rig_close(rig);
	facet_config_free(cfg);
	if (acq_fixture_compare(e->src, e->out, why, sizeof(why)) != 0)
		fail_msg("recorded set differs: %s", why);
	assert_int_equal(c->kept, 17 * 2);
	assert_true(c->timeouts > 0);         /* frames were late indeed */
}

static void test_late_triggered_frames(void **state)
{
	struct env *e = need_camera(state);
	struct facet_acq_counters c;
	struct facet_err err = { "" };

	if (acq_fixture_write_set(e->src, &e->fx, &err) < 0)
		fail_msg("fixture: %s", err.msg);
	late_run(e, 1, 150, &c);
	late_run(e, 3, 250, &c);
	assert_true(c.stale_rejected > 0);    /* a late one came after a switch */
}

/* The rig checks [camera] against the camera's capabilities at open. */
static void test_caps_checked_at_open(void **state)
{
	struct env *e = need_camera(state);
	struct facet_config *cfg = load(e, "127.0.0.1", 1000);
	struct facet_rig *rig = NULL;
	struct facet_err err = { "" };

	cfg->camera.width = 4096;           /* the fake's sensor is 2048 wide */
	assert_int_equal(facet_rig_open(cfg, &rig, &err), -EINVAL);
	print_message("%s\n", err.msg);
	assert_non_null(strstr(err.msg, "4096x480 outside what aravis"));
	cfg->camera.width = W;
	cfg->camera.pixel_format = FACET_PIXFMT_BAYER_RGGB16;
	assert_int_equal(facet_rig_open(cfg, &rig, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "pixel_format bayer_rggb16 not supported"));
	cfg->camera.pixel_format = FACET_PIXFMT_MONO16;
	cfg->camera.exposures_us[1] = 1e8;  /* 100 s */
	assert_int_equal(facet_rig_open(cfg, &rig, &err), -ERANGE);
	print_message("%s\n", err.msg);
	assert_non_null(strstr(err.msg, "exposures_us: 1e+08 us outside the camera's range"));
	assert_null(rig);
	assert_int_equal(facet_sim_lights_current(), -1);
	facet_config_free(cfg);
}

static int kill_camera(size_t done, size_t total, void *user)
{
	struct env *e = user;

	(void)total;
	if ((int)done == e->kill_after && e->gv) {
		g_object_unref(e->gv);     /* the camera is gone: no more packets */
		e->gv = NULL;
		e->killed_at = now_s();
	}
	return 0;
}

/* Kills the camera after 7 kept frames; the measurement must fail by
 * itself within the time bound, LEDs off, nothing left on disk. */
static void killed(struct env *e, const char *device, int n_exposures, double bound_s)
{
	struct facet_config *cfg;
	struct facet_acq_hooks hooks = { .progress = kill_camera, .user = e };
	struct facet_rig *rig = NULL;
	struct facet_acq_counters c;
	struct facet_err err = { "" };
	struct stat st;
	double dt;
	int r;

	e->fx.n_exposures = n_exposures;
	cfg = load(e, device, 300);
	e->kill_after = 7;
	if (facet_rig_open(cfg, &rig, &err) < 0)
		fail_msg("open: %s", err.msg);
	r = facet_rig_record(rig, e->out, &hooks, &c, &err);
	dt = now_s() - e->killed_at;
	print_message("%s: killed after 7 frames -> %s (%.2f s after the kill)\n", device, err.msg, dt);
	assert_true(r == -ETIMEDOUT || r == -ENODEV);
	assert_int_equal(c.kept, 7);
	assert_int_equal(facet_sim_lights_current(), -1);
	assert_int_equal(stat(e->out, &st), -1);
	assert_int_equal(acq_fixture_count_entries(e->tmp, ".rec.tmp-"), 0);
	assert_true(dt < bound_s);
	/* The camera comes back before the rig is closed: closing talks to a
	 * dead address otherwise, and Aravis waits out 5 x 500 ms for each of
	 * its goodbyes (about 10 s of test time, nothing to learn). */
	e->gv = arv_gv_fake_camera_new("127.0.0.1", "FACET01");
	facet_rig_close(rig);
	facet_config_free(cfg);
}

/* Triggered: the next trigger or exposure change (GVCP writes) gets no
 * answer; Aravis 0.8 gives up after 5 x 500 ms. */
static void test_camera_killed_triggered(void **state)
{
	killed(need_camera(state), "127.0.0.1", 2, 2.5 + 1.0);
}

/* Free-running, one exposure: no control traffic between frames, so the
 * frame timeout decides: (max_retries + 1) x 300 ms. */
static void test_camera_killed_free_running(void **state)
{
	killed(need_camera(state), "127.0.0.1?trigger=off", 1, 4 * 0.31 + 0.5);
}

/* Byte layouts from the standards: PFNC Mono12p packs LSB first
 * (p0 = b0 | (b1 & 0xf) << 8, p1 = b1 >> 4 | b2 << 4); GigE Vision
 * Mono12Packed puts the high 8 bits in b0/b2 and both low nibbles in b1
 * (p0 = b0 << 4 | (b1 & 0xf), p1 = b2 << 4 | b1 >> 4). */
static void test_unpack12(void **state)
{
	const uint8_t src[] = { 0x21, 0x43, 0x65, 0xff, 0x0f, 0x00, 0xab, 0x0c };   /* 5 px = 8 bytes */
	uint16_t p[5] = { 0 }, g[5] = { 0 };

	(void)state;
	facet_aravis_unpack12(src, p, 5, true);
	assert_int_equal(p[0], 0x321);
	assert_int_equal(p[1], 0x654);
	assert_int_equal(p[2], 0xfff);
	assert_int_equal(p[3], 0x000);
	assert_int_equal(p[4], 0xcab);   /* odd tail: one pixel from 2 bytes */
	facet_aravis_unpack12(src, g, 5, false);
	assert_int_equal(g[0], 0x213);
	assert_int_equal(g[1], 0x654);
	assert_int_equal(g[2], 0xfff);
	assert_int_equal(g[3], 0x000);
	assert_int_equal(g[4], 0xabc);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_unpack12),
		cmocka_unit_test_setup_teardown(test_16_led_measurement_triggered, setup, teardown),
		cmocka_unit_test_setup_teardown(test_free_running_rate, setup, teardown),
		cmocka_unit_test_setup_teardown(test_16_led_measurement_free_running, setup, teardown),
		cmocka_unit_test_setup_teardown(test_caps_checked_at_open, setup, teardown),
		cmocka_unit_test_setup_teardown(test_late_triggered_frames, setup, teardown),
		cmocka_unit_test_setup_teardown(test_camera_killed_triggered, setup, teardown),
		cmocka_unit_test_setup_teardown(test_camera_killed_free_running, setup, teardown),
	};
	ArvGvFakeCamera *probe = arv_gv_fake_camera_new("127.0.0.1", "FACETPROBE");
	int running = probe && arv_gv_fake_camera_is_running(probe);
	int r;

	if (probe)
		g_object_unref(probe);
	if (!running) {
		printf("SKIP: Aravis fake GigE camera cannot listen on 127.0.0.1:3956 (port in use?)\n");
		return 77;
	}
	r = cmocka_run_group_tests(tests, NULL, NULL);
	arv_shutdown();
	return r;
}
#endif
