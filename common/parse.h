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

/* UTF-8 (text that reaches JSON must be valid UTF-8; NUL counts as
 * invalid). *bad_at (if given) gets the offset of the first bad byte. */
bool facet_utf8_valid(const char *s, size_t len, size_t *bad_at);
/* The longest prefix of s of at most max bytes that ends on a character
 * boundary (for truncating without splitting a character). */
size_t facet_utf8_prefix(const char *s, size_t max);
/* Any C0 control character or DEL in s. */
bool facet_has_ctrl(const char *s);
/* s[0..len) made safe to print: control characters, backslashes and bytes
 * that are not UTF-8 become \xNN / \\; cut at a character or escape
 * boundary to fit size (always NUL-terminated). Returns the length. */
size_t facet_escape_text(const char *s, size_t len, char *out, size_t size);

#endif
