/* Guest program for the VM tier (tests/vm/run.sh): drives facet's light
 * driver (drivers/light.h, "gpiod" driver) through a measurement sequence
 * the way the sequencer does: all off (dark frames), each LED on in the
 * configured order, all off. The kernel side (gpio-sim) is watched by
 * vm_gpiowatch; this program only prints what it did.
 *
 *   vm_lights MODE CHIP SPEC
 *     MODE  seq      one or more cycles, then all off, held, then close
 *           term     cycles until SIGTERM/SIGINT; the signal makes the loop
 *                    close the lights (all off, release) and exit 0
 *           camfail  also streams facet's v4l2 camera (/dev/video0) and
 *                    takes one frame per LED; a camera error mid-sequence
 *                    (vivid's "disconnect" control) closes the lights and
 *                    exits 3
 *     CHIP  chip name, path or label for every light
 *     SPEC  comma list of lines, each OFFSET-or-NAME[:al] (active low)
 *   Environment: VM_HOLD_MS (default 40) per state, VM_CYCLES (default 1),
 *   FACET_VM_BREAK=reverse (walk the LEDs backwards: the checks must fail)
 *   or FACET_VM_BREAK=leave-on (on SIGTERM switch the first LED on and exit
 *   without switching off or closing) or FACET_VM_BREAK=active-high
 *   (configure the active-low LED as active high).
 *
 * Exit: 0 ok, 1 driver error (message on stderr), 2 usage, 3 camera error
 * handled (lights closed). */
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "common/parse.h"
#include "config/config.h"
#include "drivers/camera.h"
#include "drivers/light.h"

static volatile sig_atomic_t stop_requested;

static void on_signal(int sig)
{
	(void)sig;
	stop_requested = 1;
}

/* Sleeps ms, returning early (non-zero) when a stop was requested. */
static int hold(long ms)
{
	struct timespec ts = { ms / 1000, (ms % 1000) * 1000000L };

	while (!stop_requested && nanosleep(&ts, &ts) < 0 && errno == EINTR)
		;
	return stop_requested;
}

static long env_long(const char *name, long def, long min, long max)
{
	const char *s = getenv(name);
	long v;

	if (!s || !*s)
		return def;
	if (facet_parse_long(s, &v) < 0 || v < min || v > max) {
		fprintf(stderr, "vm_lights: %s=%s: must be an integer in [%ld, %ld]\n", name, s, min,
			max);
		exit(2);
	}
	return v;
}

/* Fills the parts of the configuration the light and camera drivers read. */
static int build_config(struct facet_config *cfg, const char *chip, const char *spec)
{
	const char *brk = getenv("FACET_VM_BREAK");
	bool ignore_al = brk && !strcmp(brk, "active-high");
	char buf[1024], *save = NULL, *tok;
	int n = 0;

	memset(cfg, 0, sizeof(*cfg));
	cfg->lights = calloc(64, sizeof(*cfg->lights));
	if (!cfg->lights || strlen(spec) >= sizeof(buf))
		return -1;
	snprintf(cfg->camera.driver, sizeof(cfg->camera.driver), "v4l2");
	snprintf(cfg->camera.device, sizeof(cfg->camera.device), "/dev/video0");
	cfg->camera.width = 640;
	cfg->camera.height = 480;
	cfg->camera.pixel_format = FACET_PIXFMT_MONO8;
	cfg->camera.bit_depth = 8;
	cfg->camera.saturation = 255;
	cfg->camera.exposures_us[0] = 10000;
	cfg->camera.n_exposures = 1;
	cfg->camera.frames_per_exposure = 1;
	cfg->camera.timeout_ms = 2000;
	cfg->acquisition.light_driver = FACET_LIGHTS_GPIOD;
	cfg->acquisition.settle_ms = 0;
	cfg->acquisition.max_retries = 3;
	strcpy(buf, spec);
	for (tok = strtok_r(buf, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
		struct facet_light_cfg *l;
		char *colon = strchr(tok, ':');

		if (n == 64)
			return -1;
		l = &cfg->lights[n];
		if (colon) {
			if (strcmp(colon, ":al"))
				return -1;
			*colon = '\0';
			l->active_low = !ignore_al;
		}
		snprintf(l->id, sizeof(l->id), "L%d", n + 1);
		snprintf(l->gpio_chip, sizeof(l->gpio_chip), "%s", chip);
		snprintf(l->gpio_line, sizeof(l->gpio_line), "%s", tok);
		l->position[2] = 100;
		l->intensity = 1;
		n++;
	}
	cfg->n_lights = n;
	return n > 0 ? 0 : -1;
}

struct camera_run {
	struct facet_camera *cam;
};

static int camera_begin(const struct facet_config *cfg, struct camera_run *c, struct facet_err *err)
{
	struct facet_camera_settings s = {
		.width = cfg->camera.width, .height = cfg->camera.height,
		.format = cfg->camera.pixel_format, .bit_depth = cfg->camera.bit_depth,
		.exposure_us = cfg->camera.exposures_us[0], .gain_db = 0,
	};
	int r = facet_camera_open(cfg, &c->cam, err);

	if (r < 0)
		return r;
	r = facet_camera_configure(c->cam, &s, err);
	if (r == 0)
		r = facet_camera_start(c->cam, err);
	return r;
}

static int camera_frame(struct camera_run *c, struct facet_err *err)
{
	struct facet_frame f;
	int r;

	if (!c->cam)
		return 0;
	r = facet_camera_get_frame(c->cam, 2000, &f, err);
	if (r < 0)
		return r;
	if (f.status != FACET_FRAME_OK)
		return facet_err_set(err, -EIO, "camera: frame status %d", (int)f.status);
	return 0;
}

/* One measurement pass: dark, every LED in order, dark. */
static int run_cycle(struct facet_lights *l, int n, long hold_ms, int reverse,
		     struct camera_run *cam, struct facet_err *err)
{
	int r, k;

	if ((r = facet_lights_set(l, -1, err)) < 0)
		return r;
	if (hold(hold_ms))
		return 0;
	for (k = 0; k < n; k++) {
		int i = reverse ? n - 1 - k : k;

		if ((r = facet_lights_set(l, i, err)) < 0)
			return r;
		printf("VMLIGHTS on %d\n", i);
		fflush(stdout);
		if ((r = camera_frame(cam, err)) < 0)
			return r;
		if (hold(hold_ms))
			return 0;
	}
	return facet_lights_set(l, -1, err);
}

int main(int argc, char **argv)
{
	struct facet_config cfg;
	struct facet_lights *l = NULL;
	struct camera_run cam = { NULL };
	struct facet_err err = { "" };
	const char *brk = getenv("FACET_VM_BREAK");
	long hold_ms = env_long("VM_HOLD_MS", 40, 1, 10000);
	long cycles = env_long("VM_CYCLES", 1, 1, 100000);
	int reverse = brk && !strcmp(brk, "reverse");
	int leave_on = brk && !strcmp(brk, "leave-on");
	int r = 0, camfail, term;
	long c;

	if (argc != 4 || build_config(&cfg, argv[2], argv[3]) < 0) {
		fprintf(stderr, "usage: vm_lights seq|term|camfail CHIP LINE[:al],LINE[:al],...\n");
		return 2;
	}
	term = !strcmp(argv[1], "term");
	camfail = !strcmp(argv[1], "camfail");
	if (!term && !camfail && strcmp(argv[1], "seq")) {
		fprintf(stderr, "vm_lights: unknown mode %s\n", argv[1]);
		return 2;
	}
	signal(SIGTERM, on_signal);
	signal(SIGINT, on_signal);
	if ((r = facet_lights_open(&cfg, &l, &err)) < 0) {
		fprintf(stderr, "vm_lights: open: %s (%s)\n", err.msg, strerror(-r));
		return 1;
	}
	printf("VMLIGHTS ready %s\n", facet_lights_describe(l) ? facet_lights_describe(l) : "?");
	fflush(stdout);
	if (camfail && (r = camera_begin(&cfg, &cam, &err)) < 0) {
		fprintf(stderr, "vm_lights: camera: %s (%s)\n", err.msg, strerror(-r));
		facet_lights_close(l);
		facet_camera_close(cam.cam);
		return 1;
	}
	for (c = 0; r == 0 && !stop_requested && (term || camfail || c < cycles); c++)
		r = run_cycle(l, cfg.n_lights, hold_ms, reverse, &cam, &err);
	if (stop_requested && leave_on) {
		/* The deliberately broken path: a LED left on, no switch-off. */
		facet_lights_set(l, 0, &err);
		_exit(0);
	}
	if (r < 0) {
		fprintf(stderr, "vm_lights: %s (%s)\n", err.msg, strerror(-r));
		facet_lights_close(l);
		facet_camera_close(cam.cam);
		free(cfg.lights);
		return camfail ? 3 : 1;
	}
	if (!stop_requested) {
		/* Keep the lines requested a while so the watcher sees the driven
		 * all-off state, not gpio-sim's pull after release. */
		printf("VMLIGHTS done\n");
		fflush(stdout);
		hold(hold_ms * 3);
	}
	facet_lights_close(l);
	facet_camera_close(cam.cam);
	free(cfg.lights);
	printf("VMLIGHTS closed\n");
	return 0;
}
