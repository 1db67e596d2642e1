/* Frame sets (SPEC §5): manifest reader/validator, config check, writer. */
#include "io/frameset.h"

#include <errno.h>
#include <fcntl.h>
#include <jansson.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "common/parse.h"
#include "io/image.h"
#include "io/jsonfile.h"

/* ---- helpers ------------------------------------------------------------- */

int facet_frameset_path(const char *dir, const char *file, char *out, size_t size)
{
	size_t n = strlen(dir);
	const char *sep = n > 0 && dir[n - 1] == '/' ? "" : "/";
	int w = snprintf(out, size, "%s%s%s", dir, sep, file);

	return w < 0 || (size_t)w >= size ? -ENAMETOOLONG : 0;
}

bool facet_exposure_equal(double a_us, double b_us)
{
	return fabs(a_us - b_us) <= 1e-6 * fmax(fabs(a_us), fabs(b_us));
}

int facet_exposure_index(const struct facet_config *cfg, double exposure_us)
{
	for (int e = 0; e < cfg->camera.n_exposures; e++)
		if (facet_exposure_equal(cfg->camera.exposures_us[e], exposure_us))
			return e;
	return -1;
}

/* Context for one manifest's messages: "DIR/frameset.json: field: reason". */
struct mctx {
	char path[FACET_PATH_MAX + 32];
	struct facet_err *err;
};

static int merr(const struct mctx *m, const char *field, const char *reason)
{
	return facet_err_set(m->err, -EINVAL, "%s: %s: %s", m->path, field, reason);
}

static int get_int(const struct mctx *m, const json_t *obj, const char *key, long long lo,
		   long long hi, long long *out)
{
	char reason[96];
	const json_t *v = json_object_get(obj, key);

	if (!v)
		return merr(m, key, "missing");
	if (!json_is_integer(v) || json_integer_value(v) < lo || json_integer_value(v) > hi) {
		snprintf(reason, sizeof(reason), "must be an integer between %lld and %lld", lo, hi);
		return merr(m, key, reason);
	}
	*out = json_integer_value(v);
	return 0;
}

/* ---- reading ------------------------------------------------------------- */

/* A plain name inside the directory: no '/', not "." or "..", nothing a
 * terminal would act on ("a..b.png" is fine). */
static bool file_name_ok(const char *s, size_t len)
{
	return len > 0 && len == strlen(s) && !strchr(s, '/') && strcmp(s, ".") != 0 &&
	       strcmp(s, "..") != 0 && !facet_has_ctrl(s);
}

static int read_frame_file(const struct mctx *m, const json_t *fo, const char *field,
			   struct facet_frame_info *fi)
{
	char name[64];
	const json_t *v = json_object_get(fo, "file");

	snprintf(name, sizeof(name), "%s.file", field);
	if (!v)
		return merr(m, name, "missing");
	if (!json_is_string(v))
		return merr(m, name, "must be a string");
	if (json_string_length(v) >= sizeof(fi->file))
		return merr(m, name, "longer than 255 characters");
	if (!file_name_ok(json_string_value(v), json_string_length(v)))
		return merr(m, name, "must be a plain file name in the frame-set directory "
				     "(no '/', '.' or '..', no control characters)");
	memcpy(fi->file, json_string_value(v), json_string_length(v) + 1);
	return 0;
}

static int read_frame_light(const struct mctx *m, const json_t *fo, const char *field,
			    struct facet_frame_info *fi)
{
	char name[64];
	const json_t *v = json_object_get(fo, "light");

	snprintf(name, sizeof(name), "%s.light", field);
	/* Required even for dark frames: a forgotten key must not turn a lit
	 * frame into a dark one. */
	if (!v)
		return merr(m, name, "missing (use null for a dark frame)");
	if (json_is_null(v)) {
		fi->light[0] = '\0';
		return 0;
	}
	if (!json_is_string(v) || json_string_length(v) == 0)
		return merr(m, name, "must be a light id string or null");
	if (json_string_length(v) >= sizeof(fi->light) ||
	    json_string_length(v) != strlen(json_string_value(v)) ||
	    facet_has_ctrl(json_string_value(v)))
		return merr(m, name, "not a valid light id (at most 63 characters, no control "
				     "characters)");
	memcpy(fi->light, json_string_value(v), json_string_length(v) + 1);
	return 0;
}

static int read_frame_numbers(const struct mctx *m, const json_t *fo, const char *field,
			      struct facet_frame_info *fi)
{
	char name[64];
	const json_t *v;

	snprintf(name, sizeof(name), "%s.exposure_us", field);
	v = json_object_get(fo, "exposure_us");
	if (!v)
		return merr(m, name, "missing");
	if (!json_is_number(v) || !(json_number_value(v) > 0) || !isfinite(json_number_value(v)))
		return merr(m, name, "must be a number > 0");
	fi->exposure_us = json_number_value(v);

	snprintf(name, sizeof(name), "%s.gain_db", field);
	v = json_object_get(fo, "gain_db");
	if (v && !json_is_number(v))
		return merr(m, name, "must be a number");
	fi->gain_db = v ? json_number_value(v) : 0.0;

	snprintf(name, sizeof(name), "%s.timestamp_ns", field);
	v = json_object_get(fo, "timestamp_ns");
	if (v && (!json_is_integer(v) || json_integer_value(v) < 0))
		return merr(m, name, "must be an integer >= 0");
	fi->timestamp_ns = v ? (int64_t)json_integer_value(v) : 0;
	return 0;
}

static int read_frame(const struct mctx *m, const json_t *fo, size_t i, struct facet_frame_info *fi)
{
	char field[32];
	int r;

	snprintf(field, sizeof(field), "frames[%zu]", i);
	if (!json_is_object(fo))
		return merr(m, field, "must be an object");
	if ((r = read_frame_file(m, fo, field, fi)) < 0 || (r = read_frame_light(m, fo, field, fi)) < 0)
		return r;
	return read_frame_numbers(m, fo, field, fi);
}

static int cmp_by_file(const void *a, const void *b, void *frames)
{
	const struct facet_frame_info *f = frames;
	return strcmp(f[*(const size_t *)a].file, f[*(const size_t *)b].file);
}

/* Two frames naming one file would give one image two lights. */
static int check_unique_files(const struct mctx *m, const struct facet_frameset *fs)
{
	char field[48], reason[300];
	size_t *idx = malloc(fs->n_frames * sizeof(*idx));
	int r = 0;

	if (!idx)
		return facet_err_set(m->err, -ENOMEM, "%s: out of memory", m->path);
	for (size_t i = 0; i < fs->n_frames; i++)
		idx[i] = i;
	qsort_r(idx, fs->n_frames, sizeof(*idx), cmp_by_file, fs->frames);
	for (size_t i = 1; i < fs->n_frames && r == 0; i++) {
		size_t a = idx[i - 1] < idx[i] ? idx[i - 1] : idx[i];
		size_t b = idx[i - 1] < idx[i] ? idx[i] : idx[i - 1];
		if (strcmp(fs->frames[a].file, fs->frames[b].file) == 0) {
			snprintf(field, sizeof(field), "frames[%zu].file", b);
			snprintf(reason, sizeof(reason), "\"%s\" is already used by frames[%zu]",
				 fs->frames[b].file, a);
			r = merr(m, field, reason);
		}
	}
	free(idx);
	return r;
}

static int read_header(const struct mctx *m, const json_t *root, struct facet_frameset *fs)
{
	char reason[300];
	long long v;
	int r;
	const json_t *fmt = json_object_get(root, "format");

	if (!fmt)
		return merr(m, "format", "missing");
	if (!json_is_string(fmt) || strcmp(json_string_value(fmt), FACET_FRAMESET_FORMAT) != 0) {
		char shown[208];
		/* Escaped: a manifest's newlines or ESC never reach the terminal. */
		if (json_is_string(fmt))
			facet_escape_text(json_string_value(fmt), json_string_length(fmt), shown,
					  sizeof(shown));
		snprintf(reason, sizeof(reason), "%s%s%s, expected \"" FACET_FRAMESET_FORMAT "\"",
			 json_is_string(fmt) ? "\"" : "", json_is_string(fmt) ? shown :
			 "not a string", json_is_string(fmt) ? "\"" : "");
		return merr(m, "format", reason);
	}
	if ((r = get_int(m, root, "width", 1, 65536, &v)) < 0)
		return r;
	fs->width = (int)v;
	if ((r = get_int(m, root, "height", 1, 65536, &v)) < 0)
		return r;
	fs->height = (int)v;
	if ((r = get_int(m, root, "bit_depth", 1, 16, &v)) < 0)
		return r;
	fs->bit_depth = (int)v;
	return 0;
}

static int read_frames(const struct mctx *m, const json_t *root, struct facet_frameset *fs)
{
	const json_t *frames = json_object_get(root, "frames");
	int r;

	if (!frames)
		return merr(m, "frames", "missing");
	if (!json_is_array(frames) || json_array_size(frames) == 0)
		return merr(m, "frames", "must be a non-empty array");
	fs->n_frames = json_array_size(frames);
	fs->frames = calloc(fs->n_frames, sizeof(*fs->frames));
	if (!fs->frames)
		return facet_err_set(m->err, -ENOMEM, "%s: out of memory", m->path);
	for (size_t i = 0; i < fs->n_frames; i++)
		if ((r = read_frame(m, json_array_get(frames, i), i, &fs->frames[i])) < 0)
			return r;
	return check_unique_files(m, fs);
}

/* Opens a file of the set: openat on the set's directory, never following
 * a symbolic link, never blocking (a FIFO fails at once), a regular file. */
static int open_in_set(int dir_fd, const char *name, const char *path, struct facet_err *err)
{
	int e, fd = openat(dir_fd, name, O_RDONLY | O_CLOEXEC | O_NOFOLLOW | O_NONBLOCK | O_NOCTTY);
	struct stat st;

	if (fd < 0) {
		e = errno;
		if (e == ELOOP)
			return facet_err_set(err, -ELOOP, "%s: is a symbolic link; the files of a frame "
					     "set must be plain files inside its directory", path);
		return facet_err_set(err, -e, "%s: %s", path, strerror(e));
	}
	if (fstat(fd, &st) < 0) {
		e = errno;
		close(fd);
		return facet_err_set(err, -e, "%s: %s", path, strerror(e));
	}
	if (!S_ISREG(st.st_mode)) {
		close(fd);
		return facet_err_set(err, S_ISDIR(st.st_mode) ? -EISDIR : -EINVAL,
				     "%s: %s, not a regular file", path, S_ISDIR(st.st_mode) ? "a directory" :
				     S_ISFIFO(st.st_mode) ? "a FIFO" : "a special file");
	}
	return fd;
}

/* The whole manifest in one buffer (big reads), refused above the limit
 * before a byte of it is parsed. */
static int slurp(const struct mctx *m, int fd, char **buf, size_t *len)
{
	struct stat st;
	size_t cap, n = 0;

	if (fstat(fd, &st) < 0)
		return facet_err_set(m->err, -errno, "%s: %s", m->path, strerror(errno));
	if (st.st_size > FACET_FRAMESET_MANIFEST_MAX)
		return facet_err_set(m->err, -EFBIG, "%s: %lld bytes, more than the %d-byte limit "
				     "for a manifest", m->path, (long long)st.st_size,
				     FACET_FRAMESET_MANIFEST_MAX);
	cap = (size_t)st.st_size + 1;
	*buf = malloc(cap);
	if (!*buf)
		return facet_err_set(m->err, -ENOMEM, "%s: out of memory", m->path);
	for (;;) {
		ssize_t r = read(fd, *buf + n, cap - n);
		if (r < 0 && errno == EINTR)
			continue;
		if (r < 0)
			return facet_err_set(m->err, -errno, "%s: %s", m->path, strerror(errno));
		if (r == 0)
			break;
		n += (size_t)r;
		if (n == cap)   /* grew while we read it */
			return facet_err_set(m->err, -EFBIG, "%s: changed size while being read",
					     m->path);
	}
	*len = n;
	return 0;
}

static int load_json(const struct mctx *m, int dir_fd, json_t **root)
{
	json_error_t jerr;
	char *buf = NULL;
	size_t len = 0;
	int r, fd = open_in_set(dir_fd, FACET_FRAMESET_MANIFEST, m->path, m->err);

	if (fd < 0)
		return fd;
	r = slurp(m, fd, &buf, &len);
	close(fd);
	if (r < 0) {
		free(buf);
		return r;
	}
	*root = json_loadb(buf, len, JSON_REJECT_DUPLICATES, &jerr);
	free(buf);
	if (!*root)
		return facet_err_set(m->err, -EINVAL, "%s:%d: %s", m->path, jerr.line, jerr.text);
	if (!json_is_object(*root)) {
		json_decref(*root);
		*root = NULL;
		return facet_err_set(m->err, -EINVAL, "%s: must be a JSON object", m->path);
	}
	return 0;
}

int facet_frameset_read(const char *dir, struct facet_frameset **out, struct facet_err *err)
{
	struct mctx m = { .err = err };
	struct facet_frameset *fs;
	json_t *root = NULL;
	int r;

	*out = NULL;
	if (strlen(dir) >= sizeof(fs->dir) ||
	    facet_frameset_path(dir, FACET_FRAMESET_MANIFEST, m.path, sizeof(m.path)) < 0)
		return facet_err_set(err, -ENAMETOOLONG, "%s: path too long", dir);
	if (!facet_utf8_valid(dir, strlen(dir), NULL)) {
		char shown[FACET_PATH_MAX];
		facet_escape_text(dir, strlen(dir), shown, sizeof(shown));
		return facet_err_set(err, -EINVAL, "%s: the frame-set path is not valid UTF-8", shown);
	}
	fs = calloc(1, sizeof(*fs));
	if (!fs)
		return facet_err_set(err, -ENOMEM, "out of memory");
	snprintf(fs->dir, sizeof(fs->dir), "%s", dir);
	fs->dir_fd = open(dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
	if (fs->dir_fd < 0) {
		int e = errno;
		r = e == ENOENT ? facet_err_set(err, -e, "%s: %s", m.path, strerror(e))
				: facet_err_set(err, -e, "%s: %s", dir, strerror(e));
		free(fs);
		return r;
	}
	r = load_json(&m, fs->dir_fd, &root);
	if (r == 0)
		r = read_header(&m, root, fs);
	if (r == 0)
		r = read_frames(&m, root, fs);
	json_decref(root);
	if (r < 0) {
		facet_frameset_free(fs);
		return r;
	}
	*out = fs;
	return 0;
}

void facet_frameset_free(struct facet_frameset *fs)
{
	if (!fs)
		return;
	if (fs->dir_fd >= 0)
		close(fs->dir_fd);
	free(fs->frames);
	free(fs);
}

/* ---- the frames' files ---------------------------------------------------- */

int facet_frameset_open_file(const struct facet_frameset *fs, const char *name, char *path,
			     size_t size, struct facet_err *err)
{
	int fd, r;

	if (facet_frameset_path(fs->dir, name, path, size) < 0)
		return facet_err_set(err, -ENAMETOOLONG, "%s: path too long", fs->dir);
	if (fs->dir_fd < 0)
		return facet_err_set(err, -EBADF, "%s: frame set not open for reading", fs->dir);
	fd = open_in_set(fs->dir_fd, name, path, err);
	if (fd < 0)
		return fd;
	if ((r = facet_image_check_fd(fd, path, NULL, err)) < 0) {
		close(fd);
		return r;
	}
	return fd;
}

int facet_frameset_read_frame_f32(const struct facet_frameset *fs, size_t i, float *dst,
				  struct facet_err *err)
{
	char path[FACET_PATH_MAX + 300];
	int r, fd = facet_frameset_open_file(fs, fs->frames[i].file, path, sizeof(path), err);

	if (fd < 0)
		return fd;
	r = facet_image_read_f32_fd(fd, path, fs->width, fs->height, dst, "manifest says", err);
	close(fd);
	return r;
}

int facet_frameset_read_frame(const struct facet_frameset *fs, size_t i, struct facet_image *img,
			      struct facet_err *err)
{
	char path[FACET_PATH_MAX + 300];
	int r, fd = facet_frameset_open_file(fs, fs->frames[i].file, path, sizeof(path), err);

	memset(img, 0, sizeof(*img));
	if (fd < 0)
		return fd;
	r = facet_image_read_fd(fd, path, fs->width, fs->height, "manifest says", img, err);
	close(fd);
	return r;
}

/* Every file the manifest names, not only those a merge reads (lit frames
 * beyond frames_per_exposure too): there, a plain non-empty file. Checked
 * by fstatat, no decoding; fails on the first bad one. */
static int check_files(const struct mctx *m, const struct facet_frameset *fs)
{
	char path[FACET_PATH_MAX + 300];
	struct stat st;

	if (fs->dir_fd < 0)
		return 0;   /* a writer's frame set: its files were just written */
	for (size_t i = 0; i < fs->n_frames; i++) {
		const char *name = fs->frames[i].file;
		facet_frameset_path(fs->dir, name, path, sizeof(path));
		if (fstatat(fs->dir_fd, name, &st, AT_SYMLINK_NOFOLLOW) < 0)
			return facet_err_set(m->err, -errno, "%s: %s (frames[%zu])", path,
					     strerror(errno), i);
		if (S_ISLNK(st.st_mode))
			return facet_err_set(m->err, -ELOOP, "%s: is a symbolic link; the files of a "
					     "frame set must be plain files inside its directory "
					     "(frames[%zu])", path, i);
		if (!S_ISREG(st.st_mode))
			return facet_err_set(m->err, S_ISDIR(st.st_mode) ? -EISDIR : -EINVAL,
					     "%s: %s, not an image file (frames[%zu])", path,
					     S_ISDIR(st.st_mode) ? "a directory" :
					     S_ISFIFO(st.st_mode) ? "a FIFO" : "a special file", i);
		if (st.st_size == 0)
			return facet_err_set(m->err, -EINVAL, "%s: empty file (frames[%zu])", path, i);
		if (st.st_size > FACET_IMAGE_FILE_MAX)
			return facet_err_set(m->err, -EFBIG, "%s: %lld bytes, more than the limit for "
					     "an image file (frames[%zu])", path,
					     (long long)st.st_size, i);
	}
	return 0;
}

/* ---- check against a configuration ---------------------------------------- */

static int check_sizes(const struct mctx *m, const struct facet_frameset *fs,
		       const struct facet_config *cfg)
{
	const struct facet_camera_cfg *c = &cfg->camera;

	if (fs->width != c->width || fs->height != c->height)
		return facet_err_set(m->err, -EINVAL,
				     "%s: frames are %dx%d, [camera] width/height say %dx%d", m->path,
				     fs->width, fs->height, c->width, c->height);
	if (fs->bit_depth != c->bit_depth)
		return facet_err_set(m->err, -EINVAL, "%s: bit_depth: %d, [camera] bit_depth is %d",
				     m->path, fs->bit_depth, c->bit_depth);
	return 0;
}

static int check_frame_ids(const struct mctx *m, const struct facet_frameset *fs,
			   const struct facet_config *cfg)
{
	for (size_t i = 0; i < fs->n_frames; i++) {
		const struct facet_frame_info *f = &fs->frames[i];
		if (f->light[0] && facet_config_light_index(cfg, f->light) < 0)
			return facet_err_set(m->err, -EINVAL,
					     "%s: frames[%zu].light: \"%s\" is not a [light] of the configuration",
					     m->path, i, f->light);
		if (facet_exposure_index(cfg, f->exposure_us) < 0)
			return facet_err_set(m->err, -EINVAL,
					     "%s: frames[%zu].exposure_us: %g is not in [camera] exposures_us",
					     m->path, i, f->exposure_us);
	}
	return 0;
}

size_t facet_frameset_count(const struct facet_frameset *fs, const char *light, double exposure_us)
{
	size_t n = 0;

	for (size_t i = 0; i < fs->n_frames; i++)
		if (strcmp(fs->frames[i].light, light ? light : "") == 0 &&
		    facet_exposure_equal(fs->frames[i].exposure_us, exposure_us))
			n++;
	return n;
}

static int check_coverage(const struct mctx *m, const struct facet_frameset *fs,
			  const struct facet_config *cfg)
{
	const struct facet_camera_cfg *c = &cfg->camera;
	int need = c->frames_per_exposure > 0 ? c->frames_per_exposure : 1;

	for (int j = 0; j < cfg->n_lights; j++) {
		size_t any = 0;
		for (size_t i = 0; i < fs->n_frames; i++)
			any += strcmp(fs->frames[i].light, cfg->lights[j].id) == 0;
		if (any == 0)
			return facet_err_set(m->err, -EINVAL, "%s: light %s: no frames in the frame set",
					     m->path, cfg->lights[j].id);
		for (int e = 0; e < c->n_exposures; e++) {
			size_t n = facet_frameset_count(fs, cfg->lights[j].id, c->exposures_us[e]);
			if (n < (size_t)need)
				return facet_err_set(m->err, -EINVAL,
						     "%s: light %s: %zu frame(s) at exposure %g us, "
						     "frames_per_exposure is %d", m->path,
						     cfg->lights[j].id, n, c->exposures_us[e], need);
		}
	}
	for (int e = 0; cfg->acquisition.dark_frames && e < c->n_exposures; e++)
		if (facet_frameset_count(fs, NULL, c->exposures_us[e]) == 0)
			return facet_err_set(m->err, -EINVAL,
					     "%s: no dark frame at exposure %g us ([acquisition] dark_frames is set)",
					     m->path, c->exposures_us[e]);
	return 0;
}

int facet_frameset_check_config(const struct facet_frameset *fs, const struct facet_config *cfg,
				struct facet_err *err)
{
	struct mctx m = { .err = err };
	int r;

	facet_frameset_path(fs->dir, FACET_FRAMESET_MANIFEST, m.path, sizeof(m.path));
	if (cfg->n_lights <= 0)
		return facet_err_set(err, -EINVAL, "%s: the configuration has no [light] group",
				     cfg->path[0] ? cfg->path : "configuration");
	if (cfg->camera.n_exposures <= 0)
		return facet_err_set(err, -EINVAL, "%s: [camera] exposures_us is empty",
				     cfg->path[0] ? cfg->path : "configuration");
	if ((r = check_sizes(&m, fs, cfg)) < 0 || (r = check_frame_ids(&m, fs, cfg)) < 0 ||
	    (r = check_coverage(&m, fs, cfg)) < 0)
		return r;
	return check_files(&m, fs);
}

/* ---- writing ------------------------------------------------------------- */

/* Integral values (the usual case) are written as JSON integers. */
static json_t *json_num(double v)
{
	if (v == floor(v) && fabs(v) < 1e15)
		return json_integer((json_int_t)v);
	return json_real(v);
}

static json_t *frame_json(const struct facet_frame_info *f)
{
	json_t *o = json_object();

	if (!o)
		return NULL;
	if (json_object_set_new(o, "file", json_string(f->file)) ||
	    json_object_set_new(o, "light", f->light[0] ? json_string(f->light) : json_null()) ||
	    json_object_set_new(o, "exposure_us", json_num(f->exposure_us)) ||
	    json_object_set_new(o, "gain_db", json_num(f->gain_db)) ||
	    json_object_set_new(o, "timestamp_ns", json_integer(f->timestamp_ns))) {
		json_decref(o);
		return NULL;
	}
	return o;
}

static json_t *manifest_json(const struct facet_frameset *fs)
{
	json_t *root = json_object(), *frames = json_array();
	int bad = !root || !frames;

	bad = bad || json_object_set_new(root, "format", json_string(FACET_FRAMESET_FORMAT));
	bad = bad || json_object_set_new(root, "width", json_integer(fs->width));
	bad = bad || json_object_set_new(root, "height", json_integer(fs->height));
	bad = bad || json_object_set_new(root, "bit_depth", json_integer(fs->bit_depth));
	for (size_t i = 0; !bad && i < fs->n_frames; i++)
		bad = json_array_append_new(frames, frame_json(&fs->frames[i]));
	if (!bad) {
		bad = json_object_set_new(root, "frames", frames);
		frames = NULL;
	}
	json_decref(frames);
	if (bad) {
		json_decref(root);
		return NULL;
	}
	return root;
}

int facet_frameset_write_manifest(const struct facet_frameset *fs, struct facet_err *err)
{
	char path[FACET_PATH_MAX + 32];
	json_t *root;
	int r;

	if (facet_frameset_path(fs->dir, FACET_FRAMESET_MANIFEST, path, sizeof(path)) < 0)
		return facet_err_set(err, -ENAMETOOLONG, "%s: path too long", fs->dir);
	root = manifest_json(fs);
	if (!root)
		return facet_err_set(err, -ENOMEM, "%s: out of memory", path);
	r = facet_json_write_atomic(path, root, err);
	json_decref(root);
	return r;
}

struct facet_frameset_writer {
	struct facet_frameset fs;
	size_t cap;
	uint8_t *px8;                 /* conversion buffer for bit_depth <= 8 */
	bool raw;                     /* PGM frames: no compression (transient sets) */
};

void facet_frameset_writer_set_raw(struct facet_frameset_writer *w, bool raw)
{
	w->raw = raw;
}

int facet_frameset_writer_new(const char *dir, int width, int height, int bit_depth,
			      struct facet_frameset_writer **out, struct facet_err *err)
{
	struct facet_frameset_writer *w;
	int e;

	*out = NULL;
	if (width <= 0 || height <= 0 || width > 65536 || height > 65536 || bit_depth < 1 ||
	    bit_depth > 16)
		return facet_err_set(err, -EINVAL, "%s: bad frame geometry %dx%d, %d bits", dir, width,
				     height, bit_depth);
	if (strlen(dir) >= sizeof(w->fs.dir) - 300)
		return facet_err_set(err, -ENAMETOOLONG, "%s: path too long", dir);
	if (mkdir(dir, 0755) != 0 && errno != EEXIST) {
		e = errno;
		return facet_err_set(err, -e, "%s: cannot create: %s", dir, strerror(e));
	}
	w = calloc(1, sizeof(*w));
	if (!w)
		return facet_err_set(err, -ENOMEM, "out of memory");
	w->fs.dir_fd = -1;
	snprintf(w->fs.dir, sizeof(w->fs.dir), "%s", dir);
	w->fs.width = width;
	w->fs.height = height;
	w->fs.bit_depth = bit_depth;
	*out = w;
	return 0;
}

static bool name_taken(const struct facet_frameset *fs, const char *name)
{
	for (size_t i = 0; i < fs->n_frames; i++)
		if (strcmp(fs->frames[i].file, name) == 0)
			return true;
	return false;
}

/* "L1-e1000-0.png": the index counts repeats of (light, exposure); it is
 * bumped past any name already used, so a light called "dark" cannot
 * overwrite a dark frame. */
static int frame_name(const struct facet_frameset *fs, const char *light, double exposure_us,
		      const char *ext, char *name, size_t size)
{
	char exp[48];
	size_t idx = facet_frameset_count(fs, light, exposure_us);

	if (exposure_us == floor(exposure_us) && exposure_us < 1e15)
		snprintf(exp, sizeof(exp), "%.0f", exposure_us);
	else
		snprintf(exp, sizeof(exp), "%.9g", exposure_us);
	do {
		if ((size_t)snprintf(name, size, "%s-e%s-%zu.%s", light ? light : "dark", exp, idx++, ext) >= size)
			return -ENAMETOOLONG;
	} while (name_taken(fs, name));
	return 0;
}

static int check_pixels(const struct facet_frameset_writer *w, const uint16_t *px,
			struct facet_err *err)
{
	unsigned maxdn = (1u << w->fs.bit_depth) - 1;
	size_t n = (size_t)w->fs.width * (size_t)w->fs.height;

	for (size_t i = 0; i < n; i++)
		if (px[i] > maxdn)
			return facet_err_set(err, -ERANGE, "%s: pixel (%zu, %zu) = %u exceeds 2^%d - 1",
					     w->fs.dir, i % (size_t)w->fs.width, i / (size_t)w->fs.width,
					     px[i], w->fs.bit_depth);
	return 0;
}

static int write_frame_png(struct facet_frameset_writer *w, const char *path, const uint16_t *px,
			   struct facet_err *err)
{
	size_t n = (size_t)w->fs.width * (size_t)w->fs.height;
	struct facet_image img = { .width = w->fs.width, .height = w->fs.height, .channels = 1,
				   .type = FACET_SAMPLE_U16, .data = (void *)px };

	if (w->fs.bit_depth <= 8) {
		if (!w->px8 && !(w->px8 = malloc(n)))
			return facet_err_set(err, -ENOMEM, "out of memory");
		for (size_t i = 0; i < n; i++)
			w->px8[i] = (uint8_t)px[i];
		img.type = FACET_SAMPLE_U8;
		img.data = w->px8;
	}
	if (w->raw) /* binary PGM: a copy with the bytes swapped, nothing to deflate */
		return facet_image_write_pgm(path, &img, err);
	/* sBIT: the camera's significant bits (12-bit data in 16-bit PNG). */
	return facet_image_write_png_meta(path, &img,
					  &(struct facet_image_meta){ .significant_bits = w->fs.bit_depth },
					  err);
}

static bool light_id_ok(const char *s)
{
	size_t n = strlen(s);
	return n > 0 && n < FACET_ID_MAX && !strchr(s, '/') && !strstr(s, "..");
}

static int append_frame(struct facet_frameset_writer *w, const struct facet_frame_info *fi,
			struct facet_err *err)
{
	if (w->fs.n_frames == w->cap) {
		size_t cap = w->cap ? 2 * w->cap : 64;
		void *p = realloc(w->fs.frames, cap * sizeof(*w->fs.frames));
		if (!p)
			return facet_err_set(err, -ENOMEM, "out of memory");
		w->fs.frames = p;
		w->cap = cap;
	}
	w->fs.frames[w->fs.n_frames++] = *fi;
	return 0;
}

int facet_frameset_writer_add(struct facet_frameset_writer *w, const char *light,
			      double exposure_us, double gain_db, int64_t timestamp_ns,
			      const uint16_t *pixels, struct facet_err *err)
{
	struct facet_frame_info fi = { .exposure_us = exposure_us, .gain_db = gain_db,
				       .timestamp_ns = timestamp_ns };
	char path[FACET_PATH_MAX + 300];
	int r;

	if (light && !light_id_ok(light))
		return facet_err_set(err, -EINVAL, "%s: light id \"%s\" cannot name a frame file",
				     w->fs.dir, light);
	if (!(exposure_us > 0) || !isfinite(exposure_us) || !isfinite(gain_db) || timestamp_ns < 0)
		return facet_err_set(err, -EINVAL, "%s: bad frame exposure %g us / gain %g dB / time %lld",
				     w->fs.dir, exposure_us, gain_db, (long long)timestamp_ns);
	if ((r = check_pixels(w, pixels, err)) < 0)
		return r;
	if (frame_name(&w->fs, light, exposure_us, w->raw ? "pgm" : "png", fi.file, sizeof(fi.file)) < 0)
		return facet_err_set(err, -ENAMETOOLONG, "%s: frame name too long", w->fs.dir);
	snprintf(fi.light, sizeof(fi.light), "%s", light ? light : "");
	facet_frameset_path(w->fs.dir, fi.file, path, sizeof(path));
	if ((r = write_frame_png(w, path, pixels, err)) < 0)
		return r;
	return append_frame(w, &fi, err);
}

int facet_frameset_writer_finish(struct facet_frameset_writer *w, struct facet_err *err)
{
	int fd;

	if (w->fs.n_frames == 0)
		return facet_err_set(err, -EINVAL, "%s: no frames to write", w->fs.dir);
	/* Frames reach the disk before the manifest that names them. */
	fd = open(w->fs.dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
	if (fd >= 0) {
		syncfs(fd);
		close(fd);
	}
	return facet_frameset_write_manifest(&w->fs, err);
}

const struct facet_frameset *facet_frameset_writer_frameset(const struct facet_frameset_writer *w)
{
	return &w->fs;
}

void facet_frameset_writer_free(struct facet_frameset_writer *w)
{
	if (!w)
		return;
	free(w->fs.frames);
	free(w->px8);
	free(w);
}
