/* The measurements the HTTP API serves. A measurement is named by its
 * number in the archive (SPEC §9; what `facet history` lists) or by the
 * name of its result directory under [output] directory
 * ("YYYYmmddTHHMMSSZ-SAMPLE", what the result event carries); nothing
 * else under the output directory can be named. The list itself is the
 * archive's history command (daemon/commands.c). */
#ifndef FACETD_MEASUREMENTS_H
#define FACETD_MEASUREMENTS_H

#include "common/err.h"

struct facet_archive;

#define FACETD_LIST_DEFAULT 50
#define FACETD_LIST_MAX 1000

/* An O_DIRECTORY fd of the result directory of measurement ref, or
 * -ENOENT with err saying why (no such measurement, it failed or was
 * aborted and has no files, retention removed them). archive may be NULL
 * (then only directory names resolve). */
int facetd_measurement_open(struct facet_archive *archive, const char *outdir, const char *ref,
			    struct facet_err *err);

/* An fd of file name directly inside that result (regular files only, no
 * "/", no leading "."), or -ENOENT. */
int facetd_measurement_file(int dirfd, const char *name);

#endif
