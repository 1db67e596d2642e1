#include "common/clock.h"

int64_t facet_clock_ns(clockid_t id)
{
	struct timespec ts;

	clock_gettime(id, &ts);
	return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

int64_t facet_mono_ns(void)
{
	return facet_clock_ns(CLOCK_MONOTONIC);
}

int64_t facet_real_ns(void)
{
	return facet_clock_ns(CLOCK_REALTIME);
}

uint64_t facet_mono_us(void)
{
	return (uint64_t)facet_mono_ns() / 1000;
}
