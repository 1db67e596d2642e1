/* drivers/libcamera.c against a fake camera behind the shim's C boundary
 * (drivers/libcamera_shim.h).
 *
 * The fake behaves like a libcamera pipeline: a fixed pool of 4 requests
 * cycles through a FIFO; the sensor applies the controls of a request two
 * frames after that request's frame (a delay line of 2), quantises exposure
 * to a 14.6 us line time, stamps SensorTimestamp on CLOCK_BOOTTIME, and
 * packs pixels in the format it chose (R12, R10_CSI2P, SRGGB10_CSI2P ...).
 * So with 4 requests in flight, a new exposure shows up in the 4 + 2 = 6th
 * frame after set_exposure: the driver must reject exactly 6. */
#include <errno.h>
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <cmocka.h>

#include "drivers/camera.h"
#include "drivers/libcamera_shim.h"

#if defined(FACET_HAVE_LIBCAMERA) && FACET_HAVE_LIBCAMERA

#define N_REQ 4
#define LINE_US 14.6
#define MAX_BYTES (256 * 1024)

#define assert_near(a, b, tol) \
	do { \
		double a_ = (a), b_ = (b); \
		if (!(fabs(a_ - b_) <= (tol))) \
			fail_msg("%s = %.9g, expected %.9g", #a, a_, b_); \
	} while (0)

struct ctl {
	double exposure_us, gain;
};

static struct {
	const char *format;       /* name the camera chooses */
	bool has_exposure;
	bool open;
	int width, height;
	unsigned stride;
	unsigned fifo[N_REQ];
	struct ctl ctl[N_REQ];    /* controls of each request */
	int fifo_n;
	bool outstanding[N_REQ];  /* with the driver (waited, not requeued) */
	struct ctl delay[2];      /* sensor pipeline */
	bool ignore_controls;     /* a camera that never applies them */
	bool no_metadata;         /* a pipeline that reports no ExposureTime */
	uint64_t seq;
	int wait_error_at;        /* frame number whose wait fails */
	int error_code;
	int bad_frame_at;
	uint8_t data[N_REQ][MAX_BYTES];
	int n_frames;
} F;

static void fake_reset(void)
{
	memset(&F, 0, sizeof(F));
	F.format = "R12";
	F.has_exposure = true;
	F.wait_error_at = F.bad_frame_at = -1;
}

static double quantise(double us)
{
	return floor(us / LINE_US) * LINE_US;
}

static uint16_t mono_value(int x, int y, uint64_t seq, int depth)
{
	return (uint16_t)(((unsigned)x * 5u + (unsigned)y * 11u + (unsigned)seq * 37u) &
			  ((1u << depth) - 1u));
}

/* RGGB order, constant per channel */
static uint16_t bayer_value(int x, int y)
{
	bool r = !(y & 1) && !(x & 1), b = (y & 1) && (x & 1);
	return (uint16_t)(r ? 100 : b ? 900 : 500);
}

static int depth_of(const char *name)
{
	return strstr(name, "10") ? 10 : strstr(name, "12") ? 12 : strstr(name, "16") ? 16 : 8;
}

/* MIPI CSI-2 packing, written from the spec: RAW10 = 4 MSB bytes + 1 byte
 * of 2-bit LSBs (pixel 0 in bits 1:0); RAW12 = 2 MSB bytes + 1 byte of
 * 4-bit LSBs (pixel 0 in bits 3:0). */
static void pack_line(const char *name, const uint16_t *v, int w, uint8_t *out)
{
	int d = depth_of(name);
	if (strstr(name, "_CSI2P") && d == 10) {
		for (int x = 0; x < w; x += 4) {
			uint8_t *g = out + (x / 4) * 5;
			g[4] = 0;
			for (int k = 0; k < 4 && x + k < w; k++) {
				g[k] = (uint8_t)(v[x + k] >> 2);
				g[4] |= (uint8_t)((v[x + k] & 3) << (2 * k));
			}
		}
	} else if (strstr(name, "_CSI2P")) {
		for (int x = 0; x < w; x += 2) {
			uint8_t *g = out + (x / 2) * 3;
			g[0] = (uint8_t)(v[x] >> 4);
			g[1] = (uint8_t)(x + 1 < w ? v[x + 1] >> 4 : 0);
			g[2] = (uint8_t)((v[x] & 15) | (x + 1 < w ? (v[x + 1] & 15) << 4 : 0));
		}
	} else if (d == 8) {
		for (int x = 0; x < w; x++)
			out[x] = (uint8_t)v[x];
	} else {
		for (int x = 0; x < w; x++) {
			out[2 * x] = (uint8_t)(v[x] & 0xff);
			out[2 * x + 1] = (uint8_t)(v[x] >> 8);
		}
	}
}

static int64_t clock_ns(clockid_t id)
{
	struct timespec ts;
	clock_gettime(id, &ts);
	return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static int fake_open(const char *id, void **shim, char *msg, size_t n)
{
	if (strcmp(id, "/base/soc/i2c0mux/i2c@1/imx296@1a") != 0) {
		snprintf(msg, n, "no such camera (cameras: /base/soc/i2c0mux/i2c@1/imx296@1a)");
		return -ENODEV;
	}
	F.open = true;
	*shim = &F;
	return 0;
}

static int fake_limits(void *shim, struct facet_lc_limits *l)
{
	(void)shim;
	memset(l, 0, sizeof(*l));
	l->has_exposure = F.has_exposure;
	l->min_exposure_us = 29;
	l->max_exposure_us = 15534385;
	l->has_gain = true;
	l->min_gain = 1.0;
	l->max_gain = 16.0;
	l->min_width = 64, l->max_width = 1456, l->min_height = 64, l->max_height = 1088;
	l->offers_mono = true;
	l->offers_bayer = true;
	return 0;
}

static int fake_configure(void *shim, struct facet_lc_format *f, char *msg, size_t n)
{
	(void)shim, (void)msg, (void)n;
	snprintf(f->name, sizeof(f->name), "%s", F.format);
	F.width = f->width & ~31;   /* the sensor's step */
	F.height = f->height & ~1;
	f->width = F.width;
	f->height = F.height;
	F.stride = (unsigned)((F.width * 2 + 63) & ~63);   /* room for any format */
	f->stride = F.stride;
	f->frame_bytes = (size_t)F.stride * (size_t)F.height;
	assert_true(f->frame_bytes <= MAX_BYTES);
	return 0;
}

static int fake_start(void *shim, double exposure_us, double gain, char *msg, size_t n)
{
	(void)shim, (void)msg, (void)n;
	F.fifo_n = 0;
	for (unsigned i = 0; i < N_REQ; i++) {
		F.fifo[F.fifo_n++] = i;
		F.ctl[i] = (struct ctl){ exposure_us, gain };
		F.outstanding[i] = false;
	}
	F.delay[0] = F.delay[1] = (struct ctl){ exposure_us, gain };
	return 0;
}

static void fill(unsigned req, uint64_t seq)
{
	uint16_t line[2048];
	for (int y = 0; y < F.height; y++) {
		for (int x = 0; x < F.width; x++)
			line[x] = F.format[0] == 'S' ? bayer_value(x, y)
						     : mono_value(x, y, seq, depth_of(F.format));
		pack_line(F.format, line, F.width, F.data[req] + (size_t)y * F.stride);
	}
}

static int fake_wait(void *shim, int timeout_ms, struct facet_lc_frame *f, char *msg, size_t n)
{
	(void)shim;
	assert_true(timeout_ms >= 0);
	if (F.n_frames == F.wait_error_at) {
		snprintf(msg, n, "%s", F.error_code == -ENODEV ? "camera disconnected"
							       : "request failed: buffer underrun");
		return F.error_code;
	}
	if (F.fifo_n == 0)
		return -ETIMEDOUT;
	unsigned req = F.fifo[0];
	memmove(F.fifo, F.fifo + 1, (size_t)(F.fifo_n - 1) * sizeof(F.fifo[0]));
	F.fifo_n--;
	F.outstanding[req] = true;
	struct ctl applied = F.delay[0];
	if (!F.ignore_controls) {
		F.delay[0] = F.delay[1];
		F.delay[1] = F.ctl[req];
	}
	memset(f, 0, sizeof(*f));
	f->request = req;
	f->ok = F.n_frames != F.bad_frame_at;
	f->sequence = F.seq;
	f->sensor_ts_ns = clock_ns(CLOCK_BOOTTIME);
	f->exposure_us = F.no_metadata ? -1 : quantise(applied.exposure_us);
	f->gain = applied.gain;
	fill(req, F.seq);
	f->data = F.data[req];
	f->bytes = (size_t)F.stride * (size_t)F.height;
	F.seq++;
	F.n_frames++;
	return 0;
}

static int fake_requeue(void *shim, unsigned req, double exposure_us, double gain, char *msg,
			size_t n)
{
	(void)shim, (void)msg, (void)n;
	assert_true(req < N_REQ);
	assert_true(F.outstanding[req]);
	F.outstanding[req] = false;
	F.ctl[req] = (struct ctl){ exposure_us, gain };
	F.fifo[F.fifo_n++] = req;
	return 0;
}

static int fake_stop(void *shim)
{
	(void)shim;
	F.fifo_n = 0;
	return 0;
}

static void fake_close(void *shim)
{
	(void)shim;
	F.open = false;
}

static const char *fake_describe(void *shim)
{
	(void)shim;
	return "fake imx296";
}

static const struct facet_lc_shim_ops fake_shim = {
	fake_open, fake_limits, fake_configure, fake_start, fake_wait,
	fake_requeue, fake_stop, fake_close, fake_describe,
};

/* ---- helpers -------------------------------------------------------------- */

static const struct facet_camera_ops *ops = &facet_camera_libcamera_ops;
static struct facet_config cfg;

static int setup(void **state)
{
	(void)state;
	fake_reset();
	memset(&cfg, 0, sizeof(cfg));
	snprintf(cfg.camera.device, sizeof(cfg.camera.device), "/base/soc/i2c0mux/i2c@1/imx296@1a");
	facet_libcamera_shim_set(&fake_shim);
	return 0;
}

static int teardown(void **state)
{
	(void)state;
	facet_libcamera_shim_set(NULL);
	return 0;
}

static void close_checked(void *priv)
{
	ops->close(priv);
	assert_false(F.open);   /* the shim was closed too */
}

static void *open_started(enum facet_pixel_format fmt, int depth, double exposure_us)
{
	struct facet_err err = { "" };
	void *priv = NULL;
	if (ops->open(&cfg, &priv, &err) < 0)
		fail_msg("open: %s", err.msg);
	struct facet_camera_settings s = { .width = 200, .height = 61, .format = fmt,
					   .bit_depth = depth, .exposure_us = exposure_us };
	if (ops->configure(priv, &s, &err) < 0)
		fail_msg("configure: %s", err.msg);
	assert_int_equal(s.width, 192);   /* adjusted by the camera, written back */
	assert_int_equal(s.height, 60);
	if (ops->start(priv, &err) < 0)
		fail_msg("start: %s", err.msg);
	return priv;
}

static void frame_ok(void *priv, struct facet_frame *f)
{
	struct facet_err err = { "" };
	if (ops->get_frame(priv, 500, f, &err) < 0)
		fail_msg("get_frame: %s", err.msg);
	assert_int_equal(f->status, FACET_FRAME_OK);
}

/* ---- tests ---------------------------------------------------------------- */

static void test_rejects_until_metadata_matches(void **state)
{
	(void)state;
	void *priv = open_started(FACET_PIXFMT_MONO16, 12, 1000);
	struct facet_frame f;
	frame_ok(priv, &f);
	assert_int_equal(f.sequence, 0);
	assert_near(f.exposure_us, quantise(1000), 1e-9);   /* from metadata */
	assert_int_equal(facet_libcamera_rejected(priv), 0);

	struct facet_err err = { "" };
	assert_int_equal(ops->set_exposure(priv, 4000, 6.0, &err), 0);
	frame_ok(priv, &f);
	/* 4 requests in flight with the old controls + 2 frames of latency */
	assert_int_equal(facet_libcamera_rejected(priv), 6);
	assert_int_equal(f.sequence, 7);
	assert_near(f.exposure_us, quantise(4000), 1e-9);
	assert_near(f.gain_db, 6.0, 1e-9);
	frame_ok(priv, &f);                       /* settled: no more rejects */
	assert_int_equal(f.sequence, 8);
	assert_int_equal(facet_libcamera_rejected(priv), 6);

	/* back down: the same latency again */
	assert_int_equal(ops->set_exposure(priv, 250, 0, &err), 0);
	frame_ok(priv, &f);
	assert_int_equal(facet_libcamera_rejected(priv), 12);
	assert_near(f.exposure_us, quantise(250), 1e-9);
	close_checked(priv);
}

static void test_timestamps_and_pixels_pass_through(void **state)
{
	(void)state;
	void *priv = open_started(FACET_PIXFMT_MONO16, 12, 2000);
	for (int i = 0; i < 5; i++) {
		struct facet_frame f;
		int64_t before = clock_ns(CLOCK_MONOTONIC);
		frame_ok(priv, &f);
		int64_t after = clock_ns(CLOCK_MONOTONIC);
		int64_t exp_ns = llround(quantise(2000) * 1000.0);
		assert_int_equal(f.sequence, (uint64_t)i);
		/* earliest start / latest end around the sensor stamp */
		assert_true(f.ts_start_ns >= before - exp_ns - 1000000);
		assert_true(f.ts_start_ns <= after - exp_ns + 1000000);
		assert_int_equal(f.ts_end_ns - f.ts_start_ns, 2 * exp_ns);
		assert_int_equal(f.width, 192);
		assert_int_equal(f.height, 60);
		for (int y = 0; y < 60; y++)
			for (int x = 0; x < 192; x++)
				assert_int_equal(f.pixels[y * 192 + x], mono_value(x, y, (uint64_t)i, 12));
	}
	struct facet_camera_caps caps;
	assert_int_equal(ops->query(priv, &caps), 0);
	assert_int_equal(caps.timestamps, FACET_TS_START);
	assert_true(caps.exposure_metadata);
	assert_true(caps.has_exposure);
	assert_near(caps.max_gain_db, 20 * log10(16.0), 1e-9);
	close_checked(priv);
}

static void test_packed_mono(void **state)
{
	(void)state;
	const char *formats[] = { "R10_CSI2P", "R12_CSI2P", "R8", "R16" };
	for (int k = 0; k < 4; k++) {
		fake_reset();
		F.format = formats[k];
		int d = depth_of(formats[k]);
		void *priv = open_started(FACET_PIXFMT_MONO16, 12, 1000);
		struct facet_frame f;
		frame_ok(priv, &f);
		for (int y = 0; y < 60; y++)
			for (int x = 0; x < 192; x++)
				if (f.pixels[y * 192 + x] != mono_value(x, y, 0, d))
					fail_msg("%s (%d,%d): %u, expected %u", formats[k], x, y,
						 f.pixels[y * 192 + x], mono_value(x, y, 0, d));
		close_checked(priv);
	}
}

static void test_packed_bayer_luminance(void **state)
{
	(void)state;
	F.format = "SRGGB10_CSI2P";
	void *priv = open_started(FACET_PIXFMT_BAYER_RGGB16, 10, 1000);
	struct facet_frame f;
	frame_ok(priv, &f);
	/* (100 + 2 * 500 + 900 + 2) / 4 = 500 */
	for (int i = 0; i < 192 * 60; i++)
		assert_int_equal(f.pixels[i], 500);
	close_checked(priv);
}

static void test_shim_error_reported(void **state)
{
	(void)state;
	void *priv = open_started(FACET_PIXFMT_MONO16, 12, 1000);
	struct facet_frame f;
	struct facet_err err = { "" };
	frame_ok(priv, &f);
	F.wait_error_at = 1;
	F.error_code = -EPIPE;
	assert_int_equal(ops->get_frame(priv, 500, &f, &err), -EPIPE);
	assert_string_equal(err.msg, "libcamera /base/soc/i2c0mux/i2c@1/imx296@1a: request failed: "
				     "buffer underrun");
	F.error_code = -ENODEV;
	assert_int_equal(ops->get_frame(priv, 500, &f, &err), -ENODEV);
	assert_string_equal(err.msg, "libcamera /base/soc/i2c0mux/i2c@1/imx296@1a: device disappeared");
	close_checked(priv);
}

static void test_failed_buffer_incomplete(void **state)
{
	(void)state;
	F.bad_frame_at = 1;
	void *priv = open_started(FACET_PIXFMT_MONO16, 12, 1000);
	struct facet_frame f;
	struct facet_err err = { "" };
	frame_ok(priv, &f);
	assert_int_equal(ops->get_frame(priv, 500, &f, &err), 0);
	assert_int_equal(f.status, FACET_FRAME_INCOMPLETE);
	assert_null(f.pixels);
	frame_ok(priv, &f);
	assert_int_equal(f.sequence, 2);
	close_checked(priv);
}

static void test_controls_never_applied_times_out(void **state)
{
	(void)state;
	void *priv = open_started(FACET_PIXFMT_MONO16, 12, 1000);
	struct facet_frame f;
	struct facet_err err = { "" };
	F.ignore_controls = true;
	assert_int_equal(ops->set_exposure(priv, 8000, 0, &err), 0);
	assert_int_equal(ops->get_frame(priv, 30, &f, &err), 0);
	assert_int_equal(f.status, FACET_FRAME_TIMEOUT);
	assert_true(facet_libcamera_rejected(priv) > 10);
	close_checked(priv);
}

static void test_no_exposure_metadata(void **state)
{
	(void)state;
	F.no_metadata = true;
	void *priv = open_started(FACET_PIXFMT_MONO16, 12, 1000);
	struct facet_frame f;
	struct facet_err err = { "" };
	assert_int_equal(ops->get_frame(priv, 20, &f, &err), -ENOTSUP);
	assert_non_null(strstr(err.msg, "frames carry no ExposureTime metadata"));
	close_checked(priv);
}

static void test_open_errors(void **state)
{
	(void)state;
	struct facet_err err = { "" };
	void *priv = NULL;
	snprintf(cfg.camera.device, sizeof(cfg.camera.device), "nope");
	assert_int_equal(ops->open(&cfg, &priv, &err), -ENODEV);
	assert_null(priv);
	assert_non_null(strstr(err.msg, "libcamera nope: no such camera (cameras: "));

	snprintf(cfg.camera.device, sizeof(cfg.camera.device), "/base/soc/i2c0mux/i2c@1/imx296@1a");
	F.has_exposure = false;
	assert_int_equal(ops->open(&cfg, &priv, &err), 0);
	struct facet_camera_settings s = { .width = 200, .height = 60, .format = FACET_PIXFMT_MONO16,
					   .bit_depth = 12, .exposure_us = 1000 };
	assert_int_equal(ops->configure(priv, &s, &err), -ENOTSUP);
	assert_non_null(strstr(err.msg, "exposure 1000 us: the camera has no ExposureTime control"));
	close_checked(priv);
}

static void test_wrong_kind_of_format(void **state)
{
	(void)state;
	F.format = "SRGGB12";   /* camera gives Bayer though mono was asked */
	struct facet_err err = { "" };
	void *priv = NULL;
	assert_int_equal(ops->open(&cfg, &priv, &err), 0);
	struct facet_camera_settings s = { .width = 200, .height = 60, .format = FACET_PIXFMT_MONO16,
					   .bit_depth = 12, .exposure_us = 1000 };
	assert_int_equal(ops->configure(priv, &s, &err), -ENOTSUP);
	assert_non_null(strstr(err.msg, "camera chose format SRGGB12, which facet cannot read as mono"));
	close_checked(priv);
}

/* The real shim, no fake: libcamera's CameraManager starts, finds no
 * camera of that id (there is none on build machines) and says so. */
static void test_real_shim_no_such_camera(void **state)
{
	(void)state;
	facet_libcamera_shim_set(NULL);
	snprintf(cfg.camera.device, sizeof(cfg.camera.device), "facet-test-no-such-camera");
	struct facet_err err = { "" };
	void *priv = NULL;
	int r = ops->open(&cfg, &priv, &err);
	assert_null(priv);
	assert_true(r < 0);
	print_message("real libcamera: %s\n", err.msg);
	assert_non_null(strstr(err.msg, "libcamera facet-test-no-such-camera: "));
	if (r == -ENODEV)
		assert_non_null(strstr(err.msg, "no such camera (cameras: "));
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test_setup_teardown(test_real_shim_no_such_camera, setup, teardown),
		cmocka_unit_test_setup_teardown(test_rejects_until_metadata_matches, setup, teardown),
		cmocka_unit_test_setup_teardown(test_timestamps_and_pixels_pass_through, setup, teardown),
		cmocka_unit_test_setup_teardown(test_packed_mono, setup, teardown),
		cmocka_unit_test_setup_teardown(test_packed_bayer_luminance, setup, teardown),
		cmocka_unit_test_setup_teardown(test_shim_error_reported, setup, teardown),
		cmocka_unit_test_setup_teardown(test_failed_buffer_incomplete, setup, teardown),
		cmocka_unit_test_setup_teardown(test_controls_never_applied_times_out, setup, teardown),
		cmocka_unit_test_setup_teardown(test_no_exposure_metadata, setup, teardown),
		cmocka_unit_test_setup_teardown(test_open_errors, setup, teardown),
		cmocka_unit_test_setup_teardown(test_wrong_kind_of_format, setup, teardown),
	};
	return cmocka_run_group_tests_name("libcamera", tests, NULL, NULL);
}

#else

static void test_skipped(void **state)
{
	(void)state;
	print_message("skip: facet built without libcamera (no libcamera.pc)\n");
	skip();
}

int main(void)
{
	const struct CMUnitTest tests[] = { cmocka_unit_test(test_skipped) };
	return cmocka_run_group_tests_name("libcamera", tests, NULL, NULL);
}

#endif
