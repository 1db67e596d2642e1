/* Internal interface of the per-pixel fit, shared by model/fit.c (the
 * job: threads, maps, grid), model/fit_pixels.c (the planar fit and the
 * pixel loop) and model/fit_normals.c (the joint fit of the normal):
 * scratch buffers, the variable-projection search in sigma, the residual
 * and the identifiability rule of docs/fit.md. Everything is inline, so
 * that each build of the per-pixel files compiles it for its own
 * instruction set. Not installed, not used outside model/. */
#ifndef FACET_MODEL_FIT_INTERNAL_H
#define FACET_MODEL_FIT_INTERNAL_H

/* model/fit_pixels.c and model/fit_normals.c are compiled once per
 * instruction-set level: on x86-64 with -march=x86-64-v4 (AVX-512, 8-lane
 * vectors, model/fit_kernel.h) and -march=x86-64-v3 (AVX2) besides the
 * default build (the Makefile's FIT_ISAS), each defining its functions
 * with the suffix of FACET_FIT_ISA (v4, v3; default otherwise), and
 * model/fit.c calls the build the CPU runs (facet_fit_run). Whole files,
 * not GCC's target_clones: GCC 12 lowers a function's vector operations
 * for the baseline target before it makes the clones, and 8-lane
 * comparisons then run as scalar code even in the AVX-512 clone. All are
 * built with -ffp-contract=off, the hot loops' multiply-adds are fused
 * explicitly where the build has FMA (fk_fma) and the reductions are
 * written with explicit vectors, so builds with the same lane count and
 * fusing give the same bits (docs/fit.md). */
#define FIT_CAT_(a, b) a##_##b
#define FIT_CAT(a, b) FIT_CAT_(a, b)
#ifdef FACET_FIT_ISA
#define FIT_ISA_NAME(f) FIT_CAT(f, FACET_FIT_ISA)
#else
#define FIT_ISA_NAME(f) f##_default
#endif

#include <math.h>
#include <stdatomic.h>
#include <pthread.h>
#include <stddef.h>
#include <string.h>

#include "model/fit.h"
#include "model/fit_kernel.h"
#include "model/reflectance.h"
#include "model/spd.h"

#define MAX_GRID 64
#define CHUNK_PIXELS 1024

/* Light positions as structure of arrays for the geometry loop. */
struct light_soa {
	int n;
	double *px, *py, *pz;     /* point: position; distant: direction */
	double *J, *m;
	double *ax, *ay, *az;     /* LED axis (unit) */
	double *distant;          /* 1.0 distant, 0.0 point (arithmetic select) */
	int any_exponent;
};

/* Per-thread scratch, allocated once (no per-pixel allocation). */
struct scratch {
	double *A, *B, *a, *w, *S, *e, *ek, *lx, *ly, *lz, *E, *F;
	double *wn;               /* weights from the noise alone (no model-error floor) */
	long long *nuse;          /* each light's usable samples so far (gather_signal) */
	double *gridE;            /* [MAX_GRID][stride]: e at each grid point */
	size_t stride;
	void *block;
};

struct fit_job;
/* Fits stored pixels [i0, i1) of the maps, adding each light's usable
 * samples to usable_acc and each status to counts. */
typedef void fit_pixels_fn(struct fit_job *job, struct scratch *s, size_t i0, size_t i1,
			   int *usable_acc, size_t *counts);

struct fit_job {
	fit_pixels_fn *pixels;     /* the per-pixel build for this CPU */
	const struct facet_fit_setup *setup;
	const struct facet_signals *sig;
	struct facet_fit_maps *maps;
	struct light_soa L;
	double grid_t[MAX_GRID];
	double grid_u[MAX_GRID];   /* log(grid_t), for the search in ln t */
	int n_grid;
	double t_min, t_max;
	atomic_size_t next_pixel;
	int nthreads;              /* workers started (claim_pixels) */
	atomic_size_t done;
	atomic_int cancelled;
	atomic_int failed;
	size_t total;
	pthread_mutex_t count_lock;
	size_t reported;           /* pixels last passed to progress (count_lock) */
	/* Pixels per enum facet_pixel_status; the last slot counts those on
	 * the sigma_min bound. */
	size_t counts[FACET_PX_STATUS_COUNT + 1];
	int *usable;               /* [n_lights], merged under count_lock */
};


/* chi^2 of the best diffuse-only model (k_s = 0, k_d >= 0) from
 * fk_diffuse_sums()'s d = (sum w S^2, sum w S A, sum w A^2). */
FK_INLINE double diffuse_chi2_of(const double d[3])
{
	return d[2] > 0 && d[1] > 0 ? d[0] - d[1] * d[1] / d[2] : d[0];
}

struct pixel_in {
	double P[3], v[3], cam;
};


/* Fills A, B, a for the planar fit's normal, +z (n.l = l_z, n.h = h_z,
 * n.v = v_z: the products with its zero components are left out, which
 * changes no bit); samples with n.l <= 0 get A = B = 0 (and the caller
 * zeroes their weight: an unlit sample carries no information). eta_k is
 * 0 or the sample's extinction: built once for each, so that a
 * dielectric's Fresnel factor needs one square root less. */
FK_INLINE void planar_bases_k(int nl_count, const struct pixel_in *px, double eta_n, double eta_k,
			      struct scratch *s)
{
	const double vx = px->v[0], vy = px->v[1], vz = px->v[2];
	const double nv = vz;
	const double cam = px->cam;
	const double cam_4nv = cam / (4.0 * nv);
	const double *restrict Lx = s->lx, *restrict Ly = s->ly, *restrict Lz = s->lz;
	const double *restrict Ej = s->E;
	double *restrict A = s->A, *restrict B = s->B, *restrict a = s->a;
	/* The scratch arrays never overlap (scratch_init): no alias checks. */
#pragma GCC ivdep
	for (int j = 0; j < nl_count; j++) {
		double lx = Lx[j], ly = Ly[j], lz = Lz[j];
		double hx = lx + vx, hy = ly + vy, hz = lz + vz;
		double hinv = 1.0 / sqrt(hx * hx + hy * hy + hz * hz);
		double nl = lz;
		double nh, vh, lh, g, F, alpha, lit, mn;
		hx *= hinv;
		hy *= hinv;
		hz *= hinv;
		nh = hz;
		vh = vx * hx + vy * hy + vz * hz;
		lh = lx * hx + ly * hy + lz * hz;
		mn = nv < nl ? nv : nl;
		g = 2.0 * nh * mn / vh;
		g = g < 1.0 ? g : 1.0;
		g = g > 0.0 ? g : 0.0;
		lh = lh > 0.0 ? (lh < 1.0 ? lh : 1.0) : 0.0;
		F = fk_fresnel(lh, eta_n, eta_k);
		alpha = fk_acos_rat(nh);
		a[j] = 0.5 * alpha * alpha;
		lit = nl > 0 ? 1.0 : 0.0;
		A[j] = lit * cam * Ej[j] * nl;
		B[j] = lit * cam_4nv * Ej[j] * F * g;
	}
}

FK_INLINE void planar_bases(int nl_count, const struct pixel_in *px, double eta_n, double eta_k,
			    struct scratch *s)
{
	if (eta_k == 0)
		planar_bases_k(nl_count, px, eta_n, 0.0, s);
	else
		planar_bases_k(nl_count, px, eta_n, eta_k, s);
}

/* ------------------------------------------------------------------ */
/* The 1-D search in t                                                  */

struct planar_result {
	double kd, q, t, chi2;
	double chi2_diffuse;       /* best chi2 with k_s = 0 */
	int ek_valid;              /* scratch ek holds exp(-a t) at the solution */
	int at_bound;              /* -1 at sigma_max, +1 at sigma_min */
};

FK_INLINE void eval_t(int n, const struct scratch *s, double t, double SS, double SA, double AA,
		      double *restrict e, struct fk_solution *sol)
{
	struct fk_sums sums;
	fk_exp_accumulate(n, s->A, s->B, s->a, s->w, s->S, t, e, &sums);
	fk_nnls2(SS, SA, AA, &sums, sol);
}

/* The first estimate of the root of g = d chi2/du in the grid cell
 * [u0, u1]: the root of the quadratic g that takes the grid's g0 < 0 < g1
 * at the ends and whose integral over the cell is the grid's chi^2
 * difference c1 - c0 (chi^2 modelled by the cubic Hermite through both
 * ends). Its error is one order in the cell width below the secant's.
 * Returns NAN where that quadratic has no root strictly inside (rounding
 * in a nearly flat chi^2), and the search takes its own first step. */
FK_INLINE double hermite_root(double u0, double g0, double c0, double u1, double g1, double c1)
{
	double h = u1 - u0;
	/* g(s) = g0 (1 - s) + g1 s + k s (1 - s), s = (u - u0) / h */
	double k = 6.0 * ((c1 - c0) / h - 0.5 * (g0 + g1));
	double b = g1 - g0 + k, disc = b * b + 4.0 * k * g0;
	if (!(disc >= 0))
		return NAN;
	/* k s^2 - b s - g0 = 0: the root that tends to the secant's -g0 / (g1 - g0)
	 * as k -> 0, in the form without cancellation (b > 0 here). */
	double den = b + sqrt(disc);
	double sr = den > 0 ? -2.0 * g0 / den : NAN;
	return sr > 0 && sr < 1 ? u0 + sr * h : NAN;
}

/* Tolerances of the root search in u = ln t (sigma = exp(-u / 2): its
 * relative error is half that in u). It stops when the next interpolation
 * step from the point just evaluated would be below BRENT_STOP, that point
 * being then within about that step of the root, or when the bracket has
 * shrunk to BRENT_TOL: sigma to 5e-7 relative (measured on the 320x240
 * bench set against a search to 1e-13: at most 5.5e-7, and 6e-7 for the
 * earlier rule that confirmed each final step), 1000x below the 12-bit
 * quantisation alone (docs/fit.md). A looser stop leaves noise-free fits
 * short of the float32 precision of their signals (tests/test_fit.c). */
#define BRENT_TOL 1e-6
#define BRENT_STOP 1e-6

/* Brent's method (zeroin) on g(u) = d chi2 / du with u = ln t, bracketed by
 * g(lo) < 0 < g(hi). In ln t the derivative is close to linear over a grid
 * cell, so interpolation steps are accepted from the start; the first one
 * goes to u_first when that lies inside the bracket (hermite_root).
 * Written as a state that brent_next() advances to the next point and
 * brent_eval() evaluates there: a thread runs the searches of two pixels
 * side by side (brent_pair), and their evaluations, each one dependent
 * chain (exponentials, sums, the 2x2 solve, the next step), overlap in
 * the processor. Each pixel's operations are those of its search alone:
 * the results do not depend on the pairing. */
struct brent_state {
	double a, b, c, fa, fb, fc, d, e, t, u_first;
	double SS, SA, AA;
	int iter, have;
	struct fk_solution sol;
};

FK_INLINE void brent_begin(struct brent_state *st, double SS, double SA, double AA, double lo,
			   double ulo, double glo, double hi, double uhi, double ghi, double u_first,
			   const struct fk_solution *best)
{
	st->a = ulo;
	st->b = uhi;
	st->fa = glo * lo;
	st->fb = ghi * hi;
	st->t = hi;
	st->c = st->a;
	st->fc = st->fa;
	st->d = st->e = st->b - st->a;
	st->u_first = u_first;
	st->SS = SS;
	st->SA = SA;
	st->AA = AA;
	st->iter = 0;
	st->have = 0;
	st->sol = *best;
}

/* One step of the search: 1 with the next point to evaluate in st->t,
 * 0 when the search has ended. */
FK_INLINE int brent_next(struct brent_state *st)
{
	double a = st->a, b = st->b, c = st->c, fa = st->fa, fb = st->fb, fc = st->fc;
	double d = st->d, e = st->e, m, p, q, r, s2;
	const double tol = BRENT_TOL;
	int interp = 0;

	if (st->iter >= 60)
		return 0;
	if ((fb > 0) == (fc > 0)) {
		c = a;
		fc = fa;
		d = e = b - a;
	}
	if (fabs(fc) < fabs(fb)) {
		a = b;
		b = c;
		c = a;
		fa = fb;
		fb = fc;
		fc = fa;
		st->have = 0;
	}
	st->a = a;
	st->b = b;
	st->c = c;
	st->fa = fa;
	st->fb = fb;
	st->fc = fc;
	m = 0.5 * (c - b);
	if (fabs(m) <= tol || fb == 0)
		return 0;
	if (st->iter == 0 && st->u_first > (b < c ? b : c) && st->u_first < (b < c ? c : b)) {
		e = d;
		d = st->u_first - b;
	} else if (fabs(e) >= tol && fabs(fa) > fabs(fb)) {
		s2 = fb / fa;
		if (a == c) {
			p = 2 * m * s2;
			q = 1 - s2;
		} else {
			q = fa / fc;
			r = fb / fc;
			p = s2 * (2 * m * q * (q - r) - (b - a) * (r - 1));
			q = (q - 1) * (r - 1) * (s2 - 1);
		}
		if (p > 0)
			q = -q;
		else
			p = -p;
		/* (fmin() is a call here: without -ffinite-math it must handle NaN.) */
		if (2 * p < 3 * m * q - fabs(tol * q) && 2 * p < fabs(e * q)) {
			e = d;
			d = p / q;
			interp = 1;
		} else {
			d = m;
			e = d;
		}
	} else {
		d = m;
		e = d;
	}
	st->d = d;
	st->e = e;
	/* An accepted interpolation step this small from the point just
	 * evaluated: that point is the root to about the step. */
	if (interp && st->have && fabs(d) < BRENT_STOP)
		return 0;
	st->a = b;
	st->fa = fb;
	st->b = b + (fabs(d) > tol ? d : (m > 0 ? tol : -tol));
	st->t = exp(st->b);
	st->iter++;
	return 1;
}

/* The solution at st->t from its sums. */
FK_INLINE void brent_take(struct brent_state *st, const struct fk_sums *sums)
{
	fk_nnls2(st->SS, st->SA, st->AA, sums, &st->sol);
	st->fb = st->sol.dchi2_dt * st->t;
	st->have = 1;
}

/* The evaluation at st->t, in s->ek and st->sol. */
FK_INLINE void brent_eval(int n, struct scratch *s, struct brent_state *st)
{
	struct fk_sums sums;
	fk_exp_accumulate(n, s->A, s->B, s->a, s->w, s->S, st->t, s->ek, &sums);
	brent_take(st, &sums);
}

/* The root: its t and solution (*best); s->ek holds e at that t. */
FK_INLINE double brent_end(int n, struct scratch *s, struct brent_state *st,
			   struct fk_solution *best)
{
	if (!st->have) {
		st->t = exp(st->b);
		eval_t(n, s, st->t, st->SS, st->SA, st->AA, s->ek, &st->sol);
	}
	*best = st->sol;
	return st->t;          /* exp(b): b has not moved since t was computed */
}

FK_INLINE void brent_run(int n, struct scratch *s, struct brent_state *st)
{
	while (brent_next(st))
		brent_eval(n, s, st);
}

/* brent_eval of two searches in one pass over the lights: the two
 * pixels' exponentials and sums interleave instruction by instruction,
 * each with the operations of its own evaluation. */
FK_INLINE void brent_eval2(int n, struct scratch *s0, struct brent_state *b0, struct scratch *s1,
			   struct brent_state *b1)
{
	struct fk_vsums v0 = { .AE = { 0 } }, v1 = { .AE = { 0 } };
	struct fk_sums r0, r1;
	for (int j = 0; j < n; j += FK_LANES) {
		fk_exp_accumulate_step(&v0, s0->A, s0->B, s0->a, s0->w, s0->S, b0->t, s0->ek, j);
		fk_exp_accumulate_step(&v1, s1->A, s1->B, s1->a, s1->w, s1->S, b1->t, s1->ek, j);
	}
	fk_vsums_reduce(&v0, &r0);
	fk_vsums_reduce(&v1, &r1);
	brent_take(b0, &r0);
	brent_take(b1, &r1);
}

/* Two searches side by side, each in its own scratch. */
FK_INLINE void brent_pair(int n, struct scratch *s0, struct brent_state *b0, struct scratch *s1,
			  struct brent_state *b1)
{
	int go0 = brent_next(b0), go1 = brent_next(b1);
	while (go0 && go1) {
		brent_eval2(n, s0, b0, s1, b1);
		go0 = brent_next(b0);
		go1 = brent_next(b1);
	}
	if (go0) {
		brent_eval(n, s0, b0);
		brent_run(n, s0, b0);
	}
	if (go1) {
		brent_eval(n, s1, b1);
		brent_run(n, s1, b1);
	}
}

/* Golden-section minimisation of chi2 in [lo, hi] (log t), used only when
 * the derivative does not bracket a root (non-convex bracket). */
FK_INLINE double golden_min(int n, struct scratch *s, double SS, double SA, double AA,
			    double lo, double hi, struct fk_solution *best)
{
	const double gr = 0.6180339887498949;
	double ulo = log(lo), uhi = log(hi);
	double u1 = uhi - gr * (uhi - ulo), u2 = ulo + gr * (uhi - ulo);
	struct fk_solution s1, s2;
	eval_t(n, s, exp(u1), SS, SA, AA, s->ek, &s1);
	eval_t(n, s, exp(u2), SS, SA, AA, s->ek, &s2);
	for (int i = 0; i < 60 && uhi - ulo > 1e-12; i++) {
		if (s1.chi2 <= s2.chi2) {
			uhi = u2;
			u2 = u1;
			s2 = s1;
			u1 = uhi - gr * (uhi - ulo);
			eval_t(n, s, exp(u1), SS, SA, AA, s->ek, &s1);
		} else {
			ulo = u1;
			u1 = u2;
			s1 = s2;
			u2 = ulo + gr * (uhi - ulo);
			eval_t(n, s, exp(u2), SS, SA, AA, s->ek, &s2);
		}
	}
	if (s1.chi2 <= s2.chi2) {
		*best = s1;
		return exp(u1);
	}
	*best = s2;
	return exp(u2);
}

/* The next grid point, e = ep^2 (squaring halves sigma^2; tiny values go
 * to 0 before they can become denormal), and its chi^2 sums in the same
 * pass. */
FK_INLINE void grid_square_chi(int n, const struct scratch *s, const double *restrict ep,
			       double *restrict e, fk_vd *vAE, fk_vd *vEE, fk_vd *vSE)
{
	const fk_vd tiny = fk_splat(1e-200);
	fk_vd AE = { 0 }, EE = { 0 }, SE = { 0 };
	for (int j = 0; j < n; j += FK_LANES) {
		fk_vd e2 = fk_load(ep + j) * fk_load(ep + j);
		e2 = fk_select(fk_ge(e2, tiny), e2, tiny - tiny);
		fk_store(e + j, e2);
		fk_chi_add(&AE, &EE, &SE, fk_load(s->A + j), fk_load(s->B + j), fk_load(s->w + j),
			   fk_load(s->S + j), e2);
	}
	*vAE = AE;
	*vEE = EE;
	*vSE = SE;
}

/* The full solution, with the derivative, at grid point k (its e stored
 * by the grid). */
FK_INLINE void grid_solution(int n, const struct scratch *s, double SS, double SA, double AA,
			     int k, struct fk_solution *sol)
{
	struct fk_sums sums;
	fk_accumulate(n, s->A, s->B, s->a, s->w, s->S, s->gridE + (size_t)k * s->stride, &sums);
	fk_nnls2(SS, SA, AA, &sums, sol);
}

/* A search's solution, never worse than the grid point (sol_k at t_k);
 * ends_on_t: s->ek holds e at t. */
FK_INLINE void planar_result_set(struct planar_result *out, double t, const struct fk_solution *best,
				 int ends_on_t, const struct fk_solution *sol_k, double t_k)
{
	out->ek_valid = ends_on_t;
	if (best->chi2 > sol_k->chi2) {
		/* Never worse than the grid point. */
		best = sol_k;
		t = t_k;
		out->ek_valid = 0;
	}
	out->t = t;
	out->kd = best->kd;
	out->q = best->q;
	out->chi2 = best->chi2;
}

/* A Brent search in flight: the grid point it must improve on. */
struct planar_search {
	struct brent_state bs;
	struct fk_solution at_k;
	double t_k;
};

/* The search in t up to its Brent part: 1 when that is pending in ps
 * (solve_planar_end finishes it), 0 when *out is complete (a bound, or
 * the golden section of a derivative that brackets no root). */
FK_INLINE int solve_planar_begin(const struct fit_job *job, struct scratch *s,
				 struct planar_result *out, struct planar_search *ps)
{
	const int n = job->L.n;
	double SS = 0, SA = 0, AA = 0;
	struct fk_solution sol[MAX_GRID];
	const double *restrict w = s->w, *restrict S = s->S, *restrict A = s->A;
	int kbest = 0;

	sol[0] = (struct fk_solution){ 0 }; /* n_grid >= 2 always; for the compiler */

	{
		double d[3];
		fk_diffuse_sums(n, A, w, S, d);
		SS = d[0];
		SA = d[1];
		AA = d[2];
		out->chi2_diffuse = diffuse_chi2_of(d);
	}
	/* Grid: one exp per sample at t_min, then squaring. Only chi2 is
	 * needed to rank the grid points; the derivative sums are computed
	 * afterwards at the best point and the neighbour of the bracket, from
	 * the stored e. */
	const double *restrict a = s->a;
	const size_t stride = s->stride;
	fk_exp_all(n, a, job->grid_t[0], s->gridE);
	double chi[MAX_GRID] __attribute__((aligned(32)));
	for (int k0 = 0; k0 < job->n_grid; k0 += 4) {
		fk_vd vAE[4] = { { 0 } }, vEE[4] = { { 0 } }, vSE[4] = { { 0 } };
		for (int k = k0; k < k0 + 4 && k < job->n_grid; k++) {
			double *restrict e = s->gridE + (size_t)k * stride;
			/* t_max, the last point, is a doubling only when the range is
			 * a power of 2; else it gets its own exponentials. */
			int own_exp = k == 0 || (k == job->n_grid - 1 &&
						 job->grid_t[k] != job->grid_t[k - 1] * 2.0);
			if (!own_exp) {
				grid_square_chi(n, s, e - stride, e, &vAE[k - k0], &vEE[k - k0],
						&vSE[k - k0]);
				continue;
			}
			if (k > 0)
				fk_exp_all(n, a, job->grid_t[k], e);
			fk_accumulate_chi_v(n, s->A, s->B, s->w, s->S, e, &vAE[k - k0], &vEE[k - k0],
					    &vSE[k - k0]);
		}
		/* The grid points' chi^2, four at a time (lanes past the grid unused). */
		fk_v4d c4 = fk_nnls2_chi2_4(SS, SA, AA, fk_hsum4(vAE[0], vAE[1], vAE[2], vAE[3]),
					    fk_hsum4(vEE[0], vEE[1], vEE[2], vEE[3]),
					    fk_hsum4(vSE[0], vSE[1], vSE[2], vSE[3]));
		*(fk_v4d *)__builtin_assume_aligned(chi + k0, 32) = c4;
	}
	for (int k = 1; k < job->n_grid; k++)
		if (chi[k] < chi[kbest])
			kbest = k;
	grid_solution(n, s, SS, SA, AA, kbest, &sol[kbest]);

	int k = kbest, last = job->n_grid - 1;
	out->at_bound = 0;
	out->ek_valid = 0;
	if (k == 0 && sol[0].dchi2_dt >= 0) {
		out->at_bound = -1;
		out->t = job->grid_t[0];
		out->kd = sol[0].kd;
		out->q = sol[0].q;
		out->chi2 = sol[0].chi2;
		return 0;
	}
	if (k == last && sol[last].dchi2_dt <= 0) {
		out->at_bound = 1;
		out->t = job->grid_t[last];
		out->kd = sol[last].kd;
		out->q = sol[last].q;
		out->chi2 = sol[last].chi2;
		return 0;
	}
	/* Bracket the root of d chi2/dt around the grid minimum: the neighbour
	 * on the side the derivative points to (the only one solved). */
	int lo = k, hi = k;
	if (sol[k].dchi2_dt < 0)
		hi = k + 1;
	else
		lo = k - 1;
	grid_solution(n, s, SS, SA, AA, lo == k ? hi : lo, &sol[lo == k ? hi : lo]);
	if (sol[lo].dchi2_dt < 0 && sol[hi].dchi2_dt > 0) {
		double u0 = job->grid_u[lo], u1 = job->grid_u[hi];
		double u_first = hermite_root(u0, sol[lo].dchi2_dt * job->grid_t[lo], sol[lo].chi2,
					      u1, sol[hi].dchi2_dt * job->grid_t[hi], sol[hi].chi2);
		brent_begin(&ps->bs, SS, SA, AA, job->grid_t[lo], u0, sol[lo].dchi2_dt,
			    job->grid_t[hi], u1, sol[hi].dchi2_dt, u_first, &sol[k]);
		ps->at_k = sol[k];
		ps->t_k = job->grid_t[k];
		return 1;
	}
	struct fk_solution best = sol[k];
	double t = golden_min(n, s, SS, SA, AA, job->grid_t[k > 0 ? k - 1 : 0],
			      job->grid_t[k < last ? k + 1 : last], &best);
	planar_result_set(out, t, &best, 0, &sol[k], job->grid_t[k]);
	return 0;
}

/* The end of a search begun by solve_planar_begin, once its Brent search
 * has run (brent_run or brent_pair). */
FK_INLINE void solve_planar_end(int n, struct scratch *s, struct planar_search *ps,
				struct planar_result *out)
{
	struct fk_solution best;
	double t = brent_end(n, s, &ps->bs, &best);
	planar_result_set(out, t, &best, 1, &ps->at_k, ps->t_k);   /* its last evaluation is at t */
}

FK_INLINE double residual_rel(int n, const struct scratch *s, double kd, double q)
{
	fk_vd ss = { 0 }, sum = { 0 }, cnt = { 0 };
	const fk_vd zero = { 0 }, one = fk_splat(1.0);
	for (int j = 0; j < n; j += FK_LANES) {
		fk_vd used = (fk_vd)(fk_gt(fk_load(s->w + j), zero) & (fk_vi)one);
		fk_vd r = fk_load(s->S + j) - kd * fk_load(s->A + j) -
			   q * fk_load(s->B + j) * fk_load(s->ek + j);
		ss += used * r * r;
		sum += used * fk_load(s->S + j);
		cnt += used;
	}
	double m = fk_hsum(cnt), tot = fk_hsum(sum);
	if (m == 0 || tot <= 0)
		return NAN;
	return sqrt(fk_hsum(ss) / m) / (tot / m);
}

/* ------------------------------------------------------------------ */
/* Which numbers a pixel gets (docs/fit.md, "Identifiability")          */

/* The peak specular prediction may exceed the brightest usable sample by
 * at most this factor: a brighter lobe is one no sample has seen. */
#define KS_PEAK_RATIO 16.0
/* A sample "near the peak" has alpha <= PEAK_ALPHA sigma (the lobe is at
 * least exp(-2) of its peak there); at least PEAK_SAMPLES are needed. */
#define PEAK_ALPHA 2.0
#define PEAK_SAMPLES 2

struct pixel_out {
	float sigma, sigma_err, kd, ks, residual, chi2_red;
	float normal[3];
	int status;                /* enum facet_pixel_status */
	int bound;                 /* -1 at sigma_max, +1 at sigma_min */
};

/* Brightest usable sample and largest lit specular basis of a pixel
 * (weights w, bases B of the current normal), FK_LANES lanes: a maximum does
 * not depend on the order. Pads (w = 0) count for nothing. */
FK_INLINE void peak_scales(int n, const struct scratch *s, const double *w, double *smax,
			   double *bmax)
{
	const fk_vd zero = { 0 };
	fk_vd va = zero, vb = zero;
	for (int j = 0; j < n; j += FK_LANES) {
		fk_vi used = fk_gt(fk_load(w + j), zero);
		fk_vd Sj = fk_select(used, fk_load(s->S + j), zero);
		fk_vd Bj = fk_select(used, fk_load(s->B + j), zero);
		va = fk_select(fk_gt(Sj, va), Sj, va);
		vb = fk_select(fk_gt(Bj, vb), Bj, vb);
	}
	double a = 0, b = 0;
	for (int l = 0; l < FK_LANES; l++) {
		a = va[l] > a ? va[l] : a;
		b = vb[l] > b ? vb[l] : b;
	}
	*smax = a;
	*bmax = b;
}

/* Usable, lit samples within PEAK_ALPHA sigma of the lobe's peak. */
FK_INLINE int peak_samples(int n, const struct scratch *s, const double *w, double t)
{
	const double amax = 0.5 * PEAK_ALPHA * PEAK_ALPHA / t;   /* a = alpha^2 / 2 */
	const fk_vd zero = { 0 };
	const fk_vd vamax = fk_splat(amax);
	fk_vi k = { 0 };
	for (int j = 0; j < n; j += FK_LANES)
		k -= fk_gt(fk_load(w + j), zero) & fk_gt(fk_load(s->B + j), zero) &
		     fk_le(fk_load(s->a + j), vamax);
	long long total = 0;
	for (int l = 0; l < FK_LANES; l++)
		total += k[l];
	return (int)total;
}

/* What the fit of one pixel determined. */
struct pixel_verdict {
	double chi2, chi2_diffuse;  /* full model; best with k_s = 0 */
	int dof;                    /* usable samples - free parameters */
	double q, t, sigma_err;     /* q = k_s c(sigma), t = 1/sigma^2 */
	int bound;                  /* -1 at sigma_max, +1 at sigma_min, 0 inside */
	int n_peak;                 /* samples near the peak */
	int structured;             /* structured_residual() */
	double second_lobe_f;       /* second_lobe_f() */
	double smax, bmax;          /* peak_scales() */
};

/* The rule of docs/fit.md, in this order: model mismatch (reduced chi^2
 * above the limit, residuals ordered along alpha, or a second, broader
 * lobe with F above max_second_lobe_f), no significant lobe (3 standard deviations: chi^2
 * must improve by 9, scaled by the reduced chi^2 when the data are
 * noisier than the weights say), sigma on a bound, lobe not sampled
 * (fewer than PEAK_SAMPLES near the peak, a peak brighter than
 * KS_PEAK_RATIO times the brightest sample, or a relative standard error
 * above the limit). */
FK_INLINE int sigma_verdict(const struct facet_fit_setup *st, const struct pixel_verdict *v,
			    double sigma)
{
	double chi2_red = v->dof > 0 ? v->chi2 / v->dof : 1.0;
	if ((v->dof > 0 && chi2_red > st->max_chi2_red) || v->structured ||
	    v->second_lobe_f > st->max_second_lobe_f)
		return FACET_PX_MISMATCH;
	if (!(v->q > 0) || v->chi2_diffuse - v->chi2 < 9.0 * fmax(1.0, chi2_red))
		return FACET_PX_NO_LOBE;
	if (v->bound)
		return FACET_PX_AT_BOUND;
	if (v->n_peak < PEAK_SAMPLES || !(v->q * v->bmax <= KS_PEAK_RATIO * v->smax))
		return FACET_PX_NOT_SAMPLED;
	if (!(v->sigma_err <= st->max_sigma_rel_err * sigma))
		return FACET_PX_NOT_SAMPLED;
	return FACET_PX_SIGMA_DEFINED;
}

/* chi^2 of the residuals S - kd A - q B e under the noise-only weights wn,
 * over the usable samples (w > 0): the gate of both tests of model
 * mismatch below, computed once for the two. e_j must be in s->ek. */
FK_INLINE double noise_chi2(int n, const struct scratch *s, const double *w, double kd, double q)
{
	const fk_vd zero = { 0 };
	fk_vd chi2n = { 0 };
	for (int j = 0; j < n; j += FK_LANES) {
		fk_vd r = fk_load(s->S + j) - kd * fk_load(s->A + j) -
			   q * fk_load(s->B + j) * fk_load(s->ek + j);
		fk_vd wn = fk_select(fk_gt(fk_load(w + j), zero), fk_load(s->wn + j), zero);
		chi2n += wn * r * r;
	}
	return fk_hsum(chi2n);
}

/* Model mismatch the chi^2 cannot see when the model-error floor
 * dominates the weights: residuals larger than the noise (reduced chi^2
 * under the noise-only weights, chi2n = noise_chi2(), above 2) that are
 * ordered along alpha (a Wald–Wolfowitz runs test of their signs, samples
 * sorted by alpha, finds fewer runs than chance at z < -3). A second,
 * broader lobe, or a lobe shape the model does not have, leaves exactly
 * that: a band of alpha where the data lie above the fit. Random errors
 * (per-light calibration, noise) do not. */
FK_INLINE int structured_residual(int n, const struct scratch *s, const double *w, double kd,
				  double q, int dof, double chi2n)
{
	int idx[FACET_FIT_MAX_LIGHTS], m = 0, npos = 0, runs = 1;
	double r[FACET_FIT_MAX_LIGHTS];
	if (dof <= 0 || !(chi2n > 2.0 * dof))
		return 0;
	for (int j = 0; j < n; j++) {
		if (!(w[j] > 0))
			continue;
		r[j] = s->S[j] - kd * s->A[j] - q * s->B[j] * s->ek[j];
		npos += r[j] > 0;
		idx[m++] = j;
	}
	if (m < 10)
		return 0;
	for (int i = 1; i < m; i++) {
		int v = idx[i], k = i - 1;
		while (k >= 0 && s->a[idx[k]] > s->a[v]) {
			idx[k + 1] = idx[k];
			k--;
		}
		idx[k + 1] = v;
	}
	for (int i = 1; i < m; i++)
		runs += (r[idx[i]] > 0) != (r[idx[i - 1]] > 0);
	int nneg = m - npos;
	if (npos == 0 || nneg == 0)
		return 1;
	double mu = 2.0 * npos * nneg / m + 1.0, var = (mu - 1) * (mu - 2) / (m - 1);
	return var > 0 && (runs - mu) / sqrt(var) < -3.0;
}

/* Lower triangle of a weighted 3x3 Gram matrix sum_j w c c^T, FK_LANES lanes
 * (the standard error of model/fit.c and second_lobe_f()). */
struct gram3 {
	fk_vd m00, m10, m11, m20, m21, m22;
};

FK_INLINE void gram3_add(struct gram3 *g, fk_vd w, fk_vd c0, fk_vd c1, fk_vd c2)
{
	g->m00 += w * c0 * c0;
	g->m10 += w * c1 * c0;
	g->m11 += w * c1 * c1;
	g->m20 += w * c2 * c0;
	g->m21 += w * c2 * c1;
	g->m22 += w * c2 * c2;
}

FK_INLINE void gram3_sum(const struct gram3 *g, double M[SPD_MAX][SPD_MAX])
{
	M[0][0] = fk_hsum(g->m00);
	M[1][0] = fk_hsum(g->m10);
	M[1][1] = fk_hsum(g->m11);
	M[2][0] = fk_hsum(g->m20);
	M[2][1] = fk_hsum(g->m21);
	M[2][2] = fk_hsum(g->m22);
}

/* Model mismatch the floor hides, second test: a second, broader lobe.
 * For each width 2^k sigma (k = 1..SECOND_LOBE_WIDTHS: 2 to 16 sigma) the
 * basis C_j = B_j exp(-a_j t / 4^k) is added to the linear model
 * k_d A_j + q B_j e_j at the fitted t and normal, both solved by
 * unconstrained weighted least squares, and the F statistic of the extra
 * term is formed:
 *   F = (chi2_1 - chi2_2) / (chi2_2 / (dof - 1)).
 * It is normalised by the scatter the residuals actually have, so random
 * misfit of any size (noise, per-light calibration errors) gives
 * F ~ chi^2(1), while a broad component, which a single lobe absorbs by
 * widening and by raising k_d, gives a large F. Returns the largest F
 * (0 when dof < 2, when the residuals are within the noise, or when no
 * system is positive definite). e_j must be exp(-a_j t) in s->ek, chi2n
 * noise_chi2(). */
#define SECOND_LOBE_WIDTHS 4
FK_INLINE double second_lobe_f(int n, const struct scratch *s, const double *w, double t,
				int dof, double chi2n)
{
	double eb[FACET_FIT_MAX_LIGHTS] __attribute__((aligned(64)));
	double best = 0;
	/* Only where the residuals exceed the noise (reduced chi^2 under the
	 * noise-only weights above 2, as structured_residual()): a structured
	 * misfit far below the noise changes nothing measurable. */
	if (dof < 2 || !(chi2n > 2.0 * dof))
		return 0;
	/* exp(-a t / 4^K), then raised to the 4th power for each narrower width. */
	fk_exp_all(n, s->a, t / (double)(1 << (2 * SECOND_LOBE_WIDTHS)), eb);
	for (int k = SECOND_LOBE_WIDTHS; k >= 1; k--) {
		struct gram3 g = { 0 };
		fk_vd b0 = { 0 }, b1 = { 0 }, b2 = { 0 }, ss = { 0 };
		for (int j = 0; j < n; j += FK_LANES) {
			fk_vd wj = fk_load(w + j), Sj = fk_load(s->S + j), Bj = fk_load(s->B + j);
			fk_vd c0 = fk_load(s->A + j), c1 = Bj * fk_load(s->ek + j), e4 = fk_load(eb + j);
			fk_vd c2 = Bj * e4, wS = wj * Sj;
			gram3_add(&g, wj, c0, c1, c2);
			b0 += wS * c0;
			b1 += wS * c1;
			b2 += wS * c2;
			ss += wS * Sj;
			e4 *= e4;
			fk_store(eb + j, e4 * e4);
		}
		double M[SPD_MAX][SPD_MAX];
		gram3_sum(&g, M);
		double b[3] = { fk_hsum(b0), fk_hsum(b1), fk_hsum(b2) }, x2[3], x1[2];
		if (spd_solve(3, M, b, x2) < 0 || spd_solve(2, M, b, x1) < 0)
			continue;
		double SS = fk_hsum(ss);
		double chi2_2 = SS - (b[0] * x2[0] + b[1] * x2[1] + b[2] * x2[2]);
		double chi2_1 = SS - (b[0] * x1[0] + b[1] * x1[1]);
		double f = chi2_2 > 0 ? (chi2_1 - chi2_2) * (dof - 1) / chi2_2 : 0;
		best = f > best ? f : best;
	}
	return best;
}

/* A double that is a finite float32, or NaN. */
FK_INLINE float finite_f32(double v)
{
	return fabs(v) <= 3.4028234663852886e38 ? (float)v : NAN;
}

/* Stores kd, residual, chi2 (fitted) and sigma, its error and ks (only
 * when sigma-defined); the status says which. A fitted value that does
 * not fit float32 makes the pixel unfitted: no map ever holds inf. */
FK_INLINE void pixel_finish(struct pixel_out *o, int status, double kd, double ks, double sigma,
			    double sigma_err, double residual, double chi2_red)
{
	o->kd = finite_f32(kd);
	o->residual = finite_f32(residual);
	o->chi2_red = finite_f32(chi2_red);
	if (isnan(o->kd) || isnan(o->residual) || isnan(o->chi2_red)) {
		/* No degree of freedom left (chi2 undefined), or a value beyond float32. */
		o->status = isnan(o->chi2_red) && !isnan(o->kd) ? FACET_PX_TOO_FEW : FACET_PX_BAD_NORMAL;
		o->kd = o->residual = o->chi2_red = NAN;
		o->normal[0] = o->normal[1] = o->normal[2] = NAN;
		return;
	}
	o->status = status;
	if (status != FACET_PX_SIGMA_DEFINED)
		return;
	o->sigma = finite_f32(sigma);
	o->sigma_err = finite_f32(sigma_err);
	o->ks = finite_f32(ks);
	if (isnan(o->sigma) || isnan(o->sigma_err) || isnan(o->ks)) {
		o->sigma = o->sigma_err = o->ks = NAN;
		o->status = FACET_PX_NOT_SAMPLED;
	}
}


/* The joint fit of normal, k_d, k_s and sigma of one pixel
 * (model/fit_normals.c); the scratch holds the light vectors and the
 * gathered samples (no bases: it computes those for its own normals). */
typedef void fit_normal_pixel_fn(const struct fit_job *job, struct scratch *s, struct pixel_in *px,
				 int n_usable, struct pixel_out *o);

/* One build of each per instruction-set level (FIT_ISA_NAME); the pixel
 * loop, fit_pixels_fn above, lives in model/fit_pixels.c. */
fit_normal_pixel_fn facet_fit_normal_pixel_default, facet_fit_normal_pixel_v3,
	facet_fit_normal_pixel_v4;
fit_pixels_fn facet_fit_pixels_default, facet_fit_pixels_v3, facet_fit_pixels_v4;

#endif
