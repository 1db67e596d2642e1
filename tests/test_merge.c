/* io/merge: the HDR merge against hand-computed values, its errors, the
 * pixel mask, masked storage and the streaming accumulators against the
 * full-frame merge (bit for bit), and the time for a bench-sized set. */
#include <errno.h>
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <cmocka.h>

#include "tests/helpers/tmpdir.h"

#include "io/frameset.h"
#include "io/image.h"
#include "io/merge.h"


static const char *tpath(const char *a, const char *b)
{
	static char buf[4][600];
	static int k;
	k = (k + 1) % 4;
	if (b)
		snprintf(buf[k], sizeof(buf[k]), "%s/%s/%s", facet_test_tmpdir, a, b);
	else
		snprintf(buf[k], sizeof(buf[k]), "%s/%s", facet_test_tmpdir, a);
	return buf[k];
}

static struct facet_config *mkcfg(int w, int h, int n_lights, int fpe, bool darks)
{
	struct facet_config *c = calloc(1, sizeof(*c));
	c->camera.width = w;
	c->camera.height = h;
	c->camera.bit_depth = 12;
	c->camera.saturation = 4000;
	c->camera.black_level = 10;
	c->camera.n_exposures = 2;
	c->camera.exposures_us[0] = 1000;
	c->camera.exposures_us[1] = 4000;
	c->camera.frames_per_exposure = fpe;
	c->camera.read_noise_dn = 2;
	c->camera.electrons_per_dn = 1.5;
	c->acquisition.dark_frames = darks;
	c->n_lights = n_lights;
	c->lights = calloc((size_t)n_lights, sizeof(*c->lights));
	for (int j = 0; j < n_lights; j++)
		snprintf(c->lights[j].id, sizeof(c->lights[j].id), "L%d", j + 1);
	return c;
}

static void freecfg(struct facet_config *c)
{
	free(c->lights);
	free(c);
}

/* Frames of scenario A: 3x2 pixels, 2 darks and 2 lit frames per exposure. */
static const uint16_t d1a[6] = { 10, 10, 10, 10, 10, 10 }, d1b[6] = { 12, 12, 12, 12, 12, 12 };
static const uint16_t d2a[6] = { 20, 20, 20, 20, 20, 20 }, d2b[6] = { 24, 24, 24, 24, 24, 24 };
static const uint16_t a1[6] = { 111, 211, 1011, 3011, 4000, 50 };
static const uint16_t a2[6] = { 113, 213, 1013, 3013, 3999, 52 };
static const uint16_t b1[6] = { 422, 822, 3999, 4095, 4095, 200 };
static const uint16_t b2[6] = { 426, 826, 4000, 4095, 4095, 204 };

static void add(struct facet_frameset_writer *w, const char *light, double us, const uint16_t *px)
{
	struct facet_err err = { "" };
	if (facet_frameset_writer_add(w, light, us, 0, 0, px, &err) < 0)
		fail_msg("%s", err.msg);
}

static const char *write_scenario_a(const char *name, bool darks)
{
	struct facet_frameset_writer *w;
	struct facet_err err = { "" };
	const char *dir = tpath(name, NULL);

	assert_int_equal(facet_frameset_writer_new(dir, 3, 2, 12, &w, &err), 0);
	if (darks) {
		add(w, NULL, 1000, d1a);
		add(w, NULL, 1000, d1b);
		add(w, NULL, 4000, d2a);
		add(w, NULL, 4000, d2b);
	}
	add(w, "L1", 1000, a1);
	add(w, "L1", 4000, b1); /* manifest order need not follow the bracket */
	add(w, "L1", 1000, a2);
	add(w, "L1", 4000, b2);
	assert_int_equal(facet_frameset_writer_finish(w, &err), 0);
	facet_frameset_writer_free(w);
	return dir;
}

static struct facet_signals *merge_dir(const char *dir, const struct facet_config *cfg)
{
	struct facet_frameset *fs;
	struct facet_signals *s;
	struct facet_err err = { "" };

	if (facet_frameset_read(dir, &fs, &err) < 0)
		fail_msg("%s", err.msg);
	if (facet_merge_frameset(fs, cfg, &s, NULL, NULL, &err) < 0)
		fail_msg("%s", err.msg);
	facet_frameset_free(fs);
	return s;
}

static void assert_rel(double got, double want)
{
	if (!(fabs(got - want) <= 1e-6 * fabs(want)))
		fail_msg("got %.9g, want %.9g", got, want);
}

/* Hand computation, dark_1000 = 11, dark_4000 = 22, T per frame 1 ms / 4 ms:
 *  p0: ((111-11)+(113-11) + (422-22)+(426-22)) / (2*0.001 + 2*0.004) = 1006/0.01
 *  p1: (200+202+800+804)/0.01
 *  p2: one 4000 us frame at saturation (4000): that exposure dropped whole:
 *      (1000+1002)/0.002, used = exposure 0 only
 *  p3: 4000 us saturated in both frames: (3000+3002)/0.002
 *  p4: saturated at both exposures: NaN, used 0
 *  p5: (39+41+178+182)/0.01 */
static void test_dark_saturation_hdr(void **state)
{
	(void)state;
	struct facet_config *cfg = mkcfg(3, 2, 1, 2, true);
	struct facet_signals *s = merge_dir(write_scenario_a("a", true), cfg);
	static const double want[6] = { 100600, 200600, 1001000, 3001000, NAN, 44000 };
	static const uint8_t used[6] = { 3, 3, 1, 1, 0, 3 };

	assert_int_equal(s->width, 3);
	assert_int_equal(s->n_lights, 1);
	assert_int_equal(s->npix, 6);
	for (int p = 0; p < 6; p++) {
		assert_int_equal(s->used[p], used[p]);
		if (isnan(want[p]))
			assert_true(isnan(s->S[p]));
		else
			assert_rel(s->S[p], want[p]);
	}
	assert_int_equal(s->n_exposures, 2);
	assert_rel(s->exposure_s[1], 0.004);
	assert_int_equal(s->frames_per_exposure, 2);
	assert_rel(s->read_var_dn2, 4.0 * 1.5); /* read^2 (1 + 1/2 dark frames) */
	assert_rel(s->electrons_per_dn, 1.5);
	facet_signals_free(s);
	facet_signals_free(NULL);
	freecfg(cfg);
}

/* frames_per_exposure = 1 uses the first frame of each exposure in manifest
 * order (a1, b1); no dark frames: black_level = 10 is subtracted.
 *  p0: (111-10 + 422-10) / (0.001 + 0.004) = 513/0.005
 *  p2: b1 = 3999 is below saturation here: (1001 + 3989)/0.005 */
static void test_black_level_single_frame(void **state)
{
	(void)state;
	struct facet_config *cfg = mkcfg(3, 2, 1, 1, false);
	struct facet_signals *s = merge_dir(write_scenario_a("b", false), cfg);

	assert_rel(s->S[0], 513 / 0.005);
	assert_rel(s->S[2], 4990 / 0.005);
	assert_int_equal(s->used[2], 3);
	assert_true(isnan(s->S[4]));
	assert_int_equal(s->used[4], 0); /* a1 = 4000 saturated, b1 = 4095 saturated */
	assert_rel(s->read_var_dn2, 4.0);
	facet_signals_free(s);
	freecfg(cfg);
}

/* The same DN stored as float TIFF and as PGM under the manifest's names:
 * format comes from the content, and S does not change. */
static void test_other_formats(void **state)
{
	(void)state;
	struct facet_config *cfg = mkcfg(3, 2, 1, 2, true);
	const char *dir = write_scenario_a("c", true);
	struct facet_err err = { "" };
	float f[6];
	uint16_t u[6];
	struct facet_image tif = { .width = 3, .height = 2, .channels = 1, .type = FACET_SAMPLE_F32, .data = f };
	struct facet_image pgm = { .width = 3, .height = 2, .channels = 1, .type = FACET_SAMPLE_U16, .data = u };

	for (int i = 0; i < 6; i++) {
		f[i] = a1[i];
		u[i] = b2[i];
	}
	assert_int_equal(facet_image_write_tiff(tpath("c", "L1-e1000-0.png"), &tif, &err), 0);
	assert_int_equal(facet_image_write_pgm(tpath("c", "L1-e4000-1.png"), &pgm, &err), 0);
	struct facet_signals *s = merge_dir(dir, cfg);
	assert_rel(s->S[0], 100600);
	assert_rel(s->S[2], 1001000);
	facet_signals_free(s);
	freecfg(cfg);
}

static void expect_merge_error(const char *dir, const struct facet_config *cfg, const char *needle)
{
	struct facet_frameset *fs;
	struct facet_signals *s = (void *)1;
	struct facet_err err = { "" };

	assert_int_equal(facet_frameset_read(dir, &fs, &err), 0);
	assert_true(facet_merge_frameset(fs, cfg, &s, NULL, NULL, &err) < 0);
	assert_null(s);
	if (!strstr(err.msg, needle))
		fail_msg("message \"%s\" lacks \"%s\"", err.msg, needle);
	facet_frameset_free(fs);
}

/* A 2x1 set at bit_depth bits: one dark and one lit frame of L1 at 1000
 * and at 4000 us. */
static void write_2x1(const char *dir, int bits, const uint16_t *dk1, const uint16_t *dk2,
		      const uint16_t *l1, const uint16_t *l2)
{
	struct facet_frameset_writer *w;
	struct facet_err err = { "" };

	assert_int_equal(facet_frameset_writer_new(dir, 2, 1, bits, &w, &err), 0);
	add(w, NULL, 1000, dk1);
	add(w, NULL, 4000, dk2);
	add(w, "L1", 1000, l1);
	add(w, "L1", 4000, l2);
	assert_int_equal(facet_frameset_writer_finish(w, &err), 0);
	facet_frameset_writer_free(w);
}

/* 8-bit frames are merged as they are decoded (one byte a sample, no
 * conversion): by hand, darks 10 and 20, one frame per exposure:
 *   p0: ((110 - 10) + (220 - 20)) / (0.001 + 0.004) = 60000, both exposures
 *   p1: 4000 us at 255 >= saturation 250, dropped: (60 - 10) / 0.001 = 50000
 * and masked = full; at bit_depth 6 a sample of 100 is refused. */
static void test_8bit_frames(void **state)
{
	(void)state;
	static const uint16_t dk1[2] = { 10, 10 }, dk2[2] = { 20, 20 };
	static const uint16_t l1[2] = { 110, 60 }, l2[2] = { 220, 255 };
	static const uint8_t mask[2] = { 0, 1 };
	struct facet_config *cfg = mkcfg(2, 1, 1, 1, true);
	struct facet_frameset *fs;
	struct facet_signals *s, *sm;
	struct facet_err err = { "" };
	const char *dir = tpath("eight", NULL);

	cfg->camera.bit_depth = 8;
	cfg->camera.saturation = 250;
	write_2x1(dir, 8, dk1, dk2, l1, l2);
	s = merge_dir(dir, cfg);
	assert_rel(s->S[0], 60000);
	assert_rel(s->S[1], 50000);
	assert_int_equal(s->used[0], 3);
	assert_int_equal(s->used[1], 1);
	assert_int_equal(facet_frameset_read(dir, &fs, &err), 0);
	assert_int_equal(facet_merge_frameset_masked(fs, cfg, mask, &sm, NULL, NULL, &err), 0);
	assert_int_equal(sm->stride, 1);
	assert_int_equal(sm->pix[0], 1);
	assert_memory_equal(&sm->S[0], &s->S[1], sizeof(float));
	assert_int_equal(sm->used[0], 1);
	facet_signals_free(sm);
	facet_signals_free(s);
	facet_frameset_free(fs);

	/* The same files as a 6-bit set: 110 is above 63. */
	cfg->camera.bit_depth = 6;
	cfg->camera.saturation = 0;
	dir = tpath("six", NULL);
	static const uint16_t z[2] = { 1, 1 };
	write_2x1(dir, 6, z, z, z, z);
	uint8_t hot[2] = { 1, 100 };
	struct facet_image img = { .width = 2, .height = 1, .channels = 1, .type = FACET_SAMPLE_U8, .data = hot };
	assert_int_equal(facet_image_write_png(tpath("six", "L1-e4000-0.png"), &img, &err), 0);
	expect_merge_error(dir, cfg, "six/L1-e4000-0.png: DN 100 at (1, 0) outside 0..63 (bit_depth 6)");
	freecfg(cfg);
}

static void test_merge_errors(void **state)
{
	(void)state;
	struct facet_config *cfg = mkcfg(3, 2, 1, 2, true);
	struct facet_err err = { "" };
	uint16_t px[6] = { 0, 5000, 0, 0, 0, 0 };
	struct facet_image small = { .width = 2, .height = 2, .channels = 1, .type = FACET_SAMPLE_U16, .data = px };
	struct facet_image hot = { .width = 3, .height = 2, .channels = 1, .type = FACET_SAMPLE_U16, .data = px };

	const char *dir = write_scenario_a("e1", true);
	assert_int_equal(unlink(tpath("e1", "L1-e4000-1.png")), 0);
	expect_merge_error(dir, cfg, "e1/L1-e4000-1.png: No such file or directory");

	dir = write_scenario_a("e2", true);
	assert_int_equal(facet_image_write_png(tpath("e2", "L1-e1000-1.png"), &small, &err), 0);
	expect_merge_error(dir, cfg, "e2/L1-e1000-1.png: 2x2, manifest says 3x2");

	dir = write_scenario_a("e3", true);
	assert_int_equal(facet_image_write_png(tpath("e3", "dark-e4000-1.png"), &hot, &err), 0);
	expect_merge_error(dir, cfg, "e3/dark-e4000-1.png: DN 5000 at (1, 0) outside 0..4095 (bit_depth 12)");

	freecfg(cfg);
	cfg = mkcfg(3, 2, 2, 2, true); /* L2 configured, never recorded */
	expect_merge_error(write_scenario_a("e4", true), cfg, "light L2: no frames in the frame set");
	freecfg(cfg);

	cfg = mkcfg(3, 2, 1, 3, true); /* three frames per exposure wanted, two recorded */
	expect_merge_error(write_scenario_a("e5", true), cfg, "light L1: 2 frame(s) at exposure 1000 us");
	freecfg(cfg);
}

struct progress_log {
	int calls;
	size_t last_done, total;
	int stop_at;
};

static int on_progress(size_t done, size_t total, void *user)
{
	struct progress_log *l = user;
	l->calls++;
	l->last_done = done;
	l->total = total;
	return l->calls == l->stop_at;
}

static void test_progress_and_cancel(void **state)
{
	(void)state;
	struct facet_config *cfg = mkcfg(3, 2, 1, 1, false);
	struct facet_frameset *fs;
	struct facet_signals *s;
	struct facet_err err = { "" };
	struct progress_log log = { 0 };

	assert_int_equal(facet_frameset_read(write_scenario_a("p", false), &fs, &err), 0);
	assert_int_equal(facet_merge_frameset(fs, cfg, &s, on_progress, &log, &err), 0);
	assert_int_equal(log.calls, 1);
	assert_int_equal(log.last_done, 1);
	assert_int_equal(log.total, 1);
	facet_signals_free(s);
	log = (struct progress_log){ .stop_at = 1 };
	assert_int_equal(facet_merge_frameset(fs, cfg, &s, on_progress, &log, &err), -ECANCELED);
	assert_null(s);
	facet_frameset_free(fs);
	freecfg(cfg);
}

static void test_pixel_mask(void **state)
{
	(void)state;
	struct facet_config *cfg = mkcfg(3, 2, 1, 1, false);
	struct facet_err err = { "" };
	uint8_t *m, mk[6] = { 1, 0, 9, 1, 255, 0 }, zero[6] = { 0 };
	struct facet_image img = { .width = 3, .height = 2, .channels = 1, .type = FACET_SAMPLE_U8, .data = mk };
	static const uint8_t want[6] = { 0, 0, 1, 0, 1, 0 };

	assert_int_equal(facet_pixel_mask_load(cfg, 3, 2, &m, &err), 0); /* neither: all */
	assert_memory_equal(m, "\1\1\1\1\1\1", 6);
	free(m);

	cfg->sample.has_roi = true;
	memcpy(cfg->sample.roi, (int[4]){ 1, 0, 2, 2 }, sizeof(cfg->sample.roi));
	snprintf(cfg->sample.mask, sizeof(cfg->sample.mask), "%s", tpath("mask.png", NULL));
	assert_int_equal(facet_image_write_png(cfg->sample.mask, &img, &err), 0);
	assert_int_equal(facet_pixel_mask_load(cfg, 3, 2, &m, &err), 0);
	assert_memory_equal(m, want, 6);
	free(m);

	assert_int_equal(facet_pixel_mask_load(cfg, 4, 2, &m, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "[sample] mask: "));
	assert_non_null(strstr(err.msg, "mask.png: 3x2, frames are 4x2"));

	img.data = zero;
	assert_int_equal(facet_image_write_png(cfg->sample.mask, &img, &err), 0);
	assert_int_equal(facet_pixel_mask_load(cfg, 3, 2, &m, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "leave no pixel to fit"));

	cfg->sample.roi[0] = 2;
	assert_int_equal(facet_pixel_mask_load(cfg, 3, 2, &m, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "[sample] roi: 2, 0, 2, 2 does not lie inside the 3x2 image"));
	assert_null(m);

	cfg->sample.has_roi = false;
	snprintf(cfg->sample.mask, sizeof(cfg->sample.mask), "%s", tpath("nomask.png", NULL));
	assert_int_equal(facet_pixel_mask_load(cfg, 3, 2, &m, &err), -ENOENT);
	assert_non_null(strstr(err.msg, "[sample] mask: "));
	assert_non_null(strstr(err.msg, "nomask.png: No such file or directory"));
	freecfg(cfg);
}

/* A set with saturated samples: W x H, 3 lights, 2 exposures, 2 frames
 * each, 2 darks per exposure; frames[] in the sequencer's order (darks,
 * then each light: 1000 us frames, 4000 us frames). */
#define MW 37
#define MH 23
#define MN (MW * MH)
#define MFRAMES (4 + 3 * 4)
struct mset {
	uint16_t px[MFRAMES][MN];
	int light[MFRAMES], exp[MFRAMES];
};

static const char *write_mixed(const char *name, struct mset *ms)
{
	struct facet_frameset_writer *w;
	struct facet_err err = { "" };
	const char *dir = tpath(name, NULL);
	uint32_t rng = 99;
	int f = 0;

	assert_int_equal(facet_frameset_writer_new(dir, MW, MH, 12, &w, &err), 0);
	for (int j = -1; j < 3; j++)
		for (int e = 0; e < 2; e++)
			for (int k = 0; k < 2; k++, f++) {
				for (int p = 0; p < MN; p++) {
					rng = rng * 1664525u + 1013904223u;
					unsigned v = 30 + (rng >> 28);
					if (j >= 0)
						v += (unsigned)((50 + 105 * ((p * 7 + j * 13) % 41)) * (e ? 4 : 1));
					ms->px[f][p] = (uint16_t)(v > 4095 ? 4095 : v);
				}
				ms->light[f] = j;
				ms->exp[f] = e;
				add(w, j < 0 ? NULL : (const char *[]){ "L1", "L2", "L3" }[j], e ? 4000 : 1000,
				    ms->px[f]);
			}
	assert_int_equal(facet_frameset_writer_finish(w, &err), 0);
	facet_frameset_writer_free(w);
	return dir;
}

static void mixed_mask(uint8_t *mask)
{
	for (int p = 0; p < MN; p++)
		mask[p] = (uint8_t)((p % 3 == 0 || (p / MW > 10 && p / MW < 14)) ? 1 : 0);
}

/* Stored sample (j, p) bit-identical to the full-frame merge's. */
static void assert_same_samples(const struct facet_signals *full, const struct facet_signals *s,
				const uint8_t *mask)
{
	size_t stored = 0;

	for (size_t p = 0; p < full->npix; p++) {
		if (!mask || mask[p]) {
			size_t c = stored;
			if (s->pix)
				assert_int_equal(s->pix[c], p);
			stored++;
			for (int j = 0; j < full->n_lights; j++) {
				size_t a = (size_t)j * facet_signals_plane(full) + p;
				size_t b = (size_t)j * facet_signals_plane(s) + c;
				assert_int_equal(full->used[a], s->used[b]);
				assert_memory_equal(&full->S[a], &s->S[b], sizeof(float));
			}
		}
	}
	if (s->pix)
		assert_int_equal(s->stride, stored);
	assert_true(full->read_var_dn2 == s->read_var_dn2);
	assert_int_equal(full->n_exposures, s->n_exposures);
	assert_int_equal(full->frames_per_exposure, s->frames_per_exposure);
}

static void test_masked_equals_full(void **state)
{
	(void)state;
	struct facet_config *cfg = mkcfg(MW, MH, 3, 2, true);
	struct mset *ms = malloc(sizeof(*ms));
	struct facet_frameset *fs;
	struct facet_signals *full, *s;
	struct facet_err err = { "" };
	uint8_t mask[MN];
	size_t nan = 0, partial = 0;

	assert_int_equal(facet_frameset_read(write_mixed("mixed", ms), &fs, &err), 0);
	assert_int_equal(facet_merge_frameset(fs, cfg, &full, NULL, NULL, &err), 0);
	assert_null(full->pix);
	for (int j = 0; j < 3; j++)
		for (size_t p = 0; p < full->npix; p++) {
			nan += full->used[(size_t)j * facet_signals_plane(full) + p] == 0;
			partial += full->used[(size_t)j * facet_signals_plane(full) + p] == 1;
		}
	assert_true(nan > 0 && partial > 0);   /* saturation is exercised */
	mixed_mask(mask);
	assert_int_equal(facet_merge_frameset_masked(fs, cfg, mask, &s, NULL, NULL, &err), 0);
	assert_non_null(s->pix);
	assert_true(s->stride < s->npix / 2 + 100);
	assert_same_samples(full, s, mask);
	facet_signals_free(s);
	/* An all-set mask stores full frames. */
	memset(mask, 1, sizeof(mask));
	assert_int_equal(facet_merge_frameset_masked(fs, cfg, mask, &s, NULL, NULL, &err), 0);
	assert_null(s->pix);
	assert_same_samples(full, s, NULL);
	facet_signals_free(s);
	facet_signals_free(full);
	facet_frameset_free(fs);
	free(ms);
	freecfg(cfg);
}

/* Camera frames straight into the accumulators give the frame set's merge. */
static void test_streaming_equals_frameset(void **state)
{
	(void)state;
	struct facet_config *cfg = mkcfg(MW, MH, 3, 2, true);
	struct mset *ms = malloc(sizeof(*ms));
	struct facet_frameset *fs;
	struct facet_signals *full, *s;
	struct facet_merger *m;
	struct facet_err err = { "" };
	uint8_t mask[MN];

	assert_int_equal(facet_frameset_read(write_mixed("stream", ms), &fs, &err), 0);
	assert_int_equal(facet_merge_frameset(fs, cfg, &full, NULL, NULL, &err), 0);
	mixed_mask(mask);
	assert_int_equal(facet_merger_new(cfg, "recording", MW, MH, 12, mask, &m, &err), 0);
	for (int f = 0; f < MFRAMES; f++) {
		assert_int_equal(facet_merger_add_u16(m, ms->light[f], ms->exp[f], ms->px[f], "frame", &err), 0);
		if (f == 4 + 3)
			assert_int_equal(facet_merger_lights_done(m), 1);
	}
	/* A frame beyond frames_per_exposure is not counted. */
	assert_int_equal(facet_merger_add_u16(m, 0, 0, ms->px[0], "extra", &err), 0);
	assert_int_equal(facet_merger_finish(m, &s, &err), 0);
	facet_merger_free(m);
	assert_same_samples(full, s, mask);
	facet_signals_free(s);
	facet_signals_free(full);
	facet_frameset_free(fs);
	free(ms);
	freecfg(cfg);
}

static void expect_stream_error(struct facet_merger *m, int light, int e, const uint16_t *px,
				const char *needle)
{
	struct facet_err err = { "" };

	assert_true(facet_merger_add_u16(m, light, e, px, "L? at 1000 us", &err) < 0);
	if (!strstr(err.msg, needle))
		fail_msg("'%s' not in '%s'", needle, err.msg);
}

static void test_streaming_errors(void **state)
{
	(void)state;
	struct facet_config *cfg = mkcfg(3, 2, 2, 1, true);
	struct facet_merger *m;
	struct facet_signals *s = (void *)1;
	struct facet_err err = { "" };
	static const uint16_t hot[6] = { 1, 2, 3, 4096, 5, 6 };

	assert_int_equal(facet_merger_new(cfg, "recording", 3, 2, 12, NULL, &m, &err), 0);
	expect_stream_error(m, 0, 0, hot, "L? at 1000 us: DN 4096 at (0, 1) outside 0..4095 (bit_depth 12)");
	assert_int_equal(facet_merger_add_u16(m, 0, 0, a1, "L1", &err), 0);
	expect_stream_error(m, -1, 0, d1a, "recording: dark frame at 1000 us after the lit frames");
	expect_stream_error(m, 1, 0, a1, "recording: light L1: 0 frame(s) at exposure 4000 us, frames_per_exposure is 1");
	expect_stream_error(m, 0, 2, a1, "not configured");
	assert_int_equal(facet_merger_add_u16(m, 0, 1, b1, "L1", &err), 0);
	assert_int_equal(facet_merger_lights_done(m), 1);
	assert_int_equal(facet_merger_finish(m, &s, &err), -EINVAL);
	assert_null(s);
	assert_non_null(strstr(err.msg, "recording: light L2: 0 frame(s) at exposure 1000 us"));
	facet_merger_free(m);
	freecfg(cfg);
}

/* The merge rule written out the straightforward way (a branch per
 * exposure, T as a running sum of F t_e in exposure order), against the
 * accumulators bit for bit: E exposures, 2 frames each, darks, saturation
 * at random pixels and exposures (for E <= 3 every used pattern occurs),
 * more pixels than one block of the blocked finish plus a ragged tail. */
static void merge_rule_bitwise(int E)
{
	const int w = 37, h = 29, L = 3, F = 2;
	static const double t_us[5] = { 1000, 4000, 16000, 250, 64000 };
	const size_t n = (size_t)w * h;
	struct facet_config *cfg = mkcfg(w, h, L, F, true);
	struct facet_merger *m;
	struct facet_signals *s;
	struct facet_err err = { "" };
	uint16_t *px = malloc((size_t)L * E * F * n * 2), *dk = malloc((size_t)E * 2 * n * 2);
	uint32_t rng = 777;
	int seen[32] = { 0 };

	cfg->camera.n_exposures = E;
	memcpy(cfg->camera.exposures_us, t_us, sizeof(t_us));
	cfg->camera.saturation = 4000;
	for (size_t i = 0; i < (size_t)E * 2 * n; i++) {
		rng = rng * 1664525u + 1013904223u;
		dk[i] = (uint16_t)(20 + (rng >> 28));
	}
	for (size_t i = 0; i < (size_t)L * E * F * n; i++) {
		rng = rng * 1664525u + 1013904223u;
		/* one sample in 5 at or above saturation */
		px[i] = (uint16_t)((rng >> 24) < 52 ? 4000 + (rng & 95) : 15 + (rng >> 21) % 3980);
	}
	assert_int_equal(facet_merger_new(cfg, "rule", w, h, 12, NULL, &m, &err), 0);
	for (int e = 0; e < E; e++)
		for (int k = 0; k < 2; k++)
			assert_int_equal(facet_merger_add_u16(m, -1, e, dk + ((size_t)e * 2 + k) * n, "d",
							       &err), 0);
	for (int j = 0; j < L; j++)
		for (int e = 0; e < E; e++)
			for (int f = 0; f < F; f++)
				assert_int_equal(facet_merger_add_u16(m, j, e,
					px + (((size_t)j * E + e) * F + f) * n, "l", &err), 0);
	assert_int_equal(facet_merger_finish(m, &s, &err), 0);
	for (int j = 0; j < L; j++)
		for (size_t p = 0; p < n; p++) {
			double num = 0, T = 0;
			unsigned u = 0;
			for (int e = 0; e < E; e++) {
				float dark = ((float)dk[(size_t)e * 2 * n + p] +
					      (float)dk[((size_t)e * 2 + 1) * n + p]) / 2.0f;
				float sum = 0;
				bool sat = false;
				for (int f = 0; f < F; f++) {
					float v = px[(((size_t)j * E + e) * F + f) * n + p];
					sum = f ? sum + (v - dark) : v - dark;
					sat |= v >= 4000;
				}
				if (sat)
					continue;
				num += sum;
				T += F * (cfg->camera.exposures_us[e] * 1e-6);
				u |= 1u << e;
			}
			float want = u ? (float)(num / T) : NAN;
			seen[u]++;
			assert_int_equal(s->used[(size_t)j * facet_signals_plane(s) + p], u);
			assert_memory_equal(&s->S[(size_t)j * facet_signals_plane(s) + p], &want, sizeof(float));
		}
	for (int u = 0; E <= 3 && u < 1 << E; u++)
		assert_true(seen[u] > 0);
	facet_signals_free(s);
	facet_merger_free(m);
	free(px);
	free(dk);
	freecfg(cfg);
}

/* 1 to 4 exposures: the one-pass finish for each; 5: the blocked one. */
static void test_merge_rule_bitwise(void **state)
{
	(void)state;
	for (int E = 1; E <= 5; E++)
		merge_rule_bitwise(E);
}

static double now_s(clockid_t clock)
{
	struct timespec t;
	clock_gettime(clock, &t);
	return t.tv_sec + t.tv_nsec * 1e-9;
}

/* 40 lights x 2 exposures + 2 dark frames, 640x480, 16-bit PNG. */
static void test_bench_size(void **state)
{
	(void)state;
	const int w = 640, h = 480, L = 40;
	struct facet_config *cfg = mkcfg(w, h, L, 1, true);
	struct facet_frameset_writer *wr;
	struct facet_frameset *fs;
	struct facet_signals *s;
	struct facet_err err = { "" };
	uint16_t *px = malloc((size_t)w * h * 2), *dark = malloc((size_t)w * h * 2);
	uint32_t rng = 12345;
	const char *dir = tpath("bench", NULL);

	cfg->camera.saturation = 4095;
	for (size_t i = 0; i < (size_t)w * h; i++) {
		rng = rng * 1664525u + 1013904223u;
		dark[i] = (uint16_t)(30 + (rng >> 29)); /* 30..37 */
	}
	assert_int_equal(facet_frameset_writer_new(dir, w, h, 12, &wr, &err), 0);
	add(wr, NULL, 1000, dark);
	add(wr, NULL, 4000, dark);
	for (int j = 0; j < L; j++)
		for (int e = 0; e < 2; e++) {
			for (size_t i = 0; i < (size_t)w * h; i++) {
				rng = rng * 1664525u + 1013904223u;
				/* signal 100 + 5 j DN/ms plus noise, 4 ms frames reach ~1200 DN */
				px[i] = (uint16_t)(dark[i] + (100 + 5 * j) * (e ? 4 : 1) * 1.0 + (rng >> 28));
			}
			add(wr, cfg->lights[j].id, e ? 4000 : 1000, px);
		}
	assert_int_equal(facet_frameset_writer_finish(wr, &err), 0);
	facet_frameset_writer_free(wr);

	double t0 = now_s(CLOCK_MONOTONIC), c0 = now_s(CLOCK_PROCESS_CPUTIME_ID);
	assert_int_equal(facet_frameset_read(dir, &fs, &err), 0);
	assert_int_equal(facet_merge_frameset(fs, cfg, &s, NULL, NULL, &err), 0);
	double dt = now_s(CLOCK_MONOTONIC) - t0, cpu = now_s(CLOCK_PROCESS_CPUTIME_ID) - c0;
	print_message("merge of 40 lights x 2 exposures + 2 darks, 640x480 16-bit PNG: "
		      "%.3f s wall, %.3f s CPU\n", dt, cpu);
	/* last pixel of the last light: exact recomputation of the final frame's DN */
	size_t p = (size_t)w * h - 1;
	assert_int_equal(s->used[(size_t)(L - 1) * facet_signals_plane(s) + p], 3);
	float sv = s->S[(size_t)(L - 1) * facet_signals_plane(s) + p];
	assert_true(sv > (295 * 5 - 1) / 0.005 && sv < (295 * 5 + 31) / 0.005);
#if !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
	/* 2 s is the target; CPU time, so a busy shared machine does not fail it.
	 * Under an emulator (make check-arm64 sets FACET_TEST_EMULATED) the CPU
	 * time is the emulator's, not the target's: not judged there. */
	if (getenv("FACET_TEST_EMULATED"))
		print_message("emulated: the merge's CPU-time target is not judged\n");
	else
		assert_true(cpu < 3.0);
#endif
	facet_signals_free(s);
	facet_frameset_free(fs);
	free(px);
	free(dark);
	freecfg(cfg);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_dark_saturation_hdr),
		cmocka_unit_test(test_black_level_single_frame),
		cmocka_unit_test(test_other_formats),
		cmocka_unit_test(test_8bit_frames),
		cmocka_unit_test(test_merge_errors),
		cmocka_unit_test(test_progress_and_cancel),
		cmocka_unit_test(test_pixel_mask),
		cmocka_unit_test(test_masked_equals_full),
		cmocka_unit_test(test_streaming_equals_frameset),
		cmocka_unit_test(test_streaming_errors),
		cmocka_unit_test(test_merge_rule_bitwise),
		cmocka_unit_test(test_bench_size),
	};
	return cmocka_run_group_tests(tests, facet_test_tmpdir_setup, facet_test_tmpdir_teardown);
}
