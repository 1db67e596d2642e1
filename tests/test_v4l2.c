/* drivers/v4l2.c against a fake kernel behind drivers/v4l2_sys.h.
 *
 * The fake behaves like a vb2-based driver (vivid): S_FMT adjusts the size
 * (width rounded down to a multiple of 16, clamped to 16..1280 x 8..720)
 * and pads each line; REQBUFS/QUERYBUF/mmap/QBUF/DQBUF cycle a fixed pool
 * of buffers in FIFO order; a non-blocking DQBUF says EAGAIN until poll()
 * has "waited" for the frame; REQBUFS(0) is refused while buffers are still
 * mapped; once "unplugged" every ioctl fails with ENODEV and poll reports
 * POLLERR|POLLHUP. Frame contents are a closed-form pattern of (x, y,
 * sequence), so the test knows every expected pixel.
 *
 * In "timed" mode the fake is a rolling-shutter sensor on a real-time frame
 * clock instead: frame k's first row starts exposing at t0 + k * period,
 * row y readout * y / (h - 1) later; an exposure set with S_CTRL is used
 * only from the `latency`-th frame that starts after it; each frame is
 * written, when its last row is read out, into the oldest queued buffer
 * (dropped when none is queued) and stamped at that moment (end of frame).
 * Every row's value says which sim LED was lit throughout that row's
 * exposure and at which exposure it ran: (LED + 2) * 1000 + exposure in
 * 100 us units, 65535 when the LED changed during it. A sequencer run over
 * it shows every frame it kept under the wrong LED or exposure. */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

#include <cmocka.h>
#include <linux/videodev2.h>

#include "config/config.h"
#include "core/sequencer.h"
#include "drivers/camera.h"
#include "drivers/light.h"
#include "drivers/v4l2_sys.h"

/* cmocka 1.1 has no assert_double_equal */
#define assert_near(a, b, tol) \
	do { \
		double a_ = (a), b_ = (b); \
		if (!(fabs(a_ - b_) <= (tol))) \
			fail_msg("%s = %.9g, expected %.9g", #a, a_, b_); \
	} while (0)

#define FAKE_FD 4242
#define FAKE_PATH "/dev/video-fake"
#define FAKE_MAX_BUFS 6
#define FAKE_PAD 24   /* bytes of padding per line */

struct fake_buf {
	uint8_t *mem;
	size_t len;
	bool queued;
	int mapped;
};

struct fake {
	/* device model */
	uint32_t device_caps;
	uint32_t fourccs[8];
	int n_fourccs;
	bool has_exposure, has_exposure_auto, has_gain, has_autogain;
	bool monotonic;
	/* state */
	bool open;
	struct v4l2_pix_format fmt;
	long exposure, exposure_auto, gain, autogain;
	bool exposure_set_while_auto;
	struct fake_buf bufs[FAKE_MAX_BUFS];
	unsigned nbuf;
	unsigned fifo[FAKE_MAX_BUFS], fifo_n;
	bool streaming;
	bool ready;               /* a frame has completed (poll has waited) */
	uint32_t seq;             /* next kernel sequence */
	int frames;               /* frames produced since open */
	bool gone;
	/* script (frame numbers count from 0 since open; -1 never) */
	int max_frames;           /* poll times out after this many */
	int gap_at, gap_len;
	int error_at, short_at;
	int unplug_after;         /* gone once this many frames were produced */
	bool always_ready;        /* no EAGAIN (throughput) */
	int poll_eintr;           /* poll fails with EINTR this many times first */
	/* counters */
	int n_eagain, n_poll, n_mmap, n_munmap, n_streamon, n_streamoff;
	int64_t fill_ns;          /* time the fake spent drawing frames */
	/* timed mode (rolling-shutter sensor on a frame clock) */
	bool timed;
	int64_t t0_ns, period_ns, readout_ns;
	int latency;              /* frames before a new exposure is used; */
	bool latency_random;      /* or 1..3, drawn per change */
	unsigned rand_state;
	unsigned min_buffers;     /* REQBUFS grants at least this many */
	uint64_t next_k;          /* next frame to complete */
	struct { int64_t t_ns; long value; int latency; } exp_hist[4096];
	int n_exp;
	unsigned done[FAKE_MAX_BUFS], done_n;   /* filled, not yet dequeued */
	uint32_t done_seq[FAKE_MAX_BUFS];
	int64_t done_ts[FAKE_MAX_BUFS];
	int timed_dropped;
};

static struct fake F;

static void fake_reset(void)
{
	memset(&F, 0, sizeof(F));
	F.device_caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING;
	F.fourccs[0] = V4L2_PIX_FMT_YUYV;
	F.fourccs[1] = V4L2_PIX_FMT_GREY;
	F.fourccs[2] = V4L2_PIX_FMT_Y12;
	F.fourccs[3] = V4L2_PIX_FMT_Y16;
	F.fourccs[4] = V4L2_PIX_FMT_SRGGB8;
	F.fourccs[5] = V4L2_PIX_FMT_SRGGB16;
	F.n_fourccs = 6;
	F.has_exposure = F.has_exposure_auto = F.has_gain = F.has_autogain = true;
	F.monotonic = true;
	F.exposure = 100;
	F.exposure_auto = V4L2_EXPOSURE_APERTURE_PRIORITY;
	F.gain = 32;
	F.autogain = 1;
	F.max_frames = 1000000;
	F.gap_at = F.error_at = F.short_at = F.unplug_after = -1;
	F.fmt.width = 640;
	F.fmt.height = 480;
	F.fmt.pixelformat = V4L2_PIX_FMT_YUYV;
}

static int bpp_of(uint32_t fourcc)
{
	return (fourcc == V4L2_PIX_FMT_GREY || fourcc == V4L2_PIX_FMT_SRGGB8) ? 1 : 2;
}

static int depth_of(uint32_t fourcc)
{
	switch (fourcc) {
	case V4L2_PIX_FMT_Y10: return 10;
	case V4L2_PIX_FMT_Y12: return 12;
	case V4L2_PIX_FMT_GREY: case V4L2_PIX_FMT_SRGGB8: return 8;
	default: return 16;
	}
}

static bool is_bayer(uint32_t fourcc)
{
	return fourcc == V4L2_PIX_FMT_SRGGB8 || fourcc == V4L2_PIX_FMT_SRGGB16;
}

/* Ground truth: mono pattern and Bayer channel values. */
static uint16_t mono_value(int x, int y, uint32_t seq, int depth)
{
	return (uint16_t)(((unsigned)x * 7u + (unsigned)y * 13u + seq * 101u) & ((1u << depth) - 1u));
}

static uint16_t bayer_value(int x, int y, uint32_t seq, int depth)
{
	bool r = !(y & 1) && !(x & 1), b = (y & 1) && (x & 1);
	if (depth == 8)
		return (uint16_t)(r ? 40 + (seq & 7) : b ? 200 : 100);
	return (uint16_t)(r ? 1000 + seq : b ? 60001 : 30000);
}

static int64_t mono_now(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static void fill_frame(struct fake_buf *b, uint32_t seq)
{
	int d = depth_of(F.fmt.pixelformat), bpp = bpp_of(F.fmt.pixelformat);
	memset(b->mem, 0xee, b->len);   /* padding must not leak into pixels */
	for (unsigned y = 0; y < F.fmt.height; y++) {
		uint8_t *row = b->mem + (size_t)y * F.fmt.bytesperline;
		for (unsigned x = 0; x < F.fmt.width; x++) {
			uint16_t v = is_bayer(F.fmt.pixelformat) ? bayer_value((int)x, (int)y, seq, d)
								 : mono_value((int)x, (int)y, seq, d);
			if (bpp == 1) {
				row[x] = (uint8_t)v;
			} else {
				row[2 * x] = (uint8_t)(v & 0xff);
				row[2 * x + 1] = (uint8_t)(v >> 8);
			}
		}
	}
}

static int efail(int e)
{
	errno = e;
	return -1;
}

static int fake_open(const char *path, int flags)
{
	(void)flags;
	if (strcmp(path, FAKE_PATH) != 0)
		return efail(ENOENT);
	assert_true(flags & O_CLOEXEC);
	assert_true(flags & O_NONBLOCK);
	F.open = true;
	return FAKE_FD;
}

static int fake_close(int fd)
{
	assert_int_equal(fd, FAKE_FD);
	F.open = false;
	return 0;
}

static bool offered(uint32_t fourcc)
{
	for (int i = 0; i < F.n_fourccs; i++)
		if (F.fourccs[i] == fourcc)
			return true;
	return false;
}

static void negotiate(struct v4l2_pix_format *p)
{
	if (!offered(p->pixelformat))
		p->pixelformat = F.fourccs[0];
	unsigned w = p->width & ~15u, h = p->height;
	p->width = w < 16 ? 16 : w > 1280 ? 1280 : w;
	p->height = h < 8 ? 8 : h > 720 ? 720 : h;
	p->field = V4L2_FIELD_NONE;
	p->bytesperline = p->width * (unsigned)bpp_of(p->pixelformat) + FAKE_PAD;
	p->sizeimage = p->bytesperline * p->height;
}

static int ctrl_query(struct v4l2_queryctrl *q)
{
	struct v4l2_queryctrl r = { .id = q->id, .step = 1 };
	switch (q->id) {
	case V4L2_CID_EXPOSURE_ABSOLUTE:
		if (!F.has_exposure)
			return efail(EINVAL);
		r.type = V4L2_CTRL_TYPE_INTEGER, r.minimum = 1, r.maximum = 10000, r.default_value = 100;
		break;
	case V4L2_CID_EXPOSURE_AUTO:
		if (!F.has_exposure_auto)
			return efail(EINVAL);
		r.type = V4L2_CTRL_TYPE_MENU, r.minimum = 0, r.maximum = 3, r.default_value = 3;
		break;
	case V4L2_CID_GAIN:
		if (!F.has_gain)
			return efail(EINVAL);
		r.type = V4L2_CTRL_TYPE_INTEGER, r.minimum = 0, r.maximum = 255, r.default_value = 32;
		break;
	case V4L2_CID_AUTOGAIN:
		if (!F.has_autogain)
			return efail(EINVAL);
		r.type = V4L2_CTRL_TYPE_BOOLEAN, r.minimum = 0, r.maximum = 1, r.default_value = 1;
		break;
	default:
		return efail(EINVAL);
	}
	*q = r;
	return 0;
}

static long *ctrl_slot(uint32_t id)
{
	switch (id) {
	case V4L2_CID_EXPOSURE_ABSOLUTE: return F.has_exposure ? &F.exposure : NULL;
	case V4L2_CID_EXPOSURE_AUTO: return F.has_exposure_auto ? &F.exposure_auto : NULL;
	case V4L2_CID_GAIN: return F.has_gain ? &F.gain : NULL;
	case V4L2_CID_AUTOGAIN: return F.has_autogain ? &F.autogain : NULL;
	default: return NULL;
	}
}

/* ---- timed mode ---- */

static void note_exposure(long value)
{
	assert_true(F.n_exp < (int)(sizeof(F.exp_hist) / sizeof(F.exp_hist[0])));
	F.exp_hist[F.n_exp].t_ns = mono_now();
	F.exp_hist[F.n_exp].value = value;
	F.rand_state = F.rand_state * 1103515245u + 12345u;
	F.exp_hist[F.n_exp++].latency = F.latency_random ? 1 + (int)((F.rand_state >> 16) % 3) : F.latency;
}

/* Exposure (control units) of frame k: the last value set whose latency
 * has passed, i.e. set before frame k - latency began. */
static long timed_exposure(uint64_t k)
{
	long v = F.n_exp ? F.exp_hist[0].value : F.exposure;
	for (int i = 0; i < F.n_exp; i++) {
		int64_t dt = F.exp_hist[i].t_ns - F.t0_ns;
		int64_t first = dt <= 0 ? 0 : (dt + F.period_ns - 1) / F.period_ns;
		if (first + F.exp_hist[i].latency <= (int64_t)k)
			v = F.exp_hist[i].value;
	}
	return v;
}

static int64_t timed_eof(uint64_t k)
{
	return F.t0_ns + (int64_t)k * F.period_ns + F.readout_ns + timed_exposure(k) * 100000;
}

static void timed_fill(struct fake_buf *b, uint64_t k)
{
	int64_t s0 = F.t0_ns + (int64_t)k * F.period_ns, e_ns = timed_exposure(k) * 100000;
	assert_int_equal(F.fmt.pixelformat, V4L2_PIX_FMT_Y16);
	for (unsigned y = 0; y < F.fmt.height; y++) {
		int64_t a = s0 + F.readout_ns * (int64_t)y / (int64_t)(F.fmt.height - 1);
		int led = facet_sim_lights_during(a, a + e_ns);
		uint16_t v = led >= -1 ? (uint16_t)((led + 2) * 1000 + timed_exposure(k)) : 65535;
		uint8_t *row = b->mem + (size_t)y * F.fmt.bytesperline;
		for (unsigned x = 0; x < F.fmt.width; x++) {
			row[2 * x] = (uint8_t)(v & 0xff);
			row[2 * x + 1] = (uint8_t)(v >> 8);
		}
	}
}

/* Completes every frame whose readout has ended by now. */
static void timed_advance(void)
{
	int64_t now = mono_now();
	while (timed_eof(F.next_k) <= now) {
		if (F.fifo_n > 0) {
			unsigned idx = F.fifo[0];
			memmove(F.fifo, F.fifo + 1, (F.fifo_n - 1) * sizeof(F.fifo[0]));
			F.fifo_n--;
			timed_fill(&F.bufs[idx], F.next_k);
			F.done[F.done_n] = idx;
			F.done_seq[F.done_n] = (uint32_t)F.next_k;
			F.done_ts[F.done_n++] = timed_eof(F.next_k);
		} else {
			F.timed_dropped++;
		}
		F.next_k++;
	}
}

static int timed_produce(struct v4l2_buffer *b)
{
	timed_advance();
	if (F.done_n == 0) {
		F.n_eagain++;
		return efail(EAGAIN);
	}
	unsigned idx = F.done[0];
	memset(b, 0, sizeof(*b));
	b->index = idx;
	b->type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	b->memory = V4L2_MEMORY_MMAP;
	b->sequence = F.done_seq[0];
	b->bytesused = F.fmt.sizeimage;
	b->flags = (F.monotonic ? V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC : V4L2_BUF_FLAG_TIMESTAMP_COPY) |
		   V4L2_BUF_FLAG_TSTAMP_SRC_EOF;
	/* A COPY stamp is whatever the application queued: here, nonsense. */
	int64_t t = F.monotonic ? F.done_ts[0] : 12345;
	b->timestamp.tv_sec = t / 1000000000;
	b->timestamp.tv_usec = (t % 1000000000) / 1000;
	memmove(F.done, F.done + 1, (F.done_n - 1) * sizeof(F.done[0]));
	memmove(F.done_seq, F.done_seq + 1, (F.done_n - 1) * sizeof(F.done_seq[0]));
	memmove(F.done_ts, F.done_ts + 1, (F.done_n - 1) * sizeof(F.done_ts[0]));
	F.done_n--;
	F.bufs[idx].queued = false;
	F.frames++;
	return 0;
}

/* poll: sleeps until the next frame is read out (or the timeout). */
static int timed_poll(struct pollfd *p, int timeout_ms)
{
	timed_advance();
	if (F.done_n == 0) {
		int64_t wait = timed_eof(F.next_k) - mono_now();
		bool in_time = wait <= (int64_t)timeout_ms * 1000000;
		if (!in_time)
			wait = (int64_t)timeout_ms * 1000000;
		struct timespec ts = { .tv_sec = wait / 1000000000, .tv_nsec = wait % 1000000000 };
		if (wait > 0)
			nanosleep(&ts, NULL);
		if (!in_time) {
			p->revents = 0;
			return 0;
		}
	}
	p->revents = POLLIN | POLLRDNORM;
	return 1;
}

static int produce(struct v4l2_buffer *b)
{
	if (F.timed)
		return timed_produce(b);
	if (F.fifo_n == 0 || (!F.ready && !F.always_ready)) {
		F.n_eagain++;
		return efail(EAGAIN);
	}
	unsigned idx = F.fifo[0];
	memmove(F.fifo, F.fifo + 1, (F.fifo_n - 1) * sizeof(F.fifo[0]));
	F.fifo_n--;
	F.bufs[idx].queued = false;
	F.ready = false;
	if (F.frames == F.gap_at)
		F.seq += (uint32_t)F.gap_len;
	int64_t t_fill = mono_now();
	fill_frame(&F.bufs[idx], F.seq);
	F.fill_ns += mono_now() - t_fill;
	memset(b, 0, sizeof(*b));
	b->index = idx;
	b->type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	b->memory = V4L2_MEMORY_MMAP;
	b->sequence = F.seq++;
	b->bytesused = F.fmt.sizeimage;
	b->flags = (F.monotonic ? V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC : V4L2_BUF_FLAG_TIMESTAMP_COPY) |
		   V4L2_BUF_FLAG_TSTAMP_SRC_EOF;
	if (F.frames == F.error_at)
		b->flags |= V4L2_BUF_FLAG_ERROR;
	if (F.frames == F.short_at)
		b->bytesused = F.fmt.sizeimage / 2;
	int64_t t = mono_now();
	b->timestamp.tv_sec = t / 1000000000;
	b->timestamp.tv_usec = (t % 1000000000) / 1000;
	F.frames++;
	if (F.frames == F.unplug_after)
		F.gone = true;   /* this frame still arrives; the next call fails */
	return 0;
}

static int fake_reqbufs(struct v4l2_requestbuffers *rb)
{
	if (F.streaming)
		return efail(EBUSY);
	for (unsigned i = 0; i < F.nbuf; i++)
		if (F.bufs[i].mapped)
			return efail(EBUSY);   /* vb2: buffers in use */
	for (unsigned i = 0; i < F.nbuf; i++)
		free(F.bufs[i].mem);
	memset(F.bufs, 0, sizeof(F.bufs));
	F.nbuf = rb->count > FAKE_MAX_BUFS ? FAKE_MAX_BUFS : rb->count;
	if (rb->count > 0 && F.nbuf < F.min_buffers)
		F.nbuf = F.min_buffers;
	for (unsigned i = 0; i < F.nbuf; i++) {
		F.bufs[i].len = F.fmt.sizeimage;
		F.bufs[i].mem = malloc(F.bufs[i].len);
		assert_non_null(F.bufs[i].mem);
	}
	F.fifo_n = 0;
	rb->count = F.nbuf;
	return 0;
}

static int fake_buffer_ioctl(unsigned long req, void *arg)
{
	struct v4l2_buffer *b = arg;
	int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	switch (req) {
	case VIDIOC_REQBUFS:
		return fake_reqbufs(arg);
	case VIDIOC_QUERYBUF:
		if (b->index >= F.nbuf)
			return efail(EINVAL);
		b->length = (uint32_t)F.bufs[b->index].len;
		b->m.offset = b->index * 0x100000u;
		b->flags = F.monotonic ? V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC : V4L2_BUF_FLAG_TIMESTAMP_COPY;
		return 0;
	case VIDIOC_QBUF:
		if (b->index >= F.nbuf || F.bufs[b->index].queued)
			return efail(EINVAL);
		F.bufs[b->index].queued = true;
		F.fifo[F.fifo_n++] = b->index;
		return 0;
	case VIDIOC_DQBUF:
		if (!F.streaming)
			return efail(EINVAL);
		return produce(b);
	case VIDIOC_STREAMON:
		assert_int_equal(*(int *)arg, type);
		if (F.nbuf == 0)
			return efail(EINVAL);
		F.streaming = true;
		F.seq = 0;
		F.n_streamon++;
		F.t0_ns = mono_now();
		F.next_k = 0;
		F.done_n = 0;
		return 0;
	case VIDIOC_STREAMOFF:
		F.streaming = false;
		F.ready = false;
		for (unsigned i = 0; i < F.nbuf; i++)
			F.bufs[i].queued = false;
		F.fifo_n = 0;
		F.done_n = 0;
		F.n_streamoff++;
		return 0;
	}
	return efail(ENOTTY);
}

static int fake_ioctl(int fd, unsigned long req, void *arg)
{
	assert_int_equal(fd, FAKE_FD);
	if (F.gone)
		return efail(ENODEV);
	switch (req) {
	case VIDIOC_QUERYCAP: {
		struct v4l2_capability *c = arg;
		memset(c, 0, sizeof(*c));
		snprintf((char *)c->driver, sizeof(c->driver), "fakevid");
		snprintf((char *)c->card, sizeof(c->card), "Fake Camera");
		snprintf((char *)c->bus_info, sizeof(c->bus_info), "platform:fake");
		c->device_caps = F.device_caps;
		c->capabilities = F.device_caps | V4L2_CAP_DEVICE_CAPS;
		return 0;
	}
	case VIDIOC_ENUM_FMT: {
		struct v4l2_fmtdesc *d = arg;
		if (d->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || d->index >= (unsigned)F.n_fourccs)
			return efail(EINVAL);
		d->pixelformat = F.fourccs[d->index];
		return 0;
	}
	case VIDIOC_ENUM_FRAMESIZES: {
		struct v4l2_frmsizeenum *s = arg;
		if (s->index > 0 || !offered(s->pixel_format))
			return efail(EINVAL);
		s->type = V4L2_FRMSIZE_TYPE_STEPWISE;
		s->stepwise.min_width = 16, s->stepwise.max_width = 1280, s->stepwise.step_width = 16;
		s->stepwise.min_height = 8, s->stepwise.max_height = 720, s->stepwise.step_height = 1;
		return 0;
	}
	case VIDIOC_S_FMT: case VIDIOC_TRY_FMT: {
		struct v4l2_format *f = arg;
		if (f->type != V4L2_BUF_TYPE_VIDEO_CAPTURE)
			return efail(EINVAL);
		if (req == VIDIOC_S_FMT && F.nbuf > 0)
			return efail(EBUSY);
		negotiate(&f->fmt.pix);
		if (req == VIDIOC_S_FMT)
			F.fmt = f->fmt.pix;
		return 0;
	}
	case VIDIOC_QUERYCTRL:
		return ctrl_query(arg);
	case VIDIOC_S_CTRL: case VIDIOC_G_CTRL: {
		struct v4l2_control *c = arg;
		long *slot = ctrl_slot(c->id);
		if (!slot)
			return efail(EINVAL);
		if (req == VIDIOC_G_CTRL) {
			c->value = (int32_t)*slot;
			return 0;
		}
		if (c->id == V4L2_CID_EXPOSURE_ABSOLUTE && F.exposure_auto != V4L2_EXPOSURE_MANUAL)
			F.exposure_set_while_auto = true;
		*slot = c->value;
		if (c->id == V4L2_CID_EXPOSURE_ABSOLUTE)
			note_exposure(c->value);
		return 0;
	}
	}
	return fake_buffer_ioctl(req, arg);
}

static void *fake_mmap(void *addr, size_t len, int prot, int flags, int fd, off_t off)
{
	(void)addr;
	assert_int_equal(fd, FAKE_FD);
	assert_true(prot & PROT_READ);
	assert_true(flags & MAP_SHARED);
	if (F.gone) {
		errno = ENODEV;
		return MAP_FAILED;
	}
	unsigned idx = (unsigned)(off / 0x100000);
	if (idx >= F.nbuf || off % 0x100000 || len != F.bufs[idx].len) {
		errno = EINVAL;
		return MAP_FAILED;
	}
	F.bufs[idx].mapped++;
	F.n_mmap++;
	return F.bufs[idx].mem;
}

static int fake_munmap(void *addr, size_t len)
{
	for (unsigned i = 0; i < F.nbuf; i++) {
		if (F.bufs[i].mem == addr && F.bufs[i].len == len && F.bufs[i].mapped) {
			F.bufs[i].mapped--;
			F.n_munmap++;
			return 0;
		}
	}
	return efail(EINVAL);
}

static int fake_poll(struct pollfd *p, nfds_t n, int timeout_ms)
{
	assert_int_equal(n, 1);
	assert_int_equal(p->fd, FAKE_FD);
	assert_true(timeout_ms >= 0);
	F.n_poll++;
	if (F.poll_eintr > 0) {
		F.poll_eintr--;
		return efail(EINTR);
	}
	if (F.gone) {
		p->revents = POLLERR | POLLHUP | POLLPRI;
		return 1;
	}
	if (!F.streaming) {
		p->revents = POLLERR;
		return 1;
	}
	if (F.timed)
		return timed_poll(p, timeout_ms);
	if (F.frames >= F.max_frames) {
		p->revents = 0;
		return 0;   /* "waited" timeout_ms */
	}
	F.ready = true;
	p->revents = POLLIN | POLLRDNORM;
	return 1;
}

static const struct facet_v4l2_sys fake_sys = {
	.open = fake_open,
	.close = fake_close,
	.ioctl = fake_ioctl,
	.mmap = fake_mmap,
	.munmap = fake_munmap,
	.poll = fake_poll,
};

/* ---- helpers -------------------------------------------------------------- */

static const struct facet_camera_ops *ops = &facet_camera_v4l2_ops;
static struct facet_config cfg;

static int setup(void **state)
{
	(void)state;
	fake_reset();
	memset(&cfg, 0, sizeof(cfg));
	snprintf(cfg.camera.driver, sizeof(cfg.camera.driver), "v4l2");
	snprintf(cfg.camera.device, sizeof(cfg.camera.device), FAKE_PATH);
	facet_v4l2_sys_set(&fake_sys);
	return 0;
}

static int teardown(void **state)
{
	(void)state;
	facet_v4l2_sys_set(NULL);
	for (unsigned i = 0; i < F.nbuf; i++)
		free(F.bufs[i].mem);
	return 0;
}

/* Close, and check the driver closed its fd and unmapped every buffer. */
static void close_checked(void *priv)
{
	ops->close(priv);
	assert_false(F.open);
	assert_int_equal(F.n_mmap, F.n_munmap);
}

static void *open_ok(void)
{
	struct facet_err err = { "" };
	void *priv = NULL;
	int r = ops->open(&cfg, &priv, &err);
	if (r < 0)
		fail_msg("open: %s", err.msg);
	return priv;
}

static struct facet_camera_settings settings(int w, int h, enum facet_pixel_format f, int depth)
{
	struct facet_camera_settings s = { .width = w, .height = h, .format = f,
					   .bit_depth = depth, .exposure_us = 1000, .gain_db = 0 };
	return s;
}

static void configure_ok(void *priv, struct facet_camera_settings *s)
{
	struct facet_err err = { "" };
	if (ops->configure(priv, s, &err) < 0)
		fail_msg("configure: %s", err.msg);
}

static void start_ok(void *priv)
{
	struct facet_err err = { "" };
	if (ops->start(priv, &err) < 0)
		fail_msg("start: %s", err.msg);
}

static void frame_ok(void *priv, struct facet_frame *f)
{
	struct facet_err err = { "" };
	if (ops->get_frame(priv, 1000, f, &err) < 0)
		fail_msg("get_frame: %s", err.msg);
}

static void check_mono(const struct facet_frame *f, uint32_t seq, int depth)
{
	assert_int_equal(f->status, FACET_FRAME_OK);
	assert_non_null(f->pixels);
	for (int y = 0; y < f->height; y++)
		for (int x = 0; x < f->width; x++)
			if (f->pixels[(size_t)y * (size_t)f->width + (size_t)x] != mono_value(x, y, seq, depth))
				fail_msg("pixel (%d,%d) of seq %u: %u, expected %u", x, y, seq,
					 f->pixels[(size_t)y * (size_t)f->width + (size_t)x],
					 mono_value(x, y, seq, depth));
}

/* ---- tests ---------------------------------------------------------------- */

static void test_negotiation_adjusts_size(void **state)
{
	(void)state;
	void *priv = open_ok();
	struct facet_camera_caps caps;
	assert_int_equal(ops->query(priv, &caps), 0);
	assert_int_equal(caps.min_width, 16);
	assert_int_equal(caps.max_width, 1280);
	assert_int_equal(caps.min_height, 8);
	assert_int_equal(caps.max_height, 720);
	assert_int_equal(caps.formats, (1u << FACET_PIXFMT_MONO8) | (1u << FACET_PIXFMT_MONO16) |
				       (1u << FACET_PIXFMT_BAYER_RGGB8) | (1u << FACET_PIXFMT_BAYER_RGGB16));
	assert_int_equal(caps.timestamps, FACET_TS_END_OF_FRAME);
	assert_true(caps.has_exposure);
	assert_true(caps.has_gain);
	assert_near(caps.min_exposure_us, 100.0, 1e-9);
	assert_near(caps.max_exposure_us, 1e6, 1e-9);
	assert_near(caps.max_gain_db, 20 * log10(255.0 / 32.0), 1e-9);
	assert_int_equal(F.nbuf, 0);   /* the timestamp probe gave its buffer back */

	struct facet_camera_settings s = settings(1000, 700, FACET_PIXFMT_MONO16, 12);
	configure_ok(priv, &s);
	assert_int_equal(s.width, 992);    /* rounded down to 16 */
	assert_int_equal(s.height, 700);
	assert_int_equal(s.bit_depth, 12);
	assert_int_equal(F.fmt.pixelformat, V4L2_PIX_FMT_Y12);

	s = settings(4000, 3000, FACET_PIXFMT_MONO16, 12);
	configure_ok(priv, &s);
	assert_int_equal(s.width, 1280);
	assert_int_equal(s.height, 720);

	/* 14 significant bits: the smallest deeper format the device has */
	s = settings(640, 480, FACET_PIXFMT_MONO16, 14);
	configure_ok(priv, &s);
	assert_int_equal(F.fmt.pixelformat, V4L2_PIX_FMT_Y16);
	assert_int_equal(s.bit_depth, 16);
	close_checked(priv);
}

static void test_format_not_offered(void **state)
{
	(void)state;
	F.fourccs[0] = V4L2_PIX_FMT_YUYV;
	F.fourccs[1] = V4L2_PIX_FMT_GREY;
	F.n_fourccs = 2;
	void *priv = open_ok();
	struct facet_camera_settings s = settings(640, 480, FACET_PIXFMT_BAYER_RGGB16, 12);
	struct facet_err err = { "" };
	assert_int_equal(ops->configure(priv, &s, &err), -ENOTSUP);
	assert_non_null(strstr(err.msg, FAKE_PATH ": pixel_format bayer_rggb16: not offered"));
	assert_non_null(strstr(err.msg, "offers GREY YUYV"));
	close_checked(priv);
}

/* A webcam with only YUYV: mono8 from its Y samples. */
static void test_yuyv_luma(void **state)
{
	(void)state;
	F.fourccs[0] = V4L2_PIX_FMT_YUYV;
	F.n_fourccs = 1;
	void *priv = open_ok();
	struct facet_camera_caps caps;
	assert_int_equal(ops->query(priv, &caps), 0);
	assert_int_equal(caps.formats, 1u << FACET_PIXFMT_MONO8);
	struct facet_camera_settings s = settings(64, 16, FACET_PIXFMT_MONO8, 8);
	configure_ok(priv, &s);
	assert_int_equal(F.fmt.pixelformat, V4L2_PIX_FMT_YUYV);
	start_ok(priv);
	struct facet_frame f;
	frame_ok(priv, &f);
	/* the fake writes 16-bit LE values: the Y byte is the low one */
	check_mono(&f, 0, 8);
	close_checked(priv);
}

static void test_stream_cycles_buffers(void **state)
{
	(void)state;
	void *priv = open_ok();
	struct facet_camera_settings s = settings(100, 30, FACET_PIXFMT_MONO16, 12);
	configure_ok(priv, &s);
	assert_int_equal(s.width, 96);
	start_ok(priv);
	assert_int_equal(F.nbuf, 4);
	assert_int_equal(F.fifo_n, 4);
	F.poll_eintr = 1;   /* a signal during the first wait */
	for (uint32_t i = 0; i < 20; i++) {
		struct facet_frame f;
		int64_t before = mono_now();
		frame_ok(priv, &f);
		int64_t after = mono_now();
		assert_int_equal(f.sequence, i);
		assert_int_equal(f.width, 96);
		assert_int_equal(f.height, 30);
		check_mono(&f, i, 12);
		assert_true(f.ts_end_ns >= before && f.ts_end_ns <= after);
		assert_int_equal(f.ts_start_ns, -1);
		assert_int_equal(f.light, -2);
		assert_near(f.exposure_us, 1000.0, 1e-9);
		assert_int_equal(F.fifo_n, 4);   /* requeued at once */
	}
	/* each frame: EAGAIN, poll, DQBUF; the EINTR costs one more round */
	assert_int_equal(F.n_eagain, 21);
	assert_int_equal(F.n_poll, 21);
	assert_int_equal(F.n_mmap, 4);

	/* stop/start: buffers unmapped and freed, sequence continues */
	assert_int_equal(ops->stop(priv), 0);
	assert_int_equal(F.n_munmap, 4);
	assert_int_equal(F.nbuf, 0);
	assert_false(F.streaming);
	start_ok(priv);
	for (uint32_t i = 0; i < 3; i++) {
		struct facet_frame f;
		frame_ok(priv, &f);
		assert_int_equal(f.sequence, 20 + i);
		check_mono(&f, i, 12);   /* the kernel restarted at 0 */
	}
	assert_int_equal(F.n_streamon, 2);
	close_checked(priv);
	assert_int_equal(F.n_streamoff, 2);
}

static void test_sequence_gap_is_visible(void **state)
{
	(void)state;
	F.gap_at = 5;
	F.gap_len = 3;
	void *priv = open_ok();
	struct facet_camera_settings s = settings(64, 16, FACET_PIXFMT_MONO8, 8);
	configure_ok(priv, &s);
	start_ok(priv);
	const uint64_t want[] = { 0, 1, 2, 3, 4, 8, 9, 10 };
	for (size_t i = 0; i < sizeof(want) / sizeof(want[0]); i++) {
		struct facet_frame f;
		frame_ok(priv, &f);
		assert_int_equal(f.sequence, want[i]);
		check_mono(&f, (uint32_t)want[i], 8);
	}
	close_checked(priv);
}

static void test_error_and_short_buffers_incomplete(void **state)
{
	(void)state;
	F.error_at = 2;
	F.short_at = 4;
	void *priv = open_ok();
	struct facet_camera_settings s = settings(64, 16, FACET_PIXFMT_MONO16, 16);
	configure_ok(priv, &s);
	start_ok(priv);
	for (uint32_t i = 0; i < 6; i++) {
		struct facet_frame f;
		frame_ok(priv, &f);
		assert_int_equal(f.sequence, i);
		if (i == 2 || i == 4) {
			assert_int_equal(f.status, FACET_FRAME_INCOMPLETE);
			assert_null(f.pixels);
		} else {
			check_mono(&f, i, 16);
		}
	}
	assert_int_equal(F.fifo_n, 4);   /* bad buffers went back to the driver too */
	close_checked(priv);
}

static void test_enodev_mid_stream(void **state)
{
	(void)state;
	F.unplug_after = 3;
	void *priv = open_ok();
	struct facet_camera_settings s = settings(64, 16, FACET_PIXFMT_MONO8, 8);
	configure_ok(priv, &s);
	start_ok(priv);
	struct facet_frame f;
	struct facet_err err = { "" };
	frame_ok(priv, &f);
	frame_ok(priv, &f);
	/* the third frame is dequeued but its requeue finds the device gone */
	assert_int_equal(ops->get_frame(priv, 1000, &f, &err), -ENODEV);
	assert_string_equal(err.msg, FAKE_PATH ": device disappeared");
	err.msg[0] = '\0';
	assert_int_equal(ops->get_frame(priv, 1000, &f, &err), -ENODEV);
	assert_string_equal(err.msg, FAKE_PATH ": device disappeared");
	assert_int_equal(ops->stop(priv), 0);
	close_checked(priv);
}

static void test_enodev_while_waiting(void **state)
{
	(void)state;
	void *priv = open_ok();
	struct facet_camera_settings s = settings(64, 16, FACET_PIXFMT_MONO8, 8);
	configure_ok(priv, &s);
	start_ok(priv);
	struct facet_frame f;
	struct facet_err err = { "" };
	frame_ok(priv, &f);
	F.gone = true;
	assert_int_equal(ops->get_frame(priv, 1000, &f, &err), -ENODEV);
	assert_string_equal(err.msg, FAKE_PATH ": device disappeared");
	close_checked(priv);
}

static void test_timeout(void **state)
{
	(void)state;
	F.max_frames = 2;
	void *priv = open_ok();
	struct facet_camera_settings s = settings(64, 16, FACET_PIXFMT_MONO8, 8);
	configure_ok(priv, &s);
	start_ok(priv);
	struct facet_frame f;
	struct facet_err err = { "" };
	frame_ok(priv, &f);
	frame_ok(priv, &f);
	assert_int_equal(ops->get_frame(priv, 50, &f, &err), 0);
	assert_int_equal(f.status, FACET_FRAME_TIMEOUT);
	assert_null(f.pixels);
	close_checked(priv);
}

static void test_no_exposure_control(void **state)
{
	(void)state;
	F.has_exposure = F.has_exposure_auto = false;
	void *priv = open_ok();
	struct facet_camera_caps caps;
	assert_int_equal(ops->query(priv, &caps), 0);
	assert_false(caps.has_exposure);
	assert_true(caps.has_gain);
	struct facet_camera_settings s = settings(64, 16, FACET_PIXFMT_MONO8, 8);
	configure_ok(priv, &s);
	struct facet_err err = { "" };
	assert_int_equal(ops->set_exposure(priv, 2000, 0, &err), -ENOTSUP);
	assert_non_null(strstr(err.msg, FAKE_PATH ": exposure 2000 us: the device has no exposure control"));
	assert_int_equal(ops->set_exposure(priv, 1000, 6, &err), 0);   /* gain alone is fine */
	assert_int_equal(F.gain, 64);
	close_checked(priv);
}

static void test_no_gain_control(void **state)
{
	(void)state;
	F.has_gain = F.has_autogain = false;
	void *priv = open_ok();
	struct facet_camera_caps caps;
	assert_int_equal(ops->query(priv, &caps), 0);
	assert_false(caps.has_gain);
	struct facet_camera_settings s = settings(64, 16, FACET_PIXFMT_MONO8, 8);
	configure_ok(priv, &s);
	struct facet_err err = { "" };
	assert_int_equal(ops->set_exposure(priv, 1000, 3, &err), -ENOTSUP);
	assert_non_null(strstr(err.msg, "gain 3 dB: the device has no gain control"));
	close_checked(priv);
}

static void test_exposure_and_gain_controls(void **state)
{
	(void)state;
	void *priv = open_ok();
	struct facet_camera_settings s = settings(64, 16, FACET_PIXFMT_MONO8, 8);
	s.exposure_us = 1234;
	s.gain_db = 6;
	configure_ok(priv, &s);
	assert_int_equal(F.exposure_auto, V4L2_EXPOSURE_MANUAL);
	assert_false(F.exposure_set_while_auto);
	assert_int_equal(F.autogain, 0);
	assert_int_equal(F.exposure, 12);                     /* 100 us units, nearest */
	assert_near(s.exposure_us, 1200.0, 1e-9);     /* written back as applied */
	assert_int_equal(F.gain, 64);                         /* 32 (unity) * 10^(6/20) = 63.85 */
	assert_near(s.gain_db, 20 * log10(2.0), 1e-9);

	start_ok(priv);
	struct facet_frame f;
	frame_ok(priv, &f);
	assert_near(f.exposure_us, 1200.0, 1e-9);
	struct facet_err err = { "" };
	assert_int_equal(ops->set_exposure(priv, 5000, 0, &err), 0);
	assert_int_equal(F.exposure, 50);
	/* V4L2 has no per-frame exposure: a frame reports the value last set,
	 * and the caps say so (the sequencer then applies the latency rule). */
	frame_ok(priv, &f);
	assert_near(f.exposure_us, 5000.0, 1e-9);
	assert_near(f.gain_db, 20 * log10(1.0), 1e-9);
	struct facet_camera_caps caps;
	assert_int_equal(ops->query(priv, &caps), 0);
	assert_false(caps.exposure_metadata);
	assert_int_equal(caps.control_latency_frames, -1);
	assert_near(caps.readout_us, 0.0, 0);
	assert_int_equal(caps.pipeline_depth, (int)F.nbuf + 2);

	/* beyond the range: clamped to the maximum, 10000 * 100 us */
	assert_int_equal(ops->set_exposure(priv, 5e6, 0, &err), 0);
	assert_int_equal(F.exposure, 10000);
	close_checked(priv);
}

static void test_not_capture_device(void **state)
{
	(void)state;
	struct facet_err err = { "" };
	void *priv = NULL;
	F.device_caps = V4L2_CAP_VIDEO_OUTPUT | V4L2_CAP_STREAMING;
	assert_int_equal(ops->open(&cfg, &priv, &err), -ENOTSUP);
	assert_null(priv);
	assert_string_equal(err.msg, FAKE_PATH ": not a video capture device (Fake Camera)");

	F.device_caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_READWRITE;
	assert_int_equal(ops->open(&cfg, &priv, &err), -ENOTSUP);
	assert_non_null(strstr(err.msg, "without streaming I/O"));

	F.device_caps = V4L2_CAP_VIDEO_CAPTURE_MPLANE | V4L2_CAP_STREAMING;
	assert_int_equal(ops->open(&cfg, &priv, &err), -ENOTSUP);
	assert_non_null(strstr(err.msg, "multi-planar"));

	snprintf(cfg.camera.device, sizeof(cfg.camera.device), "/dev/video-none");
	assert_int_equal(ops->open(&cfg, &priv, &err), -ENOENT);
	assert_string_equal(err.msg, "/dev/video-none: cannot open: No such file or directory");
}

static void test_bayer_to_luminance(void **state)
{
	(void)state;
	void *priv = open_ok();
	struct facet_camera_settings s = settings(33, 9, FACET_PIXFMT_BAYER_RGGB8, 8);
	configure_ok(priv, &s);
	assert_int_equal(s.width, 32);
	start_ok(priv);
	struct facet_frame f;
	frame_ok(priv, &f);
	/* every 2x2 block: R + 2G + B = 40 + 200 + 200 = 440 -> 110 */
	for (int i = 0; i < 32 * 9; i++)
		assert_int_equal(f.pixels[i], 110);
	frame_ok(priv, &f);   /* R = 41: (441 + 2) / 4 = 110 (rounded) */
	for (int i = 0; i < 32 * 9; i++)
		assert_int_equal(f.pixels[i], 110);
	frame_ok(priv, &f);   /* R = 42: (442 + 2) / 4 = 111 */
	for (int i = 0; i < 32 * 9; i++)
		assert_int_equal(f.pixels[i], 111);
	ops->stop(priv);

	s = settings(32, 8, FACET_PIXFMT_BAYER_RGGB16, 16);
	configure_ok(priv, &s);
	assert_int_equal(F.fmt.pixelformat, V4L2_PIX_FMT_SRGGB16);
	start_ok(priv);
	frame_ok(priv, &f);   /* (1000 + 60000 + 60001 + 2) / 4 = 30250 */
	assert_int_equal(f.width, 32);
	assert_int_equal(f.height, 8);
	for (int i = 0; i < 32 * 8; i++)
		assert_int_equal(f.pixels[i], 30250);
	close_checked(priv);
}

/* The conversion is centred on each pixel: an impulse spreads
 * symmetrically around its own position (the 3x3 binomial kernel), not
 * into the 2x2 block to its lower right; a uniform mosaic gives
 * (R + 2G + B) / 4 everywhere, borders included. */
static void test_bayer_centred(void **state)
{
	(void)state;
	enum { N = 6 };
	uint16_t raw[N * N] = { 0 }, out[N * N];
	raw[2 * N + 2] = 1600;
	facet_bayer_to_luminance(raw, N, N, out);
	for (int y = 0; y < N; y++)
		for (int x = 0; x < N; x++) {
			int dx = abs(x - 2), dy = abs(y - 2);
			int want = dx > 1 || dy > 1 ? 0 : 1600 * (dx ? 1 : 2) * (dy ? 1 : 2) / 16;
			if (out[y * N + x] != want)
				fail_msg("impulse at (2,2): out(%d,%d) = %u, expected %d", x, y, out[y * N + x], want);
		}
	for (int y = 0; y < N; y++)
		for (int x = 0; x < N; x++)
			raw[y * N + x] = (uint16_t)(!(y & 1) && !(x & 1) ? 1000 : (y & 1) && (x & 1) ? 3000 : 2000);
	facet_bayer_to_luminance(raw, N, N, out);
	for (int i = 0; i < N * N; i++)
		assert_int_equal(out[i], (1000 + 2 * 2000 + 3000) / 4);
}

static void test_untrustworthy_timestamps(void **state)
{
	(void)state;
	F.monotonic = false;
	void *priv = open_ok();
	struct facet_camera_caps caps;
	assert_int_equal(ops->query(priv, &caps), 0);
	assert_int_equal(caps.timestamps, FACET_TS_NONE);
	struct facet_camera_settings s = settings(64, 16, FACET_PIXFMT_MONO8, 8);
	configure_ok(priv, &s);
	start_ok(priv);
	struct facet_frame f;
	frame_ok(priv, &f);
	assert_int_equal(f.ts_end_ns, -1);
	assert_int_equal(f.ts_start_ns, -1);
	close_checked(priv);
}

static void test_throughput(void **state)
{
	(void)state;
	F.always_ready = true;
	void *priv = open_ok();
	struct facet_camera_settings s = settings(640, 480, FACET_PIXFMT_MONO16, 16);
	configure_ok(priv, &s);
	start_ok(priv);
	const int n = 300;
	struct facet_frame f;
	int64_t t0 = mono_now();
	for (int i = 0; i < n; i++) {
		frame_ok(priv, &f);
		assert_int_equal(f.status, FACET_FRAME_OK);
	}
	int64_t total = mono_now() - t0;
	check_mono(&f, (uint32_t)(n - 1), 16);
	/* the fake draws each frame pixel by pixel: that is not the driver */
	double driver_s = (double)(total - F.fill_ns) / 1e9;
	print_message("v4l2 fake 640x480 Y16: driver path %.0f frames/s (%.3f ms/frame); "
		      "with the fake's drawing %.0f frames/s\n", n / driver_s, 1e3 * driver_s / n,
		      n / ((double)total / 1e9));
	close_checked(priv);
}

/* ---- closed loop: sequencer + this driver + the timed fake + sim LEDs ---- */

struct loop {
	/* sensor */
	double period_us, readout_us;
	int latency;              /* -1: random, 1..3 per change */
	bool monotonic;
	/* what the configuration declares (readout_us 0 / latency -1: unset) */
	double cfg_readout_us;
	int cfg_latency;
	bool reject_stale;
	int n_lights;
	/* results */
	int kept, mislabelled;
	struct facet_acq_counters c;
	struct facet_camera_caps caps;
};

/* Checks a kept frame against what the fake painted into it. */
static int loop_sink(void *user, const char *light_id, double exposure_us, double gain_db,
		     int64_t timestamp_ns, const struct facet_frame *f, struct facet_err *err)
{
	struct loop *L = user;
	int led = light_id ? atoi(light_id + 1) - 1 : -1;
	uint16_t want = (uint16_t)((led + 2) * 1000 + lround(exposure_us / 100));

	(void)gain_db, (void)timestamp_ns, (void)err;
	L->kept++;
	for (int i = 0; i < f->width * f->height; i++) {
		if (f->pixels[i] != want) {
			L->mislabelled++;
			break;
		}
	}
	return 0;
}

static void run_loop(struct loop *L)
{
	struct facet_config lc;
	struct facet_camera *cam = NULL;
	struct facet_lights *lights = NULL;
	struct facet_seq_opts so;
	struct facet_seq_sink sink = { .frame = loop_sink, .user = L };
	struct facet_err err = { "" };

	F.timed = true;
	F.monotonic = L->monotonic;
	F.period_ns = (int64_t)(L->period_us * 1000);
	F.readout_ns = (int64_t)(L->readout_us * 1000);
	F.latency = L->latency;
	F.latency_random = L->latency < 0;
	F.rand_state = 12345;
	F.min_buffers = FAKE_MAX_BUFS;
	F.n_exp = 0;
	facet_config_defaults(&lc);
	snprintf(lc.camera.driver, sizeof(lc.camera.driver), "v4l2");
	snprintf(lc.camera.device, sizeof(lc.camera.device), FAKE_PATH);
	lc.camera.width = 32, lc.camera.height = 8;
	lc.camera.pixel_format = FACET_PIXFMT_MONO16, lc.camera.bit_depth = 16;
	lc.camera.exposures_us[0] = 1000, lc.camera.exposures_us[1] = 200;
	lc.camera.exposures_us[2] = 500;
	lc.camera.n_exposures = 3;
	lc.camera.frames_per_exposure = 1;
	lc.camera.timeout_ms = 200;
	lc.camera.readout_us = L->cfg_readout_us;
	lc.camera.control_latency_frames = L->cfg_latency;
	lc.acquisition.light_driver = FACET_LIGHTS_SIM;
	lc.acquisition.settle_ms = 2;
	lc.acquisition.dark_frames = true;
	lc.acquisition.max_retries = 3;
	lc.n_lights = L->n_lights;
	lc.lights = calloc((size_t)L->n_lights, sizeof(*lc.lights));
	assert_non_null(lc.lights);
	for (int i = 0; i < L->n_lights && i < 999; i++)
		snprintf(lc.lights[i].id, sizeof(lc.lights[i].id), "L%d", i + 1);
	facet_seq_opts_default(&so);
	so.reject_stale = L->reject_stale;
	struct facet_camera_settings st = { .width = 32, .height = 8, .format = FACET_PIXFMT_MONO16,
					    .bit_depth = 16, .exposure_us = 1000 };
	if (facet_lights_open(&lc, &lights, &err) < 0 || facet_camera_open(&lc, &cam, &err) < 0 ||
	    facet_camera_configure(cam, &st, &err) < 0)
		fail_msg("open: %s", err.msg);
	memset(&L->c, 0, sizeof(L->c));
	if (facet_sequence_run(cam, lights, &lc, &so, &sink, NULL, &L->c, NULL, &err) < 0)
		fail_msg("sequence: %s", err.msg);
	assert_int_equal(facet_camera_start(cam, &err), 0);
	assert_int_equal(facet_camera_query(cam, &L->caps), 0);
	facet_camera_close(cam);
	facet_lights_close(lights);
	free(lc.lights);
	print_message("closed loop (fake kernel, period %.0f us, readout %.0f us, latency %d, %s): "
		      "%d frames kept, %d mislabelled, %llu rejected as stale\n", L->period_us,
		      L->readout_us, L->latency, L->monotonic ? "EOF stamps" : "no timestamps", L->kept,
		      L->mislabelled, (unsigned long long)L->c.stale_rejected);
	assert_int_equal(L->kept, 3 * (L->n_lights + 1));
}

/* Rolling shutter, end-of-frame stamps: with the readout ignored (what the
 * old rule did: start = end - exposure) a frame whose top rows were exposed
 * before the switch passes for the new LED; the rule with the readout
 * (bounded by the frame interval, nothing declared) keeps none such. */
static void test_loop_rolling_readout(void **state)
{
	(void)state;
	struct loop old = { .period_us = 4000, .readout_us = 3600, .latency = 0, .monotonic = true,
			    .cfg_readout_us = 0.001, .cfg_latency = 0, .reject_stale = true, .n_lights = 40 };
	run_loop(&old);
	assert_true(old.mislabelled > 0);

	fake_reset();
	struct loop now = old;
	now.cfg_readout_us = 0, now.cfg_latency = -1, now.kept = now.mislabelled = 0;
	run_loop(&now);
	assert_int_equal(now.mislabelled, 0);
	assert_int_equal(now.caps.timestamps, FACET_TS_END_OF_FRAME);
}

/* A sensor that latches a new exposure 1 to 3 frames late: timing alone
 * cannot see it, so frames at the old exposure were kept (V4L2 reports the
 * value last set). Discarding the latency frames (declared 3, or the
 * default 3 when nothing is declared) keeps none. */
static void test_loop_control_latency(void **state)
{
	(void)state;
	struct loop old = { .period_us = 3000, .readout_us = 500, .latency = -1, .monotonic = true,
			    .cfg_readout_us = 500, .cfg_latency = 0, .reject_stale = true, .n_lights = 24 };
	run_loop(&old);
	assert_true(old.mislabelled >= old.n_lights / 2);

	int cfg_latency[2] = { 3, -1 };
	for (int i = 0; i < 2; i++) {
		fake_reset();
		struct loop now = old;
		now.cfg_latency = cfg_latency[i], now.kept = now.mislabelled = 0;
		run_loop(&now);
		assert_int_equal(now.mislabelled, 0);
	}
}

/* No usable timestamps: freshness by counting the frames in flight, which
 * the driver now reports as the buffers granted + 2 (6 + 2 here, where the
 * sequencer used to assume 4), plus the latency after an exposure change. */
static void test_loop_frame_counting(void **state)
{
	(void)state;
	struct loop now = { .period_us = 3000, .readout_us = 2500, .latency = -1, .monotonic = false,
			    .cfg_readout_us = 0, .cfg_latency = -1, .reject_stale = true, .n_lights = 16 };
	run_loop(&now);
	assert_int_equal(now.caps.timestamps, FACET_TS_NONE);
	assert_int_equal(now.caps.pipeline_depth, FAKE_MAX_BUFS + 2);
	assert_int_equal(now.mislabelled, 0);

	fake_reset();
	struct loop off = now;
	off.reject_stale = false, off.kept = off.mislabelled = 0;
	run_loop(&off);
	assert_true(off.mislabelled > off.n_lights);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test_setup_teardown(test_negotiation_adjusts_size, setup, teardown),
		cmocka_unit_test_setup_teardown(test_format_not_offered, setup, teardown),
		cmocka_unit_test_setup_teardown(test_yuyv_luma, setup, teardown),
		cmocka_unit_test_setup_teardown(test_stream_cycles_buffers, setup, teardown),
		cmocka_unit_test_setup_teardown(test_sequence_gap_is_visible, setup, teardown),
		cmocka_unit_test_setup_teardown(test_error_and_short_buffers_incomplete, setup, teardown),
		cmocka_unit_test_setup_teardown(test_enodev_mid_stream, setup, teardown),
		cmocka_unit_test_setup_teardown(test_enodev_while_waiting, setup, teardown),
		cmocka_unit_test_setup_teardown(test_timeout, setup, teardown),
		cmocka_unit_test_setup_teardown(test_no_exposure_control, setup, teardown),
		cmocka_unit_test_setup_teardown(test_no_gain_control, setup, teardown),
		cmocka_unit_test_setup_teardown(test_exposure_and_gain_controls, setup, teardown),
		cmocka_unit_test_setup_teardown(test_not_capture_device, setup, teardown),
		cmocka_unit_test_setup_teardown(test_bayer_to_luminance, setup, teardown),
		cmocka_unit_test(test_bayer_centred),
		cmocka_unit_test_setup_teardown(test_untrustworthy_timestamps, setup, teardown),
		cmocka_unit_test_setup_teardown(test_throughput, setup, teardown),
		cmocka_unit_test_setup_teardown(test_loop_rolling_readout, setup, teardown),
		cmocka_unit_test_setup_teardown(test_loop_control_latency, setup, teardown),
		cmocka_unit_test_setup_teardown(test_loop_frame_counting, setup, teardown),
	};
	return cmocka_run_group_tests_name("v4l2", tests, NULL, NULL);
}
