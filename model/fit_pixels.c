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

/* Light j..j+nl-1's samples of one pixel (nl <= FK_LANES; lanes past nl
 * are S = 0, used = 0): strided loads from the light planes put straight
 * into vector lanes. Called with a constant nl = FK_LANES for all but the
 * last block, so that those loads are unrolled with no test. */
FK_INLINE void load_samples(const float *S, const uint8_t *used, size_t plane, int nl,
			    fk_vd *Sv, fk_vi *Uv)
{
	fk_vf f = { 0 };
	fk_vb u = { 0 };
	for (int l = 0; l < nl; l++) {
		f[l] = S[(size_t)l * plane];
		u[l] = used[(size_t)l * plane];
	}
	*Sv = __builtin_convertvector(f, fk_vd);
	*Uv = __builtin_convertvector(u, fk_vi);
}

/* The summed exposure time T and the number of frames N of the exposures
 * a sample used (bit e of io/merge.h's used byte: exposure e; the merge
 * sets no bit past n_exposures), lane by lane. A skipped exposure adds
 * +0.0, which changes no sum: T has the bits of the sum over the used
 * exposures alone. Arithmetic on the bits, not a table: a lookup per
 * lane would take the vector apart again. */
FK_INLINE void used_exposures(const struct facet_signals *sig, fk_vi used, fk_vd *T, fk_vd *N)
{
	const fk_vd zero = { 0 }, one = fk_splat(1.0);
	fk_vd t = zero, nf = zero;
	for (int e = 0; e < sig->n_exposures && e < FACET_FIT_MAX_EXPOSURES; e++) {
		fk_vi bit = ((used >> e) & 1) != 0;
		t += fk_select(bit, fk_splat(sig->exposure_s[e]), zero);
		nf += fk_select(bit, one, zero);
	}
	*T = t * (double)sig->frames_per_exposure;
	*N = nf * (double)sig->frames_per_exposure;
}

/* Gathers S and the weights of one pixel, and counts each light's usable
 * sample in s->nuse. Returns the number of usable samples (unsaturated,
 * finite and, with require_lit, lit under the current bases); *signal is
 * set when at least one usable sample lies 5 noise standard deviations
 * above zero (else the pixel sees nothing). */
FK_INLINE int gather_signal(const struct fit_job *job, size_t col, struct scratch *s,
			    int require_lit, int *signal)
{
	const struct facet_signals *sig = job->sig;
	const int n = sig->n_lights;
	const size_t plane = facet_signals_plane(sig);
	const float *Sp = sig->S + col;
	const uint8_t *Up = sig->used + col;
	/* var(S) T^2 = S T / g + N read_var + (f S T)^2, with S floored at 0
	 * so a negative (dark-subtracted) sample does not lower the variance;
	 * one division per sample. An unusable sample, and the pads up to
	 * whole vectors, get T = 0, which zeroes its weights. snr_hit counts
	 * the samples whose S^2 / var_noise (no floor) passes the signal test. */
	const double inv_g = 1.0 / sig->electrons_per_dn, rv = sig->read_var_dn2;
	const double f2 = job->setup->model_error * job->setup->model_error;
	const fk_vd zero = { 0 }, one = fk_splat(1.0);
	fk_vd snr_hit = { 0 };
	fk_vi count = { 0 };
	for (int j = 0; j < n; j += FK_LANES) {
		fk_vd S4, Tj, Nj;
		fk_vi used;
		if (n - j >= FK_LANES)
			load_samples(Sp + (size_t)j * plane, Up + (size_t)j * plane, plane, FK_LANES,
				     &S4, &used);
		else
			load_samples(Sp + (size_t)j * plane, Up + (size_t)j * plane, plane, n - j,
				     &S4, &used);
		fk_vi ok = (used != 0) & ((S4 - S4) == zero);   /* S - S: NaN unless finite */
		if (require_lit)
			ok &= fk_gt(fk_load(s->A + j), zero);
		used_exposures(sig, used, &Tj, &Nj);
		S4 = (fk_vd)(ok & (fk_vi)S4);
		Tj = (fk_vd)(ok & (fk_vi)Tj);
		count -= ok;
		fk_store_i(s->nuse + j, fk_load_i(s->nuse + j) - ok);
		fk_store(s->S + j, S4);
		fk_vd Sp0 = (fk_vd)(fk_gt(S4, zero) & (fk_vi)S4);
		fk_vd ST = Sp0 * Tj;
		fk_vd noise_T2 = ST * inv_g + Nj * rv;
		fk_vd num = Tj * Tj, var_T2 = noise_T2 + f2 * ST * ST;
		fk_vi valid = fk_gt(Tj, zero) & fk_gt(var_T2, zero);
		fk_vd wj = num / fk_select(valid, var_T2, one);
		fk_store(s->w + j, (fk_vd)(valid & (fk_vi)wj));
		fk_vd wnj = num / fk_select(valid, noise_T2, one);
		fk_store(s->wn + j, (fk_vd)(valid & (fk_vi)wnj));
		snr_hit += (fk_vd)(fk_gt(ST * ST, 25.0 * noise_T2) & fk_gt(Tj, zero) & (fk_vi)one);
	}
	*signal = fk_hsum(snr_hit) > 0;
	long long total = 0;
	for (int l = 0; l < FK_LANES; l++)
		total += count[l];
	return (int)total;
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

/* What is known of a planar pixel whose Brent search is pending. */
struct planar_pixel {
	size_t i;                  /* stored pixel */
	int n_usable;
	struct planar_result pr;
	struct planar_search ps;
};

/* The verdict on a planar pixel once its search is done: its numbers. */
FK_INLINE void planar_verdict(const struct fit_job *job, struct scratch *s, int n_usable,
			      struct planar_result pr, struct pixel_out *o)
{
	const int n = job->L.n;
	struct pixel_verdict v;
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

/* One pixel that sees the sample, with its geometry g: 1 when its
 * planar search waits in *pp for its Brent part (o is then filled by
 * planar_pixel_end), 0 when o is final. */
FK_INLINE int fit_pixel(struct fit_job *job, struct scratch *s, size_t i,
			const struct facet_pixel_geom *g, struct pixel_out *o, struct planar_pixel *pp)
{
	const struct facet_fit_setup *st = job->setup;
	const int n = job->L.n;
	struct pixel_in px;
	int signal = 0;

	memcpy(px.P, g->P, sizeof(px.P));
	memcpy(px.v, g->v, sizeof(px.v));
	px.cam = g->cam;
	light_vectors(&job->L, px.P, s);
	if (!st->fit_normals)   /* the normal fit computes its own */
		planar_bases(n, &px, st->eta_n, st->eta_k, s);
	int n_usable = gather_signal(job, i, s, !st->fit_normals, &signal);
	if (n_usable < st->min_samples)
		o->status = FACET_PX_TOO_FEW;
	else if (!signal)
		o->status = FACET_PX_NO_SIGNAL;
	else if (st->fit_normals)
		FIT_ISA_NAME(facet_fit_normal_pixel)(job, s, &px, n_usable, o);
	else {
		pp->i = i;
		pp->n_usable = n_usable;
		if (solve_planar_begin(job, s, &pp->pr, &pp->ps))
			return 1;
		planar_verdict(job, s, n_usable, pp->pr, o);
	}
	return 0;
}

/* A pending pixel's search finished (its Brent part run): its numbers. */
FK_INLINE void planar_pixel_end(struct fit_job *job, struct scratch *s, struct planar_pixel *pp,
				size_t *counts)
{
	struct pixel_out o;
	pixel_not_fitted(&o, FACET_PX_OUTSIDE);
	solve_planar_end(job->L.n, s, &pp->ps, &pp->pr);
	planar_verdict(job, s, pp->n_usable, pp->pr, &o);
	store_pixel(job->maps, pp->i, &o, counts);
}

/* Stored pixels [i0, i1) of the maps (frame pixel maps->pix[i], or i).
 * The signals are read through job->sig, a view whose column i is stored
 * pixel i (facet_fit_run). s: two scratches. A planar pixel whose search
 * reaches its Brent part waits there, in s[0], for the next one, in s[1],
 * and the two searches run side by side (brent_pair). */
void FIT_ISA_NAME(facet_fit_pixels)(struct fit_job *job, struct scratch *s, size_t i0, size_t i1,
				    int *usable_acc, size_t *counts)
{
	struct facet_pixel_geom g[GEOM_BLOCK];
	int ok[GEOM_BLOCK];
	struct planar_pixel pp[2];
	int waiting = 0;
	const int n = job->L.n;

	for (size_t b0 = i0; b0 < i1; b0 += GEOM_BLOCK) {
		size_t b1 = i1 - b0 < GEOM_BLOCK ? i1 : b0 + GEOM_BLOCK;
		block_geometry(job, b0, b1, g, ok);
		for (size_t i = b0; i < b1; i++) {
			struct pixel_out o;
			pixel_not_fitted(&o, FACET_PX_OUTSIDE);
			if (ok[i - b0] && fit_pixel(job, &s[waiting], i, &g[i - b0], &o, &pp[waiting])) {
				if (!waiting) {
					waiting = 1;
					continue;
				}
				brent_pair(n, &s[0], &pp[0].ps.bs, &s[1], &pp[1].ps.bs);
				planar_pixel_end(job, &s[0], &pp[0], counts);
				planar_pixel_end(job, &s[1], &pp[1], counts);
				waiting = 0;
				continue;
			}
			store_pixel(job->maps, i, &o, counts);
		}
	}
	if (waiting) {
		brent_run(n, &s[0], &pp[0].ps.bs);
		planar_pixel_end(job, &s[0], &pp[0], counts);
	}
	for (int j = 0; j < n; j++) {
		usable_acc[j] += (int)(s[0].nuse[j] + s[1].nuse[j]);
		s[0].nuse[j] = s[1].nuse[j] = 0;
	}
}
