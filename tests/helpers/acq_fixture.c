/* Synthetic frame sets for the acquisition tests (see acq_fixture.h). */
#include "tests/helpers/acq_fixture.h"

#include <dirent.h>
#include <errno.h>
#include <ftw.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "io/frameset.h"
#include "io/image.h"

void acq_fixture_default(struct acq_fixture *fx)
{
	*fx = (struct acq_fixture){ .width = 32, .height = 24, .bit_depth = 12, .n_lights = 4,
				    .n_exposures = 2, .exposures_us = { 1000, 8000 },
				    .frames_per_exposure = 1, .dark_frames = true };
}

uint16_t acq_fixture_pixel(const struct acq_fixture *fx, int light, int e, int rep, int x, int y)
{
	unsigned max = (1u << fx->bit_depth) - 1;
	/* Distinct levels per light and exposure, a gradient so that a
	 * transposed or shifted image differs too. */
	unsigned v = (unsigned)(light + 2) * 211u + (unsigned)e * 1009u + (unsigned)rep * 37u +
		     (unsigned)x * 3u + (unsigned)y * 7u;
	return (uint16_t)(v % (max + 1));
}

int acq_fixture_write_set(const char *dir, const struct acq_fixture *fx, struct facet_err *err)
{
	struct facet_frameset_writer *w = NULL;
	size_t n = (size_t)fx->width * (size_t)fx->height;
	uint16_t *px = malloc(n * sizeof(uint16_t));
	int r = px ? facet_frameset_writer_new(dir, fx->width, fx->height, fx->bit_depth, &w, err) : -ENOMEM;

	for (int l = fx->dark_frames ? -1 : 0; r == 0 && l < fx->n_lights; l++) {
		char id[16];
		snprintf(id, sizeof(id), "L%d", l + 1);
		for (int e = 0; r == 0 && e < fx->n_exposures; e++)
			for (int k = 0; r == 0 && k < fx->frames_per_exposure; k++) {
				for (int y = 0; y < fx->height; y++)
					for (int x = 0; x < fx->width; x++)
						px[(size_t)y * (size_t)fx->width + (size_t)x] =
							acq_fixture_pixel(fx, l, e, k, x, y);
				r = facet_frameset_writer_add(w, l < 0 ? NULL : id, fx->exposures_us[e], 0,
							      (int64_t)(l + 1) * 1000000, px, err);
			}
	}
	if (r == 0)
		r = facet_frameset_writer_finish(w, err);
	facet_frameset_writer_free(w);
	free(px);
	return r;
}

int acq_fixture_write_conf(const char *path, const struct acq_fixture *fx, const char *driver,
			   const char *device,
			   int settle_ms, const char *extra, struct facet_err *err)
{
	FILE *f = fopen(path, "we");

	if (!f)
		return facet_err_set(err, -errno, "%s: %s", path, strerror(errno));
	fprintf(f, "[camera]\ndriver = %s\ndevice = %s\nwidth = %d\nheight = %d\n"
		   "pixel_format = mono16\nbit_depth = %d\nexposures_us = ",
		driver, device, fx->width, fx->height, fx->bit_depth);
	for (int e = 0; e < fx->n_exposures; e++)
		fprintf(f, "%s%g", e ? ", " : "", fx->exposures_us[e]);
	fprintf(f, "\nframes_per_exposure = %d\ntimeout_ms = 200\nfx = 100\nfy = 100\ncx = %g\ncy = %g\n"
		   "f_number = 4\nposition = 0, 0, 300\nlook_at = 0, 0, 0\nup = 0, 1, 0\n\n",
		fx->frames_per_exposure, (fx->width - 1) / 2.0, (fx->height - 1) / 2.0);
	fprintf(f, "[sample]\nrefractive_index = 1.5\n\n");
	for (int l = 0; l < fx->n_lights; l++) {
		double a = 2 * M_PI * l / fx->n_lights;
		fprintf(f, "[light L%d]\nposition = %.3f, %.3f, 150\nintensity = 1\n\n", l + 1,
			120 * cos(a), 120 * sin(a));
	}
	fprintf(f, "[acquisition]\nlight_driver = sim\nsettle_ms = %d\ndark_frames = %s\n%s\n", settle_ms,
		fx->dark_frames ? "true" : "false", extra ? extra : "");
	if (fclose(f) != 0)
		return facet_err_set(err, -EIO, "%s: write failed", path);
	return 0;
}

static int same_key(const struct facet_frame_info *a, const struct facet_frame_info *b)
{
	return !strcmp(a->light, b->light) && fabs(a->exposure_us - b->exposure_us) < 1e-9;
}

/* Index of the k-th frame of fs with the key of `key`, or -1. */
static long kth(const struct facet_frameset *fs, const struct facet_frame_info *key, int k)
{
	for (size_t i = 0; i < fs->n_frames; i++)
		if (same_key(&fs->frames[i], key) && k-- == 0)
			return (long)i;
	return -1;
}

static int occurrence(const struct facet_frameset *fs, size_t i)
{
	int k = 0;
	for (size_t j = 0; j < i; j++)
		k += same_key(&fs->frames[j], &fs->frames[i]);
	return k;
}

static int compare_images(const struct facet_frameset *a, size_t i, const struct facet_frameset *b,
			  size_t j, char *why, size_t len)
{
	char pa[FACET_PATH_MAX + 300], pb[FACET_PATH_MAX + 300];
	struct facet_image ia = { 0 }, ib = { 0 };
	struct facet_err err;
	int r;

	snprintf(pa, sizeof(pa), "%s/%s", a->dir, a->frames[i].file);
	snprintf(pb, sizeof(pb), "%s/%s", b->dir, b->frames[j].file);
	r = facet_image_read(pa, &ia, &err);
	if (r == 0)
		r = facet_image_read(pb, &ib, &err);
	if (r < 0) {
		snprintf(why, len, "%s", err.msg);
	} else if (ia.width != ib.width || ia.height != ib.height || ia.type != ib.type ||
		   memcmp(ia.data, ib.data, (size_t)ia.width * (size_t)ia.height *
						    (ia.type == FACET_SAMPLE_U8 ? 1 : 2))) {
		snprintf(why, len, "%s and %s differ", pa, pb);
		r = 1;
	}
	facet_image_free(&ia);
	facet_image_free(&ib);
	return r;
}

int acq_fixture_compare(const char *da, const char *db, char *why, size_t len)
{
	struct facet_frameset *a = NULL, *b = NULL;
	struct facet_err err;
	int r = facet_frameset_read(da, &a, &err);

	if (r == 0)
		r = facet_frameset_read(db, &b, &err);
	if (r < 0) {
		snprintf(why, len, "%s", err.msg);
		goto out;
	}
	if (a->width != b->width || a->height != b->height || a->bit_depth != b->bit_depth ||
	    a->n_frames != b->n_frames) {
		snprintf(why, len, "geometry or frame count differ (%zu vs %zu frames)", a->n_frames, b->n_frames);
		r = 1;
		goto out;
	}
	for (size_t i = 0; r == 0 && i < a->n_frames; i++) {
		long j = kth(b, &a->frames[i], occurrence(a, i));
		if (j < 0) {
			snprintf(why, len, "%s: no counterpart for %s (light '%s', %g us)", db, a->frames[i].file,
				 a->frames[i].light, a->frames[i].exposure_us);
			r = 1;
		} else
			r = compare_images(a, i, b, (size_t)j, why, len);
	}
out:
	facet_frameset_free(a);
	facet_frameset_free(b);
	return r;
}

char *acq_fixture_tmpdir(void)
{
	const char *t = getenv("TMPDIR");
	char *p = NULL;

	if (asprintf(&p, "%s/facet-acq-XXXXXX", t && *t ? t : "/tmp") < 0)
		return NULL;
	if (!mkdtemp(p)) {
		free(p);
		return NULL;
	}
	return p;
}

static int rm_entry(const char *path, const struct stat *st, int type, struct FTW *ftw)
{
	(void)st;
	(void)ftw;
	return type == FTW_DP ? rmdir(path) : unlink(path);
}

void acq_fixture_rmtree(const char *path)
{
	if (path)
		nftw(path, rm_entry, 16, FTW_DEPTH | FTW_PHYS);
}

int acq_fixture_count_entries(const char *dir, const char *prefix)
{
	DIR *d = opendir(dir);
	struct dirent *e;
	int n = 0;

	if (!d)
		return -errno;
	while ((e = readdir(d)))
		n += strncmp(e->d_name, prefix, strlen(prefix)) == 0;
	closedir(d);
	return n;
}
