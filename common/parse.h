/* Checked, locale-independent number parsing (never atoi/atof). */
#ifndef FACET_COMMON_PARSE_H
#define FACET_COMMON_PARSE_H

#include <stdbool.h>
#include <stddef.h>

/* Whole string must be a finite number (leading/trailing blanks allowed).
 * Return 0 or -EINVAL (not a number) / -ERANGE (out of range). */
int facet_parse_double(const char *s, double *out);
int facet_parse_long(const char *s, long *out);
/* true/false/yes/no/on/off/1/0 (case-insensitive). */
int facet_parse_bool(const char *s, bool *out);
/* Comma-separated list of doubles; returns count (<= max) or negative errno
 * (-E2BIG when more than max values). */
int facet_parse_double_list(const char *s, double *out, size_t max);

#endif
