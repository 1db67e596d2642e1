/* The per-pixel part of the fit (docs/fit.md): light vectors, samples and
 * weights, the planar search and verdict, and the loop over a chunk of
 * pixels. Built once per instruction-set level (FIT_ISA_NAME in
 * model/fit_internal.h; model/fit.c picks the build for the CPU). */
#include "model/fit_internal.h"

#include <math.h>
#include <string.h>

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
	const size_t plane = facet_signals_plane(sig);
	for (int j = 0; j < n; j++) {
		size_t idx = (size_t)j * plane + col;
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
 * c and dc: facet_c_norm2(sigma), which the caller has. */
FK_INLINE double sigma_std_error(int n, const struct scratch *s, double kd, double ks,
				 double sigma, double c, double dc, double chi2, int n_usable)
{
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
	double sigma = 1.0 / sqrt(pr.t), dc = 0;
	double c = pr.q > 0 ? facet_c_norm2(sigma, &dc) : facet_c_norm(sigma), ks = pr.q / c;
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
	v.sigma_err = pr.q > 0 ? sigma_std_error(n, s, pr.kd, ks, sigma, c, dc, pr.chi2, n_usable) : NAN;
	o->bound = pr.at_bound;
	pixel_finish(o, sigma_verdict(job->setup, &v, sigma), pr.kd, ks, sigma, v.sigma_err,
		     residual_rel(n, s, pr.kd, pr.q), v.dof > 0 ? pr.chi2 / v.dof : NAN);
}

/* The viewing geometry of stored pixels [i0, i1) (at most GEOM_BLOCK):
 * ok[k] = 0 where a pixel is masked out or does not see the sample. In a
 * loop of its own, the pixels' geometries overlap in the pipeline (a few
 * divisions and a square root each, about 300 cycles of latency when
 * computed between two fits, most of that hidden here). */
#define GEOM_BLOCK 64
FK_INLINE void block_geometry(const struct fit_job *job, size_t i0, size_t i1,
			      struct facet_pixel_geom *g, int *ok)
{
	const struct facet_fit_setup *st = job->setup;
	const struct facet_fit_maps *maps = job->maps;
	const size_t width = (size_t)maps->width;

	for (size_t i = i0; i < i1; i++) {
		size_t pix = maps->pix ? maps->pix[i] : i, k = i - i0;
		ok[k] = (!st->pixel_mask || st->pixel_mask[pix]) &&
			facet_camera_pixel(&st->cam, (double)(pix % width), (double)(pix / width),
					   &g[k]) == 0 &&
			g[k].v[2] > 0;
	}
}

FK_INLINE void store_pixel(struct facet_fit_maps *maps, size_t i, const struct pixel_out *o,
			   size_t *counts)
{
	counts[o->status]++;
	counts[FACET_PX_STATUS_COUNT] += o->status == FACET_PX_AT_BOUND && o->bound > 0;
	maps->status[i] = (uint8_t)o->status;
	maps->sigma[i] = o->sigma;
	maps->sigma_err[i] = o->sigma_err;
	maps->kd[i] = o->kd;
	maps->ks[i] = o->ks;
	maps->residual[i] = o->residual;
	maps->chi2_red[i] = o->chi2_red;
	if (maps->normal) {
		maps->normal[3 * i + 0] = o->normal[0];
		maps->normal[3 * i + 1] = o->normal[1];
		maps->normal[3 * i + 2] = o->normal[2];
	}
}

/* One pixel that sees the sample, with its geometry g. */
FK_INLINE void fit_pixel(struct fit_job *job, struct scratch *s, size_t i,
			 const struct facet_pixel_geom *g, int *usable_acc, struct pixel_out *o)
{
	const struct facet_fit_setup *st = job->setup;
	const int n = job->L.n;
	int flags[FACET_FIT_MAX_LIGHTS];
	struct pixel_in px;
	int signal = 0;

	memcpy(px.P, g->P, sizeof(px.P));
	memcpy(px.v, g->v, sizeof(px.v));
	px.cam = g->cam;
	light_vectors(&job->L, px.P, s);
	if (!st->fit_normals)   /* the normal fit computes its own */
		planar_bases(n, &px, st->eta_n, st->eta_k, s);
	int n_usable = gather_signal(job, i, s, !st->fit_normals, flags, &signal);
	for (int j = 0; j < n; j++)
		usable_acc[j] += flags[j];
	if (n_usable < st->min_samples)
		o->status = FACET_PX_TOO_FEW;
	else if (!signal)
		o->status = FACET_PX_NO_SIGNAL;
	else if (st->fit_normals)
		FIT_ISA_NAME(facet_fit_normal_pixel)(job, s, &px, n_usable, o);
	else
		fit_one_planar(job, s, n_usable, o);
}

/* Stored pixels [i0, i1) of the maps (frame pixel maps->pix[i], or i).
 * The signals are read through job->sig, a view whose column i is stored
 * pixel i (facet_fit_run). */
void FIT_ISA_NAME(facet_fit_pixels)(struct fit_job *job, struct scratch *s, size_t i0, size_t i1,
				    int *usable_acc, size_t *counts)
{
	struct facet_pixel_geom g[GEOM_BLOCK];
	int ok[GEOM_BLOCK];

	for (size_t b0 = i0; b0 < i1; b0 += GEOM_BLOCK) {
		size_t b1 = i1 - b0 < GEOM_BLOCK ? i1 : b0 + GEOM_BLOCK;
		block_geometry(job, b0, b1, g, ok);
		for (size_t i = b0; i < b1; i++) {
			struct pixel_out o;
			pixel_not_fitted(&o, FACET_PX_OUTSIDE);
			if (ok[i - b0])
				fit_pixel(job, s, i, &g[i - b0], usable_acc, &o);
			store_pixel(job->maps, i, &o, counts);
		}
	}
}
