/* Single-channel image files: PNG (8/16-bit), TIFF (8/16-bit, 32-bit float,
 * 1 or 3 samples for writing maps), binary PGM (P5, maxval <= 65535).
 * Built on libpng and libtiff; PGM by hand (it is 10 lines). */
#ifndef FACET_IO_IMAGE_H
#define FACET_IO_IMAGE_H

#include <stdbool.h>
#include <stdint.h>
#include <stddef.h>

#include "common/err.h"

enum facet_sample_type {
	FACET_SAMPLE_U8,
	FACET_SAMPLE_U16,
	FACET_SAMPLE_F32,
};

struct facet_image {
	int width, height, channels;       /* channels: 1 (3 for normal maps) */
	enum facet_sample_type type;
	void *data;                        /* row-major, channels interleaved, malloc'd */
};

/* Reads a single-channel image, format chosen by content (magic bytes),
 * not by extension. Errors name the file: "PATH: truncated PNG",
 * "PATH: 3 channels, expected 1", "PATH: NaN at (x, y)". */
int facet_image_read(const char *path, struct facet_image *img, struct facet_err *err);

/* Reads into a caller-provided float buffer of w*h values (the image must be
 * exactly w x h, single channel); saves a copy for the common hot path. */
int facet_image_read_f32(const char *path, int w, int h, float *dst, struct facet_err *err);

/* Same; size_source words the size error: "PATH: 320x240, <size_source> 640x480"
 * (e.g. "manifest says"; NULL = "expected"). */
int facet_image_read_f32_ex(const char *path, int w, int h, float *dst, const char *size_source,
			    struct facet_err *err);

/* Releases img->data (img itself is the caller's); NULL is fine. */
void facet_image_free(struct facet_image *img);

/* Reads a result map (SPEC §6): float32 TIFF with 1 or 3 samples; NaN is
 * allowed (it marks pixels that were not fitted). */
int facet_map_read(const char *path, struct facet_image *img, struct facet_err *err);

/* "8-bit", "16-bit", "float" for messages. */
const char *facet_image_type_name(enum facet_sample_type t);

int facet_image_write_png(const char *path, const struct facet_image *img, struct facet_err *err);
/* 8-bit RGB PNG (previews): rgb has w*h*3 bytes. */
int facet_image_write_png_rgb(const char *path, int w, int h, const uint8_t *rgb, struct facet_err *err);
int facet_image_write_tiff(const char *path, const struct facet_image *img, struct facet_err *err);
/* facet_image_write_tiff writes deflate-compressed strips; _ex chooses. */
int facet_image_write_tiff_ex(const char *path, const struct facet_image *img, bool deflate,
			      struct facet_err *err);
int facet_image_write_pgm(const char *path, const struct facet_image *img, struct facet_err *err);

#endif
