/* Torrance–Sparrow reflectance (SPEC §2). See docs/physics.md for the
 * conventions and the choices made where the SPEC is silent. */
#include "model/reflectance.h"

#include <errno.h>
#include <math.h>
#include <stdbool.h>
#include <stddef.h>

/* pi / (2 sqrt(2)): the erf argument of c(sigma) is this over sigma. */
#define ERF_SCALE (FACET_PI / (2.0 * 1.41421356237309504880))
#define SQRT_PI_2 1.25331413731550025121   /* sqrt(pi/2) */
#define TWO_OVER_SQRT_PI 1.12837916709551257390

/* Below this alpha, alpha / sin(alpha) is 1 to double precision. */
#define ALPHA_TINY 1e-8

double facet_c_norm(double sigma)
{
	return 1.0 / (sigma * SQRT_PI_2 * erf(ERF_SCALE / sigma));
}

double facet_c_norm2(double sigma, double *dc)
{
	double u = ERF_SCALE / sigma, erf_u = erf(u);
	double D = sigma * SQRT_PI_2 * erf_u;
	double dD = SQRT_PI_2 * (erf_u - TWO_OVER_SQRT_PI * u * exp(-u * u));
	*dc = -dD / (D * D);
	return 1.0 / D;
}

double facet_c_norm_deriv(double sigma)
{
	/* c = 1/D, D = sigma sqrt(pi/2) erf(u), u = ERF_SCALE / sigma,
	 * dD/dsigma = sqrt(pi/2) (erf(u) - (2/sqrt(pi)) u exp(-u^2)). */
	double u = ERF_SCALE / sigma;
	double D = sigma * SQRT_PI_2 * erf(u);
	double dD = SQRT_PI_2 * (erf(u) - TWO_OVER_SQRT_PI * u * exp(-u * u));
	return -dD / (D * D);
}

double facet_fresnel(double cos_theta, double n, double k, double *rs2, double *rp2)
{
	/* Closed real form for eta = n + i k (incidence from air): with
	 * s2 = sin^2, t = n^2 - k^2 - s2, a^2 + b^2 = sqrt(t^2 + 4 n^2 k^2),
	 * a^2 = (a^2+b^2 + t)/2, b^2 = (a^2+b^2 - t)/2:
	 *   Rs = ((a - c)^2 + b^2) / ((a + c)^2 + b^2)
	 *   Rp = Rs ((a c - s2)^2 + b^2 c^2) / ((a c + s2)^2 + b^2 c^2)
	 * Written as sums of squares so nothing cancels catastrophically. */
	double c = cos_theta < 0.0 ? 0.0 : (cos_theta > 1.0 ? 1.0 : cos_theta);
	double s2 = 1.0 - c * c;
	double t = n * n - k * k - s2;
	double ab2 = hypot(t, 2.0 * n * k);
	double a = sqrt(fmax(0.0, 0.5 * (ab2 + t)));
	double b2 = fmax(0.0, 0.5 * (ab2 - t));
	double ds = (a + c) * (a + c) + b2;
	double Rs = ds > 0.0 ? ((a - c) * (a - c) + b2) / ds : 1.0;
	double dp = (a * c + s2) * (a * c + s2) + b2 * c * c;
	double Rp = dp > 0.0 ? Rs * ((a * c - s2) * (a * c - s2) + b2 * c * c) / dp : Rs;

	if (rs2)
		*rs2 = Rs;
	if (rp2)
		*rp2 = Rp;
	return 0.5 * (Rs + Rp);
}

double facet_g_vgroove(double nh, double nv, double nl, double vh)
{
	double g = 1.0;
	if (vh <= 0.0)
		return 0.0;
	g = fmin(g, 2.0 * nh * nv / vh);
	g = fmin(g, 2.0 * nh * nl / vh);
	return g;
}

double facet_beta_rms(double sigma)
{
	/* Integration by parts of int_0^B beta^2 exp(-beta^2/(2 s^2)):
	 *   = s^2 / c - s^2 B exp(-B^2/(2 s^2)),  B = pi/2,
	 * so beta_rms^2 = s^2 (1 - c B exp(-B^2/(2 s^2))). */
	const double B = 0.5 * FACET_PI;
	double c = facet_c_norm(sigma);
	double r2 = sigma * sigma * (1.0 - c * B * exp(-B * B / (2.0 * sigma * sigma)));
	return sqrt(fmax(0.0, r2));
}

double facet_sdq(double sigma)
{
	return tan(facet_beta_rms(sigma));
}

static double dot3(const double a[3], const double b[3])
{
	return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* Returns the length, or 0 when a is zero or not finite. */
static double unit3(const double a[3], double out[3])
{
	double len = sqrt(dot3(a, a));
	if (!(len > 0.0) || !isfinite(len))
		return 0.0;
	for (int i = 0; i < 3; i++)
		out[i] = a[i] / len;
	return len;
}

static bool params_valid(const struct facet_ts_params *p, double E, double cam)
{
	return p && p->sigma > 0.0 && isfinite(p->sigma) && isfinite(p->kd) &&
	       isfinite(p->ks) && p->eta_n > 0.0 && isfinite(p->eta_n) &&
	       p->eta_k >= 0.0 && isfinite(p->eta_k) && isfinite(E) && isfinite(cam);
}

/* Everything the value and the gradient share. */
struct geom {
	double l[3], v[3], n[3], h[3];
	double nlen;
	double nl, nv, nh, vh;
	double alpha;
	double e;        /* exp(-alpha^2 / (2 sigma^2)) */
	double F, G, c;
	int g_branch;    /* 0: G = 1, 1: 2 nh nv / vh, 2: 2 nh nl / vh */
};

static void g_with_branch(struct geom *g)
{
	double gv = 2.0 * g->nh * g->nv / g->vh;
	double gl = 2.0 * g->nh * g->nl / g->vh;
	g->G = 1.0;
	g->g_branch = 0;
	if (gv < g->G) {
		g->G = gv;
		g->g_branch = 1;
	}
	if (gl < g->G) {
		g->G = gl;
		g->g_branch = 2;
	}
}

static int geom_setup(const double l[3], const double v[3], const double n[3],
		      const struct facet_ts_params *p, struct geom *g)
{
	double hsum[3];

	if (!unit3(l, g->l) || !unit3(v, g->v))
		return -EINVAL;
	g->nlen = unit3(n, g->n);
	if (!g->nlen)
		return -EINVAL;
	for (int i = 0; i < 3; i++)
		hsum[i] = g->l[i] + g->v[i];
	/* l = -v has no bisector; it only happens with the light behind the
	 * surface (I = 0), where the facet terms are reported for h = n. */
	if (!unit3(hsum, g->h))
		for (int i = 0; i < 3; i++)
			g->h[i] = g->n[i];
	g->nl = dot3(g->n, g->l);
	g->nv = dot3(g->n, g->v);
	g->nh = dot3(g->n, g->h);
	g->vh = dot3(g->v, g->h);
	{
		/* atan2 keeps alpha accurate near 0, where acos(n.h) loses half
		 * the digits. */
		double cr[3] = { g->n[1] * g->h[2] - g->n[2] * g->h[1],
				 g->n[2] * g->h[0] - g->n[0] * g->h[2],
				 g->n[0] * g->h[1] - g->n[1] * g->h[0] };
		g->alpha = atan2(sqrt(dot3(cr, cr)), g->nh);
	}
	g->e = exp(-g->alpha * g->alpha / (2.0 * p->sigma * p->sigma));
	g->F = facet_fresnel(g->vh, p->eta_n, p->eta_k, NULL, NULL);
	g->c = facet_c_norm(p->sigma);
	if (g->vh > 0.0)
		g_with_branch(g);
	else {
		g->G = 0.0;
		g->g_branch = 0;
	}
	return 0;
}

/* The parameters checked, then the geometry: what every evaluation needs. */
static int checked_setup(const double l[3], const double v[3], const double n[3], double E,
			 double cam, const struct facet_ts_params *p, struct geom *g)
{
	if (!params_valid(p, E, cam))
		return -EINVAL;
	return geom_setup(l, v, n, p, g);
}

int facet_ts_eval(const double l[3], const double v[3], const double n[3],
		  double E, double cam, const struct facet_ts_params *p,
		  struct facet_ts_terms *out)
{
	struct geom g;
	int r = checked_setup(l, v, n, E, cam, p, &g);

	if (r < 0)
		return r;
	out->F = g.F;
	out->G = g.G;
	out->alpha = g.alpha;
	out->c = g.c;
	out->I = out->Id = out->Is = 0.0;
	if (g.nv <= 0.0)
		return -EDOM;
	if (g.nl <= 0.0)
		return 0;
	out->Id = cam * E * p->kd * g.nl;
	out->Is = cam * E * p->ks * g.c * g.F * g.G / (4.0 * g.nv) * g.e;
	out->I = out->Id + out->Is;
	return 0;
}

/* d(n_hat . x)/dn for the unnormalised n: (x - (n_hat.x) n_hat) / |n|. */
static void add_dot_grad(double coef, const double x[3], double xdot,
			 const struct geom *g, double dn[3])
{
	for (int i = 0; i < 3; i++)
		dn[i] += coef * (x[i] - xdot * g->n[i]) / g->nlen;
}

static void normal_grad(const struct geom *g, double E, double cam,
			const struct facet_ts_params *p, double dn[3])
{
	double K = cam * E * p->ks * g->c * g->F / 4.0;
	double s2 = p->sigma * p->sigma;
	double a_over_sin = g->alpha < ALPHA_TINY ? 1.0 : g->alpha / sin(g->alpha);
	/* de/dnh = e * (-alpha/s^2) * dalpha/dnh, dalpha/dnh = -1/sin(alpha). */
	double de_dnh = g->e * a_over_sin / s2;
	double dG_dnh = 0.0, dG_dnv = 0.0, dG_dnl = 0.0;
	double dI_dnh, dI_dnv, dI_dnl;

	if (g->g_branch == 1) {
		dG_dnh = 2.0 * g->nv / g->vh;
		dG_dnv = 2.0 * g->nh / g->vh;
	} else if (g->g_branch == 2) {
		dG_dnh = 2.0 * g->nl / g->vh;
		dG_dnl = 2.0 * g->nh / g->vh;
	}
	dI_dnh = K / g->nv * (dG_dnh * g->e + g->G * de_dnh);
	dI_dnv = K * g->e * (dG_dnv / g->nv - g->G / (g->nv * g->nv));
	dI_dnl = K / g->nv * dG_dnl * g->e + cam * E * p->kd;

	dn[0] = dn[1] = dn[2] = 0.0;
	add_dot_grad(dI_dnh, g->h, g->nh, g, dn);
	add_dot_grad(dI_dnv, g->v, g->nv, g, dn);
	add_dot_grad(dI_dnl, g->l, g->nl, g, dn);
}

int facet_ts_grad(const double l[3], const double v[3], const double n[3],
		  double E, double cam, const struct facet_ts_params *p,
		  double dp[3], double dn[3])
{
	struct geom g;
	double spec_unit, s;
	int r = checked_setup(l, v, n, E, cam, p, &g);

	if (r < 0)
		return r;
	dp[0] = dp[1] = dp[2] = 0.0;
	if (dn)
		dn[0] = dn[1] = dn[2] = 0.0;
	if (g.nv <= 0.0)
		return -EDOM;
	if (g.nl <= 0.0)
		return 0;
	s = p->sigma;
	spec_unit = cam * E * g.F * g.G / (4.0 * g.nv);
	dp[0] = cam * E * g.nl;
	dp[1] = spec_unit * g.c * g.e;
	/* d/dsigma [c(s) exp(-alpha^2/(2 s^2))] = (c' + c alpha^2 / s^3) e. */
	dp[2] = p->ks * spec_unit * g.e *
		(facet_c_norm_deriv(s) + g.c * g.alpha * g.alpha / (s * s * s));
	if (dn)
		normal_grad(&g, E, cam, p, dn);
	return 0;
}
