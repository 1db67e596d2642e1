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
	size_t total = stride * (13 + MAX_GRID);
	double *block = aligned_alloc(64, total * sizeof(double));
	double **arrays[] = { &s->A, &s->B, &s->a, &s->w, &s->S, &s->e,
			      &s->ek, &s->lx, &s->ly, &s->lz, &s->E, &s->F, &s->wn };
	if (!block)
		return -ENOMEM;
	memset(block, 0, total * sizeof(double));
	for (size_t i = 0; i < sizeof(arrays) / sizeof(arrays[0]); i++)
		*arrays[i] = block + i * stride;
	s->gridE = block + 13 * stride;
	s->stride = stride;
	s->block = block;
	return 0;
}

/* ------------------------------------------------------------------ */
/* Per-pixel sample preparation                                        */

/* Unit vectors from P to every light and E_j (inverse square, emission
 * exponent), branch-free over lights. */
FK_INLINE void light_vectors(const struct light_soa *L, const double P[3], struct scratch *s)
{
	const double *restrict dist = L->distant, *restrict px = L->px, *restrict py = L->py;
	const double *restrict pz = L->pz, *restrict J = L->J;
	double *restrict lx = s->lx, *restrict ly = s->ly, *restrict lz = s->lz, *restrict E = s->E;
	const double P0 = P[0], P1 = P[1], P2 = P[2];
	const int n = L->n;
#pragma GCC ivdep
	for (int j = 0; j < n; j++) {
		double d = dist[j];
		double dx = px[j] - (1.0 - d) * P0;
		double dy = py[j] - (1.0 - d) * P1;
		double dz = pz[j] - (1.0 - d) * P2;
		double r2 = dx * dx + dy * dy + dz * dz;
		double inv = 1.0 / sqrt(r2);
		lx[j] = dx * inv;
		ly[j] = dy * inv;
		lz[j] = dz * inv;
		E[j] = J[j] * (d + (1.0 - d) * inv * inv);
	}
	if (L->any_exponent) {
		for (int j = 0; j < L->n; j++) {
			if (L->distant[j] != 0 || L->m[j] == 0)
				continue;
			/* phi: angle off the LED axis of the direction LED -> P. */
			double cphi = -(s->lx[j] * L->ax[j] + s->ly[j] * L->ay[j] + s->lz[j] * L->az[j]);
			s->E[j] *= cphi > 0 ? pow(cphi, L->m[j]) : 0.0;
		}
	}
}

/* Gathers S and the weights of one pixel. Returns the number of usable
 * samples (unsaturated, finite and, with require_lit, lit under the
 * current bases); *signal is set when at least one usable sample lies
 * 5 noise standard deviations above zero (else the pixel sees nothing). */
FK_INLINE int gather_signal(const struct fit_job *job, size_t col, struct scratch *s,
			    int require_lit, int *usable_flags, int *signal)
{
	const struct facet_signals *sig = job->sig;
	const double *mask_T = job->mask_T;
	const int *mask_N = job->mask_N;
	const int n = sig->n_lights;
	double *restrict T = s->ek, *restrict N = s->F;   /* free until the search */
	double *restrict Sj = s->S, *restrict w = s->w;
	const double *restrict A = s->A;
	int count = 0;

	/* Scalar part: strided loads from the light planes and the mask tables.
	 * An unusable sample gets T = 0, which zeroes its weight below. */
	for (int j = 0; j < n; j++) {
		size_t idx = (size_t)j * sig->npix + col;
		uint8_t used = sig->used[idx];
		float S = sig->S[idx];
		int ok = used && isfinite(S) && (!require_lit || A[j] > 0);
		usable_flags[j] = ok;
		count += ok;
		Sj[j] = ok ? S : 0.0;
		T[j] = ok ? mask_T[used] : 0.0;
		N[j] = ok ? mask_N[used] : 0.0;
	}
	/* Pads up to whole vectors: no sample (T = 0 gives w = 0 below). */
	for (int j = n; j < FK_ROUND(n); j++)
		Sj[j] = T[j] = N[j] = 0.0;
	/* var(S) T^2 = S T / g + N read_var + (f S T)^2, with S floored at 0
	 * so a negative (dark-subtracted) sample does not lower the variance;
	 * vectorised (one division per sample). Pads have T = 0 -> w = 0.
	 * snr2 keeps the largest S^2 / var_noise (no floor) for the signal test. */
	const double inv_g = 1.0 / sig->electrons_per_dn, rv = sig->read_var_dn2;
	const double f2 = job->setup->model_error * job->setup->model_error;
	const fk_vd zero = { 0 }, one = fk_splat(1.0);
	fk_vd snr_hit = { 0 };
	for (int j = 0; j < n; j += FK_LANES) {
		fk_vd Tj = fk_load(T + j), S4 = fk_load(Sj + j);
		fk_vd Sp = (fk_vd)(fk_gt(S4, zero) & (fk_vi)S4);
		fk_vd ST = Sp * Tj;
		fk_vd noise_T2 = ST * inv_g + fk_load(N + j) * rv;
		fk_vd num = Tj * Tj, var_T2 = noise_T2 + f2 * ST * ST;
		fk_vi valid = fk_gt(Tj, zero) & fk_gt(var_T2, zero);
		fk_vd wj = num / fk_select(valid, var_T2, one);
		fk_store(w + j, (fk_vd)(valid & (fk_vi)wj));
		fk_vd wnj = num / fk_select(valid, noise_T2, one);
		fk_store(s->wn + j, (fk_vd)(valid & (fk_vi)wnj));
		snr_hit += (fk_vd)(fk_gt(ST * ST, 25.0 * noise_T2) & fk_gt(Tj, zero) & (fk_vi)one);
	}
	*signal = fk_hsum(snr_hit) > 0;
	return count;
}

/* ------------------------------------------------------------------ */
/* Standard error and residual                                          */

/* Covariance of (kd, ks, sigma) from the weighted Jacobian, scaled by the
 * reduced chi-square (the noise model's absolute scale — electrons per DN —
 * is rarely known exactly). Parameters at their bound (kd = 0) are held.
 * c = facet_c_norm(sigma), which the caller has. */
FK_INLINE double sigma_std_error(int n, const struct scratch *s, double kd, double ks,
				 double sigma, double c, double chi2, int n_usable)
{
	double dc = facet_c_norm_deriv(sigma);
	int use_kd = kd > 0;
	struct gram3 gm = { 0 };
	const double k2 = c * 2.0 / (sigma * sigma * sigma);
	for (int j = 0; j < n; j += FK_LANES) {
		fk_vd Be = fk_load(s->B + j) * fk_load(s->ek + j), w = fk_load(s->w + j);
		fk_vd J0 = fk_load(s->A + j), J1 = c * Be, J2 = ks * Be * (dc + k2 * fk_load(s->a + j));
		gram3_add(&gm, w, J0, J1, J2);
	}
	double M[SPD_MAX][SPD_MAX];
	gram3_sum(&gm, M);
	const int use[3] = { use_kd, 1, 1 };
	int dof = n_usable - (use_kd ? 3 : 2);
	double scale = dof > 0 ? chi2 / dof : NAN;
	double var = spd_inverse_diag(3, M, use, 2);
	return var >= 0 ? sqrt(var * scale) : NAN;
}

/* ------------------------------------------------------------------ */
/* Pixel loop                                                           */

FK_INLINE void pixel_not_fitted(struct pixel_out *o, int status)
{
	o->sigma = o->sigma_err = o->kd = o->ks = o->residual = o->chi2_red = NAN;
	o->normal[0] = o->normal[1] = o->normal[2] = NAN;
	o->status = status;
	o->bound = 0;
}

FK_INLINE void fit_one_planar(const struct fit_job *job, struct scratch *s, int n_usable,
			      struct pixel_out *o)
{
	const int n = job->L.n;
	struct planar_result pr;
	struct pixel_verdict v;
	solve_planar(job, s, &pr);
	/* e at the solution for the error and residual. */
	if (!pr.ek_valid)
		fk_exp_all(n, s->a, pr.t, s->ek);
	double sigma = 1.0 / sqrt(pr.t);
	double c = facet_c_norm(sigma), ks = pr.q / c;
	int p = pr.kd > 0 ? 3 : 2;

	v.chi2 = pr.chi2;
	v.chi2_diffuse = pr.chi2_diffuse;
	v.dof = n_usable - p;
	v.q = pr.q;
	v.t = pr.t;
	v.bound = pr.at_bound;
	v.n_peak = peak_samples(n, s, s->w, pr.t);
	double chi2n = noise_chi2(n, s, s->w, pr.kd, pr.q);
	v.structured = structured_residual(n, s, s->w, pr.kd, pr.q, v.dof, chi2n);
	v.second_lobe_f = second_lobe_f(n, s, s->w, pr.t, v.dof, chi2n);
	peak_scales(n, s, s->w, &v.smax, &v.bmax);
	v.sigma_err = pr.q > 0 ? sigma_std_error(n, s, pr.kd, ks, sigma, c, pr.chi2, n_usable) : NAN;
	o->bound = pr.at_bound;
	pixel_finish(o, sigma_verdict(job->setup, &v, sigma), pr.kd, ks, sigma, v.sigma_err,
		     residual_rel(n, s, pr.kd, pr.q), v.dof > 0 ? pr.chi2 / v.dof : NAN);
}

/* Stored pixels [i0, i1) of the maps (frame pixel maps->pix[i], or i).
 * The signals are read through job->sig, a view whose column i is stored
 * pixel i (facet_fit_run). */
FACET_FIT_CLONES
static void fit_pixels(struct fit_job *job, struct scratch *s, size_t i0, size_t i1,
		       int *usable_acc, size_t *counts)
{
	const struct facet_fit_setup *st = job->setup;
	struct facet_fit_maps *maps = job->maps;
	const size_t width = (size_t)maps->width;
	const int n = job->L.n;
	int flags[FACET_FIT_MAX_LIGHTS];

	for (size_t i = i0; i < i1; i++) {
		/* stored pixel i */
		size_t pix = maps->pix ? maps->pix[i] : i, x = pix % width, y = pix / width;
		struct pixel_out o;
		struct facet_pixel_geom g;
		struct pixel_in px;
		int signal = 0;

		pixel_not_fitted(&o, FACET_PX_OUTSIDE);
		if (st->pixel_mask && !st->pixel_mask[pix])
			goto store;
		if (facet_camera_pixel(&st->cam, (double)x, (double)y, &g) < 0 || g.v[2] <= 0)
			goto store;
		memcpy(px.P, g.P, sizeof(px.P));
		memcpy(px.v, g.v, sizeof(px.v));
		px.cam = g.cam;
		px.n[0] = 0;
		px.n[1] = 0;
		px.n[2] = 1;
		light_vectors(&job->L, px.P, s);
		if (!st->fit_normals)   /* the normal fit computes its own */
			model_bases(n, &px, st->eta_n, st->eta_k, s);
		int n_usable = gather_signal(job, i, s, !st->fit_normals, flags, &signal);
		for (int j = 0; j < n; j++)
			usable_acc[j] += flags[j];
		if (n_usable < st->min_samples)
			o.status = FACET_PX_TOO_FEW;
		else if (!signal)
			o.status = FACET_PX_NO_SIGNAL;
		else if (st->fit_normals)
			facet_fit_normal_pixel(job, s, &px, n_usable, &o);
		else
			fit_one_planar(job, s, n_usable, &o);
store:
		counts[o.status]++;
		counts[FACET_PX_STATUS_COUNT] += o.status == FACET_PX_AT_BOUND && o.bound > 0;
		maps->status[i] = (uint8_t)o.status;
		maps->sigma[i] = o.sigma;
		maps->sigma_err[i] = o.sigma_err;
		maps->kd[i] = o.kd;
		maps->ks[i] = o.ks;
		maps->residual[i] = o.residual;
		maps->chi2_red[i] = o.chi2_red;
		if (maps->normal) {
			maps->normal[3 * i + 0] = o.normal[0];
			maps->normal[3 * i + 1] = o.normal[1];
			maps->normal[3 * i + 2] = o.normal[2];
		}
	}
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

static void *worker(void *arg)
{
	struct fit_job *job = arg;
	const struct facet_fit_setup *st = job->setup;
	struct scratch s;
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
	if (!usable || scratch_init(&s, job->L.n) < 0) {
		free(usable);
		atomic_store(&job->failed, 1);
		return NULL;
	}
	for (;;) {
		size_t i0, i1 = claim_pixels(job, total, &i0);
		if (i1 == i0 || atomic_load(&job->cancelled))
			break;
		fit_pixels(job, &s, i0, i1, usable, counts);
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
	scratch_free(&s);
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
	for (int m = 0; m < 256; m++) {
		double T = 0;
		for (int e = 0; e < sig->n_exposures && e < FACET_FIT_MAX_EXPOSURES; e++)
			if (m & (1 << e))
				T += sig->exposure_s[e];
		job.mask_T[m] = T * sig->frames_per_exposure;
		job.mask_N[m] = __builtin_popcount((unsigned)m) * sig->frames_per_exposure;
	}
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
