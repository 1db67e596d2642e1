/* The measurement archive (SPEC §9): one SQLite database, one row per
 * measurement facetd started (done, failed or aborted), written when it
 * ends. WAL journal, synchronous=FULL (a row that was reported written
 * survives a crash or power loss), schema version in PRAGMA user_version
 * with forward migrations. facetd writes; `facet history|show` read it
 * through facetd or, read-only, directly when facetd is down.
 * No logging: every failure comes back in struct facet_err. */
#ifndef FACET_IO_ARCHIVE_H
#define FACET_IO_ARCHIVE_H

#include <stdbool.h>
#include <stdint.h>

#include <jansson.h>

#include "common/err.h"
#include "config/config.h"

/* [output] database of cfg: absolute, or relative to [output] directory.
 * -ENAMETOOLONG when it does not fit. */
int facet_archive_path(const struct facet_config *cfg, char *out, size_t len);

/* Schema version this build writes (and the newest it reads). */
#define FACET_ARCHIVE_SCHEMA 1

struct facet_archive;

/* Opens (read-write: creating and migrating it) the database at path.
 * Read-only opens never create or migrate; they also work on a directory
 * the caller cannot write when no writer is running. */
int facet_archive_open(const char *path, bool readonly, struct facet_archive **out,
		       struct facet_err *err);
/* Accepts NULL. */
void facet_archive_close(struct facet_archive *a);

/* The schema version of the open database. */
int facet_archive_schema(struct facet_archive *a);

/* One finished measurement. Strings may be NULL (stored as NULL). */
struct facet_archive_row {
	uint64_t id;
	const char *sample;
	const char *state;            /* "done", "failed" or "aborted" */
	int64_t started_unix_ms, finished_unix_ms;
	const char *path;             /* result directory (done only) */
	const char *error;            /* failed/aborted: why */
	double sigma_median_deg;      /* NaN: none */
	const json_t *summary;        /* object: counts, statistics (may be NULL) */
};

/* Inserts the row (its id must be new: -EEXIST otherwise). */
int facet_archive_insert(struct facet_archive *a, const struct facet_archive_row *row,
			 struct facet_err *err);

/* Highest id in the archive (0 when empty); ids continue from it. */
int facet_archive_max_id(struct facet_archive *a, uint64_t *id, struct facet_err *err);

/* Marks the row(s) whose result directory is path as pruned (files
 * removed by retention); the row itself stays. */
int facet_archive_mark_pruned(struct facet_archive *a, const char *path, struct facet_err *err);

struct facet_archive_query {
	const char *sample;           /* NULL: every sample */
	int64_t since_unix_ms;        /* 0: no bound; rows started at or after it */
	int limit;                    /* <= 0: FACET_ARCHIVE_DEFAULT_LIMIT */
};

#define FACET_ARCHIVE_DEFAULT_LIMIT 50
#define FACET_ARCHIVE_MAX_LIMIT 100000

/* {"measurements": [row, ...]}, newest first. Each row: id, sample, state,
 * started, finished (ISO 8601 UTC), seconds, sigma_alpha_deg_median, path,
 * pruned, error, and the summary's pixel counts fitted and sigma_defined
 * (null when the measurement has none). */
int facet_archive_history(struct facet_archive *a, const struct facet_archive_query *q,
			  json_t **out, struct facet_err *err);

/* One row as in history (no files are read). -ENOENT when there is no
 * such id. */
int facet_archive_get(struct facet_archive *a, uint64_t id, json_t **out, struct facet_err *err);

/* One row as in history plus "summary" and, when the result directory
 * still exists, "files" (names in it) and "report" (its report.json).
 * -ENOENT when there is no such id. */
int facet_archive_show(struct facet_archive *a, uint64_t id, json_t **out, struct facet_err *err);

/* "2026-12-16", "2026-12-16T05:42", "2026-12-16T05:42:01Z",
 * "2026-12-16T05:42:01+01:00" -> milliseconds since the epoch. Without a
 * zone the time is UTC. -EINVAL for anything else. */
int facet_archive_parse_time(const char *text, int64_t *unix_ms);

/* Milliseconds since the epoch -> "2026-12-16T05:42:01.123Z". */
void facet_archive_format_time(int64_t unix_ms, char *buf, size_t len);

#endif
