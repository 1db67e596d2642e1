#include "daemon/log.h"

#include <stdarg.h>
#include <stdio.h>
#include <string.h>

static int max_prio = LOG_INFO;

void facetd_log_set_max(int prio)
{
	max_prio = prio;
}

void facetd_log(int prio, const char *fmt, ...)
{
	char line[1024];
	va_list ap;

	if (prio > max_prio)
		return;
	va_start(ap, fmt);
	vsnprintf(line, sizeof(line), fmt, ap);
	va_end(ap);
	/* A message must stay one journal entry: no embedded newlines. */
	for (char *p = line; *p; p++)
		if (*p == '\n' || *p == '\r')
			*p = ' ';
	/* One fprintf per line: stdio locks the stream, so lines from the
	 * worker thread and the event loop never interleave. */
	fprintf(stderr, "<%d>%s\n", prio, line);
	fflush(stderr);
}
