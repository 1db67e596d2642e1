/* The measurements the HTTP API lists and serves. This is the one place
 * that knows where they come from: today the result directories under
 * [output] directory (each "YYYYmmddTHHMMSSZ-SAMPLE" with its report.json,
 * the directory name being the measurement's id); an archive replaces
 * facetd_measurements_list() and keeps the same answer. */
#ifndef FACETD_MEASUREMENTS_H
#define FACETD_MEASUREMENTS_H

#include <jansson.h>

#include "common/err.h"

#define FACETD_LIST_DEFAULT 50
#define FACETD_LIST_MAX 1000

/* {"measurements": [{"id", "sample", "state", "started", "finished",
 * "sigma_alpha_deg_median", "fitted", "warnings", "path"}, ...]}, newest
 * first; sample (NULL: all) filters by sample id, at most limit rows. */
json_t *facetd_measurements_list(const char *outdir, const char *sample, int limit,
				 struct facet_err *err);

/* An O_DIRECTORY fd of result id, or -ENOENT when id is not the name of a
 * finished result (nothing else under outdir can be named). */
int facetd_measurement_open(const char *outdir, const char *id);

/* An fd of file name directly inside that result (regular files only, no
 * "/", no leading "."), or -ENOENT. */
int facetd_measurement_file(int dirfd, const char *name);

#endif
