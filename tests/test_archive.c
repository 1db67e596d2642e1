/* Unit tests of io/archive.c: schema creation and version, rows of every
 * state, history order and filters, show with files and report, pruned
 * rows, read-only access (also immutable, when no writer may share the
 * WAL), a newer schema refused, ISO 8601 parsing. */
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
#include <unistd.h>

#include <cmocka.h>
#include <sqlite3.h>

#include "io/archive.h"
#include "tests/helpers/tmpdir.h"

static const char *db_path(const char *name)
{
	static char p[512];

	snprintf(p, sizeof(p), "%s/%s", facet_test_tmpdir, name);
	return p;
}

static void insert(struct facet_archive *a, uint64_t id, const char *sample, const char *state,
		   int64_t t_ms, const char *path, double sigma)
{
	json_t *summary = json_pack("{s:I, s:f}", "pixels", (json_int_t)3072, "sigma_deg_median", 6.0);
	struct facet_archive_row row = {
		.id = id, .sample = sample, .state = state, .started_unix_ms = t_ms,
		.finished_unix_ms = t_ms + 1500, .path = path,
		.error = strcmp(state, "done") ? "camera timeout" : NULL,
		.sigma_median_deg = sigma, .summary = summary,
	};
	struct facet_err err = { "" };

	assert_int_equal(facet_archive_insert(a, &row, &err), 0);
	json_decref(summary);
}

static const json_t *nth(const json_t *h, size_t i)
{
	return json_array_get(json_object_get(h, "measurements"), i);
}

static json_int_t id_of(const json_t *m)
{
	return json_integer_value(json_object_get(m, "id"));
}

static void test_rows_and_history(void **state)
{
	struct facet_archive *a = NULL;
	struct facet_err err = { "" };
	struct facet_archive_query q = { 0 };
	uint64_t max = 99;
	json_t *h;
	const char *p = db_path("a.db");
	const int64_t t0 = 1797400000000LL; /* 2026-12-16T05:46:40Z */

	(void)state;
	assert_int_equal(facet_archive_open(p, false, &a, &err), 0);
	assert_int_equal(facet_archive_schema(a), FACET_ARCHIVE_SCHEMA);
	assert_int_equal(facet_archive_max_id(a, &max, &err), 0);
	assert_int_equal(max, 0);
	insert(a, 1, "S1", "done", t0, "/r/1", 6.25);
	insert(a, 2, "S2", "failed", t0 + 60000, NULL, NAN);
	insert(a, 3, "S1", "aborted", t0 + 120000, NULL, NAN);
	insert(a, 4, "S1", "done", t0 + 180000, "/r/4", 7.5);
	assert_int_equal(facet_archive_max_id(a, &max, &err), 0);
	assert_int_equal(max, 4);

	/* an id is written once */
	json_t *s = json_object();
	struct facet_archive_row dup = { .id = 4, .sample = "X", .state = "done", .summary = s };
	assert_int_equal(facet_archive_insert(a, &dup, &err), -EEXIST);
	/* the state is one of three */
	dup.id = 5;
	dup.state = "pending";
	assert_int_equal(facet_archive_insert(a, &dup, &err), -EINVAL);
	json_decref(s);

	assert_int_equal(facet_archive_history(a, &q, &h, &err), 0);
	assert_int_equal(json_array_size(json_object_get(h, "measurements")), 4);
	assert_int_equal(id_of(nth(h, 0)), 4); /* newest first */
	assert_int_equal(id_of(nth(h, 3)), 1);
	assert_string_equal(json_string_value(json_object_get(nth(h, 0), "started")),
			    "2026-12-16T05:49:40.000Z");
	assert_float_equal(json_real_value(json_object_get(nth(h, 0), "seconds")), 1.5, 1e-9);
	assert_float_equal(json_real_value(json_object_get(nth(h, 0), "sigma_alpha_deg_median")), 7.5, 0);
	assert_true(json_is_null(json_object_get(nth(h, 1), "sigma_alpha_deg_median")));
	assert_string_equal(json_string_value(json_object_get(nth(h, 1), "state")), "aborted");
	assert_string_equal(json_string_value(json_object_get(nth(h, 2), "error")), "camera timeout");
	json_decref(h);

	q.sample = "S1";
	q.limit = 2;
	assert_int_equal(facet_archive_history(a, &q, &h, &err), 0);
	assert_int_equal(json_array_size(json_object_get(h, "measurements")), 2);
	assert_int_equal(id_of(nth(h, 0)), 4);
	assert_int_equal(id_of(nth(h, 1)), 3);
	json_decref(h);

	q = (struct facet_archive_query){ .since_unix_ms = t0 + 60000 };
	assert_int_equal(facet_archive_history(a, &q, &h, &err), 0);
	assert_int_equal(json_array_size(json_object_get(h, "measurements")), 3);
	assert_int_equal(id_of(nth(h, 2)), 2);
	json_decref(h);

	/* retention: the row stays, marked pruned */
	assert_int_equal(facet_archive_mark_pruned(a, "/r/1", &err), 0);
	q = (struct facet_archive_query){ .sample = "S1" };
	assert_int_equal(facet_archive_history(a, &q, &h, &err), 0);
	assert_true(json_is_true(json_object_get(nth(h, 2), "pruned")));
	assert_true(json_is_false(json_object_get(nth(h, 0), "pruned")));
	json_decref(h);
	facet_archive_close(a);

	/* kept across a reopen */
	assert_int_equal(facet_archive_open(p, false, &a, &err), 0);
	assert_int_equal(facet_archive_max_id(a, &max, &err), 0);
	assert_int_equal(max, 4);
	facet_archive_close(a);
}

static void test_show(void **state)
{
	struct facet_archive *a = NULL;
	struct facet_err err = { "" };
	char dir[600], file[700];
	json_t *m;
	FILE *f;

	(void)state;
	snprintf(dir, sizeof(dir), "%s/res-7", facet_test_tmpdir);
	mkdir(dir, 0750);
	snprintf(file, sizeof(file), "%s/report.json", dir);
	f = fopen(file, "w");
	fputs("{\"format\": \"facet-report/1\", \"sample_id\": \"S7\"}\n", f);
	fclose(f);
	snprintf(file, sizeof(file), "%s/sigma_alpha.tiff", dir);
	fclose(fopen(file, "w"));

	assert_int_equal(facet_archive_open(db_path("show.db"), false, &a, &err), 0);
	insert(a, 7, "S7", "done", 1797400000000LL, dir, 3.0);
	insert(a, 8, "S8", "done", 1797400001000LL, "/nonexistent/res-8", 3.0);
	assert_int_equal(facet_archive_show(a, 7, &m, &err), 0);
	assert_int_equal(json_array_size(json_object_get(m, "files")), 2);
	assert_string_equal(json_string_value(json_array_get(json_object_get(m, "files"), 0)),
			    "report.json");
	assert_string_equal(json_string_value(json_object_get(json_object_get(m, "report"), "sample_id")),
			    "S7");
	assert_int_equal(json_integer_value(json_object_get(json_object_get(m, "summary"), "pixels")),
			 3072);
	json_decref(m);
	assert_int_equal(facet_archive_show(a, 8, &m, &err), 0);
	assert_int_equal(json_array_size(json_object_get(m, "files")), 0);
	assert_null(json_object_get(m, "report"));
	json_decref(m);
	assert_int_equal(facet_archive_show(a, 9, &m, &err), -ENOENT);
	assert_non_null(strstr(err.msg, "no measurement 9"));
	facet_archive_close(a);
}

static void test_readonly(void **state)
{
	struct facet_archive *w = NULL, *r = NULL;
	struct facet_err err = { "" };
	json_t *h;
	const char *p = db_path("ro.db");
	char wal[600];

	(void)state;
	assert_int_equal(facet_archive_open(p, true, &r, &err), -ENOENT); /* never created */
	assert_int_equal(facet_archive_open(p, false, &w, &err), 0);
	insert(w, 1, "S1", "done", 1797400000000LL, "/r/1", 5.0);
	/* a reader beside a running writer sees its committed rows */
	assert_int_equal(facet_archive_open(p, true, &r, &err), 0);
	insert(w, 2, "S1", "done", 1797400001000LL, "/r/2", 5.0);
	assert_int_equal(facet_archive_history(r, NULL, &h, &err), 0);
	assert_int_equal(json_array_size(json_object_get(h, "measurements")), 2);
	json_decref(h);
	/* and cannot write */
	assert_int_equal(facet_archive_mark_pruned(r, "/r/1", &err), -EIO);
	facet_archive_close(r);
	facet_archive_close(w);
	/* the writer's clean close leaves no WAL behind */
	snprintf(wal, sizeof(wal), "%s-wal", p);
	assert_int_equal(access(wal, F_OK), -1);

	/* a directory the reader cannot write (no -shm can be made): only
	 * meaningful for a non-root user; root opens it normally. */
	chmod(facet_test_tmpdir, 0555);
	assert_int_equal(facet_archive_open(p, true, &r, &err), 0);
	assert_int_equal(facet_archive_history(r, NULL, &h, &err), 0);
	assert_int_equal(json_array_size(json_object_get(h, "measurements")), 2);
	json_decref(h);
	facet_archive_close(r);
	chmod(facet_test_tmpdir, 0755);
}

static void test_newer_schema_refused(void **state)
{
	struct facet_archive *a = NULL;
	struct facet_err err = { "" };
	const char *p = db_path("new.db");
	sqlite3 *db;

	(void)state;
	assert_int_equal(facet_archive_open(p, false, &a, &err), 0);
	facet_archive_close(a);
	assert_int_equal(sqlite3_open(p, &db), SQLITE_OK);
	assert_int_equal(sqlite3_exec(db, "PRAGMA user_version = 99", NULL, NULL, NULL), SQLITE_OK);
	sqlite3_close(db);
	assert_int_equal(facet_archive_open(p, false, &a, &err), -EPROTONOSUPPORT);
	assert_non_null(strstr(err.msg, "schema 99 is newer"));
	assert_int_equal(facet_archive_open(p, true, &a, &err), -EPROTONOSUPPORT);
	assert_null(a);
}

static void test_parse_time(void **state)
{
	int64_t ms = 0;
	char buf[40];

	(void)state;
	assert_int_equal(facet_archive_parse_time("2026-12-16", &ms), 0);
	assert_int_equal(ms, 1797379200000LL);
	assert_int_equal(facet_archive_parse_time("2026-12-16T05:42", &ms), 0);
	assert_int_equal(ms, 1797379200000LL + (5 * 3600 + 42 * 60) * 1000LL);
	assert_int_equal(facet_archive_parse_time("2026-12-16T05:42:01Z", &ms), 0);
	assert_int_equal(ms, 1797379200000LL + (5 * 3600 + 42 * 60 + 1) * 1000LL);
	assert_int_equal(facet_archive_parse_time("2026-12-16T06:42:01+01:00", &ms), 0);
	assert_int_equal(ms, 1797379200000LL + (5 * 3600 + 42 * 60 + 1) * 1000LL);
	assert_int_equal(facet_archive_parse_time("2026-12-16 05:42:01-0030", &ms), 0);
	assert_int_equal(ms, 1797379200000LL + (6 * 3600 + 12 * 60 + 1) * 1000LL);
	assert_int_equal(facet_archive_parse_time("2026-02-30", &ms), -EINVAL);
	assert_int_equal(facet_archive_parse_time("2026-12-16T25:00", &ms), -EINVAL);
	assert_int_equal(facet_archive_parse_time("yesterday", &ms), -EINVAL);
	assert_int_equal(facet_archive_parse_time("2026-12-16Tx", &ms), -EINVAL);
	assert_int_equal(facet_archive_parse_time("2026-12-16T05:42Zjunk", &ms), -EINVAL);
	facet_archive_format_time(1797379200123LL, buf, sizeof(buf));
	assert_string_equal(buf, "2026-12-16T00:00:00.123Z");
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_rows_and_history),
		cmocka_unit_test(test_show),
		cmocka_unit_test(test_readonly),
		cmocka_unit_test(test_newer_schema_refused),
		cmocka_unit_test(test_parse_time),
	};
	return cmocka_run_group_tests(tests, facet_test_tmpdir_setup, facet_test_tmpdir_teardown);
}
