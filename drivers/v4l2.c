/* V4L2 camera driver: single-planar video capture with mmap streaming.
 *
 * Every system call goes through the seam in drivers/v4l2_sys.h, so tests
 * run this file unchanged against a fake kernel.
 *
 * Pixel formats (SPEC §4 pixel_format / bit_depth):
 *   mono8         GREY
 *   mono16        Y10, Y12 (16-bit little-endian, LSB-aligned), Y16
 *   bayer_rggb8   SRGGB8
 *   bayer_rggb16  SRGGB10, SRGGB12 (16-bit LE, LSB-aligned), SRGGB16
 *   mono8 also from YUYV when the device has no GREY (most USB webcams):
 *   its Y samples, 8-bit luma as the camera encodes it. Webcams apply a
 *   tone curve, so such frames serve to check a bench, not to measure.
 * Bayer is converted to luminance by facet_bayer_to_luminance() (output
 * size = input size, centred on each pixel, (R + 2G + B) / 4 of the
 * neighbourhood, within [0, 2^bit_depth - 1]).
 *
 * Controls: exposure through V4L2_CID_EXPOSURE_ABSOLUTE (100 us units) with
 * V4L2_CID_EXPOSURE_AUTO switched to manual, else V4L2_CID_EXPOSURE (taken
 * as microseconds; its unit is driver-defined). Gain through V4L2_CID_GAIN,
 * else V4L2_CID_ANALOGUE_GAIN, with V4L2_CID_AUTOGAIN off. V4L2 gain units
 * are device-specific: facet takes the control as a linear gain whose
 * default value is unity (0 dB). A device without a control reports it in
 * caps; asking it for a different value fails with -ENOTSUP, never silently.
 *
 * Sequence numbers: the kernel's 32-bit buffer sequence, extended to 64 bits
 * across wrap-around and continued across stop/start (the kernel restarts
 * at 0), so a gap in facet_frame.sequence is exactly a dropped frame.
 *
 * Timing declared to the sequencer (caps): timestamps are used only when
 * the driver says CLOCK_MONOTONIC; their meaning is the driver's
 * V4L2_BUF_FLAG_TSTAMP_SRC (end of frame, the vb2 default, or start of
 * exposure). V4L2 says nothing of the readout time or of how many frames
 * a sensor takes to latch a new exposure: both are declared unknown (the
 * [camera] keys readout_us and control_latency_frames give them), and a
 * frame's exposure_us is only the value last set, never inferred from
 * timing. Frames in flight: the buffers granted plus two in the sensor
 * (one exposing, one being read out). */
#include "common/clock.h"
#include "drivers/camera.h"
#include "drivers/v4l2_sys.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

#include <linux/videodev2.h>

#define V4L2_WANT_BUFFERS 4
#define V4L2_MAX_BUFFERS 16

struct pixfmt {
	uint32_t fourcc;
	enum facet_pixel_format format;
	int bit_depth;
	int bytes_per_pixel;
	bool bayer;
	bool yuyv;                /* luma = every other byte */
	const char *name;
};

static const struct pixfmt pixfmts[] = {
	/* table order is preference order at equal depth: GREY before YUYV */
	{ V4L2_PIX_FMT_GREY, FACET_PIXFMT_MONO8, 8, 1, false, false, "GREY" },
	{ V4L2_PIX_FMT_Y10, FACET_PIXFMT_MONO16, 10, 2, false, false, "Y10" },
	{ V4L2_PIX_FMT_Y12, FACET_PIXFMT_MONO16, 12, 2, false, false, "Y12" },
	{ V4L2_PIX_FMT_Y16, FACET_PIXFMT_MONO16, 16, 2, false, false, "Y16" },
	{ V4L2_PIX_FMT_SRGGB8, FACET_PIXFMT_BAYER_RGGB8, 8, 1, true, false, "SRGGB8" },
	{ V4L2_PIX_FMT_SRGGB10, FACET_PIXFMT_BAYER_RGGB16, 10, 2, true, false, "SRGGB10" },
	{ V4L2_PIX_FMT_SRGGB12, FACET_PIXFMT_BAYER_RGGB16, 12, 2, true, false, "SRGGB12" },
	{ V4L2_PIX_FMT_SRGGB16, FACET_PIXFMT_BAYER_RGGB16, 16, 2, true, false, "SRGGB16" },
	{ V4L2_PIX_FMT_YUYV, FACET_PIXFMT_MONO8, 8, 2, false, true, "YUYV" },
};
#define N_PIXFMTS (sizeof(pixfmts) / sizeof(pixfmts[0]))

struct ctrl {
	uint32_t id;              /* 0: the device has none */
	long min, max, step, def;
	double unit;              /* exposure: us per control unit; gain: unity value */
};

struct mapping {
	void *start;
	size_t length;
};

struct v4l2_cam {
	const struct facet_v4l2_sys *sys;
	char path[FACET_PATH_MAX];
	int fd;
	struct v4l2_capability cap;
	uint32_t device_formats;  /* bit (1 << enum facet_pixel_format) */
	uint32_t fourccs_present; /* bit i: pixfmts[i] offered */

	struct ctrl exposure, exposure_auto, gain, autogain;

	/* negotiated */
	const struct pixfmt *pf;
	int width, height;
	uint32_t bytesperline;
	size_t needed_bytes;      /* smallest bytesused of a whole frame */

	/* exposure/gain last applied (frames in flight may predate them) */
	double exposure_us, gain_db;

	/* streaming */
	bool streaming;
	struct mapping maps[V4L2_MAX_BUFFERS];
	unsigned n_maps;
	uint16_t *pixels, *raw;
	bool have_last;
	uint32_t last_seq;        /* kernel sequence of the last buffer */
	uint64_t seq_base;        /* added to the extended kernel sequence */
	uint64_t seq_wraps;
	uint64_t next_sequence;   /* facet sequence the next frame would get if none dropped */
	int ts_known;             /* -1 not probed, else enum facet_ts_meaning */

	char desc[512];
};

/* ioctl through the seam, restarted after a signal. */
static int xioctl(struct v4l2_cam *c, unsigned long req, void *arg)
{
	int r;
	do
		r = c->sys->ioctl(c->fd, req, arg);
	while (r < 0 && errno == EINTR);
	return r < 0 ? -errno : 0;
}

static int gone(struct v4l2_cam *c, struct facet_err *err)
{
	return facet_err_set(err, -ENODEV, "%s: device disappeared", c->path);
}

static int ioctl_fail(struct v4l2_cam *c, const char *what, int r, struct facet_err *err)
{
	if (r == -ENODEV)
		return gone(c, err);
	return facet_err_set(err, r, "%s: %s: %s", c->path, what, strerror(-r));
}

static const struct pixfmt *pixfmt_by_fourcc(uint32_t fourcc)
{
	for (size_t i = 0; i < N_PIXFMTS; i++)
		if (pixfmts[i].fourcc == fourcc)
			return &pixfmts[i];
	return NULL;
}

static void fourcc_text(uint32_t f, char out[5])
{
	for (int i = 0; i < 4; i++) {
		char ch = (char)((f >> (8 * i)) & 0xff);
		out[i] = (ch >= 32 && ch < 127) ? ch : '?';
	}
	out[4] = '\0';
}

/* ---- open: capabilities, formats, controls ------------------------------ */

static int check_capabilities(struct v4l2_cam *c, struct facet_err *err)
{
	int r = xioctl(c, VIDIOC_QUERYCAP, &c->cap);
	if (r == -ENOTTY || r == -EINVAL)
		return facet_err_set(err, -ENODEV, "%s: not a V4L2 device", c->path);
	if (r < 0)
		return ioctl_fail(c, "VIDIOC_QUERYCAP", r, err);
	uint32_t caps = (c->cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? c->cap.device_caps
								     : c->cap.capabilities;
	if (!(caps & V4L2_CAP_VIDEO_CAPTURE)) {
		if (caps & V4L2_CAP_VIDEO_CAPTURE_MPLANE)
			return facet_err_set(err, -ENOTSUP,
					     "%s: multi-planar capture only (not supported); "
					     "use a single-planar capture node", c->path);
		return facet_err_set(err, -ENOTSUP, "%s: not a video capture device (%s)",
				     c->path, (const char *)c->cap.card);
	}
	if (!(caps & V4L2_CAP_STREAMING))
		return facet_err_set(err, -ENOTSUP,
				     "%s: capture device without streaming I/O (mmap) support",
				     c->path);
	return 0;
}

static int enumerate_formats(struct v4l2_cam *c, struct facet_err *err)
{
	for (uint32_t i = 0; i < 256; i++) {
		struct v4l2_fmtdesc d = { .index = i, .type = V4L2_BUF_TYPE_VIDEO_CAPTURE };
		int r = xioctl(c, VIDIOC_ENUM_FMT, &d);
		if (r == -EINVAL)
			return 0;
		if (r < 0)
			return ioctl_fail(c, "VIDIOC_ENUM_FMT", r, err);
		for (size_t k = 0; k < N_PIXFMTS; k++) {
			if (pixfmts[k].fourcc == d.pixelformat) {
				c->fourccs_present |= 1u << k;
				c->device_formats |= 1u << pixfmts[k].format;
			}
		}
	}
	return 0;
}

/* Fills ctl if the device has control id, usable (not disabled or
 * read-only) and of integer/menu/boolean type. */
static int find_control(struct v4l2_cam *c, uint32_t id, struct ctrl *ctl, struct facet_err *err)
{
	struct v4l2_queryctrl q = { .id = id };
	int r = xioctl(c, VIDIOC_QUERYCTRL, &q);
	memset(ctl, 0, sizeof(*ctl));
	if (r == -EINVAL || r == -ENOTTY)
		return 0;
	if (r < 0)
		return ioctl_fail(c, "VIDIOC_QUERYCTRL", r, err);
	if (q.flags & (V4L2_CTRL_FLAG_DISABLED | V4L2_CTRL_FLAG_READ_ONLY))
		return 0;
	if (q.type != V4L2_CTRL_TYPE_INTEGER && q.type != V4L2_CTRL_TYPE_MENU &&
	    q.type != V4L2_CTRL_TYPE_BOOLEAN)
		return 0;
	ctl->id = id;
	ctl->min = q.minimum;
	ctl->max = q.maximum;
	ctl->step = q.step > 0 ? q.step : 1;
	ctl->def = q.default_value;
	return 0;
}

static int find_controls(struct v4l2_cam *c, struct facet_err *err)
{
	int r;
	if ((r = find_control(c, V4L2_CID_EXPOSURE_ABSOLUTE, &c->exposure, err)) < 0)
		return r;
	if (c->exposure.id) {
		c->exposure.unit = 100.0;
	} else {
		if ((r = find_control(c, V4L2_CID_EXPOSURE, &c->exposure, err)) < 0)
			return r;
		c->exposure.unit = 1.0;
	}
	if ((r = find_control(c, V4L2_CID_EXPOSURE_AUTO, &c->exposure_auto, err)) < 0)
		return r;
	if ((r = find_control(c, V4L2_CID_GAIN, &c->gain, err)) < 0)
		return r;
	if (!c->gain.id && (r = find_control(c, V4L2_CID_ANALOGUE_GAIN, &c->gain, err)) < 0)
		return r;
	if (c->gain.id) {
		/* unity: the default, else the smallest positive setting */
		c->gain.unit = c->gain.def > 0 ? (double)c->gain.def
			     : c->gain.min > 0 ? (double)c->gain.min : 1.0;
	}
	return find_control(c, V4L2_CID_AUTOGAIN, &c->autogain, err);
}

static void v4l2_close(void *priv);

static int v4l2_open(const struct facet_config *cfg, void **priv, struct facet_err *err)
{
	const char *path = cfg->camera.device;
	struct v4l2_cam *c;
	int r;

	*priv = NULL;
	if (!path[0])
		return facet_err_set(err, -EINVAL, "camera: device: required for the v4l2 driver "
				     "(e.g. /dev/video0)");
	c = calloc(1, sizeof(*c));
	if (!c)
		return facet_err_set(err, -ENOMEM, "%s: out of memory", path);
	c->sys = facet_v4l2_sys_get();
	snprintf(c->path, sizeof(c->path), "%s", path);
	c->ts_known = -1;
	c->fd = c->sys->open(path, O_RDWR | O_NONBLOCK | O_CLOEXEC);
	if (c->fd < 0) {
		r = -errno;
		facet_err_set(err, r, "%s: cannot open: %s", path, strerror(-r));
		free(c);
		return r;
	}
	if ((r = check_capabilities(c, err)) < 0 || (r = enumerate_formats(c, err)) < 0 ||
	    (r = find_controls(c, err)) < 0) {
		v4l2_close(c);
		return r;
	}
	snprintf(c->desc, sizeof(c->desc), "v4l2 %.200s: %.32s (driver %.16s, %.32s)", c->path,
		 (const char *)c->cap.card, (const char *)c->cap.driver,
		 (const char *)c->cap.bus_info);
	*priv = c;
	return 0;
}

/* ---- query ---------------------------------------------------------------- */

static void widen(struct facet_camera_caps *caps, int minw, int maxw, int minh, int maxh)
{
	if (caps->max_width == 0 || minw < caps->min_width)
		caps->min_width = minw;
	if (caps->max_height == 0 || minh < caps->min_height)
		caps->min_height = minh;
	if (maxw > caps->max_width)
		caps->max_width = maxw;
	if (maxh > caps->max_height)
		caps->max_height = maxh;
}

static void sizes_from_enum(struct v4l2_cam *c, uint32_t fourcc, struct facet_camera_caps *caps)
{
	for (uint32_t i = 0; i < 4096; i++) {
		struct v4l2_frmsizeenum fs = { .index = i, .pixel_format = fourcc };
		if (xioctl(c, VIDIOC_ENUM_FRAMESIZES, &fs) < 0)
			return;
		if (fs.type == V4L2_FRMSIZE_TYPE_DISCRETE) {
			widen(caps, (int)fs.discrete.width, (int)fs.discrete.width,
			      (int)fs.discrete.height, (int)fs.discrete.height);
		} else {
			widen(caps, (int)fs.stepwise.min_width, (int)fs.stepwise.max_width,
			      (int)fs.stepwise.min_height, (int)fs.stepwise.max_height);
			return;
		}
	}
}

/* Drivers without ENUM_FRAMESIZES clamp TRY_FMT to their limits. */
static void sizes_from_try(struct v4l2_cam *c, uint32_t fourcc, struct facet_camera_caps *caps)
{
	static const uint32_t probe[2][2] = { { 1, 1 }, { 65535, 65535 } };
	for (int i = 0; i < 2; i++) {
		struct v4l2_format f = { .type = V4L2_BUF_TYPE_VIDEO_CAPTURE };
		f.fmt.pix.width = probe[i][0];
		f.fmt.pix.height = probe[i][1];
		f.fmt.pix.pixelformat = fourcc;
		f.fmt.pix.field = V4L2_FIELD_NONE;
		if (xioctl(c, VIDIOC_TRY_FMT, &f) < 0)
			return;
		widen(caps, (int)f.fmt.pix.width, (int)f.fmt.pix.width, (int)f.fmt.pix.height,
		      (int)f.fmt.pix.height);
	}
}

/* What a buffer's flags say its timestamp means. */
static int ts_meaning(uint32_t flags)
{
	if ((flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) != V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC)
		return FACET_TS_NONE;
	return (flags & V4L2_BUF_FLAG_TSTAMP_SRC_MASK) == V4L2_BUF_FLAG_TSTAMP_SRC_SOE
	       ? FACET_TS_START : FACET_TS_END_OF_FRAME;
}

/* The clock and source of the driver's timestamps: a property of the
 * driver, read from a buffer it describes (QUERYBUF), probed with a
 * one-buffer queue when not streaming. */
static int probe_timestamps(struct v4l2_cam *c)
{
	struct v4l2_requestbuffers rb = { .count = 1, .type = V4L2_BUF_TYPE_VIDEO_CAPTURE,
					  .memory = V4L2_MEMORY_MMAP };
	struct v4l2_buffer b = { .index = 0, .type = V4L2_BUF_TYPE_VIDEO_CAPTURE,
				 .memory = V4L2_MEMORY_MMAP };
	int ok = FACET_TS_NONE;

	if (xioctl(c, VIDIOC_REQBUFS, &rb) < 0 || rb.count < 1)
		return FACET_TS_NONE;
	if (xioctl(c, VIDIOC_QUERYBUF, &b) == 0)
		ok = ts_meaning(b.flags);
	rb.count = 0;
	xioctl(c, VIDIOC_REQBUFS, &rb);
	return ok;
}

static double gain_to_db(const struct ctrl *g, long v)
{
	return 20.0 * log10((v > 0 ? (double)v : 1.0) / g->unit);
}

static int v4l2_query(void *priv, struct facet_camera_caps *caps)
{
	struct v4l2_cam *c = priv;
	memset(caps, 0, sizeof(*caps));
	caps->formats = c->device_formats;
	for (size_t k = 0; k < N_PIXFMTS; k++)
		if (c->fourccs_present & (1u << k))
			sizes_from_enum(c, pixfmts[k].fourcc, caps);
	for (size_t k = 0; k < N_PIXFMTS && caps->max_width == 0; k++)
		if (c->fourccs_present & (1u << k))
			sizes_from_try(c, pixfmts[k].fourcc, caps);
	caps->has_exposure = c->exposure.id != 0;
	if (caps->has_exposure) {
		caps->min_exposure_us = (double)c->exposure.min * c->exposure.unit;
		caps->max_exposure_us = (double)c->exposure.max * c->exposure.unit;
	}
	caps->has_gain = c->gain.id != 0;
	if (caps->has_gain) {
		caps->min_gain_db = gain_to_db(&c->gain, c->gain.min);
		caps->max_gain_db = gain_to_db(&c->gain, c->gain.max);
	}
	caps->has_trigger = false;
	if (c->ts_known < 0 && !c->streaming)
		c->ts_known = probe_timestamps(c);
	caps->timestamps = (enum facet_ts_meaning)c->ts_known;
	caps->readout_us = 0;                 /* unknown */
	caps->control_latency_frames = -1;    /* unknown */
	caps->exposure_metadata = false;
	caps->pipeline_depth = (int)(c->streaming ? c->n_maps : V4L2_MAX_BUFFERS) + 2;
	return 0;
}

/* ---- configure: format, then controls ------------------------------------ */

/* The device format that serves facet format fmt at bit_depth: the exact
 * depth, else the smallest deeper one, else the deepest shallower one. */
static const struct pixfmt *choose_pixfmt(const struct v4l2_cam *c, enum facet_pixel_format fmt,
					  int bit_depth)
{
	const struct pixfmt *best = NULL;
	for (size_t k = 0; k < N_PIXFMTS; k++) {
		const struct pixfmt *p = &pixfmts[k];
		if (!(c->fourccs_present & (1u << k)) || p->format != fmt)
			continue;
		if (p->bit_depth == bit_depth)
			return p;
		if (!best)
			best = p;
		else if (best->bit_depth < bit_depth ? p->bit_depth > best->bit_depth
						     : (p->bit_depth >= bit_depth &&
							p->bit_depth < best->bit_depth))
			best = p;
	}
	return best;
}

static void offered_text(const struct v4l2_cam *c, char *out, size_t n)
{
	size_t len = 0;
	out[0] = '\0';
	for (size_t k = 0; k < N_PIXFMTS; k++)
		if (c->fourccs_present & (1u << k))
			len += (size_t)snprintf(out + len, len < n ? n - len : 0, "%s%s",
						len ? " " : "", pixfmts[k].name);
	if (!out[0])
		snprintf(out, n, "none of GREY Y10 Y12 Y16 SRGGB8/10/12/16 YUYV");
}

static int set_format(struct v4l2_cam *c, struct facet_camera_settings *s, struct facet_err *err)
{
	const struct pixfmt *want = choose_pixfmt(c, s->format, s->bit_depth);
	struct v4l2_format f = { .type = V4L2_BUF_TYPE_VIDEO_CAPTURE };
	char offered[128], got[5];
	int r;

	if (!want) {
		offered_text(c, offered, sizeof(offered));
		return facet_err_set(err, -ENOTSUP, "%s: pixel_format %s: not offered by the "
				     "device (it offers %s)", c->path,
				     facet_pixel_format_name(s->format), offered);
	}
	if (s->width <= 0 || s->height <= 0)
		return facet_err_set(err, -EINVAL, "%s: width/height: must be > 0 (got %dx%d)",
				     c->path, s->width, s->height);
	f.fmt.pix.width = (uint32_t)s->width;
	f.fmt.pix.height = (uint32_t)s->height;
	f.fmt.pix.pixelformat = want->fourcc;
	f.fmt.pix.field = V4L2_FIELD_NONE;
	if ((r = xioctl(c, VIDIOC_S_FMT, &f)) < 0)
		return ioctl_fail(c, "VIDIOC_S_FMT", r, err);
	const struct pixfmt *p = pixfmt_by_fourcc(f.fmt.pix.pixelformat);
	if (!p || p->format != s->format) {
		fourcc_text(f.fmt.pix.pixelformat, got);
		return facet_err_set(err, -ENOTSUP, "%s: asked for %s, device set %s", c->path,
				     want->name, got);
	}
	if (f.fmt.pix.field != V4L2_FIELD_NONE && f.fmt.pix.field != V4L2_FIELD_ANY)
		return facet_err_set(err, -ENOTSUP, "%s: interlaced video (field %u) is not "
				     "supported", c->path, f.fmt.pix.field);
	if (f.fmt.pix.width == 0 || f.fmt.pix.height == 0 || f.fmt.pix.width > 65535 ||
	    f.fmt.pix.height > 65535 ||
	    (p->bayer && (f.fmt.pix.width < 2 || f.fmt.pix.height < 2)))
		return facet_err_set(err, -EINVAL, "%s: device set an unusable size %ux%u",
				     c->path, f.fmt.pix.width, f.fmt.pix.height);
	uint32_t row = f.fmt.pix.width * (uint32_t)p->bytes_per_pixel;
	uint32_t bpl = f.fmt.pix.bytesperline ? f.fmt.pix.bytesperline : row;
	if (bpl < row)
		return facet_err_set(err, -EINVAL, "%s: device set bytesperline %u < %u for %ux%u %s",
				     c->path, bpl, row, f.fmt.pix.width, f.fmt.pix.height,
				     p->name);
	c->pf = p;
	c->width = (int)f.fmt.pix.width;
	c->height = (int)f.fmt.pix.height;
	c->bytesperline = bpl;
	c->needed_bytes = (size_t)bpl * (size_t)(c->height - 1) + row;
	s->width = c->width;
	s->height = c->height;
	s->bit_depth = p->bit_depth;
	return 0;
}

static int set_ctrl(struct v4l2_cam *c, uint32_t id, long value, const char *what,
		    struct facet_err *err)
{
	struct v4l2_control v = { .id = id, .value = (int32_t)value };
	int r = xioctl(c, VIDIOC_S_CTRL, &v);
	if (r < 0) {
		char buf[64];
		snprintf(buf, sizeof(buf), "VIDIOC_S_CTRL %s=%ld", what, value);
		return ioctl_fail(c, buf, r, err);
	}
	return 0;
}

static int get_ctrl(struct v4l2_cam *c, uint32_t id, long *value)
{
	struct v4l2_control v = { .id = id };
	int r = xioctl(c, VIDIOC_G_CTRL, &v);
	if (r == 0)
		*value = v.value;
	return r;
}

/* Nearest legal control value (range and step). */
static long snap(const struct ctrl *ctl, double x)
{
	if (!(x >= (double)ctl->min))
		return ctl->min;
	if (x >= (double)ctl->max)
		return ctl->max;
	long steps = lround((x - (double)ctl->min) / (double)ctl->step);
	long v = ctl->min + steps * ctl->step;
	return v > ctl->max ? v - ctl->step : v;
}

/* Auto modes off, so the values we set are the values used. */
static int manual_mode(struct v4l2_cam *c, struct facet_err *err)
{
	int r;
	if (c->exposure.id && c->exposure_auto.id &&
	    (r = set_ctrl(c, V4L2_CID_EXPOSURE_AUTO, V4L2_EXPOSURE_MANUAL, "exposure_auto", err)) < 0)
		return r;
	if (c->gain.id && c->autogain.id &&
	    (r = set_ctrl(c, V4L2_CID_AUTOGAIN, 0, "autogain", err)) < 0)
		return r;
	return 0;
}

static bool same(double a, double b)
{
	return fabs(a - b) <= 1e-9 * (fabs(a) + fabs(b)) + 1e-12;
}

/* Sets exposure and gain where the device has the controls and reads back
 * what it applied. Missing control + a change asked -> -ENOTSUP. */
static int apply_exposure(struct v4l2_cam *c, double exposure_us, double gain_db,
			  double *applied_us, double *applied_db, struct facet_err *err)
{
	int r;
	long v;
	*applied_us = exposure_us;
	*applied_db = gain_db;
	if (c->exposure.id) {
		v = snap(&c->exposure, exposure_us / c->exposure.unit);
		if ((r = set_ctrl(c, c->exposure.id, v, "exposure", err)) < 0)
			return r;
		if (get_ctrl(c, c->exposure.id, &v) == 0)
			*applied_us = (double)v * c->exposure.unit;
	} else if (!same(exposure_us, c->exposure_us)) {
		return facet_err_set(err, -ENOTSUP, "%s: exposure %g us: the device has no "
				     "exposure control (V4L2_CID_EXPOSURE_ABSOLUTE or "
				     "V4L2_CID_EXPOSURE)", c->path, exposure_us);
	}
	if (c->gain.id) {
		v = snap(&c->gain, c->gain.unit * pow(10.0, gain_db / 20.0));
		if ((r = set_ctrl(c, c->gain.id, v, "gain", err)) < 0)
			return r;
		if (get_ctrl(c, c->gain.id, &v) == 0)
			*applied_db = gain_to_db(&c->gain, v);
	} else if (!same(gain_db, c->gain_db)) {
		return facet_err_set(err, -ENOTSUP, "%s: gain %g dB: the device has no gain "
				     "control (V4L2_CID_GAIN or V4L2_CID_ANALOGUE_GAIN)",
				     c->path, gain_db);
	}
	return 0;
}

static int v4l2_configure(void *priv, struct facet_camera_settings *s, struct facet_err *err)
{
	struct v4l2_cam *c = priv;
	int r;
	if (c->streaming)
		return facet_err_set(err, -EBUSY, "%s: configure while streaming", c->path);
	if ((r = set_format(c, s, err)) < 0 || (r = manual_mode(c, err)) < 0)
		return r;
	/* The first exposure defines the nominal one of a device without the
	 * control (caps say it is not applied); later changes are refused. */
	if (!c->exposure.id)
		c->exposure_us = s->exposure_us;
	if (!c->gain.id)
		c->gain_db = s->gain_db;
	if ((r = apply_exposure(c, s->exposure_us, s->gain_db, &s->exposure_us, &s->gain_db,
				err)) < 0)
		return r;
	c->exposure_us = s->exposure_us;
	c->gain_db = s->gain_db;
	snprintf(c->desc, sizeof(c->desc), "v4l2 %.200s: %.32s (driver %.16s, %.32s), %s %dx%d", c->path,
		 (const char *)c->cap.card, (const char *)c->cap.driver,
		 (const char *)c->cap.bus_info, c->pf->name, c->width, c->height);
	return 0;
}

static int v4l2_set_exposure(void *priv, double exposure_us, double gain_db, struct facet_err *err)
{
	struct v4l2_cam *c = priv;
	double us, db;
	int r = apply_exposure(c, exposure_us, gain_db, &us, &db, err);
	if (r < 0)
		return r;
	c->exposure_us = us;
	c->gain_db = db;
	return 0;
}

/* ---- streaming ------------------------------------------------------------ */

static void release_buffers(struct v4l2_cam *c)
{
	struct v4l2_requestbuffers rb = { .count = 0, .type = V4L2_BUF_TYPE_VIDEO_CAPTURE,
					  .memory = V4L2_MEMORY_MMAP };
	for (unsigned i = 0; i < c->n_maps; i++)
		if (c->maps[i].start != MAP_FAILED && c->maps[i].start)
			c->sys->munmap(c->maps[i].start, c->maps[i].length);
	c->n_maps = 0;
	xioctl(c, VIDIOC_REQBUFS, &rb);   /* best effort: fails once the device is gone */
}

static int map_buffers(struct v4l2_cam *c, unsigned count, struct facet_err *err)
{
	for (unsigned i = 0; i < count; i++) {
		struct v4l2_buffer b = { .index = i, .type = V4L2_BUF_TYPE_VIDEO_CAPTURE,
					 .memory = V4L2_MEMORY_MMAP };
		int r = xioctl(c, VIDIOC_QUERYBUF, &b);
		if (r < 0)
			return ioctl_fail(c, "VIDIOC_QUERYBUF", r, err);
		void *p = c->sys->mmap(NULL, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, c->fd,
				       (off_t)b.m.offset);
		if (p == MAP_FAILED) {
			r = -errno;
			return r == -ENODEV ? gone(c, err)
					    : facet_err_set(err, r, "%s: mmap of buffer %u: %s",
							    c->path, i, strerror(-r));
		}
		c->maps[i].start = p;
		c->maps[i].length = b.length;
		c->n_maps = i + 1;
		c->ts_known = ts_meaning(b.flags);
	}
	return 0;
}

static int queue_buffer(struct v4l2_cam *c, unsigned index, struct facet_err *err)
{
	struct v4l2_buffer b = { .index = index, .type = V4L2_BUF_TYPE_VIDEO_CAPTURE,
				 .memory = V4L2_MEMORY_MMAP };
	int r = xioctl(c, VIDIOC_QBUF, &b);
	return r < 0 ? ioctl_fail(c, "VIDIOC_QBUF", r, err) : 0;
}

static int v4l2_start(void *priv, struct facet_err *err)
{
	struct v4l2_cam *c = priv;
	struct v4l2_requestbuffers rb = { .count = V4L2_WANT_BUFFERS,
					  .type = V4L2_BUF_TYPE_VIDEO_CAPTURE,
					  .memory = V4L2_MEMORY_MMAP };
	int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	size_t npix;
	int r;

	if (!c->pf)
		return facet_err_set(err, -EINVAL, "%s: start before configure", c->path);
	if (c->streaming)
		return 0;
	if ((r = xioctl(c, VIDIOC_REQBUFS, &rb)) < 0)
		return ioctl_fail(c, "VIDIOC_REQBUFS", r, err);
	if (rb.count < 2) {
		release_buffers(c);
		return facet_err_set(err, -ENOMEM, "%s: driver granted %u buffer(s), need 2",
				     c->path, rb.count);
	}
	if (rb.count > V4L2_MAX_BUFFERS)
		rb.count = V4L2_MAX_BUFFERS;   /* the rest stay dequeued and unused */
	npix = (size_t)c->width * (size_t)c->height;
	free(c->pixels);
	free(c->raw);
	c->pixels = malloc(npix * sizeof(uint16_t));
	c->raw = c->pf->bayer ? malloc(npix * sizeof(uint16_t)) : NULL;
	if (!c->pixels || (c->pf->bayer && !c->raw)) {
		r = facet_err_set(err, -ENOMEM, "%s: out of memory for %dx%d frames", c->path,
				  c->width, c->height);
		goto fail;
	}
	if ((r = map_buffers(c, rb.count, err)) < 0)
		goto fail;
	for (unsigned i = 0; i < c->n_maps; i++) {
		if (c->maps[i].length < c->needed_bytes) {
			r = facet_err_set(err, -EINVAL, "%s: buffer %u holds %zu bytes, a frame "
					  "needs %zu", c->path, i, c->maps[i].length,
					  c->needed_bytes);
			goto fail;
		}
		if ((r = queue_buffer(c, i, err)) < 0)
			goto fail;
	}
	if ((r = xioctl(c, VIDIOC_STREAMON, &type)) < 0) {
		r = ioctl_fail(c, "VIDIOC_STREAMON", r, err);
		goto fail;
	}
	c->streaming = true;
	c->have_last = false;
	c->seq_wraps = 0;
	c->seq_base = c->next_sequence;   /* the kernel restarts at 0 */
	return 0;
fail:
	xioctl(c, VIDIOC_STREAMOFF, &type);
	release_buffers(c);
	return r;
}

static int v4l2_stop(void *priv)
{
	struct v4l2_cam *c = priv;
	int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	int r = 0;
	if (!c->streaming)
		return 0;
	r = xioctl(c, VIDIOC_STREAMOFF, &type);
	if (r == -ENODEV)
		r = 0;   /* nothing left to stop */
	release_buffers(c);
	c->streaming = false;
	return r;
}

/* ---- frames --------------------------------------------------------------- */

static void copy_8(const uint8_t *src, uint32_t stride, int w, int h, uint16_t *dst)
{
	for (int y = 0; y < h; y++, src += stride)
		for (int x = 0; x < w; x++)
			*dst++ = src[x];
}

/* 16-bit little-endian; bits above bit_depth are padding (zero by the
 * V4L2 definition of Y10/Y12/SRGGB10/12) and are cleared. */
static void copy_le16(const uint8_t *src, uint32_t stride, int w, int h, int bit_depth,
		      uint16_t *dst)
{
	uint16_t mask = (uint16_t)((1u << bit_depth) - 1u);
	for (int y = 0; y < h; y++, src += stride, dst += w) {
#if __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
		memcpy(dst, src, (size_t)w * 2);   /* already host order */
		if (bit_depth < 16)
			for (int x = 0; x < w; x++)
				dst[x] &= mask;
#else
		for (int x = 0; x < w; x++)
			dst[x] = (uint16_t)((src[2 * x] | (src[2 * x + 1] << 8)) & mask);
#endif
	}
}

static void copy_yuyv_luma(const uint8_t *src, uint32_t stride, int w, int h, uint16_t *dst)
{
	for (int y = 0; y < h; y++, src += stride)
		for (int x = 0; x < w; x++)
			*dst++ = src[2 * x];
}

static void convert(struct v4l2_cam *c, const uint8_t *src)
{
	uint16_t *out = c->pf->bayer ? c->raw : c->pixels;
	if (c->pf->yuyv)
		copy_yuyv_luma(src, c->bytesperline, c->width, c->height, out);
	else if (c->pf->bytes_per_pixel == 1)
		copy_8(src, c->bytesperline, c->width, c->height, out);
	else
		copy_le16(src, c->bytesperline, c->width, c->height, c->pf->bit_depth, out);
	if (c->pf->bayer)
		facet_bayer_to_luminance(c->raw, c->width, c->height, c->pixels);
}

/* 64-bit facet sequence from the kernel's 32-bit one. */
static uint64_t extend_sequence(struct v4l2_cam *c, uint32_t seq)
{
	if (c->have_last && seq < c->last_seq && c->last_seq - seq > 0x80000000u)
		c->seq_wraps += 1ull << 32;
	c->have_last = true;
	c->last_seq = seq;
	return c->seq_base + c->seq_wraps + seq;
}

static void stamp(struct v4l2_cam *c, const struct v4l2_buffer *b, struct facet_frame *f)
{
	int meaning = ts_meaning(b->flags);
	int64_t ts = (int64_t)b->timestamp.tv_sec * 1000000000 +
		     (int64_t)b->timestamp.tv_usec * 1000;

	f->ts_start_ns = meaning == FACET_TS_START ? ts : -1;
	f->ts_end_ns = meaning == FACET_TS_END_OF_FRAME ? ts : -1;
	f->exposure_us = c->exposure_us;
	f->gain_db = c->gain_db;
}

static int deliver(struct v4l2_cam *c, const struct v4l2_buffer *b, struct facet_frame *f,
		   struct facet_err *err)
{
	if (b->index >= c->n_maps)
		return facet_err_set(err, -EIO, "%s: driver returned buffer %u of %u", c->path,
				     b->index, c->n_maps);
	f->sequence = extend_sequence(c, b->sequence);
	c->next_sequence = f->sequence + 1;
	stamp(c, b, f);
	f->width = c->width;
	f->height = c->height;
	if ((b->flags & V4L2_BUF_FLAG_ERROR) || b->bytesused < c->needed_bytes) {
		f->status = FACET_FRAME_INCOMPLETE;
	} else {
		convert(c, c->maps[b->index].start);
		f->status = FACET_FRAME_OK;
		f->pixels = c->pixels;
	}
	return queue_buffer(c, b->index, err);
}

static int v4l2_get_frame(void *priv, int timeout_ms, struct facet_frame *f, struct facet_err *err)
{
	struct v4l2_cam *c = priv;
	int64_t deadline = facet_mono_ns() + (int64_t)(timeout_ms > 0 ? timeout_ms : 0) * 1000000;
	bool poll_error = false;

	memset(f, 0, sizeof(*f));
	f->status = FACET_FRAME_TIMEOUT;
	f->ts_start_ns = f->ts_end_ns = -1;
	f->light = -2;
	if (!c->streaming)
		return facet_err_set(err, -EINVAL, "%s: get_frame while not streaming", c->path);
	for (;;) {
		struct v4l2_buffer b = { .type = V4L2_BUF_TYPE_VIDEO_CAPTURE,
					 .memory = V4L2_MEMORY_MMAP };
		int r = xioctl(c, VIDIOC_DQBUF, &b);
		if (r == 0)
			return deliver(c, &b, f, err);
		if (r != -EAGAIN)
			return ioctl_fail(c, "VIDIOC_DQBUF", r, err);
		if (poll_error)
			return facet_err_set(err, -EIO, "%s: poll reports an error but no buffer "
					     "is ready (stream stopped by the driver?)", c->path);
		int64_t left = deadline - facet_mono_ns();
		if (left <= 0)
			return 0;   /* FACET_FRAME_TIMEOUT */
		struct pollfd p = { .fd = c->fd, .events = POLLIN };
		int n = c->sys->poll(&p, 1, (int)((left + 999999) / 1000000));
		if (n < 0 && errno != EINTR)
			return facet_err_set(err, -errno, "%s: poll: %s", c->path, strerror(errno));
		if (n == 0)
			return 0;   /* poll waited until the deadline */
		if (n > 0 && (p.revents & (POLLERR | POLLHUP | POLLNVAL)) && !(p.revents & POLLIN))
			poll_error = true;   /* DQBUF once more says why */
	}
}

static void v4l2_close(void *priv)
{
	struct v4l2_cam *c = priv;
	if (!c)
		return;
	v4l2_stop(c);
	if (c->fd >= 0)
		c->sys->close(c->fd);
	free(c->pixels);
	free(c->raw);
	free(c);
}

static const char *v4l2_describe(void *priv)
{
	return ((struct v4l2_cam *)priv)->desc;
}

const struct facet_camera_ops facet_camera_v4l2_ops = {
	.name = "v4l2",
	.open = v4l2_open,
	.query = v4l2_query,
	.configure = v4l2_configure,
	.set_exposure = v4l2_set_exposure,
	.start = v4l2_start,
	.get_frame = v4l2_get_frame,
	.trigger = NULL,
	.stop = v4l2_stop,
	.close = v4l2_close,
	.stats = NULL,
	.describe = v4l2_describe,
};
