/* The seam between the gpiod light driver (drivers/gpiod.c: configuration
 * -> chip/line resolution, switching order, state) and libgpiod. One
 * backend per libgpiod major version is compiled (drivers/gpiod_v1.c for
 * 1.6, drivers/gpiod_v2.c for 2.x); each exports facet_gpiod_backend_lib.
 * A test installs a fake with facet_gpiod_backend_set() before opening the
 * lights, so the driver logic is tested identically with either version.
 * All functions return 0 or a negative errno. Values are logical (1 = LED
 * on): the backend asks the kernel to invert active-low lines. */
#ifndef FACET_DRIVERS_GPIOD_BACKEND_H
#define FACET_DRIVERS_GPIOD_BACKEND_H

#include <stdbool.h>
#include <stddef.h>

#include "drivers/light.h"

#define FACET_GPIOD_CONSUMER "facet"

struct facet_gpiod_chip_info {
	char name[64];            /* "gpiochip0" */
	char label[128];          /* "pinctrl-bcm2835", "gpio-sim.0-node0" */
	unsigned num_lines;
};

struct facet_gpiod_backend {
	/* Calls fn with the path of every GPIO character device there may be
	 * (stops early when fn returns non-zero and returns that value). */
	int (*list_chips)(int (*fn)(const char *path, void *ctx), void *ctx);
	int (*chip_open)(const char *path, void **chip);
	int (*chip_info)(void *chip, struct facet_gpiod_chip_info *info);
	/* Name of a line ("" when it has none). */
	int (*line_name)(void *chip, unsigned offset, char *buf, size_t n);
	/* Requests one line as an output for consumer, logical value 0. */
	int (*request_output)(void *chip, unsigned offset, bool active_low, const char *consumer,
			      void **line);
	int (*set_value)(void *line, int value);
	void (*release)(void *line);
	void (*chip_close)(void *chip);
	const char *(*version)(void);   /* "libgpiod 1.6.3" */
};

/* The libgpiod backend of this build (gpiod_v1.c or gpiod_v2.c). */
extern const struct facet_gpiod_backend facet_gpiod_backend_lib;

/* Backend used by lights opened from now on; NULL restores the library. */
void facet_gpiod_backend_set(const struct facet_gpiod_backend *b);

/* The chips under /dev ("gpiochip*", in name order): list_chips of both
 * library backends. */
int facet_gpiod_list_dev(int (*fn)(const char *path, void *ctx), void *ctx);

/* The driver's ops table (drivers/gpiod.c), referenced by the registry. */
extern const struct facet_light_ops facet_light_gpiod_ops;

#endif
