/* Per-pixel Torrance–Sparrow fit (docs/fit.md).
 *
 * Planar pixels: variable projection. With t = 1/sigma^2 and, per sample j,
 *   A_j = cam E_j cos(theta_i),  B_j = cam E_j F'_j G_j / (4 cos(theta_r)),
 *   a_j = alpha_j^2 / 2,
 * the model is I_j = k_d A_j + q B_j exp(-a_j t) with q = k_s c(sigma).
 * For each t the weighted 2x2 non-negative least squares in (k_d, q) has a
 * closed form, leaving a 1-D bounded problem in t:
 *   1. a grid t_k = t_min 2^k (sigma steps of sqrt 2) over the whole range,
 *      where exp(-a t_{k+1}) = exp(-a t_k)^2 costs one multiplication;
 *   2. Brent's root finder on d chi^2/dt inside the best grid bracket.
 * The grid makes the search immune to local minima at the grid's scale;
 * the derivative comes free from the same sums (envelope theorem).
 *
 * Curved samples (fit_normals): photometric stereo on diffuse-dominated
 * samples for the initial normal, the planar search for the initial
 * (k_d, k_s, sigma), then Levenberg–Marquardt on all five parameters.
 *
 * Weights: 1/var(S_j), var from shot + read noise (io/merge.h). */
#include "common/hugemem.h"
#include "model/fit_internal.h"

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#if defined(__x86_64__) || defined(__i386__)
#include <xmmintrin.h>
#endif


/* ------------------------------------------------------------------ */

static void light_soa_free(struct light_soa *L)
{
	free(L->px);
	memset(L, 0, sizeof(*L));
}

static int light_soa_init(struct light_soa *L, const struct facet_light_model *lm, int n)
{
	double *block = calloc((size_t)n * 10, sizeof(double));
	if (!block)
		return -ENOMEM;
	L->n = n;
	L->px = block;
	L->py = block + n;
	L->pz = block + 2 * n;
	L->J = block + 3 * n;
	L->m = block + 4 * n;
	L->ax = block + 5 * n;
	L->ay = block + 6 * n;
	L->az = block + 7 * n;
	L->distant = block + 8 * n;
	L->any_exponent = 0;
	for (int j = 0; j < n; j++) {
		const double *p = lm[j].distant ? lm[j].dir : lm[j].pos;
		L->px[j] = p[0];
		L->py[j] = p[1];
		L->pz[j] = p[2];
		L->J[j] = lm[j].J;
		L->m[j] = lm[j].m;
		L->ax[j] = lm[j].axis[0];
		L->ay[j] = lm[j].axis[1];
		L->az[j] = lm[j].axis[2];
		L->distant[j] = lm[j].distant ? 1.0 : 0.0;
		if (!lm[j].distant && lm[j].m != 0)
			L->any_exponent = 1;
	}
	return 0;
}

static void scratch_free(struct scratch *s)
{
	free(s->block);
	memset(s, 0, sizeof(*s));
}

static int scratch_init(struct scratch *s, int n)
{
	/* Rounded up so each array starts 64-byte aligned. */
	size_t stride = ((size_t)n + 7) & ~(size_t)7;
	size_t total = stride * (14 + MAX_GRID);
	double *block = aligned_alloc(64, total * sizeof(double));
	double **arrays[] = { &s->A, &s->B, &s->a, &s->w, &s->S, &s->e,
			      &s->ek, &s->lx, &s->ly, &s->lz, &s->E, &s->F, &s->wn };
	if (!block)
		return -ENOMEM;
	memset(block, 0, total * sizeof(double));
	for (size_t i = 0; i < sizeof(arrays) / sizeof(arrays[0]); i++)
		*arrays[i] = block + i * stride;
	s->nuse = (long long *)(block + 13 * stride);
	s->gridE = block + 14 * stride;
	s->stride = stride;
	s->block = block;
	return 0;
}

/* Claims the next stored pixels [*i0, return) to fit: chunks of
 * CHUNK_PIXELS, shrinking towards the end (a quarter of each thread's share
 * of what is left, at least one pixel), so that the threads finish together
 * instead of one fitting a last full chunk alone. Returns *i0 when none is
 * left. */
static size_t claim_pixels(struct fit_job *job, size_t total, size_t *i0)
{
	size_t p0 = atomic_load(&job->next_pixel), n;
	do {
		if (p0 >= total) {
			*i0 = p0;
			return p0;
		}
		n = (total - p0) / (4 * (size_t)job->nthreads);
		n = n < 1 ? 1 : n > CHUNK_PIXELS ? CHUNK_PIXELS : n;
	} while (!atomic_compare_exchange_weak(&job->next_pixel, &p0, p0 + n));
	*i0 = p0;
	return p0 + n;
}

/* Passes done to the progress callback, in order: two threads finishing
 * chunks at once may get here in either order, and a report of fewer
 * pixels after the last one would take the stage back (the caller's "fit
 * 100%" becomes its write stage). */
static void report_progress(struct fit_job *job, size_t done)
{
	const struct facet_fit_setup *st = job->setup;

	pthread_mutex_lock(&job->count_lock);
	if (done > job->reported) {
		job->reported = done;
		if (st->progress(done, job->total, st->user))
			atomic_store(&job->cancelled, 1);
	}
	pthread_mutex_unlock(&job->count_lock);
}

/* The build of the per-pixel files for this CPU (model/fit_internal.h):
 * the Makefile defines FACET_FIT_ISAS where it builds the x86-64-v3 and
 * -v4 ones. FACET_FIT_ISA=default or v3 in the environment picks a lower
 * one (tests/test_fit.c checks that every build agrees with v3). */
static fit_pixels_fn *pixel_loop(void)
{
#ifdef FACET_FIT_ISAS
	const char *want = getenv("FACET_FIT_ISA");
	int cap = !want ? 4 : !strcmp(want, "v3") ? 3 : !strcmp(want, "default") ? 0 : 4;
	__builtin_cpu_init();
	if (cap >= 4 && __builtin_cpu_supports("x86-64-v4"))
		return facet_fit_pixels_v4;
	if (cap >= 3 && __builtin_cpu_supports("x86-64-v3"))
		return facet_fit_pixels_v3;
#endif
	return facet_fit_pixels_default;
}

static void *worker(void *arg)
{
	struct fit_job *job = arg;
	const struct facet_fit_setup *st = job->setup;
	struct scratch s[2];   /* two pixels' searches side by side (facet_fit_pixels) */
	int *usable = calloc((size_t)job->L.n, sizeof(int));
	size_t counts[FACET_PX_STATUS_COUNT + 1] = { 0 };
	const size_t total = job->total;

	/* Flush denormals to zero in this thread: the model's tails never need
	 * them, and both architectures must flush alike, or a pixel whose
	 * exponentials underflow gets a different answer on each. */
#if defined(__x86_64__)
	_mm_setcsr(_mm_getcsr() | 0x8040);     /* MXCSR FTZ | DAZ */
#elif defined(__aarch64__)
	{
		unsigned long fpcr;
		__asm__ volatile("mrs %0, fpcr" : "=r"(fpcr));
		__asm__ volatile("msr fpcr, %0" : : "r"(fpcr | (1ul << 24)));   /* FPCR.FZ */
	}
#endif
	memset(s, 0, sizeof(s));
	if (!usable || scratch_init(&s[0], job->L.n) < 0 || scratch_init(&s[1], job->L.n) < 0) {
		scratch_free(&s[0]);
		free(usable);
		atomic_store(&job->failed, 1);
		return NULL;
	}
	for (;;) {
		size_t i0, i1 = claim_pixels(job, total, &i0);
		if (i1 == i0 || atomic_load(&job->cancelled))
			break;
		job->pixels(job, s, i0, i1, usable, counts);
		size_t done = atomic_fetch_add(&job->done, i1 - i0) + (i1 - i0);
		if (st->progress)
			report_progress(job, done);
	}
	pthread_mutex_lock(&job->count_lock);
	for (int i = 0; i <= FACET_PX_STATUS_COUNT; i++)
		job->counts[i] += counts[i];
	for (int j = 0; j < job->L.n; j++)
		job->usable[j] += usable[j];
	pthread_mutex_unlock(&job->count_lock);
	scratch_free(&s[0]);
	scratch_free(&s[1]);
	free(usable);
	return NULL;
}

/* ------------------------------------------------------------------ */

void facet_fit_maps_free(struct facet_fit_maps *m)
{
	if (!m)
		return;
	free(m->block);
	free((void *)m->pix);
	free(m->usable_per_light);
	free(m);
}

void facet_fit_maps_scatter(const struct facet_fit_maps *m, const float *values, int channels,
			    size_t p0, size_t count, float *out)
{
	const size_t c = (size_t)channels, end = p0 + count;

	if (!m->pix) {
		memcpy(out, values + p0 * c, count * c * sizeof(float));
		return;
	}
	for (size_t k = 0; k < count * c; k++)
		out[k] = NAN;
	/* first stored pixel at or after p0 (pix ascending) */
	size_t lo = 0, hi = m->n;
	while (lo < hi) {
		size_t mid = lo + (hi - lo) / 2;
		if (m->pix[mid] < p0)
			lo = mid + 1;
		else
			hi = mid;
	}
	for (size_t i = lo; i < m->n && m->pix[i] < end; i++)
		memcpy(out + (m->pix[i] - p0) * c, values + i * c, c * sizeof(float));
}

/* Every map of n pixels in one block on huge pages (common/hugemem.h):
 * the fit writes them all, a pixel at a time, and the 1.9 MB of a
 * 320x240 frame's maps then cost one page fault instead of 470. Planes
 * start on cache lines. */
static int maps_alloc(struct facet_fit_maps *m, size_t n, bool normals)
{
	const size_t pf = (n + 15) / 16 * 16, planes = normals ? 9 : 6;
	float *b = facet_alloc_huge((planes * pf) * sizeof(float) + pf);

	if (!b)
		return -ENOMEM;
	float **plane[] = { &m->sigma, &m->sigma_err, &m->kd, &m->ks, &m->residual, &m->chi2_red };
	m->block = b;
	for (size_t i = 0; i < sizeof(plane) / sizeof(plane[0]); i++)
		*plane[i] = b + i * pf;
	m->normal = normals ? b + 6 * pf : NULL;
	m->status = (uint8_t *)(b + planes * pf);
	return 0;
}

/* Maps over the pixels the signals store: pix copied (the signals are
 * freed before the maps are written), npix values each. */
static struct facet_fit_maps *maps_new(const struct facet_signals *sig, bool normals)
{
	size_t npix = sig->pix ? sig->stride : sig->npix;
	struct facet_fit_maps *m = calloc(1, sizeof(*m));
	uint32_t *pix = NULL;
	int n_lights = sig->n_lights;
	if (!m)
		return NULL;
	m->width = sig->width;
	m->height = sig->height;
	m->n = npix;
	if (sig->pix) {
		pix = malloc((npix ? npix : 1) * sizeof(*pix));
		if (!pix) {
			free(m);
			return NULL;
		}
		memcpy(pix, sig->pix, npix * sizeof(*pix));
		m->pix = pix;
	}
	npix = npix ? npix : 1;
	if (maps_alloc(m, npix, normals) < 0 ||
	    !(m->usable_per_light = calloc((size_t)n_lights, sizeof(int)))) {
		facet_fit_maps_free(m);
		return NULL;
	}
	return m;
}

static int build_grid(struct fit_job *job)
{
	const struct facet_fit_setup *st = job->setup;
	job->t_min = 1.0 / (st->sigma_max * st->sigma_max);
	job->t_max = 1.0 / (st->sigma_min * st->sigma_min);
	int k = 0;
	for (double t = job->t_min; t < job->t_max * (1 - 1e-12) && k < MAX_GRID - 1; t *= 2.0)
		job->grid_t[k++] = t;
	job->grid_t[k++] = job->t_max;
	if (k < 2)
		return -EINVAL;
	job->n_grid = k;
	for (int i = 0; i < k; i++)
		job->grid_u[i] = log(job->grid_t[i]);
	return 0;
}

int facet_fit_run(const struct facet_fit_setup *setup, const struct facet_signals *sig,
		  struct facet_fit_maps **out)
{
	struct fit_job job;
	int nthreads = setup->threads;
	int r = 0;

	*out = NULL;
	if (!setup || !sig || sig->n_lights != setup->n_lights || sig->n_lights <= 0 ||
	    sig->n_lights > FACET_FIT_MAX_LIGHTS || sig->width <= 0 || sig->height <= 0)
		return -EINVAL;
	if (!(setup->sigma_min > 0 && setup->sigma_min < setup->sigma_max))
		return -EINVAL;
	if (!(setup->model_error >= 0) || !(setup->max_sigma_rel_err > 0) || !(setup->max_chi2_red > 0) ||
	    !(setup->max_second_lobe_f > 0))
		return -EINVAL;
	memset(&job, 0, sizeof(job));
	/* The fit reads stored pixel i at column i: a view of the signals
	 * with no pix (gather_signal's full-frame layout of stride columns). */
	struct facet_signals view = *sig;
	if (sig->pix) {
		view.pix = NULL;
		view.npix = sig->stride;
	}
	job.setup = setup;
	job.sig = &view;
	job.total = view.npix;
	if (build_grid(&job) < 0)
		return -EINVAL;
	if ((r = light_soa_init(&job.L, setup->lights, setup->n_lights)) < 0)
		return r;
	job.maps = maps_new(sig, setup->fit_normals);
	job.usable = job.maps ? job.maps->usable_per_light : NULL;
	if (!job.maps) {
		light_soa_free(&job.L);
		return -ENOMEM;
	}
	pthread_mutex_init(&job.count_lock, NULL);
	if (nthreads <= 0) {
		long ncpu = sysconf(_SC_NPROCESSORS_ONLN);
		nthreads = ncpu > 0 ? (int)ncpu : 1;
	}
	if (nthreads > 64)
		nthreads = 64;
	pthread_t tids[64];
	int started = 0;
	job.nthreads = nthreads;
	job.pixels = pixel_loop();
	for (int i = 0; i < nthreads; i++) {
		if (pthread_create(&tids[i], NULL, worker, &job) != 0)
			break;
		started++;
	}
	if (started == 0)
		worker(&job);
	for (int i = 0; i < started; i++)
		pthread_join(tids[i], NULL);
	pthread_mutex_destroy(&job.count_lock);
	light_soa_free(&job.L);

	if (atomic_load(&job.failed))
		r = -ENOMEM;
	else if (atomic_load(&job.cancelled))
		r = -ECANCELED;
	if (r < 0) {
		facet_fit_maps_free(job.maps);
		return r;
	}
	struct facet_fit_maps *m = job.maps;
	for (int i = 0; i < FACET_PX_STATUS_COUNT; i++)
		m->n_status[i] = job.counts[i];
	m->n_at_sigma_min = job.counts[FACET_PX_STATUS_COUNT];
	m->n_at_sigma_max = m->n_status[FACET_PX_AT_BOUND] - m->n_at_sigma_min;
	m->n_sigma_defined = m->n_status[FACET_PX_SIGMA_DEFINED];
	m->n_fitted = 0;
	for (int i = FACET_PX_NO_LOBE; i <= FACET_PX_SIGMA_DEFINED; i++)
		m->n_fitted += m->n_status[i];
	m->n_pixels = 0;
	for (size_t i = 0; i < m->n; i++)
		if (!setup->pixel_mask || setup->pixel_mask[m->pix ? m->pix[i] : i])
			m->n_pixels++;
	m->max_chi2_red = setup->max_chi2_red;
	m->max_second_lobe_f = setup->max_second_lobe_f;
	m->model_error = setup->model_error;
	*out = job.maps;
	return 0;
}
