/* Error reporting for library code (model/, io/, config/, drivers/, core/).
 *
 * Library code never logs. Functions that can fail return a negative errno
 * and, when given a non-NULL struct facet_err, fill it with one line of
 * text that names the file, line or field at fault, e.g.
 *   "frames/frameset.json:12: frames[3].exposure_us: must be > 0".
 * The caller (CLI, daemon) decides whether and how to print it. */
#ifndef FACET_COMMON_ERR_H
#define FACET_COMMON_ERR_H

#include <stddef.h>

#define FACET_ERR_MAX 512

struct facet_err {
	char msg[FACET_ERR_MAX];
};

/* Formats msg into err (if err != NULL) and returns code (a negative errno),
 * so that `return facet_err_set(err, -EINVAL, "%s: bad", path);` reads well. */
int facet_err_set(struct facet_err *err, int code, const char *fmt, ...)
	__attribute__((format(printf, 3, 4)));

/* Prepends "prefix: " to an existing message (for adding context). */
void facet_err_prefix(struct facet_err *err, const char *fmt, ...)
	__attribute__((format(printf, 2, 3)));

#endif
