/* Tiny synthetic frame sets for acquisition tests: every light, exposure
 * and repeat has its own content, so a frame served for the wrong LED (or
 * exposure, or repeat) differs from the source in every pixel. */
#ifndef FACET_TESTS_ACQ_FIXTURE_H
#define FACET_TESTS_ACQ_FIXTURE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "common/err.h"

struct acq_fixture {
	int width, height, bit_depth;
	int n_lights;                 /* lights are named L1..Ln */
	int n_exposures;
	double exposures_us[4];
	int frames_per_exposure;
	bool dark_frames;
};

/* 4 lights, 2 exposures, 1 frame each, darks, 32x24, 12 bits. */
void acq_fixture_default(struct acq_fixture *fx);

/* DN at (x, y) for light index (-1 dark), exposure index and repeat. */
uint16_t acq_fixture_pixel(const struct acq_fixture *fx, int light, int e, int rep, int x, int y);

/* Writes the frame set (frameset.json + images) into dir (created). */
int acq_fixture_write_set(const char *dir, const struct acq_fixture *fx, struct facet_err *err);

/* Writes a facet.conf at path whose camera is `driver` ("replay":
 * `device` is a frame-set dir, maybe with "?options") and whose lights
 * are sim; extra is appended to [acquisition] verbatim (may be NULL). */
int acq_fixture_write_conf(const char *path, const struct acq_fixture *fx, const char *driver,
			   const char *device,
			   int settle_ms, const char *extra, struct facet_err *err);

/* Compares two frame sets: same size, same (light, exposure) frames in
 * the same multiplicity, and the k-th frame of each (light, exposure)
 * equal pixel for pixel. 0 = equal, 1 = different (why says where),
 * negative errno = could not read. */
int acq_fixture_compare(const char *a, const char *b, char *why, size_t len);

/* mkdtemp under $TMPDIR; returns a malloc'd path. And its removal. */
char *acq_fixture_tmpdir(void);
void acq_fixture_rmtree(const char *path);
/* Number of entries of dir whose name starts with prefix. */
int acq_fixture_count_entries(const char *dir, const char *prefix);

#endif
