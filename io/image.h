/* Single-channel image files: PNG (8/16-bit), TIFF (8/16-bit, 32-bit float,
 * 1 or 3 samples for writing maps), binary PGM (P5, maxval <= 65535).
 * Built on libpng and libtiff; PGM by hand (it is 10 lines). */
#ifndef FACET_IO_IMAGE_H
#define FACET_IO_IMAGE_H

#include <stdbool.h>
#include <stdint.h>
#include <stddef.h>
#include <sys/types.h>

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

/* Same as facet_image_read, but the image must be w x h, checked from the
 * header before anything is decoded or allocated (a 16384² mask for a
 * 640x480 camera is refused from its first bytes). */
int facet_image_read_expect(const char *path, int w, int h, const char *size_source,
			    struct facet_image *img, struct facet_err *err);

/* Decoding an already open file (the caller's: it stays open); path is for
 * messages only. w <= 0 in facet_image_read_fd: any size. Frame sets open
 * their files with openat (io/frameset.h) and decode them through these. */
int facet_image_read_fd(int fd, const char *path, int w, int h, const char *size_source,
			struct facet_image *img, struct facet_err *err);
int facet_image_read_f32_fd(int fd, const char *path, int w, int h, float *dst,
			    const char *size_source, struct facet_err *err);
/* Same as facet_image_read_fd in the file's native sample type, but img
 * may hold the buffer of a previous read by these functions (or be
 * zeroed): it is reused when the new image has the same size and type,
 * else replaced; img keeps a buffer (freed by facet_image_free) also on
 * failure. One buffer per decoding thread, no allocation (nor page
 * faults) per frame for the pixels. A PNG of at most
 * FACET_PNG_FAST_REUSE_MAX bytes is decoded in memory (the file held
 * while it is inflated, into the buffer itself); a bigger one row by row
 * through libpng, so that the memory stays one frame per thread. */
#define FACET_PNG_FAST_REUSE_MAX (2u << 20)
int facet_image_read_reuse_fd(int fd, const char *path, int w, int h, const char *size_source,
			      struct facet_image *img, struct facet_err *err);

/* Every reader refuses what is not a regular file (FIFO, device,
 * directory: never blocks) and files above this size. */
#define FACET_IMAGE_FILE_MAX (2LL << 30)
/* That check on an open descriptor; *size (if given) gets the file size. */
int facet_image_check_fd(int fd, const char *path, off_t *size, struct facet_err *err);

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
/* The same from rows already laid out as PNG pixel data: each a filter-type
 * byte (0, None: drawn graphics compress best unfiltered) and 3 w bytes. */
int facet_image_write_png_rgb_rows(const char *path, int w, int h, const uint8_t *rows,
				   struct facet_err *err);
int facet_image_write_tiff(const char *path, const struct facet_image *img, struct facet_err *err);
/* facet_image_write_tiff writes deflate-compressed strips; _ex chooses. */
int facet_image_write_tiff_ex(const char *path, const struct facet_image *img, bool deflate,
			      struct facet_err *err);
/* What written files say about themselves (SPEC §6): PNG frames carry an
 * sBIT chunk with the significant bits; TIFF maps carry ImageDescription
 * (JSON: quantity, unit, ...), Software, DateTime and, with a pixel size,
 * X/YResolution in pixels per centimetre. Zero/NULL fields are left out. */
struct facet_image_meta {
	int significant_bits;       /* PNG: sBIT when 0 < bits < the sample depth */
	const char *description;    /* TIFF ImageDescription */
	const char *software;       /* TIFF Software */
	const char *datetime;       /* TIFF DateTime, "YYYY:MM:DD HH:MM:SS" */
	double pixel_mm;            /* TIFF: > 0 writes X/YResolution */
};

int facet_image_write_png_meta(const char *path, const struct facet_image *img,
			       const struct facet_image_meta *meta, struct facet_err *err);
int facet_image_write_tiff_meta(const char *path, const struct facet_image *img, bool deflate,
				const struct facet_image_meta *meta, struct facet_err *err);
int facet_image_write_pgm(const char *path, const struct facet_image *img, struct facet_err *err);

#endif
