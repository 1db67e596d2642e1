/* drivers/gpiod.c against a fake libgpiod behind drivers/gpiod_backend.h.
 *
 * The fake models two chips the way the kernel presents them: requested
 * lines with their consumer and active-low flag, and the physical level of
 * each line (an active-low line is high when its LED is off). Every write
 * is logged with a sequence number, and after each write the fake counts
 * the LEDs that are lit, so "never two at once" is checked at every
 * instant, not only between calls. */
#include <errno.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "drivers/gpiod_backend.h"
#include "drivers/light.h"

#define N_CHIPS 3
#define MAX_LINES 32
#define MAX_LOG 512

struct fake_line {
	bool requested;
	bool active_low;
	int physical;             /* level on the pin */
	char consumer[32];
	char name[32];
};

struct fake_chip {
	const char *path, *name, *label;
	unsigned num_lines;
	int open_count;
	int open_error;           /* chip_open fails with this (e.g. -EACCES) */
	struct fake_line lines[MAX_LINES];
};

struct write_rec {
	int seq;
	int chip;
	unsigned offset;
	int value;                /* logical */
};

static struct {
	struct fake_chip chips[N_CHIPS];
	struct write_rec log[MAX_LOG];
	int n_log;
	int n_sets;
	int fail_set_at;          /* the n-th set_value (from 1) fails with -EIO */
	bool fail_get;            /* get_value fails with -EIO */
	int max_lit;              /* most LEDs lit at one instant */
	int n_requests, n_releases;
} F;

struct fake_handle {
	int chip;
	unsigned offset;
};

static struct fake_handle handles[N_CHIPS * MAX_LINES];

static void fake_reset(void)
{
	memset(&F, 0, sizeof(F));
	F.chips[0] = (struct fake_chip){ .path = "/dev/gpiochip0", .name = "gpiochip0",
					 .label = "gpio-sim.0-node0", .num_lines = 8 };
	F.chips[1] = (struct fake_chip){ .path = "/dev/gpiochip1", .name = "gpiochip1",
					 .label = "pinctrl-bcm2835", .num_lines = 32 };
	F.chips[2] = (struct fake_chip){ .path = "/dev/gpiochip7", .name = "gpiochip7",
					 .label = "locked", .num_lines = 4, .open_error = -EACCES };
	snprintf(F.chips[1].lines[5].name, 32, "STATUS");
	snprintf(F.chips[1].lines[6].name, 32, "LED_RING_1");
	snprintf(F.chips[0].lines[3].name, 32, "LED_A");
	for (int c = 0; c < N_CHIPS; c++)
		for (unsigned i = 0; i < MAX_LINES; i++)
			handles[c * MAX_LINES + (int)i] = (struct fake_handle){ c, i };
}

static int lit_now(void)
{
	int n = 0;
	for (int c = 0; c < N_CHIPS; c++)
		for (unsigned i = 0; i < F.chips[c].num_lines; i++) {
			const struct fake_line *l = &F.chips[c].lines[i];
			if (l->requested && l->physical != (int)l->active_low)
				n++;
		}
	return n;
}

static int fake_list(int (*fn)(const char *path, void *ctx), void *ctx)
{
	for (int c = 0; c < N_CHIPS; c++) {
		int r = fn(F.chips[c].path, ctx);
		if (r)
			return r;
	}
	return 0;
}

static int fake_chip_open(const char *path, void **chip)
{
	for (int c = 0; c < N_CHIPS; c++) {
		if (!strcmp(path, F.chips[c].path)) {
			if (F.chips[c].open_error)
				return F.chips[c].open_error;
			F.chips[c].open_count++;
			*chip = &F.chips[c];
			return 0;
		}
	}
	return -ENOENT;
}

static int fake_chip_info(void *chip, struct facet_gpiod_chip_info *info)
{
	struct fake_chip *c = chip;
	snprintf(info->name, sizeof(info->name), "%s", c->name);
	snprintf(info->label, sizeof(info->label), "%s", c->label);
	info->num_lines = c->num_lines;
	return 0;
}

static int fake_line_name(void *chip, unsigned offset, char *buf, size_t n)
{
	struct fake_chip *c = chip;
	if (offset >= c->num_lines)
		return -EINVAL;
	snprintf(buf, n, "%s", c->lines[offset].name);
	return 0;
}

static int fake_request(void *chip, unsigned offset, bool active_low, const char *consumer,
			void **line)
{
	struct fake_chip *c = chip;
	int ci = (int)(c - F.chips);
	if (offset >= c->num_lines)
		return -EINVAL;
	if (c->lines[offset].requested)
		return -EBUSY;
	c->lines[offset].requested = true;
	c->lines[offset].active_low = active_low;
	c->lines[offset].physical = active_low ? 1 : 0;   /* logical 0 */
	snprintf(c->lines[offset].consumer, sizeof(c->lines[offset].consumer), "%s", consumer);
	F.n_requests++;
	*line = &handles[ci * MAX_LINES + (int)offset];
	return 0;
}

static int fake_set(void *line, int value)
{
	struct fake_handle *h = line;
	struct fake_line *l = &F.chips[h->chip].lines[h->offset];
	assert_true(l->requested);
	assert_true(value == 0 || value == 1);
	F.n_sets++;
	if (F.n_sets == F.fail_set_at)
		return -EIO;
	l->physical = value ^ (int)l->active_low;
	assert_true(F.n_log < MAX_LOG);
	F.log[F.n_log++] = (struct write_rec){ F.n_sets, h->chip, h->offset, value };
	int lit = lit_now();
	if (lit > F.max_lit)
		F.max_lit = lit;
	return 0;
}

static int fake_get(void *line, int *value)
{
	struct fake_handle *h = line;
	struct fake_line *l = &F.chips[h->chip].lines[h->offset];
	assert_true(l->requested);
	if (F.fail_get)
		return -EIO;
	*value = l->physical ^ (int)l->active_low;
	return 0;
}

static void fake_release(void *line)
{
	struct fake_handle *h = line;
	struct fake_line *l = &F.chips[h->chip].lines[h->offset];
	assert_true(l->requested);
	l->requested = false;
	F.n_releases++;
}

static void fake_chip_close(void *chip)
{
	struct fake_chip *c = chip;
	assert_true(c->open_count > 0);
	c->open_count--;
}

static const char *fake_version(void)
{
	return "fake libgpiod";
}

static const struct facet_gpiod_backend fake_backend = {
	.list_chips = fake_list,
	.chip_open = fake_chip_open,
	.chip_info = fake_chip_info,
	.line_name = fake_line_name,
	.request_output = fake_request,
	.set_value = fake_set,
	.get_value = fake_get,
	.release = fake_release,
	.chip_close = fake_chip_close,
	.version = fake_version,
};

/* ---- configuration --------------------------------------------------------- */

static struct facet_config cfg;
static struct facet_light_cfg lights[8];
static const struct facet_light_ops *ops = &facet_light_gpiod_ops;

static void add_light(const char *id, const char *chip, const char *line, bool active_low)
{
	struct facet_light_cfg *l = &lights[cfg.n_lights];
	memset(l, 0, sizeof(*l));
	snprintf(l->id, sizeof(l->id), "%s", id);
	snprintf(l->gpio_chip, sizeof(l->gpio_chip), "%s", chip);
	snprintf(l->gpio_line, sizeof(l->gpio_line), "%s", line);
	l->active_low = active_low;
	l->line_no = 10 + 5 * cfg.n_lights;
	cfg.n_lights++;
}

static int setup(void **state)
{
	(void)state;
	fake_reset();
	memset(&cfg, 0, sizeof(cfg));
	snprintf(cfg.path, sizeof(cfg.path), "bench.conf");
	cfg.lights = lights;
	cfg.acquisition.light_driver = FACET_LIGHTS_GPIOD;
	facet_gpiod_backend_set(&fake_backend);
	return 0;
}

static int teardown(void **state)
{
	(void)state;
	facet_gpiod_backend_set(NULL);
	return 0;
}

/* After close (or a failed open): nothing requested, no chip left open. */
static void assert_released(void)
{
	assert_int_equal(F.n_requests, F.n_releases);
	for (int c = 0; c < N_CHIPS; c++) {
		assert_int_equal(F.chips[c].open_count, 0);
		for (unsigned i = 0; i < MAX_LINES; i++)
			assert_false(F.chips[c].lines[i].requested);
	}
}

static void *open_ok(void)
{
	struct facet_err err = { "" };
	void *priv = NULL;
	if (ops->open(&cfg, &priv, &err) < 0)
		fail_msg("open: %s", err.msg);
	return priv;
}

static void set_ok(void *priv, int index)
{
	struct facet_err err = { "" };
	if (ops->set(priv, index, &err) < 0)
		fail_msg("set %d: %s", index, err.msg);
}

/* Logical value of a line from its physical level, as the LED sees it. */
static int led(int chip, unsigned offset)
{
	const struct fake_line *l = &F.chips[chip].lines[offset];
	return l->physical ^ (int)l->active_low;
}

static void four_lights(void)
{
	add_light("L0", "gpiochip0", "0", false);
	add_light("L1", "gpiochip0", "1", true);
	add_light("L2", "/dev/gpiochip0", "2", false);
	add_light("L3", "gpiochip0", "LED_A", true);   /* offset 3 */
}

/* ---- tests ----------------------------------------------------------------- */

static void test_request_once_off_facet(void **state)
{
	(void)state;
	four_lights();
	void *priv = open_ok();
	assert_int_equal(F.n_requests, 4);
	assert_int_equal(F.chips[0].open_count, 1);   /* one chip, opened once */
	for (unsigned i = 0; i < 4; i++) {
		const struct fake_line *l = &F.chips[0].lines[i];
		assert_true(l->requested);
		assert_string_equal(l->consumer, "facet");
		assert_int_equal(l->active_low, i == 1 || i == 3);
		assert_int_equal(led(0, i), 0);
	}
	/* active-low lines idle high: the LED is off */
	assert_int_equal(F.chips[0].lines[1].physical, 1);
	assert_int_equal(F.chips[0].lines[0].physical, 0);
	assert_non_null(strstr(ops->describe(priv), "4 line(s) on gpiochip0"));
	for (int k = 0; k < 3; k++)
		set_ok(priv, k);
	assert_int_equal(F.n_requests, 4);   /* never requested again */
	ops->close(priv);
	assert_released();
}

static void test_exactly_one_on_in_order(void **state)
{
	(void)state;
	four_lights();
	void *priv = open_ok();
	const int order[] = { 0, 1, 2, 3, 1, 1, 0, 3 };
	for (size_t k = 0; k < sizeof(order) / sizeof(order[0]); k++) {
		int from = F.n_log;
		set_ok(priv, order[k]);
		for (unsigned i = 0; i < 4; i++)
			assert_int_equal(led(0, i), (int)i == order[k]);
		/* the last write of a switch is the "on" of the new LED, and any
		 * "off" of the previous one came before it */
		assert_true(F.n_log > from);
		struct write_rec last = F.log[F.n_log - 1];
		assert_int_equal(last.offset, (unsigned)order[k]);
		assert_int_equal(last.value, 1);
		for (int w = from; w < F.n_log - 1; w++)
			assert_int_equal(F.log[w].value, 0);
	}
	assert_int_equal(F.max_lit, 1);
	/* physical levels of the active-low pair while 3 is on */
	assert_int_equal(F.chips[0].lines[3].physical, 0);
	assert_int_equal(F.chips[0].lines[1].physical, 1);
	set_ok(priv, -1);
	for (unsigned i = 0; i < 4; i++)
		assert_int_equal(led(0, i), 0);
	ops->close(priv);
	assert_released();
}

static void test_close_switches_off(void **state)
{
	(void)state;
	four_lights();
	void *priv = open_ok();
	set_ok(priv, 1);
	assert_int_equal(F.chips[0].lines[1].physical, 0);   /* active low: on = low */
	int before = F.n_log;
	ops->close(priv);
	/* the lit one was written off before the release */
	bool wrote_off = false;
	for (int w = before; w < F.n_log; w++)
		if (F.log[w].offset == 1 && F.log[w].value == 0)
			wrote_off = true;
	assert_true(wrote_off);
	assert_int_equal(F.chips[0].lines[1].physical, 1);
	assert_released();
}

static void test_failed_on_leaves_all_off(void **state)
{
	(void)state;
	four_lights();
	void *priv = open_ok();
	set_ok(priv, 0);
	/* switching to 2: write 1 turns 0 off, write 2 (2 on) fails */
	F.fail_set_at = F.n_sets + 2;
	struct facet_err err = { "" };
	assert_int_equal(ops->set(priv, 2, &err), -EIO);
	assert_string_equal(err.msg, "light L2 (gpiochip0 line 2): cannot switch on: "
				     "Input/output error");
	for (unsigned i = 0; i < 4; i++)
		assert_int_equal(led(0, i), 0);
	assert_int_equal(F.max_lit, 1);
	/* recovers on the next switch */
	set_ok(priv, 3);
	assert_int_equal(led(0, 3), 1);
	ops->close(priv);
	for (unsigned i = 0; i < 4; i++)
		assert_int_equal(led(0, i), 0);
	assert_released();
}

static void test_failed_off_never_switches_on(void **state)
{
	(void)state;
	four_lights();
	void *priv = open_ok();
	set_ok(priv, 1);
	F.fail_set_at = F.n_sets + 1;   /* the "off" of L1 */
	int before = F.n_log;
	struct facet_err err = { "" };
	assert_int_equal(ops->set(priv, 2, &err), -EIO);
	assert_non_null(strstr(err.msg, "light L1 (gpiochip0 line 1): cannot switch off"));
	for (int w = before; w < F.n_log; w++)
		assert_int_equal(F.log[w].value, 0);   /* L2 was never switched on */
	assert_int_equal(led(0, 1), 0);            /* the retry-all-off got L1 */
	assert_int_equal(F.max_lit, 1);
	ops->close(priv);
	assert_released();
}

static void test_chip_by_label_line_by_name(void **state)
{
	(void)state;
	add_light("ring", "pinctrl-bcm2835", "LED_RING_1", false);
	add_light("status", "gpiochip1", "STATUS", true);
	add_light("sim", "gpio-sim.0-node0", "7", false);
	void *priv = open_ok();
	assert_true(F.chips[1].lines[6].requested);
	assert_true(F.chips[1].lines[5].requested);
	assert_true(F.chips[1].lines[5].active_low);
	assert_true(F.chips[0].lines[7].requested);
	assert_int_equal(F.chips[1].open_count, 1);
	assert_string_equal(ops->describe(priv), "gpiod (fake libgpiod): 3 line(s) on gpiochip0, gpiochip1");
	set_ok(priv, 0);
	assert_int_equal(led(1, 6), 1);
	set_ok(priv, 2);   /* across chips: still off before on */
	assert_int_equal(led(1, 6), 0);
	assert_int_equal(led(0, 7), 1);
	assert_int_equal(F.max_lit, 1);
	ops->close(priv);
	assert_released();
}

static void expect_open_error(int code, const char *text)
{
	struct facet_err err = { "" };
	void *priv = (void *)1;
	assert_int_equal(ops->open(&cfg, &priv, &err), code);
	assert_null(priv);
	if (!strstr(err.msg, text))
		fail_msg("message '%s' lacks '%s'", err.msg, text);
	assert_released();
}

static void test_missing_chip(void **state)
{
	(void)state;
	add_light("L0", "gpiochip0", "0", false);
	add_light("L1", "gpiochip9", "0", false);
	expect_open_error(-ENODEV, "bench.conf:15: light L1: gpio_chip gpiochip9: no such GPIO chip "
				   "(tried name, path and label)");
}

static void test_describe_only_chips_in_use(void **state)
{
	(void)state;
	add_light("L0", "pinctrl-bcm2835", "5", false);   /* the search opens gpiochip0 too */
	void *priv = open_ok();
	assert_string_equal(ops->describe(priv), "gpiod (fake libgpiod): 1 line(s) on gpiochip1");
	ops->close(priv);
	assert_released();
}

static void test_missing_line(void **state)
{
	(void)state;
	add_light("L0", "gpiochip1", "NOPE", false);
	expect_open_error(-ENOENT, "bench.conf:10: light L0: gpio_line NOPE: no line of that name "
				   "on gpiochip1 (pinctrl-bcm2835)");
}

static void test_line_out_of_range(void **state)
{
	(void)state;
	add_light("L0", "gpiochip0", "8", false);
	expect_open_error(-ERANGE, "gpio_line 8: out of range (gpiochip0 has lines 0 to 7)");
}

static void test_line_used_twice(void **state)
{
	(void)state;
	add_light("L0", "gpiochip0", "3", false);
	add_light("L1", "gpiochip0", "LED_A", false);
	expect_open_error(-EBUSY, "light L1: gpiochip0 line 3 is already light L0");
}

static void test_line_busy_elsewhere(void **state)
{
	(void)state;
	F.chips[0].lines[2].requested = true;   /* another program holds it */
	add_light("L0", "gpiochip0", "2", false);
	struct facet_err err = { "" };
	void *priv = NULL;
	assert_int_equal(ops->open(&cfg, &priv, &err), -EBUSY);
	assert_non_null(strstr(err.msg, "gpiochip0 line 2: cannot request as output"));
	F.chips[0].lines[2].requested = false;
	assert_released();
}

static void test_permission_denied(void **state)
{
	(void)state;
	add_light("L0", "gpiochip7", "0", false);
	expect_open_error(-EACCES, "gpio_chip gpiochip7: /dev/gpiochip7: Permission denied");
}

static void test_missing_chip_key(void **state)
{
	(void)state;
	add_light("L0", "", "0", false);
	expect_open_error(-EINVAL, "gpio_chip: required");
}

static void test_bad_index(void **state)
{
	(void)state;
	four_lights();
	void *priv = open_ok();
	struct facet_err err = { "" };
	assert_int_equal(ops->set(priv, 4, &err), -EINVAL);
	assert_int_equal(ops->set(priv, -2, &err), -EINVAL);
	ops->close(priv);
	assert_released();
}

/* The library backend of this build (v1 or v2), no fake: a chip that
 * exists nowhere is looked for by name, path and every /dev/gpiochip*
 * label, and reported. */
static void test_library_backend_missing_chip(void **state)
{
	(void)state;
	facet_gpiod_backend_set(NULL);
	add_light("L0", "facet-test-no-such-chip", "0", false);
	struct facet_err err = { "" };
	void *priv = NULL;
	assert_int_equal(ops->open(&cfg, &priv, &err), -ENODEV);
	assert_null(priv);
	assert_non_null(strstr(err.msg, "gpio_chip facet-test-no-such-chip: no such GPIO chip "
					"(tried name, path and label)"));
}

/* The state reported is what the lines say; a line that cannot be read,
 * or a failed switch, is "unknown", never "all off". */
static void test_state_read_back_or_unknown(void **state)
{
	(void)state;
	four_lights();
	struct facet_lights *l = NULL;
	struct facet_err err = { "" };
	if (facet_lights_open(&cfg, &l, &err) < 0)
		fail_msg("open: %s", err.msg);
	assert_int_equal(facet_lights_state(l), -1);
	assert_int_equal(facet_lights_set(l, 2, &err), 0);
	assert_int_equal(facet_lights_state(l), 2);
	/* someone else drove line 0 as well: two lit is no state of facet's */
	F.chips[0].lines[0].physical = 1;
	assert_int_equal(facet_lights_state(l), FACET_LIGHT_UNKNOWN);
	F.chips[0].lines[0].physical = 0;
	assert_int_equal(facet_lights_state(l), 2);
	F.fail_get = true;
	assert_int_equal(facet_lights_state(l), FACET_LIGHT_UNKNOWN);
	F.fail_get = false;
	/* an all-off that fails leaves the state unknown until one succeeds */
	F.fail_set_at = F.n_sets + 1;
	assert_int_equal(facet_lights_set(l, -1, &err), -EIO);
	assert_non_null(strstr(err.msg, "cannot switch off"));
	assert_int_equal(facet_lights_state(l), FACET_LIGHT_UNKNOWN);
	assert_int_equal(facet_lights_set(l, -1, &err), 0);
	assert_int_equal(facet_lights_state(l), -1);
	facet_lights_close(l);
	assert_released();
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test_setup_teardown(test_request_once_off_facet, setup, teardown),
		cmocka_unit_test_setup_teardown(test_exactly_one_on_in_order, setup, teardown),
		cmocka_unit_test_setup_teardown(test_close_switches_off, setup, teardown),
		cmocka_unit_test_setup_teardown(test_failed_on_leaves_all_off, setup, teardown),
		cmocka_unit_test_setup_teardown(test_failed_off_never_switches_on, setup, teardown),
		cmocka_unit_test_setup_teardown(test_chip_by_label_line_by_name, setup, teardown),
		cmocka_unit_test_setup_teardown(test_missing_chip, setup, teardown),
		cmocka_unit_test_setup_teardown(test_describe_only_chips_in_use, setup, teardown),
		cmocka_unit_test_setup_teardown(test_missing_line, setup, teardown),
		cmocka_unit_test_setup_teardown(test_line_out_of_range, setup, teardown),
		cmocka_unit_test_setup_teardown(test_line_used_twice, setup, teardown),
		cmocka_unit_test_setup_teardown(test_line_busy_elsewhere, setup, teardown),
		cmocka_unit_test_setup_teardown(test_permission_denied, setup, teardown),
		cmocka_unit_test_setup_teardown(test_missing_chip_key, setup, teardown),
		cmocka_unit_test_setup_teardown(test_bad_index, setup, teardown),
		cmocka_unit_test_setup_teardown(test_library_backend_missing_chip, setup, teardown),
		cmocka_unit_test_setup_teardown(test_state_read_back_or_unknown, setup, teardown),
	};
	return cmocka_run_group_tests_name("gpiod", tests, NULL, NULL);
}
