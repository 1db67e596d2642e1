#include "common/parse.h"

#include <ctype.h>
#include <errno.h>
#include <float.h>
#include <locale.h>
#include <math.h>
#include <stdio.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

/* strtod() honours LC_NUMERIC; config files and manifests are always written
 * with '.', so parse in the C locale whatever the process locale is. */
static locale_t c_loc;
static pthread_once_t c_loc_once = PTHREAD_ONCE_INIT;

static void make_c_locale(void)
{
	c_loc = newlocale(LC_NUMERIC_MASK, "C", (locale_t)0);
}

static locale_t c_locale(void)
{
	pthread_once(&c_loc_once, make_c_locale);
	return c_loc;
}

static const char *skip_blank(const char *s)
{
	while (*s && isspace((unsigned char)*s))
		s++;
	return s;
}

static bool is_hex(const char *s)
{
	if (*s == '+' || *s == '-')
		s++;
	return s[0] == '0' && (s[1] == 'x' || s[1] == 'X');
}

int facet_parse_double(const char *s, double *out)
{
	char *end;
	double v;

	if (!s)
		return -EINVAL;
	s = skip_blank(s);
	if (!*s)
		return -EINVAL;
	/* Decimal only: strtod would take "0x1p9" where strtol refuses "0x80". */
	if (is_hex(s))
		return -EINVAL;
	errno = 0;
	v = strtod_l(s, &end, c_locale());
	if (end == s || *skip_blank(end))
		return -EINVAL;
	/* ERANGE on underflow still gives the nearest subnormal ("1e-320"):
	 * a finite number. Only a value that rounds to 0 or overflows is out
	 * of range. */
	if (!isfinite(v) || (errno == ERANGE && (fabs(v) > DBL_MIN || v == 0)))
		return -ERANGE;
	*out = v;
	return 0;
}

int facet_parse_long(const char *s, long *out)
{
	char *end;
	long v;

	if (!s)
		return -EINVAL;
	s = skip_blank(s);
	if (!*s)
		return -EINVAL;
	errno = 0;
	v = strtol(s, &end, 10);
	if (end == s || *skip_blank(end))
		return -EINVAL;
	if (errno == ERANGE)
		return -ERANGE;
	*out = v;
	return 0;
}

int facet_parse_bool(const char *s, bool *out)
{
	static const char *const yes[] = { "true", "yes", "on", "1" };
	static const char *const no[] = { "false", "no", "off", "0" };
	char buf[16];
	size_t n;

	if (!s)
		return -EINVAL;
	s = skip_blank(s);
	n = strlen(s);
	while (n && isspace((unsigned char)s[n - 1]))
		n--;
	if (n == 0 || n >= sizeof(buf))
		return -EINVAL;
	memcpy(buf, s, n);
	buf[n] = 0;
	for (size_t i = 0; i < 4; i++) {
		if (!strcasecmp(buf, yes[i])) {
			*out = true;
			return 0;
		}
		if (!strcasecmp(buf, no[i])) {
			*out = false;
			return 0;
		}
	}
	return -EINVAL;
}

int facet_parse_double_list(const char *s, double *out, size_t max)
{
	char buf[1024];
	char *save = NULL, *tok;
	size_t n = 0;

	if (!s || strlen(s) >= sizeof(buf))
		return -EINVAL;
	strcpy(buf, s);
	if (!*skip_blank(buf))
		return -EINVAL;
	/* Reject empty items ("1,,2", trailing comma): strtok_r would skip them. */
	for (const char *p = buf, *start = buf;; p++) {
		if (*p == ',' || *p == 0) {
			const char *q = skip_blank(start);
			if (q == p)
				return -EINVAL;
			if (!*p)
				break;
			start = p + 1;
		}
	}
	for (tok = strtok_r(buf, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
		double v;
		int r = facet_parse_double(tok, &v);
		if (r < 0)
			return r;
		if (n == max)
			return -E2BIG;
		out[n++] = v;
	}
	return (int)n;
}

/* Length of the UTF-8 sequence starting at s (at most n bytes), 0 when it
 * is not a valid, shortest-form, non-surrogate one. */
static size_t utf8_seq(const unsigned char *s, size_t n)
{
	unsigned c = s[0];
	size_t len = c < 0x80 ? 1 : (c & 0xe0) == 0xc0 ? 2 : (c & 0xf0) == 0xe0 ? 3 : (c & 0xf8) == 0xf0 ? 4 : 0;
	unsigned cp;

	if (len == 0 || len > n || (len == 2 && c < 0xc2))
		return 0;
	cp = len == 1 ? c : c & (0x7fu >> len);
	for (size_t i = 1; i < len; i++) {
		if ((s[i] & 0xc0) != 0x80)
			return 0;
		cp = cp << 6 | (s[i] & 0x3f);
	}
	if ((len == 3 && (cp < 0x800 || (cp >= 0xd800 && cp <= 0xdfff))) ||
	    (len == 4 && (cp < 0x10000 || cp > 0x10ffff)))
		return 0;
	return len;
}

bool facet_utf8_valid(const char *s, size_t len, size_t *bad_at)
{
	const unsigned char *u = (const unsigned char *)s;

	for (size_t i = 0; i < len;) {
		size_t k = utf8_seq(u + i, len - i);
		if (k == 0 || u[i] == 0) {
			if (bad_at)
				*bad_at = i;
			return false;
		}
		i += k;
	}
	return true;
}

size_t facet_utf8_prefix(const char *s, size_t max)
{
	const unsigned char *u = (const unsigned char *)s;
	size_t n = strlen(s), i = 0;

	while (i < n) {
		size_t k = utf8_seq(u + i, n - i);
		if (k == 0)
			k = 1;   /* an invalid byte is one unit */
		if (i + k > max)
			break;
		i += k;
	}
	return i;
}

bool facet_has_ctrl(const char *s)
{
	for (const unsigned char *p = (const unsigned char *)s; *p; p++)
		if (*p < 0x20 || *p == 0x7f)
			return true;
	return false;
}

size_t facet_escape_text(const char *s, size_t len, char *out, size_t size)
{
	const unsigned char *u = (const unsigned char *)s;
	size_t o = 0;

	if (size == 0)
		return 0;
	for (size_t i = 0; i < len;) {
		size_t k = utf8_seq(u + i, len - i);
		char esc[8];
		const char *piece = esc;
		size_t plen;
		if (k == 1 && u[i] == '\\') {
			piece = "\\\\";
			plen = 2;
		} else if (k == 1 && (u[i] < 0x20 || u[i] == 0x7f)) {
			plen = (size_t)snprintf(esc, sizeof(esc), "\\x%02x", u[i]);
		} else if (k == 0) {
			plen = (size_t)snprintf(esc, sizeof(esc), "\\x%02x", u[i]);
			k = 1;
		} else {
			piece = s + i;
			plen = k;
		}
		if (o + plen >= size)
			break;   /* whole characters or escapes only */
		memcpy(out + o, piece, plen);
		o += plen;
		i += k;
	}
	out[o] = '\0';
	return o;
}
