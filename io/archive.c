/* The measurement archive in SQLite (see archive.h). */
#include "io/archive.h"

#include <ctype.h>
#include <dirent.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>

#include <sqlite3.h>

#define BUSY_TIMEOUT_MS 5000

struct facet_archive {
	sqlite3 *db;
	char path[4096];
	bool readonly;
};

/* Migration i takes the schema from version i to i + 1. A new version is
 * one more entry here; rows are never rewritten by hand elsewhere. */
static const char *const migrations[FACET_ARCHIVE_SCHEMA] = {
	"CREATE TABLE measurements ("
	"  id INTEGER PRIMARY KEY,"
	"  sample TEXT NOT NULL,"
	"  state TEXT NOT NULL CHECK (state IN ('done', 'failed', 'aborted')),"
	"  started_ms INTEGER NOT NULL,"
	"  finished_ms INTEGER NOT NULL,"
	"  path TEXT,"
	"  error TEXT,"
	"  sigma_median_deg REAL,"
	"  summary TEXT NOT NULL DEFAULT '{}',"
	"  pruned INTEGER NOT NULL DEFAULT 0"
	");"
	"CREATE INDEX measurements_started ON measurements (started_ms);"
	"CREATE INDEX measurements_sample ON measurements (sample, started_ms);"
	"CREATE INDEX measurements_path ON measurements (path);",
};

int facet_archive_path(const struct facet_config *cfg, char *out, size_t len)
{
	const char *db = cfg->output.database[0] ? cfg->output.database : "facet.db";
	size_t n = db[0] == '/' ? (size_t)snprintf(out, len, "%s", db)
				: (size_t)snprintf(out, len, "%s/%s", cfg->output.directory, db);

	return n >= len ? -ENAMETOOLONG : 0;
}

static int db_err(struct facet_archive *a, int code, const char *what, struct facet_err *err)
{
	return facet_err_set(err, code, "%s: %s: %s", a->path, what, sqlite3_errmsg(a->db));
}

static int exec(struct facet_archive *a, const char *sql, const char *what, struct facet_err *err)
{
	char *msg = NULL;
	int rc = sqlite3_exec(a->db, sql, NULL, NULL, &msg);

	if (rc != SQLITE_OK) {
		facet_err_set(err, rc == SQLITE_BUSY ? -EBUSY : -EIO, "%s: %s: %s", a->path, what,
			      msg ? msg : sqlite3_errstr(rc));
		sqlite3_free(msg);
		return rc == SQLITE_BUSY ? -EBUSY : -EIO;
	}
	return 0;
}

int facet_archive_schema(struct facet_archive *a)
{
	sqlite3_stmt *st = NULL;
	int v = -1;

	if (sqlite3_prepare_v2(a->db, "PRAGMA user_version", -1, &st, NULL) == SQLITE_OK &&
	    sqlite3_step(st) == SQLITE_ROW)
		v = sqlite3_column_int(st, 0);
	sqlite3_finalize(st);
	return v;
}

static int migrate(struct facet_archive *a, struct facet_err *err)
{
	char sql[64];
	int v = facet_archive_schema(a), r;

	if (v < 0)
		return db_err(a, -EIO, "cannot read the schema version", err);
	if (v > FACET_ARCHIVE_SCHEMA)
		return facet_err_set(err, -EPROTONOSUPPORT,
				     "%s: archive schema %d is newer than this facet understands (%d)",
				     a->path, v, FACET_ARCHIVE_SCHEMA);
	for (; v < FACET_ARCHIVE_SCHEMA; v++) {
		if ((r = exec(a, "BEGIN IMMEDIATE", "begin migration", err)) < 0)
			return r;
		snprintf(sql, sizeof(sql), "PRAGMA user_version = %d", v + 1);
		if ((r = exec(a, migrations[v], "migration", err)) < 0 ||
		    (r = exec(a, sql, "migration", err)) < 0 ||
		    (r = exec(a, "COMMIT", "commit migration", err)) < 0) {
			sqlite3_exec(a->db, "ROLLBACK", NULL, NULL, NULL);
			return r;
		}
	}
	return 0;
}

/* "file:" URI of path with the bytes a URI reserves escaped. */
static int file_uri(const char *path, const char *query, char *out, size_t len)
{
	size_t n = (size_t)snprintf(out, len, "file:");

	for (const unsigned char *p = (const unsigned char *)path; *p && n + 4 < len; p++) {
		if (*p == '?' || *p == '#' || *p == '%' || *p < 0x21 || *p >= 0x7f)
			n += (size_t)snprintf(out + n, len - n, "%%%02X", *p);
		else
			out[n++] = (char)*p;
	}
	if (n + strlen(query) + 1 >= len)
		return -ENAMETOOLONG;
	snprintf(out + n, len - n, "%s", query);
	return 0;
}

static int open_db(struct facet_archive *a, const char *query, int flags)
{
	char uri[8192];

	if (file_uri(a->path, query, uri, sizeof(uri)) < 0)
		return SQLITE_CANTOPEN;
	if (a->db)
		sqlite3_close(a->db);
	a->db = NULL;
	return sqlite3_open_v2(uri, &a->db, flags | SQLITE_OPEN_URI, NULL);
}

/* A reader opens the live database (WAL shared with a running facetd);
 * where it may not create the -shm file beside it and no writer runs, it
 * opens the file as immutable instead. */
static int open_readonly(struct facet_archive *a, struct facet_err *err)
{
	struct stat st;
	int rc;

	if (stat(a->path, &st) < 0)
		return facet_err_set(err, -errno, "%s: %s", a->path, strerror(errno));
	rc = open_db(a, "?mode=ro", SQLITE_OPEN_READONLY);
	if (rc == SQLITE_OK) {
		sqlite3_busy_timeout(a->db, BUSY_TIMEOUT_MS);
		if (facet_archive_schema(a) >= 0)
			return 0;
	}
	rc = open_db(a, "?mode=ro&immutable=1", SQLITE_OPEN_READONLY);
	if (rc != SQLITE_OK || facet_archive_schema(a) < 0)
		return facet_err_set(err, -EIO, "%s: cannot open the archive: %s", a->path,
				     a->db ? sqlite3_errmsg(a->db) : sqlite3_errstr(rc));
	return 0;
}

static int open_readwrite(struct facet_archive *a, struct facet_err *err)
{
	int rc = open_db(a, "", SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX);
	int r;

	if (rc != SQLITE_OK)
		return facet_err_set(err, -EIO, "%s: cannot open the archive: %s", a->path,
				     a->db ? sqlite3_errmsg(a->db) : sqlite3_errstr(rc));
	sqlite3_busy_timeout(a->db, BUSY_TIMEOUT_MS);
	if ((r = exec(a, "PRAGMA journal_mode = WAL", "WAL mode", err)) < 0 ||
	    (r = exec(a, "PRAGMA synchronous = FULL", "synchronous", err)) < 0 ||
	    /* Small and rarely read: a 256 KiB page cache keeps a daemon that
	     * runs for months flat in memory (the default is 2 MiB). */
	    (r = exec(a, "PRAGMA cache_size = -256", "cache size", err)) < 0)
		return r;
	return migrate(a, err);
}

int facet_archive_open(const char *path, bool readonly, struct facet_archive **out,
		       struct facet_err *err)
{
	struct facet_archive *a;
	int r;

	*out = NULL;
	if (strlen(path) >= sizeof(a->path))
		return facet_err_set(err, -ENAMETOOLONG, "%s: path too long", path);
	a = calloc(1, sizeof(*a));
	if (!a)
		return facet_err_set(err, -ENOMEM, "out of memory");
	snprintf(a->path, sizeof(a->path), "%s", path);
	a->readonly = readonly;
	r = readonly ? open_readonly(a, err) : open_readwrite(a, err);
	if (r == 0 && readonly && facet_archive_schema(a) > FACET_ARCHIVE_SCHEMA)
		r = facet_err_set(err, -EPROTONOSUPPORT,
				  "%s: archive schema %d is newer than this facet understands (%d)",
				  path, facet_archive_schema(a), FACET_ARCHIVE_SCHEMA);
	if (r < 0) {
		facet_archive_close(a);
		return r;
	}
	*out = a;
	return 0;
}

void facet_archive_close(struct facet_archive *a)
{
	if (!a)
		return;
	sqlite3_close(a->db);
	free(a);
}

static void bind_text(sqlite3_stmt *st, int i, const char *s)
{
	if (s)
		sqlite3_bind_text(st, i, s, -1, SQLITE_TRANSIENT);
	else
		sqlite3_bind_null(st, i);
}

int facet_archive_insert(struct facet_archive *a, const struct facet_archive_row *row,
			 struct facet_err *err)
{
	static const char sql[] =
		"INSERT INTO measurements (id, sample, state, started_ms, finished_ms, path, error,"
		" sigma_median_deg, summary) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)";
	sqlite3_stmt *st = NULL;
	char *summary = row->summary ? json_dumps(row->summary, JSON_COMPACT) : NULL;
	int rc, r = 0;

	if (sqlite3_prepare_v2(a->db, sql, -1, &st, NULL) != SQLITE_OK) {
		free(summary);
		return db_err(a, -EIO, "insert", err);
	}
	sqlite3_bind_int64(st, 1, (sqlite3_int64)row->id);
	bind_text(st, 2, row->sample ? row->sample : "");
	bind_text(st, 3, row->state);
	sqlite3_bind_int64(st, 4, row->started_unix_ms);
	sqlite3_bind_int64(st, 5, row->finished_unix_ms);
	bind_text(st, 6, row->path && *row->path ? row->path : NULL);
	bind_text(st, 7, row->error && *row->error ? row->error : NULL);
	if (isfinite(row->sigma_median_deg))
		sqlite3_bind_double(st, 8, row->sigma_median_deg);
	else
		sqlite3_bind_null(st, 8);
	bind_text(st, 9, summary ? summary : "{}");
	rc = sqlite3_step(st);
	if (rc == SQLITE_CONSTRAINT)
		r = facet_err_set(err,
				  sqlite3_extended_errcode(a->db) == SQLITE_CONSTRAINT_PRIMARYKEY
					  ? -EEXIST : -EINVAL,
				  "%s: measurement %llu: %s", a->path, (unsigned long long)row->id,
				  sqlite3_errmsg(a->db));
	else if (rc != SQLITE_DONE)
		r = db_err(a, rc == SQLITE_BUSY ? -EBUSY : -EIO, "insert", err);
	sqlite3_finalize(st);
	free(summary);
	return r;
}

int facet_archive_max_id(struct facet_archive *a, uint64_t *id, struct facet_err *err)
{
	sqlite3_stmt *st = NULL;
	int r = 0;

	*id = 0;
	if (sqlite3_prepare_v2(a->db, "SELECT COALESCE(MAX(id), 0) FROM measurements", -1, &st,
			       NULL) != SQLITE_OK)
		return db_err(a, -EIO, "max id", err);
	if (sqlite3_step(st) == SQLITE_ROW)
		*id = (uint64_t)sqlite3_column_int64(st, 0);
	else
		r = db_err(a, -EIO, "max id", err);
	sqlite3_finalize(st);
	return r;
}

int facet_archive_mark_pruned(struct facet_archive *a, const char *path, struct facet_err *err)
{
	sqlite3_stmt *st = NULL;
	int r = 0;

	if (sqlite3_prepare_v2(a->db, "UPDATE measurements SET pruned = 1 WHERE path = ?", -1, &st,
			       NULL) != SQLITE_OK)
		return db_err(a, -EIO, "mark pruned", err);
	bind_text(st, 1, path);
	if (sqlite3_step(st) != SQLITE_DONE)
		r = db_err(a, -EIO, "mark pruned", err);
	sqlite3_finalize(st);
	return r;
}

/* ---- reading ----------------------------------------------------------- */

#define ROW_COLUMNS "id, sample, state, started_ms, finished_ms, path, error, sigma_median_deg," \
		    " pruned, summary"

void facet_archive_format_time(int64_t unix_ms, char *buf, size_t len)
{
	time_t t = (time_t)(unix_ms / 1000);
	struct tm tm;
	char date[32];

	if (unix_ms <= 0 || !gmtime_r(&t, &tm) ||
	    !strftime(date, sizeof(date), "%Y-%m-%dT%H:%M:%S", &tm)) {
		snprintf(buf, len, "?");
		return;
	}
	snprintf(buf, len, "%s.%03dZ", date, (int)(unix_ms % 1000));
}

static json_t *text_or_null(sqlite3_stmt *st, int col)
{
	const unsigned char *s = sqlite3_column_text(st, col);

	return s ? json_string((const char *)s) : json_null();
}

/* The pixel counts of the stored summary, for lists that show them. */
static void add_counts(json_t *o, const json_t *summary)
{
	static const char *const keys[] = { "fitted", "sigma_defined" };
	json_t *v;

	for (size_t i = 0; i < sizeof(keys) / sizeof(keys[0]); i++) {
		v = json_object_get(summary, keys[i]);
		json_object_set(o, keys[i], json_is_integer(v) ? v : json_null());
	}
}

/* One row; with_summary adds the stored summary object itself. */
static json_t *row_json(sqlite3_stmt *st, bool with_summary)
{
	const char *text = (const char *)sqlite3_column_text(st, 9);
	json_t *summary;
	int64_t t0 = sqlite3_column_int64(st, 3), t1 = sqlite3_column_int64(st, 4);
	char started[40], finished[40];
	json_t *o;

	facet_archive_format_time(t0, started, sizeof(started));
	facet_archive_format_time(t1, finished, sizeof(finished));
	o = json_pack("{s:I, s:o, s:o, s:s, s:s, s:f}", "id",
		      (json_int_t)sqlite3_column_int64(st, 0), "sample", text_or_null(st, 1), "state",
		      text_or_null(st, 2), "started", started, "finished", finished, "seconds",
		      (double)(t1 - t0) / 1000.0);
	if (!o)
		return NULL;
	json_object_set_new(o, "sigma_alpha_deg_median",
			    sqlite3_column_type(st, 7) == SQLITE_NULL
				    ? json_null() : json_real(sqlite3_column_double(st, 7)));
	json_object_set_new(o, "path", text_or_null(st, 5));
	json_object_set_new(o, "pruned", json_boolean(sqlite3_column_int(st, 8)));
	json_object_set_new(o, "error", text_or_null(st, 6));
	summary = text ? json_loads(text, 0, NULL) : NULL;
	add_counts(o, summary);
	if (with_summary)
		json_object_set_new(o, "summary", summary ? summary : json_object());
	else
		json_decref(summary);
	return o;
}

int facet_archive_history(struct facet_archive *a, const struct facet_archive_query *q,
			  json_t **out, struct facet_err *err)
{
	static const char sql[] = "SELECT " ROW_COLUMNS " FROM measurements"
				  " WHERE (?1 IS NULL OR sample = ?1) AND started_ms >= ?2"
				  " ORDER BY started_ms DESC, id DESC LIMIT ?3";
	sqlite3_stmt *st = NULL;
	json_t *list = json_array();
	int limit = q && q->limit > 0 ? q->limit : FACET_ARCHIVE_DEFAULT_LIMIT, rc;

	*out = NULL;
	if (!list)
		return facet_err_set(err, -ENOMEM, "out of memory");
	if (sqlite3_prepare_v2(a->db, sql, -1, &st, NULL) != SQLITE_OK) {
		json_decref(list);
		return db_err(a, -EIO, "history", err);
	}
	bind_text(st, 1, q ? q->sample : NULL);
	sqlite3_bind_int64(st, 2, q ? q->since_unix_ms : 0);
	sqlite3_bind_int(st, 3, limit > FACET_ARCHIVE_MAX_LIMIT ? FACET_ARCHIVE_MAX_LIMIT : limit);
	while ((rc = sqlite3_step(st)) == SQLITE_ROW)
		json_array_append_new(list, row_json(st, false));
	sqlite3_finalize(st);
	if (rc != SQLITE_DONE) {
		json_decref(list);
		return facet_err_set(err, -EIO, "%s: history: %s", a->path, sqlite3_errstr(rc));
	}
	*out = json_pack("{s:o}", "measurements", list);
	return *out ? 0 : facet_err_set(err, -ENOMEM, "out of memory");
}

static int cmp_names(const void *x, const void *y)
{
	return strcmp(json_string_value(*(json_t *const *)x), json_string_value(*(json_t *const *)y));
}

/* Names in dir (no dot files), sorted; NULL when dir is not a directory. */
static json_t *dir_files(const char *dir)
{
	DIR *d = opendir(dir);
	struct dirent *e;
	json_t **names = NULL, *a;
	size_t n = 0, cap = 0;

	if (!d)
		return NULL;
	while ((e = readdir(d))) {
		if (e->d_name[0] == '.')
			continue;
		if (n == cap) {
			json_t **nn = realloc(names, (cap = cap ? 2 * cap : 16) * sizeof(*nn));
			if (!nn)
				break;
			names = nn;
		}
		names[n++] = json_string(e->d_name);
	}
	closedir(d);
	if (n > 1)   /* names is NULL for an empty directory */
		qsort(names, n, sizeof(*names), cmp_names);
	a = json_array();
	for (size_t i = 0; i < n; i++)
		json_array_append_new(a, names[i]);
	free(names);
	return a;
}

static void add_files(json_t *o)
{
	const char *path = json_string_value(json_object_get(o, "path"));
	char report[4200];
	json_t *files, *rep;

	if (!path)
		return;
	files = dir_files(path);
	if (!files) {
		json_object_set_new(o, "files", json_array());
		return;
	}
	json_object_set_new(o, "files", files);
	snprintf(report, sizeof(report), "%s/report.json", path);
	rep = json_load_file(report, 0, NULL);
	if (rep)
		json_object_set_new(o, "report", rep);
}

static int find_row(struct facet_archive *a, uint64_t id, bool with_summary, json_t **out,
		    struct facet_err *err)
{
	sqlite3_stmt *st = NULL;
	json_t *o = NULL;
	int rc;

	*out = NULL;
	if (sqlite3_prepare_v2(a->db, "SELECT " ROW_COLUMNS " FROM measurements WHERE id = ?", -1,
			       &st, NULL) != SQLITE_OK)
		return db_err(a, -EIO, "show", err);
	sqlite3_bind_int64(st, 1, (sqlite3_int64)id);
	rc = sqlite3_step(st);
	if (rc == SQLITE_ROW)
		o = row_json(st, with_summary);
	sqlite3_finalize(st);
	if (rc == SQLITE_DONE)
		return facet_err_set(err, -ENOENT, "no measurement %llu in %s",
				     (unsigned long long)id, a->path);
	if (!o)
		return facet_err_set(err, -EIO, "%s: show: %s", a->path, sqlite3_errstr(rc));
	*out = o;
	return 0;
}

int facet_archive_get(struct facet_archive *a, uint64_t id, json_t **out, struct facet_err *err)
{
	return find_row(a, id, false, out, err);
}

int facet_archive_show(struct facet_archive *a, uint64_t id, json_t **out, struct facet_err *err)
{
	int r = find_row(a, id, true, out, err);

	if (r == 0)
		add_files(*out);
	return r;
}

/* ---- times ------------------------------------------------------------- */

static bool take_int(const char **p, int digits, int *v)
{
	*v = 0;
	for (int i = 0; i < digits; i++, (*p)++) {
		if (!isdigit((unsigned char)**p))
			return false;
		*v = *v * 10 + (**p - '0');
	}
	return true;
}

static bool take_char(const char **p, char c)
{
	if (**p != c)
		return false;
	(*p)++;
	return true;
}

/* Zone suffix: "", "Z", "+HH:MM", "-HH:MM" (or without the colon). */
static bool take_zone(const char *p, int *offset_s)
{
	int sign, hh, mm = 0;

	*offset_s = 0;
	if (!*p || (p[0] == 'Z' && !p[1]))
		return true;
	if (*p != '+' && *p != '-')
		return false;
	sign = *p++ == '-' ? -1 : 1;
	if (!take_int(&p, 2, &hh))
		return false;
	take_char(&p, ':');
	if (*p && !take_int(&p, 2, &mm))
		return false;
	if (*p || hh > 23 || mm > 59)
		return false;
	*offset_s = sign * (hh * 3600 + mm * 60);
	return true;
}

int facet_archive_parse_time(const char *text, int64_t *unix_ms)
{
	struct tm tm = { 0 };
	const char *p = text;
	int y, mo, d, h = 0, mi = 0, s = 0, off;
	time_t t;

	if (!take_int(&p, 4, &y) || !take_char(&p, '-') || !take_int(&p, 2, &mo) ||
	    !take_char(&p, '-') || !take_int(&p, 2, &d))
		return -EINVAL;
	if (take_char(&p, 'T') || take_char(&p, ' ')) {
		if (!take_int(&p, 2, &h) || !take_char(&p, ':') || !take_int(&p, 2, &mi))
			return -EINVAL;
		if (take_char(&p, ':') && !take_int(&p, 2, &s))
			return -EINVAL;
	}
	if (!take_zone(p, &off) || mo < 1 || mo > 12 || d < 1 || d > 31 || h > 23 || mi > 59 ||
	    s > 60)
		return -EINVAL;
	tm.tm_year = y - 1900;
	tm.tm_mon = mo - 1;
	tm.tm_mday = d;
	tm.tm_hour = h;
	tm.tm_min = mi;
	tm.tm_sec = s;
	t = timegm(&tm);
	if (t == (time_t)-1 || tm.tm_mday != d)
		return -EINVAL;
	*unix_ms = ((int64_t)t - off) * 1000;
	return 0;
}
