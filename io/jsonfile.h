/* Durable JSON files for io/: written to a temporary file in the same
 * directory, fsync'd, renamed over the target, directory fsync'd, so a
 * reader sees either the old file or the whole new one. */
#ifndef FACET_IO_JSONFILE_H
#define FACET_IO_JSONFILE_H

#include <jansson.h>

#include "common/err.h"

/* Writes root (indented, keys in insertion order, reals with 17 digits). */
int facet_json_write_atomic(const char *path, const json_t *root, struct facet_err *err);

/* The same text into a new file inside a directory that is committed as a
 * whole (a facet_tmpdir, whose commit fsyncs every file): no temporary,
 * no fsync of its own. */
int facet_json_write_new(const char *path, const json_t *root, struct facet_err *err);

#endif
