/* The Torrance–Sparrow reflectance model of SPEC §2, in double precision.
 * Pure functions: no I/O, no global state, no allocation.
 *
 *   I = cam * E * [ k_d cos(theta_i)
 *                 + k_s c(sigma) F'(theta'_i) G / (4 cos(theta_r))
 *                   * exp(-alpha^2 / (2 sigma^2)) ]
 *
 * with I = 0 where n.l <= 0. Angles in radians. */
#ifndef FACET_MODEL_REFLECTANCE_H
#define FACET_MODEL_REFLECTANCE_H

#define FACET_PI 3.14159265358979323846
#define FACET_DEG (FACET_PI / 180.0)

struct facet_ts_params {
	double sigma;  /* sigma_alpha, radians, > 0 */
	double kd;     /* diffuse coefficient k_d */
	double ks;     /* specular coefficient k_s (facet area a_f) */
	double eta_n;  /* refractive index, real part (> 0) */
	double eta_k;  /* extinction (>= 0) */
};

struct facet_ts_terms {
	double I;      /* total */
	double Id;     /* diffuse part */
	double Is;     /* specular part */
	double F;      /* unpolarised Fresnel reflectance F'(theta'_i) */
	double G;      /* V-groove masking/shadowing */
	double alpha;  /* acos(n.h), radians */
	double c;      /* c(sigma) */
};

/* c(sigma) = 1 / (sigma sqrt(pi/2) erf(pi / (2 sqrt(2) sigma))). */
double facet_c_norm(double sigma);
/* d c / d sigma. */
double facet_c_norm_deriv(double sigma);
/* Both at once, one erf for the two (the fit needs them together): returns
 * c, bit for bit facet_c_norm's, and sets *dc to facet_c_norm_deriv's. */
double facet_c_norm2(double sigma, double *dc);

/* Unpolarised Fresnel reflectance (|r_s|^2 + |r_p|^2)/2 for incidence from
 * air onto eta = n + i k, at cos(theta) in [0, 1]. Exact for k = 0 and k > 0.
 * rs2/rp2 may be NULL; when not, they receive |r_s|^2 and |r_p|^2. */
double facet_fresnel(double cos_theta, double n, double k, double *rs2, double *rp2);

/* Blinn's closed form of the V-groove term: min(1, 2(n.h)(n.v)/(v.h), 2(n.h)(n.l)/(v.h)). */
double facet_g_vgroove(double nh, double nv, double nl, double vh);

/* RMS facet tilt beta_rms = sqrt(int_0^{pi/2} beta^2 rho(beta) dbeta) and
 * sdq = tan(beta_rms) (an approximation of ISO 25178 Sdq by the model). */
double facet_beta_rms(double sigma);
double facet_sdq(double sigma);

/* Evaluates the model at one geometry. l, v, n need not be unit (they are
 * normalised); E is L_i dw_i, cam the camera factor. Returns 0, or -EINVAL
 * for a zero-length vector or invalid params; -EDOM when n.v <= 0 (pixel
 * cannot see the surface; terms are still filled with I = 0). */
int facet_ts_eval(const double l[3], const double v[3], const double n[3],
		  double E, double cam, const struct facet_ts_params *p,
		  struct facet_ts_terms *out);

/* Analytic gradient of I: dI/d(kd, ks, sigma) into dp[3]; when dn != NULL,
 * dI/dn (gradient with respect to the *unnormalised* normal vector n as
 * passed, i.e. it includes the normalisation) into dn[3]. Same returns as
 * facet_ts_eval. Where G switches branch, the one-sided derivative of the
 * active branch is returned. */
int facet_ts_grad(const double l[3], const double v[3], const double n[3],
		  double E, double cam, const struct facet_ts_params *p,
		  double dp[3], double dn[3]);

#endif
