/* Sequencer + rig on the replay camera and sim lights: the recorded frame
 * set must equal its source bit for bit although the camera emulates two
 * frames of latency, dropped frames and timestamp jitter; with stale
 * rejection off the same recording must come out wrong. */
#include <errno.h>
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <signal.h>
#include <fcntl.h>
#include <glob.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmocka.h>

#include "config/config.h"
#include "core/pipeline.h"
#include "core/render.h"
#include "core/rig.h"
#include "core/sequencer.h"
#include "drivers/light.h"
#include "io/frameset.h"
#include "io/merge.h"
#include "tests/helpers/acq_fixture.h"

struct env {
	char *tmp;
	char src[4200], conf[4200], out[4200];
	struct acq_fixture fx;
};

static int setup(void **state)
{
	struct env *e = calloc(1, sizeof(*e));
	struct facet_err err;

	assert_non_null(e);
	e->tmp = acq_fixture_tmpdir();
	assert_non_null(e->tmp);
	acq_fixture_default(&e->fx);
	snprintf(e->src, sizeof(e->src), "%s/src", e->tmp);
	snprintf(e->conf, sizeof(e->conf), "%s/facet.conf", e->tmp);
	snprintf(e->out, sizeof(e->out), "%s/rec", e->tmp);
	if (acq_fixture_write_set(e->src, &e->fx, &err) < 0)
		fail_msg("fixture: %s", err.msg);
	*state = e;
	return 0;
}

static int teardown(void **state)
{
	struct env *e = *state;
	acq_fixture_rmtree(e->tmp);
	free(e->tmp);
	free(e);
	return 0;
}

/* Loads a config replaying the source with the given camera options. */
static struct facet_config *load(struct env *e, const char *opts, int settle_ms, const char *extra)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	struct facet_err err;
	char dev[4400];

	snprintf(dev, sizeof(dev), "%s%s%s", e->src, opts && *opts ? "?" : "", opts ? opts : "");
	if (acq_fixture_write_conf(e->conf, &e->fx, "replay", dev, settle_ms, extra, &err) < 0)
		fail_msg("%s", err.msg);
	if (facet_config_load(e->conf, &cfg, &errs) < 0)
		fail_msg("config: %s", errs.n ? errs.lines[0] : "?");
	facet_config_errors_free(&errs);
	return cfg;
}

static int record(struct env *e, const char *opts, const struct facet_seq_opts *so,
		  const struct facet_acq_hooks *hooks, struct facet_acq_counters *c, struct facet_err *err)
{
	struct facet_config *cfg = load(e, opts, 2, NULL);
	struct facet_rig *rig = NULL;
	int r = facet_rig_open(cfg, &rig, err);

	if (r == 0) {
		assert_int_equal(facet_sim_lights_current(), -1);
		facet_rig_set_seq_opts(rig, so);
		r = facet_rig_record(rig, e->out, hooks, c, err);
		/* Safety contract: all off after record, success or not. */
		assert_int_equal(facet_sim_lights_current(), -1);
		assert_int_equal(facet_rig_light_state(rig), -1);
	}
	facet_rig_close(rig);
	facet_config_free(cfg);
	assert_int_equal(facet_sim_lights_current(), -1);
	return r;
}

/* Rewrites the source with n lights. */
static void regen(struct env *e, int n_lights)
{
	struct facet_err err;

	acq_fixture_rmtree(e->src);
	e->fx.n_lights = n_lights;
	if (acq_fixture_write_set(e->src, &e->fx, &err) < 0)
		fail_msg("%s", err.msg);
}

/* Light switches + exposure changes of one sequence: each can leave
 * `latency` frames of the old state in the pipeline. */
static int changes(const struct acq_fixture *fx)
{
	int states = fx->n_lights + (fx->dark_frames ? 1 : 0);
	return states * fx->n_exposures - 1;
}

static void test_latency_drops_jitter_bit_exact(void **state)
{
	struct env *e = *state;
	struct facet_acq_counters c;
	struct facet_err err = { "" };
	unsigned long overlaps = facet_sim_lights_overlaps();
	char why[512] = "";
	size_t total;
	int r;

	regen(e, 16);
	r = record(e, "latency=2&drop=0.05&jitter_us=300&seed=7", NULL, NULL, &c, &err);
	if (r < 0)
		fail_msg("record: %s", err.msg);
	r = acq_fixture_compare(e->src, e->out, why, sizeof(why));
	if (r != 0)
		fail_msg("recorded set differs from source: %s", why);
	total = (size_t)(e->fx.n_lights + 1) * (size_t)e->fx.n_exposures;
	assert_int_equal(c.kept, total);
	/* Every change leaves 2 frames of the old state in flight; a drop
	 * can swallow one of them, so at least one is rejected per change. */
	assert_true(c.stale_rejected >= (uint64_t)changes(&e->fx));
	/* Upper bound: the 2 in flight per change, plus the first fresh frame
	 * after a change when the timestamp jitter (+-300 us) puts it before
	 * the settle bound it just passed (a false but harmless rejection). */
	assert_true(c.stale_rejected <= 4 * (uint64_t)changes(&e->fx));
	assert_true(c.dropped >= 1);
	assert_int_equal(c.captured, c.kept + c.stale_rejected + c.incomplete);
	assert_int_equal(facet_sim_lights_overlaps(), overlaps);
	print_message("kept %llu captured %llu dropped %llu stale %llu\n", (unsigned long long)c.kept,
		      (unsigned long long)c.captured, (unsigned long long)c.dropped,
		      (unsigned long long)c.stale_rejected);
	/* The manifest keeps the light/exposure order of the sequence. */
	assert_int_equal(acq_fixture_count_entries(e->out, "facet.conf"), 1);
	assert_int_equal(acq_fixture_count_entries(e->tmp, ".rec.tmp-"), 0);
}

/* On a physically rendered source (16 LEDs, shot and read noise): the
 * recording is bit-exact and fits to exactly the source's result. */
static void test_fit_of_recording_equals_fit_of_source(void **state)
{
	struct env *e = *state;
	const char *opts = "latency=2&drop=0.05&jitter_us=300&seed=7";
	struct facet_render_opts ro;
	struct facet_pipeline_summary a, b;
	struct facet_acq_counters c;
	struct facet_config *cfg;
	struct facet_err err = { "" };
	char why[512] = "", out_a[4300], out_b[4300];

	e->fx.n_lights = 16;
	cfg = load(e, opts, 2, NULL);
	acq_fixture_rmtree(e->src);
	facet_render_opts_defaults(&ro);
	/* The ring of LEDs sees the lobe ~19 deg off (within 2 sigma of 12),
	 * and a glossy sample (k_s = 20 k_d) makes it significant above the
	 * fit's 3% model-error floor. */
	ro.sigma_deg = 12;
	ro.noise = true;
	if (facet_render_auto_k(cfg, &ro, &ro.kd, &ro.ks, &err) < 0)
		fail_msg("render: %s", err.msg);
	ro.ks = 20 * ro.kd;
	if (facet_render_frameset(cfg, e->src, &ro, &err) < 0)
		fail_msg("render: %s", err.msg);
	if (record(e, opts, NULL, NULL, &c, &err) < 0)
		fail_msg("record: %s", err.msg);
	if (acq_fixture_compare(e->src, e->out, why, sizeof(why)) != 0)
		fail_msg("recorded set differs from the rendered source: %s", why);
	snprintf(out_a, sizeof(out_a), "%s/fit-src", e->tmp);
	snprintf(out_b, sizeof(out_b), "%s/fit-rec", e->tmp);
	memset(&a, 0, sizeof(a));
	memset(&b, 0, sizeof(b));
	if (facet_pipeline_fit(e->src, cfg, out_a, NULL, &a, &err) < 0 ||
	    facet_pipeline_fit(e->out, cfg, out_b, NULL, &b, &err) < 0)
		fail_msg("fit: %s", err.msg);
	print_message("fit: %zu of %zu pixels, sigma median %.4f deg (source) vs %.4f (recording); "
		      "dropped %llu, stale %llu\n", b.fitted, b.pixels, a.sigma_deg.median, b.sigma_deg.median,
		      (unsigned long long)c.dropped, (unsigned long long)c.stale_rejected);
	/* The toy bench (32x24, fx 100) leaves most pixels without enough
	 * usable samples; what is fitted must be right and identical. */
	assert_true(a.fitted >= 20);
	assert_true(fabs(a.sigma_deg.median - 12) < 1.5); /* the fit works at all */
	assert_int_equal(a.fitted, b.fitted);
	assert_int_equal(a.sigma_defined, b.sigma_defined);
	assert_memory_equal(&a.sigma_deg, &b.sigma_deg, sizeof(a.sigma_deg));
	assert_memory_equal(&a.kd, &b.kd, sizeof(a.kd));
	assert_memory_equal(&a.ks, &b.ks, sizeof(a.ks));
	assert_memory_equal(&a.residual_rel, &b.residual_rel, sizeof(a.residual_rel));
	facet_config_free(cfg);
}

static void test_without_stale_rejection_result_is_wrong(void **state)
{
	struct env *e = *state;
	struct facet_acq_counters c;
	struct facet_seq_opts so;
	struct facet_err err = { "" };
	char why[512] = "";
	int r;

	regen(e, 16);
	facet_seq_opts_default(&so);
	so.reject_stale = false;
	r = record(e, "latency=2&drop=0.05&jitter_us=300&seed=7", &so, NULL, &c, &err);
	if (r < 0)
		fail_msg("record: %s", err.msg);
	assert_int_equal(c.stale_rejected, 0);
	r = acq_fixture_compare(e->src, e->out, why, sizeof(why));
	assert_int_equal(r, 1);
	print_message("without rejection, as expected: %s\n", why);
}

/* Frame counting instead of timestamps, no LED state in frames. */
static void test_frame_count_path(void **state)
{
	struct env *e = *state;
	struct facet_acq_counters c;
	struct facet_err err = { "" };
	char why[512] = "";

	if (record(e, "latency=3&timestamps=0&light=0&seed=3", NULL, NULL, &c, &err) < 0)
		fail_msg("record: %s", err.msg);
	if (acq_fixture_compare(e->src, e->out, why, sizeof(why)) != 0)
		fail_msg("differs: %s", why);
	/* Exactly depth (3) frames discarded after each change and the first. */
	assert_int_equal(c.stale_rejected, 3 * (uint64_t)(changes(&e->fx) + 1));
}

/* Timestamps alone (the driver does not report the LED state). */
static void test_timestamp_path(void **state)
{
	struct env *e = *state;
	struct facet_acq_counters c;
	struct facet_err err = { "" };
	char why[512] = "";

	if (record(e, "latency=2&light=0&period_ms=1", NULL, NULL, &c, &err) < 0)
		fail_msg("record: %s", err.msg);
	if (acq_fixture_compare(e->src, e->out, why, sizeof(why)) != 0)
		fail_msg("differs: %s", why);
	assert_true(c.stale_rejected >= 2 * (uint64_t)changes(&e->fx));
}

/* Several frames per exposure: the k-th repeat of the source is the k-th
 * kept frame, drops notwithstanding. */
static void test_repeats(void **state)
{
	struct env *e = *state;
	struct facet_acq_counters c;
	struct facet_err err = { "" };
	char why[512] = "";

	acq_fixture_rmtree(e->src);
	e->fx.frames_per_exposure = 3;
	if (acq_fixture_write_set(e->src, &e->fx, &err) < 0)
		fail_msg("%s", err.msg);
	if (record(e, "latency=2&drop=0.05&seed=11", NULL, NULL, &c, &err) < 0)
		fail_msg("record: %s", err.msg);
	if (acq_fixture_compare(e->src, e->out, why, sizeof(why)) != 0)
		fail_msg("differs: %s", why);
	assert_int_equal(c.kept, 3 * 5 * 2);
}

static void test_incomplete_frames_are_retried(void **state)
{
	struct env *e = *state;
	struct facet_acq_counters c;
	struct facet_err err = { "" };
	char why[512] = "";

	if (record(e, "latency=1&incomplete=0.1&seed=5", NULL, NULL, &c, &err) < 0)
		fail_msg("record: %s", err.msg);
	if (acq_fixture_compare(e->src, e->out, why, sizeof(why)) != 0)
		fail_msg("differs: %s", why);
	assert_true(c.incomplete >= 1);
	assert_int_equal(c.retried, c.incomplete);
}

static void assert_nothing_left(struct env *e)
{
	struct stat st;
	assert_int_equal(stat(e->out, &st), -1);
	assert_int_equal(acq_fixture_count_entries(e->tmp, ".rec.tmp-"), 0);
}

static void test_stall_fails_cleanly(void **state)
{
	struct env *e = *state;
	struct facet_acq_counters c;
	struct facet_err err = { "" };
	struct timespec t0, t1;
	double s;
	int r;

	clock_gettime(CLOCK_MONOTONIC, &t0);
	r = record(e, "latency=2&stall_after=9", NULL, NULL, &c, &err);
	clock_gettime(CLOCK_MONOTONIC, &t1);
	s = (double)(t1.tv_sec - t0.tv_sec) + (double)(t1.tv_nsec - t0.tv_nsec) * 1e-9;
	assert_int_equal(r, -ETIMEDOUT);
	print_message("stalled: %s (%.2f s)\n", err.msg, s);
	assert_non_null(strstr(err.msg, "4 timeouts in a row"));
	/* max_retries (3) + 1 timeouts of 200 ms (+ exposure): ~1 s, not a hang. */
	assert_true(s < 3.0);
	assert_int_equal(c.timeouts, 4);
	assert_nothing_left(e);
}

static int abort_after_three(size_t done, size_t total, void *user)
{
	(void)total;
	(void)user;
	return done >= 3;
}

static void test_abort_by_progress(void **state)
{
	struct env *e = *state;
	struct facet_acq_hooks hooks = { .progress = abort_after_three };
	struct facet_acq_counters c;
	struct facet_err err = { "" };

	assert_int_equal(record(e, "latency=2", NULL, &hooks, &c, &err), -ECANCELED);
	assert_int_equal(c.kept, 3);
	assert_nothing_left(e);
}

static void test_abort_flag(void **state)
{
	struct env *e = *state;
	static atomic_int flag = 1;
	struct facet_acq_hooks hooks = { .abort = &flag };
	struct facet_acq_counters c;
	struct facet_err err = { "" };

	assert_int_equal(record(e, "", NULL, &hooks, &c, &err), -ECANCELED);
	assert_string_equal(err.msg, "interrupted");
	assert_nothing_left(e);
}

/* ---- recording straight into the merge ---- */

/* facet_rig_record_merged into a merger (mask: every third pixel, or
 * NULL); dir as for the call. LEDs off afterwards, whatever happened. */
static int record_merged(struct env *e, const char *opts, const char *dir, bool masked,
			 const struct facet_acq_hooks *hooks, struct facet_signals **sig,
			 struct facet_err *err)
{
	struct facet_config *cfg = load(e, opts, 2, NULL);
	struct facet_rig *rig = NULL;
	struct facet_merger *m = NULL;
	size_t npix = (size_t)e->fx.width * (size_t)e->fx.height;
	uint8_t *mask = malloc(npix);
	int r;

	for (size_t p = 0; p < npix; p++)
		mask[p] = p % 3 == 0;
	*sig = NULL;
	r = facet_merger_new(cfg, "recording", e->fx.width, e->fx.height, e->fx.bit_depth,
			     masked ? mask : NULL, &m, err);
	if (r == 0)
		r = facet_rig_open(cfg, &rig, err);
	if (r == 0) {
		r = facet_rig_record_merged(rig, m, dir, hooks, NULL, err);
		assert_int_equal(facet_sim_lights_current(), -1);
		assert_int_equal(facet_rig_light_state(rig), -1);
	}
	if (r == 0)
		r = facet_merger_finish(m, sig, err);
	facet_merger_free(m);
	facet_rig_close(rig);
	facet_config_free(cfg);
	free(mask);
	assert_int_equal(facet_sim_lights_current(), -1);
	return r;
}

static struct facet_signals *merge_source(struct env *e)
{
	struct facet_config *cfg = load(e, NULL, 2, NULL);
	struct facet_frameset *fs = NULL;
	struct facet_signals *s = NULL;
	struct facet_err err = { "" };

	if (facet_frameset_read(e->src, &fs, &err) < 0 ||
	    facet_merge_frameset(fs, cfg, &s, NULL, NULL, &err) < 0)
		fail_msg("merge: %s", err.msg);
	facet_frameset_free(fs);
	facet_config_free(cfg);
	return s;
}

/* Sample (j, p) of got (masked or not) bit-identical to the full merge. */
static void assert_signals_equal(const struct facet_signals *full, const struct facet_signals *got)
{
	size_t checked = 0;

	assert_int_equal(full->n_lights, got->n_lights);
	for (size_t p = 0, q = 0; p < full->npix; p++) {
		if (got->pix && (q >= got->stride || got->pix[q] != p))
			continue;
		size_t c = got->pix ? q++ : p, st = facet_signals_plane(got), fp = facet_signals_plane(full);
		for (int j = 0; j < full->n_lights; j++) {
			assert_int_equal(full->used[(size_t)j * fp + p], got->used[(size_t)j * st + c]);
			assert_memory_equal(&full->S[(size_t)j * fp + p], &got->S[(size_t)j * st + c],
					    sizeof(float));
		}
		checked++;
	}
	assert_true(checked >= full->npix / 3);
	assert_true(full->read_var_dn2 == got->read_var_dn2);
}

/* Through an emulated camera that delivers late, drops and jitters: the
 * sequencer's labels route every frame; the merge equals the source's. */
static void test_record_merged_equals_source(void **state)
{
	struct env *e = *state;
	const char *opts = "latency=2&drop=0.05&jitter_us=300&seed=7";
	struct facet_signals *full, *s;
	struct facet_err err = { "" };
	char why[512] = "";
	struct stat st;

	regen(e, 8);
	full = merge_source(e);
	/* save_frames = false: nothing written anywhere. */
	if (record_merged(e, opts, NULL, true, NULL, &s, &err) < 0)
		fail_msg("record: %s", err.msg);
	assert_non_null(s->pix);
	assert_signals_equal(full, s);
	facet_signals_free(s);
	assert_int_equal(stat(e->out, &st), -1);
	assert_int_equal(acq_fixture_count_entries(e->tmp, ".rec.tmp-"), 0);
	/* save_frames = true: the writer thread keeps the same frames. */
	if (record_merged(e, opts, e->out, false, NULL, &s, &err) < 0)
		fail_msg("record: %s", err.msg);
	assert_signals_equal(full, s);
	facet_signals_free(s);
	if (acq_fixture_compare(e->src, e->out, why, sizeof(why)) != 0)
		fail_msg("kept frame set differs from the source: %s", why);
	assert_int_equal(acq_fixture_count_entries(e->out, "facet.conf"), 1);
	facet_signals_free(full);
}

static void test_record_merged_abort_leaves_nothing(void **state)
{
	struct env *e = *state;
	struct facet_acq_hooks hooks = { .progress = abort_after_three };
	struct facet_signals *s = (void *)1;
	struct facet_err err = { "" };

	assert_int_equal(record_merged(e, "latency=2", e->out, false, &hooks, &s, &err), -ECANCELED);
	assert_null(s);
	assert_nothing_left(e);
	assert_int_equal(record_merged(e, "latency=2", NULL, true, &hooks, &s, &err), -ECANCELED);
	assert_nothing_left(e);
}

static void test_existing_target_refused(void **state)
{
	struct env *e = *state;
	struct facet_acq_counters c;
	struct facet_err err = { "" };

	assert_int_equal(mkdir(e->out, 0755), 0);
	assert_int_equal(record(e, "", NULL, NULL, &c, &err), -EEXIST);
	assert_non_null(strstr(err.msg, "already exists"));
	rmdir(e->out);
}

static void test_bad_replay_option(void **state)
{
	struct env *e = *state;
	struct facet_config *cfg = load(e, "latency=two", 0, NULL);
	struct facet_rig *rig = NULL;
	struct facet_err err = { "" };

	assert_int_equal(facet_rig_open(cfg, &rig, &err), -EINVAL);
	assert_null(rig);
	assert_non_null(strstr(err.msg, "latency=two"));
	facet_config_free(cfg);
	cfg = load(e, "lag=2", 0, NULL);
	assert_int_equal(facet_rig_open(cfg, &rig, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "unknown replay option 'lag'"));
	facet_config_free(cfg);
}

static void test_counters_json(void **state)
{
	struct facet_acq_counters c = { .captured = 12, .kept = 10, .dropped = 1, .stale_rejected = 2,
					.drv_missing_packets = 5 };
	char buf[512], small[16];

	(void)state;
	assert_int_equal(facet_acq_counters_json(&c, buf, sizeof(buf)), 0);
	assert_non_null(strstr(buf, "\"captured\": 12, \"kept\": 10, \"dropped\": 1, \"stale_rejected\": 2"));
	assert_non_null(strstr(buf, "\"missing_packets\": 5}}"));
	assert_int_equal(facet_acq_counters_json(&c, small, sizeof(small)), -ENOSPC);
}

/* Alignment light: one on, then off; the rig reports it. */
static void test_alignment_light(void **state)
{
	struct env *e = *state;
	struct facet_config *cfg = load(e, "", 0, NULL);
	struct facet_rig *rig = NULL;
	struct facet_err err = { "" };

	assert_int_equal(facet_rig_open(cfg, &rig, &err), 0);
	assert_int_equal(facet_rig_light(rig, 2, &err), 0);
	assert_int_equal(facet_sim_lights_current(), 2);
	assert_int_equal(facet_rig_light_state(rig), 2);
	assert_int_equal(facet_rig_light(rig, 4, &err), -EINVAL);
	assert_non_null(strstr(facet_rig_describe(rig), "replay (frame set "));
	facet_rig_close(rig);   /* closes with the light on: must switch off */
	assert_int_equal(facet_sim_lights_current(), -1);
	facet_config_free(cfg);
}

/* ---- facet record, the command ---- */

static const char *facet_bin(char *buf, size_t len)
{
	const char *b = getenv("FACET_BUILD");

	snprintf(buf, len, "%s/facet", b && *b ? b : "build");
	return access(buf, X_OK) == 0 ? buf : NULL;
}

static bool log_contains(const char *log, const char *text)
{
	char buf[8192] = "";
	FILE *f = fopen(log, "re");
	size_t n;

	if (!f)
		return false;
	n = fread(buf, 1, sizeof(buf) - 1, f);
	buf[n] = '\0';
	fclose(f);
	return strstr(buf, text) != NULL;
}

/* Runs facet with args, stdout+stderr into log; SIGINT sig_ms after its
 * recording started (0 = never). Returns the exit status, or 128 + signal. */
static int run_facet(const char *bin, char *const args[], const char *log, int sig_ms)
{
	pid_t pid = fork();
	int st = 0;

	assert_true(pid >= 0);
	if (pid == 0) {
		int fd = open(log, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
		if (fd < 0 || dup2(fd, 1) < 0 || dup2(fd, 2) < 0)
			_exit(127);
		execv(bin, args);
		_exit(127);
	}
	if (sig_ms > 0) {
		struct timespec ts = { .tv_sec = sig_ms / 1000, .tv_nsec = (long)(sig_ms % 1000) * 1000000 };
		struct timespec tick = { 0, 10000000 };
		/* From the first progress line on: the recording is under way
		 * (a loaded machine may take longer than sig_ms to start). */
		for (int i = 0; i < 1000 && !log_contains(log, "facet record: record"); i++)
			nanosleep(&tick, NULL);
		nanosleep(&ts, NULL);
		kill(pid, SIGINT);
	}
	assert_int_equal(waitpid(pid, &st, 0), pid);
	return WIFEXITED(st) ? WEXITSTATUS(st) : 128 + WTERMSIG(st);
}

static bool log_has(const char *log, const char *text)
{
	char buf[8192] = "";
	FILE *f;
	size_t n;

	if (log_contains(log, text))
		return true;
	if ((f = fopen(log, "re"))) {
		n = fread(buf, 1, sizeof(buf) - 1, f);
		buf[n] = '\0';
		fclose(f);
	}
	print_message("log %s: %s\n", log, buf);
	return false;
}

static void test_cli_record(void **state)
{
	struct env *e = *state;
	char bin[4200], log[4300], res[4400];
	struct facet_config *cfg;
	struct stat st;

	if (!facet_bin(bin, sizeof(bin))) {
		print_message("no facet binary in $FACET_BUILD\n");
		skip();
	}
	snprintf(log, sizeof(log), "%s/log", e->tmp);
	cfg = load(e, "latency=2", 2, NULL);    /* writes e->conf */
	facet_config_free(cfg);
	char *rec[] = { "facet", "record", "-c", e->conf, "-o", e->out, "--fit", NULL };
	assert_int_equal(run_facet(bin, rec, log, 0), 0);
	assert_true(log_has(log, "recorded 10 frames into"));
	snprintf(res, sizeof(res), "%s/result/report.json", e->out);
	assert_int_equal(stat(res, &st), 0);
	/* Again into the same directory: refused, nothing touched. */
	assert_int_equal(run_facet(bin, rec, log, 0), 1);
	assert_true(log_has(log, "already exists"));
	char *usage[] = { "facet", "record", "-c", e->conf, NULL };
	assert_int_equal(run_facet(bin, usage, log, 0), 2);
	assert_true(log_has(log, "facet record: -o DIR is required (usage: 'facet record --help')"));
}

static void test_cli_record_interrupted(void **state)
{
	struct env *e = *state;
	char bin[4200], log[4300];
	struct facet_config *cfg;

	if (!facet_bin(bin, sizeof(bin))) {
		print_message("no facet binary in $FACET_BUILD\n");
		skip();
	}
	snprintf(log, sizeof(log), "%s/log", e->tmp);
	/* 100 ms per frame: the recording takes over 2 s; SIGINT 0.6 s into it. */
	cfg = load(e, "latency=2&period_ms=100", 2, NULL);
	facet_config_free(cfg);
	char *rec[] = { "facet", "record", "-c", e->conf, "-o", e->out, NULL };
	assert_int_equal(run_facet(bin, rec, log, 600), 5);   /* aborted (SPEC §7) */
	assert_true(log_has(log, "facet record: interrupted"));
	assert_nothing_left(e);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test_setup_teardown(test_latency_drops_jitter_bit_exact, setup, teardown),
		cmocka_unit_test_setup_teardown(test_fit_of_recording_equals_fit_of_source, setup, teardown),
		cmocka_unit_test_setup_teardown(test_without_stale_rejection_result_is_wrong, setup, teardown),
		cmocka_unit_test_setup_teardown(test_frame_count_path, setup, teardown),
		cmocka_unit_test_setup_teardown(test_timestamp_path, setup, teardown),
		cmocka_unit_test_setup_teardown(test_repeats, setup, teardown),
		cmocka_unit_test_setup_teardown(test_incomplete_frames_are_retried, setup, teardown),
		cmocka_unit_test_setup_teardown(test_stall_fails_cleanly, setup, teardown),
		cmocka_unit_test_setup_teardown(test_abort_by_progress, setup, teardown),
		cmocka_unit_test_setup_teardown(test_abort_flag, setup, teardown),
		cmocka_unit_test_setup_teardown(test_record_merged_equals_source, setup, teardown),
		cmocka_unit_test_setup_teardown(test_record_merged_abort_leaves_nothing, setup, teardown),
		cmocka_unit_test_setup_teardown(test_existing_target_refused, setup, teardown),
		cmocka_unit_test_setup_teardown(test_bad_replay_option, setup, teardown),
		cmocka_unit_test(test_counters_json),
		cmocka_unit_test_setup_teardown(test_alignment_light, setup, teardown),
		cmocka_unit_test_setup_teardown(test_cli_record, setup, teardown),
		cmocka_unit_test_setup_teardown(test_cli_record_interrupted, setup, teardown),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
