/* The acquisition sequence: which LED is on for which frame, and which
 * frames are thrown away.
 *
 * Order: (dark frames at every exposure, all LEDs off, when dark_frames)
 * then for each light in configuration order: on -> wait settle_ms ->
 * frames_per_exposure frames at each exposure of the bracket. A frame is
 * kept only if it provably began exposing after switch + settle and at the
 * exposure requested, judged only from what the driver declares in its
 * caps (timestamp meaning, readout, control latency, frames in flight)
 * and the [camera] keys readout_us and control_latency_frames; where they
 * leave it open the frame is discarded. Its reported LED state (where the
 * driver reports one) must also be the one that should be on. All LEDs
 * are off when facet_sequence_run() returns, whatever happened: an all-off
 * that fails (twice) is an error of its own (FACET_ACQ_LIGHTS).
 * docs/acquisition.md explains the rule, with a timing diagram, and the
 * counters. */
#ifndef FACET_CORE_SEQUENCER_H
#define FACET_CORE_SEQUENCER_H

#include <stdatomic.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "common/err.h"
#include "config/config.h"
#include "drivers/camera.h"
#include "drivers/light.h"

/* Counters of one recording (also copied into report.json "acquisition"). */
struct facet_acq_counters {
	uint64_t captured;        /* frames received from the driver */
	uint64_t kept;            /* frames written to the frame set */
	uint64_t dropped;         /* sequence gaps reported by the driver */
	uint64_t stale_rejected;  /* exposed before switch + settle, or wrong LED state */
	uint64_t incomplete;      /* driver said incomplete/short */
	uint64_t timeouts;
	uint64_t retried;
	/* Driver statistics where the driver has them (Aravis stream stats). */
	uint64_t drv_completed, drv_failures, drv_underruns, drv_missing_packets;
};

struct facet_acq_hooks {
	/* Called after each kept frame; non-zero return aborts (-ECANCELED). */
	int (*progress)(size_t done, size_t total, void *user);
	void *user;
	/* Polled between frames; set (from any thread or a signal handler) to
	 * abort (-ECANCELED). */
	const atomic_int *abort;
	/* Frames as uncompressed PGM: the set is fitted and removed at once. */
	bool raw_frames;
};

/* Why a recording stopped, for the caller to decide what to do. */
enum facet_acq_fault {
	FACET_ACQ_OK,
	FACET_ACQ_CAMERA,     /* the camera failed or stopped delivering: reopen it */
	FACET_ACQ_LIGHTS,     /* switching failed: the LED state is unknown */
	FACET_ACQ_STORAGE,    /* the frames could not be written (disk full, EIO, read-only) */
	FACET_ACQ_OTHER,      /* anything else (abort, bad configuration, memory) */
};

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
 * 3 timeouts in a row". Abort (hooks) gives -ECANCELED, "interrupted".
 * *fault (may be NULL) says which part failed; a sink error counts as
 * FACET_ACQ_STORAGE. */
int facet_sequence_run(struct facet_camera *cam, struct facet_lights *lights,
		       const struct facet_config *cfg, const struct facet_seq_opts *opts,
		       const struct facet_seq_sink *sink, const struct facet_acq_hooks *hooks,
		       struct facet_acq_counters *counters, enum facet_acq_fault *fault,
		       struct facet_err *err);

#endif
