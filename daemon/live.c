#include "daemon/live.h"

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <unistd.h>

#include <png.h>
#include <turbojpeg.h>

#include "common/buf.h"
#include "daemon/log.h"
#include "io/frameset.h"
#include "io/image.h"

#define CACHE_MAX_BYTES (256u << 20)   /* frames kept decoded in memory */
#define JPEG_QUALITY 80

/* What the thread hands to the loop (guarded by mtx). */
struct encoded {
	unsigned char *jpeg;
	size_t len;
};

/* Replay frames never change: each is encoded and measured once. */
struct frame_memo {
	struct encoded jpeg[2];    /* plain, saturation overlay */
	bool measured;
	double focus, sat_fraction;
	uint32_t hist[FACETD_LIVE_HIST_BINS];
};

struct facetd_live {
	sd_event_source *src;
	int efd;
	facetd_live_ready_fn *ready;
	void *user;
	struct facet_config *cfg;
	struct facet_frameset *fs;
	uint16_t **cache;          /* per frame of fs, NULL until read (thread only) */
	struct frame_memo *memo;   /* per frame of fs: its JPEGs and statistics */
	size_t cache_bytes;
	pthread_t thread;
	bool started;
	pthread_mutex_t mtx;
	pthread_cond_t cond;
	/* Guarded by mtx. */
	bool quit, want, busy;
	int want_light;
	bool want_paused, want_overlay;
	struct encoded out_plain, out_overlay;
	bool out_paused;
	int out_light;
	uint64_t frames;
	double focus, sat_fraction;
	uint32_t hist[FACETD_LIVE_HIST_BINS];
	/* Loop thread only. */
	struct facetd_live_frame *latest[2];
	uint64_t seq;
	size_t cycle;              /* next frame of the light's list */
	/* Thread only: the last frame shown, for the paused view. */
	uint16_t *last;
	uint8_t lut[65536];        /* DN -> display grey, full scale at saturation */
	tjhandle tj;
};

/* --- a 5x7 font for the labels ----------------------------------------- */

struct glyph {
	char c;
	uint8_t rows[7];           /* 5 bits each, MSB = left column */
};

static const struct glyph font[] = {
	{ 'A', { 0x0e, 0x11, 0x11, 0x1f, 0x11, 0x11, 0x11 } },
	{ 'D', { 0x1e, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1e } },
	{ 'E', { 0x1f, 0x10, 0x10, 0x1e, 0x10, 0x10, 0x1f } },
	{ 'G', { 0x0e, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0f } },
	{ 'I', { 0x0e, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0e } },
	{ 'L', { 0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1f } },
	{ 'M', { 0x11, 0x1b, 0x15, 0x15, 0x11, 0x11, 0x11 } },
	{ 'N', { 0x11, 0x19, 0x15, 0x13, 0x11, 0x11, 0x11 } },
	{ 'P', { 0x1e, 0x11, 0x11, 0x1e, 0x10, 0x10, 0x10 } },
	{ 'R', { 0x1e, 0x11, 0x11, 0x1e, 0x14, 0x12, 0x11 } },
	{ 'S', { 0x0f, 0x10, 0x10, 0x0e, 0x01, 0x01, 0x1e } },
	{ 'T', { 0x1f, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04 } },
	{ 'U', { 0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0e } },
	{ '-', { 0x00, 0x00, 0x00, 0x1f, 0x00, 0x00, 0x00 } },
};

static const uint8_t *glyph_rows(char c)
{
	for (size_t i = 0; i < sizeof(font) / sizeof(font[0]); i++)
		if (font[i].c == c)
			return font[i].rows;
	return NULL;   /* space */
}

/* White text at (x0, y0), each font pixel a scale x scale block. */
static void draw_text(uint8_t *img, int w, int h, int x0, int y0, int scale, const char *text)
{
	for (int k = 0; text[k]; k++) {
		const uint8_t *rows = glyph_rows(text[k]);
		for (int r = 0; rows && r < 7; r++)
			for (int col = 0; col < 5; col++) {
				if (!(rows[r] & (0x10 >> col)))
					continue;
				for (int dy = 0; dy < scale; dy++)
					for (int dx = 0; dx < scale; dx++) {
						int x = x0 + (k * 6 + col) * scale + dx, y = y0 + r * scale + dy;
						if (x >= 0 && x < w && y >= 0 && y < h)
							img[(size_t)y * (size_t)w + (size_t)x] = 255;
					}
			}
	}
}

/* --- frames -------------------------------------------------------------- */

static int read_frame(struct facetd_live *l, size_t i, uint16_t *dst, struct facet_err *err)
{
	const struct facet_frameset *fs = l->fs;
	size_t n = (size_t)fs->width * (size_t)fs->height;
	char path[FACET_PATH_MAX + 256];
	struct facet_image img = { 0 };
	int r;

	facet_frameset_path(fs->dir, fs->frames[i].file, path, sizeof(path));
	if ((r = facet_image_read(path, &img, err)) < 0)
		return r;
	if (img.width != fs->width || img.height != fs->height || img.channels != 1 ||
	    img.type == FACET_SAMPLE_F32) {
		facet_image_free(&img);
		return facet_err_set(err, -EINVAL, "%s: not a %dx%d integer frame", path, fs->width,
				     fs->height);
	}
	for (size_t k = 0; k < n; k++)
		dst[k] = img.type == FACET_SAMPLE_U8 ? ((uint8_t *)img.data)[k] : ((uint16_t *)img.data)[k];
	facet_image_free(&img);
	return 0;
}

static bool frame_matches(const struct facetd_live *l, size_t i, int light)
{
	const char *id = l->fs->frames[i].light;

	if (light < 0 || light >= l->cfg->n_lights)
		return id[0] == '\0';
	return !strcmp(id, l->cfg->lights[light].id);
}

/* Index of the frame after *cycle under light, or -1 when there is none. */
static long pick_frame(struct facetd_live *l, int light, size_t *cycle)
{
	size_t n = l->fs->n_frames;

	for (size_t k = 0; k < n; k++) {
		size_t i = (*cycle + k) % n;
		if (frame_matches(l, i, light)) {
			*cycle = i + 1;
			return (long)i;
		}
	}
	return -1;
}

/* The frame's pixels (cached), or NULL with a black frame in scratch. */
static const uint16_t *frame_pixels(struct facetd_live *l, long i, uint16_t *scratch)
{
	size_t n = (size_t)l->fs->width * (size_t)l->fs->height;
	struct facet_err err = { "" };

	if (i < 0) {
		memset(scratch, 0, n * sizeof(*scratch));
		return scratch;
	}
	if (l->cache[i])
		return l->cache[i];
	if (l->cache_bytes + n * sizeof(uint16_t) <= CACHE_MAX_BYTES &&
	    (l->cache[i] = malloc(n * sizeof(uint16_t)))) {
		if (read_frame(l, (size_t)i, l->cache[i], &err) == 0) {
			l->cache_bytes += n * sizeof(uint16_t);
			return l->cache[i];
		}
		free(l->cache[i]);
		l->cache[i] = NULL;
	} else if (read_frame(l, (size_t)i, scratch, &err) == 0) {
		return scratch;
	}
	log_warn("live view: %s", err.msg);
	memset(scratch, 0, n * sizeof(*scratch));
	return scratch;
}

/* Focus (variance of the Laplacian), histogram and saturated fraction. */
static void measure(struct facetd_live *l, const uint16_t *px, struct frame_memo *memo)
{
	int w = l->fs->width, h = l->fs->height;
	double sat = l->cfg->camera.saturation;
	int64_t s = 0, m = 0;
	double s2 = 0;
	uint32_t hist[FACETD_LIVE_HIST_BINS] = { 0 };
	size_t nsat = 0, n = (size_t)w * (size_t)h;
	int shift = l->cfg->camera.bit_depth > 6 ? l->cfg->camera.bit_depth - 6 : 0;

	for (size_t k = 0; k < n; k++) {
		unsigned b = px[k] >> shift;   /* 64 bins over [0, 2^bit_depth) */
		hist[b < FACETD_LIVE_HIST_BINS ? b : FACETD_LIVE_HIST_BINS - 1]++;
		nsat += px[k] >= sat;
	}
	for (int y = 1; y < h - 1; y++) {
		const uint16_t *p = px + (size_t)y * (size_t)w;
		int64_t rs = 0, rs2 = 0;
		for (int x = 1; x < w - 1; x++) {
			int32_t lap = 4 * p[x] - p[x - 1] - p[x + 1] - p[x - w] - p[x + w];
			rs += lap;
			rs2 += (int64_t)lap * lap;
		}
		s += rs;
		s2 += (double)rs2;
		m += w - 2;
	}
	memcpy(memo->hist, hist, sizeof(hist));
	memo->sat_fraction = (double)nsat / (double)n;
	memo->focus = m > 0 ? s2 / (double)m - ((double)s / (double)m) * ((double)s / (double)m) : 0;
	memo->measured = true;
}

static int encode(struct facetd_live *l, const uint8_t *img, int pf, struct encoded *out)
{
	unsigned char *buf = NULL;
	unsigned long len = 0;

	if (tjCompress2(l->tj, img, l->fs->width, 0, l->fs->height, pf, &buf, &len,
			pf == TJPF_GRAY ? TJSAMP_GRAY : TJSAMP_420, JPEG_QUALITY, TJFLAG_FASTDCT) < 0) {
		log_warn("live view: JPEG: %s", tjGetErrorStr2(l->tj));
		tjFree(buf);
		return -EIO;
	}
	out->jpeg = buf;
	out->len = len;
	return 0;
}

static int copy_encoded(const struct encoded *from, struct encoded *to)
{
	if (!(to->jpeg = tjAlloc((int)from->len)))
		return -ENOMEM;
	memcpy(to->jpeg, from->jpeg, from->len);
	to->len = from->len;
	return 0;
}

/* Grey (dimmed and labelled when paused) and, with overlay, red where
 * saturated; encoded into out[0] and out[1]. */
static int render(struct facetd_live *l, const uint16_t *px, bool paused, bool overlay,
		  struct encoded out[2])
{
	int w = l->fs->width, h = l->fs->height;
	size_t n = (size_t)w * (size_t)h;
	double sat = l->cfg->camera.saturation;
	uint8_t *gray = malloc(n), *rgb = overlay ? malloc(3 * n) : NULL;
	int r = -ENOMEM;

	if (!gray || (overlay && !rgb))
		goto out;
	for (size_t k = 0; k < n; k++)
		gray[k] = paused ? (uint8_t)(l->lut[px[k]] * 3 / 10) : l->lut[px[k]];
	if (paused) {
		int sc = w >= 480 ? 3 : 1;
		draw_text(gray, w, h, 8 * sc, 8 * sc, sc, "PAUSED - MEASURING");
	}
	if (overlay)
		for (size_t k = 0; k < n; k++) {
			bool hot = !paused && px[k] >= sat;
			rgb[3 * k] = hot ? 255 : gray[k];
			rgb[3 * k + 1] = hot ? 0 : gray[k];
			rgb[3 * k + 2] = hot ? 0 : gray[k];
		}
	r = encode(l, gray, TJPF_GRAY, &out[0]);
	if (r == 0 && overlay)
		r = encode(l, rgb, TJPF_RGB, &out[1]);
out:
	free(gray);
	free(rgb);
	return r;
}

/* One frame of the variants asked for; a frame set's frames from memo. */
static void make_frame(struct facetd_live *l, int light, bool paused, bool overlay, size_t *cycle)
{
	size_t n = (size_t)l->fs->width * (size_t)l->fs->height;
	uint16_t *scratch = malloc(n * sizeof(uint16_t));
	struct encoded out[2] = { { 0 } };
	struct frame_memo black = { 0 }, *memo = &black;
	long i = -1;
	int r = -ENOMEM;

	if (!scratch)
		goto out;
	if (!paused) {
		i = pick_frame(l, light, cycle);
		memo = i >= 0 ? &l->memo[i] : &black;
		if (!memo->jpeg[0].jpeg || (overlay && !memo->jpeg[1].jpeg) || !memo->measured) {
			const uint16_t *px = frame_pixels(l, i, scratch);
			memcpy(l->last, px, n * sizeof(uint16_t));
			if (!memo->measured)
				measure(l, px, memo);
			if (!memo->jpeg[0].jpeg || (overlay && !memo->jpeg[1].jpeg)) {
				struct encoded fresh[2] = { { 0 } };
				if ((r = render(l, px, false, overlay, fresh)) < 0)
					goto out;
				for (int k = 0; k < 2; k++)
					if (fresh[k].jpeg) {
						tjFree(memo->jpeg[k].jpeg);
						memo->jpeg[k] = fresh[k];
					}
			}
		} else {
			memcpy(l->last, frame_pixels(l, i, scratch), n * sizeof(uint16_t));
		}
		r = copy_encoded(&memo->jpeg[0], &out[0]);
		if (r == 0 && overlay)
			r = copy_encoded(&memo->jpeg[1], &out[1]);
	} else {
		r = render(l, l->last, true, overlay, out);
	}
	if (r < 0)
		goto out;
	pthread_mutex_lock(&l->mtx);
	tjFree(l->out_plain.jpeg);
	tjFree(l->out_overlay.jpeg);
	l->out_plain = out[0];
	l->out_overlay = out[1];
	l->out_paused = paused;
	l->out_light = light;
	if (!paused) {
		memcpy(l->hist, memo->hist, sizeof(l->hist));
		l->focus = memo->focus;
		l->sat_fraction = memo->sat_fraction;
	}
	l->frames++;
	pthread_mutex_unlock(&l->mtx);
	out[0].jpeg = out[1].jpeg = NULL;
out:
	for (int k = 0; k < 2; k++)
		tjFree(out[k].jpeg);
	if (memo == &black)
		for (int k = 0; k < 2; k++)
			tjFree(black.jpeg[k].jpeg);
	free(scratch);
}

static void *live_main(void *arg)
{
	struct facetd_live *l = arg;
	size_t cycle = 0;
	uint64_t one = 1;

	pthread_mutex_lock(&l->mtx);
	for (;;) {
		int light;
		bool paused, overlay;
		while (!l->quit && !l->want)
			pthread_cond_wait(&l->cond, &l->mtx);
		if (l->quit)
			break;
		l->want = false;
		l->busy = true;
		light = l->want_light;
		paused = l->want_paused;
		overlay = l->want_overlay;
		pthread_mutex_unlock(&l->mtx);
		make_frame(l, light, paused, overlay, &cycle);
		if (write(l->efd, &one, sizeof(one)) < 0 && errno != EAGAIN)
			log_warn("live view: eventfd: %s", strerror(errno));
		pthread_mutex_lock(&l->mtx);
		l->busy = false;
	}
	pthread_mutex_unlock(&l->mtx);
	return NULL;
}

/* --- loop side ------------------------------------------------------------ */

static struct facetd_live_frame *frame_new(struct encoded *e, uint64_t seq, bool paused,
					   bool overlay, int light)
{
	struct facetd_live_frame *f = calloc(1, sizeof(*f));

	if (!f)
		return NULL;
	f->refs = 1;
	f->seq = seq;
	f->paused = paused;
	f->overlay = overlay;
	f->light = light;
	f->len = e->len;
	f->jpeg = e->jpeg;
	e->jpeg = NULL;
	e->len = 0;
	return f;
}

static int on_ready(sd_event_source *src, int fd, uint32_t revents, void *user)
{
	struct facetd_live *l = user;
	struct encoded plain, over;
	uint64_t v;
	bool paused;
	int light;

	(void)src;
	(void)revents;
	while (read(fd, &v, sizeof(v)) > 0)
		;
	pthread_mutex_lock(&l->mtx);
	plain = l->out_plain;
	over = l->out_overlay;
	l->out_plain = l->out_overlay = (struct encoded){ 0 };
	paused = l->out_paused;
	light = l->out_light;
	pthread_mutex_unlock(&l->mtx);
	l->seq++;
	for (int k = 0; k < 2; k++) {
		struct encoded *e = k ? &over : &plain;
		if (!e->jpeg)
			continue;
		facetd_live_frame_unref(l->latest[k]);
		l->latest[k] = frame_new(e, l->seq, paused, k == 1, light);
		tjFree(e->jpeg);
	}
	l->ready(l->user);
	return 0;
}

int facetd_live_new(sd_event *ev, const struct facet_config *cfg, facetd_live_ready_fn *ready,
		    void *user, struct facetd_live **out, struct facet_err *err)
{
	struct facetd_live *l;
	size_t n;
	int r;

	if (strcmp(cfg->camera.driver, "replay"))
		return facet_err_set(err, -ENOTSUP, "the live view shows replay frame sets only; "
				     "camera %s is read by measurements alone", cfg->camera.driver);
	if (!(l = calloc(1, sizeof(*l))))
		return facet_err_set(err, -ENOMEM, "out of memory");
	pthread_mutex_init(&l->mtx, NULL);
	pthread_cond_init(&l->cond, NULL);
	l->efd = -1;
	l->ready = ready;
	l->user = user;
	if (!(l->cfg = facet_config_dup(cfg))) {
		r = facet_err_set(err, -ENOMEM, "out of memory");
		goto fail;
	}
	/* The replay device is "DIR?options" (frame period, latency, drops...):
	 * the options shape the camera's timing; the live view shows DIR. */
	char dir[FACET_PATH_MAX];
	snprintf(dir, sizeof(dir), "%.*s", (int)strcspn(cfg->camera.device, "?"), cfg->camera.device);
	if ((r = facet_frameset_read(dir, &l->fs, err)) < 0)
		goto fail;
	n = (size_t)l->fs->width * (size_t)l->fs->height;
	for (unsigned v = 0; v < 65536; v++) {
		double g = v * 255.0 / cfg->camera.saturation;
		l->lut[v] = (uint8_t)(g >= 255 ? 255 : g);
	}
	l->cache = calloc(l->fs->n_frames ? l->fs->n_frames : 1, sizeof(*l->cache));
	l->memo = calloc(l->fs->n_frames ? l->fs->n_frames : 1, sizeof(*l->memo));
	l->last = calloc(n, sizeof(uint16_t));
	l->tj = tjInitCompress();
	if (!l->cache || !l->memo || !l->last || !l->tj) {
		r = facet_err_set(err, -ENOMEM, "out of memory");
		goto fail;
	}
	l->efd = eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
	if (l->efd < 0 || (r = sd_event_add_io(ev, &l->src, l->efd, EPOLLIN, on_ready, l)) < 0) {
		r = facet_err_set(err, l->efd < 0 ? -errno : r, "live view: eventfd");
		goto fail;
	}
	if ((r = -pthread_create(&l->thread, NULL, live_main, l)) < 0) {
		facet_err_set(err, r, "live view thread: %s", strerror(-r));
		goto fail;
	}
	l->started = true;
	*out = l;
	return 0;
fail:
	facetd_live_free(l);
	return r;
}

void facetd_live_free(struct facetd_live *l)
{
	if (!l)
		return;
	if (l->started) {
		pthread_mutex_lock(&l->mtx);
		l->quit = true;
		pthread_cond_signal(&l->cond);
		pthread_mutex_unlock(&l->mtx);
		pthread_join(l->thread, NULL);
	}
	sd_event_source_disable_unref(l->src);
	if (l->efd >= 0)
		close(l->efd);
	for (size_t i = 0; l->cache && i < l->fs->n_frames; i++)
		free(l->cache[i]);
	for (size_t i = 0; l->memo && i < l->fs->n_frames; i++) {
		tjFree(l->memo[i].jpeg[0].jpeg);
		tjFree(l->memo[i].jpeg[1].jpeg);
	}
	free(l->memo);
	free(l->cache);
	free(l->last);
	tjFree(l->out_plain.jpeg);
	tjFree(l->out_overlay.jpeg);
	facetd_live_frame_unref(l->latest[0]);
	facetd_live_frame_unref(l->latest[1]);
	if (l->tj)
		tjDestroy(l->tj);
	facet_frameset_free(l->fs);
	facet_config_free(l->cfg);
	pthread_cond_destroy(&l->cond);
	pthread_mutex_destroy(&l->mtx);
	free(l);
}

void facetd_live_request(struct facetd_live *l, int light, bool paused, bool overlay)
{
	pthread_mutex_lock(&l->mtx);
	if (!l->want && !l->busy) {
		l->want = true;
		l->want_light = light;
		l->want_paused = paused;
		l->want_overlay = overlay;
		pthread_cond_signal(&l->cond);
	}
	pthread_mutex_unlock(&l->mtx);
}

struct facetd_live_frame *facetd_live_latest(struct facetd_live *l, bool overlay)
{
	struct facetd_live_frame *f = l->latest[overlay ? 1 : 0];

	if (f)
		f->refs++;
	return f;
}

void facetd_live_frame_unref(struct facetd_live_frame *f)
{
	if (f && --f->refs == 0) {
		tjFree(f->jpeg);
		free(f);
	}
}

uint64_t facetd_live_frames(struct facetd_live *l)
{
	uint64_t n;

	pthread_mutex_lock(&l->mtx);
	n = l->frames;
	pthread_mutex_unlock(&l->mtx);
	return n;
}

json_t *facetd_live_stats_json(struct facetd_live *l)
{
	json_t *bins = json_array(), *o;
	const struct facetd_live_frame *f = l->latest[0];

	pthread_mutex_lock(&l->mtx);
	for (int i = 0; i < FACETD_LIVE_HIST_BINS; i++)
		json_array_append_new(bins, json_integer(l->hist[i]));
	o = json_pack("{s:I, s:o, s:b, s:f, s:f, s:{s:f, s:o}}", "frames", (json_int_t)l->frames,
		      "light", f && f->light >= 0 && f->light < l->cfg->n_lights ?
				       json_string(l->cfg->lights[f->light].id) : json_null(),
		      "paused", f && f->paused, "focus", l->focus, "saturated_fraction",
		      l->sat_fraction, "histogram", "max", ldexp(1.0, l->cfg->camera.bit_depth),
		      "bins", bins);
	pthread_mutex_unlock(&l->mtx);
	return o;
}

/* --- snapshot ------------------------------------------------------------- */

struct membuf {
	char *p;
	size_t len, cap;
	bool failed;
};

static void png_write_mem(png_structp png, png_bytep data, png_size_t n)
{
	struct membuf *m = png_get_io_ptr(png);

	if (m->failed)
		return;
	if (facet_buf_reserve(&m->p, &m->cap, m->len + n, 65536) < 0) {
		m->failed = true;
		return;
	}
	memcpy(m->p + m->len, data, n);
	m->len += n;
}

static void png_flush_mem(png_structp png)
{
	(void)png;
}

static int png16(const uint16_t *px, int w, int h, struct membuf *m)
{
	png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, NULL, NULL, NULL);
	png_infop info = png ? png_create_info_struct(png) : NULL;
	uint8_t *row = malloc((size_t)w * 2);

	if (!png || !info || !row || setjmp(png_jmpbuf(png))) {
		png_destroy_write_struct(&png, &info);
		free(row);
		return -ENOMEM;
	}
	png_set_write_fn(png, m, png_write_mem, png_flush_mem);
	png_set_compression_level(png, 1);
	png_set_IHDR(png, info, (png_uint_32)w, (png_uint_32)h, 16, PNG_COLOR_TYPE_GRAY,
		     PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
	png_write_info(png, info);
	for (int y = 0; y < h; y++) {
		for (int x = 0; x < w; x++) {   /* PNG is big-endian */
			uint16_t v = px[(size_t)y * (size_t)w + (size_t)x];
			row[2 * x] = (uint8_t)(v >> 8);
			row[2 * x + 1] = (uint8_t)v;
		}
		png_write_row(png, row);
	}
	png_write_end(png, NULL);
	png_destroy_write_struct(&png, &info);
	free(row);
	return m->failed ? -ENOMEM : 0;
}

int facetd_live_snapshot_png(struct facetd_live *l, int light, unsigned char **out, size_t *len,
			     struct facet_err *err)
{
	size_t n = (size_t)l->fs->width * (size_t)l->fs->height;
	uint16_t *px = calloc(n, sizeof(uint16_t));
	struct membuf m = { 0 };
	size_t cycle = 0;
	long i;
	int r;

	if (!px)
		return facet_err_set(err, -ENOMEM, "out of memory");
	/* Read here, not from the thread's cache: the loop owns nothing of it. */
	i = pick_frame(l, light, &cycle);
	if (i >= 0 && (r = read_frame(l, (size_t)i, px, err)) < 0) {
		free(px);
		return r;
	}
	r = png16(px, l->fs->width, l->fs->height, &m);
	free(px);
	if (r < 0) {
		free(m.p);
		return facet_err_set(err, r, "PNG: out of memory");
	}
	*out = (unsigned char *)m.p;
	*len = m.len;
	return 0;
}
