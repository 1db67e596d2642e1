/* Unit tests of daemon/results.c: result directory names, sample-id
 * sanitising, which names facetd may touch, retention order and budget.
 * daemon/ is not part of libfacet.a, so the file is compiled in here. */
#include <errno.h>
#include <fcntl.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/time.h>
#include <unistd.h>

#include <cmocka.h>

#include "daemon/results.c"

static char tmpl[] = "/tmp/facet-test-results-XXXXXX";
static const char *dir;

static int setup(void **state)
{
	(void)state;
	memcpy(tmpl + strlen(tmpl) - 6, "XXXXXX", 6);
	dir = mkdtemp(tmpl);
	return dir ? 0 : -1;
}

static int teardown(void **state)
{
	(void)state;
	return facet_rmtree(dir);
}

static void test_sanitize(void **state)
{
	char out[FACETD_SAMPLE_MAX];
	char longid[200];

	(void)state;
	facetd_sanitize_sample("S1", out, sizeof(out));
	assert_string_equal(out, "S1");
	facetd_sanitize_sample("a b/../c", out, sizeof(out));
	assert_string_equal(out, "a_b_.._c");
	facetd_sanitize_sample("..", out, sizeof(out));
	assert_string_equal(out, "_.");              /* never a hidden name */
	facetd_sanitize_sample("", out, sizeof(out));
	assert_string_equal(out, "unnamed");
	facetd_sanitize_sample(NULL, out, sizeof(out));
	assert_string_equal(out, "unnamed");
	facetd_sanitize_sample("Pr\xc3\xbc" "fling", out, sizeof(out));
	assert_string_equal(out, "Pr__fling");        /* UTF-8 bytes replaced one by one */
	memset(longid, 'x', sizeof(longid) - 1);
	longid[sizeof(longid) - 1] = '\0';
	facetd_sanitize_sample(longid, out, sizeof(out));
	assert_int_equal(strlen(out), FACETD_SAMPLE_MAX - 1);
}

static void test_names(void **state)
{
	(void)state;
	assert_true(facetd_result_name_is_ours("20261214T221149Z-S1"));
	assert_true(facetd_result_name_is_ours("20261214T221149Z-S1-2"));
	assert_false(facetd_result_name_is_ours("20261214T221149Z-"));
	assert_false(facetd_result_name_is_ours("20261214T221149Z-.x"));
	assert_false(facetd_result_name_is_ours("20261214T221149-S1"));
	assert_false(facetd_result_name_is_ours("2026121xT221149Z-S1"));
	assert_false(facetd_result_name_is_ours("notes"));
	assert_false(facetd_result_name_is_ours("20261214T221149Z-a/b"));
	assert_false(facetd_result_name_is_ours("20261214T221149Z-a b"));
	assert_true(facetd_tmp_name_is_ours(".20261214T221149Z-S1.tmp-facetd-Ab3dEf"));
	assert_true(facetd_tmp_name_is_ours(".20261214T221149Z-x.tmp-facetd-Ab3dEf.tmp-facetd-Ab3dEf"));
	assert_false(facetd_tmp_name_is_ours(".20261214T221149Z-S1.tmp-facetd-Ab3dEfG"));
	assert_false(facetd_tmp_name_is_ours(".20261214T221149Z-S1.tmp-Ab3dEf"));      /* no producer */
	assert_false(facetd_tmp_name_is_ours(".20261214T221149Z-S1.tmp-fit-Ab3dEf"));  /* facet fit's */
	assert_false(facetd_tmp_name_is_ours(".20261214T221149Z-S1.tmp-record-Ab3dEf"));
	assert_false(facetd_tmp_name_is_ours(".cache"));
	assert_false(facetd_tmp_name_is_ours(".notes.tmp-facetd-Ab3dEf"));
	assert_false(facetd_tmp_name_is_ours("20261214T221149Z-S1.tmp-facetd-Ab3dEf"));
}

static void test_result_path(void **state)
{
	char p[FACET_PATH_MAX], want[FACET_PATH_MAX];
	time_t t = 1797286309;   /* 2026-12-14 22:11:49 UTC */

	(void)state;
	assert_int_equal(facetd_result_path(dir, "S 1", t, p, sizeof(p), NULL), 0);
	snprintf(want, sizeof(want), "%s/20261214T221149Z-S_1", dir);
	assert_string_equal(p, want);
	assert_int_equal(mkdir(p, 0700), 0);
	assert_int_equal(facetd_result_path(dir, "S 1", t, p, sizeof(p), NULL), 0);
	snprintf(want, sizeof(want), "%s/20261214T221149Z-S_1-2", dir);
	assert_string_equal(p, want);
}

/* A result directory with one file of n bytes, modified at mtime_s. */
static void make_result(const char *name, size_t n, time_t mtime_s)
{
	char p[FACET_PATH_MAX], f[FACET_PATH_MAX + 32];
	struct timeval tv[2] = { { mtime_s, 0 }, { mtime_s, 0 } };
	char *buf = calloc(1, n ? n : 1);
	int fd;

	snprintf(p, sizeof(p), "%s/%s", dir, name);
	assert_int_equal(mkdir(p, 0700), 0);
	snprintf(f, sizeof(f), "%s/report.json", p);
	fd = open(f, O_WRONLY | O_CREAT | O_CLOEXEC, 0600);
	assert_true(fd >= 0);
	assert_int_equal(write(fd, buf, n), (ssize_t)n);
	close(fd);
	free(buf);
	assert_int_equal(utimes(p, tv), 0);
}

static bool exists(const char *name)
{
	char p[FACET_PATH_MAX];
	struct stat st;

	snprintf(p, sizeof(p), "%s/%s", dir, name);
	return lstat(p, &st) == 0;
}

static void test_keep_last(void **state)
{
	int removed = -1;

	(void)state;
	/* Same second: order by modification time, not by sample name. */
	make_result("20261214T100000Z-S1", 10, 1000);
	make_result("20261214T100000Z-A", 10, 1001);
	make_result("20261214T100000Z-B", 10, 1002);
	make_result("20261213T090000Z-Z", 10, 5000);   /* older by name, newer mtime */
	make_result("20261214T100001Z-C", 10, 999);
	make_result("notes", 10, 1);   /* not a result name: never touched */
	assert_int_equal(facetd_retention_apply(dir, 2, 0, &removed, NULL), 0);
	assert_int_equal(removed, 3);
	assert_false(exists("20261213T090000Z-Z"));
	assert_false(exists("20261214T100000Z-S1"));
	assert_false(exists("20261214T100000Z-A"));
	assert_true(exists("20261214T100000Z-B"));
	assert_true(exists("20261214T100001Z-C"));
	assert_true(exists("notes"));
	/* Nothing more to do: idempotent. */
	assert_int_equal(facetd_retention_apply(dir, 2, 0, &removed, NULL), 0);
	assert_int_equal(removed, 0);
}

static void test_max_bytes(void **state)
{
	long long one;
	int removed = -1;
	char p[FACET_PATH_MAX];

	(void)state;
	make_result("20261201T000000Z-a", 10000, 100);
	make_result("20261202T000000Z-b", 10000, 100);
	make_result("20261203T000000Z-c", 10000, 100);
	make_result("20261204T000000Z-d", 10000, 100);
	snprintf(p, sizeof(p), "%s/20261201T000000Z-a", dir);
	one = facetd_tree_bytes(p);
	assert_true(one >= 10000 && one < 10000 + 8192);   /* file + directory entry */
	/* Budget for 2.5 results: the two newest stay. */
	assert_int_equal(facetd_retention_apply(dir, 0, one * 5 / 2, &removed, NULL), 0);
	assert_int_equal(removed, 2);
	assert_false(exists("20261201T000000Z-a"));
	assert_false(exists("20261202T000000Z-b"));
	assert_true(exists("20261203T000000Z-c"));
	/* A budget below one result keeps the newest anyway. */
	assert_int_equal(facetd_retention_apply(dir, 0, 1, &removed, NULL), 0);
	assert_int_equal(removed, 1);
	assert_true(exists("20261204T000000Z-d"));
	/* No limits: nothing removed. */
	assert_int_equal(facetd_retention_apply(dir, 0, 0, &removed, NULL), 0);
	assert_int_equal(removed, 0);
}

static void test_stale_tmp(void **state)
{
	struct facet_tmpdir live;
	char final[FACET_PATH_MAX];
	const char *base;

	(void)state;
	make_result(".20261214T100000Z-S1.tmp-facetd-Ab3dEf", 100, 100);
	make_result(".20261214T100000Z-S2.tmp-fit-Ab3dEf", 100, 100);   /* facet fit's */
	make_result(".cache", 100, 100);
	make_result("20261214T100000Z-S1", 100, 100);
	/* In flight (its lock held): a second facetd's or this one's. */
	snprintf(final, sizeof(final), "%s/20261214T100001Z-S3", dir);
	assert_int_equal(facet_tmpdir_create(&live, final, FACETD_TMP_PRODUCER, NULL), 0);
	base = strrchr(live.path, '/') + 1;
	assert_true(facetd_tmp_name_is_ours(base));
	assert_int_equal(facetd_remove_stale_tmp(dir), 1);
	assert_false(exists(".20261214T100000Z-S1.tmp-facetd-Ab3dEf"));
	assert_true(exists(".20261214T100000Z-S2.tmp-fit-Ab3dEf"));
	assert_true(exists(".cache"));
	assert_true(exists("20261214T100000Z-S1"));
	assert_true(exists(base));
	assert_int_equal(facet_tmpdir_commit(&live, NULL), 0);
	assert_true(exists("20261214T100001Z-S3"));
}

static void test_output_lock(void **state)
{
	struct facet_err err = { "" };
	char out[FACET_PATH_MAX], want[64];
	struct stat st;
	int fd = -1;

	(void)state;
	snprintf(out, sizeof(out), "%s/out/results", dir);
	assert_int_equal(facetd_output_lock(out, &err), 0);        /* creates it */
	assert_int_equal(stat(out, &st), 0);
	assert_true(S_ISDIR(st.st_mode));
	assert_int_equal(facetd_output_lock(out, &err), 0);        /* already ours */
	/* Another open file description conflicts, as another process would. */
	assert_int_equal(facet_dir_lock(out, &fd, &err), -EBUSY);
	assert_int_equal(fd, -1);
	snprintf(want, sizeof(want), "pid %ld holds its lock", (long)getpid());
	assert_string_equal(err.msg, want);
	assert_int_equal(facetd_tree_bytes(out), 0);          /* nothing created inside */
}

static void test_mkdir_p(void **state)
{
	char p[FACET_PATH_MAX];
	struct stat st;

	(void)state;
	snprintf(p, sizeof(p), "%s/a/b/c", dir);
	assert_int_equal(facetd_mkdir_p(p, 0750), 0);
	assert_int_equal(stat(p, &st), 0);
	assert_true(S_ISDIR(st.st_mode));
	assert_int_equal(facetd_mkdir_p(p, 0750), 0);   /* exists: fine */
	snprintf(p, sizeof(p), "%s/a/b/c/f", dir);
	close(open(p, O_WRONLY | O_CREAT | O_CLOEXEC, 0600));
	snprintf(p, sizeof(p), "%s/a/b/c/f/g", dir);
	assert_int_equal(facetd_mkdir_p(p, 0750), -ENOTDIR);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_sanitize),
		cmocka_unit_test(test_names),
		cmocka_unit_test_setup_teardown(test_result_path, setup, teardown),
		cmocka_unit_test_setup_teardown(test_keep_last, setup, teardown),
		cmocka_unit_test_setup_teardown(test_max_bytes, setup, teardown),
		cmocka_unit_test_setup_teardown(test_stale_tmp, setup, teardown),
		cmocka_unit_test_setup_teardown(test_output_lock, setup, teardown),
		cmocka_unit_test_setup_teardown(test_mkdir_p, setup, teardown),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
