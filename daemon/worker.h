/* The measurement worker: one thread that owns the rig (camera + lights)
 * and runs one job at a time — open the rig, or record + fit + commit one
 * measurement. The event loop posts jobs and reads snapshots; it never
 * waits for a job. The worker wakes the loop through an eventfd
 * (facetd_worker_fd) whenever its state or progress changes. */
#ifndef FACETD_WORKER_H
#define FACETD_WORKER_H

#include <stdbool.h>
#include <stdint.h>

#include "common/err.h"
#include "config/config.h"
#include "core/pipeline.h"
#include "core/rig.h"
#include "daemon/results.h"

enum facetd_state {
	FACETD_OPENING,    /* rig being opened */
	FACETD_IDLE,
	FACETD_MEASURING,  /* recording frames */
	FACETD_FITTING,    /* merge + fit + outputs */
	FACETD_FAULT,      /* no rig: open failed or the device went away */
};

const char *facetd_state_name(enum facetd_state s);

struct facetd_result {
	uint64_t id;               /* 0: none yet */
	bool ok, aborted;
	char sample[FACET_ID_MAX];
	char path[FACET_PATH_MAX];
	char error[FACET_ERR_MAX];
	struct facet_pipeline_summary summary;
	double seconds;            /* record + fit wall time */
	int64_t started_unix_ms, finished_unix_ms;  /* CLOCK_REALTIME, for the archive */
};

struct facetd_snapshot {
	enum facetd_state state;
	uint64_t current_id;       /* measurement running, 0 when none */
	char current_sample[FACET_ID_MAX];
	char stage[16];            /* "record", "merge", "fit", "write" */
	size_t done, total;
	double progress;           /* 0..1 over the whole measurement */
	struct facetd_result last;
	char fault[FACET_ERR_MAX]; /* "" unless state == FACETD_FAULT */
	uint64_t open_seq;         /* increments after each finished open attempt / device loss */
	char describe[256];        /* facet_rig_describe() of the open rig */
	bool lights_known;
	int light;                 /* index of the light that is on, -1 none */
	uint64_t n_ok, n_failed, n_aborted;
	/* Sums over every recording since start (for /metrics). */
	struct facet_acq_counters acq;
	double seconds_ok;         /* record + fit time of the successful ones */
};

struct facetd_worker;

int facetd_worker_new(struct facetd_worker **out, struct facet_err *err);
/* Aborts what runs, joins the thread and closes the rig (LEDs off).
 * Returns the light state just before the close (-1: all off) and, with
 * the sim driver, *sim_after (may be NULL) the simulated bench's state
 * after it (-1: all off; -2 when not simulated). Idempotent. */
int facetd_worker_stop(struct facetd_worker *w, int *sim_after);
/* Stops (if not yet) and frees. Accepts NULL. */
void facetd_worker_free(struct facetd_worker *w);

/* Readable when there is news; call facetd_worker_drain() after. */
int facetd_worker_fd(const struct facetd_worker *w);
void facetd_worker_drain(struct facetd_worker *w);

/* Closes the current rig and opens one for cfg (ownership taken, also on
 * error). -EBUSY while a job runs. */
int facetd_worker_open(struct facetd_worker *w, struct facet_config *cfg);
/* Starts a measurement; *id gets its number. -EBUSY while a job runs,
 * -ENODEV without an open rig (err says why). */
int facetd_worker_measure(struct facetd_worker *w, const char *sample, uint64_t *id,
			  struct facet_err *err);
/* Asks the running measurement to stop; false when none runs. */
bool facetd_worker_abort(struct facetd_worker *w);
/* Alignment light: index or -1 for off. -EBUSY while a job runs. */
int facetd_worker_light(struct facetd_worker *w, int index, struct facet_err *err);
bool facetd_worker_busy(struct facetd_worker *w);

/* The archive each finished measurement is written to (before its result
 * is published) and whose rows retention marks pruned; measurement ids
 * continue after next_id - 1. Call before the first job. a may be NULL. */
struct facet_archive;
void facetd_worker_set_archive(struct facetd_worker *w, struct facet_archive *a, uint64_t next_id);

void facetd_worker_snapshot(struct facetd_worker *w, struct facetd_snapshot *s);

#endif
