/* Unit tests of model/reflectance (SPEC §2) against closed forms and
 * independent derivations. */
#include <complex.h>
#include <errno.h>
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <cmocka.h>

/* <complex.h> defines I, which is also the name of the total in
 * struct facet_ts_terms. */
#undef I
#include "model/reflectance.h"

static void assert_rel(double got, double want, double tol, const char *what)
{
	double scale = fmax(fabs(want), 1e-300);
	if (!(fabs(got - want) <= tol * scale)) {
		print_error("%s: got %.17g want %.17g (rel %.3g > %.3g)\n", what, got, want,
			    fabs(got - want) / scale, tol);
		fail();
	}
}

/* Tiny deterministic generator for the random geometries. */
static uint64_t rng_state = 0x9E3779B97F4A7C15ull;
static double urand(void)
{
	rng_state ^= rng_state << 13;
	rng_state ^= rng_state >> 7;
	rng_state ^= rng_state << 17;
	return (double)(rng_state >> 11) / 9007199254740992.0;
}

static void hemisphere_dir(double theta, double phi, double d[3])
{
	d[0] = sin(theta) * cos(phi);
	d[1] = sin(theta) * sin(phi);
	d[2] = cos(theta);
}

/* Fresnel from the complex transmission angle (Snell with complex eta),
 * independent of the closed real form in the library. */
static void fresnel_complex(double ci, double n, double k, double *Rs, double *Rp)
{
	double complex eta = n + k * _Complex_I;
	double si = sqrt(fmax(0.0, 1.0 - ci * ci));
	double complex ct = csqrt(1.0 - si * si / (eta * eta));
	double complex rs = (ci - eta * ct) / (ci + eta * ct);
	double complex rp = (eta * ci - ct) / (eta * ci + ct);
	*Rs = creal(rs * conj(rs));
	*Rp = creal(rp * conj(rp));
}

static void test_normal_incidence(void **state)
{
	static const double nk[][2] = { { 1.5, 0 }, { 1.33, 0 }, { 2.4, 0 }, { 0.2, 3.5 },
					{ 1.1, 0.01 }, { 2.9, 3.0 }, { 0.05, 4.2 } };
	(void)state;
	for (size_t i = 0; i < sizeof(nk) / sizeof(nk[0]); i++) {
		double n = nk[i][0], k = nk[i][1], rs, rp;
		double want = ((n - 1) * (n - 1) + k * k) / ((n + 1) * (n + 1) + k * k);
		double F = facet_fresnel(1.0, n, k, &rs, &rp);
		assert_rel(F, want, 1e-14, "F(0)");
		assert_rel(rs, want, 1e-14, "Rs(0)");
		assert_rel(rp, want, 1e-14, "Rp(0)");
	}
}

static void test_brewster(void **state)
{
	static const double ns[] = { 1.33, 1.5, 1.76, 2.4, 4.0 };
	(void)state;
	for (size_t i = 0; i < sizeof(ns) / sizeof(ns[0]); i++) {
		double tb = atan(ns[i]), rs, rp, rs_c, rp_c;
		facet_fresnel(cos(tb), ns[i], 0.0, &rs, &rp);
		assert_true(rp < 1e-28);
		assert_true(rs > 0.01);
		/* and only there: 1 degree off, r_p is clearly non-zero */
		facet_fresnel(cos(tb + FACET_DEG), ns[i], 0.0, &rs, &rp);
		assert_true(rp > 1e-6);
		/* Rs at Brewster, closed form: ((n^2 - 1) / (n^2 + 1))^2 */
		facet_fresnel(cos(tb), ns[i], 0.0, &rs, &rp);
		fresnel_complex(cos(tb), ns[i], 0.0, &rs_c, &rp_c);
		double n2 = ns[i] * ns[i];
		assert_rel(rs, (n2 - 1) * (n2 - 1) / ((n2 + 1) * (n2 + 1)), 1e-13, "Rs(Brewster)");
	}
}

static void test_fresnel_vs_complex_angle(void **state)
{
	(void)state;
	for (int i = 0; i < 2000; i++) {
		double n = 0.05 + 4.0 * urand(), k = (i % 2) ? 4.5 * urand() : 0.0;
		double c = urand(), rs, rp, rs_c, rp_c;
		facet_fresnel(c, n, k, &rs, &rp);
		fresnel_complex(c, n, k, &rs_c, &rp_c);
		assert_rel(rs, rs_c, 1e-11, "Rs vs complex");
		if (rp_c > 1e-12)
			assert_rel(rp, rp_c, 1e-9, "Rp vs complex");
		else
			assert_true(fabs(rp - rp_c) < 1e-12);
	}
}

static void test_grazing(void **state)
{
	static const double nk[][2] = { { 1.5, 0 }, { 1.33, 0 }, { 0.2, 3.5 }, { 2.9, 3.0 } };
	(void)state;
	for (size_t i = 0; i < sizeof(nk) / sizeof(nk[0]); i++) {
		assert_rel(facet_fresnel(0.0, nk[i][0], nk[i][1], NULL, NULL), 1.0, 1e-15, "F(90)");
		double f1 = facet_fresnel(1e-4, nk[i][0], nk[i][1], NULL, NULL);
		double f2 = facet_fresnel(1e-7, nk[i][0], nk[i][1], NULL, NULL);
		assert_true(f1 < 1.0 && f1 > 1.0 - 1e-2);
		assert_true(f2 > f1 && f2 > 1.0 - 1e-5);
	}
}

static void test_g_limits(void **state)
{
	(void)state;
	/* Normal geometry: l = v = n = h -> no masking. */
	assert_rel(facet_g_vgroove(1, 1, 1, 1), 1.0, 0, "G normal");
	/* Grazing view: masking branch 2 (n.h)(n.v)/(v.h). */
	{
		double l[3], v[3], n[3] = { 0, 0, 1 }, h[3];
		hemisphere_dir(10 * FACET_DEG, 0, l);
		hemisphere_dir(88 * FACET_DEG, FACET_PI, v);
		for (int i = 0; i < 3; i++)
			h[i] = l[i] + v[i];
		double hl = sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
		for (int i = 0; i < 3; i++)
			h[i] /= hl;
		double nh = h[2], nv = v[2], nl = l[2];
		double vh = v[0] * h[0] + v[1] * h[1] + v[2] * h[2];
		double G = facet_g_vgroove(nh, nv, nl, vh);
		assert_rel(G, 2 * nh * nv / vh, 1e-15, "G masking");
		assert_true(G < 0.2);
		/* swapped: shadowing branch */
		G = facet_g_vgroove(nh, nl, nv, vh);
		assert_rel(G, 2 * nh * nv / vh, 1e-15, "G shadowing");
		/* and what facet_ts_eval reports agrees */
		struct facet_ts_params p = { 5 * FACET_DEG, 1, 1, 1.5, 0 };
		struct facet_ts_terms t;
		assert_int_equal(facet_ts_eval(l, v, n, 1, 1, &p, &t), 0);
		assert_rel(t.G, 2 * nh * nv / vh, 1e-14, "G in eval");
	}
	/* G -> 0 as the view goes to grazing */
	assert_true(facet_g_vgroove(0.7, 1e-9, 0.5, 0.7) < 1e-8);
}

/* Adaptive Simpson written here, independent of any library quadrature. */
typedef double (*fn1)(double x, double s);
static double simpson_rec(fn1 f, double s, double a, double b, double fa, double fm,
			  double fb, double whole, double eps, int depth)
{
	double m = 0.5 * (a + b), lm = 0.5 * (a + m), rm = 0.5 * (m + b);
	double flm = f(lm, s), frm = f(rm, s);
	double left = (m - a) / 6 * (fa + 4 * flm + fm);
	double right = (b - m) / 6 * (fm + 4 * frm + fb);
	double delta = left + right - whole;
	if (depth <= 0 || fabs(delta) <= 15 * eps)
		return left + right + delta / 15;
	return simpson_rec(f, s, a, m, fa, flm, fm, left, eps / 2, depth - 1) +
	       simpson_rec(f, s, m, b, fm, frm, fb, right, eps / 2, depth - 1);
}

/* Split first so that a narrow peak at 0 cannot hide between the first
 * samples of the recursion. */
static double simpson(fn1 f, double s, double a, double b, double eps)
{
	const int pieces = 64;
	double edge = fmin(b, a + 16 * s), sum = 0;
	for (int i = 0; i < pieces + 1; i++) {
		double x0 = i < pieces ? a + (edge - a) * i / pieces : edge;
		double x1 = i < pieces ? a + (edge - a) * (i + 1) / pieces : b;
		if (x1 <= x0)
			continue;
		double fa = f(x0, s), fb = f(x1, s), fm = f(0.5 * (x0 + x1), s);
		double whole = (x1 - x0) / 6 * (fa + 4 * fm + fb);
		sum += simpson_rec(f, s, x0, x1, fa, fm, fb, whole, eps / pieces, 50);
	}
	return sum;
}

static double gauss_beta(double b, double s)
{
	return exp(-b * b / (2 * s * s));
}

static double gauss_beta2(double b, double s)
{
	return b * b * exp(-b * b / (2 * s * s));
}

static void test_c_norm_quadrature(void **state)
{
	(void)state;
	for (double deg = 0.1; deg <= 60.0001; deg *= 1.25) {
		double s = deg * FACET_DEG;
		double integral = simpson(gauss_beta, s, 0, FACET_PI / 2, 1e-14 * s);
		assert_rel(facet_c_norm(s), 1.0 / integral, 1e-10, "c(sigma)");
		double m2 = simpson(gauss_beta2, s, 0, FACET_PI / 2, 1e-15 * s * s * s);
		assert_rel(facet_beta_rms(s), sqrt(m2 / integral), 1e-9, "beta_rms");
		assert_rel(facet_sdq(s), tan(sqrt(m2 / integral)), 1e-9, "sdq");
	}
	/* at 60 deg too (the loop's last step may stop short of it) */
	double s = 60 * FACET_DEG;
	assert_rel(facet_c_norm(s), 1.0 / simpson(gauss_beta, s, 0, FACET_PI / 2, 1e-15), 1e-10,
		   "c(60)");
	/* small sigma: half-Gaussian, c = sqrt(2/pi)/sigma, beta_rms = sigma */
	s = 0.5 * FACET_DEG;
	assert_rel(facet_c_norm(s), sqrt(2 / FACET_PI) / s, 1e-14, "c small");
	assert_rel(facet_beta_rms(s), s, 1e-12, "beta_rms small");
}

static void test_c_deriv(void **state)
{
	(void)state;
	for (double deg = 0.2; deg < 60; deg *= 1.5) {
		double s = deg * FACET_DEG, h = s * 1e-5;
		double fd = (facet_c_norm(s + h) - facet_c_norm(s - h)) / (2 * h);
		assert_rel(facet_c_norm_deriv(s), fd, 1e-7, "dc/dsigma");
		/* the pair the fit uses: the same bits as the two functions */
		double dc = NAN, c = facet_c_norm2(s, &dc);
		assert_true(c == facet_c_norm(s));
		assert_true(dc == facet_c_norm_deriv(s));
	}
}

/* The whole model against the formula of SPEC §2 written out by hand at one
 * geometry (unnormalised inputs). */
static void test_eval_closed_form(void **state)
{
	double l[3] = { 3, 1, 4 }, v[3] = { -2, 0.5, 5 }, n[3] = { 0.1, -0.05, 2 };
	struct facet_ts_params p = { 7 * FACET_DEG, 0.3, 2.5, 1.7, 0.4 };
	struct facet_ts_terms t;
	double ln[3], vn[3], nn[3], h[3], L, V, N, H;
	(void)state;
	L = sqrt(26), V = sqrt(4 + 0.25 + 25), N = sqrt(0.01 + 0.0025 + 4);
	for (int i = 0; i < 3; i++) {
		ln[i] = l[i] / L;
		vn[i] = v[i] / V;
		nn[i] = n[i] / N;
		h[i] = ln[i] + vn[i];
	}
	H = sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
	for (int i = 0; i < 3; i++)
		h[i] /= H;
	double nl = nn[0] * ln[0] + nn[1] * ln[1] + nn[2] * ln[2];
	double nv = nn[0] * vn[0] + nn[1] * vn[1] + nn[2] * vn[2];
	double nh = nn[0] * h[0] + nn[1] * h[1] + nn[2] * h[2];
	double vh = vn[0] * h[0] + vn[1] * h[1] + vn[2] * h[2];
	double alpha = acos(nh), rs, rp;
	fresnel_complex(vh, 1.7, 0.4, &rs, &rp);
	double F = 0.5 * (rs + rp);
	double G = fmin(1, fmin(2 * nh * nv / vh, 2 * nh * nl / vh));
	double s = p.sigma, c = 1 / (s * sqrt(FACET_PI / 2) * erf(FACET_PI / (2 * sqrt(2) * s)));
	double E = 0.8, cam = 0.04;
	double Id = cam * E * p.kd * nl;
	double Is = cam * E * p.ks * c * F * G / (4 * nv) * exp(-alpha * alpha / (2 * s * s));
	assert_int_equal(facet_ts_eval(l, v, n, E, cam, &p, &t), 0);
	assert_rel(t.Id, Id, 1e-13, "Id");
	assert_rel(t.Is, Is, 1e-11, "Is");
	assert_rel(t.I, Id + Is, 1e-11, "I");
	assert_rel(t.F, F, 1e-12, "F");
	assert_rel(t.G, G, 1e-13, "G");
	assert_rel(t.alpha, alpha, 1e-12, "alpha");
	assert_rel(t.c, c, 1e-14, "c");
}

static void random_geometry(double l[3], double v[3], double n[3])
{
	double nt = 25 * FACET_DEG * urand(), np = 2 * FACET_PI * urand();
	hemisphere_dir(nt, np, n);
	hemisphere_dir(75 * FACET_DEG * urand(), 2 * FACET_PI * urand(), l);
	hemisphere_dir(60 * FACET_DEG * urand(), 2 * FACET_PI * urand(), v);
	/* unnormalised on purpose */
	for (int i = 0; i < 3; i++) {
		l[i] *= 0.5 + 3 * urand();
		v[i] *= 0.5 + 3 * urand();
		n[i] *= 0.5 + 3 * urand();
	}
}

static double eval_I(const double l[3], const double v[3], const double n[3],
		     const struct facet_ts_params *p)
{
	struct facet_ts_terms t;
	assert_true(facet_ts_eval(l, v, n, 1.3, 0.02, p, &t) == 0);
	return t.I;
}

static void check_fd(double analytic, double plus, double minus, double h, double scale,
		     const char *what)
{
	double fd = (plus - minus) / (2 * h);
	/* the floor covers rounding in the difference quotient, about
	 * 1e-16 * I / h, when the derivative itself is tiny */
	if (!(fabs(analytic - fd) <= 1e-6 * fmax(fabs(fd), 1e-4 * scale))) {
		print_error("%s: analytic %.12g fd %.12g\n", what, analytic, fd);
		fail();
	}
}

static void test_derivatives(void **state)
{
	int checked = 0, branches[3] = { 0, 0, 0 };
	(void)state;
	for (int it = 0; it < 3000 && checked < 1000; it++) {
		double l[3], v[3], n[3], dp[3], dn[3];
		struct facet_ts_params p = { (0.5 + 29.5 * urand()) * FACET_DEG, urand(),
					     0.2 + 3 * urand(), 0.3 + 3 * urand(),
					     (it % 2) ? 4 * urand() : 0 };
		struct facet_ts_terms t;
		random_geometry(l, v, n);
		if (facet_ts_eval(l, v, n, 1.3, 0.02, &p, &t) != 0 || t.I <= 0)
			continue;
		assert_int_equal(facet_ts_grad(l, v, n, 1.3, 0.02, &p, dp, dn), 0);
		double I0 = t.I;
		struct facet_ts_params q;
		/* kd, ks: linear */
		assert_rel(dp[0], t.Id / p.kd, 1e-12, "dI/dkd");
		assert_rel(dp[1], t.Is / p.ks, 1e-12, "dI/dks");
		double hs = p.sigma * 1e-5;
		q = p, q.sigma += hs;
		double ip = eval_I(l, v, n, &q);
		q = p, q.sigma -= hs;
		check_fd(dp[2], ip, eval_I(l, v, n, &q), hs, I0 / p.sigma, "dI/dsigma");
		/* normal: only where G keeps its branch over the step */
		double nlen = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]), hn = nlen * 1e-6;
		int ok = 1;
		double plus[3], minus[3];
		for (int j = 0; j < 3; j++) {
			double np_[3] = { n[0], n[1], n[2] }, nm[3] = { n[0], n[1], n[2] };
			struct facet_ts_terms tp, tm;
			np_[j] += hn;
			nm[j] -= hn;
			if (facet_ts_eval(l, v, np_, 1.3, 0.02, &p, &tp) || tp.I <= 0 ||
			    facet_ts_eval(l, v, nm, 1.3, 0.02, &p, &tm) || tm.I <= 0)
				ok = 0;
			else if ((tp.G < 1) != (t.G < 1) || (tm.G < 1) != (t.G < 1))
				ok = 0;
			plus[j] = tp.I;
			minus[j] = tm.I;
		}
		if (!ok)
			continue;
		for (int j = 0; j < 3; j++)
			check_fd(dn[j], plus[j], minus[j], hn, I0 / nlen, "dI/dn");
		branches[t.G >= 1 ? 0 : 1]++;
		checked++;
	}
	assert_true(checked >= 1000);
	assert_true(branches[0] > 50 && branches[1] > 20);
}

/* Derivatives at the mirror geometry (alpha = 0, where alpha/sin(alpha) is
 * a removable singularity). */
static void test_derivative_at_mirror(void **state)
{
	double n[3] = { 0, 0, 1 }, v[3], l[3], dp[3], dn[3];
	struct facet_ts_params p = { 4 * FACET_DEG, 0.5, 2, 1.5, 0 };
	(void)state;
	hemisphere_dir(30 * FACET_DEG, 0, v);
	hemisphere_dir(30 * FACET_DEG, FACET_PI, l);
	assert_int_equal(facet_ts_grad(l, v, n, 1.3, 0.02, &p, dp, dn), 0);
	for (int j = 0; j < 3; j++) {
		double h = 1e-6, np_[3] = { 0, 0, 1 }, nm[3] = { 0, 0, 1 };
		np_[j] += h;
		nm[j] -= h;
		check_fd(dn[j], eval_I(l, v, np_, &p), eval_I(l, v, nm, &p), h, 1, "dI/dn mirror");
	}
}

static double spec_only(const double l[3], const double v[3], double sigma, double eta_k)
{
	double n[3] = { 0, 0, 1 };
	struct facet_ts_params p = { sigma, 0, 1, 1.5, eta_k };
	return eval_I(l, v, n, &p);
}

static void test_specular_peak(void **state)
{
	(void)state;
	/* Normal view: F is stationary at normal incidence, so the peak is
	 * exactly at l = n (h = n). */
	double v[3] = { 0, 0, 1 }, l[3];
	double peak = spec_only(v, v, 5 * FACET_DEG, 0);
	for (double th = 0.05; th < 80; th += 0.37)
		for (double ph = 0; ph < 360; ph += 23) {
			hemisphere_dir(th * FACET_DEG, ph * FACET_DEG, l);
			assert_true(spec_only(l, v, 5 * FACET_DEG, 0) < peak);
		}
	/* Oblique view, narrow lobe: the mirror direction beats every light
	 * direction 0.1 deg or more away from it (the lobe is far narrower than
	 * the variation of F). */
	double vm[3], lm[3];
	hemisphere_dir(40 * FACET_DEG, 0, vm);
	hemisphere_dir(40 * FACET_DEG, FACET_PI, lm);
	double pk = spec_only(lm, vm, 0.5 * FACET_DEG, 2.0);
	for (double dth = -5; dth <= 5; dth += 0.1)
		for (double dph = -5; dph <= 5; dph += 0.1) {
			if (fabs(dth) < 0.05 && fabs(dph) < 0.05)
				continue;
			hemisphere_dir((40 + dth) * FACET_DEG, (180 + dph) * FACET_DEG, l);
			assert_true(spec_only(l, vm, 0.5 * FACET_DEG, 2.0) < pk);
		}
	/* and alpha is 0 there */
	struct facet_ts_terms t;
	double n[3] = { 0, 0, 1 };
	struct facet_ts_params p = { FACET_DEG, 1, 1, 1.5, 0 };
	assert_int_equal(facet_ts_eval(lm, vm, n, 1, 1, &p, &t), 0);
	assert_true(t.alpha < 1e-15);
}

static void test_domain(void **state)
{
	double n[3] = { 0, 0, 1 }, l[3] = { 1, 0, -0.01 }, v[3] = { 0, 0.3, 1 }, dp[3], dn[3];
	struct facet_ts_params p = { 5 * FACET_DEG, 1, 1, 1.5, 0 };
	struct facet_ts_terms t;
	(void)state;
	/* light below the horizon: I = 0, no error */
	assert_int_equal(facet_ts_eval(l, v, n, 1, 1, &p, &t), 0);
	assert_true(t.I == 0 && t.Id == 0 && t.Is == 0);
	assert_int_equal(facet_ts_grad(l, v, n, 1, 1, &p, dp, dn), 0);
	assert_true(dp[0] == 0 && dp[1] == 0 && dp[2] == 0 && dn[0] == 0);
	l[2] = 0; /* exactly grazing counts as unlit */
	assert_int_equal(facet_ts_eval(l, v, n, 1, 1, &p, &t), 0);
	assert_true(t.I == 0);
	/* camera below the horizon: -EDOM, terms filled, I = 0 */
	double l2[3] = { 0, 0, 1 }, v2[3] = { 1, 0, -0.2 };
	t.I = 5;
	assert_int_equal(facet_ts_eval(l2, v2, n, 1, 1, &p, &t), -EDOM);
	assert_true(t.I == 0 && t.c > 0 && isfinite(t.F));
	assert_int_equal(facet_ts_grad(l2, v2, n, 1, 1, &p, dp, NULL), -EDOM);
	v2[2] = 0;
	assert_int_equal(facet_ts_eval(l2, v2, n, 1, 1, &p, &t), -EDOM);
	/* bad input */
	double z[3] = { 0, 0, 0 };
	assert_int_equal(facet_ts_eval(z, v, n, 1, 1, &p, &t), -EINVAL);
	assert_int_equal(facet_ts_eval(l2, z, n, 1, 1, &p, &t), -EINVAL);
	assert_int_equal(facet_ts_eval(l2, v, z, 1, 1, &p, &t), -EINVAL);
	double nanv[3] = { NAN, 0, 1 };
	assert_int_equal(facet_ts_eval(l2, v, nanv, 1, 1, &p, &t), -EINVAL);
	struct facet_ts_params bad = p;
	bad.sigma = 0;
	assert_int_equal(facet_ts_eval(l2, v, n, 1, 1, &bad, &t), -EINVAL);
	bad = p, bad.eta_k = -1;
	assert_int_equal(facet_ts_eval(l2, v, n, 1, 1, &bad, &t), -EINVAL);
	bad = p, bad.eta_n = 0;
	assert_int_equal(facet_ts_eval(l2, v, n, 1, 1, &bad, &t), -EINVAL);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_normal_incidence),
		cmocka_unit_test(test_brewster),
		cmocka_unit_test(test_fresnel_vs_complex_angle),
		cmocka_unit_test(test_grazing),
		cmocka_unit_test(test_g_limits),
		cmocka_unit_test(test_c_norm_quadrature),
		cmocka_unit_test(test_c_deriv),
		cmocka_unit_test(test_eval_closed_form),
		cmocka_unit_test(test_derivatives),
		cmocka_unit_test(test_derivative_at_mirror),
		cmocka_unit_test(test_specular_peak),
		cmocka_unit_test(test_domain),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
