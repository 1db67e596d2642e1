/* Unit tests of common/fsutil: atomic directories (naming per producer,
 * no replacement of an existing name, even an empty directory), stale
 * clean-up only of temporaries whose owner is gone (across processes), the
 * directory lock, fsync of a tree, SHA-256, new unsynced files. */
#include <errno.h>
#include <fcntl.h>
#include <setjmp.h>
#include <signal.h>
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

#include "common/fsutil.h"
#include "tests/helpers/tmpdir.h"

static char *at(const char *name)
{
	static char buf[4][PATH_MAX];
	static int i;

	i = (i + 1) % 4;
	snprintf(buf[i], sizeof(buf[i]), "%s/%s", facet_test_tmpdir, name);
	return buf[i];
}

static bool exists(const char *path)
{
	struct stat st;
	return lstat(path, &st) == 0;
}

static void write_file(const char *path, const char *text)
{
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs(text, f);
	fclose(f);
}

static void test_names(void **state)
{
	struct facet_tmpdir t;
	const char *base;

	(void)state;
	assert_int_equal(facet_tmpdir_create(&t, at("res"), "fit", NULL), 0);
	base = strrchr(t.path, '/') + 1;
	assert_int_equal(strncmp(base, ".res.tmp-fit-", 13), 0);
	assert_int_equal(strlen(base), strlen(".res.tmp-fit-XXXXXX"));
	assert_true(facet_tmpdir_name_is(base, "fit"));
	assert_false(facet_tmpdir_name_is(base, "facetd"));
	assert_false(facet_tmpdir_name_is(base, "fi"));
	assert_false(facet_tmpdir_name_is(".res.tmp-fit-ABCDEFG", "fit"));
	assert_false(facet_tmpdir_name_is("res.tmp-fit-ABCDEF", "fit"));
	assert_false(facet_tmpdir_name_is("..tmp-fit-ABCDEF", "fit"));
	assert_true(facet_tmpdir_name_is(".a.tmp-x.tmp-fit-ABCDEF", "fit"));
	assert_true(exists(t.path));
	facet_tmpdir_discard(&t);
	assert_false(exists(t.path));
	assert_int_equal(t.fd, -1);
	facet_tmpdir_discard(&t);                          /* twice: no-op */
}

static void test_create_refuses(void **state)
{
	struct facet_err err = { "" };
	struct facet_tmpdir t;

	(void)state;
	mkdir(at("there"), 0750);
	assert_int_equal(facet_tmpdir_create(&t, at("there"), "fit", &err), -EEXIST);
	assert_non_null(strstr(err.msg, "already exists"));
	assert_int_equal(facet_tmpdir_create(&t, at("no/such/res"), "fit", &err), -ENOENT);
	assert_non_null(strstr(err.msg, "parent directory"));
	assert_int_equal(t.fd, -1);
}

static void test_commit(void **state)
{
	struct facet_tmpdir t;
	char path[PATH_MAX + 16];
	struct stat st;

	(void)state;
	assert_int_equal(facet_tmpdir_create(&t, at("done"), "record", NULL), 0);
	snprintf(path, sizeof(path), "%s/sub", t.path);
	assert_int_equal(mkdir(path, 0750), 0);
	snprintf(path, sizeof(path), "%s/sub/a.txt", t.path);
	write_file(path, "abc");
	assert_int_equal(facet_tmpdir_commit(&t, NULL), 0);
	assert_int_equal(t.fd, -1);
	assert_false(exists(t.path));
	assert_int_equal(stat(at("done/sub/a.txt"), &st), 0);
	assert_int_equal(st.st_size, 3);
	facet_tmpdir_discard(&t);                          /* after commit: no-op */
	assert_true(exists(at("done/sub/a.txt")));
	assert_int_equal(facet_tmpdir_commit(&t, NULL), -EINVAL);
}

/* Someone creates the final name (an empty directory, which rename(2)
 * would silently replace) while the result is being written. */
static void test_commit_never_replaces(void **state)
{
	struct facet_err err = { "" };
	struct facet_tmpdir t;
	char path[PATH_MAX + 16];

	(void)state;
	assert_int_equal(facet_tmpdir_create(&t, at("race"), "fit", NULL), 0);
	snprintf(path, sizeof(path), "%s/report.json", t.path);
	write_file(path, "{}");
	assert_int_equal(mkdir(at("race"), 0750), 0);
	assert_int_equal(facet_tmpdir_commit(&t, &err), -EEXIST);
	assert_non_null(strstr(err.msg, "already exists"));
	assert_false(exists(at("race/report.json")));     /* the other one's, untouched */
	assert_true(exists(path));
	facet_tmpdir_discard(&t);
	assert_false(exists(t.path));
	assert_true(exists(at("race")));
}

static void test_stale_same_process(void **state)
{
	struct facet_tmpdir t;
	char dead[PATH_MAX + 16];

	(void)state;
	assert_int_equal(facet_tmpdir_create(&t, at("live"), "facetd", NULL), 0);
	/* Held by its producer: never removed. */
	assert_int_equal(facet_tmpdir_remove_stale(t.path), 0);
	assert_true(exists(t.path));
	/* Same pattern, nobody holds it: removed with its contents. */
	snprintf(dead, sizeof(dead), "%s", at(".dead.tmp-facetd-ABCDEF"));
	assert_int_equal(mkdir(dead, 0750), 0);
	write_file(at(".dead.tmp-facetd-ABCDEF/x"), "x");
	assert_int_equal(facet_tmpdir_remove_stale(dead), 1);
	assert_false(exists(dead));
	assert_int_equal(facet_tmpdir_remove_stale(dead), 0);   /* gone already */
	assert_int_equal(facet_tmpdir_commit(&t, NULL), 0);
	assert_true(exists(at("live")));
}

/* A child process owns a temporary: it is kept while the child lives and
 * removable once the child is killed (no clean-up ran in the child). */
static void test_stale_other_process(void **state)
{
	char path[PATH_MAX];
	int p[2];
	pid_t pid;
	ssize_t n;

	(void)state;
	assert_int_equal(pipe(p), 0);
	pid = fork();
	assert_true(pid >= 0);
	if (pid == 0) {
		struct facet_tmpdir t;
		close(p[0]);
		if (facet_tmpdir_create(&t, at("child"), "fit", NULL) < 0)
			_exit(1);
		if (write(p[1], t.path, strlen(t.path) + 1) < 0)
			_exit(1);
		pause();
		_exit(0);
	}
	close(p[1]);
	n = read(p[0], path, sizeof(path));
	close(p[0]);
	assert_true(n > 1);
	assert_int_equal(facet_tmpdir_remove_stale(path), 0);
	assert_true(exists(path));
	kill(pid, SIGKILL);
	waitpid(pid, NULL, 0);
	assert_true(exists(path));
	assert_int_equal(facet_tmpdir_remove_stale(path), 1);
	assert_false(exists(path));
}

static void test_dir_lock(void **state)
{
	struct facet_err err = { "" };
	char want[64];
	int a = -1, b = -1;

	(void)state;
	assert_int_equal(mkdir(at("locked"), 0750), 0);
	assert_int_equal(facet_dir_lock(at("locked"), &a, &err), 0);
	assert_true(a >= 0);
	assert_int_equal(facet_dir_lock(at("locked"), &b, &err), -EBUSY);
	assert_int_equal(b, -1);
	snprintf(want, sizeof(want), "pid %ld holds its lock", (long)getpid());
	assert_string_equal(err.msg, want);
	assert_int_equal(rmdir(at("locked")), 0);          /* empty: no lock file inside */
	close(a);
	assert_int_equal(mkdir(at("locked"), 0750), 0);
	assert_int_equal(facet_dir_lock(at("locked"), &b, &err), 0);   /* released */
	close(b);
	assert_int_equal(facet_dir_lock(at("nodir"), &b, &err), -ENOENT);
}

static void test_fsync_tree_and_sha(void **state)
{
	char hex[65];

	(void)state;
	assert_int_equal(mkdir(at("tree"), 0750), 0);
	assert_int_equal(mkdir(at("tree/d"), 0750), 0);
	write_file(at("tree/d/abc"), "abc");
	assert_int_equal(symlink("d/abc", at("tree/link")), 0);
	assert_int_equal(facet_fsync_tree(at("tree")), 0);
	assert_int_equal(facet_fsync_tree(at("missing")), -ENOENT);
	assert_int_equal(facet_file_sha256(at("tree/d/abc"), hex), 0);
	assert_string_equal(hex, "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
	assert_int_equal(facet_file_sha256(at("missing"), hex), -ENOENT);
	assert_int_equal(facet_rmtree(at("tree")), 0);
	assert_false(exists(at("tree")));
	assert_int_equal(facet_rmtree(at("tree")), 0);     /* absent: fine */
}

static void test_file_write_new(void **state)
{
	struct facet_err err = { "" };
	char buf[16] = "";
	struct stat st;
	FILE *f;
	mode_t old = umask(027);

	(void)state;
	assert_int_equal(facet_file_write_new(at("new"), "abc\n", 4, &err), 0);
	umask(old);
	f = fopen(at("new"), "r");
	assert_non_null(f);
	assert_int_equal(fread(buf, 1, sizeof(buf) - 1, f), 4);
	fclose(f);
	assert_string_equal(buf, "abc\n");
	assert_int_equal(stat(at("new"), &st), 0);
	assert_int_equal(st.st_mode & 0777, 0640);            /* 0666 less the umask */
	assert_int_equal(facet_file_write_new(at("nodir/x"), "a", 1, &err), -ENOENT);
	assert_non_null(strstr(err.msg, "nodir/x: cannot create: No such file or directory"));
	assert_int_equal(unlink(at("new")), 0);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_names),
		cmocka_unit_test(test_create_refuses),
		cmocka_unit_test(test_commit),
		cmocka_unit_test(test_commit_never_replaces),
		cmocka_unit_test(test_stale_same_process),
		cmocka_unit_test(test_stale_other_process),
		cmocka_unit_test(test_dir_lock),
		cmocka_unit_test(test_fsync_tree_and_sha),
		cmocka_unit_test(test_file_write_new),
	};
	return cmocka_run_group_tests(tests, facet_test_tmpdir_setup, facet_test_tmpdir_teardown);
}
