/* Guest program for the VM tier: facet's v4l2 camera driver against the
 * kernel's vivid driver. Each check compares what facet reports with what
 * the kernel says on a second file descriptor of its own (VIDIOC_G_FMT,
 * VIDIOC_QUERYCTRL, VIDIOC_G_CTRL), so facet is not judged by itself.
 *
 *   vm_cam basic W H mono8|mono16   negotiation, streaming, sequence
 *                                   numbers, timestamps, controls,
 *                                   stop/start cycle
 *   vm_cam fps SECONDS W H FMT [MIN_RATIO]
 *                                   sustained frame rate; fails when facet
 *                                   delivers fewer than MIN_RATIO (default
 *                                   0.95) of the frames vivid made (by
 *                                   sequence number); 0: measure only
 * Prints "VMCAM ok ..." / "VMCAM FAIL ..." lines; exit 0 when all passed. */
#include <errno.h>
#include <fcntl.h>
#include <linux/videodev2.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <time.h>
#include <unistd.h>

#include "common/parse.h"
#include "config/config.h"
#include "drivers/camera.h"

#define DEVICE "/dev/video0"

static int failures;

static void fail(const char *what)
{
	printf("VMCAM FAIL %s\n", what);
	failures++;
}

static int64_t mono_ns(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static void build_config(struct facet_config *cfg, int w, int h, enum facet_pixel_format fmt)
{
	memset(cfg, 0, sizeof(*cfg));
	snprintf(cfg->camera.driver, sizeof(cfg->camera.driver), "v4l2");
	snprintf(cfg->camera.device, sizeof(cfg->camera.device), DEVICE);
	cfg->camera.width = w;
	cfg->camera.height = h;
	cfg->camera.pixel_format = fmt;
	cfg->camera.bit_depth = fmt == FACET_PIXFMT_MONO16 ? 16 : 8;
	cfg->camera.saturation = (double)((1 << cfg->camera.bit_depth) - 1);
	cfg->camera.exposures_us[0] = 10000;
	cfg->camera.n_exposures = 1;
	cfg->camera.frames_per_exposure = 1;
	cfg->camera.timeout_ms = 2000;
	cfg->acquisition.max_retries = 3;
}

static int parse_fmt(const char *s, enum facet_pixel_format *fmt)
{
	if (!strcmp(s, "mono8"))
		*fmt = FACET_PIXFMT_MONO8;
	else if (!strcmp(s, "mono16"))
		*fmt = FACET_PIXFMT_MONO16;
	else
		return -1;
	return 0;
}

static int kernel_has_ctrl(int fd, uint32_t id)
{
	struct v4l2_queryctrl q = { .id = id };

	return ioctl(fd, VIDIOC_QUERYCTRL, &q) == 0 && !(q.flags & V4L2_CTRL_FLAG_DISABLED);
}

static int kernel_ctrl(int fd, uint32_t id, int *value)
{
	struct v4l2_control c = { .id = id };

	if (ioctl(fd, VIDIOC_G_CTRL, &c) < 0)
		return -errno;
	*value = c.value;
	return 0;
}

/* Capabilities must say what the kernel has, no more and no less. */
static void check_caps(struct facet_camera *cam, int kfd, struct facet_camera_caps *caps)
{
	int k_gain = kernel_has_ctrl(kfd, V4L2_CID_GAIN);
	int k_exp = kernel_has_ctrl(kfd, V4L2_CID_EXPOSURE_ABSOLUTE) ||
		    kernel_has_ctrl(kfd, V4L2_CID_EXPOSURE);

	if (facet_camera_query(cam, caps) < 0) {
		fail("query: returned an error");
		return;
	}
	printf("VMCAM caps size %dx%d..%dx%d gain %d [%g, %g] dB exposure %d formats 0x%x\n",
	       caps->min_width, caps->min_height, caps->max_width, caps->max_height, caps->has_gain,
	       caps->min_gain_db, caps->max_gain_db, caps->has_exposure, (unsigned)caps->formats);
	if (caps->has_gain != (k_gain != 0) || caps->has_exposure != (k_exp != 0)) {
		printf("VMCAM FAIL caps: facet says gain %d exposure %d, kernel has gain %d exposure %d\n",
		       caps->has_gain, caps->has_exposure, k_gain, k_exp);
		failures++;
	} else {
		printf("VMCAM ok caps match the kernel's controls (gain %d, exposure %d)\n", k_gain, k_exp);
	}
	if (!(caps->formats & (1u << FACET_PIXFMT_MONO8)) || !(caps->formats & (1u << FACET_PIXFMT_MONO16)))
		fail("caps: vivid offers GREY and Y16 but facet does not list mono8 and mono16");
}

/* The size and format facet reports must be the kernel's current format. */
static void check_format(int kfd, const struct facet_camera_settings *s, int req_w, int req_h)
{
	struct v4l2_format f = { .type = V4L2_BUF_TYPE_VIDEO_CAPTURE };
	uint32_t want = s->format == FACET_PIXFMT_MONO16 ? V4L2_PIX_FMT_Y16 : V4L2_PIX_FMT_GREY;

	if (ioctl(kfd, VIDIOC_G_FMT, &f) < 0) {
		fail("G_FMT on the test's own descriptor failed");
		return;
	}
	printf("VMCAM format requested %dx%d, facet reports %dx%d, kernel has %ux%u %.4s\n", req_w,
	       req_h, s->width, s->height, f.fmt.pix.width, f.fmt.pix.height,
	       (const char *)&f.fmt.pix.pixelformat);
	if ((unsigned)s->width != f.fmt.pix.width || (unsigned)s->height != f.fmt.pix.height)
		fail("format: facet's reported size differs from the kernel's");
	else if (f.fmt.pix.pixelformat != want)
		fail("format: kernel pixel format is not the one asked for");
	else
		printf("VMCAM ok format negotiated and reported as the kernel has it\n");
}

/* n frames: OK status, size, rising sequence, sane monotonic timestamps,
 * DN within bit depth and not constant (vivid draws a test pattern). */
static int check_frames(struct facet_camera *cam, const struct facet_camera_settings *s, int n,
			const char *label)
{
	uint64_t prev_seq = 0;
	int64_t prev_ts = -1;
	int i, bad = 0;

	for (i = 0; i < n && !bad; i++) {
		struct facet_err err = { "" };
		struct facet_frame f;
		int64_t now = mono_ns();
		uint16_t lo = 65535, hi = 0;
		size_t p, np;
		int r = facet_camera_get_frame(cam, 3000, &f, &err);

		if (r < 0 || f.status != FACET_FRAME_OK) {
			printf("VMCAM FAIL %s: frame %d: r=%d status=%d %s\n", label, i, r,
			       r < 0 ? -1 : (int)f.status, err.msg);
			bad = 1;
			break;
		}
		np = (size_t)f.width * (size_t)f.height;
		for (p = 0; p < np; p++) {
			lo = f.pixels[p] < lo ? f.pixels[p] : lo;
			hi = f.pixels[p] > hi ? f.pixels[p] : hi;
		}
		if (f.width != s->width || f.height != s->height) {
			printf("VMCAM FAIL %s: frame %d is %dx%d, configured %dx%d\n", label, i, f.width,
			       f.height, s->width, s->height);
			bad = 1;
		} else if (i > 0 && f.sequence < prev_seq) {
			printf("VMCAM FAIL %s: sequence %llu after %llu\n", label,
			       (unsigned long long)f.sequence, (unsigned long long)prev_seq);
			bad = 1;
		} else if (i > 0 && f.sequence == prev_seq) {
			/* vivid under TCG occasionally repeats a sequence number
			 * (see the fps check); a step back would be facet's fault. */
			printf("VMCAM note %s: sequence %llu repeated\n", label, (unsigned long long)f.sequence);
		} else if (f.ts_end_ns <= 0 || f.ts_end_ns < prev_ts ||
			   llabs(now - f.ts_end_ns) > 5000000000LL) {
			printf("VMCAM FAIL %s: frame %d timestamp %lld (previous %lld, now %lld)\n", label,
			       i, (long long)f.ts_end_ns, (long long)prev_ts, (long long)now);
			bad = 1;
		} else if (hi > (1u << s->bit_depth) - 1 || lo == hi) {
			printf("VMCAM FAIL %s: frame %d DN range [%u, %u] for %d bits\n", label, i, lo,
			       hi, s->bit_depth);
			bad = 1;
		}
		if (i == 0 || i == n - 1)
			printf("VMCAM frame %s #%d seq %llu ts %lld DN [%u, %u]\n", label, i,
			       (unsigned long long)f.sequence, (long long)f.ts_end_ns, lo, hi);
		prev_seq = f.sequence;
		prev_ts = f.ts_end_ns;
	}
	if (bad) {
		failures++;
		return -1;
	}
	printf("VMCAM ok %s: %d frames, rising sequence, monotonic timestamps\n", label, n);
	return 0;
}

/* Gain through facet must reach the kernel's control; a missing exposure
 * control must be refused with a message or reported, never crash. */
static void check_controls(struct facet_camera *cam, int kfd, const struct facet_camera_caps *caps,
			   const struct facet_camera_settings *s)
{
	struct facet_err err = { "" };
	int g_lo = 0, g_hi = 0, r;

	if (caps->has_gain && caps->max_gain_db > caps->min_gain_db) {
		r = facet_camera_set_exposure(cam, s->exposure_us, caps->min_gain_db, &err);
		if (r == 0)
			r = kernel_ctrl(kfd, V4L2_CID_GAIN, &g_lo);
		if (r == 0)
			r = facet_camera_set_exposure(cam, s->exposure_us, caps->max_gain_db, &err);
		if (r == 0)
			r = kernel_ctrl(kfd, V4L2_CID_GAIN, &g_hi);
		printf("VMCAM gain %g dB -> kernel %d, %g dB -> kernel %d (r=%d %s)\n", caps->min_gain_db,
		       g_lo, caps->max_gain_db, g_hi, r, err.msg);
		if (r < 0 || g_hi <= g_lo)
			fail("controls: gain set through facet did not reach the kernel control");
		else
			printf("VMCAM ok gain reaches V4L2_CID_GAIN\n");
	}
	if (!caps->has_exposure) {
		err.msg[0] = '\0';
		r = facet_camera_set_exposure(cam, s->exposure_us * 2, caps->min_gain_db, &err);
		printf("VMCAM exposure change without an exposure control: r=%d \"%s\"\n", r, err.msg);
		if (r < 0 && !err.msg[0])
			fail("controls: exposure refused without a message");
		else
			printf("VMCAM ok absent exposure control handled cleanly\n");
	}
}

static int cmd_basic(int w, int h, enum facet_pixel_format fmt)
{
	struct facet_config cfg;
	struct facet_camera *cam = NULL;
	struct facet_camera_caps caps;
	struct facet_err err = { "" };
	struct facet_camera_settings s;
	int kfd, r;

	build_config(&cfg, w, h, fmt);
	s = (struct facet_camera_settings){ .width = w, .height = h, .format = fmt,
					   .bit_depth = cfg.camera.bit_depth, .exposure_us = 10000 };
	kfd = open(DEVICE, O_RDWR | O_CLOEXEC);
	if (kfd < 0 || (r = facet_camera_open(&cfg, &cam, &err)) < 0) {
		printf("VMCAM FAIL open: %s\n", kfd < 0 ? strerror(errno) : err.msg);
		return 1;
	}
	printf("VMCAM ok open: %s\n", facet_camera_describe(cam) ? facet_camera_describe(cam) : "?");
	check_caps(cam, kfd, &caps);
	if ((r = facet_camera_configure(cam, &s, &err)) < 0) {
		printf("VMCAM FAIL configure %dx%d: %s\n", w, h, err.msg);
		facet_camera_close(cam);
		return 1;
	}
	check_format(kfd, &s, w, h);
	if ((r = facet_camera_start(cam, &err)) < 0)
		printf("VMCAM FAIL start: %s\n", err.msg), failures++;
	else if (check_frames(cam, &s, 8, "stream") == 0) {
		check_controls(cam, kfd, &caps, &s);
		if (facet_camera_stop(cam) < 0)
			fail("stop returned an error");
		else if ((r = facet_camera_start(cam, &err)) < 0)
			printf("VMCAM FAIL restart after stop: %s\n", err.msg), failures++;
		else
			check_frames(cam, &s, 5, "restart");
	}
	facet_camera_stop(cam);
	facet_camera_close(cam);
	close(kfd);
	return failures ? 1 : 0;
}

static int cmd_fps(double seconds, int w, int h, enum facet_pixel_format fmt, double min_ratio)
{
	struct facet_config cfg;
	struct facet_camera *cam = NULL;
	struct facet_err err = { "" };
	struct facet_camera_settings s;
	uint64_t seq0 = 0, seq1 = 0, gaps = 0, repeats = 0;
	int64_t ts0 = 0, ts1 = 0, t_start;
	long n = 0;
	double produced, fps, wall_fps;

	build_config(&cfg, w, h, fmt);
	s = (struct facet_camera_settings){ .width = w, .height = h, .format = fmt,
					   .bit_depth = cfg.camera.bit_depth, .exposure_us = 10000 };
	if (facet_camera_open(&cfg, &cam, &err) < 0 || facet_camera_configure(cam, &s, &err) < 0 ||
	    facet_camera_start(cam, &err) < 0) {
		printf("VMCAM FAIL fps setup: %s\n", err.msg);
		facet_camera_close(cam);
		return 1;
	}
	/* Warm-up: vivid has been seen to hand out sequence 0 twice right
	 * after new DV timings; the sustained rate is what is measured. */
	for (int k = 0; k < 5; k++) {
		struct facet_frame f;
		if (facet_camera_get_frame(cam, 3000, &f, &err) < 0 || f.status != FACET_FRAME_OK) {
			printf("VMCAM FAIL fps warm-up frame %d: %s\n", k, err.msg);
			facet_camera_close(cam);
			return 1;
		}
	}
	t_start = mono_ns();
	while ((double)(mono_ns() - t_start) < seconds * 1e9) {
		struct facet_frame f;

		if (facet_camera_get_frame(cam, 3000, &f, &err) < 0 || f.status != FACET_FRAME_OK) {
			printf("VMCAM FAIL fps: frame %ld: %s\n", n, err.msg);
			facet_camera_close(cam);
			return 1;
		}
		if (n == 0) {
			seq0 = f.sequence;
			ts0 = f.ts_end_ns;
		} else if (f.sequence <= seq1) {
			/* vivid under software emulation occasionally stamps two
			 * buffers with one sequence number; count it, and fail
			 * only if it is more than an occasional glitch. */
			repeats++;
			printf("VMCAM note fps: sequence %llu after %llu\n", (unsigned long long)f.sequence,
			       (unsigned long long)seq1);
		} else if (f.sequence > seq1 + 1) {
			gaps += f.sequence - seq1 - 1;
		}
		if (n == 0 || f.sequence > seq1)
			seq1 = f.sequence;
		ts1 = f.ts_end_ns;
		n++;
	}
	wall_fps = (double)n / ((double)(mono_ns() - t_start) * 1e-9);
	facet_camera_stop(cam);
	facet_camera_close(cam);
	produced = (double)(seq1 - seq0 + 1);
	fps = n > 1 && ts1 > ts0 ? (double)(n - 1) / ((double)(ts1 - ts0) * 1e-9) : 0;
	printf("VMCAM fps %dx%d: %.2f fps by buffer timestamps, %.2f wall, %ld frames, %llu dropped "
	       "(sequence gaps), %llu repeated, %.1f%% of vivid's frames delivered\n",
	       s.width, s.height, fps, wall_fps, n, (unsigned long long)gaps,
	       (unsigned long long)repeats, 100.0 * (double)n / produced);
	if (repeats * 50 > (uint64_t)n) {
		printf("VMCAM FAIL fps: %llu repeated sequence numbers in %ld frames\n",
		       (unsigned long long)repeats, n);
		return 1;
	}
	if (n < 10 || (double)n < min_ratio * produced) {
		printf("VMCAM FAIL fps: facet delivered fewer than %.0f%% of the frames vivid produced\n",
		       100 * min_ratio);
		return 1;
	}
	printf("VMCAM ok fps (%s)\n", min_ratio > 0 ? "asserted" : "measured only");
	return 0;
}

int main(int argc, char **argv)
{
	enum facet_pixel_format fmt;
	long w, h;
	double secs, ratio = 0.95;

	setvbuf(stdout, NULL, _IOLBF, 0);
	if (argc == 5 && !strcmp(argv[1], "basic") && facet_parse_long(argv[2], &w) == 0 &&
	    facet_parse_long(argv[3], &h) == 0 && parse_fmt(argv[4], &fmt) == 0)
		return cmd_basic((int)w, (int)h, fmt);
	if ((argc == 6 || argc == 7) && !strcmp(argv[1], "fps") &&
	    facet_parse_double(argv[2], &secs) == 0 && facet_parse_long(argv[3], &w) == 0 &&
	    facet_parse_long(argv[4], &h) == 0 && parse_fmt(argv[5], &fmt) == 0 &&
	    (argc == 6 || facet_parse_double(argv[6], &ratio) == 0))
		return cmd_fps(secs, (int)w, (int)h, fmt, ratio);
	fprintf(stderr, "usage: vm_cam basic W H mono8|mono16 | vm_cam fps SECONDS W H mono8|mono16 [MIN_RATIO]\n");
	return 2;
}
