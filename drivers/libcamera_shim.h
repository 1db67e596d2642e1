/* The C boundary between the libcamera camera driver (drivers/libcamera.c,
 * C: format handling, controls-latency bookkeeping, frame conversion) and
 * libcamera itself (drivers/libcamera_shim.cpp, C++ over libcamera 0.0.3
 * and later). The shim is a table of function pointers so that a test can
 * put a fake camera behind it (facet_libcamera_shim_set()).
 *
 * The shim owns a fixed pool of requests, each with one buffer of a single
 * raw/mono stream. start() queues them all with the given controls; a
 * completed request is returned by wait() and stays with the caller until
 * requeue() sends it back with the controls for its next use. Every
 * function returns 0 or a negative errno and, on failure, writes one line
 * into msg (never NULL, n > 0). */
#ifndef FACET_DRIVERS_LIBCAMERA_SHIM_H
#define FACET_DRIVERS_LIBCAMERA_SHIM_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "common/module.h"
#include "drivers/camera.h"

#ifdef __cplusplus
extern "C" {
#endif

struct facet_lc_limits {
	bool has_exposure;            /* controls::ExposureTime */
	int64_t min_exposure_us, max_exposure_us;
	bool has_gain;                /* controls::AnalogueGain (linear) */
	double min_gain, max_gain;
	int min_width, max_width, min_height, max_height;
	bool offers_mono, offers_bayer;   /* raw formats R8..R16 / SRGGB8..16 */
};

struct facet_lc_format {
	/* in: what facet wants */
	int width, height;
	bool mono;                    /* true: R* formats; false: SRGGB* */
	int bit_depth;
	/* out: what the camera configured */
	char name[32];                /* libcamera PixelFormat name, "SRGGB10_CSI2P", "R12" */
	unsigned stride;              /* bytes per line */
	size_t frame_bytes;
};

struct facet_lc_frame {
	unsigned request;             /* give back with requeue() */
	bool ok;                      /* false: cancelled or failed buffer */
	uint64_t sequence;            /* FrameMetadata::sequence */
	int64_t sensor_ts_ns;         /* controls::SensorTimestamp; -1 absent */
	double exposure_us;           /* metadata ExposureTime; -1 absent */
	double gain;                  /* metadata AnalogueGain (linear); -1 absent */
	const uint8_t *data;          /* mapped plane 0, valid until requeue() */
	size_t bytes;                 /* bytes used */
};

struct facet_lc_shim_ops {
	int (*open)(const char *camera_id, void **shim, char *msg, size_t n);
	int (*limits)(void *shim, struct facet_lc_limits *out);
	int (*configure)(void *shim, struct facet_lc_format *fmt, char *msg, size_t n);
	/* Queues every request with these controls (AeEnable off). */
	int (*start)(void *shim, double exposure_us, double gain, char *msg, size_t n);
	/* Next completed request: 0, -ETIMEDOUT, -ENODEV (camera removed). */
	int (*wait)(void *shim, int timeout_ms, struct facet_lc_frame *f, char *msg, size_t n);
	int (*requeue)(void *shim, unsigned request, double exposure_us, double gain, char *msg,
		       size_t n);
	int (*stop)(void *shim);
	void (*close)(void *shim);
	const char *(*describe)(void *shim);
};

/* The libcamera implementation (drivers/libcamera_shim.cpp), in the module
 * facet-libcamera: the driver loads it on open. */
extern FACET_MODULE_EXPORT const struct facet_lc_shim_ops facet_lc_shim_libcamera;

/* Shim used by cameras opened from now on; NULL restores libcamera. */
void facet_libcamera_shim_set(const struct facet_lc_shim_ops *ops);

/* Frames dropped by the driver because their metadata did not yet show
 * the requested exposure/gain (controls latency), since open. */
uint64_t facet_libcamera_rejected(void *priv);

/* The driver's ops table (drivers/libcamera.c), with libcamera only. */
extern const struct facet_camera_ops facet_camera_libcamera_ops;

#ifdef __cplusplus
}
#endif

#endif
