/* Inner kernels of the per-pixel fit, shared by model/fit.c and the
 * benchmark. Header-only so that each function is inlined into the
 * target-specific clones of the pixel loop (AVX2/FMA where the CPU has it).
 * Everything here works on structure-of-arrays scratch buffers of n lights;
 * unusable samples have weight 0 and contribute nothing, so the loops have
 * no branches and vectorise. */
#ifndef FACET_MODEL_FIT_KERNEL_H
#define FACET_MODEL_FIT_KERNEL_H

#include <math.h>
#include <stdint.h>
#include <string.h>
#if defined(__AVX512F__) || defined(__FMA__)
#include <immintrin.h>
#endif

#define FK_INLINE static inline __attribute__((always_inline))

/* These helpers are always inlined, so no 32-byte vector ever crosses a
 * call boundary: the Makefile's -Wno-psabi silences GCC's note about AVX
 * argument passing (a pragma cannot). */

/* Unpolarised Fresnel reflectance for incidence from air on n + ik at
 * cos(theta) = c, in real arithmetic (the a^2, b^2 form; valid for
 * dielectrics, k = 0, and conductors). The p term is multiplied through by
 * cos^2 so that grazing incidence has no tan() singularity. This is an
 * independent implementation from model/reflectance.c on purpose: the
 * round-trip tests compare the two. */
FK_INLINE double fk_fresnel(double c, double n, double k)
{
	double s2 = 1.0 - c * c;
	double t = n * n - k * k - s2;
	/* a^2 + b^2; for a dielectric (k = 0), sqrt(t^2) = |t| exactly in
	 * binary floating point, without the square root */
	double root = k == 0 ? fabs(t) : sqrt(t * t + 4.0 * n * n * k * k);
	double a2 = 0.5 * (root + t);
	double a = sqrt(a2 > 0.0 ? a2 : 0.0);   /* a2 < 0 only by rounding */
	double rs_num = root - 2.0 * a * c + c * c;
	double rs_den = root + 2.0 * a * c + c * c;
	double rs = rs_num / rs_den;
	double rp_num = root * c * c - 2.0 * a * s2 * c + s2 * s2;
	double rp_den = root * c * c + 2.0 * a * s2 * c + s2 * s2;
	double rp = rs * rp_num / rp_den;
	return 0.5 * (rs + rp);
}

/* acos(x) for x in [-1, 1] without a call: asin on [0, 0.5] after the
 * usual reductions (acos x = 2 asin sqrt((1-x)/2) for x >= 0.5, pi/2 -
 * asin x in between), by fdlibm's rational approximation (asin z =
 * z + z R(z^2), R = P5/Q4): two short Horner chains and one division,
 * about a third of the latency of a 24-term series of the same accuracy.
 * |error| < 6e-16 rad, and relative near x = 1 (tests/test_fit.c). */
FK_INLINE double fk_acos_rat(double x)
{
	double ax = x < 0 ? -x : x;
	double big = ax >= 0.5 ? 1.0 : 0.0;
	double zz = 0.5 * (1.0 - ax);
	double z = big != 0.0 ? sqrt(zz > 0 ? zz : 0.0) : ax;
	double z2 = big != 0.0 ? zz : ax * ax;
	double p = z2 * (1.66666666666666657415e-01 +
		   z2 * (-3.25565818622400915405e-01 +
		   z2 * (2.01212532134862925881e-01 +
		   z2 * (-4.00555345006794114027e-02 +
		   z2 * (7.91534994289814532176e-04 +
		   z2 * 3.47933107596021167570e-05)))));
	double q = 1.0 + z2 * (-2.40339491173441421878e+00 +
			 z2 * (2.02094576023350569471e+00 +
			 z2 * (-6.88283971605453293030e-01 +
			 z2 * 7.70381505559019352791e-02)));
	double as = z + z * (p / q);               /* asin(z) */
	double r_big = 2.0 * as;                   /* acos(ax), ax >= 0.5 */
	double r_mid = 1.5707963267948966 - as;    /* acos(ax), ax < 0.5 */
	double r = big != 0.0 ? r_big : r_mid;
	return x < 0 ? 3.141592653589793 - r : r;
}

/* Sums over samples for one value of t = 1/sigma^2, with E_j = B_j e_j:
 *   AE = sum w A E, EE = sum w E^2, SE = sum w S E,
 *   aAE = sum w a A E, aEE = sum w a E^2, aSE = sum w a S E
 * (a = alpha^2 / 2). The a-weighted sums give the derivative of the
 * reduced objective with respect to t. */
struct fk_sums {
	double AE, EE, SE, aAE, aEE, aSE;
};

/* FK_LANES lanes of partial sums, written with GCC vector extensions:
 * without -ffast-math the compiler may not reorder a scalar floating-point
 * reduction, so it would never vectorise one. Eight lanes where the build
 * has AVX-512 (one register; AMD Zen 5 executes it at full width, so a
 * step over 40 lights is 5 vector iterations instead of 10: a root-search
 * evaluation takes 50 ns instead of 88), four elsewhere (AVX2, SSE2,
 * NEON: GCC 12 keeps a vector wider than the machine's in memory, which
 * made the AVX2 fit 1.8x slower). The lane count sets the order in which
 * the sums are added, so an AVX-512 build and the others differ in the
 * last bits (docs/fit.md); builds with the same lane count and fusing
 * (fk_fma) give the same bits. The arrays are padded to a multiple of 8 with zero weights (see
 * scratch_init); loads and stores do not assume more than 8-byte
 * alignment. */
#ifdef __AVX512F__
#define FK_LANES 8
#else
#define FK_LANES 4
#endif
typedef double fk_vd __attribute__((vector_size(8 * FK_LANES)));
typedef long long fk_vi __attribute__((vector_size(8 * FK_LANES)));
typedef double fk_vd_u __attribute__((vector_size(8 * FK_LANES), aligned(8)));
typedef long long fk_vi_u __attribute__((vector_size(8 * FK_LANES), aligned(8)));
typedef float fk_vf __attribute__((vector_size(4 * FK_LANES)));
typedef unsigned char fk_vb __attribute__((vector_size(FK_LANES)));

/* Four values side by side: the grid's four points at a time. */
typedef double fk_v4d __attribute__((vector_size(32)));
typedef long long fk_v4i __attribute__((vector_size(32)));

/* n rounded up to whole vectors. */
#define FK_ROUND(n) (((n) + FK_LANES - 1) & ~(FK_LANES - 1))

/* Four lanes of v: the upper half added to the lower one where there are
 * eight, the first step of every horizontal sum, so that they all add in
 * the same order. */
FK_INLINE fk_v4d fk_fold(fk_vd v)
{
#if FK_LANES == 8
	return __builtin_shufflevector(v, v, 0, 1, 2, 3) + __builtin_shufflevector(v, v, 4, 5, 6, 7);
#else
	return v;
#endif
}

FK_INLINE double fk_hsum(fk_vd v)
{
	fk_v4d h = fk_fold(v);
	return (h[0] + h[1]) + (h[2] + h[3]);
}

FK_INLINE fk_vd fk_load(const double *p)
{
	return *(const fk_vd_u *)p;
}

FK_INLINE void fk_store(double *p, fk_vd v)
{
	*(fk_vd_u *)p = v;
}

FK_INLINE fk_vi fk_load_i(const long long *p)
{
	return *(const fk_vi_u *)p;
}

FK_INLINE void fk_store_i(long long *p, fk_vi v)
{
	*(fk_vi_u *)p = v;
}

/* a b + c lane by lane, rounded once (IEEE fused multiply-add) where the
 * build has the instruction: AVX-512, AVX2's FMA, aarch64 (and any target
 * where GCC defines __FP_FAST_FMA), so that those builds compute the same
 * fused operations and their results depend only on the lane count
 * (docs/fit.md). The x86 baseline build, for CPUs without FMA, multiplies
 * and adds: there fma() is a library call per lane, and the fit took 2.1x
 * as long; its results differ from the fused builds' in the last bits.
 * Used where the fit's hot loops multiply and add; nowhere else is
 * anything contracted (-ffp-contract=off). */
FK_INLINE fk_vd fk_fma(fk_vd a, fk_vd b, fk_vd c)
{
#if FK_LANES == 8
	return (fk_vd)_mm512_fmadd_pd((__m512d)a, (__m512d)b, (__m512d)c);
#elif defined(__FMA__)
	return (fk_vd)_mm256_fmadd_pd((__m256d)a, (__m256d)b, (__m256d)c);
#elif defined(__FP_FAST_FMA)
	fk_vd r;
	for (int l = 0; l < FK_LANES; l++)
		r[l] = __builtin_fma(a[l], b[l], c[l]);
	return r;
#else
	return a * b + c;
#endif
}

/* Lane-wise a > b, a >= b, a < b, a <= b as masks (all bits set where
 * true). An AVX-512 build makes each one comparison into a mask register;
 * GCC's target_clones would not (it lowers the vector operations for the
 * baseline target first, and an 8-lane comparison then runs as scalar
 * code in every clone): hence one build of the per-pixel files per
 * instruction-set level (model/fit_internal.h). */
FK_INLINE fk_vi fk_gt(fk_vd a, fk_vd b)
{
	return a > b;
}

FK_INLINE fk_vi fk_ge(fk_vd a, fk_vd b)
{
	return a >= b;
}

FK_INLINE fk_vi fk_lt(fk_vd a, fk_vd b)
{
	return a < b;
}

FK_INLINE fk_vi fk_le(fk_vd a, fk_vd b)
{
	return a <= b;
}

/* v with every lane x. */
FK_INLINE fk_vd fk_splat(double x)
{
	return (fk_vd){ 0 } + x;
}

/* exp(x) for x <= 0 on every lane, relative error < 1e-15 (4.4e-16 at
 * most against expl, tests/test_fit.c); exp(x) = 0 below -300 so no
 * denormal ever reaches the accumulations (they would cost ~100 cycles
 * each on x86). Range reduction x = k ln2 + r with the round-to-integer
 * shift trick, then on |r| <= ln2/2 exp(r) = 1 + (r + r^2 Q(r)) with Q the
 * degree-8 polynomial that minimises the relative error of the whole
 * (Remez: 2.9e-16, against 1.6e-16 for the degree-12 Taylor series it
 * replaces), evaluated by Estrin's scheme: four independent pairs, so the
 * dependent chain is 5 multiply-adds instead of 10 (a fit step's 40
 * exponentials take ~25% less time), each one fused (fk_fma), as is the
 * reduction r = x - k ln2 in two parts. 2^k is built in the exponent bits.
 * Vector extensions make it FK_LANES wide. */

FK_INLINE fk_vd fk_exp_neg(fk_vd x)
{
	const fk_vd shift = fk_splat(0x1.8p52);
	const fk_vd lo = fk_splat(-300.0);
	fk_vi below = fk_lt(x, lo);
	fk_vd xc = (fk_vd)((below & (fk_vi)lo) | (~below & (fk_vi)x));
	fk_vd kd = fk_fma(xc, fk_splat(1.4426950408889634), shift);
	fk_vd k = kd - shift;
	fk_vd r = fk_fma(-k, fk_splat(0x1.62e42fefa3800p-1), xc);
	r = fk_fma(-k, fk_splat(0x1.ef35793c76730p-45), r);
	fk_vd r2 = r * r, r4 = r2 * r2;
	fk_vd q01 = fk_fma(r, fk_splat(0.16666666666611554), fk_splat(0.49999999999998324));
	fk_vd q23 = fk_fma(r, fk_splat(0.0083333333708700674), fk_splat(0.041666666668136447));
	fk_vd q45 = fk_fma(r, fk_splat(0.00019841185236264331), fk_splat(0.0013888888516236323));
	fk_vd q67 = fk_fma(r, fk_splat(2.7634990756978247e-06), fk_splat(2.480193170810392e-05));
	fk_vd q = fk_fma(r4, fk_fma(r4, fk_splat(2.7476800484095515e-07), fk_fma(r2, q67, q45)),
			 fk_fma(r2, q23, q01));
	fk_vd p = 1.0 + fk_fma(r2, q, r);
	fk_vi sbits = ((fk_vi)kd + 1023) << 52;
	fk_vd res = p * (fk_vd)sbits;
	return (fk_vd)(~below & (fk_vi)res);
}

/* e[j] = exp(-a[j] t) over the padded length (pads have a = 0, e = 1,
 * and weight 0, so they add nothing). */
FK_INLINE void fk_exp_all(int n, const double *restrict a, double t, double *restrict e)
{
	for (int j = 0; j < n; j += FK_LANES)
		fk_store(e + j, fk_exp_neg(-fk_load(a + j) * t));
}

/* FK_LANES-lane partial sums of struct fk_sums, one block of FK_LANES samples at
 * a time: the step shared by the loops below, so that a loop computing e
 * on the way (fk_exp_accumulate) performs the same operations. */
struct fk_vsums {
	fk_vd AE, EE, SE, aAE, aEE, aSE;
};

FK_INLINE void fk_vsums_add(struct fk_vsums *v, fk_vd A, fk_vd B, fk_vd a, fk_vd w,
			    fk_vd S, fk_vd e)
{
	fk_vd E = B * e;
	fk_vd wE = w * E;
	fk_vd wAE = wE * A, wEE = wE * E, wSE = wE * S;
	v->AE += wAE;
	v->EE += wEE;
	v->SE += wSE;
	v->aAE = fk_fma(a, wAE, v->aAE);
	v->aEE = fk_fma(a, wEE, v->aEE);
	v->aSE = fk_fma(a, wSE, v->aSE);
}

FK_INLINE void fk_vsums_reduce(const struct fk_vsums *v, struct fk_sums *out)
{
	out->AE = fk_hsum(v->AE);
	out->EE = fk_hsum(v->EE);
	out->SE = fk_hsum(v->SE);
	out->aAE = fk_hsum(v->aAE);
	out->aEE = fk_hsum(v->aEE);
	out->aSE = fk_hsum(v->aSE);
}

FK_INLINE void fk_accumulate(int n, const double *restrict A, const double *restrict B,
			     const double *restrict a, const double *restrict w,
			     const double *restrict S, const double *restrict e,
			     struct fk_sums *out)
{
	struct fk_vsums v = { .AE = { 0 } };   /* all zero */
	for (int j = 0; j < n; j += FK_LANES)
		fk_vsums_add(&v, fk_load(A + j), fk_load(B + j), fk_load(a + j), fk_load(w + j),
			     fk_load(S + j), fk_load(e + j));
	fk_vsums_reduce(&v, out);
}

/* One block of fk_exp_accumulate: samples j..j+FK_LANES-1 (brent_eval2
 * interleaves two pixels' blocks). */
FK_INLINE void fk_exp_accumulate_step(struct fk_vsums *v, const double *A, const double *B,
				      const double *a, const double *w, const double *S, double t,
				      double *e, int j)
{
	fk_vd aj = fk_load(a + j), ej = fk_exp_neg(-aj * t);
	fk_store(e + j, ej);
	fk_vsums_add(v, fk_load(A + j), fk_load(B + j), aj, fk_load(w + j), fk_load(S + j), ej);
}

/* fk_exp_all and fk_accumulate in one pass (the root search's step):
 * e[j] = exp(-a[j] t) is stored and summed without being read back. */
FK_INLINE void fk_exp_accumulate(int n, const double *restrict A, const double *restrict B,
				 const double *restrict a, const double *restrict w,
				 const double *restrict S, double t, double *restrict e,
				 struct fk_sums *out)
{
	struct fk_vsums v = { .AE = { 0 } };   /* all zero */
	for (int j = 0; j < n; j += FK_LANES)
		fk_exp_accumulate_step(&v, A, B, a, w, S, t, e, j);
	fk_vsums_reduce(&v, out);
}

/* One block of FK_LANES samples of the three sums chi^2 needs. */
FK_INLINE void fk_chi_add(fk_vd *AE, fk_vd *EE, fk_vd *SE, fk_vd A, fk_vd B, fk_vd w,
			  fk_vd S, fk_vd e)
{
	fk_vd E = B * e;
	fk_vd wE = w * E;
	*AE = fk_fma(wE, A, *AE);
	*EE = fk_fma(wE, E, *EE);
	*SE = fk_fma(wE, S, *SE);
}

/* The three sums chi^2 needs, as FK_LANES-lane partial sums (fk_hsum gives
 * the sums). */
FK_INLINE void fk_accumulate_chi_v(int n, const double *restrict A, const double *restrict B,
				   const double *restrict w, const double *restrict S,
				   const double *restrict e, fk_vd *vAE, fk_vd *vEE, fk_vd *vSE)
{
	fk_vd AE = { 0 }, EE = { 0 }, SE = { 0 };
	for (int j = 0; j < n; j += FK_LANES)
		fk_chi_add(&AE, &EE, &SE, fk_load(A + j), fk_load(B + j), fk_load(w + j),
			   fk_load(S + j), fk_load(e + j));
	*vAE = AE;
	*vEE = EE;
	*vSE = SE;
}

/* The diffuse sums sum w S^2, sum w S A, sum w A^2 (d[0..2]) of the
 * planar search and the normal fit's starts. */
FK_INLINE void fk_diffuse_sums(int n, const double *A, const double *w, const double *S,
			       double d[3])
{
	fk_vd vSS = { 0 }, vSA = { 0 }, vAA = { 0 };
	for (int j = 0; j < n; j += FK_LANES) {
		fk_vd wS = fk_load(w + j) * fk_load(S + j), Aj = fk_load(A + j);
		vSS += wS * fk_load(S + j);
		vSA += wS * Aj;
		vAA += fk_load(w + j) * Aj * Aj;
	}
	d[0] = fk_hsum(vSS);
	d[1] = fk_hsum(vSA);
	d[2] = fk_hsum(vAA);
}

/* The horizontal sums of four vectors at once, lane k = fk_hsum(v[k]),
 * with the same additions in the same order as fk_hsum. */
FK_INLINE fk_v4d fk_hsum4(fk_vd w0, fk_vd w1, fk_vd w2, fk_vd w3)
{
	fk_v4d v0 = fk_fold(w0), v1 = fk_fold(w1), v2 = fk_fold(w2), v3 = fk_fold(w3);
	fk_v4d p01 = __builtin_shufflevector(v0, v1, 0, 4, 2, 6) +
		     __builtin_shufflevector(v0, v1, 1, 5, 3, 7);
	fk_v4d p23 = __builtin_shufflevector(v2, v3, 0, 4, 2, 6) +
		     __builtin_shufflevector(v2, v3, 1, 5, 3, 7);
	/* p01 = [v0_01, v1_01, v0_23, v1_23], p23 likewise for v2, v3 */
	return __builtin_shufflevector(p01, p23, 0, 1, 4, 5) +
	       __builtin_shufflevector(p01, p23, 2, 3, 6, 7);
}

/* (mask ? a : b) per lane, mask from a vector comparison. */
FK_INLINE fk_vd fk_select(fk_vi mask, fk_vd a, fk_vd b)
{
	return (fk_vd)((mask & (fk_vi)a) | (~mask & (fk_vi)b));
}

FK_INLINE fk_v4d fk_select4(fk_v4i mask, fk_v4d a, fk_v4d b)
{
	return (fk_v4d)((mask & (fk_v4i)a) | (~mask & (fk_v4i)b));
}

/* fk_nnls2's chi^2 for four sets of sums at once (lane k: AE[k], EE[k],
 * SE[k]), the same operations lane by lane, branches made selects: the
 * grid of the 1-D search ranks its points by this alone. */
FK_INLINE fk_v4d fk_nnls2_chi2_4(double SS, double SA, double AA, fk_v4d AE, fk_v4d EE, fk_v4d SE)
{
	const fk_v4d zero = { 0 };
	fk_v4d det = AA * EE - AE * AE;
	fk_v4d inv = 1.0 / det;
	fk_v4d kd = (SA * EE - SE * AE) * inv;
	fk_v4d q = (AA * SE - AE * SA) * inv;
	fk_v4i inner = (det > 1e-14 * AA * EE) & (kd >= zero) & (q >= zero);
	fk_v4d best_in = SS - kd * SA - q * SE;
	/* Boundary candidates, as in fk_nnls2: kd alone, or q alone. */
	double kd1 = AA > 0 && SA > 0 ? SA / AA : 0;
	double c1 = SS - kd1 * SA;
	fk_v4d q2 = fk_select4((EE > zero) & (SE > zero), SE / EE, zero);
	fk_v4d c2 = SS - q2 * SE;
	fk_v4d c1v = zero + c1;
	fk_v4d best = fk_select4(inner, best_in, fk_select4(c1v <= c2, c1v, c2));
	return fk_select4(best > zero, best, zero);
}

/* The 2x2 non-negative least squares for (kd, q) given the sums; returns
 * the objective chi^2 = SS - 2 kd SA - 2 q SE + kd^2 AA + 2 kd q AE + q^2 EE
 * and the derivative of chi^2 with respect to t at the optimum
 * (envelope theorem: only the explicit dependence through E counts). */
struct fk_solution {
	double kd, q, chi2, dchi2_dt;
};

FK_INLINE void fk_nnls2(double SS, double SA, double AA, const struct fk_sums *s,
			struct fk_solution *out)
{
	double det = AA * s->EE - s->AE * s->AE;
	double kd = -1, q = -1;
	double best = INFINITY, bkd = 0, bq = 0;

	if (det > 1e-14 * AA * s->EE) {
		double inv = 1.0 / det;   /* one division, not two */
		kd = (SA * s->EE - s->SE * s->AE) * inv;
		q = (AA * s->SE - s->AE * SA) * inv;
	}
	if (kd >= 0 && q >= 0) {
		bkd = kd;
		bq = q;
		best = SS - kd * SA - q * s->SE; /* at the unconstrained optimum */
	} else {
		/* Boundary candidates: one of the two is zero. */
		double kd1 = AA > 0 && SA > 0 ? SA / AA : 0;
		double c1 = SS - kd1 * SA;
		double q2 = s->EE > 0 && s->SE > 0 ? s->SE / s->EE : 0;
		double c2 = SS - q2 * s->SE;
		if (c1 <= c2) {
			bkd = kd1;
			bq = 0;
			best = c1;
		} else {
			bkd = 0;
			bq = q2;
			best = c2;
		}
	}
	out->kd = bkd;
	out->q = bq;
	out->chi2 = best > 0 ? best : 0;
	/* chi2 = sum w (S - kd A - q E)^2, dE/dt = -a E:
	 * d chi2/dt = 2 q sum w (S - kd A - q E) a E. */
	out->dchi2_dt = 2.0 * bq * (s->aSE - bkd * s->aAE - bq * s->aEE);
}

#endif
