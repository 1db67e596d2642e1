/* Replays every fuzzing input kept in the tree through its harness
 * (tests/fuzz/): the committed seeds and every crash a fuzzer found
 * (tests/fuzz/regress/TARGET/), so a fixed crash stays fixed. Run in both
 * build trees by make check; under ASan/UBSan a regression is a report. */
#include <dirent.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include <cmocka.h>

#define FUZZ_ENTRY fuzz_config
#include "tests/fuzz/fuzz_config.c"
#undef FUZZ_ENTRY
#define FUZZ_ENTRY fuzz_manifest
#include "tests/fuzz/fuzz_manifest.c"
#undef FUZZ_ENTRY
#define FUZZ_ENTRY fuzz_png
#define FUZZ_FORMAT 1
#include "tests/fuzz/fuzz_image.c"
#undef FUZZ_ENTRY
#undef FUZZ_FORMAT
#define FUZZ_ENTRY fuzz_tiff
#define FUZZ_FORMAT 2
#include "tests/fuzz/fuzz_image.c"
#undef FUZZ_ENTRY
#undef FUZZ_FORMAT
#define FUZZ_ENTRY fuzz_pgm
#define FUZZ_FORMAT 3
#include "tests/fuzz/fuzz_image.c"
#undef FUZZ_ENTRY
#undef FUZZ_FORMAT
#define FUZZ_ENTRY fuzz_request
#include "tests/fuzz/fuzz_request.c"
#undef FUZZ_ENTRY
#include "tests/fuzz/fuzz_util.c"

typedef int (*fuzz_fn)(const uint8_t *, size_t);

/* Runs every regular file of dir through fn; returns how many. */
static int replay_dir(const char *dir, fuzz_fn fn)
{
	DIR *d = opendir(dir);
	struct dirent *e;
	int n = 0;

	if (!d)
		return 0;
	while ((e = readdir(d))) {
		char path[1024];
		struct stat st;
		uint8_t *buf;
		FILE *f;
		snprintf(path, sizeof(path), "%s/%s", dir, e->d_name);
		if (e->d_name[0] == '.' || stat(path, &st) < 0 || !S_ISREG(st.st_mode))
			continue;
		buf = malloc((size_t)st.st_size + 1);
		assert_non_null(buf);
		f = fopen(path, "rb");
		assert_non_null(f);
		assert_int_equal(fread(buf, 1, (size_t)st.st_size, f), (size_t)st.st_size);
		fclose(f);
		assert_int_equal(fn(buf, (size_t)st.st_size), 0);
		free(buf);
		n++;
	}
	closedir(d);
	return n;
}

static void replay(const char *target, fuzz_fn fn)
{
	char seeds[256], regress[256];
	int n, r;

	snprintf(seeds, sizeof(seeds), "tests/fuzz/seeds/%s", target);
	snprintf(regress, sizeof(regress), "tests/fuzz/regress/%s", target);
	n = replay_dir(seeds, fn);
	r = replay_dir(regress, fn);
	print_message("%s: %d seeds, %d regression inputs replayed\n", target, n, r);
	assert_true(n > 0);   /* the committed seeds are there */
}

static void test_config(void **state) { (void)state; replay("config", fuzz_config); }
static void test_manifest(void **state) { (void)state; replay("manifest", fuzz_manifest); }
static void test_png(void **state) { (void)state; replay("png", fuzz_png); }
static void test_tiff(void **state) { (void)state; replay("tiff", fuzz_tiff); }
static void test_pgm(void **state) { (void)state; replay("pgm", fuzz_pgm); }
static void test_request(void **state) { (void)state; replay("request", fuzz_request); }

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_config),  cmocka_unit_test(test_manifest),
		cmocka_unit_test(test_png),     cmocka_unit_test(test_tiff),
		cmocka_unit_test(test_pgm),     cmocka_unit_test(test_request),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
