/* The bench: camera + lights opened once from a configuration, and the
 * recording of one frame set into a directory that appears atomically.
 * Safety contract (core/rig.h): LEDs off whenever control leaves here. */
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include "common/fsutil.h"
#include "core/rig.h"
#include "core/sequencer.h"
#include "drivers/camera.h"
#include "drivers/light.h"
#include "io/frameset.h"
#include "io/merge.h"

struct facet_rig {
	struct facet_config *cfg;          /* own copy: the caller may free theirs */
	struct facet_camera *cam;
	struct facet_lights *lights;
	struct facet_seq_opts seq;
	enum facet_acq_fault fault;        /* of the last record / light call */
	char notes[1024];
	char text[FACET_PATH_MAX + 128];
};

static void add_note(struct facet_rig *rig, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void add_note(struct facet_rig *rig, const char *fmt, ...)
{
	size_t n = strlen(rig->notes);
	char line[160];
	va_list ap;

	va_start(ap, fmt);
	vsnprintf(line, sizeof(line), fmt, ap);
	va_end(ap);
	snprintf(rig->notes + n, sizeof(rig->notes) - n, "%s%s", n ? "\n" : "", line);
}

static int check_size(const struct facet_rig *rig, const struct facet_camera_caps *caps, struct facet_err *err)
{
	const struct facet_camera_cfg *c = &rig->cfg->camera;

	if (caps->max_width > 0 && (c->width < caps->min_width || c->width > caps->max_width ||
				    c->height < caps->min_height || c->height > caps->max_height))
		return facet_err_set(err, -EINVAL, "camera: width x height %dx%d outside what %s supports "
				     "(%d..%d x %d..%d)", c->width, c->height, facet_camera_describe(rig->cam),
				     caps->min_width, caps->max_width, caps->min_height, caps->max_height);
	if (caps->formats && !(caps->formats & (1u << c->pixel_format)))
		return facet_err_set(err, -EINVAL, "camera: pixel_format %s not supported by %s",
				     facet_pixel_format_name(c->pixel_format), facet_camera_describe(rig->cam));
	return 0;
}

static int check_exposure(struct facet_rig *rig, const struct facet_camera_caps *caps, struct facet_err *err)
{
	const struct facet_camera_cfg *c = &rig->cfg->camera;

	if (!caps->has_exposure) {
		if (c->n_exposures > 1)
			return facet_err_set(err, -ENOTSUP, "camera: exposures_us: %s has no exposure control, "
					     "so it cannot take a bracket; give one value",
					     facet_camera_describe(rig->cam));
		add_note(rig, "camera has no exposure control: exposure %g us is nominal",
			 c->exposures_us[0]);
	}
	for (int i = 0; caps->has_exposure && i < c->n_exposures; i++)
		if (c->exposures_us[i] < caps->min_exposure_us || c->exposures_us[i] > caps->max_exposure_us)
			return facet_err_set(err, -ERANGE, "camera: exposures_us: %g us outside the camera's "
					     "range %g..%g us", c->exposures_us[i], caps->min_exposure_us,
					     caps->max_exposure_us);
	if (caps->has_gain && (c->gain_db < caps->min_gain_db || c->gain_db > caps->max_gain_db))
		return facet_err_set(err, -ERANGE, "camera: gain_db: %g outside the camera's range %g..%g",
				     c->gain_db, caps->min_gain_db, caps->max_gain_db);
	if (!caps->has_gain && c->gain_db != 0)
		add_note(rig, "camera has no gain control: gain_db %g ignored", c->gain_db);
	return 0;
}

static int configure_camera(struct facet_rig *rig, struct facet_err *err)
{
	const struct facet_camera_cfg *c = &rig->cfg->camera;
	struct facet_camera_caps caps;
	struct facet_camera_settings s = { .width = c->width, .height = c->height, .format = c->pixel_format,
					   .bit_depth = c->bit_depth, .exposure_us = c->exposures_us[0],
					   .gain_db = c->gain_db };
	int r = facet_camera_query(rig->cam, &caps);

	if (r == 0)
		r = check_size(rig, &caps, err);
	if (r == 0)
		r = check_exposure(rig, &caps, err);
	if (r == 0)
		r = facet_camera_configure(rig->cam, &s, err);
	if (r < 0)
		return r;
	/* The frame set must have the configured size: refuse, never crop. */
	if (s.width != c->width || s.height != c->height)
		return facet_err_set(err, -EINVAL, "camera: %s adjusted %dx%d to %dx%d; set [camera] width "
				     "and height to a size it supports", facet_camera_describe(rig->cam),
				     c->width, c->height, s.width, s.height);
	/* Samples deeper than [camera] bit_depth would exceed the frame set's
	 * range and its saturation level: refuse. Shallower ones fit, but the
	 * default saturation level would then be too high: say so. */
	if (s.bit_depth > c->bit_depth)
		return facet_err_set(err, -EINVAL, "camera: %s delivers %d-bit samples; set [camera] "
				     "bit_depth = %d (and saturation)", facet_camera_describe(rig->cam),
				     s.bit_depth, s.bit_depth);
	if (s.bit_depth < c->bit_depth)
		add_note(rig, "camera delivers %d-bit samples, [camera] bit_depth is %d: check saturation",
			 s.bit_depth, c->bit_depth);
	if (fabs(s.exposure_us - c->exposures_us[0]) > 1e-9 * c->exposures_us[0])
		add_note(rig, "exposure %g us applied as %g us", c->exposures_us[0], s.exposure_us);
	return 0;
}

int facet_rig_open(const struct facet_config *cfg, struct facet_rig **out, struct facet_err *err)
{
	struct facet_rig *rig = calloc(1, sizeof(*rig));
	int r = -ENOMEM;

	*out = NULL;
	if (!rig)
		return facet_err_set(err, -ENOMEM, "rig: out of memory");
	facet_seq_opts_default(&rig->seq);
	rig->cfg = facet_config_dup(cfg);
	if (!rig->cfg) {
		facet_err_set(err, r, "rig: out of memory");
		goto fail;
	}
	if (rig->cfg->camera.n_exposures < 1 || rig->cfg->n_lights < 1) {
		r = facet_err_set(err, -EINVAL, "rig: need at least one exposure and one light");
		goto fail;
	}
	/* Lights first: they are switched off before the camera is touched. */
	if ((r = facet_lights_open(rig->cfg, &rig->lights, err)) < 0 ||
	    (r = facet_camera_open(rig->cfg, &rig->cam, err)) < 0 ||
	    (r = configure_camera(rig, err)) < 0)
		goto fail;
	snprintf(rig->text, sizeof(rig->text), "%s; lights %s", facet_camera_describe(rig->cam),
		 facet_lights_describe(rig->lights));
	*out = rig;
	return 0;
fail:
	facet_rig_close(rig);
	return r;
}

/* ---- recording ---- */

/* Errors of a write that say the filesystem failed, not the data. */
bool facet_storage_errno(int r)
{
	return r == -ENOSPC || r == -EIO || r == -EROFS || r == -EDQUOT || r == -EFBIG;
}

void facet_storage_note(struct facet_err *err, const char *path)
{
	char dir[FACET_PATH_MAX], *slash;
	struct statvfs v;

	if (!err)
		return;
	/* The nearest existing directory: a failed write leaves none below. */
	snprintf(dir, sizeof(dir), "%s", path);
	while (statvfs(dir, &v) < 0 && (slash = strrchr(dir, '/')) && slash != dir)
		*slash = '\0';
	if (statvfs(dir, &v) < 0)
		return;
	size_t n = strlen(err->msg);
	snprintf(err->msg + n, sizeof(err->msg) - n, " (results filesystem %s: %.1f MiB free of %.1f MiB%s)",
		 dir, (double)v.f_bavail * (double)v.f_frsize / 1048576.0,
		 (double)v.f_blocks * (double)v.f_frsize / 1048576.0,
		 (v.f_flag & ST_RDONLY) ? ", read-only" : "");
}

static int frame_to_writer(void *user, const char *light_id, double exposure_us, double gain_db,
			   int64_t timestamp_ns, const struct facet_frame *f, struct facet_err *err)
{
	return facet_frameset_writer_add(user, light_id, exposure_us, gain_db, timestamp_ns, f->pixels, err);
}

/* The configuration in force, as facet_config_dump() writes it: defaults
 * included and every path absolute, so the frame set fits (and replays)
 * wherever it is moved to, and a later edit of the original file cannot
 * make the copy lie about what was used. */
static int write_config(const struct facet_config *cfg, const char *dir, struct facet_err *err)
{
	char dst[FACET_PATH_MAX + 32];
	FILE *f;
	int fd;

	snprintf(dst, sizeof(dst), "%s/%s", dir, FACET_FRAMESET_CONF);
	fd = open(dst, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
	if (fd < 0)
		return facet_err_set(err, -errno, "%s: %s", dst, strerror(errno));
	f = fdopen(fd, "w");
	if (!f) {
		close(fd);
		return facet_err_set(err, -ENOMEM, "%s: cannot write the configuration", dst);
	}
	if (facet_config_dump(cfg, f) < 0 || fflush(f) != 0 || fsync(fd) != 0) {
		fclose(f);
		return facet_err_set(err, -EIO, "%s: cannot write the configuration", dst);
	}
	return fclose(f) == 0 ? 0 : facet_err_set(err, -EIO, "%s: %s", dst, strerror(errno));
}

static int storage_fault(struct facet_rig *rig, int r)
{
	rig->fault = facet_storage_errno(r) ? FACET_ACQ_STORAGE : FACET_ACQ_OTHER;
	return r;
}

static int record_into(struct facet_rig *rig, const char *tmp, const struct facet_acq_hooks *hooks,
		       struct facet_acq_counters *c, struct facet_err *err)
{
	const struct facet_camera_cfg *cc = &rig->cfg->camera;
	struct facet_frameset_writer *w = NULL;
	struct facet_seq_sink sink = { .frame = frame_to_writer };
	int r = facet_frameset_writer_new(tmp, cc->width, cc->height, cc->bit_depth, &w, err);

	if (r < 0) {
		rig->fault = facet_storage_errno(r) ? FACET_ACQ_STORAGE : FACET_ACQ_OTHER;
		return r;
	}
	facet_frameset_writer_set_raw(w, hooks && hooks->raw_frames);
	sink.user = w;
	r = facet_sequence_run(rig->cam, rig->lights, rig->cfg, &rig->seq, &sink, hooks, c, &rig->fault, err);
	if (r == 0 && (r = facet_frameset_writer_finish(w, err)) < 0)
		rig->fault = facet_storage_errno(r) ? FACET_ACQ_STORAGE : FACET_ACQ_OTHER;
	facet_frameset_writer_free(w);
	if (r == 0 && (r = write_config(rig->cfg, tmp, err)) < 0)
		rig->fault = facet_storage_errno(r) ? FACET_ACQ_STORAGE : FACET_ACQ_OTHER;
	return r;
}

/* ---- recording straight into the merge ---- */

/* Frames kept in the frame set are PNG-encoded by a writer thread beside
 * the acquisition; the sequencer's thread only copies each frame into a
 * slot of this bounded queue (and waits when all are taken). */
#define RIG_QUEUE_SLOTS 4

struct queued_frame {
	char light[FACET_ID_MAX];
	bool dark;
	double exposure_us, gain_db;
	int64_t timestamp_ns;
	uint16_t *px;
};

struct frame_queue {
	struct facet_frameset_writer *w;
	pthread_t thread;
	bool running;
	pthread_mutex_t lock;
	pthread_cond_t cv;
	struct queued_frame slot[RIG_QUEUE_SLOTS];
	size_t head, count;            /* oldest queued, number queued */
	bool closed;                   /* no more frames: the writer drains and ends */
	int r;                         /* the writer's first error */
	struct facet_err err;
};

static void *queue_writer(void *arg)
{
	struct frame_queue *q = arg;

	pthread_mutex_lock(&q->lock);
	for (;;) {
		while (q->count == 0 && !q->closed)
			pthread_cond_wait(&q->cv, &q->lock);
		if (q->count == 0)
			break;
		struct queued_frame *f = &q->slot[q->head];
		pthread_mutex_unlock(&q->lock);
		int r = q->r < 0 ? 0 : facet_frameset_writer_add(q->w, f->dark ? NULL : f->light,
								 f->exposure_us, f->gain_db,
								 f->timestamp_ns, f->px, &q->err);
		pthread_mutex_lock(&q->lock);
		if (r < 0 && q->r == 0)
			q->r = r;
		q->head = (q->head + 1) % RIG_QUEUE_SLOTS;
		q->count--;
		pthread_cond_broadcast(&q->cv);
	}
	pthread_mutex_unlock(&q->lock);
	return NULL;
}

static int queue_start(struct frame_queue *q, struct facet_frameset_writer *w, size_t npix,
		       struct facet_err *err)
{
	memset(q, 0, sizeof(*q));
	q->w = w;
	for (int i = 0; i < RIG_QUEUE_SLOTS; i++)
		if (!(q->slot[i].px = malloc(npix * sizeof(uint16_t))))
			return facet_err_set(err, -ENOMEM, "out of memory for the frame queue");
	pthread_mutex_init(&q->lock, NULL);
	pthread_cond_init(&q->cv, NULL);
	if (pthread_create(&q->thread, NULL, queue_writer, q) != 0) {
		pthread_cond_destroy(&q->cv);
		pthread_mutex_destroy(&q->lock);
		return facet_err_set(err, -EAGAIN, "cannot start the frame writer thread");
	}
	q->running = true;
	return 0;
}

/* Copies a frame into a free slot; a writer error comes back here. */
static int queue_put(struct frame_queue *q, const char *light_id, double exposure_us,
		     double gain_db, int64_t timestamp_ns, const uint16_t *px, size_t npix,
		     struct facet_err *err)
{
	int r;

	pthread_mutex_lock(&q->lock);
	while (q->count == RIG_QUEUE_SLOTS && q->r == 0)
		pthread_cond_wait(&q->cv, &q->lock);
	if ((r = q->r) == 0) {
		struct queued_frame *f = &q->slot[(q->head + q->count) % RIG_QUEUE_SLOTS];
		snprintf(f->light, sizeof(f->light), "%s", light_id ? light_id : "");
		f->dark = !light_id;
		f->exposure_us = exposure_us;
		f->gain_db = gain_db;
		f->timestamp_ns = timestamp_ns;
		memcpy(f->px, px, npix * sizeof(uint16_t));
		q->count++;
		pthread_cond_broadcast(&q->cv);
	} else {
		*err = q->err;
	}
	pthread_mutex_unlock(&q->lock);
	return r;
}

/* Waits for the writer to drain the queue; its first error, if any. */
static int queue_stop(struct frame_queue *q, struct facet_err *err)
{
	int r = 0;

	if (q->running) {
		pthread_mutex_lock(&q->lock);
		q->closed = true;
		pthread_cond_broadcast(&q->cv);
		pthread_mutex_unlock(&q->lock);
		pthread_join(q->thread, NULL);
		pthread_cond_destroy(&q->cv);
		pthread_mutex_destroy(&q->lock);
		q->running = false;
		if ((r = q->r) < 0 && err)
			*err = q->err;
	}
	for (int i = 0; i < RIG_QUEUE_SLOTS; i++)
		free(q->slot[i].px);
	memset(q->slot, 0, sizeof(q->slot));
	return r;
}

struct merge_sink {
	const struct facet_config *cfg;
	struct facet_merger *merger;
	struct frame_queue *queue;     /* NULL: frames not kept */
	size_t npix;
};

/* The sequencer's label (light_id, exposure) decides where the frame goes. */
static int frame_to_merger(void *user, const char *light_id, double exposure_us, double gain_db,
			   int64_t timestamp_ns, const struct facet_frame *f, struct facet_err *err)
{
	struct merge_sink *ms = user;
	int j = facet_config_light_index(ms->cfg, light_id);
	int e = facet_exposure_index(ms->cfg, exposure_us), r;
	char what[FACET_ID_MAX + 64];

	if ((light_id && j < 0) || e < 0)
		return facet_err_set(err, -EINVAL, "frame of %s at %g us: not in the configuration",
				     light_id ? light_id : "dark", exposure_us);
	if (f->width != ms->cfg->camera.width || f->height != ms->cfg->camera.height)
		return facet_err_set(err, -EINVAL, "%s at %g us: frame %dx%d, configured %dx%d",
				     light_id ? light_id : "dark", exposure_us, f->width, f->height,
				     ms->cfg->camera.width, ms->cfg->camera.height);
	if (ms->queue && (r = queue_put(ms->queue, light_id, exposure_us, gain_db, timestamp_ns,
					f->pixels, ms->npix, err)) < 0)
		return r;
	snprintf(what, sizeof(what), "%s at %g us", light_id ? light_id : "dark", exposure_us);
	return facet_merger_add_u16(ms->merger, j, e, f->pixels, what, err);
}

/* The sequence into the merger and, with tmp, into a frame set there. */
static int record_merged_into(struct facet_rig *rig, struct facet_merger *merger, const char *tmp,
			      const struct facet_acq_hooks *hooks, struct facet_acq_counters *c,
			      struct facet_err *err)
{
	const struct facet_camera_cfg *cc = &rig->cfg->camera;
	struct facet_frameset_writer *w = NULL;
	struct frame_queue q = { 0 };
	struct merge_sink ms = { rig->cfg, merger, NULL, (size_t)cc->width * (size_t)cc->height };
	struct facet_seq_sink sink = { .frame = frame_to_merger, .user = &ms };
	struct facet_err qerr = { "" };
	int r = 0, rq;

	if (tmp && (r = facet_frameset_writer_new(tmp, cc->width, cc->height, cc->bit_depth, &w, err)) < 0)
		return storage_fault(rig, r);
	if (w && (r = queue_start(&q, w, ms.npix, err)) < 0) {
		queue_stop(&q, NULL);
		facet_frameset_writer_free(w);
		return storage_fault(rig, r);
	}
	ms.queue = w ? &q : NULL;
	r = facet_sequence_run(rig->cam, rig->lights, rig->cfg, &rig->seq, &sink, hooks, c, &rig->fault, err);
	rq = queue_stop(&q, &qerr);
	if (r == 0 && rq < 0) {
		*err = qerr;
		r = storage_fault(rig, rq);
	}
	if (r == 0 && w && (r = facet_frameset_writer_finish(w, err)) < 0)
		storage_fault(rig, r);
	facet_frameset_writer_free(w);
	if (r == 0 && tmp && (r = write_config(rig->cfg, tmp, err)) < 0)
		storage_fault(rig, r);
	return r;
}

/* Into dir (atomically) and/or the merger; at least one of the two. */
static int record_to(struct facet_rig *rig, struct facet_merger *merger, const char *dir,
		     const struct facet_acq_hooks *hooks, struct facet_acq_counters *counters,
		     struct facet_err *err)
{
	struct facet_acq_counters local;
	struct facet_tmpdir tmp;
	int r;

	if (!counters)
		counters = &local;
	memset(counters, 0, sizeof(*counters));
	rig->fault = FACET_ACQ_OK;
	if (!dir) {
		r = record_merged_into(rig, merger, NULL, hooks, counters, err);
	} else if ((r = facet_tmpdir_create(&tmp, dir, "record", err)) < 0) {
		storage_fault(rig, r);     /* refuses an existing dir; a missing parent is named */
	} else {
		r = merger ? record_merged_into(rig, merger, tmp.path, hooks, counters, err)
			   : record_into(rig, tmp.path, hooks, counters, err);
		if (r == 0 && (r = facet_tmpdir_commit(&tmp, err)) < 0)
			storage_fault(rig, r);
		facet_tmpdir_discard(&tmp);
	}
	if (rig->fault == FACET_ACQ_STORAGE)
		facet_storage_note(err, dir ? dir : rig->cfg->output.directory);
	return r;
}

int facet_rig_record(struct facet_rig *rig, const char *dir, const struct facet_acq_hooks *hooks,
		     struct facet_acq_counters *counters, struct facet_err *err)
{
	if (!dir)
		return facet_err_set(err, -EINVAL, "record: no directory");
	return record_to(rig, NULL, dir, hooks, counters, err);
}

int facet_rig_record_merged(struct facet_rig *rig, struct facet_merger *merger, const char *dir,
			    const struct facet_acq_hooks *hooks, struct facet_acq_counters *counters,
			    struct facet_err *err)
{
	return record_to(rig, merger, dir, hooks, counters, err);
}

int facet_rig_light(struct facet_rig *rig, int index, struct facet_err *err)
{
	int r = facet_lights_set(rig->lights, index, err);

	/* A failed switch to one LED is followed by an all-off attempt, so
	 * that at worst nothing is lit; the state stays unknown if that fails. */
	if (r < 0 && index >= 0 && facet_lights_set(rig->lights, -1, NULL) < 0)
		facet_lights_set(rig->lights, -1, NULL);
	rig->fault = r < 0 ? FACET_ACQ_LIGHTS : FACET_ACQ_OK;
	return r;
}

enum facet_acq_fault facet_rig_fault(const struct facet_rig *rig)
{
	return rig ? rig->fault : FACET_ACQ_OK;
}

int facet_rig_light_state(const struct facet_rig *rig)
{
	return facet_lights_state(rig->lights);
}

const char *facet_rig_describe(const struct facet_rig *rig)
{
	return rig ? rig->text : "none";
}

const char *facet_rig_notes(const struct facet_rig *rig)
{
	return rig ? rig->notes : "";
}

void facet_rig_set_seq_opts(struct facet_rig *rig, const struct facet_seq_opts *opts)
{
	if (opts)
		rig->seq = *opts;
	else
		facet_seq_opts_default(&rig->seq);
}

int facet_acq_counters_json(const struct facet_acq_counters *c, char *buf, size_t len)
{
	int n = snprintf(buf, len,
			 "{\"captured\": %" PRIu64 ", \"kept\": %" PRIu64 ", \"dropped\": %" PRIu64
			 ", \"stale_rejected\": %" PRIu64 ", \"incomplete\": %" PRIu64 ", \"timeouts\": %" PRIu64
			 ", \"retried\": %" PRIu64 ", \"driver\": {\"completed\": %" PRIu64 ", \"failures\": %" PRIu64
			 ", \"underruns\": %" PRIu64 ", \"missing_packets\": %" PRIu64 "}}",
			 c->captured, c->kept, c->dropped, c->stale_rejected, c->incomplete, c->timeouts,
			 c->retried, c->drv_completed, c->drv_failures, c->drv_underruns, c->drv_missing_packets);
	return n < 0 || (size_t)n >= len ? -ENOSPC : 0;
}

void facet_rig_close(struct facet_rig *rig)
{
	if (!rig)
		return;
	/* Lights off before the camera goes: close() of the lights does it. */
	facet_lights_close(rig->lights);
	facet_camera_close(rig->cam);
	facet_config_free(rig->cfg);
	free(rig);
}
