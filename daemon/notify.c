#include "daemon/notify.h"

#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include <systemd/sd-daemon.h>

#include "daemon/log.h"

static uint64_t watchdog_half_usec;
static sd_event_source *watchdog_src; /* lives as long as the loop */

static void notify(const char *text)
{
	int r = sd_notify(0, text);

	if (r < 0)
		log_debug("sd_notify: %s", strerror(-r));
}

void facetd_notify_ready(const char *status)
{
	char buf[320];

	snprintf(buf, sizeof(buf), "READY=1\nSTATUS=%s", status);
	notify(buf);
}

void facetd_notify_status(const char *status)
{
	char buf[320];

	snprintf(buf, sizeof(buf), "STATUS=%s", status);
	notify(buf);
}

void facetd_notify_stopping(void)
{
	notify("STOPPING=1\nSTATUS=stopping");
}

static int on_watchdog(sd_event_source *src, uint64_t usec, void *user)
{
	(void)user;
	notify("WATCHDOG=1");
	sd_event_source_set_time(src, usec + watchdog_half_usec);
	sd_event_source_set_enabled(src, SD_EVENT_ON);
	return 0;
}

int facetd_notify_watchdog_setup(sd_event *ev)
{
	uint64_t usec = 0;
	int r = sd_watchdog_enabled(0, &usec);

	if (r <= 0)
		return r;
	watchdog_half_usec = usec / 2 ? usec / 2 : 1;
	notify("WATCHDOG=1");
	r = sd_event_add_time_relative(ev, &watchdog_src, CLOCK_MONOTONIC, watchdog_half_usec, 0, on_watchdog,
				       NULL);
	if (r < 0) {
		log_err("watchdog timer: %s", strerror(-r));
		return r;
	}
	log_info("watchdog: keep-alive every %.3f s", (double)watchdog_half_usec / 1e6);
	return 1;
}
