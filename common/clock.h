/* Clock readings in nanoseconds. Monotonic for durations, deadlines and
 * frame times; realtime for the wall-clock times written into reports. */
#ifndef FACET_COMMON_CLOCK_H
#define FACET_COMMON_CLOCK_H

#include <stdint.h>
#include <time.h>

/* Nanoseconds of clock id (CLOCK_MONOTONIC, CLOCK_REALTIME, CLOCK_BOOTTIME). */
int64_t facet_clock_ns(clockid_t id);
int64_t facet_mono_ns(void);
int64_t facet_real_ns(void);
/* Monotonic microseconds, for the daemon's uptime and timers. */
uint64_t facet_mono_us(void);

#endif
