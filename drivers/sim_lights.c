/* "sim" light driver: a process-wide simulated bench. Its state is one
 * atomic int so the replay camera (drivers/replay.c) can read, at exposure
 * time, which LED is really on; that is what makes a mix-up of light and
 * frame visible in tests instead of silently consistent. It also keeps the
 * times of its last SIM_HISTORY switches, so a simulated sensor can ask
 * which LED was lit during an exposure that is already over. */
#include <errno.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "drivers/light.h"

#define SIM_HISTORY 4096

static atomic_int sim_state = -1;          /* -1 all off, else the index on */
static atomic_ulong sim_switches;
static atomic_ulong sim_overlaps;          /* moments with more than one on */

/* Faults a test asks for through FACET_SIM_LIGHTS_FAULT (read at open):
 * "unreadable" (reading the state fails, as a gpiochip that went away) or
 * "off-fails=N" (the Nth switch to all-off after open fails, once). */
static atomic_bool sim_unreadable;
static atomic_int sim_off_fails_in;        /* 0: no fault armed */
static atomic_bool sim_off_armed;          /* armed once per process */

/* Ring of (time, state from then on), CLOCK_MONOTONIC. */
static pthread_mutex_t hist_mtx = PTHREAD_MUTEX_INITIALIZER;
static struct { int64_t t_ns; int state; } hist[SIM_HISTORY];
static unsigned long hist_n;

static void hist_add(int state)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	pthread_mutex_lock(&hist_mtx);
	hist[hist_n % SIM_HISTORY].t_ns = (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
	hist[hist_n % SIM_HISTORY].state = state;
	hist_n++;
	pthread_mutex_unlock(&hist_mtx);
}

int facet_sim_lights_during(int64_t from_ns, int64_t to_ns)
{
	int state = FACET_LIGHT_UNKNOWN;
	unsigned long first;

	pthread_mutex_lock(&hist_mtx);
	first = hist_n > SIM_HISTORY ? hist_n - SIM_HISTORY : 0;
	/* Newest first: entries after to_ns do not matter; the first one at
	 * or before from_ns gives the state the interval began in. */
	for (unsigned long i = hist_n; i-- > first;) {
		int64_t t = hist[i % SIM_HISTORY].t_ns;
		if (t > to_ns)
			continue;
		if (state != FACET_LIGHT_UNKNOWN && hist[i % SIM_HISTORY].state != state) {
			state = FACET_LIGHT_MIXED;
			break;
		}
		state = hist[i % SIM_HISTORY].state;
		if (t <= from_ns)
			break;
		if (i == first)
			state = FACET_LIGHT_UNKNOWN;   /* history does not reach from_ns */
	}
	pthread_mutex_unlock(&hist_mtx);
	return state;
}

struct sim_lights {
	int n_lights;
	char text[64];
};

int facet_sim_lights_current(void)
{
	return atomic_load(&sim_state);
}

unsigned long facet_sim_lights_switches(void)
{
	return atomic_load(&sim_switches);
}

/* Not in light.h's original list: the overlap counter for tests. */
unsigned long facet_sim_lights_overlaps(void)
{
	return atomic_load(&sim_overlaps);
}

static void arm_faults(void)
{
	const char *f = getenv("FACET_SIM_LIGHTS_FAULT");
	int n = 0;

	atomic_store(&sim_unreadable, f && !strcmp(f, "unreadable"));
	if (f && sscanf(f, "off-fails=%d", &n) == 1 && n > 0 && !atomic_exchange(&sim_off_armed, true))
		atomic_store(&sim_off_fails_in, n);
}

static int sim_open(const struct facet_config *cfg, void **priv, struct facet_err *err)
{
	struct sim_lights *s = calloc(1, sizeof(*s));

	if (!s)
		return facet_err_set(err, -ENOMEM, "sim lights: out of memory");
	s->n_lights = cfg->n_lights;
	snprintf(s->text, sizeof(s->text), "sim (%d LEDs)", s->n_lights);
	atomic_store(&sim_state, -1);
	hist_add(-1);
	arm_faults();
	*priv = s;
	return 0;
}

/* Off first, then on: the state goes through -1, so there is never a
 * moment with two LEDs on. A compare-exchange failing means someone else
 * switched concurrently; that would be two owners of one bench. */
static int sim_set(void *priv, int index, struct facet_err *err)
{
	struct sim_lights *s = priv;
	int old;

	if (index < -1 || index >= s->n_lights)
		return facet_err_set(err, -EINVAL, "sim lights: index %d out of range (%d LEDs)", index,
				     s->n_lights);
	if (index == -1 && atomic_load(&sim_off_fails_in) > 0 &&
	    atomic_fetch_sub(&sim_off_fails_in, 1) == 1)
		return facet_err_set(err, -EIO, "sim lights: switching all off failed (injected fault)");
	old = atomic_exchange(&sim_state, -1);
	if (index >= 0) {
		int expected = -1;
		if (!atomic_compare_exchange_strong(&sim_state, &expected, index))
			atomic_fetch_add(&sim_overlaps, 1);
	}
	if (old != index) {
		atomic_fetch_add(&sim_switches, 1);
		hist_add(index);
	}
	return 0;
}

static int sim_get(void *priv, int *index)
{
	(void)priv;
	if (atomic_load(&sim_unreadable))
		return -EIO;
	*index = atomic_load(&sim_state);
	return 0;
}

static void sim_close(void *priv)
{
	if (!priv)
		return;
	if (atomic_exchange(&sim_state, -1) != -1)
		hist_add(-1);
	free(priv);
}

static const char *sim_describe(void *priv)
{
	struct sim_lights *s = priv;
	return s->text;
}

const struct facet_light_ops facet_light_sim_ops = {
	.name = "sim",
	.open = sim_open,
	.set = sim_set,
	.get = sim_get,
	.close = sim_close,
	.describe = sim_describe,
};
