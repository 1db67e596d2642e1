/* HDR merge of a frame set into one signal per light and pixel (io/merge.h).
 *
 * Peak memory: S (float) + used (1 byte) per light for the stored (masked)
 * pixels, the dark means and, for the light in progress, one sum and one
 * saturation flag per exposure per stored pixel (one light per decoding
 * thread while a frame set is decoded in parallel: each thread merges
 * whole lights); plus the list of stored pixels (4 bytes each) and one decoded
 * frame per decoding thread, in the frame's own sample type (16-bit
 * frames: 2 bytes a pixel, plus a byte a row), reused for every frame that
 * thread decodes, and for PNG files of at most FACET_PNG_FAST_REUSE_MAX
 * bytes the file while it is decoded (io/image.h).
 * Arithmetic is the full-frame merge's, pixel by pixel in the same order,
 * so storing fewer pixels changes no stored bit. */
#include "io/merge.h"

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "common/hugemem.h"
#include "io/image.h"

/* The per-pixel kernels are built three times on x86-64, picked at load
 * time (AVX-512, AVX2, baseline), as the fit's are (model/fit_internal.h:
 * not with clang, not under ThreadSanitizer). merge.o is built with
 * -ffp-contract=off: every clone performs the same IEEE operations. */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && !defined(__SANITIZE_THREAD__)
#define MERGE_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define MERGE_CLONES
#endif

/* One light's sums over each exposure's frames of DN - dark, and whether
 * any of them saturated. */
struct light_acc {
	float *esum[FACET_MAX_EXPOSURES];
	uint8_t *esat[FACET_MAX_EXPOSURES];
};

/* Sets of accumulators in the merger's block: the sequential adds use the
 * first; a frame set decoded in parallel gives one to each thread, these
 * to the first two (more are allocated for more threads). */
#define MERGER_SLOTS 2

struct facet_merger {
	const struct facet_config *cfg;
	char name[FACET_PATH_MAX];
	int width;
	size_t npix, n;                         /* pixels, stored pixels */
	uint32_t *pix;                          /* [n] stored -> frame pixel; NULL = identity
						 * (the signals' pix: freed with them) */
	double maxdn, saturation;
	int fpe, n_exp, bit_depth;
	float *dark[FACET_MAX_EXPOSURES];       /* mean dark DN, NULL = black_level */
	float *acc_block;                       /* the darks (plane e for exposure e), esum, esat */
	size_t n_dark[FACET_MAX_EXPOSURES];
	bool lit;                               /* a lit frame came: darks are closed */
	int cur;                                /* light in progress, -1 none */
	int k[FACET_MAX_EXPOSURES];             /* its frames so far per exposure */
	struct light_acc acc[MERGER_SLOTS];
	uint8_t *done;                          /* [n_lights] */
	int n_done;
	struct facet_signals *s;
	double te[FACET_MAX_EXPOSURES];         /* F t_e: exposure time of a light's frames, s */
};

static void signals_init(struct facet_merger *m, struct facet_signals *s)
{
	const struct facet_camera_cfg *c = &m->cfg->camera;
	size_t min_dark = 0;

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
}

static void exposure_table(struct facet_merger *m)
{
	const struct facet_camera_cfg *c = &m->cfg->camera;

	for (int e = 0; e < c->n_exposures; e++)
		m->te[e] = m->fpe * (c->exposures_us[e] * 1e-6);
}

static int build_index(struct facet_merger *m, const uint8_t *mask)
{
	size_t n = 0;

	for (size_t p = 0; mask && p < m->npix; p++)
		n += mask[p] != 0;
	if (!mask || n == m->npix) {
		m->n = m->npix;
		return 0;
	}
	m->pix = malloc((n ? n : 1) * sizeof(*m->pix));
	m->s->pix = m->pix;
	if (!m->pix)
		return -ENOMEM;
	m->n = 0;
	for (size_t p = 0; p < m->npix; p++)
		if (mask[p])
			m->pix[m->n++] = (uint32_t)p;
	return 0;
}

/* Floats of one per-pixel plane inside a block: n rounded up to a cache
 * line, so that every plane starts on one. */
static size_t plane_floats(size_t n)
{
	return (n + 15) / 16 * 16;
}

/* Sets of accumulators at f (their sums) and b (their flags). */
static void accs_place(const struct facet_merger *m, struct light_acc *a, int count, float *f,
		       uint8_t *b)
{
	const size_t pf = plane_floats(m->n ? m->n : 1), ne = (size_t)m->n_exp;

	for (int k = 0; k < count; k++) {
		for (size_t e = 0; e < ne; e++) {
			a[k].esum[e] = f + ((size_t)k * ne + e) * pf;
			a[k].esat[e] = b + ((size_t)k * ne + e) * pf;
		}
	}
}

/* The per-pixel accumulators in one block (common/hugemem.h): the dark
 * means of every exposure, then both slots' sums and saturation flags;
 * 2.1 MB at 320x240 with two exposures, a huge page instead of 530 page
 * faults. The second slot, used only by the second thread of a frame set
 * decoded in parallel, is never touched otherwise (and then costs no
 * memory unless it shares a huge page). */
static int accumulators_alloc(struct facet_merger *m)
{
	const size_t pf = plane_floats(m->n ? m->n : 1), ne = (size_t)m->n_exp;
	float *f = facet_alloc_huge(ne * pf * ((1 + MERGER_SLOTS) * sizeof(float) + MERGER_SLOTS));

	if (!f)
		return -ENOMEM;
	m->acc_block = f;
	accs_place(m, m->acc, MERGER_SLOTS, f + ne * pf, (uint8_t *)(f + (1 + MERGER_SLOTS) * ne * pf));
	return 0;
}

/* The mean dark of exposure e (plane e of the block), zeroed, when its
 * first dark frame comes. */
static void open_dark(struct facet_merger *m, int e)
{
	size_t pf = plane_floats(m->n ? m->n : 1);

	m->dark[e] = m->acc_block + (size_t)e * pf;
	memset(m->dark[e], 0, pf * sizeof(float));
}

/* Samples from one light's plane of the signals to the next: n rounded up
 * to an odd number of 64-byte lines of floats (at most 31 more), so that
 * the planes' same pixel lands in a different cache set for each of 64
 * lights (facet_signals.plane). */
static size_t signal_plane(size_t n)
{
	return ((n + 15) / 16 | 1) * 16;
}

static int merger_alloc(struct facet_merger *m)
{
	size_t n = m->n ? m->n : 1, plane = signal_plane(n);
	size_t total = (size_t)m->cfg->n_lights * plane;
	struct facet_signals *s = m->s;

	if (accumulators_alloc(m) < 0)
		return -ENOMEM;
	m->done = calloc((size_t)m->cfg->n_lights, 1);
	/* The signals, written once, front to back, a light at a time, on huge
	 * pages (common/hugemem.h), S and used in one block: the 15 MB of a
	 * 320x240 frame's 40 lights in 7 huge pages and 92 small ones, where
	 * used[] alone (3 MB: one huge page and a last one half full) took
	 * 262 small ones. */
	s->S = facet_alloc_huge(total * (sizeof(float) + 1));
	s->used = s->S ? (uint8_t *)(s->S + total) : NULL;
	s->plane = plane;
	return m->done && s->S ? 0 : -ENOMEM;
}

int facet_merger_new(const struct facet_config *cfg, const char *name, int width, int height,
		     int bit_depth, const uint8_t *mask, struct facet_merger **out,
		     struct facet_err *err)
{
	const struct facet_camera_cfg *c = &cfg->camera;
	struct facet_merger *m;
	int r;

	*out = NULL;
	if (c->n_exposures > FACET_MAX_EXPOSURES)
		return facet_err_set(err, -EINVAL, "[camera] exposures_us: more than %d values",
				     FACET_MAX_EXPOSURES);
	if (width <= 0 || height <= 0 || bit_depth < 1 || bit_depth > 16 || cfg->n_lights < 1 ||
	    (size_t)width * (size_t)height >= UINT32_MAX)
		return facet_err_set(err, -EINVAL, "%s: bad frame geometry %dx%d, %d bits, %d lights",
				     name, width, height, bit_depth, cfg->n_lights);
	m = calloc(1, sizeof(*m));
	if (!m || !(m->s = calloc(1, sizeof(*m->s)))) {
		free(m);
		return facet_err_set(err, -ENOMEM, "out of memory");
	}
	m->cfg = cfg;
	snprintf(m->name, sizeof(m->name), "%s", name);
	m->width = width;
	m->npix = (size_t)width * (size_t)height;
	m->bit_depth = bit_depth;
	m->maxdn = (double)((1u << bit_depth) - 1);
	m->saturation = c->saturation > 0 ? c->saturation : m->maxdn;
	m->fpe = c->frames_per_exposure > 0 ? c->frames_per_exposure : 1;
	m->n_exp = c->n_exposures;
	m->cur = -1;
	exposure_table(m);
	r = build_index(m, mask);
	if (r == 0)
		r = merger_alloc(m);
	if (r < 0) {
		r = facet_err_set(err, r, "out of memory merging %d lights of %zu pixels",
				  cfg->n_lights, m->n);
		facet_merger_free(m);
		return r;
	}
	m->s->width = width;
	m->s->height = height;
	m->s->n_lights = cfg->n_lights;
	m->s->npix = m->npix;
	m->s->stride = m->n;
	*out = m;
	return 0;
}

void facet_merger_free(struct facet_merger *m)
{
	if (!m)
		return;
	free(m->acc_block);
	free(m->done);
	facet_signals_free(m->s);     /* with pix, unless finish handed them over */
	free(m);
}

int facet_merger_lights_done(const struct facet_merger *m)
{
	return m->n_done;
}

/* Every DN of the frame (stored or not) within the bit depth. */
static int range_error(const struct facet_merger *m, double v, size_t p, const char *what,
		       struct facet_err *err)
{
	return facet_err_set(err, -ERANGE, "%s: DN %g at (%zu, %zu) outside 0..%.0f (bit_depth %d)",
			     what, v, p % (size_t)m->width, p / (size_t)m->width, m->maxdn, m->bit_depth);
}

static int check_f32(const struct facet_merger *m, const float *restrict px, const char *what,
		     struct facet_err *err)
{
	const size_t n = m->npix;
	const float max = (float)m->maxdn;    /* an integer below 2^16: exact */
	size_t bad = 0;

	for (size_t p = 0; p < n; p++)
		bad += px[p] < 0 || px[p] > max;
	for (size_t p = 0; bad && p < n; p++)
		if (px[p] < 0 || px[p] > max)
			return range_error(m, px[p], p, what, err);
	return 0;
}

/* Integer frames: a sample above the bit depth's maximum is an error (an
 * 8-bit sample never is at 8 bits or more). */
#define DEFINE_CHECK(T, SUFFIX)                                                                   \
	static int check_##SUFFIX(const struct facet_merger *m, const T *restrict px,             \
				  const char *what, struct facet_err *err)                       \
	{                                                                                         \
		const size_t n = m->npix;                                                         \
		const double top = (double)(T)~(T)0;                                              \
		const T max = (T)(m->maxdn < top ? m->maxdn : top);                               \
		size_t bad = 0;                                                                   \
		if (m->maxdn >= top)                                                              \
			return 0;                                                                 \
		for (size_t p = 0; p < n; p++)                                                    \
			bad += px[p] > max;                                                       \
		for (size_t p = 0; bad && p < n; p++)                                             \
			if (px[p] > max)                                                          \
				return range_error(m, px[p], p, what, err);                       \
		return 0;                                                                         \
	}

DEFINE_CHECK(uint16_t, u16)
DEFINE_CHECK(uint8_t, u8)

static int check_image(const struct facet_merger *m, const struct facet_image *img,
		       const char *what, struct facet_err *err)
{
	if (img->type == FACET_SAMPLE_F32)
		return check_f32(m, img->data, what, err);
	if (img->type == FACET_SAMPLE_U16)
		return check_u16(m, img->data, what, err);
	return check_u8(m, img->data, what, err);
}

/* The per-frame kernels, for float, 16-bit and 8-bit frames: stored pixel
 * q of a frame is px[pix[q]] (px[q] without a pixel list), as the float
 * the full-frame merge uses. Everything is read into locals first (the
 * build has -fno-strict-aliasing: a byte store would otherwise reload
 * them). The loop body is instantiated for each combination of pixel list
 * or not, dark means or black level, first frame or not (constants the
 * compiler folds), so the full-frame loops vectorise. */
#define DEFINE_KERNELS(T, SUFFIX)                                                                 \
	static inline __attribute__((always_inline)) void dark_body_##SUFFIX(                     \
		size_t n, const uint32_t *restrict pix, float *restrict d, const T *restrict px,  \
		bool has_pix)                                                                     \
	{                                                                                         \
		for (size_t q = 0; q < n; q++)                                                    \
			d[q] += (float)px[has_pix ? pix[q] : q];                                  \
	}                                                                                         \
	static void dark_##SUFFIX(const struct facet_merger *m, int e, const T *restrict px)   \
	{                                                                                         \
		if (m->pix)                                                                       \
			dark_body_##SUFFIX(m->n, m->pix, m->dark[e], px, true);                   \
		else                                                                              \
			dark_body_##SUFFIX(m->n, NULL, m->dark[e], px, false);                    \
	}                                                                                         \
	static inline __attribute__((always_inline)) void lit_body_##SUFFIX(                      \
		size_t n, const uint32_t *restrict pix, const float *restrict dk, float black,    \
		float sat, float *restrict es, uint8_t *restrict et, const T *restrict px,        \
		bool has_pix, bool has_dark, bool first)                                          \
	{                                                                                         \
		for (size_t q = 0; q < n; q++) {                                                  \
			float v = (float)px[has_pix ? pix[q] : q];                                \
			float d = v - (has_dark ? dk[q] : black);                                 \
			es[q] = first ? d : es[q] + d;                                            \
			et[q] = (uint8_t)((first ? 0 : et[q]) | (v >= sat));                      \
		}                                                                                 \
	}                                                                                         \
	MERGE_CLONES static void lit_##SUFFIX(const struct facet_merger *m,                      \
					      const struct light_acc *a, int e, int k,           \
					      const T *restrict px)                              \
	{                                                                                         \
		const size_t n = m->n;                                                            \
		const uint32_t *pix = m->pix;                                                     \
		const float *dk = m->dark[e];                                                     \
		const float black = (float)m->cfg->camera.black_level, sat = (float)m->saturation; \
		float *es = a->esum[e];                                                           \
		uint8_t *et = a->esat[e];                                                         \
		const int variant = (pix ? 4 : 0) | (dk ? 2 : 0) | (k == 0);                     \
		switch (variant) {                                                                \
		case 0: lit_body_##SUFFIX(n, pix, dk, black, sat, es, et, px, false, false, false); break; \
		case 1: lit_body_##SUFFIX(n, pix, dk, black, sat, es, et, px, false, false, true); break; \
		case 2: lit_body_##SUFFIX(n, pix, dk, black, sat, es, et, px, false, true, false); break; \
		case 3: lit_body_##SUFFIX(n, pix, dk, black, sat, es, et, px, false, true, true); break; \
		case 4: lit_body_##SUFFIX(n, pix, dk, black, sat, es, et, px, true, false, false); break; \
		case 5: lit_body_##SUFFIX(n, pix, dk, black, sat, es, et, px, true, false, true); break; \
		case 6: lit_body_##SUFFIX(n, pix, dk, black, sat, es, et, px, true, true, false); break; \
		default: lit_body_##SUFFIX(n, pix, dk, black, sat, es, et, px, true, true, true); break; \
		}                                                                                 \
	}

DEFINE_KERNELS(float, f32)
DEFINE_KERNELS(uint16_t, u16)
DEFINE_KERNELS(uint8_t, u8)

static void close_darks(struct facet_merger *m)
{
	for (int e = 0; e < m->n_exp; e++)
		for (size_t q = 0; m->dark[e] && q < m->n; q++)
			m->dark[e][q] /= (float)m->n_dark[e];
	m->lit = true;
}

static int short_error(const struct facet_merger *m, int j, struct facet_err *err)
{
	for (int e = 0; e < m->n_exp; e++)
		if ((m->cur == j ? m->k[e] : 0) < m->fpe)
			return facet_err_set(err, -EINVAL, "%s: light %s: %d frame(s) at exposure %g us, "
					     "frames_per_exposure is %d", m->name, m->cfg->lights[j].id,
					     m->cur == j ? m->k[e] : 0, m->cfg->camera.exposures_us[e],
					     m->fpe);
	return -EINVAL;
}

/* All frames of the current light are in: S and used of that light. An
 * exposure with any saturated frame at a pixel is dropped whole there.
 * Per pixel, over the exposures in order, as doubles: num, the full-frame
 * merge's sum of (DN - dark), and T, the sum of F t_e over the exposures
 * used. Branch-free, so that it vectorises: a dropped exposure adds +0.0
 * to both, which changes no bit (both start at +0.0, and a sum that
 * starts at +0.0 is never -0.0). One pass over the pixels, called with a
 * constant E for the common brackets (1 to 4 exposures): the loop over
 * them unrolled and the pixel loop vectorised; with E = n_exp otherwise. */
static inline __attribute__((always_inline)) void
finish_pass(const struct facet_merger *m, const struct light_acc *a, size_t n, float *restrict S,
	    uint8_t *restrict used, const int E)
{
	const float *es[FACET_MAX_EXPOSURES];
	const uint8_t *et[FACET_MAX_EXPOSURES];
	double te[FACET_MAX_EXPOSURES];

	for (int e = 0; e < E; e++) {
		es[e] = a->esum[e];
		et[e] = a->esat[e];
		te[e] = m->te[e];
	}
	for (size_t q = 0; q < n; q++) {
		double num = 0, T = 0;
		unsigned u = 0;
		for (int e = 0; e < E; e++) {
			const bool ok = !et[e][q];
			const double v = es[e][q];
			num += ok ? v : 0.0;
			T += ok ? te[e] : 0.0;
			u |= ok ? 1u << e : 0;
		}
		const double r = num / T;
		used[q] = (uint8_t)u;
		S[q] = u ? (float)r : NAN;
	}
}

/* S and used of light j from its sums a: reads nothing else that changes,
 * writes only light j's signals (no lock needed). */
MERGE_CLONES static void finish_compute(const struct facet_merger *m, int j,
					const struct light_acc *a)
{
	const size_t n = m->n, off = (size_t)j * m->s->plane;
	float *S = m->s->S + off;
	uint8_t *used = m->s->used + off;

	switch (m->n_exp) {
	case 1: finish_pass(m, a, n, S, used, 1); return;
	case 2: finish_pass(m, a, n, S, used, 2); return;
	case 3: finish_pass(m, a, n, S, used, 3); return;
	case 4: finish_pass(m, a, n, S, used, 4); return;
	default: finish_pass(m, a, n, S, used, m->n_exp); return;
	}
}

/* The light in progress has all its frames. */
static void finish_light(struct facet_merger *m)
{
	finish_compute(m, m->cur, &m->acc[0]);
	m->done[m->cur] = 1;
	m->n_done++;
	m->cur = -1;
}

static bool light_complete(const struct facet_merger *m)
{
	for (int e = 0; e < m->n_exp; e++)
		if (m->k[e] < m->fpe)
			return false;
	return true;
}

/* Where a frame goes: 1 = accumulate, 0 = ignore (beyond the first
 * frames_per_exposure), < 0 = error. */
static int route(struct facet_merger *m, int light, int e, struct facet_err *err)
{
	if (e < 0 || e >= m->n_exp || light < -1 || light >= m->cfg->n_lights)
		return facet_err_set(err, -EINVAL, "%s: frame of light %d at exposure %d: not configured",
				     m->name, light, e);
	if (light < 0) {
		if (m->lit)
			return facet_err_set(err, -EINVAL, "%s: dark frame at %g us after the lit frames",
					     m->name, m->cfg->camera.exposures_us[e]);
		if (!m->dark[e])
			open_dark(m, e);
		return 1;
	}
	if (!m->lit)
		close_darks(m);
	if (m->done[light])
		return 0;
	if (m->cur >= 0 && m->cur != light)
		return short_error(m, m->cur, err);
	if (m->cur < 0) {
		m->cur = light;
		memset(m->k, 0, sizeof(m->k));
	}
	return m->k[e] < m->fpe;
}

static void after_lit(struct facet_merger *m, int e)
{
	m->k[e]++;
	if (light_complete(m))
		finish_light(m);
}

/* Frame k of exposure e of a light, of the given sample type, into the
 * accumulators a (the sequential adds' or a decoding thread's). */
static void add_lit(const struct facet_merger *m, const struct light_acc *a, int e, int k,
		    enum facet_sample_type type, const void *px)
{
	if (type == FACET_SAMPLE_F32)
		lit_f32(m, a, e, k, px);
	else if (type == FACET_SAMPLE_U16)
		lit_u16(m, a, e, k, px);
	else
		lit_u8(m, a, e, k, px);
}

/* A checked frame of samples of the given type. */
static int add_frame(struct facet_merger *m, int light, int e, enum facet_sample_type type,
		     const void *px, struct facet_err *err)
{
	int r = route(m, light, e, err);

	if (r <= 0)
		return r;
	if (light < 0) {
		if (type == FACET_SAMPLE_F32)
			dark_f32(m, e, px);
		else if (type == FACET_SAMPLE_U16)
			dark_u16(m, e, px);
		else
			dark_u8(m, e, px);
		m->n_dark[e]++;
		return 0;
	}
	add_lit(m, &m->acc[0], e, m->k[e], type, px);
	after_lit(m, e);
	return 0;
}

int facet_merger_add_f32(struct facet_merger *m, int light, int exposure, const float *px,
			 const char *what, struct facet_err *err)
{
	int r = check_f32(m, px, what, err);

	return r < 0 ? r : add_frame(m, light, exposure, FACET_SAMPLE_F32, px, err);
}

int facet_merger_add_u16(struct facet_merger *m, int light, int exposure, const uint16_t *px,
			 const char *what, struct facet_err *err)
{
	int r = check_u16(m, px, what, err);

	return r < 0 ? r : add_frame(m, light, exposure, FACET_SAMPLE_U16, px, err);
}

int facet_merger_finish(struct facet_merger *m, struct facet_signals **out, struct facet_err *err)
{
	*out = NULL;
	if (!m->lit)
		close_darks(m);
	for (int j = 0; j < m->cfg->n_lights; j++)
		if (!m->done[j])
			return short_error(m, j, err);
	signals_init(m, m->s);
	*out = m->s;
	m->s = NULL;            /* with pix */
	return 0;
}

/* ---- a frame set, decoded in parallel ------------------------------- */

/* One frame to add: manifest index, light (-1 dark), exposure index. */
struct plan_item {
	size_t frame;
	int light, exp;
};

/* The work, as tasks claimed in order: first each dark frame (added one
 * after another, in plan order: the mean's float sums do not depend on
 * which thread decoded what), then each light whole: its frames decoded,
 * summed into the thread's own accumulators and merged into the light's
 * signals by one thread, while the other threads do other lights. No
 * light waits for another, and every thread merges short and long
 * exposures alike (frames handed out one by one, in plan order, would
 * give one thread every long exposure, the slower ones to decode, and the
 * other would wait for it at every frame). */
struct pool {
	const struct facet_frameset *fs;
	struct facet_merger *m;
	const struct plan_item *items;
	size_t n_darks;               /* items [0, n_darks) are the dark frames */
	const size_t *light_first;    /* light j's items: [light_first[j], light_first[j + 1]) */
	size_t n_tasks;               /* n_darks + n_lights */
	atomic_size_t next;           /* the next task to claim */
	atomic_size_t failed;         /* the first task that failed, SIZE_MAX none */
	pthread_mutex_t lock;
	pthread_cond_t cv;
	size_t dark_turn;             /* darks added so far (all: the means are final) */
	int r;                        /* the error of task failed */
	struct facet_err *err;
	facet_progress_fn progress;
	void *user;
};

struct pool_thread {
	struct pool *p;
	struct facet_image img;       /* this thread's frame buffer */
	const struct light_acc *acc;  /* this thread's accumulators */
	char path[FACET_PATH_MAX + 300];
};

/* Darks (all, manifest order), then for each light and exposure the first
 * frames_per_exposure frames in manifest order: the full-frame merge's.
 * first[j] is light j's first item, first[n_lights] the end. */
static int make_plan(const struct facet_frameset *fs, const struct facet_config *cfg, int fpe,
		     struct plan_item **out, size_t *n_darks, size_t **first_out,
		     struct facet_err *err)
{
	struct plan_item *it = malloc((fs->n_frames ? fs->n_frames : 1) * sizeof(*it));
	size_t n = 0, *first = malloc(((size_t)cfg->n_lights + 1) * sizeof(*first));

	if (!it || !first) {
		free(it);
		free(first);
		return facet_err_set(err, -ENOMEM, "out of memory");
	}
	for (size_t i = 0; i < fs->n_frames; i++) {
		int e = facet_exposure_index(cfg, fs->frames[i].exposure_us);
		if (!fs->frames[i].light[0] && e >= 0)
			it[n++] = (struct plan_item){ i, -1, e };
	}
	*n_darks = n;
	for (int j = 0; j < cfg->n_lights; j++) {
		first[j] = n;
		for (int e = 0; e < cfg->camera.n_exposures; e++) {
			double t_us = cfg->camera.exposures_us[e];
			int k = 0;
			for (size_t i = 0; i < fs->n_frames && k < fpe; i++) {
				const struct facet_frame_info *f = &fs->frames[i];
				if (strcmp(f->light, cfg->lights[j].id) != 0 ||
				    !facet_exposure_equal(f->exposure_us, t_us))
					continue;
				it[n++] = (struct plan_item){ i, j, e };
				k++;
			}
			if (k < fpe) {
				free(it);
				free(first);
				return facet_err_set(err, -EINVAL, "%s: light %s: %d frame(s) at exposure %g us, "
						     "frames_per_exposure is %d", fs->dir, cfg->lights[j].id,
						     k, t_us, fpe);
			}
		}
	}
	first[cfg->n_lights] = n;
	*out = it;
	*first_out = first;
	return 0;
}

/* Decodes item i into the thread's buffer (reused when the frame has its
 * size and type) and checks it; returns the result. */
static int decode_item(struct pool_thread *t, size_t i, struct facet_err *err)
{
	struct pool *p = t->p;
	const struct plan_item *it = &p->items[i];
	int r, fd;

	/* openat on the set's directory, no symlinks */
	fd = facet_frameset_open_file(p->fs, p->fs->frames[it->frame].file, t->path, sizeof(t->path),
				      err);
	if (fd < 0)
		return fd;
	r = facet_image_read_reuse_fd(fd, t->path, p->fs->width, p->fs->height, "manifest says",
				      &t->img, err);
	close(fd);
	return r < 0 ? r : check_image(p->m, &t->img, t->path, err);
}

/* Task failed with r: kept when it is the first in plan order (under the
 * lock). Tasks after it are not started. */
static void fail_locked(struct pool *p, size_t task, int r, const struct facet_err *e)
{
	if (task >= atomic_load(&p->failed))
		return;
	atomic_store(&p->failed, task);
	p->r = r;
	if (e != p->err)
		*p->err = *e;
}

static void fail(struct pool *p, size_t task, int r, const struct facet_err *e)
{
	pthread_mutex_lock(&p->lock);
	fail_locked(p, task, r, e);
	pthread_mutex_unlock(&p->lock);
}

/* Dark frame i, decoded in parallel, added in its turn; the last one
 * closes the means. The turn passes on whatever happened. */
static void dark_task(struct pool_thread *t, size_t i)
{
	struct pool *p = t->p;
	const struct plan_item *it = &p->items[i];
	struct facet_err e = { "" };
	int r = decode_item(t, i, &e);

	pthread_mutex_lock(&p->lock);
	while (p->dark_turn != i)
		pthread_cond_wait(&p->cv, &p->lock);
	if (r == 0)
		r = add_frame(p->m, -1, it->exp, t->img.type, t->img.data, &e);
	if (r < 0)
		fail_locked(p, i, r, &e);
	if (++p->dark_turn == p->n_darks)
		close_darks(p->m);
	pthread_cond_broadcast(&p->cv);
	pthread_mutex_unlock(&p->lock);
}

static void wait_darks(struct pool *p)
{
	pthread_mutex_lock(&p->lock);
	while (p->dark_turn < p->n_darks)
		pthread_cond_wait(&p->cv, &p->lock);
	pthread_mutex_unlock(&p->lock);
}

/* Light j, whole, into its signals; progress counts the lights done. */
static void light_task(struct pool_thread *t, size_t task, int j)
{
	struct pool *p = t->p;
	struct facet_merger *m = p->m;
	int k[FACET_MAX_EXPOSURES] = { 0 };
	struct facet_err e = { "" };

	for (size_t i = p->light_first[j]; i < p->light_first[j + 1]; i++) {
		const struct plan_item *it = &p->items[i];
		int r;

		if (atomic_load(&p->failed) < task)
			return;
		if ((r = decode_item(t, i, &e)) < 0) {
			fail(p, task, r, &e);
			return;
		}
		if (i == p->light_first[j])
			wait_darks(p);     /* decoded beside the last darks; summed after */
		add_lit(m, t->acc, it->exp, k[it->exp]++, t->img.type, t->img.data);
	}
	finish_compute(m, j, t->acc);
	pthread_mutex_lock(&p->lock);
	m->done[j] = 1;
	m->n_done++;             /* from 0: the merger held no frame before */
	if (p->progress && p->progress((size_t)m->n_done, (size_t)m->cfg->n_lights, p->user))
		fail_locked(p, task, facet_err_set(&e, -ECANCELED, "merge cancelled"), &e);
	pthread_mutex_unlock(&p->lock);
}

static void *pool_worker(void *arg)
{
	struct pool_thread *t = arg;
	struct pool *p = t->p;

	for (;;) {
		size_t task = atomic_fetch_add(&p->next, 1);

		if (task >= p->n_tasks)
			return NULL;
		if (task < p->n_darks)
			dark_task(t, task);    /* even after a failure: the turn must pass */
		else if (task < atomic_load(&p->failed))
			light_task(t, task, (int)(task - p->n_darks));
	}
}

static int pool_threads(size_t n_tasks)
{
	long ncpu = sysconf(_SC_NPROCESSORS_ONLN);
	int n = ncpu > 0 ? (int)ncpu : 1;

	if (n > FACET_MERGE_MAX_THREADS)
		n = FACET_MERGE_MAX_THREADS;
	return (size_t)n > n_tasks ? (int)(n_tasks ? n_tasks : 1) : n;
}

/* Threads beyond the merger's slots get theirs from one more block. */
static int run_pool(struct pool *p)
{
	struct facet_merger *m = p->m;
	struct pool_thread t[FACET_MERGE_MAX_THREADS];
	pthread_t tid[FACET_MERGE_MAX_THREADS];
	struct light_acc more[FACET_MERGE_MAX_THREADS];
	int n = pool_threads(p->n_tasks), started = 0;
	float *block = NULL;

	if (n > MERGER_SLOTS) {
		const size_t pf = plane_floats(m->n ? m->n : 1), ne = (size_t)m->n_exp;
		const size_t extra = (size_t)(n - MERGER_SLOTS);
		block = facet_alloc_huge(extra * ne * pf * (sizeof(float) + 1));
		if (block)
			accs_place(m, more, (int)extra, block, (uint8_t *)(block + extra * ne * pf));
		else
			n = MERGER_SLOTS;      /* fewer threads rather than no merge */
	}
	/* Buffers are allocated by the first decode of each thread. */
	for (int i = 0; i < n; i++)
		t[i] = (struct pool_thread){ .p = p,
					     .acc = i < MERGER_SLOTS ? &m->acc[i] : &more[i - MERGER_SLOTS] };
	for (int i = 1; i < n && pthread_create(&tid[i], NULL, pool_worker, &t[i]) == 0; i++)
		started++;
	pool_worker(&t[0]);
	for (int i = 1; i <= started; i++)
		pthread_join(tid[i], NULL);
	for (int i = 0; i < n; i++)
		facet_image_free(&t[i].img);
	free(block);
	return p->r;
}

int facet_merger_add_frameset(struct facet_merger *m, const struct facet_frameset *fs,
			      facet_progress_fn progress, void *user, struct facet_err *err)
{
	struct pool p = { .fs = fs, .m = m, .err = err, .progress = progress, .user = user };
	struct plan_item *items = NULL;
	size_t *first = NULL;
	int r;

	if (fs->width != m->width || (size_t)fs->height * (size_t)fs->width != m->npix)
		return facet_err_set(err, -EINVAL, "%s: %dx%d frames, the merge is of %dx%d", fs->dir,
				     fs->width, fs->height, m->width, (int)(m->npix / (size_t)m->width));
	bool added = m->lit || m->cur >= 0;
	for (int e = 0; e < m->n_exp; e++)
		added |= m->dark[e] != NULL;
	if (added)
		return facet_err_set(err, -EINVAL, "%s: frames were added to the merge before the frame set",
				     fs->dir);
	if ((r = make_plan(fs, m->cfg, m->fpe, &items, &p.n_darks, &first, err)) < 0)
		return r;
	p.items = items;
	p.light_first = first;
	p.n_tasks = p.n_darks + (size_t)m->cfg->n_lights;
	atomic_init(&p.next, 0);
	atomic_init(&p.failed, SIZE_MAX);
	if (p.n_darks == 0)
		close_darks(m);
	pthread_mutex_init(&p.lock, NULL);
	pthread_cond_init(&p.cv, NULL);
	r = run_pool(&p);
	pthread_cond_destroy(&p.cv);
	pthread_mutex_destroy(&p.lock);
	free(items);
	free(first);
	return r;
}

int facet_merge_frameset_masked(const struct facet_frameset *fs, const struct facet_config *cfg,
				const uint8_t *mask, struct facet_signals **out,
				facet_progress_fn progress, void *user, struct facet_err *err)
{
	struct facet_merger *m;
	int r;

	*out = NULL;
	if ((r = facet_frameset_check_config(fs, cfg, err)) < 0)
		return r;
	if ((r = facet_merger_new(cfg, fs->dir, fs->width, fs->height, fs->bit_depth, mask, &m,
				  err)) < 0)
		return r;
	r = facet_merger_add_frameset(m, fs, progress, user, err);
	if (r == 0)
		r = facet_merger_finish(m, out, err);
	facet_merger_free(m);
	return r;
}

int facet_merge_frameset(const struct facet_frameset *fs, const struct facet_config *cfg,
			 struct facet_signals **out, facet_progress_fn progress, void *user,
			 struct facet_err *err)
{
	return facet_merge_frameset_masked(fs, cfg, NULL, out, progress, user, err);
}

void facet_signals_free(struct facet_signals *s)
{
	if (!s)
		return;
	free(s->S);        /* used[] is in the same block */
	free((void *)s->pix);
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
