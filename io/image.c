/* Image files: PNG (libpng), TIFF (libtiff), PGM P5 (by hand).
 *
 * Every decoder delivers runs of samples to one "sink", which either stores
 * them in a freshly allocated struct facet_image (native sample type) or
 * converts them straight into the caller's float buffer (the merge's hot
 * path: one row or tile of scratch, no full-image copy). */
#include "io/image.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <libdeflate.h>
#include <png.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <tiffio.h>
#include <unistd.h>

#include "common/fsutil.h"
#include "common/parse.h"

/* Far above any camera; keeps w*h*4 bytes well inside size_t and int. */
#define MAX_SIDE 65536
#define MAX_PIXELS (1u << 28)

/* ---- sink ---------------------------------------------------------------- */

struct sink {
	const char *path;
	struct facet_err *err;
	int fd;                       /* the open file (read_any) */
	off_t file_size;
	/* f32 mode: dst != NULL, the image must be exactly want_w x want_h;
	 * image mode: the same when want_w > 0 (checked from the header). */
	float *dst;
	int want_w, want_h;
	const char *size_source;      /* "expected" / "manifest says" */
	/* image mode; reuse: img may hold a buffer of a previous read, kept
	 * when the new image has its size and sample type */
	struct facet_image *img;
	bool reuse;
	int w, h;
	enum facet_sample_type type;
};

static size_t sample_size(enum facet_sample_type t)
{
	return t == FACET_SAMPLE_U8 ? 1 : t == FACET_SAMPLE_U16 ? 2 : 4;
}

static const char *type_name(enum facet_sample_type t)
{
	return t == FACET_SAMPLE_U8 ? "8-bit" : t == FACET_SAMPLE_U16 ? "16-bit" : "float";
}

static int check_dims(const char *path, long w, long h, struct facet_err *err)
{
	if (w <= 0 || h <= 0 || w > MAX_SIDE || h > MAX_SIDE || (size_t)w * (size_t)h > MAX_PIXELS)
		return facet_err_set(err, -EINVAL, "%s: unsupported image size %ldx%ld", path, w, h);
	return 0;
}

/* Called once the header is known: validates and allocates. */
static int sink_begin(struct sink *s, int w, int h, int channels, enum facet_sample_type type)
{
	int r = check_dims(s->path, w, h, s->err);

	if (r < 0)
		return r;
	if (channels != 1)
		return facet_err_set(s->err, -EINVAL, "%s: %d channels, expected 1", s->path, channels);
	s->w = w;
	s->h = h;
	s->type = type;
	/* From the header, before a byte of pixel data is decoded. */
	if ((s->dst || s->want_w > 0) && (w != s->want_w || h != s->want_h))
		return facet_err_set(s->err, -EINVAL, "%s: %dx%d, %s %dx%d", s->path, w, h,
				     s->size_source, s->want_w, s->want_h);
	if (s->dst)
		return 0;
	if (s->reuse && s->img->data && s->img->width == w && s->img->height == h &&
	    s->img->channels == 1 && s->img->type == type)
		return 0;
	if (s->reuse)
		facet_image_free(s->img);
	/* h bytes more than the samples: room for a PNG's raw rows (a filter
	 * byte each), which the fast path inflates into this buffer */
	s->img->data = malloc((size_t)w * (size_t)h * sample_size(type) + (size_t)h);
	if (!s->img->data)
		return facet_err_set(s->err, -ENOMEM, "%s: out of memory", s->path);
	s->img->width = w;
	s->img->height = h;
	s->img->channels = 1;
	s->img->type = type;
	return 0;
}

static int check_finite(const struct sink *s, const float *v, int x0, int y, int n)
{
	for (int i = 0; i < n; i++)
		if (!isfinite(v[i]))
			return facet_err_set(s->err, -EINVAL, "%s: %s at (%d, %d)", s->path,
					     isnan(v[i]) ? "NaN" : "Inf", x0 + i, y);
	return 0;
}

/* Stores n samples of s->type starting at (x0, y). */
static int sink_store(struct sink *s, int x0, int y, const void *src, int n)
{
	size_t at = (size_t)y * (size_t)s->w + (size_t)x0;

	if (s->type == FACET_SAMPLE_F32) {
		float tmp[256];
		/* memcpy through a local: src may be unaligned inside a tile buffer */
		for (int i = 0; i < n; i += 256) {
			int k = n - i < 256 ? n - i : 256;
			memcpy(tmp, (const char *)src + (size_t)i * 4, (size_t)k * 4);
			int r = check_finite(s, tmp, x0 + i, y, k);
			if (r < 0)
				return r;
		}
	}
	if (!s->dst) {
		size_t ss = sample_size(s->type);
		memcpy((char *)s->img->data + at * ss, src, (size_t)n * ss);
		return 0;
	}
	float *d = s->dst + at;
	if (s->type == FACET_SAMPLE_U8) {
		const uint8_t *p = src;
		for (int i = 0; i < n; i++)
			d[i] = p[i];
	} else if (s->type == FACET_SAMPLE_U16) {
		const uint16_t *p = src;
		for (int i = 0; i < n; i++)
			d[i] = p[i];
	} else {
		memcpy(d, src, (size_t)n * 4);
	}
	return 0;
}

/* ---- PNG ----------------------------------------------------------------- */

struct png_ctx {
	FILE *f;
	const char *path;
	bool truncated;
	char msg[200];
	png_bytep row;
	/* The chunk structure of what libpng reads, followed byte by byte:
	 * once the last row is decoded (libpng has then finished the zlib
	 * stream and its IDAT), another IDAT is data libpng would skip. */
	uint64_t skip;                /* bytes left in the signature, data or CRC */
	uint8_t hdr[8];
	unsigned hdr_n;
	bool rows_done, extra_idat;
};

static void png_on_error(png_structp png, png_const_charp msg)
{
	struct png_ctx *c = png_get_error_ptr(png);
	snprintf(c->msg, sizeof(c->msg), "%s", msg);
	png_longjmp(png, 1);
}

static void png_on_warning(png_structp png, png_const_charp msg)
{
	(void)png;
	(void)msg; /* benign (e.g. unknown chunks); never printed by library code */
}

static void png_track_chunks(struct png_ctx *c, const uint8_t *p, size_t len)
{
	while (len > 0) {
		if (c->skip > 0) {
			size_t k = c->skip < len ? (size_t)c->skip : len;
			c->skip -= k;
			p += k;
			len -= k;
			continue;
		}
		c->hdr[c->hdr_n++] = *p++;
		len--;
		if (c->hdr_n < 8)
			continue;
		c->hdr_n = 0;
		/* data, then a 4-byte CRC */
		c->skip = ((uint64_t)c->hdr[0] << 24 | (uint64_t)c->hdr[1] << 16 |
			   (uint64_t)c->hdr[2] << 8 | c->hdr[3]) + 4;
		if (c->rows_done && memcmp(c->hdr + 4, "IDAT", 4) == 0)
			c->extra_idat = true;
	}
}

static void png_read_data(png_structp png, png_bytep data, size_t len)
{
	struct png_ctx *c = png_get_io_ptr(png);
	if (fread(data, 1, len, c->f) != len) {
		c->truncated = true;
		png_error(png, "truncated");
	}
	png_track_chunks(c, data, len);
	if (c->extra_idat)
		png_error(png, "IDAT data after the end of the image");
}

static int png_header_check(struct png_ctx *c, png_structp png, png_infop info, struct sink *s)
{
	png_uint_32 w, h;
	int depth, ctype;

	png_get_IHDR(png, info, &w, &h, &depth, &ctype, NULL, NULL, NULL);
	if (ctype == PNG_COLOR_TYPE_PALETTE)
		return facet_err_set(s->err, -EINVAL, "%s: palette PNG, expected greyscale", c->path);
	if (ctype & PNG_COLOR_MASK_COLOR)
		return facet_err_set(s->err, -EINVAL, "%s: colour PNG, expected greyscale", c->path);
	if (ctype & PNG_COLOR_MASK_ALPHA)
		return facet_err_set(s->err, -EINVAL, "%s: PNG with alpha, expected plain greyscale",
				     c->path);
	if (depth != 8 && depth != 16)
		return facet_err_set(s->err, -EINVAL, "%s: %d-bit PNG, expected 8 or 16 bits", c->path,
				     depth);
	if (png_get_interlace_type(png, info) != PNG_INTERLACE_NONE)
		return facet_err_set(s->err, -EINVAL, "%s: interlaced PNG is not supported", c->path);
#if __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
	if (depth == 16)
		png_set_swap(png); /* PNG stores big-endian; we want host order */
#endif
	png_read_update_info(png, info);
	return sink_begin(s, (int)w, (int)h, 1, depth == 8 ? FACET_SAMPLE_U8 : FACET_SAMPLE_U16);
}

/* Everything that can longjmp lives in here; the caller owns cleanup. */
static int png_decode(struct png_ctx *c, png_structp png, png_infop info, struct sink *s)
{
	int r;

	if (setjmp(png_jmpbuf(png)))
		return c->truncated ? facet_err_set(s->err, -EINVAL, "%s: truncated PNG", c->path)
				    : facet_err_set(s->err, -EINVAL, "%s: bad PNG: %s", c->path, c->msg);
	png_set_read_fn(png, c, png_read_data);
	png_set_user_limits(png, MAX_SIDE, MAX_SIDE);
	/* Strict: "extra compressed data" and the like fail the read instead
	 * of being skipped. */
	png_set_benign_errors(png, 0);
	png_read_info(png, info);
	r = png_header_check(c, png, info, s);
	if (r < 0)
		return r;
	c->row = malloc(png_get_rowbytes(png, info));
	if (!c->row)
		return facet_err_set(s->err, -ENOMEM, "%s: out of memory", c->path);
	for (int y = 0; y < s->h; y++) {
		png_read_row(png, c->row, NULL);
		r = sink_store(s, 0, y, c->row, s->w);
		if (r < 0)
			return r;
	}
	c->rows_done = true;
	png_read_end(png, NULL); /* catches a file cut off after the pixel data */
	return 0;
}

/* The fast path for the frames facet writes: the whole file in memory,
 * the IDAT stream inflated in one call by libdeflate (2-3x zlib's
 * streaming inflate, the Adler-32 checked), rows unfiltered in place and
 * stored straight into the sink. It takes only files it can prove valid
 * (signature, IHDR, at most one well-formed sBIT, non-empty consecutive
 * IDATs, IEND, every CRC, a zlib stream that ends exactly at the last IDAT
 * byte with exactly the image's bytes, filter types 0-4) and leaves
 * everything else, with its precise error message, to libpng: returns 1
 * when it declines. Same pixels as libpng (PNG's filters are exact). */
#define PNG_FAST_MAX_FILE (64u << 20)

static uint32_t be32(const uint8_t *p)
{
	return (uint32_t)p[0] << 24 | (uint32_t)p[1] << 16 | (uint32_t)p[2] << 8 | p[3];
}

struct png_layout {
	uint32_t w, h;
	int depth;
	size_t idat_bytes;            /* the zlib stream's length */
};

/* Walks the chunks of the file image m[0..n) (signature already checked);
 * 0 when the file has exactly the shape the fast path takes. */
static int png_fast_layout(const uint8_t *m, size_t n, struct png_layout *L)
{
	size_t at = 8;
	int seen_sbit = 0, seen_idat = 0;

	for (int first = 1;; first = 0) {
		if (n - at < 12)
			return -1;
		uint32_t len = be32(m + at);
		const uint8_t *type = m + at + 4, *data = m + at + 8;
		if (len > 0x7fffffffu || n - at - 12 < len)
			return -1;
		if (libdeflate_crc32(0, type, (size_t)len + 4) != be32(data + len))
			return -1;
		at += 12 + (size_t)len;
		if (first != !memcmp(type, "IHDR", 4))
			return -1;
		if (first) {
			if (len != 13)
				return -1;
			L->w = be32(data);
			L->h = be32(data + 4);
			L->depth = data[8];
			/* grey, deflate, standard filters, not interlaced */
			if (L->w < 1 || L->w > MAX_SIDE || L->h < 1 || L->h > MAX_SIDE ||
			    (uint64_t)L->w * L->h > MAX_PIXELS || (L->depth != 8 && L->depth != 16) ||
			    data[9] != 0 || data[10] != 0 || data[11] != 0 || data[12] != 0)
				return -1;
			L->idat_bytes = 0;
		} else if (!memcmp(type, "sBIT", 4)) {
			if (seen_sbit++ || seen_idat || len != 1 || data[0] == 0 || data[0] > L->depth)
				return -1;
		} else if (!memcmp(type, "IDAT", 4)) {
			if (len == 0 || seen_idat == 2)
				return -1;
			seen_idat = 1;
			L->idat_bytes += len;
		} else if (!memcmp(type, "IEND", 4)) {
			return seen_idat && len == 0 ? 0 : -1;
		} else {
			return -1;            /* any other chunk: libpng's judgement */
		}
		if (seen_idat && memcmp(type, "IDAT", 4) != 0)
			seen_idat = 2;
	}
}

static inline uint8_t paeth(int a, int b, int c)
{
	int pa = abs(b - c), pb = abs(a - c), pc = abs(a + b - 2 * c);
	return (uint8_t)(pa <= pb && pa <= pc ? a : pb <= pc ? b : c);
}

/* Undoes the filter of one row in place (prev: the row above, unfiltered;
 * zeros for the first row). The left neighbours live in locals, so Sub,
 * Average and Paeth, serial from byte to byte, are not held up by
 * store-to-load forwarding; bpp is a constant after inlining. */
static inline __attribute__((always_inline)) int
png_unfilter_bpp(uint8_t *restrict row, const uint8_t *restrict prev, size_t len, int type,
		 const int bpp)
{
	uint8_t a[2] = { 0, 0 }, c[2] = { 0, 0 };

	switch (type) {
	case 0:
		return 0;
	case 1:
		for (size_t i = 0; i < len; i += (size_t)bpp)
			for (int k = 0; k < bpp; k++)
				row[i + k] = a[k] = (uint8_t)(row[i + k] + a[k]);
		return 0;
	case 2:
		for (size_t i = 0; i < len; i++)
			row[i] = (uint8_t)(row[i] + prev[i]);
		return 0;
	case 3:
		for (size_t i = 0; i < len; i += (size_t)bpp)
			for (int k = 0; k < bpp; k++)
				row[i + k] = a[k] = (uint8_t)(row[i + k] + ((a[k] + prev[i + k]) >> 1));
		return 0;
	case 4:
		for (size_t i = 0; i < len; i += (size_t)bpp)
			for (int k = 0; k < bpp; k++) {
				uint8_t b = prev[i + k];
				row[i + k] = a[k] = (uint8_t)(row[i + k] + paeth(a[k], b, c[k]));
				c[k] = b;
			}
		return 0;
	default:
		return -1;
	}
}

static int png_unfilter(uint8_t *row, const uint8_t *prev, size_t len, int bpp, int type)
{
	return bpp == 2 ? png_unfilter_bpp(row, prev, len, type, 2)
			: png_unfilter_bpp(row, prev, len, type, 1);
}

/* Gathers the IDAT data of m into one zlib stream, in place (each payload
 * moves left over the chunk headers before it), and inflates it into
 * raw; 0 when it fills raw exactly. */
static int png_fast_inflate(uint8_t *m, size_t n, const struct png_layout *L, uint8_t *raw,
			    size_t raw_len)
{
	struct libdeflate_decompressor *d;
	size_t at = 8, k = 0, in_used = 0, out_used = 0;
	uint8_t *z = NULL;
	int r = -1;

	while (k < L->idat_bytes && n - at >= 12) {
		uint32_t len = be32(m + at);
		if (!memcmp(m + at + 4, "IDAT", 4)) {
			if (!z)
				z = m + at + 8;
			memmove(z + k, m + at + 8, len);
			k += len;
		}
		at += 12 + (size_t)len;
	}
	if (!z || k != L->idat_bytes || !(d = libdeflate_alloc_decompressor()))
		return -1;
	if (libdeflate_zlib_decompress_ex(d, z, k, raw, raw_len, &in_used, &out_used) ==
		    LIBDEFLATE_SUCCESS &&
	    in_used == k && out_used == raw_len)
		r = 0;
	libdeflate_free_decompressor(d);
	return r;
}

/* n big-endian 16-bit samples to host order; four at a time (a 64-bit
 * word, its bytes swapped pairwise) on little-endian hosts. */
static void be16_to_host(uint16_t *restrict dst, const uint8_t *restrict src, size_t n)
{
	size_t x = 0;

#if __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
	const uint64_t lo = 0x00ff00ff00ff00ffull;
	for (; x + 4 <= n; x += 4) {
		uint64_t v;
		memcpy(&v, src + 2 * x, 8);
		v = (v & lo) << 8 | (v >> 8 & lo);
		memcpy(dst + x, &v, 8);
	}
#endif
	for (; x < n; x++)
		dst[x] = (uint16_t)(src[2 * x] << 8 | src[2 * x + 1]);
}

/* Unfilters raw row by row into the sink (host-order samples). Each row
 * is unfiltered in place against a copy of the row above and stored from
 * that copy, so the sink may overwrite raw up to the row it stores (raw
 * at the end of the caller's float buffer, or in the image's own buffer:
 * png_read_fast). 16-bit rows go straight into an image's buffer. */
static int png_fast_rows(struct sink *s, const struct png_layout *L, uint8_t *raw, int *declined)
{
	const int bpp = L->depth / 8;
	const size_t rowbytes = (size_t)L->w * (size_t)bpp;
	uint16_t *row16 = bpp == 2 && s->dst ? malloc(L->w * sizeof(uint16_t)) : NULL;
	uint8_t *prev = calloc(rowbytes, 1);       /* zeros above the first row */
	int r = 0;

	if ((bpp == 2 && s->dst && !row16) || !prev) {
		free(row16);
		free(prev);
		return facet_err_set(s->err, -ENOMEM, "%s: out of memory", s->path);
	}
	for (uint32_t y = 0; y < L->h && r == 0; y++) {
		uint8_t *row = raw + (size_t)y * (rowbytes + 1);
		if (png_unfilter(row + 1, prev, rowbytes, bpp, row[0]) < 0) {
			*declined = 1;   /* a bad filter type: libpng says so */
			break;
		}
		memcpy(prev, row + 1, rowbytes);
		if (bpp == 1) {
			r = sink_store(s, 0, (int)y, prev, (int)L->w);
		} else if (!s->dst) {
			be16_to_host((uint16_t *)s->img->data + (size_t)y * L->w, prev, L->w);
		} else {
			be16_to_host(row16, prev, L->w);
			r = sink_store(s, 0, (int)y, row16, (int)L->w);
		}
	}
	free(row16);
	free(prev);
	return r;
}

/* Where the raw rows go, the decoder needs no memory of its own: into a
 * float buffer, the file is read into the buffer's front and the pixel
 * data inflated into its end, converted row by row from the top (float
 * row y ends at or before raw row y + 1, and the file's bytes end before
 * raw begins); into an image, the pixel data is inflated into the image's
 * own buffer (sink_begin leaves a byte a row for the filter types) and
 * stored from the top (sample row y ends before raw row y + 1 begins).
 * Only the file is held besides: allocated, or for a float buffer with
 * room for both, in it. A reused buffer (the merge's, one per decode
 * thread) takes the fast path only for files of at most
 * FACET_PNG_FAST_REUSE_MAX bytes, so that above that the merge's memory
 * stays one frame per thread (libpng's row-by-row path). */
static int png_read_fast(struct sink *s)
{
	struct png_layout L = { 0 };
	size_t n = (size_t)s->file_size, got = 0;
	size_t area = s->dst ? (size_t)s->want_w * (size_t)s->want_h * sizeof(float) : 0;
	uint8_t *m = NULL, *raw = NULL, *own_m = NULL;
	int r = 1, declined = 0;

	if (s->file_size < 8 + 25 + 12 || (uint64_t)s->file_size > PNG_FAST_MAX_FILE ||
	    (s->reuse && (uint64_t)s->file_size > FACET_PNG_FAST_REUSE_MAX))
		return 1;
	/* A size that is not the one expected is libpng's to report, from the
	 * header, before anything is allocated. */
	uint8_t hdr[24];
	if (pread(s->fd, hdr, sizeof(hdr), 0) != (ssize_t)sizeof(hdr) || memcmp(hdr + 12, "IHDR", 4) ||
	    (s->want_w > 0 && (be32(hdr + 16) != (uint32_t)s->want_w ||
			       be32(hdr + 20) != (uint32_t)s->want_h)))
		return 1;
	/* 2wh - h: where raw starts for 16-bit samples (3wh - h for 8-bit) */
	if (s->dst && n <= area / 2 - (size_t)s->want_h)
		m = (uint8_t *)s->dst;
	else if (!(m = own_m = malloc(n)))
		return 1;
	while (got < n) {
		ssize_t k = pread(s->fd, m + got, n - got, (off_t)got);
		if (k <= 0)
			goto out;       /* short or failing read: libpng reports it */
		got += (size_t)k;
	}
	if (png_fast_layout(m, n, &L) < 0)
		goto out;
	/* The header is good: the size check comes first, as with libpng. */
	r = sink_begin(s, (int)L.w, (int)L.h, 1, L.depth == 8 ? FACET_SAMPLE_U8 : FACET_SAMPLE_U16);
	if (r < 0)
		goto out;
	size_t raw_len = (size_t)L.h * ((size_t)L.w * (size_t)(L.depth / 8) + 1);
	if (s->dst)
		raw = (uint8_t *)s->dst + area - raw_len;   /* area >= raw_len + file */
	else
		raw = s->img->data;                          /* samples + h bytes */
	if (png_fast_inflate(m, n, &L, raw, raw_len) < 0)
		declined = 1;
	if (!declined)
		r = png_fast_rows(s, &L, raw, &declined);
	if (declined) {
		if (!s->dst && !s->reuse)
			facet_image_free(s->img);       /* libpng allocates its own */
		r = 1;
	}
out:
	free(own_m);
	return r;
}

static int png_read_file(FILE *f, struct sink *s)
{
	struct png_ctx c = { .f = f, .path = s->path, .skip = 8 /* signature */ };
	png_structp png;
	png_infop info;
	int r;

	png = png_create_read_struct(PNG_LIBPNG_VER_STRING, &c, png_on_error, png_on_warning);
	if (!png)
		return facet_err_set(s->err, -ENOMEM, "%s: out of memory", s->path);
	info = png_create_info_struct(png);
	if (!info) {
		png_destroy_read_struct(&png, NULL, NULL);
		return facet_err_set(s->err, -ENOMEM, "%s: out of memory", s->path);
	}
	r = png_decode(&c, png, info, s);
	png_destroy_read_struct(&png, &info, NULL);
	free(c.row);
	return r;
}

/* ---- TIFF ---------------------------------------------------------------- */

struct tiff_ctx {
	char msg[200];
	char warning[200];            /* the first warning (reading only) */
};

static int tiff_on_error(TIFF *tif, void *user, const char *module, const char *fmt, va_list ap)
{
	struct tiff_ctx *c = user;
	(void)tif;
	(void)module;
	if (c && !c->msg[0])
		vsnprintf(c->msg, sizeof(c->msg), fmt, ap);
	return 1; /* handled: libtiff prints nothing */
}

static int tiff_on_warning(TIFF *tif, void *user, const char *module, const char *fmt, va_list ap)
{
	struct tiff_ctx *c = user;
	(void)tif;
	(void)module;
	if (c && !c->warning[0])
		vsnprintf(c->warning, sizeof(c->warning), fmt, ap);
	return 1;
}

static void tiff_silent(const char *module, const char *fmt, va_list ap)
{
	(void)module;
	(void)fmt;
	(void)ap;
}

/* Global handlers too, for messages libtiff emits without a handle. */
static void tiff_silence_globals(void)
{
	static bool done;
	if (!done) {
		TIFFSetErrorHandler(tiff_silent);
		TIFFSetWarningHandler(tiff_silent);
		done = true;
	}
}

/* fd (ours from here on: TIFFClose closes it) or, when fd < 0, path. */
static TIFF *tiff_open_fd(int fd, const char *path, const char *mode, struct tiff_ctx *c,
			  struct facet_err *err)
{
	int flags = mode[0] == 'r' ? O_RDONLY : O_WRONLY | O_CREAT | O_TRUNC;
	TIFFOpenOptions *opts;
	TIFF *tif;

	tiff_silence_globals();
	if (fd < 0)
		fd = open(path, flags | O_CLOEXEC, 0644);
	if (fd < 0) {
		int e = errno;
		facet_err_set(err, -e, "%s: %s", path, strerror(e));
		return NULL;
	}
	opts = TIFFOpenOptionsAlloc();
	if (!opts) {
		close(fd);
		facet_err_set(err, -ENOMEM, "%s: out of memory", path);
		return NULL;
	}
	TIFFOpenOptionsSetErrorHandlerExtR(opts, tiff_on_error, c);
	TIFFOpenOptionsSetWarningHandlerExtR(opts, tiff_on_warning, c);
	tif = TIFFFdOpenExt(fd, path, mode, opts);
	TIFFOpenOptionsFree(opts);
	if (!tif) {
		close(fd);
		facet_err_set(err, -EINVAL, "%s: bad TIFF: %s", path, c->msg[0] ? c->msg : "cannot open");
	}
	return tif;
}

static TIFF *tiff_open(const char *path, const char *mode, struct tiff_ctx *c, struct facet_err *err)
{
	return tiff_open_fd(-1, path, mode, c, err);
}

static int tiff_fail(const struct tiff_ctx *c, struct sink *s, const char *what)
{
	return facet_err_set(s->err, -EINVAL, "%s: truncated or corrupt TIFF (%s): %s", s->path, what,
			     c->msg[0] ? c->msg : "read error");
}

static int tiff_sample_type(TIFF *tif, struct sink *s, enum facet_sample_type *type, int *spp)
{
	uint16_t bps = 1, fmt = SAMPLEFORMAT_UINT, photo = PHOTOMETRIC_MINISBLACK, n = 1;

	TIFFGetFieldDefaulted(tif, TIFFTAG_BITSPERSAMPLE, &bps);
	TIFFGetFieldDefaulted(tif, TIFFTAG_SAMPLEFORMAT, &fmt);
	TIFFGetFieldDefaulted(tif, TIFFTAG_SAMPLESPERPIXEL, &n);
	TIFFGetField(tif, TIFFTAG_PHOTOMETRIC, &photo);
	*spp = n;
	if (n != 1)
		return facet_err_set(s->err, -EINVAL, "%s: %u channels, expected 1", s->path, n);
	if (photo != PHOTOMETRIC_MINISBLACK)
		return facet_err_set(s->err, -EINVAL,
				     "%s: TIFF photometric %u, expected min-is-black greyscale",
				     s->path, photo);
	if (fmt == SAMPLEFORMAT_UINT && bps == 8)
		*type = FACET_SAMPLE_U8;
	else if (fmt == SAMPLEFORMAT_UINT && bps == 16)
		*type = FACET_SAMPLE_U16;
	else if (fmt == SAMPLEFORMAT_IEEEFP && bps == 32)
		*type = FACET_SAMPLE_F32;
	else
		return facet_err_set(s->err, -EINVAL,
				     "%s: TIFF with %u-bit %s samples, expected 8/16-bit unsigned or 32-bit float",
				     s->path, bps, fmt == SAMPLEFORMAT_IEEEFP ? "float" :
				     fmt == SAMPLEFORMAT_INT ? "signed" : "unsigned");
	return 0;
}

static int tiff_read_strips(TIFF *tif, struct tiff_ctx *c, struct sink *s)
{
	tmsize_t len = TIFFScanlineSize(tif);
	void *row;
	int r = 0;

	if (len < (tmsize_t)((size_t)s->w * sample_size(s->type)))
		return tiff_fail(c, s, "scanline size");
	row = malloc((size_t)len);
	if (!row)
		return facet_err_set(s->err, -ENOMEM, "%s: out of memory", s->path);
	for (int y = 0; y < s->h && r == 0; y++) {
		if (TIFFReadScanline(tif, row, (uint32_t)y, 0) < 0)
			r = tiff_fail(c, s, "strip");
		else
			r = sink_store(s, 0, y, row, s->w);
	}
	free(row);
	return r;
}

static int tiff_read_tiles(TIFF *tif, struct tiff_ctx *c, struct sink *s)
{
	uint32_t tw = 0, th = 0;
	size_t ss = sample_size(s->type);
	void *tile;
	int r = 0;

	TIFFGetField(tif, TIFFTAG_TILEWIDTH, &tw);
	TIFFGetField(tif, TIFFTAG_TILELENGTH, &th);
	if (tw == 0 || th == 0 || TIFFTileSize(tif) < (tmsize_t)((size_t)tw * th * ss))
		return tiff_fail(c, s, "tile size");
	tile = malloc((size_t)TIFFTileSize(tif));
	if (!tile)
		return facet_err_set(s->err, -ENOMEM, "%s: out of memory", s->path);
	for (uint32_t y0 = 0; y0 < (uint32_t)s->h && r == 0; y0 += th) {
		for (uint32_t x0 = 0; x0 < (uint32_t)s->w && r == 0; x0 += tw) {
			if (TIFFReadTile(tif, tile, x0, y0, 0, 0) < 0) {
				r = tiff_fail(c, s, "tile");
				break;
			}
			uint32_t nx = (uint32_t)s->w - x0 < tw ? (uint32_t)s->w - x0 : tw;
			for (uint32_t y = y0; y < y0 + th && y < (uint32_t)s->h && r == 0; y++)
				r = sink_store(s, (int)x0, (int)y,
					       (char *)tile + (size_t)(y - y0) * tw * ss, (int)nx);
		}
	}
	free(tile);
	return r;
}

/* The Photometric tag as written in the first directory (classic TIFF),
 * not as libtiff reports it: libtiff turns a palette image without its
 * colormap into min-is-black without a word. -1: not found. */
static long tiff_raw_photometric(int fd)
{
	uint8_t h[8], e[12];
	bool le;
	uint32_t off;
	uint16_t n;

	if (pread(fd, h, 8, 0) != 8)
		return -1;
	le = h[0] == 'I';
	off = le ? (uint32_t)h[4] | (uint32_t)h[5] << 8 | (uint32_t)h[6] << 16 | (uint32_t)h[7] << 24
		 : (uint32_t)h[7] | (uint32_t)h[6] << 8 | (uint32_t)h[5] << 16 | (uint32_t)h[4] << 24;
	if (pread(fd, e, 2, off) != 2)
		return -1;
	n = le ? (uint16_t)(e[0] | e[1] << 8) : (uint16_t)(e[1] | e[0] << 8);
	for (uint32_t i = 0; i < n && i < 4096; i++) {
		if (pread(fd, e, 12, (off_t)off + 2 + 12 * (off_t)i) != 12)
			return -1;
		unsigned tag = le ? (unsigned)(e[0] | e[1] << 8) : (unsigned)(e[1] | e[0] << 8);
		unsigned type = le ? (unsigned)(e[2] | e[3] << 8) : (unsigned)(e[3] | e[2] << 8);
		if (tag == TIFFTAG_PHOTOMETRIC && type == TIFF_SHORT)
			return le ? (long)(e[8] | e[9] << 8) : (long)(e[9] | e[8] << 8);
	}
	return -1;
}

/* What libtiff would read leniently: a photometric it changed (a palette
 * image without its colormap read as grey), more than one page. */
static int tiff_strict(TIFF *tif, const struct tiff_ctx *c, struct sink *s)
{
	long photo = tiff_raw_photometric(TIFFFileno(tif));
	tdir_t pages;

	if (photo >= 0 && photo != PHOTOMETRIC_MINISBLACK)
		return facet_err_set(s->err, -EINVAL,
				     "%s: TIFF photometric %ld%s, expected min-is-black greyscale", s->path,
				     photo, photo == PHOTOMETRIC_PALETTE ? " (palette)" : "");

	if (strstr(c->warning, "hotometric") || strstr(c->warning, "olormap"))
		return facet_err_set(s->err, -EINVAL, "%s: bad TIFF: %s", s->path, c->warning);
	if (!TIFFGetField(tif, TIFFTAG_IMAGEWIDTH, &(uint32_t){ 0 }) ||
	    !TIFFGetField(tif, TIFFTAG_IMAGELENGTH, &(uint32_t){ 0 }))
		return facet_err_set(s->err, -EINVAL, "%s: bad TIFF: no image width or length", s->path);
	pages = TIFFNumberOfDirectories(tif);
	if (pages != 1)
		return facet_err_set(s->err, -EINVAL, "%s: TIFF with %u pages, expected one image",
				     s->path, (unsigned)pages);
	return TIFFSetDirectory(tif, 0) ? 0 : tiff_fail(c, s, "directory");
}

static int tiff_read_file(struct sink *s, int fd)
{
	struct tiff_ctx c = { .msg = "" };
	enum facet_sample_type type = FACET_SAMPLE_U8;
	uint32_t w = 0, h = 0;
	int spp = 1, r;
	TIFF *tif = tiff_open_fd(fd, s->path, "r", &c, s->err);

	if (!tif)
		return -EINVAL;
	r = tiff_sample_type(tif, s, &type, &spp);
	if (r == 0)
		r = tiff_strict(tif, &c, s);
	TIFFGetField(tif, TIFFTAG_IMAGEWIDTH, &w);
	TIFFGetField(tif, TIFFTAG_IMAGELENGTH, &h);
	if (r == 0)
		r = sink_begin(s, (int)(w > MAX_SIDE ? MAX_SIDE + 1 : w),
			       (int)(h > MAX_SIDE ? MAX_SIDE + 1 : h), spp, type);
	if (r == 0)
		r = TIFFIsTiled(tif) ? tiff_read_tiles(tif, &c, s) : tiff_read_strips(tif, &c, s);
	TIFFClose(tif);
	return r;
}

/* ---- PGM ----------------------------------------------------------------- */

/* Reads one header number: skips whitespace and '#' comments. */
static int pgm_number(FILE *f, const char *path, const char *what, long *out, struct facet_err *err)
{
	char buf[16];
	size_t n = 0;
	int ch = fgetc(f);

	for (;;) {
		while (ch == ' ' || ch == '\t' || ch == '\n' || ch == '\r' || ch == '\v' || ch == '\f')
			ch = fgetc(f);
		if (ch != '#')
			break;
		while (ch != '\n' && ch != EOF)
			ch = fgetc(f);
	}
	while (ch >= '0' && ch <= '9' && n < sizeof(buf) - 1) {
		buf[n++] = (char)ch;
		ch = fgetc(f);
	}
	buf[n] = '\0';
	if (ch == EOF)
		return facet_err_set(err, -EINVAL, "%s: truncated PGM header", path);
	/* exactly one whitespace character ends the header's last number */
	if (n == 0 || !(ch == ' ' || ch == '\t' || ch == '\n' || ch == '\r'))
		return facet_err_set(err, -EINVAL, "%s: bad PGM header: %s is not a number", path, what);
	if (facet_parse_long(buf, out) < 0)
		return facet_err_set(err, -EINVAL, "%s: bad PGM header: %s out of range", path, what);
	return 0;
}

static int pgm_read_rows(FILE *f, struct sink *s, long maxval)
{
	size_t bps = maxval > 255 ? 2 : 1;
	size_t len = (size_t)s->w * bps;
	uint8_t *raw = malloc(len);
	uint16_t *row16 = bps == 2 ? malloc((size_t)s->w * 2) : NULL;
	int r = 0;

	if (!raw || (bps == 2 && !row16))
		r = facet_err_set(s->err, -ENOMEM, "%s: out of memory", s->path);
	for (int y = 0; y < s->h && r == 0; y++) {
		if (fread(raw, 1, len, f) != len) {
			r = facet_err_set(s->err, -EINVAL, "%s: truncated PGM", s->path);
			break;
		}
		for (int x = 0; x < s->w && r == 0; x++) {
			long v = bps == 2 ? (long)raw[2 * x] << 8 | raw[2 * x + 1] : raw[x];
			if (v > maxval)
				r = facet_err_set(s->err, -EINVAL, "%s: value %ld at (%d, %d) above maxval %ld",
						  s->path, v, x, y, maxval);
			else if (row16)
				row16[x] = (uint16_t)v;
		}
		if (r == 0)
			r = sink_store(s, 0, y, row16 ? (const void *)row16 : (const void *)raw, s->w);
	}
	free(raw);
	free(row16);
	return r;
}

static int pgm_read_file(FILE *f, struct sink *s)
{
	long w, h, maxval;
	int r;

	if (fgetc(f) != 'P' || fgetc(f) != '5')
		return facet_err_set(s->err, -EINVAL, "%s: not a binary PGM", s->path);
	if ((r = pgm_number(f, s->path, "width", &w, s->err)) < 0 ||
	    (r = pgm_number(f, s->path, "height", &h, s->err)) < 0 ||
	    (r = pgm_number(f, s->path, "maxval", &maxval, s->err)) < 0)
		return r;
	if (maxval < 1 || maxval > 65535)
		return facet_err_set(s->err, -EINVAL, "%s: PGM maxval %ld, must be 1..65535", s->path, maxval);
	r = check_dims(s->path, w, h, s->err);
	if (r < 0)
		return r;
	/* The header says how big the file is: a maxval <= 255 over 16-bit
	 * data (twice the bytes) or a cut-off file is caught before decoding. */
	off_t at = ftello(f), need = (off_t)w * h * (maxval > 255 ? 2 : 1);
	if (at < 0 || s->file_size - at != need)
		return facet_err_set(s->err, -EINVAL,
				     "%s: %s PGM: %ldx%ld with maxval %ld needs %lld bytes of pixel "
				     "data, the file has %lld", s->path,
				     s->file_size - at < need ? "truncated" : "oversized", w, h, maxval,
				     (long long)need, (long long)(s->file_size - at));
	r = sink_begin(s, (int)w, (int)h, 1, maxval > 255 ? FACET_SAMPLE_U16 : FACET_SAMPLE_U8);
	return r < 0 ? r : pgm_read_rows(f, s, maxval);
}

/* ---- dispatch ------------------------------------------------------------ */

enum file_kind { KIND_PNG, KIND_TIFF, KIND_PGM, KIND_UNKNOWN };

static enum file_kind sniff(const uint8_t *m, size_t n)
{
	static const uint8_t png_magic[8] = { 0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n' };

	if (n >= 8 && memcmp(m, png_magic, 8) == 0)
		return KIND_PNG;
	if (n >= 4 && ((m[0] == 'I' && m[1] == 'I' && m[2] == 42 && m[3] == 0) ||
		       (m[0] == 'M' && m[1] == 'M' && m[2] == 0 && m[3] == 42)))
		return KIND_TIFF;
	if (n >= 2 && m[0] == 'P' && m[1] == '5')
		return KIND_PGM;
	return KIND_UNKNOWN;
}

static const char *file_type_name(mode_t m)
{
	return S_ISDIR(m) ? "a directory" : S_ISFIFO(m) ? "a FIFO" : S_ISSOCK(m) ? "a socket" :
	       S_ISCHR(m) ? "a character device" : S_ISBLK(m) ? "a block device" : "not a plain file";
}

int facet_image_check_fd(int fd, const char *path, off_t *size, struct facet_err *err)
{
	struct stat st;

	if (fstat(fd, &st) < 0) {
		int e = errno;
		return facet_err_set(err, -e, "%s: %s", path, strerror(e));
	}
	if (!S_ISREG(st.st_mode))
		return facet_err_set(err, S_ISDIR(st.st_mode) ? -EISDIR : -EINVAL,
				     "%s: %s, not an image file", path, file_type_name(st.st_mode));
	if (st.st_size > FACET_IMAGE_FILE_MAX)
		return facet_err_set(err, -EFBIG, "%s: %lld bytes, more than the %lld-byte limit for an "
				     "image file", path, (long long)st.st_size,
				     (long long)FACET_IMAGE_FILE_MAX);
	if (size)
		*size = st.st_size;
	return 0;
}

/* Decodes the open file s->fd (a regular file: checked first, so a FIFO or
 * device can never block the read). The decoders get their own duplicate. */
static int decode_fd(struct sink *s)
{
	uint8_t magic[8];
	ssize_t n;
	int r, fd;
	FILE *f;

	if ((r = facet_image_check_fd(s->fd, s->path, &s->file_size, s->err)) < 0)
		return r;
	n = pread(s->fd, magic, sizeof(magic), 0);
	if (n < 0 || lseek(s->fd, 0, SEEK_SET) < 0) {
		int e = errno;
		return facet_err_set(s->err, -e, "%s: %s", s->path, strerror(e));
	}
	enum file_kind kind = sniff(magic, (size_t)n);
	if (kind == KIND_UNKNOWN)
		return facet_err_set(s->err, -EINVAL, "%s: %s", s->path,
				     n == 0 ? "empty file" : "not a PNG, TIFF or PGM (P5) image");
	if (kind == KIND_PNG && (r = png_read_fast(s)) <= 0)
		return r;
	fd = fcntl(s->fd, F_DUPFD_CLOEXEC, 0);
	if (fd < 0) {
		int e = errno;
		return facet_err_set(s->err, -e, "%s: %s", s->path, strerror(e));
	}
	if (kind == KIND_TIFF)
		return tiff_read_file(s, fd); /* TIFFClose closes fd */
	f = fdopen(fd, "rb");
	if (!f) {
		close(fd);
		return facet_err_set(s->err, -ENOMEM, "%s: out of memory", s->path);
	}
	r = kind == KIND_PNG ? png_read_file(f, s) : pgm_read_file(f, s);
	fclose(f);
	return r;
}

/* By path: O_NONBLOCK so that opening a FIFO cannot block either. */
static int read_any(struct sink *s)
{
	int r;

	s->fd = open(s->path, O_RDONLY | O_CLOEXEC | O_NONBLOCK);
	if (s->fd < 0) {
		int e = errno;
		return facet_err_set(s->err, -e, "%s: %s", s->path, strerror(e));
	}
	r = decode_fd(s);
	close(s->fd);
	return r;
}

/* Image mode: s->img starts empty and is released again on failure. */
static int read_image(struct sink *s, int (*decode)(struct sink *))
{
	int r;

	memset(s->img, 0, sizeof(*s->img));
	r = decode(s);
	if (r < 0)
		facet_image_free(s->img);
	return r;
}

int facet_image_read(const char *path, struct facet_image *img, struct facet_err *err)
{
	return facet_image_read_expect(path, 0, 0, NULL, img, err);
}

int facet_image_read_f32_ex(const char *path, int w, int h, float *dst, const char *size_source,
			    struct facet_err *err)
{
	struct sink s = { .path = path, .err = err, .dst = dst, .want_w = w, .want_h = h,
			  .size_source = size_source ? size_source : "expected" };
	return read_any(&s);
}

int facet_image_read_f32(const char *path, int w, int h, float *dst, struct facet_err *err)
{
	return facet_image_read_f32_ex(path, w, h, dst, "expected", err);
}

int facet_image_read_expect(const char *path, int w, int h, const char *size_source,
			    struct facet_image *img, struct facet_err *err)
{
	struct sink s = { .path = path, .err = err, .img = img, .want_w = w, .want_h = h,
			  .size_source = size_source ? size_source : "expected" };
	return read_image(&s, read_any);
}

int facet_image_read_fd(int fd, const char *path, int w, int h, const char *size_source,
			struct facet_image *img, struct facet_err *err)
{
	struct sink s = { .path = path, .err = err, .fd = fd, .img = img, .want_w = w,
			  .want_h = h, .size_source = size_source ? size_source : "expected" };
	return read_image(&s, decode_fd);
}

int facet_image_read_reuse_fd(int fd, const char *path, int w, int h, const char *size_source,
			      struct facet_image *img, struct facet_err *err)
{
	struct sink s = { .path = path, .err = err, .fd = fd, .img = img, .reuse = true,
			  .want_w = w, .want_h = h,
			  .size_source = size_source ? size_source : "expected" };
	return decode_fd(&s);
}

int facet_image_read_f32_fd(int fd, const char *path, int w, int h, float *dst,
			    const char *size_source, struct facet_err *err)
{
	struct sink s = { .path = path, .err = err, .fd = fd, .dst = dst, .want_w = w, .want_h = h,
			  .size_source = size_source ? size_source : "expected" };
	return decode_fd(&s);
}

void facet_image_free(struct facet_image *img)
{
	if (!img)
		return;
	free(img->data);
	img->data = NULL;
}

/* ---- writers ------------------------------------------------------------- */

static int image_check(const char *path, const struct facet_image *img, int channels_max,
		       struct facet_err *err)
{
	int r = check_dims(path, img->width, img->height, err);

	if (r < 0)
		return r;
	if (!img->data || img->channels < 1 || img->channels > channels_max)
		return facet_err_set(err, -EINVAL, "%s: cannot write a %d-channel image here", path,
				     img->channels);
	return 0;
}

struct png_wctx {
	char msg[200];
};

static void png_w_error(png_structp png, png_const_charp msg)
{
	struct png_wctx *c = png_get_error_ptr(png);
	snprintf(c->msg, sizeof(c->msg), "%s", msg);
	png_longjmp(png, 1);
}

/* Greyscale (frames); the preview's RGB is facet_image_write_png_rgb_rows. */
static int png_encode(png_structp png, png_infop info, FILE *f, int w, int h, int depth,
		      const uint8_t *data, size_t stride, int sbit)
{
	if (setjmp(png_jmpbuf(png)))
		return -EIO;
	png_init_io(png, f);
	png_set_IHDR(png, info, (png_uint_32)w, (png_uint_32)h, depth, PNG_COLOR_TYPE_GRAY,
		     PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
	if (sbit > 0 && sbit < depth) {
		/* 12-bit data in 16-bit samples: viewers may scale by it. */
		png_color_8 sig = { .gray = (png_byte)sbit };
		png_set_sBIT(png, info, &sig);
	}
	png_set_compression_level(png, 3); /* frames are written during acquisition: be quick */
	png_write_info(png, info);
#if __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
	if (depth == 16)
		png_set_swap(png); /* host order in memory, big-endian in the file */
#endif
	for (int y = 0; y < h; y++)
		png_write_row(png, data + (size_t)y * stride);
	png_write_end(png, NULL);
	return 0;
}

static int png_write(const char *path, int w, int h, int depth, const void *data, size_t stride,
		     int sbit, struct facet_err *err)
{
	struct png_wctx c = { .msg = "" };
	png_structp png;
	png_infop info = NULL;
	int r, e;
	FILE *f = fopen(path, "wbe");

	if (!f) {
		e = errno;
		return facet_err_set(err, -e, "%s: %s", path, strerror(e));
	}
	png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &c, png_w_error, png_on_warning);
	if (png)
		info = png_create_info_struct(png);
	r = info ? png_encode(png, info, f, w, h, depth, data, stride, sbit) : -ENOMEM;
	png_destroy_write_struct(&png, &info);
	e = errno;
	if (fclose(f) != 0 && r == 0) {
		r = -errno;
		snprintf(c.msg, sizeof(c.msg), "%s", strerror(errno));
	}
	if (r < 0) {
		unlink(path);
		return facet_err_set(err, r == -ENOMEM ? -ENOMEM : -EIO, "%s: cannot write PNG: %s", path,
				     c.msg[0] ? c.msg : strerror(e));
	}
	return 0;
}

int facet_image_write_png(const char *path, const struct facet_image *img, struct facet_err *err)
{
	return facet_image_write_png_meta(path, img, NULL, err);
}

int facet_image_write_png_meta(const char *path, const struct facet_image *img,
			       const struct facet_image_meta *meta, struct facet_err *err)
{
	int r = image_check(path, img, 1, err);

	if (r < 0)
		return r;
	if (img->type == FACET_SAMPLE_F32)
		return facet_err_set(err, -EINVAL, "%s: PNG cannot hold float samples", path);
	int depth = img->type == FACET_SAMPLE_U8 ? 8 : 16;
	return png_write(path, img->width, img->height, depth, img->data,
			 (size_t)img->width * (size_t)(depth / 8), meta ? meta->significant_bits : 0,
			 err);
}

static void put_be32(uint8_t *p, uint32_t v)
{
	p[0] = (uint8_t)(v >> 24);
	p[1] = (uint8_t)(v >> 16);
	p[2] = (uint8_t)(v >> 8);
	p[3] = (uint8_t)v;
}

/* The chunk whose data (len bytes) is already at c + 8: its length, type
 * and CRC around it; returns the chunk's size. */
static size_t png_chunk(uint8_t *c, const char *type, size_t len)
{
	put_be32(c, (uint32_t)len);
	memcpy(c + 4, type, 4);
	put_be32(c + 8 + len, libdeflate_crc32(0, c + 4, len + 4));
	return len + 12;
}

/* An RGB PNG (the preview) in one IDAT, deflated by libdeflate in one call
 * (libpng streams through zlib): at level 2, 3.0 ms and 89 kB for the
 * 854x613 preview of a 320x240 map, against 3.6 ms and 99 kB with libpng
 * at zlib's fastest level. rows: h rows of a filter-type byte and 3 w
 * bytes; written whole, with one write. */
int facet_image_write_png_rgb_rows(const char *path, int w, int h, const uint8_t *rows,
				   struct facet_err *err)
{
	static const uint8_t sig[8] = { 0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n' };
	const size_t raw_len = ((size_t)w * 3 + 1) * (size_t)h;
	struct libdeflate_compressor *z = NULL;
	uint8_t *png = NULL;
	size_t zlen = 0, at = 0;
	int r = check_dims(path, w, h, err);

	if (r < 0)
		return r;
	z = libdeflate_alloc_compressor(2);
	/* signature, IHDR, IDAT, IEND */
	size_t cap = z ? 8 + 25 + 12 + libdeflate_zlib_compress_bound(z, raw_len) + 12 : 0;
	png = z ? malloc(cap) : NULL;
	if (png) {
		memcpy(png, sig, 8);
		put_be32(png + 16, (uint32_t)w);
		put_be32(png + 20, (uint32_t)h);
		memcpy(png + 24, (const uint8_t[]){ 8, 2, 0, 0, 0 }, 5);   /* 8-bit RGB, no interlace */
		at = 8 + png_chunk(png + 8, "IHDR", 13);
		zlen = libdeflate_zlib_compress(z, rows, raw_len, png + at + 8, cap - at - 20);
	}
	if (zlen > 0) {
		at += png_chunk(png + at, "IDAT", zlen);
		at += png_chunk(png + at, "IEND", 0);
		r = facet_file_write_new(path, png, at, err);
	} else {
		r = facet_err_set(err, -ENOMEM, "%s: cannot write PNG: out of memory", path);
	}
	libdeflate_free_compressor(z);
	free(png);
	return r;
}

int facet_image_write_png_rgb(const char *path, int w, int h, const uint8_t *rgb,
			      struct facet_err *err)
{
	const size_t row = (size_t)w * 3;
	int r = check_dims(path, w, h, err);
	uint8_t *rows;

	if (r < 0)
		return r;
	if (!(rows = malloc((row + 1) * (size_t)h)))
		return facet_err_set(err, -ENOMEM, "%s: out of memory", path);
	for (int y = 0; y < h; y++) {
		rows[(size_t)y * (row + 1)] = 0;      /* filter type None */
		memcpy(rows + (size_t)y * (row + 1) + 1, rgb + (size_t)y * row, row);
	}
	r = facet_image_write_png_rgb_rows(path, w, h, rows, err);
	free(rows);
	return r;
}

/* Whole strips, not scanlines: libtiff's deflate codec then compresses
 * each strip in one call, with libdeflate where libtiff has it (several
 * times faster than zlib's streaming deflate, same decoded pixels). */
static int tiff_write_rows(TIFF *tif, const struct facet_image *img)
{
	size_t stride = (size_t)img->width * (size_t)img->channels * sample_size(img->type);
	uint32_t rps = 0;

	if (!TIFFGetField(tif, TIFFTAG_ROWSPERSTRIP, &rps) || rps == 0)
		return -EIO;
	for (uint32_t y = 0, strip = 0; y < (uint32_t)img->height; y += rps, strip++) {
		uint32_t rows = (uint32_t)img->height - y < rps ? (uint32_t)img->height - y : rps;
		if (TIFFWriteEncodedStrip(tif, strip, (char *)img->data + (size_t)y * stride,
					  (tmsize_t)(rows * stride)) < 0)
			return -EIO;
	}
	return TIFFWriteDirectory(tif) ? 0 : -EIO;
}

static void tiff_set_meta(TIFF *tif, const struct facet_image_meta *m)
{
	if (!m)
		return;
	if (m->description)
		TIFFSetField(tif, TIFFTAG_IMAGEDESCRIPTION, m->description);
	if (m->software)
		TIFFSetField(tif, TIFFTAG_SOFTWARE, m->software);
	if (m->datetime)
		TIFFSetField(tif, TIFFTAG_DATETIME, m->datetime);
	if (m->pixel_mm > 0 && isfinite(m->pixel_mm)) {
		TIFFSetField(tif, TIFFTAG_RESOLUTIONUNIT, (uint16_t)RESUNIT_CENTIMETER);
		TIFFSetField(tif, TIFFTAG_XRESOLUTION, (float)(10.0 / m->pixel_mm));
		TIFFSetField(tif, TIFFTAG_YRESOLUTION, (float)(10.0 / m->pixel_mm));
	}
}

int facet_image_write_tiff_ex(const char *path, const struct facet_image *img, bool deflate,
			      struct facet_err *err)
{
	return facet_image_write_tiff_meta(path, img, deflate, NULL, err);
}

int facet_image_write_tiff_meta(const char *path, const struct facet_image *img, bool deflate,
				const struct facet_image_meta *meta, struct facet_err *err)
{
	struct tiff_ctx c = { .msg = "" };
	TIFF *tif;
	int r = image_check(path, img, 3, err);

	if (r < 0)
		return r;
	if (img->channels != 1 && img->channels != 3)
		return facet_err_set(err, -EINVAL, "%s: TIFF maps have 1 or 3 channels", path);
	tif = tiff_open(path, "w", &c, err);
	if (!tif)
		return -EIO;
	TIFFSetField(tif, TIFFTAG_IMAGEWIDTH, (uint32_t)img->width);
	TIFFSetField(tif, TIFFTAG_IMAGELENGTH, (uint32_t)img->height);
	TIFFSetField(tif, TIFFTAG_SAMPLESPERPIXEL, (uint16_t)img->channels);
	TIFFSetField(tif, TIFFTAG_BITSPERSAMPLE, (uint16_t)(8 * sample_size(img->type)));
	TIFFSetField(tif, TIFFTAG_SAMPLEFORMAT,
		     img->type == FACET_SAMPLE_F32 ? SAMPLEFORMAT_IEEEFP : SAMPLEFORMAT_UINT);
	TIFFSetField(tif, TIFFTAG_PHOTOMETRIC,
		     img->channels == 3 ? PHOTOMETRIC_RGB : PHOTOMETRIC_MINISBLACK);
	TIFFSetField(tif, TIFFTAG_PLANARCONFIG, PLANARCONFIG_CONTIG);
	TIFFSetField(tif, TIFFTAG_COMPRESSION, deflate ? COMPRESSION_ADOBE_DEFLATE : COMPRESSION_NONE);
	TIFFSetField(tif, TIFFTAG_ROWSPERSTRIP, TIFFDefaultStripSize(tif, 0));
	if (deflate)
		TIFFSetField(tif, TIFFTAG_ZIPQUALITY, 1);
	tiff_set_meta(tif, meta);
	r = tiff_write_rows(tif, img);
	TIFFClose(tif);
	if (r < 0) {
		unlink(path);
		return facet_err_set(err, -EIO, "%s: cannot write TIFF: %s", path,
				     c.msg[0] ? c.msg : "write error");
	}
	return 0;
}

int facet_image_write_tiff(const char *path, const struct facet_image *img, struct facet_err *err)
{
	return facet_image_write_tiff_ex(path, img, true, err);
}

int facet_image_write_pgm(const char *path, const struct facet_image *img, struct facet_err *err)
{
	size_t n, bps;
	uint8_t *buf;
	int r = image_check(path, img, 1, err), e = 0;
	FILE *f;

	if (r < 0)
		return r;
	if (img->type == FACET_SAMPLE_F32)
		return facet_err_set(err, -EINVAL, "%s: PGM cannot hold float samples", path);
	n = (size_t)img->width * (size_t)img->height;
	bps = sample_size(img->type);
	buf = malloc(n * bps);
	if (!buf)
		return facet_err_set(err, -ENOMEM, "%s: out of memory", path);
	if (bps == 1) {
		memcpy(buf, img->data, n);
	} else {
		const uint16_t *p = img->data;
		for (size_t i = 0; i < n; i++) {
			buf[2 * i] = (uint8_t)(p[i] >> 8); /* PGM is big-endian */
			buf[2 * i + 1] = (uint8_t)(p[i] & 0xff);
		}
	}
	f = fopen(path, "wbe");
	if (!f) {
		e = errno;
	} else {
		if (fprintf(f, "P5\n%d %d\n%d\n", img->width, img->height, bps == 1 ? 255 : 65535) < 0 ||
		    fwrite(buf, bps, n, f) != n)
			e = errno ? errno : EIO;
		if (fclose(f) != 0 && !e)
			e = errno;
	}
	free(buf);
	if (e) {
		if (f)
			unlink(path);
		return facet_err_set(err, -e, "%s: cannot write PGM: %s", path, strerror(e));
	}
	return 0;
}

const char *facet_image_type_name(enum facet_sample_type t)
{
	return type_name(t);
}

/* ---- result maps ---------------------------------------------------------- */

/* Maps (SPEC §6) are float32 TIFFs with NaN where a pixel was not fitted,
 * and normal.tiff has 3 samples; frames may have neither, so maps get their
 * own reader instead of loosening the frame checks. */
int facet_map_read(const char *path, struct facet_image *img, struct facet_err *err)
{
	struct tiff_ctx c = { .msg = "" };
	uint32_t w = 0, h = 0;
	uint16_t spp = 1, bps = 0, fmt = SAMPLEFORMAT_UINT, planar = PLANARCONFIG_CONTIG;
	TIFF *tif;
	int r = 0, fd;

	memset(img, 0, sizeof(*img));
	fd = open(path, O_RDONLY | O_CLOEXEC | O_NONBLOCK);
	if (fd < 0) {
		int e = errno;
		return facet_err_set(err, -e, "%s: %s", path, strerror(e));
	}
	if ((r = facet_image_check_fd(fd, path, NULL, err)) < 0) {
		close(fd);
		return r;
	}
	tif = tiff_open_fd(fd, path, "r", &c, err);
	if (!tif)
		return -EINVAL;
	TIFFGetField(tif, TIFFTAG_IMAGEWIDTH, &w);
	TIFFGetField(tif, TIFFTAG_IMAGELENGTH, &h);
	TIFFGetFieldDefaulted(tif, TIFFTAG_SAMPLESPERPIXEL, &spp);
	TIFFGetFieldDefaulted(tif, TIFFTAG_BITSPERSAMPLE, &bps);
	TIFFGetFieldDefaulted(tif, TIFFTAG_SAMPLEFORMAT, &fmt);
	TIFFGetFieldDefaulted(tif, TIFFTAG_PLANARCONFIG, &planar);
	if (w == 0 || h == 0 || w > 65535 || h > 65535 || bps != 32 || fmt != SAMPLEFORMAT_IEEEFP ||
	    (spp != 1 && spp != 3) || planar != PLANARCONFIG_CONTIG || TIFFIsTiled(tif)) {
		TIFFClose(tif);
		return facet_err_set(err, -EINVAL, "%s: not a float32 map (1 or 3 samples, stripped)", path);
	}
	img->width = (int)w;
	img->height = (int)h;
	img->channels = spp;
	img->type = FACET_SAMPLE_F32;
	img->data = malloc((size_t)w * h * spp * sizeof(float));
	if (!img->data) {
		TIFFClose(tif);
		return facet_err_set(err, -ENOMEM, "%s: out of memory", path);
	}
	for (uint32_t y = 0; y < h && r == 0; y++)
		if (TIFFReadScanline(tif, (float *)img->data + (size_t)y * w * spp, y, 0) < 0)
			r = facet_err_set(err, -EINVAL, "%s: truncated or corrupt TIFF: %s", path,
					  c.msg[0] ? c.msg : "read error");
	TIFFClose(tif);
	if (r < 0)
		facet_image_free(img);
	return r;
}
