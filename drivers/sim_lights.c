/* "sim" light driver: a process-wide simulated bench. Its state is one
 * atomic int so the replay camera (drivers/replay.c) can read, at exposure
 * time, which LED is really on; that is what makes a mix-up of light and
 * frame visible in tests instead of silently consistent. */
#include <errno.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>

#include "drivers/light.h"

static atomic_int sim_state = -1;          /* -1 all off, else the index on */
static atomic_ulong sim_switches;
static atomic_ulong sim_overlaps;          /* moments with more than one on */
static atomic_int sim_open_count;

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

static int sim_open(const struct facet_config *cfg, void **priv, struct facet_err *err)
{
	struct sim_lights *s = calloc(1, sizeof(*s));

	if (!s)
		return facet_err_set(err, -ENOMEM, "sim lights: out of memory");
	s->n_lights = cfg->n_lights;
	snprintf(s->text, sizeof(s->text), "sim (%d LEDs)", s->n_lights);
	atomic_fetch_add(&sim_open_count, 1);
	atomic_store(&sim_state, -1);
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
	old = atomic_exchange(&sim_state, -1);
	if (index >= 0) {
		int expected = -1;
		if (!atomic_compare_exchange_strong(&sim_state, &expected, index))
			atomic_fetch_add(&sim_overlaps, 1);
	}
	if (old != index)
		atomic_fetch_add(&sim_switches, 1);
	return 0;
}

static void sim_close(void *priv)
{
	if (!priv)
		return;
	atomic_store(&sim_state, -1);
	atomic_fetch_sub(&sim_open_count, 1);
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
	.close = sim_close,
	.describe = sim_describe,
};
