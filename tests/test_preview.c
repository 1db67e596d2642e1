/* io/preview: the preview's colours (exact viridis end points, the two
 * "no value" swatches), anti-aliased text, the scale bar's length from the
 * pixel size, and facet_pixel_size_mm() for the three kinds of pose. */
#include <errno.h>
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>
#include <png.h>

#include "config/config.h"
#include "io/colormap.h"
#include "io/output.h"
#include "io/preview.h"
#include "tests/helpers/tmpdir.h"

#define DEG (3.14159265358979323846 / 180.0)

static const uint8_t undefined_rgb[3] = { 214, 214, 214 };

static uint8_t *read_rgb(const char *path, int *w, int *h)
{
	png_image pi;
	uint8_t *buf;

	memset(&pi, 0, sizeof(pi));
	pi.version = PNG_IMAGE_VERSION;
	assert_true(png_image_begin_read_from_file(&pi, path));
	pi.format = PNG_FORMAT_RGB;
	buf = malloc(PNG_IMAGE_SIZE(pi));
	assert_true(png_image_finish_read(&pi, NULL, buf, 0, NULL));
	*w = (int)pi.width;
	*h = (int)pi.height;
	return buf;
}

static size_t count_colour(const uint8_t *rgb, int w, int h, const uint8_t c[3])
{
	size_t n = 0;

	for (size_t i = 0; i < (size_t)w * (size_t)h; i++)
		n += !memcmp(rgb + 3 * i, c, 3);
	return n;
}

/* Longest horizontal run of pure black pixels. */
static int longest_black_run(const uint8_t *rgb, int w, int h)
{
	int best = 0;

	for (int y = 0; y < h; y++) {
		int run = 0;
		for (int x = 0; x < w; x++) {
			run = memcmp(rgb + 3 * ((size_t)y * w + x), "\0\0\0", 3) ? 0 : run + 1;
			best = run > best ? run : best;
		}
	}
	return best;
}

/* 256 x 64 map, 0..10 deg left to right; one undefined, one unfitted pixel. */
static void make_map(float *s, float *kd, int w, int h)
{
	for (int y = 0; y < h; y++)
		for (int x = 0; x < w; x++) {
			s[y * w + x] = (float)(x / 25.5 * DEG);
			kd[y * w + x] = 1.0f;
		}
	s[5 * w + 7] = NAN;                       /* fitted, sigma undefined */
	s[9 * w + 20] = kd[9 * w + 20] = NAN;    /* not fitted */
}

static void test_preview_content(void **state)
{
	(void)state;
	const int w = 256, h = 64;
	float *s = malloc((size_t)w * h * sizeof(float)), *kd = malloc((size_t)w * h * sizeof(float));
	struct facet_preview_info in = {
		.sample_id = "S1", .bench = "bench.conf: replay camera 256x64, 8 lights",
		.time_unix_ns = 1765843200000000000LL, .pixel_mm = 0.1, .kd = kd,
		.lo_deg = 0, .hi_deg = 10,
	};
	struct facet_err err = { "" };
	char p[600];
	uint8_t *rgb, lo[3], hi[3];
	int pw, ph, aa = 0, dark = 0;

	make_map(s, kd, w, h);
	snprintf(p, sizeof(p), "%s/preview.png", facet_test_tmpdir);
	assert_int_equal(facet_preview_render(p, s, w, h, &in, &err), 0);
	rgb = read_rgb(p, &pw, &ph);
	/* the map is shown at 2x (longest side at least 480), plus the legend */
	assert_true(pw > 2 * w + 60);
	assert_true(ph > 2 * h + 40);
	facet_viridis(0, lo);
	facet_viridis(1, hi);
	assert_memory_equal(lo, "\x44\x01\x54", 3);   /* viridis(0) = #440154 */
	assert_memory_equal(hi, "\xfd\xe7\x25", 3);   /* viridis(1) = #fde725 */
	print_message("nan %zu undef %zu lo %zu hi %zu\n", count_colour(rgb, pw, ph, facet_nan_grey), count_colour(rgb, pw, ph, undefined_rgb), count_colour(rgb, pw, ph, lo), count_colour(rgb, pw, ph, hi));
	/* column 0 (0 deg) at 2x2: 64 * 4 pixels of exact viridis(0) at least */
	assert_true(count_colour(rgb, pw, ph, lo) >= 64 * 4);
	assert_true(count_colour(rgb, pw, ph, hi) >= 4 * 4);
	/* each no-value pixel at 2x2, plus its swatch in the legend */
	assert_true(count_colour(rgb, pw, ph, facet_nan_grey) >= 4 + 50);
	assert_true(count_colour(rgb, pw, ph, undefined_rgb) >= 4 + 50);
	/* anti-aliased text: the title band has intermediate greys, not only
	 * black and white */
	for (int y = 0; y < 30; y++)
		for (int x = 0; x < pw; x++) {
			const uint8_t *q = rgb + 3 * ((size_t)y * pw + x);
			aa += q[0] == q[1] && q[1] == q[2] && q[0] > 40 && q[0] < 215;
			dark += q[0] < 40;
		}
	assert_true(aa > 100);
	assert_true(dark > 50);
	/* scale bar: 0.1 mm per pixel at 2x is 0.05 mm per screen pixel; a
	 * fifth of the 512-pixel map rounds to 5 mm = 100 screen pixels */
	int run = longest_black_run(rgb, pw, ph);
	assert_in_range(run, 97, 101);
	free(rgb);

	in.pixel_mm = NAN;
	assert_int_equal(facet_preview_render(p, s, w, h, &in, &err), 0);
	rgb = read_rgb(p, &pw, &ph);
	assert_true(longest_black_run(rgb, pw, ph) < 60);   /* no scale bar */
	free(rgb);
	free(s);
	free(kd);
}

static void test_preview_edges(void **state)
{
	(void)state;
	struct facet_err err = { "" };
	char p[600];
	float nan1 = NAN, flat[4] = { 0.1f, 0.1f, 0.1f, 0.1f };

	snprintf(p, sizeof(p), "%s/edge.png", facet_test_tmpdir);
	assert_int_equal(facet_preview_write(p, &nan1, 1, 1, NAN, NAN, &err), 0);
	assert_int_equal(facet_preview_write(p, flat, 2, 2, NAN, NAN, &err), 0);
	assert_int_equal(facet_preview_write(p, &nan1, 0, 1, NAN, NAN, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "bad preview size"));
}

static void test_pixel_size(void **state)
{
	(void)state;
	struct facet_config cfg;

	facet_config_defaults(&cfg);
	cfg.camera.projection = FACET_PROJ_ORTHOGRAPHIC;
	cfg.camera.pixel_mm = 0.05;
	assert_float_equal(facet_pixel_size_mm(&cfg), 0.05, 1e-12);

	cfg.camera.projection = FACET_PROJ_PERSPECTIVE;
	cfg.camera.fx = 1000;
	cfg.camera.pose = FACET_POSE_LOOKAT;
	memcpy(cfg.camera.position, (double[3]){ 0, -120, 160 }, sizeof(double[3]));
	memcpy(cfg.camera.look_at, (double[3]){ 0, 0, 0 }, sizeof(double[3]));
	assert_float_equal(facet_pixel_size_mm(&cfg), 0.2, 1e-12);   /* 200 mm away */
	/* looking at a point above the plane: the axis meets z = 0 further on */
	cfg.camera.look_at[2] = 80;
	assert_float_equal(facet_pixel_size_mm(&cfg), 2 * sqrt(120.0 * 120 + 80 * 80) / 1000, 1e-12);
	/* looking up: no plane in view */
	cfg.camera.look_at[2] = 200;
	assert_true(isnan(facet_pixel_size_mm(&cfg)));

	/* rvec 0, tvec (0,0,250): camera at z = -250 looking along +z */
	cfg.camera.pose = FACET_POSE_RVEC;
	memset(cfg.camera.rvec, 0, sizeof(cfg.camera.rvec));
	memcpy(cfg.camera.tvec, (double[3]){ 0, 0, 250 }, sizeof(double[3]));
	assert_float_equal(facet_pixel_size_mm(&cfg), 0.25, 1e-12);
	/* rotated 180 deg about x (camera above, looking down): same distance */
	cfg.camera.rvec[0] = 3.14159265358979323846;
	memcpy(cfg.camera.tvec, (double[3]){ 0, 0, 250 }, sizeof(double[3]));
	assert_float_equal(facet_pixel_size_mm(&cfg), 0.25, 1e-9);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_preview_content),
		cmocka_unit_test(test_preview_edges),
		cmocka_unit_test(test_pixel_size),
	};

	return cmocka_run_group_tests(tests, facet_test_tmpdir_setup, facet_test_tmpdir_teardown);
}
