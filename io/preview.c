/* preview.png with cairo: title, map, colour bar, swatches, statistics,
 * scale bar (io/preview.h). */
#include "io/preview.h"

#include <cairo.h>
#include <cairo-ft.h>
#include <fontconfig/fontconfig.h>
#include <ft2build.h>
#include FT_FREETYPE_H
#include <pthread.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "common/hugemem.h"
#include "io/colormap.h"
#include "io/image.h"
#include "io/output.h"
#include "model/reflectance.h"

#define RAD2DEG (180.0 / 3.14159265358979323846)
#define FONT "DejaVu Sans"
/* Debian's fonts-dejavu-core; elsewhere FACET_FONT_DIR at build time. */
#ifndef FACET_FONT_DIR
#define FACET_FONT_DIR "/usr/share/fonts/truetype/dejavu"
#endif

/* ---- numbers ------------------------------------------------------------- */

/* The finite values of sigma_rad[0..n), in order, as floats: the colour
 * range and the statistics need only those (a fifth of the map where the
 * lobe is seldom sampled), and a buffer touched m values deep costs m / 1024
 * fresh pages where a map-sized one cost n / 1024. NULL: out of memory. */
static float *finite_values(const float *sigma_rad, size_t n, size_t *m)
{
	float *v = malloc((n ? n : 1) * sizeof(float));

	*m = 0;
	if (!v)
		return NULL;
	for (size_t i = 0; i < n; i++)
		if (isfinite(sigma_rad[i]))
			v[(*m)++] = sigma_rad[i];
	return v;
}

/* p02..p98 of the m finite values v (4096-bin histogram: a display range
 * needs no more), widened when the map is (nearly) flat. */
static void auto_range(const float *v, size_t m, double *lo, double *hi)
{
	enum { BINS = 4096 };
	size_t *hist = calloc(BINS, sizeof(size_t));
	double mn = INFINITY, mx = -INFINITY, width;
	size_t acc = 0;

	for (size_t i = 0; i < m; i++) {
		mn = fmin(mn, v[i] * RAD2DEG);
		mx = fmax(mx, v[i] * RAD2DEG);
	}
	*lo = m ? mn : 0;
	*hi = m ? mx : 1;
	if (hist && m && mx > mn) {
		width = (mx - mn) / BINS;
		for (size_t i = 0; i < m; i++) {
			long b = (long)((v[i] * RAD2DEG - mn) / width);
			hist[b < 0 ? 0 : b >= BINS ? BINS - 1 : b]++;
		}
		for (int b = 0; b < BINS; b++) {
			size_t next = acc + hist[b];
			if (acc <= m / 50 && next > m / 50)
				*lo = mn + b * width;
			if (acc < m - m / 50 && next >= m - m / 50)
				*hi = mn + (b + 1) * width;
			acc = next;
		}
	}
	free(hist);
	if (!(*hi - *lo > 1e-6 * fmax(1.0, fabs(*hi)))) {
		double mid = 0.5 * (*lo + *hi);
		*lo = mid - 0.5;
		*hi = mid + 0.5;
	}
}

static double nice_step(double range, int parts)
{
	double raw = range / parts, mag = pow(10, floor(log10(raw))), f = raw / mag;
	return (f < 1.5 ? 1 : f < 3 ? 2 : f < 7 ? 5 : 10) * mag;
}

static void tick_label(double v, double step, char *buf, size_t size)
{
	int dec = step >= 1 ? 0 : (int)ceil(-log10(step) - 1e-9);
	if (fabs(v) < 0.5 * step * 1e-6)
		v = 0; /* no "-0" */
	snprintf(buf, size, "%.*f", dec > 6 ? 6 : dec, v);
}

double facet_pixel_size_mm(const struct facet_config *cfg)
{
	const struct facet_camera_cfg *c = &cfg->camera;
	double C[3], d[3], t, len;

	if (c->projection == FACET_PROJ_ORTHOGRAPHIC)
		return c->pixel_mm > 0 ? c->pixel_mm : NAN;
	if (!(c->fx > 0))
		return NAN;
	if (c->pose == FACET_POSE_LOOKAT) {
		for (int i = 0; i < 3; i++) {
			C[i] = c->position[i];
			d[i] = c->look_at[i] - c->position[i];
		}
	} else {
		/* X_cam = R X + t: centre -R^T t, axis R^T (0,0,1) (Rodrigues). */
		double th = sqrt(c->rvec[0] * c->rvec[0] + c->rvec[1] * c->rvec[1] + c->rvec[2] * c->rvec[2]);
		double k[3] = { 0, 0, 1 }, R[3][3];
		if (th > 0)
			for (int i = 0; i < 3; i++)
				k[i] = c->rvec[i] / th;
		double s = sin(th), co = cos(th), v = 1 - co;
		if (th == 0)
			k[0] = k[1] = 0, k[2] = 1;
		R[0][0] = co + k[0] * k[0] * v;        R[0][1] = k[0] * k[1] * v - k[2] * s; R[0][2] = k[0] * k[2] * v + k[1] * s;
		R[1][0] = k[1] * k[0] * v + k[2] * s; R[1][1] = co + k[1] * k[1] * v;        R[1][2] = k[1] * k[2] * v - k[0] * s;
		R[2][0] = k[2] * k[0] * v - k[1] * s; R[2][1] = k[2] * k[1] * v + k[0] * s; R[2][2] = co + k[2] * k[2] * v;
		for (int i = 0; i < 3; i++) {
			C[i] = -(R[0][i] * c->tvec[0] + R[1][i] * c->tvec[1] + R[2][i] * c->tvec[2]);
			d[i] = R[2][i];
		}
	}
	len = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
	if (!(len > 0) || fabs(d[2]) < 1e-9 * len)
		return NAN;
	t = -C[2] / d[2];   /* C + t d on z = 0 */
	if (!(t > 0))
		return NAN;
	return t * len / c->fx;
}

void facet_preview_bench(const struct facet_config *cfg, char *buf, size_t len)
{
	const char *name = strrchr(cfg->path, '/');

	name = name ? name + 1 : cfg->path[0] ? cfg->path : "built-in configuration";
	snprintf(buf, len, "%s: %s camera %d\xc3\x97%d, %d light%s", name, cfg->camera.driver,
		 cfg->camera.width, cfg->camera.height, cfg->n_lights, cfg->n_lights == 1 ? "" : "s");
}

/* ---- drawing ------------------------------------------------------------- */

static const uint8_t undefined_rgb[3] = { 214, 214, 214 };

struct layout {
	double fs, pad, k;            /* font size, margin, map scale */
	double map_x, map_y, dw, dh;  /* map on the canvas */
	double bar_x, bar_y, bar_w, bar_h;
	int W, H;
};

static void rgb(cairo_t *cr, const uint8_t c[3])
{
	cairo_set_source_rgb(cr, c[0] / 255.0, c[1] / 255.0, c[2] / 255.0);
}

/* The two faces of the preview, regular and bold, opened once per process
 * straight from their files with FreeType: cairo's toy font API would ask
 * fontconfig, whose start (its configuration and caches) costs 6-10 ms of
 * CPU for every `facet fit`, ten times the opening of the files. Where a
 * file is missing, the toy API finds DejaVu Sans (or its substitute)
 * through fontconfig as before. */
static struct {
	pthread_once_t once;
	FT_Library lib;
	cairo_font_face_t *face[2];   /* NULL: the toy API */
	cairo_font_options_t *options; /* what Debian's fontconfig gives DejaVu */
	bool used_fontconfig;         /* a face is missing: the toy API for it */
} fonts = { .once = PTHREAD_ONCE_INIT };

static const cairo_user_data_key_t ft_face_key;

static void ft_face_done(void *face)
{
	FT_Done_Face(face);
}

static cairo_font_face_t *open_face(const char *file)
{
	char path[256];
	FT_Face ft;
	cairo_font_face_t *f;

	snprintf(path, sizeof(path), "%s/%s", FACET_FONT_DIR, file);
	if (FT_New_Face(fonts.lib, path, 0, &ft) != 0)
		return NULL;
	f = cairo_ft_font_face_create_for_ft_face(ft, 0);
	/* The FT_Face lives as long as cairo's face: freed with it. */
	if (cairo_font_face_status(f) != CAIRO_STATUS_SUCCESS ||
	    cairo_font_face_set_user_data(f, &ft_face_key, ft, ft_face_done) != CAIRO_STATUS_SUCCESS) {
		cairo_font_face_destroy(f);
		FT_Done_Face(ft);
		return NULL;
	}
	return f;
}

static void release_fonts(void);

static void open_fonts(void)
{
	if (FT_Init_FreeType(&fonts.lib) == 0) {
		fonts.face[0] = open_face("DejaVuSans.ttf");
		fonts.face[1] = open_face("DejaVuSans-Bold.ttf");
	}
	fonts.used_fontconfig = !fonts.face[0] || !fonts.face[1];
	/* fontconfig's defaults for these faces (fc-match -v): grey
	 * antialiasing, slight hinting; the toy API applied them. */
	fonts.options = cairo_font_options_create();
	cairo_font_options_set_antialias(fonts.options, CAIRO_ANTIALIAS_GRAY);
	cairo_font_options_set_hint_style(fonts.options, CAIRO_HINT_STYLE_SLIGHT);
	atexit(release_fonts);
}

static void font(cairo_t *cr, double size, bool bold)
{
	cairo_font_face_t *f = fonts.face[bold];

	if (f) {
		cairo_set_font_face(cr, f);
		cairo_set_font_options(cr, fonts.options);
	} else {
		cairo_select_font_face(cr, FONT, CAIRO_FONT_SLANT_NORMAL,
				       bold ? CAIRO_FONT_WEIGHT_BOLD : CAIRO_FONT_WEIGHT_NORMAL);
	}
	cairo_set_font_size(cr, size);
}

static double text_w(cairo_t *cr, const char *s)
{
	cairo_text_extents_t e;

	cairo_text_extents(cr, s, &e);
	return e.x_advance;
}

static void text(cairo_t *cr, double x, double y, const char *s)
{
	cairo_move_to(cr, x, y);
	cairo_show_text(cr, s);
}

/* The map as a w x h RGB24 image: viridis, grey where not fitted, light
 * grey where fitted but sigma undefined. */
static uint32_t map_colour(const float *sigma, const float *kd, size_t i, double lo, double hi)
{
	double deg = sigma[i] * RAD2DEG;
	uint8_t c[3];

	if (isfinite(deg))
		facet_viridis((deg - lo) / (hi - lo), c);
	else
		memcpy(c, kd && isfinite(kd[i]) ? undefined_rgb : facet_nan_grey, 3);
	return (uint32_t)c[0] << 16 | (uint32_t)c[1] << 8 | c[2];
}

/* pix: sigma and kd hold n values at those frame pixels (module header). */
static cairo_surface_t *map_surface(const float *sigma, const float *kd, const uint32_t *pix,
				    size_t n, int w, int h, double lo, double hi)
{
	cairo_surface_t *s = cairo_image_surface_create(CAIRO_FORMAT_RGB24, w, h);
	int stride = cairo_image_surface_get_stride(s);
	unsigned char *data = cairo_image_surface_get_data(s);
	const uint32_t grey = (uint32_t)facet_nan_grey[0] << 16 | (uint32_t)facet_nan_grey[1] << 8 |
			      facet_nan_grey[2];

	if (cairo_surface_status(s) != CAIRO_STATUS_SUCCESS)
		return s;
	cairo_surface_flush(s);
	for (int y = 0; y < h; y++) {
		uint32_t *row = (uint32_t *)(void *)(data + (size_t)y * (size_t)stride);
		for (int x = 0; x < w; x++)
			row[x] = pix ? grey : map_colour(sigma, kd, (size_t)y * (size_t)w + (size_t)x, lo, hi);
	}
	for (size_t i = 0; pix && i < n; i++) {
		uint32_t *row = (uint32_t *)(void *)(data + (size_t)(pix[i] / (uint32_t)w) * (size_t)stride);
		row[pix[i] % (uint32_t)w] = map_colour(sigma, kd, i, lo, hi);
	}
	cairo_surface_mark_dirty(s);
	return s;
}

/* Whether the map lies on whole canvas pixels at a whole scale (k >= 1),
 * inside the canvas: then draw_map_direct() draws it. */
static bool map_on_pixels(cairo_surface_t *canvas, const struct layout *L, int w, int h)
{
	int k = (int)L->k, x0 = (int)L->map_x, y0 = (int)L->map_y;

	return cairo_image_surface_get_data(canvas) && k >= 1 && L->k == k && L->map_x == x0 &&
	       L->map_y == y0 && x0 >= 0 && y0 >= 0 &&
	       x0 + w * k <= cairo_image_surface_get_width(canvas) &&
	       y0 + h * k <= cairo_image_surface_get_height(canvas);
}

/* The map scaled up by whole pixels straight into the canvas, one canvas
 * row per map row coloured and copied to the k - 1 rows below: what
 * cairo's nearest-neighbour paint of map_surface() at an integer scale and
 * offset gives, pixel for pixel, without a w x h surface of fresh pages and
 * pixman's generic scaling. Only where map_on_pixels(). */
static void draw_map_direct(cairo_surface_t *canvas, const struct layout *L, const float *sigma,
			    const float *kd, const uint32_t *pix, size_t n, int w, int h, double lo,
			    double hi)
{
	int k = (int)L->k, x0 = (int)L->map_x, y0 = (int)L->map_y;
	int stride = cairo_image_surface_get_stride(canvas);
	unsigned char *data = cairo_image_surface_get_data(canvas);
	const uint32_t grey = (uint32_t)facet_nan_grey[0] << 16 | (uint32_t)facet_nan_grey[1] << 8 |
			      facet_nan_grey[2];
	size_t j = 0, row_bytes = (size_t)w * (size_t)k * 4;

	cairo_surface_flush(canvas);
	for (int y = 0; y < h; y++) {
		unsigned char *first = data + (size_t)(y0 + y * k) * (size_t)stride;
		uint32_t *row = (uint32_t *)(void *)first + x0;
		if (pix) {
			for (size_t x = 0; x < (size_t)w * (size_t)k; x++)
				row[x] = grey;
			/* pix ascending: the stored pixels of row y come next */
			for (; j < n && pix[j] / (uint32_t)w == (uint32_t)y; j++) {
				uint32_t c = map_colour(sigma, kd, j, lo, hi);
				for (int d = 0; d < k; d++)
					row[(size_t)(pix[j] % (uint32_t)w) * (size_t)k + (size_t)d] = c;
			}
		} else {
			for (int x = 0; x < w; x++) {
				uint32_t c = map_colour(sigma, kd, (size_t)y * (size_t)w + (size_t)x, lo, hi);
				for (int d = 0; d < k; d++)
					row[(size_t)x * (size_t)k + (size_t)d] = c;
			}
		}
		for (int d = 1; d < k; d++)
			memcpy(first + (size_t)d * (size_t)stride + (size_t)x0 * 4, row, row_bytes);
	}
	cairo_surface_mark_dirty_rectangle(canvas, x0, y0, w * k, h * k);
}

/* White, except under a map that draw_map_direct() covers (0.6 of the
 * canvas, written once instead of twice). */
static void paint_background(cairo_t *cr, const struct layout *L, bool map_on_px)
{
	cairo_set_source_rgb(cr, 1, 1, 1);
	if (!map_on_px) {
		cairo_paint(cr);
		return;
	}
	cairo_rectangle(cr, 0, 0, L->W, L->map_y);
	cairo_rectangle(cr, 0, L->map_y + L->dh, L->W, L->H - (L->map_y + L->dh));
	cairo_rectangle(cr, 0, L->map_y, L->map_x, L->dh);
	cairo_rectangle(cr, L->map_x + L->dw, L->map_y, L->W - (L->map_x + L->dw), L->dh);
	cairo_fill(cr);
}

static void draw_map_border(cairo_t *cr, const struct layout *L)
{
	cairo_set_source_rgb(cr, 0.2, 0.2, 0.2);
	cairo_set_line_width(cr, 1);
	cairo_rectangle(cr, L->map_x - 0.5, L->map_y - 0.5, L->dw + 1, L->dh + 1);
	cairo_stroke(cr);
}

static void draw_map(cairo_t *cr, const struct layout *L, cairo_surface_t *map)
{
	cairo_save(cr);
	cairo_translate(cr, L->map_x, L->map_y);
	cairo_scale(cr, L->k, L->k);
	cairo_set_source_surface(cr, map, 0, 0);
	cairo_pattern_set_filter(cairo_get_source(cr), L->k >= 1 ? CAIRO_FILTER_NEAREST : CAIRO_FILTER_GOOD);
	cairo_paint(cr);
	cairo_restore(cr);
}

static void draw_colour_bar(cairo_t *cr, const struct layout *L, double lo, double hi)
{
	double step = nice_step(hi - lo, 5), first = ceil(lo / step - 1e-9) * step;
	char buf[32];
	uint8_t c[3];

	for (int y = 0; y < (int)ceil(L->bar_h); y++) {
		facet_viridis(1.0 - (y + 0.5) / L->bar_h, c);
		rgb(cr, c);
		cairo_rectangle(cr, L->bar_x, L->bar_y + y, L->bar_w, 1.0);
		cairo_fill(cr);
	}
	cairo_set_source_rgb(cr, 0, 0, 0);
	cairo_set_line_width(cr, 1);
	cairo_rectangle(cr, L->bar_x - 0.5, L->bar_y - 0.5, L->bar_w + 1, L->bar_h + 1);
	cairo_stroke(cr);
	font(cr, L->fs * 0.85, false);
	for (double v = first; v <= hi + 1e-9 * step; v += step) {
		double y = L->bar_y + L->bar_h * (1.0 - (v - lo) / (hi - lo));
		cairo_move_to(cr, L->bar_x + L->bar_w, y);
		cairo_line_to(cr, L->bar_x + L->bar_w + 0.35 * L->fs, y);
		cairo_stroke(cr);
		tick_label(v, step, buf, sizeof(buf));
		text(cr, L->bar_x + L->bar_w + 0.5 * L->fs, y + 0.3 * L->fs, buf);
	}
	font(cr, L->fs * 0.9, true);
	text(cr, L->bar_x, L->bar_y - 0.6 * L->fs, "\xcf\x83\xce\xb1 (deg)");  /* σα (deg) */
}

static void swatch(cairo_t *cr, const struct layout *L, double y, const uint8_t c[3], const char *label)
{
	rgb(cr, c);
	cairo_rectangle(cr, L->bar_x, y, L->bar_w, L->fs);
	cairo_fill_preserve(cr);
	cairo_set_source_rgb(cr, 0, 0, 0);
	cairo_set_line_width(cr, 1);
	cairo_stroke(cr);
	font(cr, L->fs * 0.85, false);
	text(cr, L->bar_x + L->bar_w + 0.5 * L->fs, y + 0.8 * L->fs, label);
}

/* A bar of a round length near a fifth of the map's width, bottom left. */
static void draw_scale_bar(cairo_t *cr, const struct layout *L, double pixel_mm)
{
	double mm_per_px = pixel_mm / L->k, len_mm = nice_step(L->dw * mm_per_px, 5), len_px;
	double x, y, fs = L->fs * 0.85;
	char label[32];

	if (!(pixel_mm > 0) || !isfinite(pixel_mm))
		return;
	len_px = len_mm / mm_per_px;
	if (len_px < 0.1 * L->dw)   /* nice_step rounds down: take the next round length */
		len_mm *= 2, len_px *= 2;
	if (len_mm >= 1)
		snprintf(label, sizeof(label), "%g mm", len_mm);
	else
		snprintf(label, sizeof(label), "%g \xc2\xb5m", len_mm * 1000);  /* µm */
	font(cr, fs, false);
	x = L->map_x + 0.6 * L->fs;
	y = L->map_y + L->dh - 0.6 * L->fs;
	cairo_set_source_rgba(cr, 1, 1, 1, 0.8);
	cairo_rectangle(cr, x - 0.3 * fs, y - 1.7 * fs, fmax(len_px, text_w(cr, label)) + 0.6 * fs, 2.1 * fs);
	cairo_fill(cr);
	cairo_set_source_rgb(cr, 0, 0, 0);
	cairo_rectangle(cr, x, y - 0.3 * fs, len_px, 0.3 * fs);
	cairo_fill(cr);
	text(cr, x, y - 0.55 * fs, label);
}

struct counts {
	size_t pixels, fitted, defined;
	struct facet_stat deg;
};

/* fin: the m finite sigma values (finite_values), made degrees in place. */
static void count(const float *sigma, const float *kd, size_t n, size_t n_pixels, float *fin,
		  size_t m, struct counts *c)
{
	size_t k = 0;

	memset(c, 0, sizeof(*c));
	c->pixels = n_pixels ? n_pixels : n;
	for (size_t i = 0; i < n; i++)
		c->fitted += kd ? isfinite(kd[i]) : isfinite(sigma[i]);
	c->defined = m;
	/* a float of degrees overflows where radians did not: not a value */
	for (size_t i = 0; i < m; i++) {
		float d = (float)(fin[i] * RAD2DEG);
		if (isfinite(d))
			fin[k++] = d;
	}
	facet_stat_compute(fin, k, &c->deg);
}

static void stats_lines(const struct counts *c, char l1[256], char l2[256])
{
	double fp = c->pixels ? 100.0 * (double)c->fitted / (double)c->pixels : 0;
	double dp = c->pixels ? 100.0 * (double)c->defined / (double)c->pixels : 0;

	if (c->defined)
		snprintf(l1, 256, "\xcf\x83\xce\xb1 median %.3f\xc2\xb0   p05\xe2\x80\x93p95 %.3f\xe2\x80\x93%.3f\xc2\xb0"
			 "   mean %.3f \xc2\xb1 %.3f\xc2\xb0   Sdq median %.4f",
			 c->deg.median, c->deg.p05, c->deg.p95, c->deg.mean, c->deg.std,
			 facet_sdq(c->deg.median / RAD2DEG));
	else
		snprintf(l1, 256, "\xcf\x83\xce\xb1 undefined everywhere (no specular lobe sampled)");
	snprintf(l2, 256, "fitted %zu of %zu pixels (%.1f %%)   \xcf\x83\xce\xb1 defined at %zu (%.1f %%)",
		 c->fitted, c->pixels, fp, c->defined, dp);
}

static void title_lines(const struct facet_preview_info *in, char t[256], char sub[512])
{
	char when[64] = "";

	if (in->time_unix_ns) {
		time_t s = (time_t)(in->time_unix_ns / 1000000000LL);
		struct tm tm;
		gmtime_r(&s, &tm);
		strftime(when, sizeof(when), "%Y-%m-%d %H:%M UTC", &tm);
	}
	snprintf(t, 256, "Roughness \xcf\x83\xce\xb1%s%s", in->sample_id ? " \xe2\x80\x94 sample " : "",
		 in->sample_id ? in->sample_id : "");
	snprintf(sub, 512, "%s%s%s", when, when[0] && in->bench ? "   \xc2\xb7   " : "",
		 in->bench ? in->bench : "");
}

/* Positions of everything, from the map size and the text widths. */
static void plan(cairo_t *cr, struct layout *L, int w, int h, const char *title, const char *sub,
		 const char *s1, const char *s2)
{
	double longest = w > h ? w : h, legend_w, top, stats_w, body_h;

	L->k = longest < 480 ? ceil(480.0 / longest) : longest > 1600 ? 1600.0 / longest : 1.0;
	L->dw = w * L->k;
	L->dh = h * L->k;
	L->fs = fmin(22, fmax(12, round(fmax(L->dh, 0.6 * L->dw) / 30)));
	L->pad = L->fs;
	font(cr, L->fs * 0.85, false);
	legend_w = L->fs * 1.4 + 0.5 * L->fs + text_w(cr, "fitted, \xcf\x83 undefined");
	top = round(L->pad + (sub[0] ? 2.9 : 1.7) * L->fs);
	L->map_x = L->pad;
	L->map_y = top;
	L->bar_w = 1.4 * L->fs;
	L->bar_x = round(L->map_x + L->dw + 1.5 * L->pad);
	L->bar_y = round(top + 1.6 * L->fs);
	body_h = fmax(L->dh, 12 * L->fs);
	L->bar_h = body_h - 1.6 * L->fs - 3.2 * L->fs;
	font(cr, L->fs * 0.9, false);
	stats_w = fmax(text_w(cr, s1), text_w(cr, s2));
	font(cr, L->fs * 1.3, true);
	stats_w = fmax(stats_w, text_w(cr, title));
	font(cr, L->fs * 0.9, false);
	stats_w = fmax(stats_w, text_w(cr, sub));
	L->W = (int)ceil(fmax(L->bar_x + legend_w + L->pad, L->pad + stats_w + L->pad));
	L->H = (int)ceil(top + body_h + 0.8 * L->fs + 2.6 * L->fs + L->pad);
}

static void draw_text_blocks(cairo_t *cr, const struct layout *L, const char *title, const char *sub,
			     const char *s1, const char *s2)
{
	double y = L->map_y + fmax(L->dh, 12 * L->fs) + 1.6 * L->fs;

	cairo_set_source_rgb(cr, 0, 0, 0);
	font(cr, L->fs * 1.3, true);
	text(cr, L->pad, L->pad + 1.1 * L->fs, title);
	font(cr, L->fs * 0.9, false);
	cairo_set_source_rgb(cr, 0.25, 0.25, 0.25);
	text(cr, L->pad, L->pad + 2.4 * L->fs, sub);
	cairo_set_source_rgb(cr, 0, 0, 0);
	text(cr, L->pad, y, s1);
	text(cr, L->pad, y + 1.3 * L->fs, s2);
}

/* The canvas's RGB24 pixels packed in place into PNG rows (a filter-type
 * byte, 0, then RGB bytes; the canvas is not drawn on again): row y's
 * pixel x lands at y (3 w + 1) + 1 + 3 x, never past where it is read
 * from, y stride + 4 x, so a forward pass is safe and no second
 * canvas-sized buffer is needed; only row 0's filter byte overwrites a
 * pixel not read yet, so it is set last. */
static int write_surface(const char *path, cairo_surface_t *s, struct facet_err *err)
{
	int w = cairo_image_surface_get_width(s), h = cairo_image_surface_get_height(s);
	int stride = cairo_image_surface_get_stride(s);
	unsigned char *data = cairo_image_surface_get_data(s);

	if (!data)
		return facet_err_set(err, -ENOMEM, "%s: out of memory", path);
	cairo_surface_flush(s);
	for (int y = 0; y < h; y++) {
		const unsigned char *row = data + (size_t)y * (size_t)stride;
		uint8_t *out = data + (size_t)y * ((size_t)w * 3 + 1) + 1;
		for (int x = 0; x < w; x++) {
			uint32_t px;
			memcpy(&px, row + 4 * (size_t)x, 4);
			out[3 * x + 0] = (uint8_t)(px >> 16);
			out[3 * x + 1] = (uint8_t)(px >> 8);
			out[3 * x + 2] = (uint8_t)px;
		}
		out[-1] = 0;
	}
	return facet_image_write_png_rgb_rows(path, w, h, data, err);
}

/* The canvas, in a buffer of ours on huge pages (common/hugemem.h): the
 * 2 MB of an 854x613 preview, page by page, cost a third of its drawing.
 * *pixels is freed after the surface. */
static cairo_surface_t *canvas_create(int w, int h, unsigned char **pixels)
{
	int stride = cairo_format_stride_for_width(CAIRO_FORMAT_RGB24, w);

	*pixels = stride > 0 ? facet_alloc_huge((size_t)stride * (size_t)h) : NULL;
	if (!*pixels)
		return cairo_image_surface_create(CAIRO_FORMAT_RGB24, w, h);
	return cairo_image_surface_create_for_data(*pixels, CAIRO_FORMAT_RGB24, w, h, stride);
}

static int draw_all(const char *path, const float *sigma, int w, int h,
		    const struct facet_preview_info *in, const struct counts *cnt, double lo, double hi,
		    struct facet_err *err)
{
	char title[256], sub[512], s1[256], s2[256];
	struct layout L;
	cairo_surface_t *probe = cairo_image_surface_create(CAIRO_FORMAT_RGB24, 1, 1), *canvas,
			*map = NULL;
	unsigned char *pixels = NULL;
	cairo_t *cr = cairo_create(probe);
	size_t n = in->pix ? in->n_stored : (size_t)w * (size_t)h;
	int r = 0;
	bool on_px;

	title_lines(in, title, sub);
	stats_lines(cnt, s1, s2);
	plan(cr, &L, w, h, title, sub, s1, s2);
	cairo_destroy(cr);
	cairo_surface_destroy(probe);
	canvas = canvas_create(L.W, L.H, &pixels);
	cr = cairo_create(canvas);
	if (cairo_status(cr) != CAIRO_STATUS_SUCCESS) {
		r = facet_err_set(err, -ENOMEM, "%s: cannot draw a %dx%d preview", path, L.W, L.H);
		goto out;
	}
	on_px = map_on_pixels(canvas, &L, w, h);
	paint_background(cr, &L, on_px);
	if (on_px)
		draw_map_direct(canvas, &L, sigma, in->kd, in->pix, n, w, h, lo, hi);
	else {
		map = map_surface(sigma, in->kd, in->pix, in->n_stored, w, h, lo, hi);
		if (cairo_surface_status(map) != CAIRO_STATUS_SUCCESS) {
			r = facet_err_set(err, -ENOMEM, "%s: cannot draw a %dx%d preview", path, L.W, L.H);
			goto out;
		}
		draw_map(cr, &L, map);
	}
	draw_map_border(cr, &L);
	draw_scale_bar(cr, &L, in->pixel_mm);
	draw_colour_bar(cr, &L, lo, hi);
	swatch(cr, &L, L.bar_y + L.bar_h + 0.9 * L.fs, facet_nan_grey, "not fitted");
	if (in->kd)
		swatch(cr, &L, L.bar_y + L.bar_h + 2.2 * L.fs, undefined_rgb, "fitted, \xcf\x83 undefined");
	draw_text_blocks(cr, &L, title, sub, s1, s2);
	r = write_surface(path, canvas, err);
out:
	cairo_destroy(cr);
	cairo_surface_destroy(map);
	cairo_surface_destroy(canvas);
	free(pixels);
	return r;
}

/* The faces, cairo's caches and (where the toy API was used) fontconfig's
 * configuration live for the process; they are released at exit (no cairo
 * object exists then), so leak checkers see only facet's own memory. */
static void release_fonts(void)
{
	for (int i = 0; i < 2; i++)
		cairo_font_face_destroy(fonts.face[i]);
	cairo_font_options_destroy(fonts.options);
	cairo_debug_reset_static_data();
	if (fonts.lib)
		FT_Done_FreeType(fonts.lib);
	if (fonts.used_fontconfig)
		FcFini();
}

void facet_preview_prepare(void)
{
	pthread_once(&fonts.once, open_fonts);
}

int facet_preview_render(const char *path, const float *sigma_rad, int w, int h,
			 const struct facet_preview_info *info, struct facet_err *err)
{
	static const struct facet_preview_info none = { .pixel_mm = NAN, .lo_deg = NAN, .hi_deg = NAN };
	const struct facet_preview_info *in = info ? info : &none;
	double lo = in->lo_deg, hi = in->hi_deg;
	size_t n = in->pix ? in->n_stored : (size_t)w * (size_t)h, m;
	struct counts cnt;
	float *fin;

	if (w <= 0 || h <= 0 || w > 65536 || h > 65536)
		return facet_err_set(err, -EINVAL, "%s: bad preview size %dx%d", path, w, h);
	facet_preview_prepare();
	fin = finite_values(sigma_rad, n, &m);
	if (!fin)
		return facet_err_set(err, -ENOMEM, "%s: out of memory", path);
	if (!isfinite(lo) || !isfinite(hi) || !(hi > lo))
		auto_range(fin, m, &lo, &hi);
	count(sigma_rad, in->kd, n, in->n_pixels ? in->n_pixels : (size_t)w * (size_t)h, fin, m, &cnt);
	free(fin);   /* before the drawing, whose allocations may reuse it */
	return draw_all(path, sigma_rad, w, h, in, &cnt, lo, hi, err);
}

int facet_preview_write(const char *path, const float *sigma_rad, int w, int h, double lo_deg,
			double hi_deg, struct facet_err *err)
{
	struct facet_preview_info in = { .pixel_mm = NAN, .lo_deg = lo_deg, .hi_deg = hi_deg };

	return facet_preview_render(path, sigma_rad, w, h, &in, err);
}
