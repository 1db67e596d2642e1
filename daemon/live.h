/* The live view's frames: a thread that turns camera frames into JPEG
 * (libturbojpeg) with an optional saturation overlay, and measures focus
 * (variance of the Laplacian), the histogram and the saturated fraction.
 * In replay mode the frames are those of the configured frame set under
 * the light that is on (dark frames with all off), cycled over exposures.
 * It never touches the rig, so it cannot disturb a measurement; while one
 * runs it shows the last frame dimmed, labelled "PAUSED". The loop asks
 * for a frame (facetd_live_request) and is called back on its own thread
 * when it is ready. */
#ifndef FACETD_LIVE_H
#define FACETD_LIVE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include <jansson.h>
#include <systemd/sd-event.h>

#include "common/err.h"
#include "config/config.h"

#define FACETD_LIVE_HIST_BINS 64

struct facetd_live;

/* One encoded frame, shared by every stream sending it (refcounted; loop
 * thread only). */
struct facetd_live_frame {
	unsigned refs;
	uint64_t seq;
	bool paused, overlay;
	int light;                 /* -1 dark */
	size_t len;
	unsigned char *jpeg;
};

typedef void facetd_live_ready_fn(void *user);

/* cfg is copied. Fails (-ENOTSUP, err says why) for camera drivers the
 * live view cannot read without the rig. */
int facetd_live_new(sd_event *ev, const struct facet_config *cfg, facetd_live_ready_fn *ready,
		    void *user, struct facetd_live **out, struct facet_err *err);
void facetd_live_free(struct facetd_live *l);   /* joins the thread; accepts NULL */

/* Asks for the next frame under light (-1: dark); overlay: also encode
 * the saturation-overlay variant. Ignored while one is being made. */
void facetd_live_request(struct facetd_live *l, int light, bool paused, bool overlay);
/* The newest frame of a variant (a new reference) or NULL. */
struct facetd_live_frame *facetd_live_latest(struct facetd_live *l, bool overlay);
void facetd_live_frame_unref(struct facetd_live_frame *f);

/* "live": {"frames", "light", "paused", "focus", "saturated_fraction",
 * "histogram": {"max", "bins": [...]}} of the newest frame. */
json_t *facetd_live_stats_json(struct facetd_live *l);
uint64_t facetd_live_frames(struct facetd_live *l);
/* One raw frame under light as a 16-bit PNG (DN as recorded). */
int facetd_live_snapshot_png(struct facetd_live *l, int light, unsigned char **png, size_t *len,
			     struct facet_err *err);

#endif
