/* Frame sets (SPEC §5): a directory with frameset.json, facet.conf and one
 * image per frame. JSON through jansson. */
#ifndef FACET_IO_FRAMESET_H
#define FACET_IO_FRAMESET_H

#include <stdbool.h>
#include <stdint.h>
#include <stddef.h>

#include "common/err.h"
#include "config/config.h"

#define FACET_FRAMESET_FORMAT "facet-frameset/1"
#define FACET_FRAMESET_MANIFEST "frameset.json"
#define FACET_FRAMESET_CONF "facet.conf"
/* A manifest larger than this is refused before it is parsed (100 bytes a
 * frame: 160,000 frames). */
#define FACET_FRAMESET_MANIFEST_MAX (16 * 1024 * 1024)

struct facet_frame_info {
	char file[256];              /* relative to the frame-set dir, no '/' or ".." */
	char light[FACET_ID_MAX];    /* "" for a dark frame (JSON null) */
	double exposure_us;
	double gain_db;
	int64_t timestamp_ns;
};

struct facet_frameset {
	char dir[FACET_PATH_MAX];
	int dir_fd;                  /* the directory, open (facet_frameset_read); -1 otherwise */
	int width, height, bit_depth;
	struct facet_frame_info *frames;
	size_t n_frames;
};

/* Reads and validates dir/frameset.json: format string, sizes, bit depth,
 * every frame's fields and types, file names (no path escape). Errors are
 * "DIR/frameset.json: frames[3].exposure_us: must be > 0" or, for JSON
 * syntax, "DIR/frameset.json:LINE: <jansson message>". */
int facet_frameset_read(const char *dir, struct facet_frameset **out, struct facet_err *err);

/* Checks the manifest against a configuration: every light id is known,
 * every configured light has frames at every exposure of the bracket,
 * width/height/bit_depth agree, and every file it names (all of them) is a
 * non-empty regular file in the directory, not a symbolic link. */
int facet_frameset_check_config(const struct facet_frameset *fs, const struct facet_config *cfg,
				struct facet_err *err);

/* Writes dir/frameset.json atomically (temp file + rename). */
int facet_frameset_write_manifest(const struct facet_frameset *fs, struct facet_err *err);

void facet_frameset_free(struct facet_frameset *fs);

/* Opens file name of the set for reading: openat on fs->dir_fd with
 * O_NOFOLLOW | O_NONBLOCK, a regular file within the image size limit.
 * path gets "DIR/NAME" for messages. Returns the fd or a negative errno. */
int facet_frameset_open_file(const struct facet_frameset *fs, const char *name, char *path,
			     size_t size, struct facet_err *err);
/* Frame i decoded (through facet_frameset_open_file): into dst (width *
 * height floats) or into img; the manifest's size is checked from the
 * image header before decoding. */
int facet_frameset_read_frame_f32(const struct facet_frameset *fs, size_t i, float *dst,
				  struct facet_err *err);
struct facet_image;
int facet_frameset_read_frame(const struct facet_frameset *fs, size_t i, struct facet_image *img,
			      struct facet_err *err);

/* dir + "/" + file into out; -ENAMETOOLONG if it does not fit. */
int facet_frameset_path(const char *dir, const char *file, char *out, size_t size);

/* Exposures from JSON and from facet.conf are compared to 1 ppm. */
bool facet_exposure_equal(double a_us, double b_us);
/* Index of exposure_us in cfg->camera.exposures_us, or -1. */
int facet_exposure_index(const struct facet_config *cfg, double exposure_us);
/* Frames of light (NULL = dark) at this exposure. */
size_t facet_frameset_count(const struct facet_frameset *fs, const char *light, double exposure_us);

/* Incremental writer used by render and record: frames are added one by one
 * (image written as 16-bit PNG, or 8-bit when bit_depth <= 8), then the
 * manifest is written on finish. */
struct facet_frameset_writer;
int facet_frameset_writer_new(const char *dir, int width, int height, int bit_depth,
			      struct facet_frameset_writer **out, struct facet_err *err);
/* pixels: width*height values, LSB-aligned DN. file name chosen from light,
 * exposure and index ("L1-e1000-0.png", "dark-e1000-0.png"). */
int facet_frameset_writer_add(struct facet_frameset_writer *w, const char *light /* NULL = dark */,
			      double exposure_us, double gain_db, int64_t timestamp_ns,
			      const uint16_t *pixels, struct facet_err *err);
int facet_frameset_writer_finish(struct facet_frameset_writer *w, struct facet_err *err);
/* raw: frames added from now on are binary PGM (".pgm"), not deflated PNG:
 * for a frame set that is fitted and removed at once (save_frames = false). */
void facet_frameset_writer_set_raw(struct facet_frameset_writer *w, bool raw);
/* The frames added so far (valid until the next add or free). */
const struct facet_frameset *facet_frameset_writer_frameset(const struct facet_frameset_writer *w);
void facet_frameset_writer_free(struct facet_frameset_writer *w);

#endif
