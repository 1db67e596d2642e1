/* facet.conf parser: defaults, examples, round trip through the dump,
 * relative paths, every error class, and the malformed corpus in
 * tests/config-bad/ (each file names the error it must produce first:
 * "# expect: LINE: field"). Run from the repository root. */
#include <dirent.h>
#include <errno.h>
#include <limits.h>
#include <locale.h>
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmocka.h>

#include "config/config.h"
#include "config/keys.h" /* the key table, to check docs/config.md against it */

#define CORPUS "tests/config-bad"

/* cmocka 1.1 has no assert_double_equal: |a - b| <= tol, values shown. */
#define assert_double_equal(a, b, tol) check_near((a), (b), (tol), #a, __FILE__, __LINE__)

static void check_near(double a, double b, double tol, const char *what, const char *file, int line)
{
	if (!(fabs(a - b) <= tol)) {
		print_error("%s:%d: %s = %.17g, want %.17g (tol %g)\n", file, line, what, a, b, tol);
		fail();
	}
}

static char tmpdir[PATH_MAX];

/* A valid config with only the required keys (and 4 lights, since
 * min_samples defaults to 4). */
static const char *const minimal =
	"[camera]\n"
	"driver = replay\n"
	"device = frames\n"
	"width = 640\n"
	"height = 480\n"
	"bit_depth = 12\n"
	"exposures_us = 1000\n"
	"fx = 1200\n"
	"fy = 1100\n"
	"cx = 319.5\n"
	"cy = 239.5\n"
	"f_number = 4\n"
	"position = 0, 0, 300\n"
	"look_at = 0, 0, 0\n"
	"up = 0, 1, 0\n"
	"[light A]\nposition = 100, 0, 100\n"
	"[light B]\nposition = 0, 100, 100\n"
	"[light C]\nposition = -100, 0, 100\n"
	"[light D]\ndirection = 0, -3, 4\n";

static struct facet_config *load_ok(const char *text, const char *dir)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	int r = facet_config_load_string(text, "test.conf", dir, &cfg, &errs);

	for (size_t i = 0; i < errs.n; i++)
		print_error("unexpected: %s\n", errs.lines[i]);
	assert_int_equal(r, 0);
	assert_int_equal(errs.n, 0);
	assert_non_null(cfg);
	facet_config_errors_free(&errs);
	return cfg;
}

/* Loads text that must fail; returns the error list (caller frees). */
static struct facet_config_errors load_bad(const char *text)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = (struct facet_config *)&errs; /* must be reset to NULL */
	int r = facet_config_load_string(text, "bad.conf", "/base", &cfg, &errs);

	assert_int_equal(r, -EINVAL);
	assert_null(cfg);
	assert_true(errs.n > 0);
	return errs;
}

/* text with the first occurrence of old replaced by new */
static char *replaced(const char *text, const char *old, const char *new)
{
	const char *at = strstr(text, old);
	char *out;

	assert_non_null(at);
	assert_true(asprintf(&out, "%.*s%s%s", (int)(at - text), text, new, at + strlen(old)) > 0);
	return out;
}

static void expect_single_error(const char *text, const char *want)
{
	struct facet_config_errors errs = load_bad(text);

	if (errs.n != 1 || strcmp(errs.lines[0], want)) {
		for (size_t i = 0; i < errs.n; i++)
			print_error("got: %s\n", errs.lines[i]);
		print_error("want: %s\n", want);
		fail();
	}
	facet_config_errors_free(&errs);
}

/* ---- defaults ---------------------------------------------------------- */

static void check_extension_defaults(const struct facet_config *c)
{
	assert_double_equal(c->camera.read_noise_dn, 2, 0);
	assert_double_equal(c->camera.electrons_per_dn, 1, 0);
	assert_int_equal(c->camera.timeout_ms, 2000);
	assert_int_equal(c->acquisition.max_retries, 3);
	assert_int_equal(c->fit.threads, 0);
	assert_int_equal(c->output.keep_last, 0);
	assert_true(c->output.max_bytes == 0);
	assert_string_equal(c->daemon.socket_group, "");
	assert_int_equal(c->daemon.socket_mode, 0660);
	assert_int_equal(c->daemon.lights_timeout_s, 60);
}

static void check_spec_defaults(const struct facet_config *c)
{
	assert_int_equal(c->camera.pixel_format, FACET_PIXFMT_MONO16);
	assert_double_equal(c->camera.black_level, 0, 0);
	assert_double_equal(c->camera.gain_db, 0, 0);
	assert_int_equal(c->camera.frames_per_exposure, 1);
	for (int i = 0; i < 5; i++)
		assert_double_equal(c->camera.distortion[i], 0, 0);
	assert_int_equal(c->camera.projection, FACET_PROJ_PERSPECTIVE);
	assert_double_equal(c->sample.refractive_index, 1.5, 0);
	assert_double_equal(c->sample.extinction, 0, 0);
	assert_false(c->sample.has_roi);
	assert_string_equal(c->sample.mask, "");
	assert_int_equal(c->acquisition.settle_ms, 20);
	assert_true(c->acquisition.dark_frames);
	assert_double_equal(c->fit.sigma_min_deg, 0.2, 0);
	assert_double_equal(c->fit.sigma_max_deg, 30, 0);
	assert_int_equal(c->fit.min_samples, 4);
	assert_false(c->fit.fit_normals);
	assert_true(c->output.save_frames);
	assert_string_equal(c->output.directory, "/var/lib/facet/measurements");
	assert_string_equal(c->daemon.socket, "/run/facet/facetd.sock");
	check_extension_defaults(c);
}

static void test_defaults_in_code(void **state)
{
	struct facet_config c;

	(void)state;
	memset(&c, 0x5a, sizeof(c));
	facet_config_defaults(&c);
	check_spec_defaults(&c);
	assert_int_equal(c.n_lights, 0);
	assert_null(c.lights);
	assert_int_equal(c.camera.bit_depth, 12);
	assert_double_equal(c.camera.saturation, 4095, 0);
	assert_int_equal(c.acquisition.light_driver, FACET_LIGHTS_SIM);
	assert_int_equal(c.camera.pose, FACET_POSE_LOOKAT);
	assert_string_equal(c.path, "");
}

/* Every default in the table is a valid value of its key, and the keys
 * without one are exactly those whose default is derived or absent. */
static void test_table_defaults_parse(void **state)
{
	static const char *const no_default[] = {
		"camera.saturation", "camera.rvec", "camera.tvec", "sample.roi", "light.position",
		"light.direction", "light.aim", "acquisition.light_driver",
	};
	struct facet_config scratch;
	struct facet_light_cfg light;
	char why[256], name[64];

	(void)state;
	for (size_t i = 0; i < facet_cfg_n_keys; i++) {
		const struct cfg_key *k = &facet_cfg_keys[i];
		void *base = k->group == G_LIGHT ? (void *)&light : (void *)&scratch;
		snprintf(name, sizeof(name), "%s.%s", facet_cfg_group_name(k->group), k->name);
		if (!k->def) {
			bool listed = false;
			for (size_t j = 0; j < sizeof(no_default) / sizeof(no_default[0]); j++)
				listed |= !strcmp(no_default[j], name);
			if (!listed) {
				print_error("%s has no default\n", name);
				fail();
			}
			continue;
		}
		if (facet_cfg_parse_value(k, base, k->def, why, sizeof(why)) != 0) {
			print_error("default of %s: %s\n", name, why);
			fail();
		}
	}
}

static void test_defaults_of_minimal_file(void **state)
{
	struct facet_config *c = load_ok(minimal, "/base");

	(void)state;
	check_spec_defaults(c);
	/* derived: 2^12 - 1; sim lights with the replay camera */
	assert_double_equal(c->camera.saturation, 4095, 0);
	assert_int_equal(c->acquisition.light_driver, FACET_LIGHTS_SIM);
	assert_int_equal(c->camera.n_exposures, 1);
	assert_double_equal(c->camera.exposures_us[0], 1000, 0);
	assert_double_equal(c->camera.fy, 1100, 0);
	assert_int_equal(c->camera.pose, FACET_POSE_LOOKAT);
	assert_int_equal(c->n_lights, 4);
	assert_string_equal(c->lights[0].id, "A");
	assert_int_equal(c->lights[0].line_no, 16);
	assert_double_equal(c->lights[0].intensity, 1, 0);
	assert_double_equal(c->lights[0].emission_exponent, 0, 0);
	assert_false(c->lights[0].active_low);
	assert_false(c->lights[0].distant);
	assert_false(c->lights[0].has_aim);
	/* direction 0, -3, 4 is normalised to 0, -0.6, 0.8 */
	assert_true(c->lights[3].distant);
	assert_double_equal(c->lights[3].direction[0], 0, 1e-15);
	assert_double_equal(c->lights[3].direction[1], -0.6, 1e-15);
	assert_double_equal(c->lights[3].direction[2], 0.8, 1e-15);
	assert_int_equal(facet_config_light_index(c, "C"), 2);
	assert_int_equal(facet_config_light_index(c, "E"), -1);
	assert_int_equal(facet_config_light_index(c, NULL), -1);
	facet_config_free(c);
}

static void test_derived_defaults(void **state)
{
	char *t1 = replaced(minimal, "bit_depth = 12", "bit_depth = 10");
	char *t2 = replaced(minimal, "driver = replay", "driver = aravis");
	struct facet_config *c;

	(void)state;
	c = load_ok(t1, "/");
	assert_double_equal(c->camera.saturation, 1023, 0);
	facet_config_free(c);
	/* not replay: gpiod is the default, and it needs chip and line */
	struct facet_config_errors errs = load_bad(t2);
	assert_int_equal(errs.n, 4);
	assert_string_equal(errs.lines[0],
			    "bad.conf:16: light.A.gpio_chip: required with light_driver = gpiod");
	facet_config_errors_free(&errs);
	free(t1);
	free(t2);
}

/* ---- examples and the dump --------------------------------------------- */

static struct facet_config *load_file_ok(const char *path)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	int r = facet_config_load(path, &cfg, &errs);

	for (size_t i = 0; i < errs.n; i++)
		print_error("unexpected: %s\n", errs.lines[i]);
	assert_int_equal(r, 0);
	facet_config_errors_free(&errs);
	return cfg;
}

/* dump -> file -> load must give an equal configuration, and dumping that
 * again the same text. */
static void check_round_trip(const struct facet_config *cfg)
{
	char path[PATH_MAX + 32], *text1 = NULL, *text2 = NULL;
	size_t len1 = 0, len2 = 0;
	FILE *f, *m;
	struct facet_config *back;

	snprintf(path, sizeof(path), "%s/dump.conf", tmpdir);
	f = fopen(path, "we");
	assert_non_null(f);
	assert_int_equal(facet_config_dump(cfg, f), 0);
	assert_int_equal(fclose(f), 0);
	back = load_file_ok(path);
	assert_true(facet_config_equal(cfg, back));
	m = open_memstream(&text1, &len1);
	assert_int_equal(facet_config_dump(cfg, m), 0);
	fclose(m);
	m = open_memstream(&text2, &len2);
	assert_int_equal(facet_config_dump(back, m), 0);
	fclose(m);
	/* identical after the "# loaded from" comment line */
	assert_string_equal(strstr(text1, "\n[camera]"), strstr(text2, "\n[camera]"));
	free(text1);
	free(text2);
	facet_config_free(back);
	unlink(path);
}

static void test_example_replay(void **state)
{
	struct facet_config *c = load_file_ok("config/examples/replay.conf");
	char cwd[PATH_MAX], want[PATH_MAX + 64];

	(void)state;
	assert_non_null(getcwd(cwd, sizeof(cwd)));
	snprintf(want, sizeof(want), "%s/config/examples/frames", cwd);
	assert_string_equal(c->camera.device, want);
	/* Absolute in the example: it is installed as /etc/facet/facet.conf. */
	assert_string_equal(c->output.directory, "/var/lib/facet/measurements");
	snprintf(want, sizeof(want), "%s/config/examples", cwd);
	assert_string_equal(c->dir, want);
	assert_string_equal(c->path, "config/examples/replay.conf");
	assert_string_equal(c->camera.driver, "replay");
	assert_int_equal(c->n_lights, 40);
	assert_int_equal(c->camera.n_exposures, 2);
	assert_double_equal(c->camera.exposures_us[1], 8000, 0);
	assert_int_equal(c->acquisition.light_driver, FACET_LIGHTS_SIM);
	check_round_trip(c);
	facet_config_free(c);
}

static void test_example_v4l2(void **state)
{
	struct facet_config *c = load_file_ok("config/examples/v4l2-webcam.conf");

	(void)state;
	assert_string_equal(c->camera.driver, "v4l2");
	assert_string_equal(c->camera.device, "/dev/video0");
	assert_int_equal(c->n_lights, 4);
	assert_int_equal(c->acquisition.light_driver, FACET_LIGHTS_GPIOD);
	for (int i = 0; i < 4; i++)
		assert_string_equal(c->lights[i].gpio_chip, "gpiochip0");
	assert_string_equal(c->lights[1].gpio_line, "27");
	assert_int_equal(c->camera.pixel_format, FACET_PIXFMT_MONO8);
	assert_double_equal(c->camera.saturation, 250, 0);
	assert_true(c->sample.has_roi);
	assert_int_equal(c->sample.roi[2], 400);
	assert_double_equal(c->camera.distortion[4], 0.1, 0);
	check_round_trip(c);
	facet_config_free(c);
}

static void test_example_gige(void **state)
{
	struct facet_config *c = load_file_ok("config/examples/gige-16.conf");

	(void)state;
	assert_string_equal(c->camera.driver, "aravis");
	assert_int_equal(c->n_lights, 16);
	assert_int_equal(c->camera.pose, FACET_POSE_RVEC);
	assert_double_equal(c->camera.rvec[0], 3.141592653589793, 0);
	assert_double_equal(c->camera.tvec[2], 400, 0);
	assert_int_equal(c->camera.n_exposures, 3);
	assert_true(c->lights[15].has_aim);
	assert_string_equal(c->lights[15].gpio_line, "LED16");
	assert_true(c->output.max_bytes == 50000000000LL);
	assert_int_equal(c->sample.mask[0], '/');
	assert_non_null(strstr(c->sample.mask, "/config/examples/masks/sample.png"));
	check_round_trip(c);
	facet_config_free(c);
}

/* Every key set to a value other than its default. */
static const char *const everything =
	"[camera]\n"
	"driver = libcamera\n"
	"device = /base/cam 1\n"
	"width = 1000\nheight = 800\npixel_format = bayer_rggb16\nbit_depth = 14\n"
	"black_level = 64.25\nsaturation = 16000\n"
	"exposures_us = 1, 2.5, 3, 4, 5, 6, 7, 1e6\n"
	"gain_db = -3.5\nframes_per_exposure = 7\nread_noise_dn = 3.3\nelectrons_per_dn = 0.37\n"
	"timeout_ms = 12345\nfx = 1234.5678901234567\nfy = 0.1\ncx = -5\ncy = 1e-300\n"
	"distortion = -0.1, 0.2, -0.003, 0.004, 0.1234567890123456789\n"
	"f_number = 2.8\nprojection = orthographic\npixel_mm = 0.0123\n"
	"rvec = 0.1, -0.2, 3\ntvec = 1, 2, 500\n"
	"[sample]\nrefractive_index = 0.27\nextinction = 3.41\nroi = 1, 2, 998, 797\n"
	"mask = /m/mask.png\nid = wafer-7 batch#3\n"
	"[light first.one]\nposition = 1, 2, 3\nintensity = 0.5\nemission_exponent = 1.5\n"
	"aim = 0.5, 0.5, 0\ngpio_chip = /dev/gpiochip3\ngpio_line = LED_A\nactive_low = yes\n"
	"[light second_2]\ndirection = 1, 1, 1\nintensity = 2\ngpio_chip = pca9555\ngpio_line = 0\n"
	"[light x-3]\nposition = 3, 2, 1\ngpio_chip = pca9555\ngpio_line = 1\n"
	"[acquisition]\nlight_driver = gpiod\nsettle_ms = 0\ndark_frames = off\nmax_retries = 9\n"
	"[fit]\nsigma_min_deg = 1e-3\nsigma_max_deg = 89.5\nmin_samples = 3\nfit_normals = 1\nthreads = 2\n"
	"[output]\ndirectory = /data/m\nsave_frames = no\nkeep_last = 12\nmax_bytes = 9000000000000000000\n"
	"[daemon]\nsocket = /tmp/s.sock\nsocket_group = lab\nsocket_mode = 0600\nlights_timeout_s = 1\n";

static void test_every_key(void **state)
{
	struct facet_config *c = load_ok(everything, "/base");

	(void)state;
	assert_int_equal(c->camera.n_exposures, 8);
	assert_double_equal(c->camera.exposures_us[7], 1e6, 0);
	assert_int_equal(c->camera.pixel_format, FACET_PIXFMT_BAYER_RGGB16);
	assert_int_equal(c->camera.projection, FACET_PROJ_ORTHOGRAPHIC);
	assert_double_equal(c->camera.cy, 1e-300, 0);
	assert_string_equal(c->camera.device, "/base/cam 1");
	assert_string_equal(c->sample.id, "wafer-7 batch#3"); /* '#' not after a blank */
	assert_true(c->lights[0].active_low);
	assert_true(c->lights[0].has_aim);
	assert_true(c->lights[1].distant);
	assert_double_equal(c->lights[1].direction[0], 1 / sqrt(3), 1e-15);
	assert_false(c->acquisition.dark_frames);
	assert_true(c->fit.fit_normals);
	assert_true(c->output.max_bytes == 9000000000000000000LL);
	assert_int_equal(c->daemon.socket_mode, 0600);
	assert_int_equal(c->acquisition.light_driver, FACET_LIGHTS_GPIOD);
	check_round_trip(c);

	struct facet_config *d = facet_config_dup(c);
	assert_non_null(d);
	assert_true(d->lights != c->lights);
	assert_true(facet_config_equal(c, d));
	d->lights[2].intensity = 1.0000000000000002;
	assert_false(facet_config_equal(c, d));
	d->lights[2].intensity = c->lights[2].intensity;
	d->camera.cy = 0;
	assert_false(facet_config_equal(c, d));
	facet_config_free(d);
	facet_config_free(c);
	facet_config_free(NULL);
}

static void test_dump_locale_and_unwritable(void **state)
{
	struct facet_config *c = load_ok(minimal, "/base");
	char *text = NULL;
	size_t len = 0;
	FILE *m;

	(void)state;
	/* a decimal-comma locale must not leak into the file */
	if (setlocale(LC_NUMERIC, "de_DE.UTF-8") || setlocale(LC_NUMERIC, "fr_FR.UTF-8")) {
		m = open_memstream(&text, &len);
		assert_int_equal(facet_config_dump(c, m), 0);
		fclose(m);
		assert_non_null(strstr(text, "cx = 319.5\n"));
		free(text);
		setlocale(LC_NUMERIC, "C");
	}
	/* a string the file syntax cannot carry is refused, not mangled */
	snprintf(c->sample.id, sizeof(c->sample.id), "a #b");
	m = open_memstream(&text, &len);
	assert_int_equal(facet_config_dump(c, m), -EINVAL);
	fclose(m);
	free(text);
	facet_config_free(c);
}

/* ---- paths ------------------------------------------------------------- */

static void test_relative_paths(void **state)
{
	char *t1 = replaced(minimal, "device = frames", "device = ../sets/./one//");
	char *t2 = NULL;
	struct facet_config *c;

	(void)state;
	assert_true(asprintf(&t2, "%s[sample]\nmask = m.png\n[output]\ndirectory = out\n"
			     "[daemon]\nsocket = rel.sock\n", t1) > 0);
	c = load_ok(t2, "/lab/bench/conf");
	assert_string_equal(c->camera.device, "/lab/bench/sets/one");
	assert_string_equal(c->sample.mask, "/lab/bench/conf/m.png");
	assert_string_equal(c->output.directory, "/lab/bench/conf/out");
	assert_string_equal(c->daemon.socket, "rel.sock"); /* used as given */
	assert_string_equal(c->dir, "/lab/bench/conf");
	facet_config_free(c);

	/* v4l2 devices and camera ids are not paths */
	free(t1);
	t1 = replaced(minimal, "driver = replay\ndevice = frames", "driver = v4l2\ndevice = video0");
	free(t2);
	assert_true(asprintf(&t2, "%s[acquisition]\nlight_driver = sim\n", t1) > 0);
	c = load_ok(t2, "/x");
	assert_string_equal(c->camera.device, "video0");
	facet_config_free(c);

	/* absolute paths are kept; a relative dir is made absolute */
	c = load_ok(minimal, "sub");
	assert_int_equal(c->dir[0], '/');
	assert_non_null(strstr(c->camera.device, "/sub/frames"));
	facet_config_free(c);
	free(t1);
	free(t2);
}

/* ---- error classes ----------------------------------------------------- */

static void test_missing_file(void **state)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *c = NULL;
	char path[PATH_MAX + 32];

	(void)state;
	snprintf(path, sizeof(path), "%s/none.conf", tmpdir);
	assert_int_equal(facet_config_load(path, &c, &errs), -ENOENT);
	assert_null(c);
	assert_int_equal(errs.n, 1);
	char want[PATH_MAX + 80];
	snprintf(want, sizeof(want), "%s: cannot open: No such file or directory", path);
	assert_string_equal(errs.lines[0], want);
	facet_config_errors_free(&errs);

	assert_int_equal(facet_config_load(tmpdir, &c, &errs), -EISDIR);
	assert_int_equal(errs.n, 1);
	assert_non_null(strstr(errs.lines[0], ": cannot open: Is a directory"));
	facet_config_errors_free(&errs);
	/* a device that never ends is refused before reading */
	assert_int_equal(facet_config_load("/dev/zero", &c, &errs), -EINVAL);
	assert_string_equal(errs.lines[0], "/dev/zero: cannot open: not a regular file");
	facet_config_errors_free(&errs);
	/* errs may be NULL */
	assert_int_equal(facet_config_load(path, &c, NULL), -ENOENT);
}

static void test_duplicate_and_unknown(void **state)
{
	char *t1 = replaced(minimal, "height = 480\n", "height = 480\nheight = 480\n");
	char *t2 = replaced(minimal, "cy = 239.5\n", "cy = 239.5\nframes_per_exposur = 3\nfocal = 3\n");
	char *t3 = replaced(minimal, "[light B]", "[lamp B]");
	char *t4 = replaced(minimal, "[light C]\nposition = -100, 0, 100\n",
			    "[light C]\nposition = -100, 0, 100\nposition = 1, 1, 1\n");
	char *t5 = replaced(minimal, "[light D]", "[light A]");

	(void)state;
	expect_single_error(t1, "bad.conf:6: camera.height: duplicate key (first at line 5)");
	struct facet_config_errors e = load_bad(t2);
	assert_int_equal(e.n, 2);
	assert_string_equal(e.lines[0], "bad.conf:12: camera.frames_per_exposur: unknown key "
					"(did you mean 'frames_per_exposure'?)");
	assert_string_equal(e.lines[1], "bad.conf:13: camera.focal: unknown key");
	facet_config_errors_free(&e);
	/* the unknown group's keys are skipped, not reported one by one */
	e = load_bad(t3);
	assert_string_equal(e.lines[0], "bad.conf:18: lamp B: unknown group (expected camera, sample, "
					"light NAME, acquisition, fit, output, daemon, http, mqtt)");
	assert_int_equal(e.n, 2); /* and min_samples = 4 now exceeds 3 lights */
	assert_non_null(strstr(e.lines[1], "fit.min_samples"));
	facet_config_errors_free(&e);
	expect_single_error(t4, "bad.conf:22: light.C.position: duplicate key (first at line 21)");
	e = load_bad(t5);
	assert_string_equal(e.lines[0], "bad.conf:22: light.A: duplicate light (first at line 16)");
	facet_config_errors_free(&e);
	free(t1);
	free(t2);
	free(t3);
	free(t4);
	free(t5);
}

static void test_bounds_messages(void **state)
{
	char *t1 = replaced(minimal, "width = 640", "width = 65536");
	char *t2 = replaced(minimal, "f_number = 4", "f_number = 0");
	char *t3 = replaced(minimal, "exposures_us = 1000", "exposures_us = 1000, 2000, 1000");
	char *t4 = replaced(minimal, "look_at = 0, 0, 0", "look_at = 0, 0");

	(void)state;
	expect_single_error(t1, "bad.conf:4: camera.width: must be between 1 and 65535 (got '65536')");
	expect_single_error(t2, "bad.conf:12: camera.f_number: must be > 0 and <= 1000 (got '0')");
	expect_single_error(t3, "bad.conf:7: camera.exposures_us: values must be distinct (1000 appears twice)");
	expect_single_error(t4, "bad.conf:14: camera.look_at: expects 3 comma-separated values, got 2");
	free(t1);
	free(t2);
	free(t3);
	free(t4);
}

static void test_many_errors_one_pass(void **state)
{
	/* 20 bad values in one file: all 20 reported, in order */
	char *text = strdup(minimal), *next;
	struct facet_config_errors e;

	(void)state;
	for (int i = 0; i < 20; i++) {
		assert_true(asprintf(&next, "%s[light Z%d]\nposition = 1, 2, 3\nintensity = -%d\n",
				     text, i, i + 1) > 0);
		free(text);
		text = next;
	}
	e = load_bad(text);
	assert_int_equal(e.n, 20);
	for (int i = 0; i < 20; i++) {
		char want[128];
		snprintf(want, sizeof(want), "bad.conf:%d: light.Z%d.intensity: must be > 0", 26 + 3 * i, i);
		assert_memory_equal(e.lines[i], want, strlen(want));
	}
	facet_config_errors_free(&e);
	free(text);
}

static void test_syntax_and_lines(void **state)
{
	/* CRLF line ends, a BOM, inline comments, indentation, blank lines */
	char *text = NULL, *crlf;
	struct facet_config *c;

	(void)state;
	assert_true(asprintf(&text, "\xEF\xBB\xBF# comment\n; also a comment\n\n%s"
			     "[sample]\n   id = s#1   # inline comment\n\trefractive_index = 1.25 ; another\n",
			     minimal) > 0);
	crlf = malloc(2 * strlen(text) + 1);
	assert_non_null(crlf);
	char *o = crlf;
	for (const char *s = text; *s; s++) {
		if (*s == '\n')
			*o++ = '\r';
		*o++ = *s;
	}
	*o = 0;
	c = load_ok(crlf, "/");
	assert_string_equal(c->sample.id, "s#1");
	assert_double_equal(c->sample.refractive_index, 1.25, 0);
	assert_int_equal(c->lights[0].line_no, 19);
	facet_config_errors_free(NULL);
	facet_config_free(c);
	free(crlf);
	free(text);
}

/* Binary junk and a line of 100 kB: one clear error each, no hang. */
static void test_not_a_config(void **state)
{
	char path[PATH_MAX + 32];
	struct facet_config_errors errs = { 0 };
	struct facet_config *c = NULL;
	FILE *f;

	(void)state;
	snprintf(path, sizeof(path), "%s/junk.conf", tmpdir);
	f = fopen(path, "we");
	assert_non_null(f);
	fputs("[camera]\n", f);
	fputc(0, f);
	fputs("\x01\x02\n", f);
	for (int i = 0; i < 100000; i++)
		fputc('x', f);
	fputs("\n", f);
	fclose(f);
	assert_int_equal(facet_config_load(path, &c, &errs), -EINVAL);
	assert_true(errs.n >= 2);
	assert_non_null(strstr(errs.lines[0], ":2: syntax: line contains a NUL byte"));
	assert_non_null(strstr(errs.lines[1], ":3: syntax: line longer than 65536 bytes"));
	facet_config_errors_free(&errs);
	unlink(path);
}

static void test_long_lines(void **state)
{
	/* longer than inih's line buffer (200) and its 50-byte names */
	char dir[1200], id[FACET_ID_MAX], *text;
	struct facet_config *c;

	(void)state;
	memset(dir, 'd', sizeof(dir) - 1);
	dir[0] = '/';
	dir[sizeof(dir) - 1] = 0;
	memset(id, 'L', sizeof(id) - 1);
	id[sizeof(id) - 1] = 0;
	assert_true(asprintf(&text, "%s[light %s]\nposition = 1, 1, 1\n[output]\ndirectory = %s\n",
			     minimal, id, dir) > 0);
	c = load_ok(text, "/");
	assert_string_equal(c->output.directory, dir);
	assert_string_equal(c->lights[4].id, id);
	check_round_trip(c);
	facet_config_free(c);
	free(text);
}

/* ---- the corpus -------------------------------------------------------- */

/* "# expect: LINE: field" lines at the top of the file. */
#define WANT_MAX 600

static size_t read_expectations(const char *path, char want[][WANT_MAX], size_t max)
{
	FILE *f = fopen(path, "re");
	char line[256];
	size_t n = 0;

	assert_non_null(f);
	while (n < max && fgets(line, sizeof(line), f) && !strncmp(line, "# expect: ", 10)) {
		line[strcspn(line, "\n")] = 0;
		int w = snprintf(want[n++], WANT_MAX, "%.300s:%.200s:", path, line + 10);
		assert_true(w > 0 && w < WANT_MAX);
	}
	fclose(f);
	return n;
}

static void check_corpus_file(const char *path, size_t *n_files)
{
	char want[16][WANT_MAX];
	size_t n_want = read_expectations(path, want, 16);
	struct facet_config_errors errs = { 0 };
	struct facet_config *c = NULL;
	int r = facet_config_load(path, &c, &errs);

	if (n_want == 0) {
		print_error("%s: no '# expect:' line\n", path);
		fail();
	}
	if (r != -EINVAL || c || errs.n < n_want) {
		print_error("%s: r=%d, %zu errors, wanted %zu\n", path, r, errs.n, n_want);
		fail();
	}
	for (size_t i = 0; i < n_want; i++) {
		if (strncmp(errs.lines[i], want[i], strlen(want[i]))) {
			print_error("%s: error %zu is '%s', want '%s ...'\n", path, i, errs.lines[i], want[i]);
			fail();
		}
	}
	/* several expectations: exactly those, nothing more */
	if (n_want > 1)
		assert_int_equal(errs.n, n_want);
	facet_config_errors_free(&errs);
	(*n_files)++;
}

static void test_corpus(void **state)
{
	DIR *d = opendir(CORPUS);
	struct dirent *de;
	size_t n = 0;

	(void)state;
	assert_non_null(d);
	while ((de = readdir(d))) {
		char path[300];
		size_t len = strlen(de->d_name);
		if (len < 6 || strcmp(de->d_name + len - 5, ".conf"))
			continue;
		if (len > 200)
			continue;
		snprintf(path, sizeof(path), "%s/%.200s", CORPUS, de->d_name);
		check_corpus_file(path, &n);
	}
	closedir(d);
	assert_true(n >= 35);
	print_message("config-bad corpus: %zu files rejected as expected\n", n);
}

static void test_corpus_base_is_valid(void **state)
{
	/* The corpus is built from one valid base: with the "mutation" undone
	 * a file must load, which shows each file has exactly its one problem.
	 * Checked here on the base itself (the first lines of every file name
	 * what was changed). */
	const char *base = "tests/config-bad/unknown-key.conf";
	FILE *f = fopen(base, "re");
	char buf[8192];
	size_t n;

	(void)state;
	assert_non_null(f);
	n = fread(buf, 1, sizeof(buf) - 1, f);
	fclose(f);
	buf[n] = 0;
	char *fixed = replaced(buf, "widht =", "width =");
	struct facet_config *c = load_ok(fixed, "/");
	facet_config_free(c);
	free(fixed);
}


/* ---- robustness -------------------------------------------------------- */

static bool well_formed_error(const char *line, const char *name)
{
	size_t n = strlen(name);
	/* "NAME:LINE: field: reason", one line */
	if (strncmp(line, name, n) || line[n] != ':' || strchr(line, '\n'))
		return false;
	const char *p = line + n + 1;
	if (*p < '0' || *p > '9')
		return false;
	while (*p >= '0' && *p <= '9')
		p++;
	return p[0] == ':' && p[1] == ' ' && strstr(p + 2, ": ") != NULL;
}

static void load_any(const char *text)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *c = NULL;
	int r = facet_config_load_string(text, "fuzz.conf", "/base", &c, &errs);

	if (r == 0) {
		assert_non_null(c);
		assert_int_equal(errs.n, 0);
	} else {
		assert_int_equal(r, -EINVAL);
		assert_null(c);
		assert_true(errs.n > 0);
		for (size_t i = 0; i < errs.n; i++)
			if (!well_formed_error(errs.lines[i], "fuzz.conf")) {
				print_error("malformed error line: '%s'\n", errs.lines[i]);
				fail();
			}
	}
	facet_config_free(c);
	facet_config_errors_free(&errs);
}

static char *slurp(const char *path)
{
	FILE *f = fopen(path, "re");
	char *buf;
	long n;

	assert_non_null(f);
	assert_int_equal(fseek(f, 0, SEEK_END), 0);
	n = ftell(f);
	rewind(f);
	buf = malloc((size_t)n + 1);
	assert_non_null(buf);
	assert_int_equal(fread(buf, 1, (size_t)n, f), (size_t)n);
	buf[n] = 0;
	fclose(f);
	return buf;
}

/* Every prefix of an example (a file cut short anywhere), and random
 * single-character damage: never a crash, always OK or well-formed errors. */
static void test_truncated_and_damaged(void **state)
{
	static const char damage[] = "=[]#;, \t\n-0.e9xZ:\r";
	char *text = slurp("config/examples/v4l2-webcam.conf");
	size_t n = strlen(text);
	uint64_t rng = 0x9E3779B97F4A7C15ull;
	size_t ok = 0;

	(void)state;
	for (size_t cut = 0; cut <= n; cut++) {
		char saved = text[cut];
		text[cut] = 0;
		load_any(text);
		text[cut] = saved;
	}
	for (int i = 0; i < 3000; i++) {
		rng ^= rng << 13;
		rng ^= rng >> 7;
		rng ^= rng << 17;
		size_t at = (size_t)(rng % n);
		char saved = text[at];
		text[at] = damage[(rng >> 32) % (sizeof(damage) - 1)];
		load_any(text);
		ok += text[at] == saved;
		text[at] = saved;
	}
	assert_true(ok < 3000); /* the damage did change the text */
	free(text);
}

/* ---- docs and command line --------------------------------------------- */

/* docs/config.md documents every key of the table, in its group's section,
 * with the table's default. */
static void test_docs_cover_every_key(void **state)
{
	char *doc = slurp("docs/config.md");
	char *man = slurp("docs/man/facet.conf.5");

	(void)state;
	for (size_t i = 0; i < facet_cfg_n_keys; i++) {
		const struct cfg_key *k = &facet_cfg_keys[i];
		char head[64], row[96], def[160], manrow[96];
		enum cfg_group g = k->group;
		snprintf(head, sizeof(head), "### [%s]\n", g == G_LIGHT ? "light NAME" : facet_cfg_group_name(g));
		const char *sec = strstr(doc, head);
		assert_non_null(sec);
		const char *end = strstr(sec + 1, "\n### ");
		snprintf(row, sizeof(row), "\n| `%s` |", k->name);
		const char *at = strstr(sec, row);
		if (!at || (end && at > end)) {
			print_error("docs/config.md: no row for %s.%s\n", facet_cfg_group_name(g), k->name);
			fail();
		}
		const char *eol = strchr(at + 1, '\n');
		if (k->flags & KF_REQUIRED)
			snprintf(def, sizeof(def), "**required**");
		else if (k->def)
			snprintf(def, sizeof(def), "`%s`", k->def[0] ? k->def : "\"\"");
		else
			def[0] = 0;
		if (def[0] && !memmem(at, (size_t)(eol - at), def, strlen(def))) {
			print_error("docs/config.md: %s.%s does not show default %s\n",
				    facet_cfg_group_name(g), k->name, def);
			fail();
		}
		snprintf(manrow, sizeof(manrow), ".TP\n.B %s\n", k->name);
		assert_non_null(strstr(man, manrow));
	}
	free(doc);
	free(man);
}

static int run_facet(const char *facet, const char *args, char *out, size_t len)
{
	char cmd[1024];
	FILE *p;
	size_t n;
	int st;

	snprintf(cmd, sizeof(cmd), "'%s' config %s 2>&1", facet, args);
	p = popen(cmd, "r");
	assert_non_null(p);
	n = fread(out, 1, len - 1, p);
	out[n] = 0;
	st = pclose(p);
	return WIFEXITED(st) ? WEXITSTATUS(st) : 128 + WTERMSIG(st);
}

static void test_cli(void **state)
{
	const char *b = getenv("FACET_BUILD");
	char facet[PATH_MAX], out[1 << 16], args[PATH_MAX + 64];
	struct facet_config *c, *from_file;
	struct stat st;

	(void)state;
	snprintf(facet, sizeof(facet), "%s/facet", b && *b ? b : "build");
	if (stat(facet, &st) != 0) {
		print_message("skip: %s not built\n", facet);
		skip();
	}
	assert_int_equal(run_facet(facet, "--check -c config/examples/replay.conf", out, sizeof(out)), 0);
	assert_string_equal(out, "configuration OK\n");
	assert_int_equal(run_facet(facet, "--check -c " CORPUS "/many-errors.conf", out, sizeof(out)), 1);
	size_t lines = 0;
	for (const char *p = out; *p; p++)
		lines += *p == '\n';
	assert_int_equal(lines, 10);
	assert_memory_equal(out, CORPUS "/many-errors.conf:13: colour: ", strlen(CORPUS) + 26);
	snprintf(args, sizeof(args), "--check -c %s/none.conf", tmpdir);
	assert_int_equal(run_facet(facet, args, out, sizeof(out)), 1);
	assert_non_null(strstr(out, "none.conf: cannot open: No such file or directory\n"));
	assert_int_equal(run_facet(facet, "", out, sizeof(out)), 2);
	assert_int_equal(run_facet(facet, "--dump --check", out, sizeof(out)), 2);
	assert_int_equal(run_facet(facet, "--bogus", out, sizeof(out)), 2);
	/* --dump reads back to the same configuration */
	assert_int_equal(run_facet(facet, "--dump -c config/examples/gige-16.conf", out, sizeof(out)), 0);
	c = load_ok(out, "/elsewhere");
	from_file = load_file_ok("config/examples/gige-16.conf");
	assert_true(facet_config_equal(c, from_file));
	facet_config_free(c);
	facet_config_free(from_file);
}

static int setup(void **state)
{
	const char *t = getenv("TMPDIR");

	(void)state;
	snprintf(tmpdir, sizeof(tmpdir), "%s/test_config.XXXXXX", t && *t ? t : "/tmp");
	return mkdtemp(tmpdir) ? 0 : -1;
}

/* Also after a failed test, which may leave its file behind. */
static int teardown(void **state)
{
	static const char *const left[] = { "dump.conf", "junk.conf" };
	char path[PATH_MAX + 32];

	(void)state;
	for (size_t i = 0; i < sizeof(left) / sizeof(left[0]); i++) {
		snprintf(path, sizeof(path), "%s/%s", tmpdir, left[i]);
		unlink(path);
	}
	return rmdir(tmpdir);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_defaults_in_code),
		cmocka_unit_test(test_table_defaults_parse),
		cmocka_unit_test(test_defaults_of_minimal_file),
		cmocka_unit_test(test_derived_defaults),
		cmocka_unit_test(test_example_replay),
		cmocka_unit_test(test_example_v4l2),
		cmocka_unit_test(test_example_gige),
		cmocka_unit_test(test_every_key),
		cmocka_unit_test(test_dump_locale_and_unwritable),
		cmocka_unit_test(test_relative_paths),
		cmocka_unit_test(test_missing_file),
		cmocka_unit_test(test_duplicate_and_unknown),
		cmocka_unit_test(test_bounds_messages),
		cmocka_unit_test(test_many_errors_one_pass),
		cmocka_unit_test(test_syntax_and_lines),
		cmocka_unit_test(test_not_a_config),
		cmocka_unit_test(test_long_lines),
		cmocka_unit_test(test_corpus),
		cmocka_unit_test(test_corpus_base_is_valid),
		cmocka_unit_test(test_truncated_and_damaged),
		cmocka_unit_test(test_docs_cover_every_key),
		cmocka_unit_test(test_cli),
	};

	return cmocka_run_group_tests(tests, setup, teardown);
}
