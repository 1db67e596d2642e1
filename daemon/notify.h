/* systemd service notifications (sd_notify): READY=1, STATUS=, STOPPING=1
 * and the watchdog keep-alive. Without NOTIFY_SOCKET these do nothing. */
#ifndef FACETD_NOTIFY_H
#define FACETD_NOTIFY_H

#include <systemd/sd-event.h>

void facetd_notify_ready(const char *status);
void facetd_notify_status(const char *status);
void facetd_notify_stopping(void);
/* When WatchdogSec= is set (WATCHDOG_USEC for our WATCHDOG_PID), sends
 * WATCHDOG=1 from the loop every half period: a stuck loop stops them. */
int facetd_notify_watchdog_setup(sd_event *ev);

#endif
