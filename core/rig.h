/* The bench: one camera and its lights, opened from a configuration and kept
 * open across measurements (GPIO lines are requested once per session).
 * The daemon and `facet record` use only this header (and the types of
 * core/sequencer.h it includes); drivers/ stays behind it.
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
#include "core/sequencer.h"   /* counters, hooks, options, failure kinds */

struct facet_rig;

int facet_rig_open(const struct facet_config *cfg, struct facet_rig **out, struct facet_err *err);

/* Records a complete frame set (SPEC §5, with a copy of the configuration
 * as facet.conf) into dir, which must not exist; it is written under a
 * temporary name and renamed when complete, so a failure leaves nothing. */
int facet_rig_record(struct facet_rig *rig, const char *dir, const struct facet_acq_hooks *hooks,
		     struct facet_acq_counters *counters, struct facet_err *err);

/* Records one sequence straight into merger (io/merge.h, made for this
 * configuration's frame size): no frame is encoded or decoded for the
 * fit. With dir != NULL the frames are also kept there as a frame set
 * (as facet_rig_record writes it, atomically), PNG-encoded by a writer
 * thread during the acquisition through a bounded queue; dir NULL keeps
 * none. The frames reach the merger with the sequencer's labels. */
struct facet_merger;
int facet_rig_record_merged(struct facet_rig *rig, struct facet_merger *merger, const char *dir,
			    const struct facet_acq_hooks *hooks, struct facet_acq_counters *counters,
			    struct facet_err *err);

/* Alignment: switch exactly one light on (index into cfg lights), or all off
 * with index -1. */
int facet_rig_light(struct facet_rig *rig, int index, struct facet_err *err);
/* Index of the light that is on, -1 when all are off, FACET_LIGHT_UNKNOWN
 * when a switch failed or the lines cannot be read back. */
int facet_rig_light_state(const struct facet_rig *rig);

/* Which part failed in the last facet_rig_record() or facet_rig_light():
 * FACET_ACQ_CAMERA (reopen the camera), FACET_ACQ_LIGHTS (LED state
 * unknown: a fault until an all-off succeeds), FACET_ACQ_STORAGE (the
 * results filesystem: the rig is fine; the message names the path and
 * the free space), FACET_ACQ_OTHER, or FACET_ACQ_OK. */
enum facet_acq_fault facet_rig_fault(const struct facet_rig *rig);

/* ENOSPC, EIO, EROFS, EDQUOT, EFBIG: what a write to a failing or full
 * filesystem returns. */
bool facet_storage_errno(int r);

/* Appends the free space of the filesystem holding path (or its nearest
 * existing parent) to err's message: " (results filesystem /srv/results:
 * 0.0 MiB free of 64.0 MiB)". For write errors outside the rig (fit
 * outputs) that the caller classifies as storage errors. */
void facet_storage_note(struct facet_err *err, const char *path);

/* "replay (frame set /x)", "aravis 0.8.26 Fake_1", ... for status. */
const char *facet_rig_describe(const struct facet_rig *rig);

/* Writes a counters struct as a JSON object text (for report.json). */
int facet_acq_counters_json(const struct facet_acq_counters *c, char *buf, size_t len);

/* Adjustments the camera made when configured ("exposure 1000 us applied
 * as 998.4 us"), one per line, "" when none: for the caller to show. */
const char *facet_rig_notes(const struct facet_rig *rig);

/* Sequencer options for the next recordings (tests turn stale rejection
 * off with this to show the result is then wrong). NULL = defaults. */
void facet_rig_set_seq_opts(struct facet_rig *rig, const struct facet_seq_opts *opts);

/* LEDs off, lines released, camera closed. Accepts NULL. */
void facet_rig_close(struct facet_rig *rig);

#endif
