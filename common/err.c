#include "common/err.h"

#include <stdarg.h>
#include <stdio.h>
#include <string.h>

int facet_err_set(struct facet_err *err, int code, const char *fmt, ...)
{
	if (err) {
		va_list ap;
		va_start(ap, fmt);
		vsnprintf(err->msg, sizeof(err->msg), fmt, ap);
		va_end(ap);
	}
	return code;
}

void facet_err_prefix(struct facet_err *err, const char *fmt, ...)
{
	char buf[FACET_ERR_MAX];
	size_t n;
	va_list ap;

	if (!err)
		return;
	va_start(ap, fmt);
	vsnprintf(buf, sizeof(buf), fmt, ap);
	va_end(ap);
	n = strlen(buf);
	/* buf = prefix ": " old, truncated to fit. */
	if (n + 2 < sizeof(buf)) {
		memcpy(buf + n, ": ", 3);
		n += 2;
		size_t old = strnlen(err->msg, sizeof(err->msg) - 1);
		if (old > sizeof(buf) - 1 - n)
			old = sizeof(buf) - 1 - n;
		memcpy(buf + n, err->msg, old);
		buf[n + old] = 0;
	}
	memcpy(err->msg, buf, sizeof(buf));
}
