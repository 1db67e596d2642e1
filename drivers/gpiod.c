/* gpiod light driver: one GPIO output line per LED, over libgpiod through
 * the backend seam of drivers/gpiod_backend.h.
 *
 * [light] gpio_chip is a chip name ("gpiochip0" -> /dev/gpiochip0), a path
 * ("/dev/gpiochip0") or a label ("pinctrl-bcm2835"), tried in that order;
 * gpio_line is an offset or a line name. Every line is requested once, at
 * open, as an output switched off (consumer "facet"; active_low lines are
 * inverted by the kernel, so a value here is always 1 = LED on). Switching
 * writes "off" to the LED that is on before writing "on" to the next, so
 * two LEDs are never on together; after any failed write every line is
 * written off and the state is unknown until the next successful switch.
 * close writes every line off, then releases the lines. */
#include "drivers/gpiod_backend.h"

#include <dirent.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "common/parse.h"

#define STATE_UNKNOWN (-3)

struct gpiod_chip_slot {
	void *chip;
	char path[FACET_PATH_MAX];
	struct facet_gpiod_chip_info info;
};

struct gpiod_led {
	int chip;                 /* index into chips */
	unsigned offset;
	bool active_low;
	void *line;               /* NULL until requested */
	char id[FACET_ID_MAX];
};

struct gpiod_lights {
	const struct facet_gpiod_backend *be;
	struct gpiod_chip_slot *chips;
	int n_chips, cap_chips;
	struct gpiod_led *leds;
	int n_leds;
	int state;                /* index on, -1 all off, STATE_UNKNOWN */
	char desc[256];
};

static const struct facet_gpiod_backend *current_backend;

void facet_gpiod_backend_set(const struct facet_gpiod_backend *b)
{
	current_backend = b;
}

static const struct facet_gpiod_backend *backend(void)
{
	return current_backend ? current_backend : &facet_gpiod_backend_lib;
}

/* ---- /dev scan, shared by the library backends ----------------------------- */

static int cmp_names(const void *a, const void *b)
{
	const char *x = *(const char *const *)a, *y = *(const char *const *)b;
	size_t lx = strlen(x), ly = strlen(y);
	return lx != ly ? (lx < ly ? -1 : 1) : strcmp(x, y);   /* gpiochip2 < gpiochip10 */
}

int facet_gpiod_list_dev(int (*fn)(const char *path, void *ctx), void *ctx)
{
	char *names[256];
	size_t n = 0;
	int r = 0;
	DIR *d = opendir("/dev");
	struct dirent *e;

	if (!d)
		return -errno;
	while ((e = readdir(d)) != NULL && n < sizeof(names) / sizeof(names[0]))
		if (!strncmp(e->d_name, "gpiochip", 8) && (names[n] = strdup(e->d_name)) != NULL)
			n++;
	closedir(d);
	qsort(names, n, sizeof(names[0]), cmp_names);
	for (size_t i = 0; i < n; i++) {
		char path[300];
		snprintf(path, sizeof(path), "/dev/%s", names[i]);
		if (r == 0)
			r = fn(path, ctx);
		free(names[i]);
	}
	return r;
}

/* ---- resolution ------------------------------------------------------------ */

/* "FILE:LINE: light ID" for messages about one [light] section. */
static void where(const struct facet_config *cfg, const struct facet_light_cfg *lc, char *buf,
		  size_t n)
{
	if (cfg->path[0])
		snprintf(buf, n, "%.300s:%d: light %s", cfg->path, lc->line_no, lc->id);
	else
		snprintf(buf, n, "light %s", lc->id);
}

static int add_chip(struct gpiod_lights *g, void *chip, const char *path)
{
	struct gpiod_chip_slot *s = &g->chips[g->n_chips];
	int r;
	if (g->n_chips >= g->cap_chips)
		return -ENOSPC;
	r = g->be->chip_info(chip, &s->info);
	if (r < 0)
		return r;
	s->chip = chip;
	snprintf(s->path, sizeof(s->path), "%s", path);
	return g->n_chips++;
}

/* Index of the open chip at path, opening it if needed; -ENOENT-like codes
 * mean "not this one". */
static int chip_at(struct gpiod_lights *g, const char *path)
{
	void *chip;
	for (int i = 0; i < g->n_chips; i++)
		if (!strcmp(g->chips[i].path, path))
			return i;
	int r = g->be->chip_open(path, &chip);
	if (r < 0)
		return r;
	r = add_chip(g, chip, path);
	if (r < 0)
		g->be->chip_close(chip);
	return r;
}

static bool not_found(int r)
{
	return r == -ENOENT || r == -ENODEV || r == -ENOTTY || r == -ENXIO || r == -EINVAL;
}

struct label_search {
	struct gpiod_lights *g;
	const char *label;
	int found;                /* chip index, or negative */
};

static int match_label(const char *path, void *ctx)
{
	struct label_search *ls = ctx;
	int idx = chip_at(ls->g, path);
	if (idx < 0)
		return 0;   /* unreadable chips are skipped: another may match */
	if (!strcmp(ls->g->chips[idx].info.label, ls->label)) {
		ls->found = idx;
		return 1;
	}
	return 0;
}

static int resolve_chip(struct gpiod_lights *g, const char *spec, const char *at,
			struct facet_err *err)
{
	char path[FACET_PATH_MAX];
	int r;

	if (!spec[0])
		return facet_err_set(err, -EINVAL, "%s: gpio_chip: required with light_driver = gpiod",
				     at);
	/* name, then path; a chip that exists but cannot be opened is an error
	 * worth saying (permissions), not a reason to try labels */
	snprintf(path, sizeof(path), "%s%.4000s", strchr(spec, '/') ? "" : "/dev/", spec);
	r = chip_at(g, path);
	if (r >= 0)
		return r;
	if (!not_found(r))
		return facet_err_set(err, r, "%s: gpio_chip %s: %s: %s", at, spec, path, strerror(-r));
	struct label_search ls = { g, spec, -1 };
	g->be->list_chips(match_label, &ls);
	if (ls.found >= 0)
		return ls.found;
	return facet_err_set(err, -ENODEV, "%s: gpio_chip %s: no such GPIO chip "
			     "(tried name, path and label)", at, spec);
}

static int resolve_line(struct gpiod_lights *g, int chip, const char *spec, const char *at,
			unsigned *offset, struct facet_err *err)
{
	const struct gpiod_chip_slot *s = &g->chips[chip];
	long v;
	char name[128];

	if (!spec[0])
		return facet_err_set(err, -EINVAL, "%s: gpio_line: required with light_driver = gpiod",
				     at);
	if (facet_parse_long(spec, &v) == 0) {
		if (v < 0 || v >= (long)s->info.num_lines)
			return facet_err_set(err, -ERANGE, "%s: gpio_line %ld: out of range (%s has "
					     "lines 0 to %u)", at, v, s->info.name,
					     s->info.num_lines ? s->info.num_lines - 1 : 0);
		*offset = (unsigned)v;
		return 0;
	}
	for (unsigned i = 0; i < s->info.num_lines; i++) {
		if (g->be->line_name(s->chip, i, name, sizeof(name)) == 0 && !strcmp(name, spec)) {
			*offset = i;
			return 0;
		}
	}
	return facet_err_set(err, -ENOENT, "%s: gpio_line %s: no line of that name on %s (%s)", at,
			     spec, s->info.name, s->info.label);
}

static int check_unique(const struct gpiod_lights *g, int i, const char *at, struct facet_err *err)
{
	for (int k = 0; k < i; k++)
		if (g->leds[k].chip == g->leds[i].chip && g->leds[k].offset == g->leds[i].offset)
			return facet_err_set(err, -EBUSY, "%s: %s line %u is already light %s", at,
					     g->chips[g->leds[i].chip].info.name, g->leds[i].offset,
					     g->leds[k].id);
	return 0;
}

static int setup_led(struct gpiod_lights *g, const struct facet_config *cfg, int i,
		     struct facet_err *err)
{
	const struct facet_light_cfg *lc = &cfg->lights[i];
	struct gpiod_led *led = &g->leds[i];
	char at[400];
	int r;

	where(cfg, lc, at, sizeof(at));
	snprintf(led->id, sizeof(led->id), "%s", lc->id);
	led->active_low = lc->active_low;
	if ((r = resolve_chip(g, lc->gpio_chip, at, err)) < 0)
		return r;
	led->chip = r;
	if ((r = resolve_line(g, led->chip, lc->gpio_line, at, &led->offset, err)) < 0 ||
	    (r = check_unique(g, i, at, err)) < 0)
		return r;
	r = g->be->request_output(g->chips[led->chip].chip, led->offset, led->active_low,
				  FACET_GPIOD_CONSUMER, &led->line);
	if (r < 0) {
		led->line = NULL;
		return facet_err_set(err, r, "%s: %s line %u: cannot request as output: %s%s", at,
				     g->chips[led->chip].info.name, led->offset, strerror(-r),
				     r == -EBUSY ? " (used by another program?)" : "");
	}
	return 0;
}

/* ---- switching --------------------------------------------------------------- */

static int write_led(struct gpiod_lights *g, int i, int value, struct facet_err *err)
{
	const struct gpiod_led *led = &g->leds[i];
	int r = g->be->set_value(led->line, value);
	if (r < 0)
		return facet_err_set(err, r, "light %s (%s line %u): cannot switch %s: %s", led->id,
				     g->chips[led->chip].info.name, led->offset, value ? "on" : "off",
				     strerror(-r));
	return 0;
}

/* Every line off; keeps going past failures, reports the first. */
static int all_off(struct gpiod_lights *g, struct facet_err *err)
{
	int first = 0;
	for (int i = 0; i < g->n_leds; i++) {
		if (!g->leds[i].line)
			continue;
		int r = write_led(g, i, 0, first ? NULL : err);
		if (r < 0 && !first)
			first = r;
	}
	g->state = first ? STATE_UNKNOWN : -1;
	return first;
}

static int gpiod_set(void *priv, int index, struct facet_err *err)
{
	struct gpiod_lights *g = priv;
	int r;

	if (index < -1 || index >= g->n_leds)
		return facet_err_set(err, -EINVAL, "lights: index %d out of range (%d lights)", index,
				     g->n_leds);
	if (index == -1)
		return all_off(g, err);
	if (g->state == STATE_UNKNOWN) {
		if ((r = all_off(g, err)) < 0)
			return r;
	} else if (g->state >= 0 && g->state != index) {
		if ((r = write_led(g, g->state, 0, err)) < 0) {
			all_off(g, NULL);
			g->state = STATE_UNKNOWN;
			return r;
		}
		g->state = -1;
	}
	if ((r = write_led(g, index, 1, err)) < 0) {
		all_off(g, NULL);
		g->state = STATE_UNKNOWN;
		return r;
	}
	g->state = index;
	return 0;
}

/* The lines as the kernel has them: exactly one lit, or none. */
static int gpiod_get(void *priv, int *index)
{
	struct gpiod_lights *g = priv;
	int lit = -1;

	if (!g->be->get_value)
		return -ENOTSUP;
	for (int i = 0; i < g->n_leds; i++) {
		int v, r;
		if (!g->leds[i].line)
			return -EIO;
		if ((r = g->be->get_value(g->leds[i].line, &v)) < 0)
			return r;
		if (v && lit >= 0)
			return -EIO;     /* two lit: not a state facet sets */
		if (v)
			lit = i;
	}
	*index = lit;
	return 0;
}

static void gpiod_close(void *priv)
{
	struct gpiod_lights *g = priv;
	if (!g)
		return;
	if (g->leds) {
		all_off(g, NULL);
		for (int i = 0; i < g->n_leds; i++)
			if (g->leds[i].line)
				g->be->release(g->leds[i].line);
	}
	for (int i = 0; i < g->n_chips; i++)
		g->be->chip_close(g->chips[i].chip);
	free(g->leds);
	free(g->chips);
	free(g);
}

static void describe_init(struct gpiod_lights *g)
{
	size_t len = (size_t)snprintf(g->desc, sizeof(g->desc), "gpiod (%s): %d line(s) on",
				      g->be->version(), g->n_leds);
	/* the chips in use (a label search may have opened others) */
	bool first = true;
	for (int i = 0; i < g->n_chips && len < sizeof(g->desc); i++) {
		bool used = false;
		for (int k = 0; k < g->n_leds && !used; k++)
			used = g->leds[k].chip == i;
		if (!used)
			continue;
		len += (size_t)snprintf(g->desc + len, sizeof(g->desc) - len, "%s %s",
					first ? "" : ",", g->chips[i].info.name);
		first = false;
	}
}

static int gpiod_open(const struct facet_config *cfg, void **priv, struct facet_err *err)
{
	struct gpiod_lights *g;
	int r = 0;

	*priv = NULL;
	if (cfg->n_lights <= 0)
		return facet_err_set(err, -EINVAL, "lights: no [light] sections to drive");
	g = calloc(1, sizeof(*g));
	if (!g)
		return facet_err_set(err, -ENOMEM, "lights: out of memory");
	g->be = backend();
	g->state = -1;
	/* at most one chip per light, plus every chip a label search opens */
	g->cap_chips = cfg->n_lights + 256;
	g->chips = calloc((size_t)g->cap_chips, sizeof(*g->chips));
	g->leds = calloc((size_t)cfg->n_lights, sizeof(*g->leds));
	if (!g->chips || !g->leds) {
		gpiod_close(g);
		return facet_err_set(err, -ENOMEM, "lights: out of memory");
	}
	g->n_leds = cfg->n_lights;
	for (int i = 0; i < g->n_leds && r == 0; i++)
		r = setup_led(g, cfg, i, err);
	if (r < 0) {
		gpiod_close(g);
		return r;
	}
	describe_init(g);
	*priv = g;
	return 0;
}

static const char *gpiod_describe(void *priv)
{
	return ((struct gpiod_lights *)priv)->desc;
}

const struct facet_light_ops facet_light_gpiod_ops = {
	.name = "gpiod",
	.open = gpiod_open,
	.set = gpiod_set,
	.get = gpiod_get,
	.close = gpiod_close,
	.describe = gpiod_describe,
};
