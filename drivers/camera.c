/* Camera registry and the wrappers that own the lifecycle: a driver only
 * fills in hooks; the order open -> configured -> streaming, and what a
 * frame returned in a bad state means, is checked here once for all. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "common/module.h"
#include "drivers/camera.h"

extern const struct facet_camera_ops facet_camera_replay_ops;
extern const struct facet_camera_ops facet_camera_v4l2_ops;
/* libcamera's driver is built only where the library exists (under the
 * FACET_HAVE_LIBCAMERA the Makefile sets then); it loads its C++ shim over
 * libcamera from the module facet-libcamera on open. The reference must be
 * strong: a weak one does not pull the driver's object out of libfacet.a. */
#if defined(FACET_HAVE_LIBCAMERA)
extern const struct facet_camera_ops facet_camera_libcamera_ops;
#define LIBCAMERA_OPS (&facet_camera_libcamera_ops)
#define LIBCAMERA_BUILT true
#else
#define LIBCAMERA_OPS NULL
#define LIBCAMERA_BUILT false
#endif
#if defined(FACET_HAVE_ARAVIS)
#define ARAVIS_BUILT true
#else
#define ARAVIS_BUILT false
#endif

/* Every driver by name. A driver over a heavy library lives in a module
 * (common/module.h) that exports its ops table as symbol: it is loaded on
 * first use, so that a process that never opens it does not load Aravis. */
static const struct cam_driver {
	const char *name;
	const struct facet_camera_ops *ops;   /* linked in; NULL: module or not built */
	bool built;
	const char *module, *symbol;
} drivers[] = {
	{ "replay", &facet_camera_replay_ops, true, NULL, NULL },
	{ "v4l2", &facet_camera_v4l2_ops, true, NULL, NULL },
	{ "aravis", NULL, ARAVIS_BUILT, "facet-aravis", "facet_camera_aravis_ops" },
	{ "libcamera", LIBCAMERA_OPS, LIBCAMERA_BUILT, NULL, NULL },
};

enum cam_state { CAM_OPEN, CAM_CONFIGURED, CAM_STREAMING };

struct facet_camera {
	const struct facet_camera_ops *ops;
	void *priv;
	enum cam_state state;
	struct facet_camera_settings settings;
};

static const struct cam_driver *find_driver(const char *name)
{
	for (size_t i = 0; name && i < sizeof(drivers) / sizeof(drivers[0]); i++)
		if (!strcmp(drivers[i].name, name))
			return &drivers[i];
	return NULL;
}

static int driver_ops(const char *name, const struct facet_camera_ops **ops, struct facet_err *err)
{
	const struct cam_driver *d = find_driver(name);
	char what[64];
	const void *p;
	int r;

	*ops = NULL;
	if (!d)
		return facet_err_set(err, -EINVAL, "camera: unknown driver '%s'", name ? name : "");
	if (!d->built)
		return facet_err_set(err, -ENOTSUP, "camera: driver %s not built into this facet", name);
	if (d->ops) {
		*ops = d->ops;
		return 0;
	}
	snprintf(what, sizeof(what), "camera driver %s", d->name);
	if ((r = facet_module_sym(d->module, d->symbol, what, &p, err)) < 0)
		return r;
	*ops = p;
	return 0;
}

const struct facet_camera_ops *facet_camera_driver(const char *name)
{
	const struct facet_camera_ops *ops;

	return driver_ops(name, &ops, NULL) < 0 ? NULL : ops;
}

int facet_camera_open(const struct facet_config *cfg, struct facet_camera **out, struct facet_err *err)
{
	const struct facet_camera_ops *ops;
	struct facet_camera *cam;
	int r;

	*out = NULL;
	if ((r = driver_ops(cfg->camera.driver, &ops, err)) < 0)
		return r;
	cam = calloc(1, sizeof(*cam));
	if (!cam)
		return facet_err_set(err, -ENOMEM, "camera: out of memory");
	cam->ops = ops;
	r = ops->open(cfg, &cam->priv, err);
	if (r < 0) {
		free(cam);
		return r;
	}
	cam->state = CAM_OPEN;
	*out = cam;
	return 0;
}

int facet_camera_query(struct facet_camera *cam, struct facet_camera_caps *caps)
{
	memset(caps, 0, sizeof(*caps));
	return cam->ops->query(cam->priv, caps);
}

int facet_camera_configure(struct facet_camera *cam, struct facet_camera_settings *s, struct facet_err *err)
{
	int r;

	if (cam->state == CAM_STREAMING)
		return facet_err_set(err, -EBUSY, "camera %s: configure while streaming", cam->ops->name);
	r = cam->ops->configure(cam->priv, s, err);
	if (r < 0)
		return r;
	cam->settings = *s;
	cam->state = CAM_CONFIGURED;
	return 0;
}

int facet_camera_set_exposure(struct facet_camera *cam, double exposure_us, double gain_db, struct facet_err *err)
{
	int r;

	if (cam->state == CAM_OPEN)
		return facet_err_set(err, -EINVAL, "camera %s: set_exposure before configure", cam->ops->name);
	if (!cam->ops->set_exposure)
		return facet_err_set(err, -ENOTSUP, "camera %s: exposure cannot be set", cam->ops->name);
	r = cam->ops->set_exposure(cam->priv, exposure_us, gain_db, err);
	if (r == 0) {
		cam->settings.exposure_us = exposure_us;
		cam->settings.gain_db = gain_db;
	}
	return r;
}

int facet_camera_start(struct facet_camera *cam, struct facet_err *err)
{
	int r;

	if (cam->state == CAM_OPEN)
		return facet_err_set(err, -EINVAL, "camera %s: start before configure", cam->ops->name);
	if (cam->state == CAM_STREAMING)
		return 0;
	r = cam->ops->start(cam->priv, err);
	if (r == 0)
		cam->state = CAM_STREAMING;
	return r;
}

int facet_camera_get_frame(struct facet_camera *cam, int timeout_ms, struct facet_frame *frame, struct facet_err *err)
{
	int r;

	memset(frame, 0, sizeof(*frame));
	frame->light = -2;
	frame->ts_start_ns = frame->ts_end_ns = -1;
	if (cam->state != CAM_STREAMING)
		return facet_err_set(err, -EINVAL, "camera %s: get_frame while not streaming", cam->ops->name);
	r = cam->ops->get_frame(cam->priv, timeout_ms, frame, err);
	if (r < 0)
		return r;
	/* A frame of the wrong size or without pixels is not usable whatever
	 * the driver says: downgrade it so no caller can write it. */
	if (frame->status == FACET_FRAME_OK &&
	    (!frame->pixels || frame->width != cam->settings.width || frame->height != cam->settings.height))
		frame->status = FACET_FRAME_INCOMPLETE;
	return 0;
}

bool facet_camera_can_trigger(const struct facet_camera *cam)
{
	return cam && cam->ops->trigger;
}

int facet_camera_trigger(struct facet_camera *cam, struct facet_err *err)
{
	if (!cam->ops->trigger)
		return facet_err_set(err, -ENOTSUP, "camera %s: no software trigger", cam->ops->name);
	if (cam->state != CAM_STREAMING)
		return facet_err_set(err, -EINVAL, "camera %s: trigger while not streaming", cam->ops->name);
	return cam->ops->trigger(cam->priv, err);
}

int facet_camera_stop(struct facet_camera *cam)
{
	int r;

	if (!cam || cam->state != CAM_STREAMING)
		return 0;
	r = cam->ops->stop(cam->priv);
	cam->state = CAM_CONFIGURED;
	return r;
}

const char *facet_camera_describe(const struct facet_camera *cam)
{
	if (!cam)
		return "none";
	return cam->ops->describe ? cam->ops->describe(cam->priv) : cam->ops->name;
}

void facet_camera_stats(struct facet_camera *cam, uint64_t *completed, uint64_t *failures,
			uint64_t *underruns, uint64_t *missing_packets)
{
	*completed = *failures = *underruns = *missing_packets = 0;
	if (cam && cam->ops->stats)
		cam->ops->stats(cam->priv, completed, failures, underruns, missing_packets);
}

const struct facet_camera_settings *facet_camera_settings(const struct facet_camera *cam)
{
	return &cam->settings;
}

bool facet_camera_is_streaming(const struct facet_camera *cam)
{
	return cam && cam->state == CAM_STREAMING;
}

void facet_camera_close(struct facet_camera *cam)
{
	if (!cam)
		return;
	facet_camera_stop(cam);
	cam->ops->close(cam->priv);
	free(cam);
}
