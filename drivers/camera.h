/* Camera drivers: one ops table for every backend (replay, v4l2, aravis,
 * libcamera). The wrappers in drivers/camera.c own the lifecycle and state
 * checks; drivers fill in hooks only. No logging; negative errno returns.
 *
 * Each driver also declares, in struct facet_camera_caps, what it knows
 * about the timing of its frames (what a timestamp means, the readout
 * time, the control latency, the frames in flight): the sequencer's
 * freshness rule (core/sequencer.c, docs/acquisition.md) is built only on
 * these declarations and errs towards discarding where one is unknown. */
#ifndef FACET_DRIVERS_CAMERA_H
#define FACET_DRIVERS_CAMERA_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "common/err.h"
#include "config/config.h"

enum facet_frame_status {
	FACET_FRAME_OK,
	FACET_FRAME_TIMEOUT,      /* no frame within the timeout (no pixels) */
	FACET_FRAME_INCOMPLETE,   /* short/corrupt buffer: do not use */
	FACET_FRAME_STALE,        /* set by the sequencer: not provably exposed under the
	                           * LED and exposure in force (never by a driver) */
};

/* What a frame's timestamp says about its exposure (all CLOCK_MONOTONIC). */
enum facet_ts_meaning {
	FACET_TS_NONE,            /* no usable timestamp: freshness by counting frames */
	FACET_TS_START,           /* ts_start_ns: exposure start of the first row */
	FACET_TS_END_OF_FRAME,    /* ts_end_ns: end of the last row's readout (V4L2 EOF):
	                           * the first row began exposure + readout earlier */
	FACET_TS_TRIGGER,         /* ts_start_ns: the software trigger this very frame
	                           * answered (matched by the camera's frame id): the
	                           * exposure cannot begin before it */
	FACET_TS_ARRIVAL,         /* ts_end_ns: host arrival time; it bounds the exposure
	                           * start only from above, so it counts as NONE */
};

struct facet_frame {
	enum facet_frame_status status;
	uint64_t sequence;        /* driver sequence number (gaps = dropped frames) */
	int64_t ts_start_ns;      /* see enum facet_ts_meaning; -1 unknown */
	int64_t ts_end_ns;        /* see enum facet_ts_meaning; -1 unknown */
	double exposure_us;       /* reported by the device for this frame when
	                           * caps.exposure_metadata, else the value last set
	                           * (which the frame may not have used yet); 0 unknown */
	double gain_db;           /* actually applied */
	int light;                /* LED state it was taken under if the driver knows
	                           * (replay/sim); -2 unknown, -1 all off */
	int width, height;
	uint16_t *pixels;         /* width*height LSB-aligned DN (Bayer -> luminance);
	                           * owned by the camera, valid until the next get/stop */
};

struct facet_camera_caps {
	int min_width, max_width, min_height, max_height;
	double min_exposure_us, max_exposure_us;
	double min_gain_db, max_gain_db;
	bool has_exposure, has_gain;
	bool has_trigger;         /* software trigger per frame */
	enum facet_ts_meaning timestamps;
	/* Rolling-shutter readout, us: the first row starts exposing this much
	 * before the last. 0 = unknown (the sequencer then bounds it by the
	 * frame interval it observes). [camera] readout_us overrides it. */
	double readout_us;
	/* Frames that begin exposing after an exposure change and may still use
	 * the old value (sensor latch delay). -1 = unknown (the sequencer then
	 * assumes SEQ_DEFAULT_LATENCY). [camera] control_latency_frames
	 * overrides it. Irrelevant with exposure_metadata. */
	int control_latency_frames;
	/* frame->exposure_us is the device's per-frame report (libcamera
	 * metadata, replay): a frame at another exposure is recognised. */
	bool exposure_metadata;
	/* Frames that can still arrive after a change (LED switch, exposure)
	 * but began exposing before it, at most: host buffers granted, plus
	 * frames buffered in the camera, plus those in the sensor. The
	 * sequencer discards this many after a change when timestamps say
	 * nothing (FACET_TS_NONE / ARRIVAL). Valid once streaming (drivers
	 * that grant buffers at start report the largest possible count
	 * before); 0 = unknown (the sequencer then refuses to count). */
	int pipeline_depth;
	uint32_t formats;         /* bit (1 << enum facet_pixel_format) */
};

struct facet_camera_settings {
	int width, height;
	enum facet_pixel_format format;
	int bit_depth;
	double exposure_us;
	double gain_db;
};

struct facet_camera;

struct facet_camera_ops {
	const char *name;
	/* Allocates driver state into *priv; device is cfg->camera.device. */
	int (*open)(const struct facet_config *cfg, void **priv, struct facet_err *err);
	int (*query)(void *priv, struct facet_camera_caps *caps);
	/* May adjust settings to what the device accepted (size, exposure):
	 * the caller checks and reports the difference. */
	int (*configure)(void *priv, struct facet_camera_settings *s, struct facet_err *err);
	/* Exposure/gain change while streaming (between frames). */
	int (*set_exposure)(void *priv, double exposure_us, double gain_db, struct facet_err *err);
	int (*start)(void *priv, struct facet_err *err);
	/* Next frame, waiting at most timeout_ms. Returns 0 with frame->status
	 * set (TIMEOUT included), or a negative errno for a fault (-ENODEV:
	 * device gone). */
	int (*get_frame)(void *priv, int timeout_ms, struct facet_frame *frame, struct facet_err *err);
	/* Optional: software trigger of one frame (NULL if unsupported). */
	int (*trigger)(void *priv, struct facet_err *err);
	int (*stop)(void *priv);
	void (*close)(void *priv);
	/* Optional driver statistics (Aravis stream stats). */
	void (*stats)(void *priv, uint64_t *completed, uint64_t *failures, uint64_t *underruns,
		      uint64_t *missing_packets);
	/* Optional: version/identity text for status. */
	const char *(*describe)(void *priv);
};

/* Ops table for a driver name ("replay", "v4l2", "aravis", "libcamera"),
 * NULL when unknown or not built. */
const struct facet_camera_ops *facet_camera_driver(const char *name);

/* Thin wrappers that check state (open -> configured -> streaming). */
int facet_camera_open(const struct facet_config *cfg, struct facet_camera **out, struct facet_err *err);
int facet_camera_query(struct facet_camera *cam, struct facet_camera_caps *caps);
int facet_camera_configure(struct facet_camera *cam, struct facet_camera_settings *s, struct facet_err *err);
int facet_camera_set_exposure(struct facet_camera *cam, double exposure_us, double gain_db, struct facet_err *err);
int facet_camera_start(struct facet_camera *cam, struct facet_err *err);
int facet_camera_get_frame(struct facet_camera *cam, int timeout_ms, struct facet_frame *frame, struct facet_err *err);
bool facet_camera_can_trigger(const struct facet_camera *cam);
int facet_camera_trigger(struct facet_camera *cam, struct facet_err *err);
int facet_camera_stop(struct facet_camera *cam);
const char *facet_camera_describe(const struct facet_camera *cam);
void facet_camera_close(struct facet_camera *cam);   /* accepts NULL */
/* Driver statistics (zeros where the driver has none). */
void facet_camera_stats(struct facet_camera *cam, uint64_t *completed, uint64_t *failures,
			uint64_t *underruns, uint64_t *missing_packets);
/* Settings accepted by configure (valid once configured). */
const struct facet_camera_settings *facet_camera_settings(const struct facet_camera *cam);
bool facet_camera_is_streaming(const struct facet_camera *cam);

/* Bayer mosaic (any order, w and h >= 2) to luminance of the same size,
 * centred on each input pixel: (R + 2G + B) / 4 of its 3x3 neighbourhood
 * (drivers/bayer.c). raw and dst must not overlap. */
void facet_bayer_to_luminance(const uint16_t *raw, int w, int h, uint16_t *dst);

/* Aravis driver internals exposed for its unit test: 12-bit unpacking of
 * n pixels, PFNC Mono12p (pfnc, LSB first) or GigE Vision Mono12Packed. */
void facet_aravis_unpack12(const uint8_t *src, uint16_t *dst, size_t n, bool pfnc);

#endif
