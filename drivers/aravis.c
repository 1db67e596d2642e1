/* "aravis" camera: GenICam cameras (GigE Vision, USB3 Vision) through
 * Aravis 0.8. Built only where aravis-0.8 is found (Makefile).
 *
 * device = camera id or IP address, optionally with options:
 *   "192.168.2.10?trigger=off&buffers=8&packet_size=8000"
 *   trigger=auto|on|off  software trigger per frame (auto: where the camera
 *                        has it); off = free-running
 *   buffers=N            stream buffers (default 4)
 *   camera_frames=N      frames the camera may hold in its own memory before
 *                        sending (free-running freshness; default 2)
 *   packet_size=N        GigE Vision packet size (default: the camera's)
 * An IP address is opened directly; an id other than an address makes
 * Aravis look the camera up by discovery, so give addresses on networks
 * where broadcasts are unwelcome. This driver never lists devices itself.
 *
 * Freshness: with a software trigger the exposure cannot begin before the
 * trigger. Each frame is matched to the trigger it answered by the
 * camera's own frame id, not by arrival order: the first frame of a
 * stream answers the first trigger, and frame id base + k the k-th; its
 * ts_start_ns is that trigger's time (FACET_TS_TRIGGER). A frame that
 * arrives late (after its wait timed out, or in the next step) thus
 * carries its own, earlier trigger time and the sequencer rejects it. A
 * trigger the camera missed makes later frames map to earlier triggers,
 * which only discards more; so that a busy camera does not miss them, a
 * trigger whose frame is late is repeated only after ARV_TRIG_PATIENCE
 * timed-out waits. Free-running, host timestamps only say when
 * the first packet arrived, which bounds the exposure start from above,
 * not below: caps say FACET_TS_ARRIVAL and the sequencer counts
 * pipeline_depth = buffers + camera_frames + 2 frames (queued, held in the
 * camera, in transfer, exposing). A failed buffer (status not SUCCESS) is
 * an incomplete frame: its frame id (often 0) is not taken as a wrap. */
#include <arv.h>
#include <errno.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "common/clock.h"
#include "common/module.h"
#include "common/parse.h"
#include "drivers/camera.h"

/* PFNC codes Aravis 0.8 has no macro for. */
#define PFNC_MONO10P 0x010a0046u
#define PFNC_MONO12P 0x010c0047u

enum trig_mode { TRIG_AUTO, TRIG_ON, TRIG_OFF };

#define ARV_TRIG_RING 256            /* trigger times kept for matching */
#define ARV_TRIG_PATIENCE 3          /* waits for an outstanding trigger's frame */

struct arv_opts {
	char id[256];
	enum trig_mode trigger;
	long buffers;
	long camera_frames;          /* frames the camera itself may hold */
	long packet_size;            /* 0 = leave */
};

struct arv_cam {
	struct arv_opts opt;
	ArvCamera *camera;
	ArvStream *stream;
	/* A stream put aside by stop() after the camera stopped answering:
	 * its goodbyes (AcquisitionStop, stream channel reset) would each wait
	 * out the GVCP timeouts, so they are left to the next start or close
	 * and the failed measurement returns at once. */
	ArvStream *parked;
	bool last_timed_out;
	bool has_exposure, has_gain;
	gulong lost_handler;
	atomic_int control_lost;
	bool dead;                   /* a control transaction failed: skip the
	                              * goodbyes that would each time out too */
	bool triggered;              /* software trigger in use */
	ArvPixelFormat pixfmt;
	int width, height, bit_depth;
	double exposure_us, gain_db;
	uint16_t *out;
	uint64_t seq_base, last_raw_id;  /* 16-bit GV frame ids unwrapped */
	bool have_id;
	/* Triggers of this stream, CLOCK_MONOTONIC, and the frame id of the
	 * frame that answered trigger 0. */
	int64_t trig_ns[ARV_TRIG_RING];
	uint64_t n_triggers, base_id;
	uint64_t answered;           /* triggers 0..answered-1 have had their frame */
	int unanswered_waits;        /* frame waits that timed out since the last frame */
	bool have_base;
	uint64_t st_completed, st_failures, st_underruns, st_missing;  /* of closed streams */
	char text[512];
};

/* Moves a GError into err; true if there was one. A control timeout
 * marks the camera dead (it stopped answering). */
static bool gerr(struct arv_cam *a, GError **ge, struct facet_err *err, const char *what, int *rc)
{
	if (!*ge)
		return false;
	if (((*ge)->domain == ARV_DEVICE_ERROR && (*ge)->code == ARV_DEVICE_ERROR_TIMEOUT) ||
	    strstr((*ge)->message, "timeout")) {
		a->dead = true;
		*rc = facet_err_set(err, -ETIMEDOUT, "aravis: %s: camera does not answer (%s)", what,
				    (*ge)->message);
		g_clear_error(ge);
		return true;
	}
	*rc = facet_err_set(err, -EIO, "aravis: %s: %s", what, (*ge)->message);
	g_clear_error(ge);
	return true;
}

static int parse_opt(struct arv_opts *o, const char *k, const char *v, struct facet_err *err)
{
	if (!strcmp(k, "trigger")) {
		if (!strcmp(v, "auto"))
			o->trigger = TRIG_AUTO;
		else if (!strcmp(v, "on"))
			o->trigger = TRIG_ON;
		else if (!strcmp(v, "off"))
			o->trigger = TRIG_OFF;
		else
			return facet_err_set(err, -EINVAL, "camera device: trigger=%s: must be auto, on or off", v);
		return 0;
	}
	if (!strcmp(k, "buffers")) {
		if (facet_parse_long(v, &o->buffers) < 0 || o->buffers < 2 || o->buffers > 64)
			return facet_err_set(err, -EINVAL, "camera device: buffers=%s: must be between 2 and 64", v);
		return 0;
	}
	if (!strcmp(k, "camera_frames")) {
		if (facet_parse_long(v, &o->camera_frames) < 0 || o->camera_frames < 0 || o->camera_frames > 1024)
			return facet_err_set(err, -EINVAL, "camera device: camera_frames=%s: must be between 0 and 1024", v);
		return 0;
	}
	if (!strcmp(k, "packet_size")) {
		if (facet_parse_long(v, &o->packet_size) < 0 || o->packet_size < 576 || o->packet_size > 65000)
			return facet_err_set(err, -EINVAL, "camera device: packet_size=%s: must be between 576 and 65000", v);
		return 0;
	}
	return facet_err_set(err, -EINVAL, "camera device: unknown aravis option '%s' (trigger, buffers, camera_frames, packet_size)", k);
}

static int parse_device(const char *device, struct arv_opts *o, struct facet_err *err)
{
	char buf[FACET_PATH_MAX], *q, *tok, *save = NULL;
	int r;

	*o = (struct arv_opts){ .trigger = TRIG_AUTO, .buffers = 4, .camera_frames = 2 };
	snprintf(buf, sizeof(buf), "%s", device);
	q = strchr(buf, '?');
	if (q)
		*q++ = '\0';
	if (!buf[0])
		return facet_err_set(err, -EINVAL, "camera device: aravis needs a camera id or IP address");
	if (snprintf(o->id, sizeof(o->id), "%s", buf) >= (int)sizeof(o->id))
		return facet_err_set(err, -ENAMETOOLONG, "camera device: id too long");
	for (tok = q ? strtok_r(q, "&", &save) : NULL; tok; tok = strtok_r(NULL, "&", &save)) {
		char *eq = strchr(tok, '=');
		if (!eq)
			return facet_err_set(err, -EINVAL, "camera device: aravis option '%s' needs =value", tok);
		*eq = '\0';
		if ((r = parse_opt(o, tok, eq + 1, err)) < 0)
			return r;
	}
	return 0;
}

static const char *nz(const char *s)
{
	return s ? s : "?";
}

static void on_control_lost(ArvDevice *device, gpointer user)
{
	struct arv_cam *a = user;
	(void)device;
	atomic_store(&a->control_lost, 1);
}

static void arv_close_cam(void *priv);

static int arv_open_cam(const struct facet_config *cfg, void **priv, struct facet_err *err)
{
	struct arv_cam *a = calloc(1, sizeof(*a));
	GError *ge = NULL;
	int rc = 0;

	if (!a)
		return facet_err_set(err, -ENOMEM, "aravis: out of memory");
	if ((rc = parse_device(cfg->camera.device, &a->opt, err)) < 0)
		goto fail;
	a->camera = arv_camera_new(a->opt.id, &ge);
	if (!a->camera) {
		rc = facet_err_set(err, -ENODEV, "aravis: cannot open camera '%s': %s", a->opt.id,
				   ge ? ge->message : "not found");
		g_clear_error(&ge);
		goto fail;
	}
	a->lost_handler = g_signal_connect(arv_camera_get_device(a->camera), "control-lost",
					   G_CALLBACK(on_control_lost), a);
	snprintf(a->text, sizeof(a->text), "aravis %u.%u.%u %s %s %s (%s)", arv_get_major_version(),
		 arv_get_minor_version(), arv_get_micro_version(), nz(arv_camera_get_vendor_name(a->camera, NULL)),
		 nz(arv_camera_get_model_name(a->camera, NULL)),
		 nz(arv_camera_get_device_serial_number(a->camera, NULL)), a->opt.id);
	*priv = a;
	return 0;
fail:
	arv_close_cam(a);
	return rc;
}

static bool has_format(ArvCamera *cam, ArvPixelFormat f)
{
	guint n = 0;
	gint64 *v = arv_camera_dup_available_pixel_formats(cam, &n, NULL);
	bool found = false;

	for (guint i = 0; v && i < n; i++)
		found |= (ArvPixelFormat)v[i] == f;
	g_free(v);
	return found;
}

static bool software_trigger(const struct arv_cam *a)
{
	if (a->opt.trigger == TRIG_OFF)
		return false;
	return arv_camera_is_software_trigger_supported(a->camera, NULL);
}

static int arv_query(void *priv, struct facet_camera_caps *caps)
{
	struct arv_cam *a = priv;
	ArvCamera *c = a->camera;
	GError *ge = NULL;

	arv_camera_get_width_bounds(c, &caps->min_width, &caps->max_width, &ge);
	g_clear_error(&ge);
	arv_camera_get_height_bounds(c, &caps->min_height, &caps->max_height, &ge);
	g_clear_error(&ge);
	caps->has_exposure = arv_camera_is_exposure_time_available(c, NULL);
	if (caps->has_exposure)
		arv_camera_get_exposure_time_bounds(c, &caps->min_exposure_us, &caps->max_exposure_us, NULL);
	caps->has_gain = arv_camera_is_gain_available(c, NULL);
	if (caps->has_gain)
		arv_camera_get_gain_bounds(c, &caps->min_gain_db, &caps->max_gain_db, NULL);
	caps->has_trigger = software_trigger(a);
	/* Triggered: a frame is matched to its trigger by frame id, and its
	 * exposure cannot begin before the trigger; an exposure written
	 * before a trigger applies to it. Free-running: only the host's
	 * arrival time, which bounds nothing from below. */
	caps->timestamps = caps->has_trigger ? FACET_TS_TRIGGER : FACET_TS_ARRIVAL;
	caps->control_latency_frames = caps->has_trigger ? 0 : -1;
	caps->pipeline_depth = (int)(a->opt.buffers + a->opt.camera_frames) + 2;
	if (has_format(c, ARV_PIXEL_FORMAT_MONO_8))
		caps->formats |= 1u << FACET_PIXFMT_MONO8;
	if (has_format(c, ARV_PIXEL_FORMAT_MONO_16) || has_format(c, ARV_PIXEL_FORMAT_MONO_12) ||
	    has_format(c, ARV_PIXEL_FORMAT_MONO_10) || has_format(c, ARV_PIXEL_FORMAT_MONO_12_PACKED) ||
	    has_format(c, (ArvPixelFormat)PFNC_MONO12P))
		caps->formats |= 1u << FACET_PIXFMT_MONO16;
	return 0;
}

/* The wire format for a facet format and bit depth: the narrowest one that
 * carries bit_depth bits, packed ones last (they cost an unpacking pass). */
static ArvPixelFormat choose_format(ArvCamera *c, enum facet_pixel_format f, int bits)
{
	static const ArvPixelFormat wide[] = {
		ARV_PIXEL_FORMAT_MONO_10, ARV_PIXEL_FORMAT_MONO_12, ARV_PIXEL_FORMAT_MONO_16,
		(ArvPixelFormat)PFNC_MONO12P, ARV_PIXEL_FORMAT_MONO_12_PACKED,
	};
	static const int wide_bits[] = { 10, 12, 16, 12, 12 };

	if (f == FACET_PIXFMT_MONO8)
		return has_format(c, ARV_PIXEL_FORMAT_MONO_8) ? ARV_PIXEL_FORMAT_MONO_8 : 0;
	if (f != FACET_PIXFMT_MONO16)
		return 0;
	for (size_t i = 0; i < sizeof(wide) / sizeof(wide[0]); i++)
		if (wide_bits[i] >= bits && has_format(c, wide[i]))
			return wide[i];
	return 0;
}

static int arv_set_exposure(void *priv, double exposure_us, double gain_db, struct facet_err *err)
{
	struct arv_cam *a = priv;
	GError *ge = NULL;
	int rc = 0;

	if (a->has_exposure) {
		arv_camera_set_exposure_time(a->camera, exposure_us, &ge);
		if (gerr(a, &ge, err, "ExposureTime", &rc))
			return rc;
		a->exposure_us = arv_camera_get_exposure_time(a->camera, NULL);
	}
	if (a->has_gain) {
		arv_camera_set_gain(a->camera, gain_db, &ge);
		if (gerr(a, &ge, err, "Gain", &rc))
			return rc;
		a->gain_db = arv_camera_get_gain(a->camera, NULL);
	}
	return 0;
}

static int configure_trigger(struct arv_cam *a, struct facet_err *err)
{
	GError *ge = NULL;
	int rc = 0;

	a->triggered = software_trigger(a);
	if (a->opt.trigger == TRIG_ON && !a->triggered)
		return facet_err_set(err, -ENOTSUP, "aravis: %s has no software trigger (trigger=on)", a->opt.id);
	if (a->triggered)
		arv_camera_set_trigger(a->camera, "Software", &ge);
	else
		arv_camera_clear_triggers(a->camera, &ge);
	if (gerr(a, &ge, err, a->triggered ? "TriggerMode=On, TriggerSource=Software" : "TriggerMode=Off", &rc))
		return rc;
	arv_camera_set_acquisition_mode(a->camera, ARV_ACQUISITION_MODE_CONTINUOUS, &ge);
	gerr(a, &ge, err, "AcquisitionMode", &rc);
	return rc;
}

static int arv_configure(void *priv, struct facet_camera_settings *s, struct facet_err *err)
{
	struct arv_cam *a = priv;
	GError *ge = NULL;
	int rc = 0, x, y;
	ArvPixelFormat pf = choose_format(a->camera, s->format, s->bit_depth);

	if (!pf)
		return facet_err_set(err, -ENOTSUP, "aravis: %s offers no mono format for %d bits", a->opt.id,
				     s->bit_depth);
	arv_camera_set_pixel_format(a->camera, pf, &ge);
	if (gerr(a, &ge, err, "PixelFormat", &rc))
		return rc;
	arv_camera_set_region(a->camera, 0, 0, s->width, s->height, &ge);
	g_clear_error(&ge);          /* refused sizes show in the read-back */
	arv_camera_get_region(a->camera, &x, &y, &s->width, &s->height, &ge);
	if (gerr(a, &ge, err, "Width/Height", &rc))
		return rc;
	if (a->opt.packet_size && arv_camera_is_gv_device(a->camera)) {
		arv_camera_gv_set_packet_size(a->camera, (gint)a->opt.packet_size, &ge);
		if (gerr(a, &ge, err, "GevSCPSPacketSize", &rc))
			return rc;
	}
	a->has_exposure = arv_camera_is_exposure_time_available(a->camera, NULL);
	a->has_gain = arv_camera_is_gain_available(a->camera, NULL);
	if ((rc = configure_trigger(a, err)) < 0 || (rc = arv_set_exposure(a, s->exposure_us, s->gain_db, err)) < 0)
		return rc;
	s->exposure_us = a->exposure_us > 0 ? a->exposure_us : s->exposure_us;
	s->gain_db = a->gain_db;
	a->pixfmt = pf;
	a->width = s->width;
	a->height = s->height;
	a->bit_depth = s->bit_depth;
	free(a->out);
	a->out = malloc((size_t)s->width * (size_t)s->height * sizeof(uint16_t));
	if (!a->out)
		return facet_err_set(err, -ENOMEM, "aravis: out of memory");
	return 0;
}

static void collect_stats(struct arv_cam *a, uint64_t *completed, uint64_t *failures, uint64_t *underruns,
			  uint64_t *missing)
{
	guint64 c = 0, f = 0, u = 0, resent = 0, miss = 0;

	if (a->stream) {
		arv_stream_get_statistics(a->stream, &c, &f, &u);
		if (ARV_IS_GV_STREAM(a->stream))
			arv_gv_stream_get_statistics(ARV_GV_STREAM(a->stream), &resent, &miss);
	}
	*completed = a->st_completed + c;
	*failures = a->st_failures + f;
	*underruns = a->st_underruns + u;
	*missing = a->st_missing + miss;
}

static void unpark(struct arv_cam *a)
{
	if (!a->parked)
		return;
	if (!a->dead && !atomic_load(&a->control_lost))
		arv_camera_stop_acquisition(a->camera, NULL);
	g_clear_object(&a->parked);
}

static int arv_start(void *priv, struct facet_err *err)
{
	struct arv_cam *a = priv;
	GError *ge = NULL;
	guint payload;
	int rc = 0;

	if (a->dead || atomic_load(&a->control_lost))
		return facet_err_set(err, -ENODEV, "aravis: camera %s stopped answering; reopen it", a->opt.id);
	unpark(a);
	payload = arv_camera_get_payload(a->camera, &ge);
	if (gerr(a, &ge, err, "PayloadSize", &rc))
		return rc;
	a->stream = arv_camera_create_stream(a->camera, NULL, NULL, &ge);
	if (!a->stream) {
		rc = facet_err_set(err, -EIO, "aravis: cannot create stream: %s", ge ? ge->message : "?");
		g_clear_error(&ge);
		return rc;
	}
	for (long i = 0; i < a->opt.buffers; i++)
		arv_stream_push_buffer(a->stream, arv_buffer_new_allocate(payload));
	a->have_id = false;
	a->have_base = false;
	a->n_triggers = a->answered = 0;
	a->unanswered_waits = 0;
	arv_camera_start_acquisition(a->camera, &ge);
	if (gerr(a, &ge, err, "AcquisitionStart", &rc)) {
		g_clear_object(&a->stream);
		return rc;
	}
	return 0;
}

static int arv_stop(void *priv)
{
	struct arv_cam *a = priv;

	if (!a->stream)
		return 0;
	collect_stats(a, &a->st_completed, &a->st_failures, &a->st_underruns, &a->st_missing);
	if (a->dead || a->last_timed_out || atomic_load(&a->control_lost)) {
		g_clear_object(&a->parked);
		a->parked = a->stream;
		a->stream = NULL;
		return 0;
	}
	arv_camera_stop_acquisition(a->camera, NULL);
	g_clear_object(&a->stream);
	return 0;
}

static int arv_trigger(void *priv, struct facet_err *err)
{
	struct arv_cam *a = priv;
	GError *ge = NULL;
	int rc = 0;

	if (!a->triggered)
		return 0;            /* free-running: nothing to do per frame */
	/* A trigger whose frame is late is not repeated at once: a busy
	 * camera would ignore the new one (frame ids would then lag the
	 * triggers). After ARV_TRIG_PATIENCE waits it counts as lost. Frames
	 * of earlier triggers are not flushed either: each carries its own
	 * trigger's time and the sequencer judges it. */
	if (a->answered < a->n_triggers && a->unanswered_waits < ARV_TRIG_PATIENCE)
		return 0;
	a->unanswered_waits = 0;
	a->trig_ns[a->n_triggers % ARV_TRIG_RING] = facet_mono_ns();
	a->n_triggers++;
	arv_camera_software_trigger(a->camera, &ge);
	gerr(a, &ge, err, "TriggerSoftware", &rc);
	return rc;
}

static uint64_t unwrap_id(struct arv_cam *a, uint64_t raw)
{
	/* GigE Vision 1.x block ids are 16 bits and skip 0. */
	if (a->have_id && raw < a->last_raw_id && a->last_raw_id - raw > 32768)
		a->seq_base += 65535;
	a->last_raw_id = raw;
	a->have_id = true;
	return a->seq_base + raw;
}

/* Wire bytes -> LSB-aligned DN; false if the buffer is short. */
static bool convert(struct arv_cam *a, const uint8_t *data, size_t size)
{
	size_t n = (size_t)a->width * (size_t)a->height;

	if (a->pixfmt == ARV_PIXEL_FORMAT_MONO_8) {
		if (size < n)
			return false;
		for (size_t i = 0; i < n; i++)
			a->out[i] = data[i];
		return true;
	}
	if (a->pixfmt == (ArvPixelFormat)PFNC_MONO12P || a->pixfmt == ARV_PIXEL_FORMAT_MONO_12_PACKED) {
		if (size < (n * 3 + 1) / 2)
			return false;
		facet_aravis_unpack12(data, a->out, n, a->pixfmt == (ArvPixelFormat)PFNC_MONO12P);
		return true;
	}
	if (size < 2 * n)
		return false;
	/* Mono10/12 are LSB-aligned in 16 bits already; Mono16 carries 16
	 * significant bits, so a sensor of fewer bits is scaled down. */
	unsigned shift = a->pixfmt == ARV_PIXEL_FORMAT_MONO_16 && a->bit_depth < 16 ? 16u - (unsigned)a->bit_depth : 0;
	for (size_t i = 0; i < n; i++)
		a->out[i] = (uint16_t)((data[2 * i] | data[2 * i + 1] << 8) >> shift);
	return true;
}

/* Time of the trigger that frame id u answered, -1 when unknown. */
static int64_t trigger_of(struct arv_cam *a, uint64_t u)
{
	uint64_t k;

	if (!a->have_base) {
		a->have_base = true;
		a->base_id = u;
	}
	if (u < a->base_id)
		return -1;
	k = u - a->base_id;
	if (k >= a->n_triggers || a->n_triggers - k > ARV_TRIG_RING)
		return -1;
	if (k + 1 > a->answered)
		a->answered = k + 1;
	return a->trig_ns[k % ARV_TRIG_RING];
}

static void fill_frame(struct arv_cam *a, ArvBuffer *b, struct facet_frame *f)
{
	size_t size = 0;
	const uint8_t *data = arv_buffer_get_image_data(b, &size);
	int64_t sys = (int64_t)arv_buffer_get_system_timestamp(b);

	bool ok = arv_buffer_get_status(b) == ARV_BUFFER_STATUS_SUCCESS;

	/* A failed buffer's id says nothing (often 0): no wrap, no gap. */
	f->sequence = ok ? unwrap_id(a, arv_buffer_get_frame_id(b)) : a->seq_base + a->last_raw_id;
	/* Host time of arrival, moved from CLOCK_REALTIME to CLOCK_MONOTONIC. */
	f->ts_end_ns = sys > 0 ? sys - (facet_real_ns() - facet_mono_ns()) : -1;
	f->ts_start_ns = ok && a->triggered ? trigger_of(a, f->sequence) : -1;
	f->exposure_us = 0;          /* per-frame value unknown (no chunk data) */
	f->gain_db = a->gain_db;
	f->light = -2;
	f->width = a->width;
	f->height = a->height;
	f->pixels = a->out;
	if (!ok || !data ||
	    arv_buffer_get_image_width(b) != a->width || arv_buffer_get_image_height(b) != a->height ||
	    !convert(a, data, size))
		f->status = FACET_FRAME_INCOMPLETE;
	else
		f->status = FACET_FRAME_OK;
}

static int arv_get_frame(void *priv, int timeout_ms, struct facet_frame *f, struct facet_err *err)
{
	struct arv_cam *a = priv;
	ArvBuffer *b;

	if (atomic_load(&a->control_lost))
		return facet_err_set(err, -ENODEV, "aravis: lost control of camera %s (heartbeat)", a->opt.id);
	b = arv_stream_timeout_pop_buffer(a->stream, (guint64)timeout_ms * 1000);
	a->last_timed_out = !b;
	a->unanswered_waits = b ? 0 : a->unanswered_waits + 1;
	if (!b) {
		f->status = FACET_FRAME_TIMEOUT;
		return 0;
	}
	fill_frame(a, b, f);
	arv_stream_push_buffer(a->stream, b);
	return 0;
}

static void arv_stats(void *priv, uint64_t *completed, uint64_t *failures, uint64_t *underruns, uint64_t *missing)
{
	collect_stats(priv, completed, failures, underruns, missing);
}

static const char *arv_describe(void *priv)
{
	struct arv_cam *a = priv;
	return a->text;
}

static void arv_close_cam(void *priv)
{
	struct arv_cam *a = priv;

	if (!a)
		return;
	arv_stop(a);
	unpark(a);
	if (a->camera) {
		if (a->lost_handler)
			g_signal_handler_disconnect(arv_camera_get_device(a->camera), a->lost_handler);
		g_object_unref(a->camera);
	}
	free(a->out);
	free(a);
}

/* Built as the module facet-aravis (common/module.h): the registry in
 * drivers/camera.c looks these two up by name. */
FACET_MODULE_DEFINE_ABI;

extern FACET_MODULE_EXPORT const struct facet_camera_ops facet_camera_aravis_ops;
const struct facet_camera_ops facet_camera_aravis_ops = {
	.name = "aravis",
	.open = arv_open_cam,
	.query = arv_query,
	.configure = arv_configure,
	.set_exposure = arv_set_exposure,
	.start = arv_start,
	.get_frame = arv_get_frame,
	.trigger = arv_trigger,
	.stop = arv_stop,
	.close = arv_close_cam,
	.stats = arv_stats,
	.describe = arv_describe,
};
