/* The one small dense solver of the fit: symmetric positive-definite
 * systems of up to SPD_MAX unknowns by Cholesky factorisation, for the
 * photometric-stereo normal, the Levenberg–Marquardt steps and the
 * standard errors (the inverse of the Fisher information). Header-only and
 * always inlined so that it is compiled into the fit's per-CPU clones.
 * Matrices are row-major SPD_MAX x SPD_MAX arrays; only the lower triangle
 * of the input is read. */
#ifndef FACET_MODEL_SPD_H
#define FACET_MODEL_SPD_H

#include <math.h>

#define SPD_MAX 5
#define SPD_INLINE static inline __attribute__((always_inline))

/* L L^T = A in place (lower triangle of A becomes L). Returns 0, or -1 when
 * A is not (numerically) positive definite: a pivot <= 1e-13 times its
 * diagonal entry (relative, so unknowns of very different scales are fine:
 * the test is that of the equilibrated matrix). */
SPD_INLINE int spd_factor(int n, double A[SPD_MAX][SPD_MAX])
{
	for (int j = 0; j < n; j++) {
		double d = A[j][j], d0 = d;
		if (!(d0 > 0) || !isfinite(d0))
			return -1;
		for (int k = 0; k < j; k++)
			d -= A[j][k] * A[j][k];
		if (!(d > 1e-13 * d0))
			return -1;
		double l = sqrt(d);
		A[j][j] = l;
		for (int i = j + 1; i < n; i++) {
			double v = A[i][j];
			for (int k = 0; k < j; k++)
				v -= A[i][k] * A[j][k];
			A[i][j] = v / l;
		}
	}
	return 0;
}

/* Solves L L^T x = b with the factor from spd_factor. */
SPD_INLINE void spd_solve_factored(int n, const double L[SPD_MAX][SPD_MAX], const double *b,
				   double *x)
{
	double y[SPD_MAX];
	for (int i = 0; i < n; i++) {
		double v = b[i];
		for (int k = 0; k < i; k++)
			v -= L[i][k] * y[k];
		y[i] = v / L[i][i];
	}
	for (int i = n - 1; i >= 0; i--) {
		double v = y[i];
		for (int k = i + 1; k < n; k++)
			v -= L[k][i] * x[k];
		x[i] = v / L[i][i];
	}
}

/* x = A^-1 b. Returns 0 or -1 (not positive definite). A is not changed. */
SPD_INLINE int spd_solve(int n, const double A[SPD_MAX][SPD_MAX], const double *b, double *x)
{
	double L[SPD_MAX][SPD_MAX];
	for (int i = 0; i < n; i++)
		for (int j = 0; j <= i; j++)
			L[i][j] = A[i][j];
	if (spd_factor(n, L) < 0)
		return -1;
	spd_solve_factored(n, L, b, x);
	return 0;
}

/* (A_u^-1)[k][k] where A_u is A restricted to the unknowns with use[i]
 * non-zero (the others held fixed); k must be in use. NaN when A_u is not
 * positive definite. */
SPD_INLINE double spd_inverse_diag(int n, const double A[SPD_MAX][SPD_MAX], const int *use, int k)
{
	double L[SPD_MAX][SPD_MAX], e[SPD_MAX] = { 0 }, y[SPD_MAX];
	int idx[SPD_MAX], m = 0, kk = -1;
	for (int i = 0; i < n; i++)
		if (use[i]) {
			if (i == k)
				kk = m;
			idx[m++] = i;
		}
	if (kk < 0)
		return NAN;
	for (int i = 0; i < m; i++)
		for (int j = 0; j <= i; j++)
			L[i][j] = A[idx[i]][idx[j]];
	if (spd_factor(m, L) < 0)
		return NAN;
	/* (A^-1)_kk = |L^-1 e_k|^2. */
	e[kk] = 1;
	double s = 0;
	for (int i = 0; i < m; i++) {
		double v = e[i];
		for (int j = 0; j < i; j++)
			v -= L[i][j] * y[j];
		y[i] = v / L[i][i];
		s += y[i] * y[i];
	}
	return s;
}

#endif
