/* facetd logging: one line per message on stderr with an sd-daemon
 * priority prefix ("<3>..."), which journald turns into the priority of the
 * entry. Only daemon/ logs; library code returns errors instead. */
#ifndef FACETD_LOG_H
#define FACETD_LOG_H

#include <syslog.h>

void facetd_log(int prio, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

/* Messages at a priority numerically above this are dropped (LOG_INFO by
 * default, LOG_DEBUG with FACETD_DEBUG=1 in the environment). */
void facetd_log_set_max(int prio);

#define log_err(...) facetd_log(LOG_ERR, __VA_ARGS__)
#define log_warn(...) facetd_log(LOG_WARNING, __VA_ARGS__)
#define log_notice(...) facetd_log(LOG_NOTICE, __VA_ARGS__)
#define log_info(...) facetd_log(LOG_INFO, __VA_ARGS__)
#define log_debug(...) facetd_log(LOG_DEBUG, __VA_ARGS__)

#endif
