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
#include "model/fit.h"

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

#include "model/fit_kernel.h"
#include "model/reflectance.h"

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
	double *gridE;            /* [MAX_GRID][stride]: e at each grid point */
	size_t stride;
	void *block;
};

struct fit_job {
	const struct facet_fit_setup *setup;
	const struct facet_signals *sig;
	struct facet_fit_maps *maps;
	struct light_soa L;
	double grid_t[MAX_GRID];
	int n_grid;
	/* Total exposure time (s) and frame count of each exposure mask of
	 * io/merge.h's used[] byte. */
	double mask_T[256];
	int mask_N[256];
	double t_min, t_max;
	atomic_size_t next_row;
	atomic_size_t done;
	atomic_int cancelled;
	atomic_int failed;
	size_t total;
	pthread_mutex_t count_lock;
	size_t counts[4];          /* fitted, at bound, no specular, too few samples */
	int *usable;               /* [n_lights], merged under count_lock */
};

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
	size_t total = stride * (12 + MAX_GRID);
	double *block = aligned_alloc(64, total * sizeof(double));
	double **arrays[] = { &s->A, &s->B, &s->a, &s->w, &s->S, &s->e,
			      &s->ek, &s->lx, &s->ly, &s->lz, &s->E, &s->F };
	if (!block)
		return -ENOMEM;
	memset(block, 0, total * sizeof(double));
	for (size_t i = 0; i < sizeof(arrays) / sizeof(arrays[0]); i++)
		*arrays[i] = block + i * stride;
	s->gridE = block + 12 * stride;
	s->stride = stride;
	s->block = block;
	return 0;
}

/* ------------------------------------------------------------------ */
/* Per-pixel sample preparation                                        */

struct pixel_in {
	double P[3], v[3], cam;
	double n[3];               /* surface normal used */
};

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

/* Fills A, B, a for normal n; samples with n.l <= 0 get A = B = 0 (and the
 * caller zeroes their weight: an unlit sample carries no information). */
FK_INLINE void model_bases(int nl_count, const struct pixel_in *px, double eta_n, double eta_k,
			   struct scratch *s)
{
	const double nx = px->n[0], ny = px->n[1], nz = px->n[2];
	const double vx = px->v[0], vy = px->v[1], vz = px->v[2];
	const double nv = nx * vx + ny * vy + nz * vz;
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
		double nl = nx * lx + ny * ly + nz * lz;
		double nh, vh, lh, g, F, alpha, lit, mn;
		hx *= hinv;
		hy *= hinv;
		hz *= hinv;
		nh = nx * hx + ny * hy + nz * hz;
		vh = vx * hx + vy * hy + vz * hz;
		lh = lx * hx + ly * hy + lz * hz;
		mn = nv < nl ? nv : nl;
		g = 2.0 * nh * mn / vh;
		g = g < 1.0 ? g : 1.0;
		g = g > 0.0 ? g : 0.0;
		lh = lh > 0.0 ? (lh < 1.0 ? lh : 1.0) : 0.0;
		F = fk_fresnel(lh, eta_n, eta_k);
		alpha = fk_acos(nh);
		a[j] = 0.5 * alpha * alpha;
		lit = nl > 0 ? 1.0 : 0.0;
		A[j] = lit * cam * Ej[j] * nl;
		B[j] = lit * cam_4nv * Ej[j] * F * g;
	}
}

/* Gathers S and the weights of one pixel. Returns the number of usable
 * samples (unsaturated, finite and, with require_lit, lit under the
 * current bases). */
FK_INLINE int gather_signal(const struct facet_signals *sig, size_t pix, struct scratch *s,
			    int require_lit, int *usable_flags, const double *mask_T, const int *mask_N)
{
	const int n = sig->n_lights;
	double *restrict T = s->ek, *restrict N = s->F;   /* free until the search */
	double *restrict Sj = s->S, *restrict w = s->w;
	const double *restrict A = s->A;
	int count = 0;

	/* Scalar part: strided loads from the light planes and the mask tables.
	 * An unusable sample gets T = 0, which zeroes its weight below. */
	for (int j = 0; j < n; j++) {
		size_t idx = (size_t)j * sig->npix + pix;
		uint8_t used = sig->used[idx];
		float S = sig->S[idx];
		int ok = used && isfinite(S) && (!require_lit || A[j] > 0);
		usable_flags[j] = ok;
		count += ok;
		Sj[j] = ok ? S : 0.0;
		T[j] = ok ? mask_T[used] : 0.0;
		N[j] = ok ? mask_N[used] : 0.0;
	}
	/* var(S) = (S T / g + N read_var) / T^2, with S floored at 0 so a
	 * negative (dark-subtracted) sample does not lower the variance;
	 * vectorised (one division per sample). Pads have T = 0 -> w = 0. */
	const double inv_g = 1.0 / sig->electrons_per_dn, rv = sig->read_var_dn2;
	const fk_v4d zero = { 0 };
	for (int j = 0; j < n; j += 4) {
		fk_v4d Tj = fk_load(T + j), S4 = fk_load(Sj + j);
		fk_v4d Sp = (fk_v4d)((__typeof__(zero < S4))(S4 > zero) & (__typeof__(zero < S4))S4);
		fk_v4d num = Tj * Tj, var_T2 = Sp * Tj * inv_g + fk_load(N + j) * rv;
		fk_v4d valid = (fk_v4d)((Tj > zero) & (var_T2 > zero));
		fk_v4d safe = (fk_v4d)(((__typeof__(zero < S4))valid & (__typeof__(zero < S4))var_T2) |
				       (~(__typeof__(zero < S4))valid & (__typeof__(zero < S4))(zero + 1.0)));
		fk_v4d wj = num / safe;
		*(fk_v4d *)__builtin_assume_aligned(w + j, 32) =
			(fk_v4d)((__typeof__(zero < S4))valid & (__typeof__(zero < S4))wj);
	}
	return count;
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
	fk_exp_all(n, s->a, t, e);
	fk_accumulate(n, s->A, s->B, s->a, s->w, s->S, e, &sums);
	fk_nnls2(SS, SA, AA, &sums, sol);
}

/* Brent's method (zeroin) on g(u) = d chi2 / du with u = ln t, bracketed by
 * g(lo) < 0 < g(hi). In ln t the derivative is close to linear over a grid
 * cell, so interpolation steps are accepted from the start. */
FK_INLINE double brent_root(int n, struct scratch *s, double SS, double SA, double AA,
			    double lo, double glo, double hi, double ghi, struct fk_solution *best)
{
	double a = log(lo), b = log(hi), fa = glo * lo, fb = ghi * hi;
	double c = a, fc = fa, d = b - a, e = d;
	struct fk_solution sol = *best;
	int have = 0;

	for (int iter = 0; iter < 60; iter++) {
		double tol, m, p, q, r, s2;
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
			have = 0;
		}
		tol = 1e-6;            /* in ln t: sigma to 5e-7 relative, 1000x below the best noise floor */
		m = 0.5 * (c - b);
		if (fabs(m) <= tol || fb == 0)
			break;
		if (fabs(e) >= tol && fabs(fa) > fabs(fb)) {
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
			if (2 * p < fmin(3 * m * q - fabs(tol * q), fabs(e * q))) {
				e = d;
				d = p / q;
			} else {
				d = m;
				e = d;
			}
		} else {
			d = m;
			e = d;
		}
		a = b;
		fa = fb;
		b += fabs(d) > tol ? d : (m > 0 ? tol : -tol);
		double t = exp(b);
		eval_t(n, s, t, SS, SA, AA, s->ek, &sol);
		fb = sol.dchi2_dt * t;
		have = 1;
		/* An interpolation step this small means superlinear convergence
		 * has located the root to about the step: stop rather than spend
		 * Brent's extra evaluations collapsing the bracket. */
		if (fabs(d) < 10 * tol)
			break;
	}
	if (!have)
		eval_t(n, s, exp(b), SS, SA, AA, s->ek, &sol);
	*best = sol;
	return exp(b);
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

FK_INLINE void solve_planar(const struct fit_job *job, struct scratch *s, struct planar_result *out)
{
	const int n = job->L.n;
	double SS = 0, SA = 0, AA = 0;
	struct fk_solution sol[MAX_GRID];
	const double *restrict w = s->w, *restrict S = s->S, *restrict A = s->A;
	int kbest = 0;

	sol[0] = (struct fk_solution){ 0 }; /* n_grid >= 2 always; for the compiler */

	{
		fk_v4d vSS = { 0 }, vSA = { 0 }, vAA = { 0 };
		for (int j = 0; j < n; j += 4) {
			fk_v4d wS = fk_load(w + j) * fk_load(S + j), Aj = fk_load(A + j);
			vSS += wS * fk_load(S + j);
			vSA += wS * Aj;
			vAA += fk_load(w + j) * Aj * Aj;
		}
		SS = fk_hsum(vSS);
		SA = fk_hsum(vSA);
		AA = fk_hsum(vAA);
	}
	out->chi2_diffuse = AA > 0 && SA > 0 ? SS - SA * SA / AA : SS;
	/* Grid: one exp per sample at t_min, then squaring. Only chi2 is
	 * needed to rank the grid points; the derivative sums are computed
	 * afterwards at the best point and its neighbours, from the stored e. */
	const double *restrict a = s->a;
	const size_t stride = s->stride;
	fk_exp_all(n, a, job->grid_t[0], s->gridE);
	for (int k = 0; k < job->n_grid; k++) {
		double *restrict e = s->gridE + (size_t)k * stride;
		struct fk_sums sums;
		if (k == job->n_grid - 1 && job->grid_t[k] != job->grid_t[k - 1] * 2.0) {
			fk_exp_all(n, a, job->grid_t[k], e);
		} else if (k > 0) {
			/* Squaring halves sigma^2; tiny values go to 0 before they
			 * can become denormal. */
			const double *restrict ep = e - stride;
			const fk_v4d tiny = { 1e-200, 1e-200, 1e-200, 1e-200 };
			for (int j = 0; j < n; j += 4) {
				fk_v4d e2 = fk_load(ep + j) * fk_load(ep + j);
				e2 = (fk_v4d)((__typeof__(tiny < e2))(e2 >= tiny) & (__typeof__(tiny < e2))e2);
				*(fk_v4d *)__builtin_assume_aligned(e + j, 32) = e2;
			}
		}
		fk_accumulate_chi(n, s->A, s->B, s->w, s->S, e, &sums);
		fk_nnls2(SS, SA, AA, &sums, &sol[k]);
		if (sol[k].chi2 < sol[kbest].chi2)
			kbest = k;
	}
	for (int k = kbest > 0 ? kbest - 1 : 0; k <= kbest + 1 && k < job->n_grid; k++) {
		struct fk_sums sums;
		fk_accumulate(n, s->A, s->B, s->a, s->w, s->S, s->gridE + (size_t)k * stride, &sums);
		fk_nnls2(SS, SA, AA, &sums, &sol[k]);
	}

	int k = kbest, last = job->n_grid - 1;
	out->at_bound = 0;
	out->ek_valid = 0;
	if (k == 0 && sol[0].dchi2_dt >= 0) {
		out->at_bound = -1;
		out->t = job->grid_t[0];
		out->kd = sol[0].kd;
		out->q = sol[0].q;
		out->chi2 = sol[0].chi2;
		return;
	}
	if (k == last && sol[last].dchi2_dt <= 0) {
		out->at_bound = 1;
		out->t = job->grid_t[last];
		out->kd = sol[last].kd;
		out->q = sol[last].q;
		out->chi2 = sol[last].chi2;
		return;
	}
	/* Bracket the root of d chi2/dt around the grid minimum. */
	int lo = k, hi = k;
	if (sol[k].dchi2_dt < 0)
		hi = k + 1;
	else
		lo = k - 1;
	struct fk_solution best = sol[k];
	double t;
	int ends_on_t = 0;
	if (sol[lo].dchi2_dt < 0 && sol[hi].dchi2_dt > 0) {
		t = brent_root(n, s, SS, SA, AA, job->grid_t[lo], sol[lo].dchi2_dt,
			       job->grid_t[hi], sol[hi].dchi2_dt, &best);
		ends_on_t = 1;     /* its last evaluation is at t */
	} else {
		t = golden_min(n, s, SS, SA, AA, job->grid_t[k > 0 ? k - 1 : 0],
			       job->grid_t[k < last ? k + 1 : last], &best);
	}
	out->ek_valid = ends_on_t;
	if (best.chi2 > sol[k].chi2) {
		/* Never worse than the grid point. */
		best = sol[k];
		t = job->grid_t[k];
		out->ek_valid = 0;
	}
	out->t = t;
	out->kd = best.kd;
	out->q = best.q;
	out->chi2 = best.chi2;
}

/* ------------------------------------------------------------------ */
/* Standard error and residual                                          */

/* Covariance of (kd, ks, sigma) from the weighted Jacobian, scaled by the
 * reduced chi-square (the noise model's absolute scale — electrons per DN —
 * is rarely known exactly). Parameters at their bound (kd = 0) are held. */
FK_INLINE double sigma_std_error(int n, const struct scratch *s, double kd, double ks,
				 double sigma, double chi2, int n_usable)
{
	double c = facet_c_norm(sigma), dc = facet_c_norm_deriv(sigma);
	double M[3][3];
	int use_kd = kd > 0;
	fk_v4d m00 = { 0 }, m01 = { 0 }, m02 = { 0 }, m11 = { 0 }, m12 = { 0 }, m22 = { 0 };
	const double k2 = c * 2.0 / (sigma * sigma * sigma);
	for (int j = 0; j < n; j += 4) {
		fk_v4d Be = fk_load(s->B + j) * fk_load(s->ek + j), w = fk_load(s->w + j);
		fk_v4d J0 = fk_load(s->A + j), J1 = c * Be, J2 = ks * Be * (dc + k2 * fk_load(s->a + j));
		m00 += w * J0 * J0;
		m01 += w * J0 * J1;
		m02 += w * J0 * J2;
		m11 += w * J1 * J1;
		m12 += w * J1 * J2;
		m22 += w * J2 * J2;
	}
	M[0][0] = fk_hsum(m00);
	M[0][1] = M[1][0] = fk_hsum(m01);
	M[0][2] = M[2][0] = fk_hsum(m02);
	M[1][1] = fk_hsum(m11);
	M[1][2] = M[2][1] = fk_hsum(m12);
	M[2][2] = fk_hsum(m22);
	int dof = n_usable - (use_kd ? 3 : 2);
	double scale = dof > 0 ? chi2 / dof : NAN;
	double var;
	if (use_kd) {
		double a = M[0][0], b = M[0][1], cc = M[0][2], d = M[1][1], e = M[1][2], f = M[2][2];
		double det = a * (d * f - e * e) - b * (b * f - e * cc) + cc * (b * e - d * cc);
		var = det > 0 ? (a * d - b * b) / det : NAN;
	} else {
		double det = M[1][1] * M[2][2] - M[1][2] * M[1][2];
		var = det > 0 ? M[1][1] / det : NAN;
	}
	return var >= 0 ? sqrt(var * scale) : NAN;
}

FK_INLINE double residual_rel(int n, const struct scratch *s, double kd, double q)
{
	fk_v4d ss = { 0 }, sum = { 0 }, cnt = { 0 };
	const fk_v4d zero = { 0 }, one = { 1, 1, 1, 1 };
	for (int j = 0; j < n; j += 4) {
		fk_v4d used = (fk_v4d)((__typeof__(zero < one))(fk_load(s->w + j) > zero) &
				       (__typeof__(zero < one))one);
		fk_v4d r = fk_load(s->S + j) - kd * fk_load(s->A + j) -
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
/* Normals                                                              */

struct pixel_out {
	float sigma, sigma_err, kd, ks, residual;
	float normal[3];
	int fitted;
	int at_bound, no_specular, too_few;
};

#include "model/fit_normals.inc"

/* ------------------------------------------------------------------ */
/* Pixel loop                                                           */

FK_INLINE void pixel_not_fitted(struct pixel_out *o)
{
	o->sigma = o->sigma_err = o->kd = o->ks = o->residual = NAN;
	o->normal[0] = o->normal[1] = o->normal[2] = NAN;
	o->fitted = 0;
	o->at_bound = o->no_specular = o->too_few = 0;
}

FK_INLINE void fit_one_planar(const struct fit_job *job, struct scratch *s, int n_usable,
			      struct pixel_out *o)
{
	struct planar_result pr;
	solve_planar(job, s, &pr);
	/* e at the solution for the error and residual. */
	if (!pr.ek_valid)
		fk_exp_all(job->L.n, s->a, pr.t, s->ek);
	double sigma = 1.0 / sqrt(pr.t);
	double ks = pr.q / facet_c_norm(sigma);
	o->kd = (float)pr.kd;
	o->ks = (float)ks;
	o->residual = (float)residual_rel(job->L.n, s, pr.kd, pr.q);
	/* The specular lobe must be significant (3 standard deviations, with
	 * the noise scale taken from the data when it is worse than the
	 * model says); otherwise the roughness is undefined here and any
	 * value would be noise. */
	int dof = n_usable - 3;
	double chi2_red = dof > 0 ? pr.chi2 / dof : 1.0;
	if (pr.q <= 0 || pr.chi2_diffuse - pr.chi2 < 9.0 * fmax(1.0, chi2_red)) {
		/* No specular signal: roughness is undefined here. */
		o->sigma = o->sigma_err = NAN;
		o->fitted = 0;
		o->no_specular = 1;
		return;
	}
	o->at_bound = pr.at_bound != 0;
	o->sigma = (float)sigma;
	o->sigma_err = (float)sigma_std_error(job->L.n, s, pr.kd, ks, sigma, pr.chi2, n_usable);
	o->fitted = 1;
}

/* x86-64 only; not under TSan, whose instrumented ifunc resolver would run
 * before its runtime is up. */
#if defined(__x86_64__) && !defined(__SANITIZE_THREAD__)
__attribute__((target_clones("arch=x86-64-v3", "default")))
#endif
static void fit_rows(struct fit_job *job, struct scratch *s, size_t row0, size_t row1,
		     int *usable_acc, size_t counts[4])
{
	const struct facet_fit_setup *st = job->setup;
	const struct facet_signals *sig = job->sig;
	struct facet_fit_maps *maps = job->maps;
	const int n = job->L.n;
	int flags[FACET_MAX_LIGHTS];

	for (size_t y = row0; y < row1; y++) {
		for (size_t x = 0; x < (size_t)sig->width; x++) {
			size_t pix = y * (size_t)sig->width + x;
			struct pixel_out o;
			struct facet_pixel_geom g;
			struct pixel_in px;

			pixel_not_fitted(&o);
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
			model_bases(n, &px, st->eta_n, st->eta_k, s);
			int n_usable = gather_signal(sig, pix, s, !st->fit_normals, flags, job->mask_T, job->mask_N);
			for (int j = 0; j < n; j++)
				usable_acc[j] += flags[j];
			if (n_usable < st->min_samples) {
				counts[3]++;
				goto store;
			}
			if (st->fit_normals)
				fit_one_normal(job, s, &px, n_usable, &o);
			else
				fit_one_planar(job, s, n_usable, &o);
			counts[0] += o.fitted;
			counts[1] += o.at_bound;
			counts[2] += o.no_specular;
store:
			maps->sigma[pix] = o.sigma;
			maps->sigma_err[pix] = o.sigma_err;
			maps->kd[pix] = o.kd;
			maps->ks[pix] = o.ks;
			maps->residual[pix] = o.residual;
			if (maps->normal) {
				maps->normal[3 * pix + 0] = o.normal[0];
				maps->normal[3 * pix + 1] = o.normal[1];
				maps->normal[3 * pix + 2] = o.normal[2];
			}
		}
	}
}

static void *worker(void *arg)
{
	struct fit_job *job = arg;
	const struct facet_fit_setup *st = job->setup;
	struct scratch s;
	int *usable = calloc((size_t)job->L.n, sizeof(int));
	size_t counts[4] = { 0 };
	size_t rows = (size_t)job->sig->height;
	size_t rows_per_chunk = CHUNK_PIXELS / (size_t)job->sig->width + 1;

#if defined(__x86_64__)
	/* Flush denormals to zero in this thread: the model's tails never need them. */
	_mm_setcsr(_mm_getcsr() | 0x8040);
#endif
	if (!usable || scratch_init(&s, job->L.n) < 0) {
		free(usable);
		atomic_store(&job->failed, 1);
		return NULL;
	}
	for (;;) {
		size_t row0 = atomic_fetch_add(&job->next_row, rows_per_chunk);
		if (row0 >= rows || atomic_load(&job->cancelled))
			break;
		size_t row1 = row0 + rows_per_chunk < rows ? row0 + rows_per_chunk : rows;
		fit_rows(job, &s, row0, row1, usable, counts);
		size_t done = atomic_fetch_add(&job->done, (row1 - row0) * (size_t)job->sig->width) +
			      (row1 - row0) * (size_t)job->sig->width;
		if (st->progress && st->progress(done, job->total, st->user))
			atomic_store(&job->cancelled, 1);
	}
	pthread_mutex_lock(&job->count_lock);
	for (int i = 0; i < 4; i++)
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
	free(m->sigma);
	free(m->sigma_err);
	free(m->kd);
	free(m->ks);
	free(m->residual);
	free(m->normal);
	free(m->usable_per_light);
	free(m);
}

static struct facet_fit_maps *maps_new(int w, int h, int n_lights, bool normals)
{
	size_t npix = (size_t)w * (size_t)h;
	struct facet_fit_maps *m = calloc(1, sizeof(*m));
	if (!m)
		return NULL;
	m->width = w;
	m->height = h;
	m->sigma = malloc(npix * sizeof(float));
	m->sigma_err = malloc(npix * sizeof(float));
	m->kd = malloc(npix * sizeof(float));
	m->ks = malloc(npix * sizeof(float));
	m->residual = malloc(npix * sizeof(float));
	m->usable_per_light = calloc((size_t)n_lights, sizeof(int));
	if (normals)
		m->normal = malloc(3 * npix * sizeof(float));
	if (!m->sigma || !m->sigma_err || !m->kd || !m->ks || !m->residual ||
	    !m->usable_per_light || (normals && !m->normal)) {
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
	    sig->n_lights > FACET_MAX_LIGHTS || sig->width <= 0 || sig->height <= 0)
		return -EINVAL;
	if (!(setup->sigma_min > 0 && setup->sigma_min < setup->sigma_max))
		return -EINVAL;
	memset(&job, 0, sizeof(job));
	job.setup = setup;
	job.sig = sig;
	job.total = sig->npix;
	if (build_grid(&job) < 0)
		return -EINVAL;
	for (int m = 0; m < 256; m++) {
		double T = 0;
		for (int e = 0; e < sig->n_exposures && e < 8; e++)
			if (m & (1 << e))
				T += sig->exposure_s[e];
		job.mask_T[m] = T * sig->frames_per_exposure;
		job.mask_N[m] = __builtin_popcount((unsigned)m) * sig->frames_per_exposure;
	}
	if ((r = light_soa_init(&job.L, setup->lights, setup->n_lights)) < 0)
		return r;
	job.maps = maps_new(sig->width, sig->height, sig->n_lights, setup->fit_normals);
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
	job.maps->n_fitted = job.counts[0];
	job.maps->n_at_sigma_bound = job.counts[1];
	job.maps->n_no_specular = job.counts[2];
	job.maps->n_too_few = job.counts[3];
	job.maps->n_pixels = 0;
	for (size_t p = 0; p < sig->npix; p++)
		if (!setup->pixel_mask || setup->pixel_mask[p])
			job.maps->n_pixels++;
	*out = job.maps;
	return 0;
}

int facet_fit_setup_from_config(const struct facet_config *cfg, struct facet_fit_setup *setup)
{
	struct facet_light_model *lights;
	int r;

	memset(setup, 0, sizeof(*setup));
	r = facet_camera_from_config(&cfg->camera, &setup->cam);
	if (r < 0)
		return r;
	lights = calloc((size_t)(cfg->n_lights > 0 ? cfg->n_lights : 1), sizeof(*lights));
	if (!lights)
		return -ENOMEM;
	for (int j = 0; j < cfg->n_lights; j++)
		facet_light_from_config(&cfg->lights[j], &lights[j]);
	setup->lights = lights;
	setup->n_lights = cfg->n_lights;
	setup->eta_n = cfg->sample.refractive_index;
	setup->eta_k = cfg->sample.extinction;
	setup->sigma_min = cfg->fit.sigma_min_deg * FACET_DEG;
	setup->sigma_max = cfg->fit.sigma_max_deg * FACET_DEG;
	setup->min_samples = cfg->fit.min_samples;
	setup->fit_normals = cfg->fit.fit_normals;
	setup->threads = cfg->fit.threads;
	return 0;
}
