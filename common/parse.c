#include "common/parse.h"

#include <ctype.h>
#include <errno.h>
#include <locale.h>
#include <math.h>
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

int facet_parse_double(const char *s, double *out)
{
	char *end;
	double v;

	if (!s)
		return -EINVAL;
	s = skip_blank(s);
	if (!*s)
		return -EINVAL;
	errno = 0;
	v = strtod_l(s, &end, c_locale());
	if (end == s || *skip_blank(end))
		return -EINVAL;
	if (errno == ERANGE || !isfinite(v))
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
