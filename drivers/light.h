/* Light drivers: all off, exactly one on, state query. Implementations:
 * "sim" (drivers/sim_lights.c; its state is readable by the replay camera)
 * and "gpiod" (drivers/gpiod.c over libgpiod v1.6 or v2, chosen at build
 * time). Lines are requested once in open and released in close; close
 * switches everything off first. No logging. */
#ifndef FACET_DRIVERS_LIGHT_H
#define FACET_DRIVERS_LIGHT_H

#include "common/err.h"
#include "config/config.h"

struct facet_lights;

struct facet_light_ops {
	const char *name;
	int (*open)(const struct facet_config *cfg, void **priv, struct facet_err *err);
	/* index in [0, n_lights) switches that one on and every other off
	 * (off first, then on: never two at once); -1 switches all off. */
	int (*set)(void *priv, int index, struct facet_err *err);
	void (*close)(void *priv);           /* all off, then release */
	const char *(*describe)(void *priv);
};

const struct facet_light_ops *facet_light_driver(enum facet_light_driver d);

int facet_lights_open(const struct facet_config *cfg, struct facet_lights **out, struct facet_err *err);
int facet_lights_set(struct facet_lights *l, int index, struct facet_err *err);
int facet_lights_state(const struct facet_lights *l);   /* -1 all off */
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

#endif
