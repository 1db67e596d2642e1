/* io/frameset: writer -> reader round trip, every manifest error with its
 * message, and the check against a configuration. */
#include <errno.h>
#include <dirent.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cmocka.h>

#include "tests/helpers/tmpdir.h"

#include "io/frameset.h"
#include "io/image.h"


static const char *subdir(const char *name)
{
	static char buf[512];
	snprintf(buf, sizeof(buf), "%s/%s", facet_test_tmpdir, name);
	mkdir(buf, 0755);
	return buf;
}

/* A configuration built by hand (memset + fields), as the brief allows. */
static struct facet_config *mkcfg(int n_lights, int fpe, bool darks)
{
	struct facet_config *c = calloc(1, sizeof(*c));
	c->camera.width = 4;
	c->camera.height = 3;
	c->camera.bit_depth = 12;
	c->camera.n_exposures = 2;
	c->camera.exposures_us[0] = 1000;
	c->camera.exposures_us[1] = 8000;
	c->camera.frames_per_exposure = fpe;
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

/* Writes a complete set for cfg into dir (frames_per_exposure frames each). */
static void write_set(const char *dir, const struct facet_config *cfg, bool darks)
{
	struct facet_frameset_writer *w;
	struct facet_err err = { "" };
	uint16_t px[12];
	int64_t t = 0;

	for (int i = 0; i < 12; i++)
		px[i] = (uint16_t)(100 * i + 7);
	assert_int_equal(facet_frameset_writer_new(dir, 4, 3, 12, &w, &err), 0);
	for (int e = 0; e < cfg->camera.n_exposures; e++) {
		for (int k = 0; darks && k < cfg->camera.frames_per_exposure; k++)
			assert_int_equal(facet_frameset_writer_add(w, NULL, cfg->camera.exposures_us[e], 0,
								   t += 1000, px, &err), 0);
		for (int j = 0; j < cfg->n_lights; j++)
			for (int k = 0; k < cfg->camera.frames_per_exposure; k++)
				assert_int_equal(facet_frameset_writer_add(w, cfg->lights[j].id,
									   cfg->camera.exposures_us[e],
									   1.5, t += 1000, px, &err), 0);
	}
	assert_int_equal(facet_frameset_writer_finish(w, &err), 0);
	facet_frameset_writer_free(w);
}

static void test_writer_round_trip(void **state)
{
	(void)state;
	const char *dir = subdir("rt");
	struct facet_config *cfg = mkcfg(2, 2, true);
	struct facet_frameset *fs;
	struct facet_err err = { "" };
	struct facet_image img;
	char path[600];

	write_set(dir, cfg, true);
	assert_int_equal(facet_frameset_read(dir, &fs, &err), 0);
	assert_int_equal(fs->width, 4);
	assert_int_equal(fs->height, 3);
	assert_int_equal(fs->bit_depth, 12);
	assert_int_equal(fs->n_frames, 2 * (2 + 2 * 2));
	assert_string_equal(fs->frames[0].file, "dark-e1000-0.png");
	assert_string_equal(fs->frames[0].light, "");
	assert_string_equal(fs->frames[1].file, "dark-e1000-1.png");
	assert_string_equal(fs->frames[2].file, "L1-e1000-0.png");
	assert_string_equal(fs->frames[3].file, "L1-e1000-1.png");
	assert_string_equal(fs->frames[3].light, "L1");
	assert_string_equal(fs->frames[6].file, "dark-e8000-0.png");
	assert_true(fs->frames[3].exposure_us == 1000);
	assert_true(fs->frames[3].gain_db == 1.5);
	assert_int_equal(fs->frames[3].timestamp_ns, 4000);
	assert_int_equal(facet_frameset_check_config(fs, cfg, &err), 0);

	/* 12-bit frames are 16-bit PNG with the DN as written */
	snprintf(path, sizeof(path), "%s/L1-e1000-0.png", dir);
	assert_int_equal(facet_image_read(path, &img, &err), 0);
	assert_int_equal(img.type, FACET_SAMPLE_U16);
	assert_int_equal(((uint16_t *)img.data)[11], 1107);
	facet_image_free(&img);

	/* no temporary file is left next to the manifest */
	DIR *d = opendir(dir);
	struct dirent *de;
	while ((de = readdir(d)))
		assert_null(strstr(de->d_name, "tmp"));
	closedir(d);
	facet_frameset_free(fs);
	freecfg(cfg);
}

static void test_writer_8bit_and_checks(void **state)
{
	(void)state;
	const char *dir = subdir("w8");
	struct facet_frameset_writer *w;
	struct facet_err err = { "" };
	struct facet_image img;
	uint16_t px[6] = { 0, 1, 2, 3, 254, 255 };
	char path[600];

	assert_int_equal(facet_frameset_writer_new(dir, 3, 2, 8, &w, &err), 0);
	assert_int_equal(facet_frameset_writer_finish(w, &err), -EINVAL); /* nothing added */
	assert_int_equal(facet_frameset_writer_add(w, "A", 250.5, 0, 0, px, &err), 0);
	/* a light called "dark" must not overwrite the dark frame */
	assert_int_equal(facet_frameset_writer_add(w, "dark", 250.5, 0, 0, px, &err), 0);
	assert_int_equal(facet_frameset_writer_add(w, NULL, 250.5, 0, 0, px, &err), 0);
	const struct facet_frameset *fs = facet_frameset_writer_frameset(w);
	assert_string_equal(fs->frames[0].file, "A-e250.5-0.png");
	assert_string_equal(fs->frames[1].file, "dark-e250.5-0.png");
	assert_string_equal(fs->frames[2].file, "dark-e250.5-1.png");
	px[5] = 256;
	assert_int_equal(facet_frameset_writer_add(w, "A", 250.5, 0, 0, px, &err), -ERANGE);
	assert_non_null(strstr(err.msg, "pixel (2, 1) = 256 exceeds 2^8 - 1"));
	px[5] = 255;
	assert_int_equal(facet_frameset_writer_add(w, "../x", 250.5, 0, 0, px, &err), -EINVAL);
	assert_int_equal(facet_frameset_writer_add(w, "A", 0, 0, 0, px, &err), -EINVAL);
	assert_int_equal(facet_frameset_writer_finish(w, &err), 0);
	facet_frameset_writer_free(w);
	facet_frameset_writer_free(NULL);

	snprintf(path, sizeof(path), "%s/A-e250.5-0.png", dir);
	assert_int_equal(facet_image_read(path, &img, &err), 0);
	assert_int_equal(img.type, FACET_SAMPLE_U8);
	assert_memory_equal(img.data, "\x00\x01\x02\x03\xfe\xff", 6);
	facet_image_free(&img);
}

/* Writes text as dir/frameset.json and expects facet_frameset_read to fail
 * with a message containing needle (and the manifest path). */
static void expect_manifest_error(const char *text, const char *needle)
{
	const char *dir = subdir("bad");
	struct facet_frameset *fs = (void *)1;
	struct facet_err err = { "" };
	char path[600];
	FILE *f;

	snprintf(path, sizeof(path), "%s/frameset.json", dir);
	f = fopen(path, "w");
	fputs(text, f);
	fclose(f);
	assert_true(facet_frameset_read(dir, &fs, &err) < 0);
	assert_null(fs);
	if (!strstr(err.msg, needle) || !strstr(err.msg, path))
		fail_msg("message \"%s\" lacks \"%s\"", err.msg, needle);
}

#define HDR "{\"format\": \"facet-frameset/1\", \"width\": 4, \"height\": 3, \"bit_depth\": 12,\n"
#define GOOD "{\"file\": \"a.png\", \"light\": \"L1\", \"exposure_us\": 1000, \"gain_db\": 0, \"timestamp_ns\": 5}"

static void test_manifest_errors(void **state)
{
	(void)state;
	expect_manifest_error("{\"format\": \"facet-frameset/1\",\n\"width\": 4,,\n}", "frameset.json:2: string or '}' expected");
	expect_manifest_error(HDR "\"frames\": [" GOOD ",\n", "frameset.json:3: ");   /* truncated */
	expect_manifest_error("", "frameset.json:1: ");
	expect_manifest_error("[1, 2]", "must be a JSON object");
	expect_manifest_error("{\"format\": \"facet-frameset/2\"}",
			      "format: \"facet-frameset/2\", expected \"facet-frameset/1\"");
	expect_manifest_error("{\"width\": 4}", "format: missing");
	expect_manifest_error("{\"format\": \"facet-frameset/1\", \"width\": 0}",
			      "width: must be an integer between 1 and 65536");
	expect_manifest_error("{\"format\": \"facet-frameset/1\", \"width\": 4, \"height\": \"3\"}",
			      "height: must be an integer");
	expect_manifest_error("{\"format\": \"facet-frameset/1\", \"width\": 4, \"height\": 3, \"bit_depth\": 17}",
			      "bit_depth: must be an integer between 1 and 16");
	expect_manifest_error(HDR "\"frames\": []}", "frames: must be a non-empty array");
	expect_manifest_error(HDR "\"frames\": {}}", "frames: must be a non-empty array");
	expect_manifest_error(HDR "\"frames\": [" GOOD ", 3]}", "frames[1]: must be an object");
	expect_manifest_error(HDR "\"frames\": [" GOOD ", {\"file\": \"b.png\", \"light\": \"L1\", \"exposure_us\": \"1000\"}]}",
			      "frames[1].exposure_us: must be a number > 0");
	expect_manifest_error(HDR "\"frames\": [{\"file\": \"b.png\", \"light\": \"L1\", \"exposure_us\": -1}]}",
			      "frames[0].exposure_us: must be a number > 0");
	expect_manifest_error(HDR "\"frames\": [{\"file\": \"b.png\", \"light\": \"L1\"}]}",
			      "frames[0].exposure_us: missing");
	expect_manifest_error(HDR "\"frames\": [{\"file\": \"b.png\", \"exposure_us\": 5}]}",
			      "frames[0].light: missing (use null for a dark frame)");
	expect_manifest_error(HDR "\"frames\": [{\"file\": \"b.png\", \"light\": 3, \"exposure_us\": 5}]}",
			      "frames[0].light: must be a light id string or null");
	expect_manifest_error(HDR "\"frames\": [{\"file\": 7, \"light\": null, \"exposure_us\": 5}]}",
			      "frames[0].file: must be a string");
	expect_manifest_error(HDR "\"frames\": [{\"file\": \"../etc/passwd\", \"light\": null, \"exposure_us\": 5}]}",
			      "frames[0].file: must be a plain file name");
	expect_manifest_error(HDR "\"frames\": [{\"file\": \"sub/a.png\", \"light\": null, \"exposure_us\": 5}]}",
			      "frames[0].file: must be a plain file name");
	expect_manifest_error(HDR "\"frames\": [{\"file\": \"a.png\", \"light\": null, \"exposure_us\": 5, \"gain_db\": \"x\"}]}",
			      "frames[0].gain_db: must be a number");
	expect_manifest_error(HDR "\"frames\": [{\"file\": \"a.png\", \"light\": null, \"exposure_us\": 5, \"timestamp_ns\": -1}]}",
			      "frames[0].timestamp_ns: must be an integer >= 0");
	expect_manifest_error(HDR "\"frames\": [{\"file\": \"a.png\", \"light\": null, \"exposure_us\": 5, \"timestamp_ns\": 1.5}]}",
			      "frames[0].timestamp_ns: must be an integer >= 0");
	expect_manifest_error(HDR "\"frames\": [" GOOD ", {\"file\": \"c.png\", \"light\": null, \"exposure_us\": 5}, " GOOD "]}",
			      "frames[2].file: \"a.png\" is already used by frames[0]");
}

static void test_manifest_ok_and_missing(void **state)
{
	(void)state;
	const char *dir = subdir("ok");
	struct facet_frameset *fs;
	struct facet_err err = { "" };
	char path[600];
	FILE *f;

	/* unknown fields are ignored; gain_db and timestamp_ns default to 0 */
	snprintf(path, sizeof(path), "%s/frameset.json", dir);
	f = fopen(path, "w");
	fputs(HDR "\"comment\": \"x\", \"frames\": [{\"file\": \"a.png\", \"light\": null, \"exposure_us\": 12.25, \"extra\": [1]}]}", f);
	fclose(f);
	assert_int_equal(facet_frameset_read(dir, &fs, &err), 0);
	assert_int_equal(fs->n_frames, 1);
	assert_string_equal(fs->frames[0].light, "");
	assert_true(fs->frames[0].exposure_us == 12.25);
	assert_true(fs->frames[0].gain_db == 0);
	assert_int_equal(fs->frames[0].timestamp_ns, 0);
	facet_frameset_free(fs);
	facet_frameset_free(NULL);

	assert_int_equal(facet_frameset_read(subdir("empty"), &fs, &err), -ENOENT);
	assert_non_null(strstr(err.msg, "empty/frameset.json: No such file or directory"));
}

static void expect_check_errno(const struct facet_frameset *fs, const struct facet_config *cfg,
			       int code, const char *needle)
{
	struct facet_err err = { "" };
	assert_int_equal(facet_frameset_check_config(fs, cfg, &err), code);
	if (!strstr(err.msg, needle))
		fail_msg("message \"%s\" lacks \"%s\"", err.msg, needle);
}

static void expect_check_error(const struct facet_frameset *fs, const struct facet_config *cfg,
			       const char *needle)
{
	expect_check_errno(fs, cfg, -EINVAL, needle);
}

static void test_check_config(void **state)
{
	(void)state;
	const char *dir = subdir("chk");
	struct facet_config *cfg = mkcfg(2, 2, true);
	struct facet_frameset *fs;
	struct facet_err err = { "" };

	write_set(dir, cfg, true);
	assert_int_equal(facet_frameset_read(dir, &fs, &err), 0);
	assert_int_equal(facet_frameset_check_config(fs, cfg, &err), 0);

	cfg->camera.frames_per_exposure = 3; /* fewer frames than needed */
	expect_check_error(fs, cfg, "light L1: 2 frame(s) at exposure 1000 us, frames_per_exposure is 3");
	cfg->camera.frames_per_exposure = 2;

	cfg->camera.exposures_us[1] = 4000; /* the set has 8000 us frames */
	expect_check_error(fs, cfg, "exposure_us: 8000 is not in [camera] exposures_us");
	cfg->camera.exposures_us[1] = 8000;

	cfg->camera.n_exposures = 3; /* a bracket value without frames */
	cfg->camera.exposures_us[2] = 20000;
	expect_check_error(fs, cfg, "light L1: 0 frame(s) at exposure 20000 us");
	cfg->camera.n_exposures = 2;

	cfg->camera.width = 5;
	expect_check_error(fs, cfg, "frames are 4x3, [camera] width/height say 5x3");
	cfg->camera.width = 4;
	cfg->camera.bit_depth = 10;
	expect_check_error(fs, cfg, "bit_depth: 12, [camera] bit_depth is 10");
	cfg->camera.bit_depth = 12;

	snprintf(cfg->lights[1].id, sizeof(cfg->lights[1].id), "X9"); /* L2 frames unknown */
	expect_check_error(fs, cfg, ".light: \"L2\" is not a [light] of the configuration");
	facet_frameset_free(fs);
	freecfg(cfg);

	/* a configured light with no frames at all */
	cfg = mkcfg(3, 1, false);
	struct facet_config *two = mkcfg(2, 1, false);
	write_set(subdir("chk3"), two, false);
	assert_int_equal(facet_frameset_read(subdir("chk3"), &fs, &err), 0);
	expect_check_error(fs, cfg, "light L3: no frames in the frame set");
	/* dark frames required but absent */
	two->acquisition.dark_frames = true;
	expect_check_error(fs, two, "no dark frame at exposure 1000 us");
	facet_frameset_free(fs);
	freecfg(cfg);
	freecfg(two);
}

/* Issue 14: every file the manifest names is checked (lit frames beyond
 * frames_per_exposure too), symbolic links, FIFOs and directories refused
 * with their own words; frame files open through the set's directory. */
static void test_hostile_files(void **state)
{
	(void)state;
	const char *dir = subdir("hostile");
	struct facet_config *cfg = mkcfg(2, 2, true);
	struct facet_frameset *fs;
	struct facet_err err = { "" };
	char path[1024], target[1100], name[256];
	float px[12];

	write_set(dir, cfg, true);
	assert_int_equal(facet_frameset_read(dir, &fs, &err), 0);
	assert_true(fs->dir_fd >= 0);
	cfg->camera.frames_per_exposure = 1;   /* the set's second frames are extra */
	assert_int_equal(facet_frameset_check_config(fs, cfg, &err), 0);
	/* frames[] order: dark x2, L1 x2, L2 x2 per exposure; L1-e1000-1 is index 3 */
	snprintf(name, sizeof(name), "%s", fs->frames[3].file);
	assert_string_equal(name, "L1-e1000-1.png");
	snprintf(path, sizeof(path), "%s/%s", dir, name);
	snprintf(target, sizeof(target), "%s.keep", path);
	assert_int_equal(rename(path, target), 0);
	expect_check_errno(fs, cfg, -ENOENT, "L1-e1000-1.png: No such file or directory (frames[3])");
	assert_int_equal(symlink(target, path), 0);
	expect_check_errno(fs, cfg, -ELOOP, "L1-e1000-1.png: is a symbolic link");
	assert_int_equal(facet_frameset_read_frame_f32(fs, 3, px, &err), -ELOOP);
	assert_non_null(strstr(err.msg, "L1-e1000-1.png: is a symbolic link"));
	unlink(path);
	assert_int_equal(mkfifo(path, 0600), 0);
	expect_check_errno(fs, cfg, -EINVAL, "L1-e1000-1.png: a FIFO, not an image file (frames[3])");
	assert_int_equal(facet_frameset_read_frame_f32(fs, 3, px, &err), -EINVAL);   /* no hang */
	assert_non_null(strstr(err.msg, "L1-e1000-1.png: a FIFO, not a regular file"));
	unlink(path);
	assert_int_equal(mkdir(path, 0700), 0);
	expect_check_errno(fs, cfg, -EISDIR, "L1-e1000-1.png: a directory, not an image file (frames[3])");
	rmdir(path);
	assert_int_equal(rename(target, path), 0);
	assert_int_equal(facet_frameset_check_config(fs, cfg, &err), 0);
	assert_int_equal(facet_frameset_read_frame_f32(fs, 3, px, &err), 0);
	assert_true(px[11] == 100 * 11 + 7);
	facet_frameset_free(fs);
	freecfg(cfg);
}

/* Issue 14 D9: a manifest above the limit is refused from its size. */
static void test_hostile_manifest_size(void **state)
{
	(void)state;
	const char *dir = subdir("big");
	struct facet_frameset *fs;
	struct facet_err err = { "" };
	char path[600], want[128];
	FILE *f;

	snprintf(path, sizeof(path), "%s/frameset.json", dir);
	f = fopen(path, "w");
	assert_non_null(f);
	assert_int_equal(fseek(f, FACET_FRAMESET_MANIFEST_MAX, SEEK_SET), 0);   /* sparse */
	fputc('}', f);
	fclose(f);
	assert_int_equal(facet_frameset_read(dir, &fs, &err), -EFBIG);
	snprintf(want, sizeof(want), "big/frameset.json: %d bytes, more than the %d-byte limit",
		 FACET_FRAMESET_MANIFEST_MAX + 1, FACET_FRAMESET_MANIFEST_MAX);
	if (!strstr(err.msg, want))
		fail_msg("message \"%s\" lacks \"%s\"", err.msg, want);
	/* a plain name with ".." inside is fine; "." and ".." are not */
	f = fopen(path, "w");
	fputs(HDR "\"frames\": [{\"file\": \"a..b.png\", \"light\": null, \"exposure_us\": 5}]}", f);
	fclose(f);
	assert_int_equal(facet_frameset_read(dir, &fs, &err), 0);
	assert_string_equal(fs->frames[0].file, "a..b.png");
	facet_frameset_free(fs);
	f = fopen(path, "w");
	fputs(HDR "\"frames\": [{\"file\": \"..\", \"light\": null, \"exposure_us\": 5}]}", f);
	fclose(f);
	assert_int_equal(facet_frameset_read(dir, &fs, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "frames[0].file: must be a plain file name"));
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_writer_round_trip),
		cmocka_unit_test(test_writer_8bit_and_checks),
		cmocka_unit_test(test_manifest_errors),
		cmocka_unit_test(test_manifest_ok_and_missing),
		cmocka_unit_test(test_check_config),
		cmocka_unit_test(test_hostile_files),
		cmocka_unit_test(test_hostile_manifest_size),
	};
	return cmocka_run_group_tests(tests, facet_test_tmpdir_setup, facet_test_tmpdir_teardown);
}
