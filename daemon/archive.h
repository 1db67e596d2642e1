/* facetd's side of the measurement archive (SPEC §9, io/archive.h): the
 * row of each measurement as it ends, retention marking rows pruned, and
 * the JSON forms of a result. The archive handle is
 * shared by the event loop (reads) and the worker (writes); SQLite
 * serialises the two. */
#ifndef FACETD_ARCHIVE_H
#define FACETD_ARCHIVE_H

#include <jansson.h>

#include "config/config.h"
#include "daemon/results.h"
#include "daemon/worker.h"
#include "io/archive.h"

/* Creates [output] directory if needed and opens its archive read-write;
 * NULL (logged) when it cannot be opened: measurements still run. */
struct facet_archive *facetd_archive_open(const struct facet_config *cfg);

/* The result as status, the late measure reply and the archive's summary
 * give it: id, sample, ok, aborted, seconds, then error, or path, counts
 * and statistics medians. */
json_t *facetd_result_json(const struct facetd_result *r);

/* The measurement as the archive, status and MQTT tell it: id, sample,
 * state ("done", "failed", "aborted"), started, finished, seconds,
 * sigma_alpha_deg_median, path, error, and "summary" (counts and
 * statistics, facetd_result_json). */
json_t *facetd_measurement_json(const struct facetd_result *r);

/* Writes the row of a finished measurement; a failure is logged (the
 * measurement's outcome stands). a may be NULL. */
void facetd_archive_record(struct facet_archive *a, const struct facetd_result *r);

/* facetd_pruned_fn for facetd_retention_apply_cb: user is the archive. */
void facetd_archive_pruned(const char *path, void *user);

#endif
