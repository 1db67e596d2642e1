/* Light drivers: all off, exactly one on, state query. Implementations:
 * "sim" (drivers/sim_lights.c; its state is readable by the replay camera)
 * and "gpiod" (drivers/gpiod.c over libgpiod v1.6 or v2, chosen at build
 * time). Lines are requested once in open and released in close; close
 * switches everything off first. No logging. */
#ifndef FACET_DRIVERS_LIGHT_H
#define FACET_DRIVERS_LIGHT_H

#include <stdint.h>

#include "common/err.h"
#include "config/config.h"

/* Light states besides an index and -1 (all off). */
#define FACET_LIGHT_UNKNOWN (-3)   /* a switch failed or the lines cannot be read */
#define FACET_LIGHT_MIXED (-4)     /* changed during an interval (sim history) */

struct facet_lights;

struct facet_light_ops {
	const char *name;
	int (*open)(const struct facet_config *cfg, void **priv, struct facet_err *err);
	/* index in [0, n_lights) switches that one on and every other off
	 * (off first, then on: never two at once); -1 switches all off. */
	int (*set)(void *priv, int index, struct facet_err *err);
	/* Optional: reads the lines back; *index = the one lit, -1 none.
	 * A negative errno when they cannot be read (or more than one is
	 * lit): the state is then reported as FACET_LIGHT_UNKNOWN. */
	int (*get)(void *priv, int *index);
	void (*close)(void *priv);           /* all off, then release */
	const char *(*describe)(void *priv);
};

const struct facet_light_ops *facet_light_driver(enum facet_light_driver d);

int facet_lights_open(const struct facet_config *cfg, struct facet_lights **out, struct facet_err *err);
int facet_lights_set(struct facet_lights *l, int index, struct facet_err *err);
/* The index lit, -1 all off, FACET_LIGHT_UNKNOWN after a failed switch or
 * when the driver cannot read its lines back. */
int facet_lights_state(const struct facet_lights *l);
const char *facet_lights_describe(const struct facet_lights *l);
void facet_lights_close(struct facet_lights *l);        /* all off; accepts NULL */

/* The sim driver's shared state, read by the replay camera so that it
 * serves the frame for the LED that is actually on (-1 = all off). One
 * process-wide sim bench; thread-safe (atomic). */
int facet_sim_lights_current(void);
/* Number of switch operations so far and of moments when more than one LED
 * was on (always 0 unless broken) — for tests. */
unsigned long facet_sim_lights_switches(void);
unsigned long facet_sim_lights_overlaps(void);
/* The sim bench's state throughout [from_ns, to_ns] (CLOCK_MONOTONIC): the
 * index lit, -1 all off, FACET_LIGHT_MIXED when it changed within, or
 * FACET_LIGHT_UNKNOWN before the history kept (4096 switches). */
int facet_sim_lights_during(int64_t from_ns, int64_t to_ns);

#endif
