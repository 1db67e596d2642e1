/* Camera drivers: one ops table for every backend (replay, v4l2, aravis,
 * libcamera). The common part (drivers/camera.c) owns the lifecycle and state checks;
 * drivers fill in hooks only. No logging; negative errno returns. */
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
	FACET_FRAME_STALE,        /* set by the sequencer: exposed before the LED settled */
};

struct facet_frame {
	enum facet_frame_status status;
	uint64_t sequence;        /* driver sequence number (gaps = dropped frames) */
	int64_t ts_start_ns;      /* exposure start, CLOCK_MONOTONIC; -1 unknown */
	int64_t ts_end_ns;        /* exposure end (or buffer timestamp), CLOCK_MONOTONIC; -1 unknown */
	double exposure_us;       /* actually applied */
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
	bool trustworthy_timestamps;
	/* Frames that can still arrive after a change (LED switch, exposure)
	 * but were exposed before it: buffers in flight plus sensor latency.
	 * The sequencer discards this many after a change when timestamps are
	 * not trustworthy. 0 = unknown (the sequencer then assumes 4). */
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

/* Aravis driver internals exposed for its unit test: 12-bit unpacking of
 * n pixels, PFNC Mono12p (pfnc, LSB first) or GigE Vision Mono12Packed. */
void facet_aravis_unpack12(const uint8_t *src, uint16_t *dst, size_t n, bool pfnc);

#endif
