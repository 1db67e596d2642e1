/* The bench: one camera and its lights, opened from a configuration and kept
 * open across measurements (GPIO lines are requested once per session).
 * The daemon and `facet record` use only this
 * header; drivers/ stays behind it.
 *
 * Safety contract: every LED is off when facet_rig_open() returns, after
 * facet_rig_record() returns (success or error), and after facet_rig_close().
 * No function here logs. A rig is used by one thread at a time; only the
 * abort flag of struct facet_acq_hooks may be set from another. */
#ifndef FACET_CORE_RIG_H
#define FACET_CORE_RIG_H

#include <stdatomic.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "common/err.h"
#include "config/config.h"

struct facet_rig;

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
};

int facet_rig_open(const struct facet_config *cfg, struct facet_rig **out, struct facet_err *err);

/* Records a complete frame set (SPEC §5, with a copy of the configuration
 * as facet.conf) into dir, which must not exist; it is written under a
 * temporary name and renamed when complete, so a failure leaves nothing. */
int facet_rig_record(struct facet_rig *rig, const char *dir, const struct facet_acq_hooks *hooks,
		     struct facet_acq_counters *counters, struct facet_err *err);

/* Alignment: switch exactly one light on (index into cfg lights), or all off
 * with index -1. */
int facet_rig_light(struct facet_rig *rig, int index, struct facet_err *err);
/* Index of the light that is on, -1 when all are off. */
int facet_rig_light_state(const struct facet_rig *rig);

/* "replay (frame set /x)", "aravis 0.8.26 Fake_1", ... for status. */
const char *facet_rig_describe(const struct facet_rig *rig);

/* Writes a counters struct as a JSON object text (for report.json). */
int facet_acq_counters_json(const struct facet_acq_counters *c, char *buf, size_t len);

/* Adjustments the camera made when configured ("exposure 1000 us applied
 * as 998.4 us"), one per line, "" when none: for the caller to show. */
const char *facet_rig_notes(const struct facet_rig *rig);

/* Sequencer options for the next recordings (tests turn stale rejection
 * off with this to show the result is then wrong). NULL = defaults. */
struct facet_seq_opts;
void facet_rig_set_seq_opts(struct facet_rig *rig, const struct facet_seq_opts *opts);

/* LEDs off, lines released, camera closed. Accepts NULL. */
void facet_rig_close(struct facet_rig *rig);

#endif
