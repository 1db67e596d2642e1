/* The acquisition sequence: which LED is on for which frame, and which
 * frames are thrown away.
 *
 * Order: (dark frames at every exposure, all LEDs off, when dark_frames)
 * then for each light in configuration order: on -> wait settle_ms ->
 * frames_per_exposure frames at each exposure of the bracket. A frame is
 * kept only if its exposure began after switch + settle and after the last
 * exposure change (by ts_start_ns; by counting pipeline_depth frames where
 * the driver's timestamps are not trustworthy), its reported LED state is
 * the one that should be on, and its exposure is the one requested. All
 * LEDs are off when facet_sequence_run() returns, whatever happened.
 * docs/acquisition.md explains the rules and the counters. */
#ifndef FACET_CORE_SEQUENCER_H
#define FACET_CORE_SEQUENCER_H

#include <stdbool.h>

#include "common/err.h"
#include "config/config.h"
#include "core/rig.h"
#include "drivers/camera.h"
#include "drivers/light.h"

struct facet_seq_opts {
	/* Reject frames exposed before the LED settled or under the wrong
	 * LED state. Only a test turns this off, to show the result is then
	 * wrong. Default true. */
	bool reject_stale;
	/* Consecutive stale frames tolerated while waiting for a fresh one,
	 * before the light is declared stuck. Default 200. */
	int max_stale;
};

void facet_seq_opts_default(struct facet_seq_opts *o);

/* Receives every kept frame, in order. light_id NULL = dark frame.
 * timestamp_ns is relative to the start of the sequence. Non-zero return
 * (a negative errno, with err set) stops the sequence. */
struct facet_seq_sink {
	int (*frame)(void *user, const char *light_id, double exposure_us, double gain_db,
		     int64_t timestamp_ns, const struct facet_frame *f, struct facet_err *err);
	void *user;
};

/* Frames the sequence keeps for a configuration (the progress total). */
size_t facet_sequence_total(const struct facet_config *cfg);

/* Runs one sequence on an open, configured camera: starts it, captures,
 * stops it; LEDs off on every return. Counters are added to *counters
 * (zero it first). Errors name the light and exposure: "L7 at 8000 us:
 * 3 timeouts in a row". Abort (hooks) gives -ECANCELED, "interrupted". */
int facet_sequence_run(struct facet_camera *cam, struct facet_lights *lights,
		       const struct facet_config *cfg, const struct facet_seq_opts *opts,
		       const struct facet_seq_sink *sink, const struct facet_acq_hooks *hooks,
		       struct facet_acq_counters *counters, struct facet_err *err);

#endif
