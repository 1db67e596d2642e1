/* Guest program for the VM tier: the closed loop. facet records through
 * its own V4L2 driver (on a v4l2loopback capture node) and gpiod lights
 * (on gpio-sim), while a simulated sensor in this process, on the
 * loopback's output side, paints every frame by which LED was lit during
 * its simulated exposure, as the kernel's gpio-sim line values say:
 *
 *   - a 10 ms frame clock; row group g of GROUPS starts exposing
 *     3 ms * g / (GROUPS - 1) after the first (rolling readout);
 *   - the exposure is facet's V4L2_CID_EXPOSURE_ABSOLUTE on the loopback
 *     (a control run.sh adds to v4l2loopback), read at each frame start and
 *     applied 1 to 3 frames late (drawn per change);
 *   - each frame is written after its last row is read out plus a random
 *     1..2 ms delivery latency; 3 % are never written (dropped), nor is a
 *     frame this process could not write within its own frame period (the
 *     guest runs under TCG: a frame written later would be one more in
 *     flight than a real sensor has, which facet cannot know); after a
 *     stall the frame clock restarts rather than catching up;
 *   - pixel value of a row group: 16 * (LED + 2) + 1 for the long exposure
 *     (0 for the short), 255 when the LED changed during its exposure.
 * A sampler thread polls the lines' sysfs values every 500 us and keeps
 * their history (the LED state throughout an interval is then known).
 *
 * The consumer runs facet's sequencer (dark frames, each LED, two
 * exposures) RUNS times and checks every kept frame's label against its
 * pixels. v4l2loopback 0.12 stamps buffers without a clock flag, so facet
 * counts frames (FACET_TS_NONE); the timestamp modes are covered by the
 * same sensor model in tests/test_v4l2.c.
 *
 *   vm_loop VIDEO CHIP SIMDIR OFFSETS RUNS [off]
 *     VIDEO    the loopback node (/dev/video1)
 *     CHIP     gpio-sim chip name; OFFSETS comma list of its LED lines
 *     SIMDIR   /sys/devices/platform/gpio-sim.N/gpiochipM (sim_gpioK/value)
 *     off      freshness rule disabled (reject_stale = false)
 * Prints "closed loop: N frames kept, M mislabelled, R rejected as stale"
 * and "switches S, exposure changes X". Exit 0 when it ran (the caller
 * judges the counts), 1 on an error. */
#include <errno.h>
#include <fcntl.h>
#include <linux/videodev2.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <time.h>
#include <unistd.h>

#include "config/config.h"
#include "core/sequencer.h"
#include "drivers/camera.h"
#include "drivers/light.h"

#define W 32
#define H 24
#define GROUPS 4
#define MAX_LEDS 8
#define HIST 65536
#define SHORT_US 1000
#define LONG_US 3000

static int64_t period_ns = 10000000, readout_ns = 3000000, latency_ns = 1000000;
static int drop_pct = 3;

static int64_t mono_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static void sleep_until(int64_t t)
{
	struct timespec ts = { .tv_sec = t / 1000000000LL, .tv_nsec = t % 1000000000LL };
	while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR)
		;
}

/* ---- the lines, sampled ---------------------------------------------------- */

static int n_leds, value_fd[MAX_LEDS];
static pthread_mutex_t hist_mtx = PTHREAD_MUTEX_INITIALIZER;
/* state read by a sample that ended at t; the change to it happened after
 * t_prev (the start of the sample before). */
static struct { int64_t t_prev, t; int state; } hist[HIST];
static long hist_n;
static atomic_int quit;

/* -1 all off, the index of the one lit, -4 more than one. */
static int read_lines(void)
{
	int lit = -1;
	for (int i = 0; i < n_leds; i++) {
		char c = '0';
		if (pread(value_fd[i], &c, 1, 0) != 1)
			return -3;
		if (c == '1')
			lit = lit == -1 ? i : -4;
	}
	return lit;
}

static void *sampler(void *arg)
{
	int last = -99;
	int64_t prev_t0 = 0;
	(void)arg;
	while (!atomic_load(&quit)) {
		int64_t t0 = mono_ns();
		int s = read_lines();
		int64_t t1 = mono_ns();
		if (s != last) {
			pthread_mutex_lock(&hist_mtx);
			hist[hist_n % HIST].t_prev = prev_t0;
			hist[hist_n % HIST].t = t1;
			hist[hist_n % HIST].state = s;
			hist_n++;
			pthread_mutex_unlock(&hist_mtx);
			last = s;
		}
		prev_t0 = t0;
		struct timespec ts = { 0, 500000 };
		nanosleep(&ts, NULL);
	}
	return NULL;
}

/* State throughout [a, b]: one value, or -4 when a change may lie within
 * (a change is only known to lie between two samples) or none is known. */
static int state_during(int64_t a, int64_t b)
{
	int s = -4;
	pthread_mutex_lock(&hist_mtx);
	for (long i = hist_n; i-- > 0 && i >= hist_n - HIST;) {
		if (hist[i % HIST].t_prev >= b)
			continue;                        /* changed after the interval */
		s = hist[i % HIST].t >= a ? -4 : hist[i % HIST].state;
		break;
	}
	pthread_mutex_unlock(&hist_mtx);
	return s;
}

/* ---- the sensor -------------------------------------------------------------- */

static int out_fd;
static atomic_long written;
static unsigned rnd = 12345;

static unsigned next_rand(void)
{
	rnd = rnd * 1103515245u + 12345u;
	return rnd >> 16;
}

static long read_exposure(void)
{
	struct v4l2_control c = { .id = V4L2_CID_EXPOSURE_ABSOLUTE };
	return ioctl(out_fd, VIDIOC_G_CTRL, &c) == 0 ? c.value : -1;
}

static void *sensor(void *arg)
{
	long applied = SHORT_US / 100, next_value = -1, seen = -1;
	int64_t applies_at = -1, t0 = mono_ns();
	uint8_t px[W * H];
	(void)arg;
	for (int64_t k = 0; !atomic_load(&quit); k++) {
		int64_t s = t0 + k * period_ns;
		if (mono_ns() > s + 1000000) {
			/* Late for this frame's start (a TCG stall): the sensor
			 * lost the frames meanwhile; the clock restarts now. */
			t0 = mono_ns() - k * period_ns;
			s = t0 + k * period_ns;
		}
		sleep_until(s);
		long v = read_exposure();
		if (v > 0 && v != seen) {        /* a new value: latched 1..3 frames late */
			seen = v;
			next_value = v;
			applies_at = k + 1 + (int64_t)(next_rand() % 3);
		}
		if (applies_at >= 0 && k >= applies_at) {
			applied = next_value;
			applies_at = -1;
		}
		int64_t e = applied * 100000;
		/* Delivered after the last row is read out (plus 1 ms for the
		 * sampler) and a random latency; painted then, from the past. */
		int64_t deliver = s + readout_ns + e + 1000000 +
				  (int64_t)(next_rand() % (unsigned)(latency_ns / 1000 + 1)) * 1000;
		bool drop = (int)(next_rand() % 100) < drop_pct;
		sleep_until(deliver);
		for (int g = 0; g < GROUPS; g++) {
			int64_t a = s + readout_ns * g / (GROUPS - 1);
			int led = state_during(a, a + e);
			uint8_t val = led >= -1 ? (uint8_t)(16 * (led + 2) + (applied * 100 == LONG_US)) : 255;
			memset(px + (size_t)g * (H / GROUPS) * W, val, (size_t)(H / GROUPS) * W);
		}
		if (mono_ns() > s + period_ns - 1000000)
			drop = true;               /* too late: the sensor lost it */
		if (!drop && write(out_fd, px, W * H) != W * H) {
			perror("vm_loop: write to loopback");
			atomic_store(&quit, 1);
		} else if (!drop) {
			atomic_fetch_add(&written, 1);
		}
	}
	return NULL;
}

/* ---- facet -------------------------------------------------------------------- */

struct tally { long kept, mislabelled; };

static int sink(void *user, const char *light_id, double exposure_us, double gain_db,
		int64_t timestamp_ns, const struct facet_frame *f, struct facet_err *err)
{
	struct tally *t = user;
	int led = light_id ? atoi(light_id + 1) : -1;
	uint8_t want = (uint8_t)(16 * (led + 2) + (exposure_us == LONG_US));
	(void)gain_db, (void)timestamp_ns, (void)err;
	t->kept++;
	for (int i = 0; i < f->width * f->height; i++)
		if (f->pixels[i] != want) {
			if (t->mislabelled < 5)
				printf("mislabelled: %s at %g us, pixel %d is %u (want %u)\n",
				       light_id ? light_id : "dark", exposure_us, i, f->pixels[i], want);
			t->mislabelled++;
			break;
		}
	return 0;
}

static void build_config(struct facet_config *cfg, const char *video, const char *chip,
			 const char *offsets)
{
	char buf[256], *save = NULL;
	facet_config_defaults(cfg);
	snprintf(cfg->camera.driver, sizeof(cfg->camera.driver), "v4l2");
	snprintf(cfg->camera.device, sizeof(cfg->camera.device), "%s", video);
	cfg->camera.width = W, cfg->camera.height = H;
	cfg->camera.pixel_format = FACET_PIXFMT_MONO8, cfg->camera.bit_depth = 8;
	cfg->camera.exposures_us[0] = SHORT_US, cfg->camera.exposures_us[1] = LONG_US;
	cfg->camera.n_exposures = 2;
	cfg->camera.frames_per_exposure = 5;
	cfg->camera.timeout_ms = 1000;
	cfg->acquisition.light_driver = FACET_LIGHTS_GPIOD;
	cfg->acquisition.settle_ms = 10;
	cfg->acquisition.dark_frames = true;
	cfg->acquisition.max_retries = 5;
	cfg->lights = calloc(MAX_LEDS, sizeof(*cfg->lights));
	snprintf(buf, sizeof(buf), "%s", offsets);
	for (char *tok = strtok_r(buf, ",", &save); tok && n_leds < MAX_LEDS; tok = strtok_r(NULL, ",", &save)) {
		struct facet_light_cfg *l = &cfg->lights[n_leds++];
		snprintf(l->id, sizeof(l->id), "L%d", n_leds - 1);
		snprintf(l->gpio_chip, sizeof(l->gpio_chip), "%s", chip);
		snprintf(l->gpio_line, sizeof(l->gpio_line), "%s", tok);
	}
	cfg->n_lights = n_leds;
}

static int open_output(const char *video)
{
	struct v4l2_format f = { .type = V4L2_BUF_TYPE_VIDEO_OUTPUT };
	out_fd = open(video, O_RDWR);
	if (out_fd < 0) {
		perror(video);
		return -1;
	}
	f.fmt.pix.width = W, f.fmt.pix.height = H;
	f.fmt.pix.pixelformat = V4L2_PIX_FMT_GREY;
	f.fmt.pix.field = V4L2_FIELD_NONE;
	f.fmt.pix.bytesperline = W;
	f.fmt.pix.sizeimage = W * H;
	if (ioctl(out_fd, VIDIOC_S_FMT, &f) < 0) {
		perror("vm_loop: VIDIOC_S_FMT (output)");
		return -1;
	}
	return 0;
}

int main(int argc, char **argv)
{
	struct facet_config cfg;
	struct facet_camera *cam = NULL;
	struct facet_lights *lights = NULL;
	struct facet_acq_counters c;
	struct facet_seq_opts so;
	struct facet_err err = { "" };
	struct tally t = { 0, 0 };
	struct facet_seq_sink sk = { .frame = sink, .user = &t };
	pthread_t th_s, th_p;
	long stale = 0, switches = 0, changes = 0;
	int runs, rc = 0;

	if (argc < 6) {
		fprintf(stderr, "usage: vm_loop VIDEO CHIP SIMDIR OFFSETS RUNS [off]\n");
		return 2;
	}
	runs = atoi(argv[5]);
	build_config(&cfg, argv[1], argv[2], argv[4]);
	for (int i = 0; i < n_leds; i++) {
		char p[512];
		snprintf(p, sizeof(p), "%s/sim_gpio%s/value", argv[3], cfg.lights[i].gpio_line);
		if ((value_fd[i] = open(p, O_RDONLY)) < 0) {
			perror(p);
			return 1;
		}
	}
	facet_seq_opts_default(&so);
	so.reject_stale = !(argc > 6 && !strcmp(argv[6], "off"));
	if (open_output(argv[1]) < 0)
		return 1;
	pthread_create(&th_s, NULL, sampler, NULL);
	pthread_create(&th_p, NULL, sensor, NULL);
	/* The loopback offers its capture side once frames were written. */
	for (int i = 0; i < 1000 && atomic_load(&written) < 10; i++)
		usleep(10000);
	struct facet_camera_settings st = { .width = W, .height = H, .format = FACET_PIXFMT_MONO8,
					    .bit_depth = 8, .exposure_us = SHORT_US };
	if (facet_lights_open(&cfg, &lights, &err) < 0 || facet_camera_open(&cfg, &cam, &err) < 0 ||
	    facet_camera_configure(cam, &st, &err) < 0) {
		fprintf(stderr, "vm_loop: %s\n", err.msg);
		rc = 1;
	}
	for (int r = 0; rc == 0 && r < runs; r++) {
		memset(&c, 0, sizeof(c));
		if (facet_sequence_run(cam, lights, &cfg, &so, &sk, NULL, &c, NULL, &err) < 0) {
			fprintf(stderr, "vm_loop: run %d: %s\n", r, err.msg);
			rc = 1;
		}
		stale += (long)c.stale_rejected;
		switches += n_leds + 1;
		changes += 2 * (n_leds + 1);
	}
	if (rc == 0) {
		struct facet_camera_caps caps;
		facet_camera_start(cam, &err);
		facet_camera_query(cam, &caps);
		printf("facet saw timestamps %d, pipeline depth %d\n", (int)caps.timestamps, caps.pipeline_depth);
	}
	facet_camera_close(cam);
	facet_lights_close(lights);
	atomic_store(&quit, 1);
	pthread_join(th_p, NULL);
	pthread_join(th_s, NULL);
	printf("switches %ld, exposure changes %ld\n", switches, changes);
	printf("closed loop: %ld frames kept, %ld mislabelled, %ld rejected as stale\n", t.kept,
	       t.mislabelled, stale);
	free(cfg.lights);
	return rc;
}
