/* io/image: round trips of every format, bit for bit, and bad input with
 * its message. Files go under one mktemp -d directory. */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cmocka.h>

#include "tests/helpers/tmpdir.h"
#include <libdeflate.h>
#include <png.h>
#include <tiffio.h>

#include "io/image.h"


static const char *tpath(const char *name)
{
	static char buf[4][512];
	static int k;
	k = (k + 1) % 4;
	snprintf(buf[k], sizeof(buf[k]), "%s/%s", facet_test_tmpdir, name);
	return buf[k];
}

static struct facet_image make_u16(int w, int h)
{
	struct facet_image img = { .width = w, .height = h, .channels = 1, .type = FACET_SAMPLE_U16 };
	uint16_t *p = malloc((size_t)w * h * 2);
	for (int i = 0; i < w * h; i++)
		p[i] = (uint16_t)(i * 4099u + 0x1234u); /* both bytes vary, 0..65535 */
	p[0] = 0;
	p[1] = 65535;
	img.data = p;
	return img;
}

static struct facet_image make_u8(int w, int h)
{
	struct facet_image img = { .width = w, .height = h, .channels = 1, .type = FACET_SAMPLE_U8 };
	uint8_t *p = malloc((size_t)w * h);
	for (int i = 0; i < w * h; i++)
		p[i] = (uint8_t)(i * 37 + 5);
	p[0] = 0;
	p[1] = 255;
	img.data = p;
	return img;
}

static size_t bytes_of(const struct facet_image *img)
{
	size_t s = img->type == FACET_SAMPLE_U8 ? 1 : img->type == FACET_SAMPLE_U16 ? 2 : 4;
	return (size_t)img->width * img->height * img->channels * s;
}

static void assert_same(const struct facet_image *a, const struct facet_image *b)
{
	assert_int_equal(a->width, b->width);
	assert_int_equal(a->height, b->height);
	assert_int_equal(a->channels, b->channels);
	assert_int_equal(a->type, b->type);
	assert_memory_equal(a->data, b->data, bytes_of(a));
}

typedef int (*writer_fn)(const char *, const struct facet_image *, struct facet_err *);

/* write, read back, compare; then read_f32 and compare as floats */
static void round_trip(const struct facet_image *img, writer_fn wr, const char *name)
{
	struct facet_err err = { "" };
	struct facet_image back;
	const char *p = tpath(name);
	size_t n = (size_t)img->width * img->height;
	float *f = malloc(n * sizeof(float));

	assert_int_equal(wr(p, img, &err), 0);
	assert_int_equal(facet_image_read(p, &back, &err), 0);
	assert_same(img, &back);
	assert_int_equal(facet_image_read_f32(p, img->width, img->height, f, &err), 0);
	for (size_t i = 0; i < n; i++) {
		double v = img->type == FACET_SAMPLE_U8 ? ((uint8_t *)img->data)[i] :
			   img->type == FACET_SAMPLE_U16 ? ((uint16_t *)img->data)[i] :
			   ((float *)img->data)[i];
		assert_true(f[i] == (float)v);
	}
	facet_image_free(&back);
	free(f);
}

static void test_png_round_trip(void **state)
{
	(void)state;
	struct facet_image a = make_u8(37, 23), b = make_u16(37, 23);
	round_trip(&a, facet_image_write_png, "a8.png");
	round_trip(&b, facet_image_write_png, "a16.png");
	facet_image_free(&a);
	facet_image_free(&b);
}

/* PNG stores 16-bit big-endian: check the file with libpng itself, no swap. */
static void test_png16_byte_order(void **state)
{
	(void)state;
	struct facet_image img = make_u16(3, 1);
	struct facet_err err;
	const char *p = tpath("order.png");
	uint16_t *px = img.data;
	px[2] = 0x0102;
	assert_int_equal(facet_image_write_png(p, &img, &err), 0);

	png_image pi;
	memset(&pi, 0, sizeof(pi));
	pi.version = PNG_IMAGE_VERSION;
	assert_true(png_image_begin_read_from_file(&pi, p));
	assert_int_equal(pi.width, 3);
	assert_true(pi.format & PNG_FORMAT_FLAG_LINEAR); /* 16-bit grey */
	png_image_free(&pi);

	FILE *f = fopen(p, "rb");
	png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, NULL, NULL, NULL);
	png_infop info = png_create_info_struct(png);
	uint8_t row[6];
	png_init_io(png, f);
	png_read_info(png, info);
	assert_int_equal(png_get_bit_depth(png, info), 16);
	png_read_row(png, row, NULL);
	assert_int_equal(row[4], 0x01); /* high byte first in the file */
	assert_int_equal(row[5], 0x02);
	png_destroy_read_struct(&png, &info, NULL);
	fclose(f);
	facet_image_free(&img);
}

static int write_tiff_raw(const char *p, const struct facet_image *img, struct facet_err *err)
{
	return facet_image_write_tiff_ex(p, img, false, err);
}

static void test_tiff_round_trip(void **state)
{
	(void)state;
	struct facet_image a = make_u8(41, 19), b = make_u16(41, 19);
	struct facet_image f = { .width = 41, .height = 19, .channels = 1, .type = FACET_SAMPLE_F32 };
	float *v = malloc(41 * 19 * sizeof(float));
	for (int i = 0; i < 41 * 19; i++)
		v[i] = (float)(sin(i * 0.37) * 1e3) + 1e-7f * (float)i;
	v[0] = -0.0f;
	v[1] = 3.4e38f;
	v[2] = 1e-40f; /* subnormal */
	f.data = v;
	round_trip(&a, facet_image_write_tiff, "a8.tiff");
	round_trip(&b, facet_image_write_tiff, "a16.tiff");
	round_trip(&b, write_tiff_raw, "a16raw.tiff");
	round_trip(&f, facet_image_write_tiff, "f.tiff");
	round_trip(&f, write_tiff_raw, "fraw.tiff");
	facet_image_free(&a);
	facet_image_free(&b);
	facet_image_free(&f);
}

/* A tiled 16-bit TIFF whose size is not a multiple of the tile. */
static void test_tiff_tiled(void **state)
{
	(void)state;
	const int w = 40, h = 21;
	struct facet_image ref = make_u16(w, h), back;
	struct facet_err err;
	const char *p = tpath("tiled.tiff");
	TIFF *t = TIFFOpen(p, "w");
	uint16_t tile[16 * 16];

	TIFFSetField(t, TIFFTAG_IMAGEWIDTH, w);
	TIFFSetField(t, TIFFTAG_IMAGELENGTH, h);
	TIFFSetField(t, TIFFTAG_SAMPLESPERPIXEL, 1);
	TIFFSetField(t, TIFFTAG_BITSPERSAMPLE, 16);
	TIFFSetField(t, TIFFTAG_PHOTOMETRIC, PHOTOMETRIC_MINISBLACK);
	TIFFSetField(t, TIFFTAG_TILEWIDTH, 16);
	TIFFSetField(t, TIFFTAG_TILELENGTH, 16);
	TIFFSetField(t, TIFFTAG_COMPRESSION, COMPRESSION_ADOBE_DEFLATE);
	for (int y0 = 0; y0 < h; y0 += 16)
		for (int x0 = 0; x0 < w; x0 += 16) {
			memset(tile, 0, sizeof(tile));
			for (int y = 0; y < 16 && y0 + y < h; y++)
				for (int x = 0; x < 16 && x0 + x < w; x++)
					tile[y * 16 + x] = ((uint16_t *)ref.data)[(y0 + y) * w + x0 + x];
			assert_true(TIFFWriteTile(t, tile, (uint32_t)x0, (uint32_t)y0, 0, 0) > 0);
		}
	TIFFClose(t);
	assert_int_equal(facet_image_read(p, &back, &err), 0);
	assert_same(&ref, &back);
	facet_image_free(&back);
	facet_image_free(&ref);
}

static void test_pgm_round_trip(void **state)
{
	(void)state;
	struct facet_image a = make_u8(13, 7), b = make_u16(13, 7);
	round_trip(&a, facet_image_write_pgm, "a8.pgm");
	round_trip(&b, facet_image_write_pgm, "a16.pgm");
	facet_image_free(&a);
	facet_image_free(&b);
}

static void write_bytes(const char *p, const void *d, size_t n)
{
	FILE *f = fopen(p, "wb");
	assert_non_null(f);
	assert_int_equal(fwrite(d, 1, n, f), n);
	fclose(f);
}

/* Hand-made PGM: comments in the header, maxval 1000 (2 bytes, big-endian). */
static void test_pgm_handmade(void **state)
{
	(void)state;
	static const char hdr[] = "P5\n# made by hand\n3 # width\n1\n# max\n1000\n";
	uint8_t buf[sizeof(hdr) - 1 + 6];
	struct facet_image img;
	struct facet_err err = { "" };
	const char *p = tpath("hand.pgm");

	memcpy(buf, hdr, sizeof(hdr) - 1);
	memcpy(buf + sizeof(hdr) - 1, "\x00\x01\x03\xe8\x01\x02", 6);
	write_bytes(p, buf, sizeof(buf));
	assert_int_equal(facet_image_read(p, &img, &err), 0);
	assert_int_equal(img.type, FACET_SAMPLE_U16);
	assert_int_equal(((uint16_t *)img.data)[0], 1);
	assert_int_equal(((uint16_t *)img.data)[1], 1000);
	assert_int_equal(((uint16_t *)img.data)[2], 258);
	facet_image_free(&img);

	/* a value above maxval is refused, naming the pixel */
	buf[sizeof(hdr) - 1 + 2] = 0x03;
	buf[sizeof(hdr) - 1 + 3] = 0xe9;
	write_bytes(p, buf, sizeof(buf));
	assert_int_equal(facet_image_read(p, &img, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "value 1001 at (1, 0) above maxval 1000"));
	/* truncated data */
	write_bytes(p, buf, sizeof(buf) - 1);
	assert_int_equal(facet_image_read(p, &img, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "truncated PGM"));
	/* maxval 0 */
	write_bytes(p, "P5 1 1 0\n\x00", 10);
	assert_int_equal(facet_image_read(p, &img, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "maxval 0"));
}

static void expect_error_wh(const char *p, const char *needle, int w, int h)
{
	struct facet_image img;
	struct facet_err err = { "" };
	float *f = malloc((size_t)w * h * sizeof(float));

	assert_true(facet_image_read(p, &img, &err) < 0);
	if (!strstr(err.msg, needle) || !strstr(err.msg, p))
		fail_msg("message \"%s\" lacks \"%s\"", err.msg, needle);
	assert_null(img.data);
	err.msg[0] = '\0';
	assert_true(facet_image_read_f32(p, w, h, f, &err) < 0);
	free(f);
	if (!strstr(err.msg, needle))
		fail_msg("read_f32 message \"%s\" lacks \"%s\"", err.msg, needle);
}

static void expect_error(const char *p, const char *needle)
{
	expect_error_wh(p, needle, 4, 4);
}

static void test_truncated_png(void **state)
{
	(void)state;
	struct facet_image img = make_u16(64, 64);
	struct facet_err err;
	const char *p = tpath("trunc.png");
	assert_int_equal(facet_image_write_png(p, &img, &err), 0);
	struct stat st;
	assert_int_equal(stat(p, &st), 0);
	assert_int_equal(truncate(p, st.st_size / 2), 0); /* inside the pixel data */
	expect_error_wh(p, "truncated PNG", 64, 64);
	assert_int_equal(truncate(p, st.st_size - 6), 0); /* inside IEND only */
	assert_int_equal(facet_image_write_png(p, &img, &err), 0);
	assert_int_equal(truncate(p, st.st_size - 6), 0);
	expect_error_wh(p, "truncated PNG", 64, 64);
	assert_int_equal(truncate(p, 20), 0); /* inside the IHDR chunk */
	expect_error_wh(p, "truncated PNG", 64, 64);
	facet_image_free(&img);
}

static void test_colour_png(void **state)
{
	(void)state;
	uint8_t rgb[4 * 4 * 3] = { 0 };
	struct facet_err err;
	const char *p = tpath("rgb.png");
	assert_int_equal(facet_image_write_png_rgb(p, 4, 4, rgb, &err), 0);
	expect_error(p, "colour PNG, expected greyscale");
}

static void test_float_nan_inf(void **state)
{
	(void)state;
	float v[4 * 4] = { 0 };
	struct facet_image f = { .width = 4, .height = 4, .channels = 1, .type = FACET_SAMPLE_F32,
				 .data = v };
	struct facet_err err;
	const char *p = tpath("nan.tiff");
	v[2 * 4 + 3] = NAN;
	assert_int_equal(facet_image_write_tiff(p, &f, &err), 0);
	expect_error(p, "NaN at (3, 2)");
	v[2 * 4 + 3] = 0;
	v[1 * 4 + 0] = -INFINITY;
	assert_int_equal(facet_image_write_tiff(p, &f, &err), 0);
	expect_error(p, "Inf at (0, 1)");
}

static void test_multi_sample_tiff(void **state)
{
	(void)state;
	float v[4 * 4 * 3] = { 0 };
	struct facet_image f = { .width = 4, .height = 4, .channels = 3, .type = FACET_SAMPLE_F32,
				 .data = v };
	struct facet_err err;
	const char *p = tpath("rgb.tiff");
	assert_int_equal(facet_image_write_tiff(p, &f, &err), 0);
	expect_error(p, "3 channels, expected 1");
}

/* libtiff must not print anything itself: its messages become err text. */
static void test_truncated_tiff_is_quiet(void **state)
{
	(void)state;
	struct facet_image img = make_u16(64, 64);
	struct facet_err err = { "" };
	const char *p = tpath("trunc.tiff"), *log = tpath("stderr.txt");
	assert_int_equal(facet_image_write_tiff_ex(p, &img, false, &err), 0);
	facet_image_free(&img);
	assert_int_equal(truncate(p, 4000), 0);

	fflush(stderr);
	int saved = dup(2);
	FILE *f = freopen(log, "w", stderr);
	assert_non_null(f);
	int r = facet_image_read(p, &img, &err);
	fflush(stderr);
	dup2(saved, 2);
	close(saved);
	assert_true(r < 0);
	assert_non_null(strstr(err.msg, p));
	assert_non_null(strstr(err.msg, "TIFF"));
	FILE *l = fopen(log, "r");
	assert_int_equal(fgetc(l), EOF); /* nothing was printed */
	fclose(l);
}

static void test_unknown_and_missing(void **state)
{
	(void)state;
	const char *p = tpath("text.png");
	write_bytes(p, "hello world\n", 12);
	expect_error(p, "not a PNG, TIFF or PGM (P5) image");
	write_bytes(p, "", 0);
	expect_error(p, "empty file");
	expect_error(tpath("does-not-exist.png"), "No such file or directory");
}

static void test_f32_wrong_size(void **state)
{
	(void)state;
	struct facet_image img = make_u8(5, 3);
	struct facet_err err = { "" };
	float f[64];
	const char *p = tpath("size.png");
	assert_int_equal(facet_image_write_png(p, &img, &err), 0);
	assert_int_equal(facet_image_read_f32(p, 4, 4, f, &err), -EINVAL);
	assert_non_null(strstr(err.msg, ": 5x3, expected 4x4"));
	assert_int_equal(facet_image_read_f32_ex(p, 6, 4, f, "manifest says", &err), -EINVAL);
	assert_non_null(strstr(err.msg, ": 5x3, manifest says 6x4"));
	facet_image_free(&img);
}

/* Issue 14: what is not a regular file fails at once (a FIFO never blocks),
 * the expected size is checked from the header before any pixel is
 * decoded, and a PGM must be exactly as long as its header says. */
static void test_hostile_files(void **state)
{
	(void)state;
	struct facet_image img, a = make_u16(40, 30);
	struct facet_err err = { "" };
	const char *fifo = tpath("fifo.png"), *dir = tpath("dir.png"), *p = tpath("cut.png");
	uint8_t buf[4096];
	FILE *f;
	size_t n;

	assert_int_equal(mkfifo(fifo, 0600), 0);
	assert_int_equal(facet_image_read(fifo, &img, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "fifo.png: a FIFO, not an image file"));
	assert_int_equal(mkdir(dir, 0700), 0);
	assert_int_equal(facet_image_read(dir, &img, &err), -EISDIR);
	assert_non_null(strstr(err.msg, "dir.png: a directory, not an image file"));

	/* a 40x30 PNG cut after its first 100 bytes: as 40x30 it is truncated,
	 * as anything else it is refused from the header */
	assert_int_equal(facet_image_write_png(p, &a, &err), 0);
	f = fopen(p, "rb");
	n = fread(buf, 1, sizeof(buf), f);
	fclose(f);
	assert_true(n > 100);
	write_bytes(p, buf, 100);
	assert_int_equal(facet_image_read_expect(p, 40, 30, "frames are", &img, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "truncated PNG"));
	assert_int_equal(facet_image_read_expect(p, 640, 480, "frames are", &img, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "cut.png: 40x30, frames are 640x480"));
	assert_null(img.data);
	facet_image_free(&a);

	/* maxval 255 over 16-bit data: twice the bytes the header allows */
	memcpy(buf, "P5 2 1 255\n\x00\x10\x00\x20", 15);
	write_bytes(tpath("half.pgm"), buf, 15);
	assert_int_equal(facet_image_read(tpath("half.pgm"), &img, &err), -EINVAL);
	assert_non_null(strstr(err.msg, "oversized PGM: 2x1 with maxval 255 needs 2 bytes of pixel "
				       "data, the file has 4"));
}

/* A greyscale PNG written by libpng with one filter type forced (or all:
 * adaptive), optionally with a tEXt chunk before the pixel data. */
static void write_png_filtered(const char *p, const struct facet_image *img, int filters, bool text)
{
	FILE *f = fopen(p, "wb");
	png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, NULL, NULL, NULL);
	png_infop info = png_create_info_struct(png);
	int depth = img->type == FACET_SAMPLE_U8 ? 8 : 16;
	size_t bpr = (size_t)img->width * (size_t)(depth / 8);
	uint8_t *row = malloc(bpr);

	assert_non_null(f);
	png_init_io(png, f);
	png_set_IHDR(png, info, (png_uint_32)img->width, (png_uint_32)img->height, depth,
		     PNG_COLOR_TYPE_GRAY, PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT,
		     PNG_FILTER_TYPE_DEFAULT);
	png_set_filter(png, PNG_FILTER_TYPE_BASE, filters);
	png_set_compression_buffer_size(png, 1000);   /* many IDAT chunks */
	if (text) {
		png_text t = { .compression = PNG_TEXT_COMPRESSION_NONE, .key = "Comment",
			       .text = "written by the test" };
		png_set_text(png, info, &t, 1);
	}
	png_write_info(png, info);
	for (int y = 0; y < img->height; y++) {
		const uint8_t *src = (const uint8_t *)img->data + (size_t)y * bpr;
		for (size_t i = 0; i < bpr; i += (size_t)(depth / 8)) {
			if (depth == 8) {
				row[i] = src[i];
			} else {
				uint16_t v;
				memcpy(&v, src + i, 2);
				row[i] = (uint8_t)(v >> 8);       /* big-endian in the file */
				row[i + 1] = (uint8_t)v;
			}
		}
		png_write_row(png, row);
	}
	png_write_end(png, NULL);
	png_destroy_write_struct(&png, &info);
	fclose(f);
	free(row);
}

/* Noise (noise_bits of it) over a gradient: every filter type sees carries
 * and wrap-around. */
static struct facet_image make_noisy(int w, int h, bool sixteen, int noise_bits, unsigned slope)
{
	struct facet_image img = sixteen ? make_u16(w, h) : make_u8(w, h);
	uint32_t x = 12345;
	for (int i = 0; i < w * h; i++) {
		x = x * 1664525u + 1013904223u;
		unsigned v = ((unsigned)(i % w) * 300u + (unsigned)(i / w) * 170u) * slope +
			     (x >> (32 - noise_bits));
		if (sixteen)
			((uint16_t *)img.data)[i] = (uint16_t)(v * 37u);
		else
			((uint8_t *)img.data)[i] = (uint8_t)v;
	}
	return img;
}

static void put_chunk(FILE *f, const char *type, const uint8_t *data, uint32_t len)
{
	uint8_t be[4] = { (uint8_t)(len >> 24), (uint8_t)(len >> 16), (uint8_t)(len >> 8),
			  (uint8_t)len };
	uint32_t crc = libdeflate_crc32(libdeflate_crc32(0, type, 4), data, len);
	uint8_t c[4] = { (uint8_t)(crc >> 24), (uint8_t)(crc >> 16), (uint8_t)(crc >> 8),
			 (uint8_t)crc };

	assert_int_equal(fwrite(be, 1, 4, f), 4);
	assert_int_equal(fwrite(type, 1, 4, f), 4);
	assert_int_equal(fwrite(data, 1, len, f), len);
	assert_int_equal(fwrite(c, 1, 4, f), 4);
}

/* A well-formed 8-bit grey w x h PNG (valid CRCs and zlib stream) whose
 * first row has filter type 5, which does not exist. */
static void write_png_bad_filter(const char *p, int w, int h)
{
	size_t raw_len = (size_t)h * ((size_t)w + 1), cap;
	uint8_t *raw = calloc(raw_len, 1), *z;
	uint8_t ihdr[13] = { (uint8_t)(w >> 24), (uint8_t)(w >> 16), (uint8_t)(w >> 8), (uint8_t)w,
			     (uint8_t)(h >> 24), (uint8_t)(h >> 16), (uint8_t)(h >> 8), (uint8_t)h,
			     8, 0, 0, 0, 0 };
	struct libdeflate_compressor *c = libdeflate_alloc_compressor(6);
	FILE *f = fopen(p, "wb");

	assert_non_null(raw);
	assert_non_null(c);
	assert_non_null(f);
	raw[0] = 5;
	cap = libdeflate_zlib_compress_bound(c, raw_len);
	z = malloc(cap);
	size_t zn = libdeflate_zlib_compress(c, raw, raw_len, z, cap);
	assert_true(zn > 0);
	assert_int_equal(fwrite("\x89PNG\r\n\x1a\n", 1, 8, f), 8);
	put_chunk(f, "IHDR", ihdr, 13);
	put_chunk(f, "IDAT", z, (uint32_t)zn);
	put_chunk(f, "IEND", ihdr, 0);       /* no data */
	fclose(f);
	libdeflate_free_compressor(c);
	free(z);
	free(raw);
}

/* The merge's read: into *buf, a buffer kept from read to read. */
static int read_reuse(const char *p, int w, int h, struct facet_image *buf, struct facet_err *err)
{
	int fd = open(p, O_RDONLY | O_CLOEXEC), r;

	assert_true(fd >= 0);
	r = facet_image_read_reuse_fd(fd, p, w, h, "manifest says", buf, err);
	close(fd);
	return r;
}

/* One buffer for every reused read of the tests below (sizes and types
 * change between them: replaced, then reused). */
static struct facet_image reused;

static void read_back_same(const char *p, const struct facet_image *img)
{
	struct facet_err err = { "" };
	struct facet_image back;
	size_t n = (size_t)img->width * img->height;
	float *f = malloc(n * sizeof(float));

	assert_int_equal(facet_image_read(p, &back, &err), 0);
	assert_same(img, &back);
	for (int twice = 0; twice < 2; twice++) {
		void *before = reused.data;
		assert_int_equal(read_reuse(p, img->width, img->height, &reused, &err), 0);
		assert_same(img, &reused);
		if (twice)
			assert_ptr_equal(reused.data, before);     /* the same buffer again */
	}
	assert_int_equal(facet_image_read_f32(p, img->width, img->height, f, &err), 0);
	for (size_t i = 0; i < n; i++)
		assert_true(f[i] == (float)(img->type == FACET_SAMPLE_U8 ? ((uint8_t *)img->data)[i]
									 : ((uint16_t *)img->data)[i]));
	facet_image_free(&back);
	free(f);
}

/* Every PNG filter type at 8 and 16 bits, many IDAT chunks (the in-memory
 * decoder), and with a tEXt chunk (left to libpng): the same pixels; noisy
 * images (files too big to be decoded inside the float buffer) and smooth
 * ones (decoded inside it). A flipped byte in the pixel data fails the read
 * with libpng's words. */
static void test_png_filters(void **state)
{
	(void)state;
	static const int filters[] = { PNG_FILTER_NONE, PNG_FILTER_SUB, PNG_FILTER_UP,
				       PNG_FILTER_AVG, PNG_FILTER_PAETH, PNG_ALL_FILTERS };
	struct facet_err err = { "" };
	struct facet_image img;
	struct stat st;
	const char *p = tpath("filt.png");

	for (int sixteen = 0; sixteen <= 1; sixteen++) {
		struct facet_image a = make_noisy(61, 17, sixteen, 10, 1),
				   smooth = make_noisy(64, 40, sixteen, 1, 0);
		for (size_t k = 0; k < sizeof(filters) / sizeof(filters[0]); k++) {
			write_png_filtered(p, &a, filters[k], false);
			read_back_same(p, &a);
			write_png_filtered(p, &a, filters[k], true);
			read_back_same(p, &a);
			write_png_filtered(p, &smooth, filters[k], false);
			assert_int_equal(stat(p, &st), 0);
			assert_true(st.st_size <= 2 * 64 * 40 - 40);   /* fits before the raw rows */
			read_back_same(p, &smooth);
		}
		facet_image_free(&smooth);
		/* one flipped bit in the middle of the pixel data: a CRC error */
		write_png_filtered(p, &a, PNG_ALL_FILTERS, false);
		FILE *f = fopen(p, "r+b");
		uint8_t b;
		assert_int_equal(fseek(f, 200, SEEK_SET), 0);
		assert_int_equal(fread(&b, 1, 1, f), 1);
		b ^= 0x10;
		assert_int_equal(fseek(f, 200, SEEK_SET), 0);
		assert_int_equal(fwrite(&b, 1, 1, f), 1);
		fclose(f);
		assert_int_equal(facet_image_read(p, &img, &err), -EINVAL);
		assert_non_null(strstr(err.msg, "filt.png: bad PNG: IDAT: CRC error"));
		assert_int_equal(read_reuse(p, a.width, a.height, &reused, &err), -EINVAL);
		assert_non_null(strstr(err.msg, "filt.png: bad PNG: IDAT: CRC error"));
		/* cut short: libpng's word for it, also into the reused buffer */
		write_png_filtered(p, &a, PNG_ALL_FILTERS, false);
		assert_int_equal(stat(p, &st), 0);
		assert_int_equal(truncate(p, st.st_size - 30), 0);
		assert_int_equal(read_reuse(p, a.width, a.height, &reused, &err), -EINVAL);
		assert_non_null(strstr(err.msg, "filt.png: truncated PNG"));
		assert_int_equal(facet_image_read(p, &img, &err), -EINVAL);
		assert_non_null(strstr(err.msg, "filt.png: truncated PNG"));
		/* a bad filter type (5) in the first row: declined, libpng's message */
		write_png_bad_filter(p, a.width, a.height);
		assert_int_equal(read_reuse(p, a.width, a.height, &reused, &err), -EINVAL);
		assert_non_null(strstr(err.msg, "filt.png: bad PNG: "));
		char reuse_msg[sizeof(err.msg)];
		snprintf(reuse_msg, sizeof(reuse_msg), "%s", err.msg);
		assert_int_equal(facet_image_read(p, &img, &err), -EINVAL);
		assert_string_equal(err.msg, reuse_msg);
		facet_image_free(&a);
	}
	/* A file above FACET_PNG_FAST_REUSE_MAX (16 bits of noise: incompressible)
	 * goes row by row through libpng into the reused buffer: same pixels. */
	struct facet_image big = make_noisy(1200, 1000, true, 16, 1);
	write_png_filtered(p, &big, PNG_ALL_FILTERS, false);
	assert_int_equal(stat(p, &st), 0);
	assert_true(st.st_size > (off_t)FACET_PNG_FAST_REUSE_MAX);
	read_back_same(p, &big);
	facet_image_free(&big);
	facet_image_free(&reused);
}

/* Every way of damaging a small 16-bit frame (cut at every 5th length,
 * a bit flipped at every 7th byte): the merge's reused-buffer read fails
 * or succeeds exactly as a fresh read does, with the same message (the
 * fast path takes only what it has checked, libpng words the rest), and
 * the buffer keeps serving the next frame. */
static void test_reuse_hostile(void **state)
{
	(void)state;
	struct facet_image a = make_noisy(61, 17, true, 10, 1), img;
	struct facet_err e1 = { "" }, e2 = { "" };
	const char *p = tpath("hostile.png"), *q = tpath("damaged.png");
	uint8_t *buf;
	long n;
	FILE *f;

	write_png_filtered(p, &a, PNG_ALL_FILTERS, false);
	f = fopen(p, "rb");
	assert_non_null(f);
	fseek(f, 0, SEEK_END);
	n = ftell(f);
	rewind(f);
	buf = malloc((size_t)n);
	assert_int_equal(fread(buf, 1, (size_t)n, f), (size_t)n);
	fclose(f);
	for (long k = 0; k < 2 * n; k++) {
		long cut = k < n ? k : n, flip = k < n ? -1 : k - n;
		if ((k < n && k % 5) || (k >= n && flip % 7))
			continue;
		if (flip >= 0)
			buf[flip] ^= 0x04;
		write_bytes(q, buf, (size_t)cut);
		if (flip >= 0)
			buf[flip] ^= 0x04;
		int r1 = read_reuse(q, 61, 17, &reused, &e1);
		int r2 = facet_image_read_expect(q, 61, 17, "manifest says", &img, &e2);
		assert_int_equal(r1, r2);
		if (r1 == 0) {
			assert_same(&a, &reused);
			assert_same(&a, &img);
			facet_image_free(&img);
		} else {
			assert_string_equal(e1.msg, e2.msg);
		}
	}
	/* and the buffer still decodes a good frame */
	assert_int_equal(read_reuse(p, 61, 17, &reused, &e1), 0);
	assert_same(&a, &reused);
	facet_image_free(&reused);
	free(buf);
	facet_image_free(&a);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_png_round_trip),
		cmocka_unit_test(test_png16_byte_order),
		cmocka_unit_test(test_png_filters),
		cmocka_unit_test(test_reuse_hostile),
		cmocka_unit_test(test_tiff_round_trip),
		cmocka_unit_test(test_tiff_tiled),
		cmocka_unit_test(test_pgm_round_trip),
		cmocka_unit_test(test_pgm_handmade),
		cmocka_unit_test(test_truncated_png),
		cmocka_unit_test(test_colour_png),
		cmocka_unit_test(test_float_nan_inf),
		cmocka_unit_test(test_multi_sample_tiff),
		cmocka_unit_test(test_truncated_tiff_is_quiet),
		cmocka_unit_test(test_unknown_and_missing),
		cmocka_unit_test(test_f32_wrong_size),
		cmocka_unit_test(test_hostile_files),
	};
	return cmocka_run_group_tests(tests, facet_test_tmpdir_setup, facet_test_tmpdir_teardown);
}
