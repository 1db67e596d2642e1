/* facetd logging. Only daemon/ logs; library code returns errors instead.
 *
 * Where the lines go is chosen once, from how facetd was started:
 *  - under systemd (JOURNAL_STREAM names facetd's stderr): native journal
 *    entries by sd_journal_send(), with PRIORITY, SYSLOG_IDENTIFIER=facetd
 *    and, for measurements, the structured fields below;
 *  - stderr a terminal: readable lines "2026-12-16 07:30:01.123 warning: ...";
 *  - otherwise (a pipe or file): one line per message with the sd-daemon
 *    priority prefix "<4>...", which log collectors turn into a priority.
 * FACETD_LOG=journal|console|prefix in the environment overrides the choice.
 *
 * Journal fields of measurement messages (journalctl -o verbose shows them;
 * `journalctl FACET_MEASUREMENT=7` selects one measurement):
 *   FACET_MEASUREMENT  the measurement id       FACET_SAMPLE  its sample id
 *   FACET_STAGE        record|merge|fit|write|done|aborted|failed
 *   FACET_RESULT       the result directory (when finished)
 *   MESSAGE_ID         FACETD_MSGID_START / _FINISH / _ABORT / _FAULT
 *   (`journalctl MESSAGE_ID=...` lists every finished measurement). */
#ifndef FACETD_LOG_H
#define FACETD_LOG_H

#include <stdint.h>
#include <syslog.h>

#define FACETD_MSGID_START "c7fe04420812485ea0f1854ba3fa007d"
#define FACETD_MSGID_FINISH "0f019772b9614c11901d1a574829a835"
#define FACETD_MSGID_ABORT "e0981004829148c2bdfc1de22953ccb2"
#define FACETD_MSGID_FAULT "40129fe916474922a4f86693d3e1ca1f"
#define FACETD_MSGID_STAGE "36d570f838dd47638a9a5c5787e4a56c"

void facetd_log(int prio, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

/* What a measurement message is about; NULL/0 members are left out. */
struct facetd_log_meas {
	const char *message_id;
	uint64_t id;
	const char *sample, *stage, *result;
};

void facetd_log_meas(int prio, const struct facetd_log_meas *m, const char *fmt, ...)
	__attribute__((format(printf, 3, 4)));

/* Messages at a priority numerically above this are dropped (LOG_INFO by
 * default, LOG_DEBUG with FACETD_DEBUG=1 in the environment). */
void facetd_log_set_max(int prio);

#define log_err(...) facetd_log(LOG_ERR, __VA_ARGS__)
#define log_warn(...) facetd_log(LOG_WARNING, __VA_ARGS__)
#define log_notice(...) facetd_log(LOG_NOTICE, __VA_ARGS__)
#define log_info(...) facetd_log(LOG_INFO, __VA_ARGS__)
#define log_debug(...) facetd_log(LOG_DEBUG, __VA_ARGS__)

#endif
