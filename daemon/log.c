#include "daemon/log.h"

#define SD_JOURNAL_SUPPRESS_LOCATION
#include <inttypes.h>
#include <pthread.h>
#include <stdbool.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/uio.h>
#include <time.h>
#include <unistd.h>

#include <systemd/sd-journal.h>

enum sink { SINK_PREFIX, SINK_CONSOLE, SINK_JOURNAL };

static int max_prio = LOG_INFO;
static enum sink sink;
static pthread_once_t sink_once = PTHREAD_ONCE_INIT;

void facetd_log_set_max(int prio)
{
	max_prio = prio;
}

/* systemd sets JOURNAL_STREAM=DEV:INO of the stream it connected to
 * stderr; only when stderr is still that stream is journald listening. */
static bool stderr_is_journal(void)
{
	const char *js = getenv("JOURNAL_STREAM");
	unsigned long long dev, ino;
	struct stat st;

	if (!js || sscanf(js, "%llu:%llu", &dev, &ino) != 2 || fstat(STDERR_FILENO, &st) < 0)
		return false;
	return (unsigned long long)st.st_dev == dev && (unsigned long long)st.st_ino == ino;
}

static void choose_sink(void)
{
	const char *force = getenv("FACETD_LOG");

	if (force && !strcmp(force, "journal"))
		sink = SINK_JOURNAL;
	else if (force && !strcmp(force, "console"))
		sink = SINK_CONSOLE;
	else if (force && !strcmp(force, "prefix"))
		sink = SINK_PREFIX;
	else if (stderr_is_journal())
		sink = SINK_JOURNAL;
	else
		sink = isatty(STDERR_FILENO) ? SINK_CONSOLE : SINK_PREFIX;
}

static const char *prio_word(int prio)
{
	static const char *const words[] = { "emergency: ", "alert: ", "critical: ", "error: ",
					     "warning: ", "notice: ", "", "debug: " };

	return prio >= 0 && prio <= 7 ? words[prio] : "";
}

/* One fprintf per line: stdio locks the stream, so lines from the worker
 * thread and the event loop never interleave. */
static void console_line(int prio, const char *msg)
{
	struct timespec ts;
	struct tm tm;
	char when[32];

	clock_gettime(CLOCK_REALTIME, &ts);
	localtime_r(&ts.tv_sec, &tm);
	strftime(when, sizeof(when), "%Y-%m-%d %H:%M:%S", &tm);
	fprintf(stderr, "%s.%03ld %s%s\n", when, ts.tv_nsec / 1000000, prio_word(prio), msg);
	fflush(stderr);
}

static int add_field(struct iovec *iov, int n, char *buf, size_t len, const char *fmt, ...)
	__attribute__((format(printf, 5, 6)));
static int add_field(struct iovec *iov, int n, char *buf, size_t len, const char *fmt, ...)
{
	va_list ap;
	int k;

	va_start(ap, fmt);
	k = vsnprintf(buf, len, fmt, ap);
	va_end(ap);
	if (k < 0)
		return n;
	iov[n].iov_base = buf;
	iov[n].iov_len = (size_t)k < len ? (size_t)k : len - 1;
	return n + 1;
}

static int journal_send(int prio, const char *msg, const struct facetd_log_meas *m)
{
	char f[8][1200];
	struct iovec iov[8];
	int n = 0;

	n = add_field(iov, n, f[n], sizeof(f[0]), "MESSAGE=%s", msg);
	n = add_field(iov, n, f[n], sizeof(f[0]), "PRIORITY=%d", prio);
	n = add_field(iov, n, f[n], sizeof(f[0]), "SYSLOG_IDENTIFIER=facetd");
	if (m && m->message_id)
		n = add_field(iov, n, f[n], sizeof(f[0]), "MESSAGE_ID=%s", m->message_id);
	if (m && m->id)
		n = add_field(iov, n, f[n], sizeof(f[0]), "FACET_MEASUREMENT=%" PRIu64, m->id);
	if (m && m->sample)
		n = add_field(iov, n, f[n], sizeof(f[0]), "FACET_SAMPLE=%s", m->sample);
	if (m && m->stage)
		n = add_field(iov, n, f[n], sizeof(f[0]), "FACET_STAGE=%s", m->stage);
	if (m && m->result)
		n = add_field(iov, n, f[n], sizeof(f[0]), "FACET_RESULT=%s", m->result);
	return sd_journal_sendv(iov, n);
}

static void emit(int prio, const struct facetd_log_meas *m, const char *fmt, va_list ap)
{
	char line[1024];

	if (prio > max_prio)
		return;
	pthread_once(&sink_once, choose_sink);
	vsnprintf(line, sizeof(line), fmt, ap);
	/* A message must stay one journal entry: no embedded newlines. */
	for (char *p = line; *p; p++)
		if (*p == '\n' || *p == '\r')
			*p = ' ';
	if (sink == SINK_JOURNAL && journal_send(prio, line, m) >= 0)
		return;
	if (sink == SINK_CONSOLE) {
		console_line(prio, line);
		return;
	}
	fprintf(stderr, "<%d>%s\n", prio, line);
	fflush(stderr);
}

void facetd_log(int prio, const char *fmt, ...)
{
	va_list ap;

	va_start(ap, fmt);
	emit(prio, NULL, fmt, ap);
	va_end(ap);
}

void facetd_log_meas(int prio, const struct facetd_log_meas *m, const char *fmt, ...)
{
	va_list ap;

	va_start(ap, fmt);
	emit(prio, m, fmt, ap);
	va_end(ap);
}
