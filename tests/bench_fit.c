/* make bench: fit throughput and peak memory.
 *
 * usage: bench_fit CONFIG WORKDIR
 *
 * 1. renders CONFIG (640x480, 40 LEDs x 2 exposures + darks; regions of
 *    sigma 3/6/10/16 deg, noise) into WORKDIR/set, in a child process;
 * 2. fits it through the whole pipeline (read, merge, fit, write) in a
 *    fresh child whose peak RSS is measured (wait4), planar and with
 *    fit_normals = true;
 * 3. dumps the merged signals, weights and per-pixel geometry of a subset
 *    of pixels for the numpy reference (tests/ref/fit_numpy.py), with the
 *    C fit's sigma for those pixels, so the two can be compared on the same
 *    data.
 * 4. peak RSS with a 5% disc mask, at 640x480 and on a 2448x2048 (5 Mpx)
 *    set of the same bench at finer pixels (rendered once into WORKDIR/big,
 *    reused while a set of that size is there), against the masked
 *    samples + two frames (16-bit): whole process, above the start-up
 *    and above a 1-pixel mask (docs/architecture.md, "Memory of a fit").
 * Prints "bench: ..." lines; scripts/bench.sh adds the numpy comparison.
 *
 * usage: bench_fit --dump-all CONFIG SET RESULT OUT
 *    dumps every pixel of the frame set SET (fitted into RESULT) in the
 *    same format, for the whole-process comparison of scripts/bench.sh. */
#include <errno.h>
#include <math.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include "config/config.h"
#include "common/clock.h"
#include "common/fsutil.h"
#include "common/hugemem.h"
#include "core/pipeline.h"
#include "core/render.h"
#include "io/frameset.h"
#include "io/image.h"
#include "io/merge.h"
#include "core/fit_setup.h"
#include "model/fit.h"
#include "model/geometry.h"
#include "model/reflectance.h"

#define SUBSET 20000

static struct facet_config *load_cfg(const char *path)
{
	struct facet_config *cfg = NULL;
	struct facet_config_errors errs = { 0 };
	if (facet_config_load(path, &cfg, &errs) < 0) {
		for (size_t i = 0; i < errs.n; i++)
			fprintf(stderr, "bench: %s\n", errs.lines[i]);
		facet_config_errors_free(&errs);
		return NULL;
	}
	facet_config_errors_free(&errs);
	return cfg;
}

/* The bench's surface and noise: k_d, k_s, shot + read noise, ambient. */
static void bench_render_opts(struct facet_render_opts *ro, uint64_t seed)
{
	facet_render_opts_defaults(ro);
	ro->kd = 400000;
	ro->ks = 8000000;
	ro->noise = true;
	ro->ambient_dn = 40;
	ro->seed = seed;
}

static int render_child(const char *conf, const char *set)
{
	struct facet_config *cfg = load_cfg(conf);
	struct facet_render_opts ro;
	struct facet_err err = { "" };
	static const double regions[] = { 3, 6, 10, 16 };
	if (!cfg)
		return 1;
	bench_render_opts(&ro, 7);
	ro.region_sigma_deg = regions;
	ro.n_regions = 4;
	ro.write_truth = true;
	if (facet_render_frameset(cfg, set, &ro, &err) < 0) {
		fprintf(stderr, "bench: render: %s\n", err.msg);
		return 1;
	}
	facet_config_free(cfg);
	return 0;
}

static int fit_child(const char *conf, const char *set, const char *out, bool normals,
		     const char *mask, int wfd)
{
	struct facet_config *cfg = load_cfg(conf);
	struct facet_pipeline_summary sum;
	struct facet_err err = { "" };
	if (!cfg)
		return 1;
	cfg->fit.fit_normals = normals;
	if (mask)
		snprintf(cfg->sample.mask, sizeof(cfg->sample.mask), "%s", mask);
	if (facet_pipeline_fit(set, cfg, out, NULL, &sum, &err) < 0) {
		fprintf(stderr, "bench: fit: %s\n", err.msg);
		return 1;
	}
	if (write(wfd, &sum, sizeof(sum)) != (ssize_t)sizeof(sum))
		return 1;
	facet_config_free(cfg);
	return 0;
}

/* Runs fn in a child; returns its peak RSS in KiB (or -1) and, when cpu_s
 * is not NULL, its CPU time (user + system, all threads) in seconds: on a
 * loaded machine that is the fairer comparison of two fits. */
static long run_child(int (*fn)(void *), void *arg, double *cpu_s)
{
	struct rusage ru;
	int status;
	pid_t pid = fork();
	if (pid < 0)
		return -1;
	if (pid == 0)
		_exit(fn(arg));
	if (wait4(pid, &status, 0, &ru) < 0 || !WIFEXITED(status) || WEXITSTATUS(status) != 0)
		return -1;
	if (cpu_s)
		*cpu_s = (double)ru.ru_utime.tv_sec + 1e-6 * (double)ru.ru_utime.tv_usec +
			 (double)ru.ru_stime.tv_sec + 1e-6 * (double)ru.ru_stime.tv_usec;
	return ru.ru_maxrss;
}

struct fit_args {
	const char *conf, *set, *out;
	bool normals;
	int wfd;
};

static const char *fit_mask;   /* [sample] mask of the next fit child, or NULL */

static int fit_thunk(void *p)
{
	struct fit_args *a = p;
	return fit_child(a->conf, a->set, a->out, a->normals, fit_mask, a->wfd);
}

struct render_args {
	const char *conf, *set;
};

static int render_thunk(void *p)
{
	struct render_args *a = p;
	return render_child(a->conf, a->set);
}

static int bench_fit(const char *conf, const char *set, const char *out, bool normals,
		     size_t decoded_bytes)
{
	int fds[2];
	struct facet_pipeline_summary sum;
	if (pipe(fds) < 0)
		return -1;
	struct fit_args fa = { conf, set, out, normals, fds[1] };
	double cpu = 0;
	long rss = run_child(fit_thunk, &fa, &cpu);
	close(fds[1]);
	ssize_t n = read(fds[0], &sum, sizeof(sum));
	close(fds[0]);
	if (rss < 0 || n != (ssize_t)sizeof(sum))
		return -1;
	printf("bench: %-8s %zu pixels fitted in %.3f s: %.0f pixel fits/s (merge %.3f s); "
	       "sigma median %.3f deg\n",
	       normals ? "normals" : "planar", sum.pixels, sum.fit_seconds,
	       (double)sum.pixels / sum.fit_seconds, sum.merge_seconds, sum.sigma_deg.median);
	printf("bench: %-8s CPU time of the whole fit process (decode, merge, fit, outputs) %.2f s\n",
	       normals ? "normals" : "planar", cpu);
	printf("bench: %-8s peak RSS of the whole fit process %.1f MiB = %.2f x the decoded samples (%.1f MiB as 16-bit)\n",
	       normals ? "normals" : "planar", (double)rss / 1024.0, (double)rss * 1024.0 / (double)decoded_bytes,
	       (double)decoded_bytes / 1048576.0);
	return 0;
}

/* Writes WORKDIR/numpy.bin: header, lights, then per subset pixel
 * P(3) v(3) cam S(n) w(n) sigma_c. Weights are computed exactly as the C
 * fit does (noise model of model/fit_types.h plus the [fit] model_error
 * floor); unusable samples have w = 0. all: every pixel in order instead
 * of SUBSET random ones. */
static int dump_subset(const char *conf, const char *set, const char *result, const char *path,
		       bool all)
{
	struct facet_config *cfg = load_cfg(conf);
	struct facet_frameset *fs = NULL;
	struct facet_signals *sig = NULL;
	struct facet_err err = { "" };
	struct facet_camera_model cam;
	char sp[4200];
	FILE *f;

	if (!cfg || facet_frameset_read(set, &fs, &err) < 0 ||
	    facet_merge_frameset(fs, cfg, &sig, NULL, NULL, &err) < 0 ||
	    facet_camera_from_config(&cfg->camera, &cam) < 0) {
		fprintf(stderr, "bench: dump: %s\n", err.msg);
		return -1;
	}
	if ((size_t)snprintf(sp, sizeof(sp), "%s/sigma_alpha.tiff", result) >= sizeof(sp))
		return -1;
	struct facet_image simg;
	/* A map: NaN where a pixel has no sigma (the reference skips those). */
	if (facet_map_read(sp, &simg, &err) < 0 || simg.channels != 1) {
		fprintf(stderr, "bench: %s\n", err.msg);
		return -1;
	}
	f = fopen(path, "wb");
	if (!f)
		return -1;
	size_t n = all ? sig->npix : SUBSET;
	double hdr[8] = { (double)cfg->n_lights, (double)n, cfg->sample.refractive_index, cfg->sample.extinction,
			  cfg->fit.sigma_min_deg * FACET_DEG, cfg->fit.sigma_max_deg * FACET_DEG, 0, 0 };
	fwrite(hdr, sizeof(double), 8, f);
	for (int j = 0; j < cfg->n_lights; j++) {
		struct facet_light_model lm;
		facet_light_from_config(&cfg->lights[j], &lm);
		double row[4] = { lm.pos[0], lm.pos[1], lm.pos[2], lm.J };
		fwrite(row, sizeof(double), 4, f);
	}
	srand(3);
	double *rec = malloc(sizeof(double) * (size_t)(7 + 2 * cfg->n_lights + 1));
	for (size_t i = 0; i < n; i++) {
		size_t pix = all ? i : (size_t)rand() % sig->npix;
		struct facet_pixel_geom g;
		facet_camera_pixel(&cam, (double)(pix % (size_t)sig->width),
				   (double)(pix / (size_t)sig->width), &g);
		memcpy(rec, g.P, 3 * sizeof(double));
		memcpy(rec + 3, g.v, 3 * sizeof(double));
		rec[6] = g.cam;
		for (int j = 0; j < cfg->n_lights; j++) {
			size_t idx = (size_t)j * facet_signals_plane(sig) + pix;
			uint8_t used = sig->used[idx];
			double S = sig->S[idx], T = 0, var;
			int N = __builtin_popcount(used) * sig->frames_per_exposure;
			for (int e = 0; e < sig->n_exposures; e++)
				if (used & (1u << e))
					T += sig->exposure_s[e];
			T *= sig->frames_per_exposure;
			var = used ? (fmax(S, 0) * T / sig->electrons_per_dn + N * sig->read_var_dn2) / (T * T) +
					     pow(cfg->fit.model_error * fmax(S, 0), 2) : 0;
			rec[7 + j] = used && isfinite(S) ? S : 0;
			rec[7 + cfg->n_lights + j] = used && isfinite(S) && var > 0 ? 1.0 / var : 0;
		}
		rec[7 + 2 * cfg->n_lights] = ((float *)simg.data)[pix];
		fwrite(rec, sizeof(double), (size_t)(7 + 2 * cfg->n_lights + 1), f);
	}
	free(rec);
	fclose(f);
	facet_image_free(&simg);
	facet_signals_free(sig);
	facet_frameset_free(fs);
	facet_config_free(cfg);
	return 0;
}

/* Peak RSS of a planar fit with a disc mask of 5% of the frame, against
 * what the merge must hold: the masked samples of every frame plus two
 * frames (16-bit); also above the RSS of a child that does nothing (the
 * libraries and the bench itself). */
static int idle_thunk(void *p)
{
	(void)p;
	return 0;
}

/* A w x h mask PNG: a centred disc of frac of the frame (frac 0: the one
 * centre pixel). Returns the pixels set, 0 on failure. */
static size_t write_disc_mask(const char *path, int w, int h, double frac)
{
	size_t npix = (size_t)w * (size_t)h, on = 0;
	uint8_t *px = calloc(npix, 1);
	double r2 = frac * (double)npix / M_PI;
	struct facet_err err = { "" };

	if (!px)
		return 0;
	for (size_t p = 0; frac > 0 && p < npix; p++) {
		double dx = (double)(p % (size_t)w) - w / 2.0, dy = (double)(p / (size_t)w) - h / 2.0;
		px[p] = dx * dx + dy * dy <= r2 ? 255 : 0;
	}
	if (frac <= 0)
		px[(size_t)(h / 2) * (size_t)w + (size_t)(w / 2)] = 255;
	for (size_t p = 0; p < npix; p++)
		on += px[p] != 0;
	struct facet_image img = { .width = w, .height = h, .channels = 1, .type = FACET_SAMPLE_U8, .data = px };
	int r = facet_image_write_png(path, &img, &err);
	free(px);
	return r < 0 ? 0 : on;
}

/* Peak RSS (KiB) of a planar pipeline fit of set with the configuration
 * conf and [sample] mask (NULL: the configuration's), or -1. */
static long masked_fit_rss(const char *conf, const char *set, const char *out, const char *mask)
{
	struct facet_pipeline_summary sum;
	int fds[2];

	if (pipe(fds) < 0)
		return -1;
	facet_rmtree(out);
	struct fit_args fa = { conf, set, out, false, fds[1] };
	fit_mask = mask;
	long rss = run_child(fit_thunk, &fa, NULL);
	fit_mask = NULL;
	close(fds[1]);
	ssize_t n = read(fds[0], &sum, sizeof(sum));
	close(fds[0]);
	return n == (ssize_t)sizeof(sum) ? rss : -1;
}

/* label: "masked" (640x480) or "masked5M"; start_kib: the start-up RSS
 * (startup_rss). */
static int bench_masked(const char *label, const char *conf, const char *set, const char *work,
			int w, int h, size_t n_frames, long start_kib)
{
	char mask[4200], mask1[4200], out[4200];
	size_t npix = (size_t)w * (size_t)h, on;

	if (snprintf(mask, sizeof(mask), "%s/mask5.png", work) < 0 ||
	    snprintf(mask1, sizeof(mask1), "%s/mask1px.png", work) < 0 ||
	    snprintf(out, sizeof(out), "%s/masked", work) < 0)
		return -1;
	if (!(on = write_disc_mask(mask, w, h, 0.05)) || !write_disc_mask(mask1, w, h, 0))
		return -1;
	long base = run_child(idle_thunk, NULL, NULL), rss = masked_fit_rss(conf, set, out, mask);
	long rss1 = masked_fit_rss(conf, set, out, mask1);
	if (rss < 0 || rss1 < 0 || base < 0)
		return -1;
	double need = (double)(n_frames * on * 2 + 2 * npix * 2);
	printf("bench: %-8s %dx%d, %zu pixels (%.1f%% mask): peak RSS %.1f MiB = %.2f x (the masked "
	       "samples + two frames, %.1f MiB as 16-bit); %.1f MiB above an idle child (%.1f MiB) = %.2f x\n",
	       label, w, h, on, 100.0 * (double)on / (double)npix, (double)rss / 1024.0,
	       (double)rss * 1024.0 / need, need / 1048576.0, (double)(rss - base) / 1024.0,
	       (double)base / 1024.0, (double)(rss - base) * 1024.0 / need);
	printf("bench: %-8s %.1f MiB above the start-up (%.1f MiB: the same fit of a 64x48 set) = %.2f x; "
	       "%.1f MiB above the same frames with a 1-pixel mask (%.1f MiB) = %.2f x\n",
	       label, (double)(rss - start_kib) / 1024.0, (double)start_kib / 1024.0,
	       (double)(rss - start_kib) * 1024.0 / need, (double)(rss - rss1) / 1024.0,
	       (double)rss1 / 1024.0, (double)(rss - rss1) * 1024.0 / need);
	return 0;
}

/* conf's bench at another resolution (same geometry: the focal length in
 * pixels scales with the width), rendered into dir/set. */
struct scaled_args {
	const char *conf, *dir;
	int w, h;
};

static int render_scaled_child(void *p)
{
	struct scaled_args *a = p;
	struct facet_config *cfg = load_cfg(a->conf);
	struct facet_render_opts ro;
	struct facet_err err = { "" };
	char set[4300];

	if (!cfg || snprintf(set, sizeof(set), "%s/set", a->dir) < 0)
		return 1;
	double k = (double)a->w / cfg->camera.width;
	cfg->camera.fx *= k;
	cfg->camera.fy *= k;
	cfg->camera.width = a->w;
	cfg->camera.height = a->h;
	cfg->camera.cx = (a->w - 1) / 2.0;
	cfg->camera.cy = (a->h - 1) / 2.0;
	bench_render_opts(&ro, 11);
	ro.sigma_deg = 6;
	facet_rmtree(set);
	if (facet_render_frameset(cfg, set, &ro, &err) < 0) {
		fprintf(stderr, "bench: render %dx%d: %s\n", a->w, a->h, err.msg);
		return 1;
	}
	facet_config_free(cfg);
	return 0;
}

/* Renders dir/set unless a set of that size is already there (the 5 Mpx
 * render takes a while: kept and reused); *n_frames gets its frames. */
static int scaled_set(const char *conf, const char *dir, int w, int h, size_t *n_frames)
{
	struct scaled_args a = { conf, dir, w, h };
	struct facet_frameset *fs = NULL;
	struct facet_err err = { "" };
	char set[4300];

	if (snprintf(set, sizeof(set), "%s/set", dir) < 0)
		return -1;
	mkdir(dir, 0755);
	if (facet_frameset_read(set, &fs, &err) == 0 && fs->width == w && fs->height == h) {
		*n_frames = fs->n_frames;
		facet_frameset_free(fs);
		return 0;
	}
	facet_frameset_free(fs);
	fs = NULL;
	double t0 = (double)facet_mono_ns();
	if (run_child(render_scaled_child, &a, NULL) < 0 || facet_frameset_read(set, &fs, &err) < 0)
		return -1;
	if ((size_t)w * (size_t)h > 1000000)
		printf("bench: rendered the %dx%d set once in %.0f s (kept in %s)\n", w, h,
		       1e-9 * ((double)facet_mono_ns() - t0), dir);
	*n_frames = fs->n_frames;
	facet_frameset_free(fs);
	return 0;
}

/* The start-up RSS: the same pipeline on a 64x48 set of the bench (every
 * library page a fit touches, next to no data); -1 on failure. */
static long startup_rss(const char *conf, const char *work)
{
	char tiny[4200], set[4300], tconf[4400], out[4300];
	size_t n;

	if (snprintf(tiny, sizeof(tiny), "%s/tiny", work) < 0 || scaled_set(conf, tiny, 64, 48, &n) < 0)
		return -1;
	snprintf(set, sizeof(set), "%s/set", tiny);
	snprintf(tconf, sizeof(tconf), "%s/facet.conf", set);
	snprintf(out, sizeof(out), "%s/out", tiny);
	return masked_fit_rss(tconf, set, out, NULL);
}

/* The 5 Mpx masked case, where the data and not the libraries dominate. */
static int bench_masked_big(const char *conf, const char *work, long start)
{
	char big[4200], set[4300], bconf[4400];
	size_t n;

	if (snprintf(big, sizeof(big), "%s/big", work) < 0 || scaled_set(conf, big, 2448, 2048, &n) < 0)
		return -1;
	snprintf(set, sizeof(set), "%s/set", big);
	snprintf(bconf, sizeof(bconf), "%s/facet.conf", set);
	return bench_masked("masked5M", bconf, set, big, 2448, 2048, n, start);
}

int main(int argc, char **argv)
{
	char set[4200], out1[4200], out2[4200], dump[4200];
	struct facet_frameset *fs = NULL;
	struct facet_err err = { "" };

	facet_malloc_policy();       /* the allocator of facet and facetd (hugemem.h) */
	if (argc == 6 && !strcmp(argv[1], "--dump-all"))
		return dump_subset(argv[2], argv[3], argv[4], argv[5], true) < 0 ? 1 : 0;
	if (argc != 3) {
		fprintf(stderr, "usage: bench_fit CONFIG WORKDIR\n");
		return 2;
	}
	if (strlen(argv[2]) > 4000)
		return 2;
	if (snprintf(set, sizeof(set), "%s/set", argv[2]) < 0 ||
	    snprintf(out1, sizeof(out1), "%s/planar", argv[2]) < 0 ||
	    snprintf(out2, sizeof(out2), "%s/normals", argv[2]) < 0 ||
	    snprintf(dump, sizeof(dump), "%s/numpy.bin", argv[2]) < 0)
		return 2;
	mkdir(argv[2], 0755);
	facet_rmtree(set);
	facet_rmtree(out1);
	facet_rmtree(out2);
	struct render_args ra = { argv[1], set };
	if (run_child(render_thunk, &ra, NULL) < 0) {
		fprintf(stderr, "bench: rendering failed\n");
		return 1;
	}
	if (facet_frameset_read(set, &fs, &err) < 0) {
		fprintf(stderr, "bench: %s\n", err.msg);
		return 1;
	}
	size_t decoded = fs->n_frames * (size_t)fs->width * (size_t)fs->height * 2;
	int w = fs->width, h = fs->height;
	size_t n_frames = fs->n_frames;
	printf("bench: frame set %dx%d, %zu frames (%s)\n", fs->width, fs->height, fs->n_frames, argv[1]);
	facet_frameset_free(fs);
	if (bench_fit(argv[1], set, out1, false, decoded) < 0 ||
	    bench_fit(argv[1], set, out2, true, decoded) < 0) {
		fprintf(stderr, "bench: fit failed\n");
		return 1;
	}
	long start = startup_rss(argv[1], argv[2]);
	if (start < 0 || bench_masked("masked", argv[1], set, argv[2], w, h, n_frames, start) < 0 ||
	    bench_masked_big(argv[1], argv[2], start) < 0) {
		fprintf(stderr, "bench: masked fit failed\n");
		return 1;
	}
	if (dump_subset(argv[1], set, out1, dump, false) < 0)
		return 1;
	printf("bench: wrote %s for the numpy reference\n", dump);
	return 0;
}
