/* HDR merge of a frame set into one signal per light and pixel (io/merge.h).
 *
 * Peak memory: S (float) + used (1 byte) for every light, the dark means
 * (one float image per exposure), and per light in flight one frame plus
 * three accumulators; frames are decoded straight into float. */
#include "io/merge.h"

#include <errno.h>
#include <math.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>

#include "io/image.h"

struct merge_run {
	const struct facet_frameset *fs;
	const struct facet_config *cfg;
	struct facet_err *err;
	size_t npix;
	double maxdn, saturation;
	int fpe;                                /* frames_per_exposure */
	float *dark[FACET_MAX_EXPOSURES];       /* mean dark DN, NULL = black_level */
	size_t n_dark[FACET_MAX_EXPOSURES];
	float *frame;                           /* the frame being read */
	float *esum;                            /* sum over one exposure's frames of DN - dark */
	uint8_t *esat;                          /* any of them saturated */
	double *num;                            /* sum over the usable exposures */
	double T[256];                          /* sum of t over the frames of a used mask, s */
};

static int frame_path(const struct merge_run *m, size_t i, char *path, size_t size)
{
	if (facet_frameset_path(m->fs->dir, m->fs->frames[i].file, path, size) < 0)
		return facet_err_set(m->err, -ENAMETOOLONG, "%s: path too long", m->fs->dir);
	return 0;
}

/* Reads frame i into m->frame and checks every DN against the bit depth. */
static int load_frame(struct merge_run *m, size_t i)
{
	char path[FACET_PATH_MAX + 300];
	int r = frame_path(m, i, path, sizeof(path));

	if (r < 0)
		return r;
	r = facet_frameset_read_frame_f32(m->fs, i, m->frame, m->err);   /* openat, no symlinks */
	if (r < 0)
		return r;
	for (size_t p = 0; p < m->npix; p++) {
		float v = m->frame[p];
		if (v < 0 || v > m->maxdn)
			return facet_err_set(m->err, -ERANGE,
					     "%s: DN %g at (%zu, %zu) outside 0..%.0f (bit_depth %d)",
					     path, v, p % (size_t)m->fs->width, p / (size_t)m->fs->width,
					     m->maxdn, m->fs->bit_depth);
	}
	return 0;
}

static int load_darks(struct merge_run *m)
{
	const struct facet_camera_cfg *c = &m->cfg->camera;

	for (size_t i = 0; i < m->fs->n_frames; i++) {
		const struct facet_frame_info *f = &m->fs->frames[i];
		int e = facet_exposure_index(m->cfg, f->exposure_us), r;
		if (f->light[0] || e < 0)
			continue;
		if (!m->dark[e] && !(m->dark[e] = calloc(m->npix, sizeof(float))))
			return facet_err_set(m->err, -ENOMEM, "out of memory for dark frames");
		if ((r = load_frame(m, i)) < 0)
			return r;
		for (size_t p = 0; p < m->npix; p++)
			m->dark[e][p] += m->frame[p];
		m->n_dark[e]++;
	}
	for (int e = 0; e < c->n_exposures; e++)
		for (size_t p = 0; m->dark[e] && p < m->npix; p++)
			m->dark[e][p] /= (float)m->n_dark[e];
	return 0;
}

/* Adds frame k (0-based) of one exposure to the exposure accumulators. */
static void accumulate_frame(struct merge_run *m, int e, int k)
{
	const float *dark = m->dark[e];
	float black = (float)m->cfg->camera.black_level, sat = (float)m->saturation;

	for (size_t p = 0; p < m->npix; p++) {
		float v = m->frame[p];
		float d = v - (dark ? dark[p] : black);
		m->esum[p] = k ? m->esum[p] + d : d;
		m->esat[p] = (uint8_t)((k ? m->esat[p] : 0) | (v >= sat));
	}
}

/* The first frames_per_exposure frames of (light, exposure e), manifest order. */
static int merge_exposure(struct merge_run *m, const char *light, int e, uint8_t *used)
{
	double t_us = m->cfg->camera.exposures_us[e];
	int k = 0, r;

	for (size_t i = 0; i < m->fs->n_frames && k < m->fpe; i++) {
		const struct facet_frame_info *f = &m->fs->frames[i];
		if (strcmp(f->light, light) != 0 || !facet_exposure_equal(f->exposure_us, t_us))
			continue;
		if ((r = load_frame(m, i)) < 0)
			return r;
		accumulate_frame(m, e, k++);
	}
	if (k < m->fpe)
		return facet_err_set(m->err, -EINVAL, "%s: light %s: %d frame(s) at exposure %g us, "
				     "frames_per_exposure is %d", m->fs->dir, light, k, t_us, m->fpe);
	/* An exposure with any saturated frame at a pixel is dropped whole there. */
	for (size_t p = 0; p < m->npix; p++) {
		if (m->esat[p])
			continue;
		m->num[p] += m->esum[p];
		used[p] |= (uint8_t)(1u << e);
	}
	return 0;
}

static int merge_light(struct merge_run *m, int j, float *S, uint8_t *used)
{
	const char *id = m->cfg->lights[j].id;
	int r;

	memset(m->num, 0, m->npix * sizeof(*m->num));
	memset(used, 0, m->npix);
	for (int e = 0; e < m->cfg->camera.n_exposures; e++)
		if ((r = merge_exposure(m, id, e, used)) < 0)
			return r;
	for (size_t p = 0; p < m->npix; p++)
		S[p] = used[p] ? (float)(m->num[p] / m->T[used[p]]) : NAN;
	return 0;
}

static void run_free(struct merge_run *m)
{
	for (int e = 0; e < FACET_MAX_EXPOSURES; e++)
		free(m->dark[e]);
	free(m->frame);
	free(m->esum);
	free(m->esat);
	free(m->num);
}

static void signals_init(struct merge_run *m, struct facet_signals *s)
{
	const struct facet_camera_cfg *c = &m->cfg->camera;
	size_t min_dark = 0;

	s->width = m->fs->width;
	s->height = m->fs->height;
	s->n_lights = m->cfg->n_lights;
	s->npix = m->npix;
	s->n_exposures = c->n_exposures;
	s->frames_per_exposure = m->fpe;
	for (int e = 0; e < c->n_exposures; e++) {
		s->exposure_s[e] = c->exposures_us[e] * 1e-6;
		if (m->dark[e] && (min_dark == 0 || m->n_dark[e] < min_dark))
			min_dark = m->n_dark[e];
	}
	/* Subtracting a mean of n dark frames adds read^2/n; with black_level
	 * alone there is no estimate to add. Exposures without darks (only
	 * possible with dark_frames = false) are ignored here: the larger
	 * variance is the conservative choice. */
	s->read_var_dn2 = c->read_noise_dn * c->read_noise_dn *
			  (min_dark ? 1.0 + 1.0 / (double)min_dark : 1.0);
	s->electrons_per_dn = c->electrons_per_dn;
	for (unsigned mask = 0; mask < 256; mask++) {
		m->T[mask] = 0;
		for (int e = 0; e < c->n_exposures; e++)
			if (mask & (1u << e))
				m->T[mask] += m->fpe * s->exposure_s[e];
	}
}

static int run_alloc(struct merge_run *m, struct facet_signals *s)
{
	size_t total = (size_t)m->cfg->n_lights * m->npix;

	m->frame = malloc(m->npix * sizeof(float));
	m->esum = malloc(m->npix * sizeof(float));
	m->esat = malloc(m->npix);
	m->num = malloc(m->npix * sizeof(double));
	s->S = malloc(total * sizeof(float));
	s->used = malloc(total);
	if (!m->frame || !m->esum || !m->esat || !m->num || !s->S || !s->used)
		return facet_err_set(m->err, -ENOMEM, "out of memory merging %d lights of %zu pixels",
				     m->cfg->n_lights, m->npix);
	return 0;
}

static int merge_all(struct merge_run *m, struct facet_signals *s, facet_progress_fn progress,
		     void *user)
{
	int r;

	if ((r = run_alloc(m, s)) < 0 || (r = load_darks(m)) < 0)
		return r;
	signals_init(m, s);
	for (int j = 0; j < m->cfg->n_lights; j++) {
		r = merge_light(m, j, s->S + (size_t)j * m->npix, s->used + (size_t)j * m->npix);
		if (r < 0)
			return r;
		if (progress && progress((size_t)j + 1, (size_t)m->cfg->n_lights, user))
			return facet_err_set(m->err, -ECANCELED, "merge cancelled");
	}
	return 0;
}

int facet_merge_frameset(const struct facet_frameset *fs, const struct facet_config *cfg,
			 struct facet_signals **out, facet_progress_fn progress, void *user,
			 struct facet_err *err)
{
	struct merge_run m = { .fs = fs, .cfg = cfg, .err = err };
	struct facet_signals *s;
	int r;

	*out = NULL;
	if ((r = facet_frameset_check_config(fs, cfg, err)) < 0)
		return r;
	if (cfg->camera.n_exposures > FACET_MAX_EXPOSURES)
		return facet_err_set(err, -EINVAL, "[camera] exposures_us: more than %d values",
				     FACET_MAX_EXPOSURES);
	m.npix = (size_t)fs->width * (size_t)fs->height;
	m.maxdn = (double)((1u << fs->bit_depth) - 1);
	m.saturation = cfg->camera.saturation > 0 ? cfg->camera.saturation : m.maxdn;
	m.fpe = cfg->camera.frames_per_exposure > 0 ? cfg->camera.frames_per_exposure : 1;
	s = calloc(1, sizeof(*s));
	if (!s)
		return facet_err_set(err, -ENOMEM, "out of memory");
	r = merge_all(&m, s, progress, user);
	run_free(&m);
	if (r < 0) {
		facet_signals_free(s);
		return r;
	}
	*out = s;
	return 0;
}

void facet_signals_free(struct facet_signals *s)
{
	if (!s)
		return;
	free(s->S);
	free(s->used);
	free(s);
}

/* ---- pixels to fit ------------------------------------------------------- */

static int apply_roi(const struct facet_config *cfg, int w, int h, uint8_t *mask,
		     struct facet_err *err)
{
	const int *roi = cfg->sample.roi;
	const char *name = cfg->path[0] ? cfg->path : "configuration";

	if (!cfg->sample.has_roi) {
		memset(mask, 1, (size_t)w * (size_t)h);
		return 0;
	}
	if (roi[0] < 0 || roi[1] < 0 || roi[2] <= 0 || roi[3] <= 0 || roi[0] > w - roi[2] ||
	    roi[1] > h - roi[3])
		return facet_err_set(err, -EINVAL,
				     "%s: [sample] roi: %d, %d, %d, %d does not lie inside the %dx%d image",
				     name, roi[0], roi[1], roi[2], roi[3], w, h);
	memset(mask, 0, (size_t)w * (size_t)h);
	for (int y = roi[1]; y < roi[1] + roi[3]; y++)
		memset(mask + (size_t)y * (size_t)w + (size_t)roi[0], 1, (size_t)roi[2]);
	return 0;
}

static int apply_mask_image(const struct facet_config *cfg, int w, int h, uint8_t *mask,
			    struct facet_err *err)
{
	struct facet_image img;
	size_t n = (size_t)w * (size_t)h;
	int r;

	if (!cfg->sample.mask[0])
		return 0;
	if ((r = facet_image_read_expect(cfg->sample.mask, w, h, "frames are", &img, err)) < 0) {
		facet_err_prefix(err, "[sample] mask");
		return r;
	}
	if (img.width != w || img.height != h) {
		r = facet_err_set(err, -EINVAL, "[sample] mask: %s: %dx%d, frames are %dx%d",
				  cfg->sample.mask, img.width, img.height, w, h);
	} else {
		for (size_t p = 0; p < n; p++) {
			bool on = img.type == FACET_SAMPLE_U8 ? ((uint8_t *)img.data)[p] != 0 :
				  img.type == FACET_SAMPLE_U16 ? ((uint16_t *)img.data)[p] != 0 :
				  ((float *)img.data)[p] != 0;
			mask[p] = (uint8_t)(mask[p] && on);
		}
	}
	facet_image_free(&img);
	return r;
}

int facet_pixel_mask_load(const struct facet_config *cfg, int width, int height,
			  uint8_t **out, struct facet_err *err)
{
	size_t n = (size_t)width * (size_t)height, on = 0;
	uint8_t *mask;
	int r;

	*out = NULL;
	if (width <= 0 || height <= 0)
		return facet_err_set(err, -EINVAL, "bad image size %dx%d", width, height);
	mask = malloc(n);
	if (!mask)
		return facet_err_set(err, -ENOMEM, "out of memory");
	r = apply_roi(cfg, width, height, mask, err);
	if (r == 0)
		r = apply_mask_image(cfg, width, height, mask, err);
	for (size_t p = 0; r == 0 && p < n; p++)
		on += mask[p];
	if (r == 0 && on == 0)
		r = facet_err_set(err, -EINVAL, "[sample] roi and mask leave no pixel to fit");
	if (r < 0) {
		free(mask);
		return r;
	}
	*out = mask;
	return 0;
}
