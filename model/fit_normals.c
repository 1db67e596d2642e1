/* Per-pixel normal estimation (fit_normals = true), on the scratch buffers
 * and inline kernels of model/fit_internal.h.
 *
 * 1. Photometric stereo: S_j / (cam E_j) = k_d (n . l_j) on the samples
 *    that are diffuse-dominated. Specular samples are the ones far above
 *    the Lambertian prediction, so the fit is repeated a few times, each
 *    time leaving out the samples with the largest positive residuals.
 * 2. The planar variable-projection search with that normal gives k_d,
 *    k_s and sigma.
 * 3. Levenberg–Marquardt on (k_d, k_s, sigma, two tilts of the normal).
 *    Samples with n.l <= 0 stay in the fit with I = 0: a dark sample is
 *    evidence about the normal too. */

#include "model/fit_internal.h"

#define LM_MAX_ITER 25

FK_INLINE double nv_of(const double n[3], const double v[3])
{
	return n[0] * v[0] + n[1] * v[1] + n[2] * v[2];
}


/* Orthonormal tangent basis (t1, t2) of unit n. */
static inline void tangent_basis(const double n[3], double t1[3], double t2[3])
{
	double a[3] = { 1, 0, 0 };
	if (fabs(n[0]) > 0.9) {
		a[0] = 0;
		a[1] = 1;
	}
	double d = a[0] * n[0] + a[1] * n[1] + a[2] * n[2];
	t1[0] = a[0] - d * n[0];
	t1[1] = a[1] - d * n[1];
	t1[2] = a[2] - d * n[2];
	double l = sqrt(t1[0] * t1[0] + t1[1] * t1[1] + t1[2] * t1[2]);
	t1[0] /= l;
	t1[1] /= l;
	t1[2] /= l;
	t2[0] = n[1] * t1[2] - n[2] * t1[1];
	t2[1] = n[2] * t1[0] - n[0] * t1[2];
	t2[2] = n[0] * t1[1] - n[1] * t1[0];
}

/* Photometric stereo with trimming. keep[] marks samples in use. */
static int photometric_normal(int n, const struct scratch *s, double cam, double nout[3],
			      double *kd_out)
{
	unsigned char keep[FACET_FIT_MAX_LIGHTS];
	double b[3] = { 0, 0, 1 };
	int m = 0;

	for (int j = 0; j < n; j++) {
		keep[j] = s->w[j] > 0 && s->S[j] > 0 && s->E[j] > 0;
		m += keep[j];
	}
	for (int round = 0; round < 4; round++) {
		double M[SPD_MAX][SPD_MAX] = { { 0 } }, r[3] = { 0 };
		double l3[3];
		if (m < 3)
			return -1;
		for (int j = 0; j < n; j++) {
			if (!keep[j])
				continue;
			double y = s->S[j] / (cam * s->E[j]);
			l3[0] = s->lx[j];
			l3[1] = s->ly[j];
			l3[2] = s->lz[j];
			for (int a = 0; a < 3; a++) {
				r[a] += l3[a] * y;
				for (int c = 0; c < 3; c++)
					M[a][c] += l3[a] * l3[c];
			}
		}
		if (spd_solve(3, M, r, b) < 0)
			return -1;
		/* Leave out the samples far above the Lambertian prediction
		 * (specular) and the ones the current normal says are unlit. */
		double res[FACET_FIT_MAX_LIGHTS], absres[FACET_FIT_MAX_LIGHTS];
		int q = 0;
		for (int j = 0; j < n; j++) {
			if (!keep[j])
				continue;
			double pred = b[0] * s->lx[j] + b[1] * s->ly[j] + b[2] * s->lz[j];
			res[j] = s->S[j] / (cam * s->E[j]) - pred;
			absres[q++] = fabs(res[j]);
		}
		/* Median absolute residual by partial insertion sort (q <= 256). */
		for (int i = 1; i < q; i++) {
			double v = absres[i];
			int k = i - 1;
			while (k >= 0 && absres[k] > v) {
				absres[k + 1] = absres[k];
				k--;
			}
			absres[k + 1] = v;
		}
		double mad = q ? absres[q / 2] : 0;
		double bl = sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2]);
		int changed = 0;
		for (int j = 0; j < n; j++) {
			if (!keep[j])
				continue;
			double pred = b[0] * s->lx[j] + b[1] * s->ly[j] + b[2] * s->lz[j];
			if (res[j] > 3.0 * mad + 1e-6 * bl || pred <= 0.02 * bl) {
				keep[j] = 0;
				m--;
				changed = 1;
			}
		}
		if (!changed)
			break;
	}
	double bl = sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2]);
	if (!(bl > 0))
		return -1;
	nout[0] = b[0] / bl;
	nout[1] = b[1] / bl;
	nout[2] = b[2] / bl;
	*kd_out = bl;
	return 0;
}

/* Normal estimate from the specular peak: the intensity-weighted half
 * vector of the three samples brightest relative to their irradiance. */
static int peak_half_vector(int n, const struct scratch *s, const struct pixel_in *px,
			    double nout[3])
{
	int top[3] = { -1, -1, -1 };
	double val[3] = { -INFINITY, -INFINITY, -INFINITY };
	for (int j = 0; j < n; j++) {
		if (!(s->w[j] > 0 && s->E[j] > 0))
			continue;
		double y = s->S[j] / s->E[j];
		for (int k = 0; k < 3; k++)
			if (y > val[k]) {
				for (int m = 2; m > k; m--) {
					val[m] = val[m - 1];
					top[m] = top[m - 1];
				}
				val[k] = y;
				top[k] = j;
				break;
			}
	}
	if (top[0] < 0 || !(val[0] > 0))
		return -1;
	double h[3] = { 0, 0, 0 };
	for (int k = 0; k < 3; k++) {
		if (top[k] < 0 || !(val[k] > 0))
			continue;
		int j = top[k];
		double hx = s->lx[j] + px->v[0], hy = s->ly[j] + px->v[1], hz = s->lz[j] + px->v[2];
		double l = sqrt(hx * hx + hy * hy + hz * hz);
		h[0] += val[k] * hx / l;
		h[1] += val[k] * hy / l;
		h[2] += val[k] * hz / l;
	}
	double l = sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
	if (!(l > 0))
		return -1;
	nout[0] = h[0] / l;
	nout[1] = h[1] / l;
	nout[2] = h[2] / l;
	return 0;
}

/* Model bases for normal n with every gathered sample kept (I = 0 where
 * n.l <= 0 is part of the model). */
FK_INLINE void bases_for_normal(const struct fit_job *job, struct scratch *s,
				    struct pixel_in *px, const double n[3])
{
	px->n[0] = n[0];
	px->n[1] = n[1];
	px->n[2] = n[2];
	model_bases(job->L.n, px, job->setup->eta_n, job->setup->eta_k, s);
}

/* chi^2 over all gathered samples and the predictions (arrays padded to 4). */
FK_INLINE double chi2_at(int n, const struct scratch *s, const double *wall, double kd,
			 double q, double t, double *pred)
{
	fk_v4d chi2 = { 0 };
	for (int j = 0; j < n; j += 4) {
		fk_v4d I = kd * fk_load(s->A + j) +
			   q * fk_load(s->B + j) * fk_exp_neg4(-fk_load(s->a + j) * t);
		fk_v4d r = fk_load(s->S + j) - I;
		*(fk_v4d *)__builtin_assume_aligned(pred + j, 32) = I;
		chi2 += fk_load(wall + j) * r * r;
	}
	return fk_hsum(chi2);
}

static inline void normal_from_tilt(const double n0[3], const double t1[3], const double t2[3],
				    double p, double q, double n[3])
{
	n[0] = n0[0] + p * t1[0] + q * t2[0];
	n[1] = n0[1] + p * t1[1] + q * t2[1];
	n[2] = n0[2] + p * t1[2] + q * t2[2];
	double l = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
	n[0] /= l;
	n[1] /= l;
	n[2] /= l;
}

/* d I_j / d(p, q) for the two tilts of the normal n = (n0 + p t1 + q t2) /
 * |...|, analytic, at the bases of the current normal nrm (SPEC §2):
 *   d(n.l)/dn = l,   d a/dn = -(alpha / sin alpha) h   (a = alpha^2 / 2),
 *   d ln B/dn = d ln G/dn - v / (n.v), with G = 2 (n.h)(n.m)/(v.h) on its
 *   active branch (m = v or l; 0 where G = 1),
 * so dI/dn = k_d cam E l + q B e (d ln B/dn - t da/dn) on lit samples, and
 * dn/dp = (t1 - n (n.t1)) / |n0 + p t1 + q t2|. The branch switches of G
 * and of n.l are not differentiable; the active branch is used. */
FK_INLINE void tilt_jacobian(int n, const struct scratch *s, const struct pixel_in *px,
			     const double n0[3], const double t1[3], const double t2[3],
			     const double nrm[3], const double x[5], double t, double c,
			     double *Jp, double *Jq)
{
	const double *v = px->v;
	double m[3], dn[2][3];
	for (int i = 0; i < 3; i++)
		m[i] = n0[i] + x[3] * t1[i] + x[4] * t2[i];
	double ml = sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2]);
	double nt1 = nv_of(nrm, t1), nt2 = nv_of(nrm, t2);
	for (int i = 0; i < 3; i++) {
		dn[0][i] = (t1[i] - nrm[i] * nt1) / ml;
		dn[1][i] = (t2[i] - nrm[i] * nt2) / ml;
	}
	const double nv = nv_of(nrm, v), q = x[1] * c;
	for (int j = 0; j < n; j++) {
		double l[3] = { s->lx[j], s->ly[j], s->lz[j] };
		double nl = nv_of(nrm, l);
		double grad[3] = { 0, 0, 0 };
		if (nl > 0) {
			double k = x[0] * px->cam * s->E[j];
			for (int i = 0; i < 3; i++)
				grad[i] = k * l[i];
			if (s->B[j] > 0) {
				double h[3] = { l[0] + v[0], l[1] + v[1], l[2] + v[2] };
				double hl = sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
				for (int i = 0; i < 3; i++)
					h[i] /= hl;
				double nh = nv_of(nrm, h), vh = nv_of(v, h);
				double g_v = 2 * nh * nv / vh, g_l = 2 * nh * nl / vh;
				double dlnb[3];
				for (int i = 0; i < 3; i++) {
					double dg = 0;
					if (g_v < 1 && g_v <= g_l)
						dg = h[i] / nh + v[i] / nv;
					else if (g_l < 1)
						dg = h[i] / nh + l[i] / nl;
					dlnb[i] = dg - v[i] / nv;
				}
				double alpha = sqrt(2 * s->a[j]), sa = sqrt(fmax(0.0, 1 - nh * nh));
				double ratio = sa > 1e-12 ? alpha / sa : 1.0;
				double spec = q * s->B[j] * s->ek[j];
				for (int i = 0; i < 3; i++)
					grad[i] += spec * (dlnb[i] + t * ratio * h[i]);
			}
		}
		Jp[j] = nv_of(grad, dn[0]);
		Jq[j] = nv_of(grad, dn[1]);
	}
}

/* Jacobian of the model at x = (kd, ks, sigma, p, q), analytic
 * (tilt_jacobian() for the tilts), and the weighted
 * normal matrix M = J^T W J and gradient g = J^T W r. pred holds the model
 * at x; on return the bases are those of the normal nrm (= tilt x[3], x[4]). */
FK_INLINE void lm_normal_matrix(const struct fit_job *job, struct scratch *s, struct pixel_in *px,
				const double n0[3], const double t1[3], const double t2[3],
				const double nrm[3], const double x[5], const double *wall,
				const double *Sall, const double *pred, double J[5][FACET_FIT_MAX_LIGHTS],
				double M[SPD_MAX][SPD_MAX], double g[5])
{
	const int n = job->L.n;
	double c = facet_c_norm(x[2]), dc = facet_c_norm_deriv(x[2]);
	double t = 1.0 / (x[2] * x[2]);

	fk_exp_all(n, s->a, t, s->ek);
	for (int j = 0; j < n; j++) {
		double e = s->ek[j];
		J[0][j] = s->A[j];
		J[1][j] = c * s->B[j] * e;
		J[2][j] = x[1] * s->B[j] * e * (dc + c * 2.0 * s->a[j] / (x[2] * x[2] * x[2]));
	}
	tilt_jacobian(n, s, px, n0, t1, t2, nrm, x, t, c, J[3], J[4]);
	memset(M, 0, sizeof(double) * 25);
	memset(g, 0, sizeof(double) * 5);
	for (int j = 0; j < n; j++) {
		double r = Sall[j] - pred[j];
		for (int a = 0; a < 5; a++) {
			g[a] += wall[j] * J[a][j] * r;
			for (int b = a; b < 5; b++)
				M[a][b] += wall[j] * J[a][j] * J[b][j];
		}
	}
	for (int a = 0; a < 5; a++)
		for (int b = 0; b < a; b++)
			M[a][b] = M[b][a];
}

/* chi^2 of the best diffuse-only model (k_s = 0) for the current bases. */
FK_INLINE double diffuse_chi2(int n, const struct scratch *s, const double *w)
{
	fk_v4d vSS = { 0 }, vSA = { 0 }, vAA = { 0 };
	for (int j = 0; j < n; j += 4) {
		fk_v4d wS = fk_load(w + j) * fk_load(s->S + j), Aj = fk_load(s->A + j);
		vSS += wS * fk_load(s->S + j);
		vSA += wS * Aj;
		vAA += fk_load(w + j) * Aj * Aj;
	}
	double SS = fk_hsum(vSS), SA = fk_hsum(vSA), AA = fk_hsum(vAA);
	return AA > 0 && SA > 0 ? SS - SA * SA / AA : SS;
}

/* Largest k_s the data can support at sigma (KS_PEAK_RATIO), for the
 * current bases; INFINITY when no lit sample has a specular basis. */
FK_INLINE double ks_cap(int n, const struct scratch *s, const double *w, double sigma)
{
	double smax, bmax;
	peak_scales(n, s, w, &smax, &bmax);
	return bmax > 0 ? KS_PEAK_RATIO * smax / (bmax * facet_c_norm(sigma)) : INFINITY;
}

/* One damped Gauss–Newton step: (M + lambda diag M) dx = g. */
FK_INLINE int lm_step(const double M[SPD_MAX][SPD_MAX], const double g[5], double lambda,
		      double dx[5])
{
	double A[SPD_MAX][SPD_MAX];
	for (int a = 0; a < 5; a++)
		for (int b = 0; b <= a; b++)
			A[a][b] = M[a][b] + (a == b ? lambda * (M[a][a] > 0 ? M[a][a] : 1e-30) : 0);
	return spd_solve(5, A, g, dx);
}

/* Levenberg–Marquardt on x = (kd, ks, sigma, p, q). Steps that tilt the
 * normal to n.v <= NV_MIN are refused (the camera could not see such a
 * facet); k_s is held below ks_cap(). */
#define NV_MIN 0.02

FACET_FIT_CLONES
void facet_fit_normal_pixel(const struct fit_job *job, struct scratch *s, struct pixel_in *px,
			    int n_usable, struct pixel_out *o)
{
	const int n = job->L.n;
	const struct facet_fit_setup *st = job->setup;
	double wall[FACET_FIT_MAX_LIGHTS] __attribute__((aligned(32)));
	double Sall[FACET_FIT_MAX_LIGHTS] __attribute__((aligned(32)));
	double pred[FACET_FIT_MAX_LIGHTS] __attribute__((aligned(32)));
	double J[5][FACET_FIT_MAX_LIGHTS] __attribute__((aligned(32)));
	double n0[3] = { 0, 0, 1 }, t1[3], t2[3], kd_ps = 0;
	struct planar_result pr = { 0 };

	/* Copies padded to a multiple of 4 with zero weight (the 4-lane loops
	 * read the pads; scratch arrays are zero there already). */
	const int n4 = (n + 3) & ~3;
	memcpy(wall, s->w, sizeof(double) * (size_t)n4);
	memcpy(Sall, s->S, sizeof(double) * (size_t)n4);

	/* Starting normals: photometric stereo (good when some LEDs are far
	 * from every specular direction), the half vector of the brightest
	 * samples (good when the lobe dominates) and the nominal +z. The one
	 * whose planar fit explains the data best starts the joint fit. */
	double cand[3][3] = { { 0, 0, 1 } };
	int ncand = 1;
	/* The nominal +z only where photometric stereo fails (it is the
	 * better start wherever it succeeds: one planar search less). */
	if (photometric_normal(n, s, px->cam, cand[0], &kd_ps) < 0)
		memcpy(cand[0], (const double[3]){ 0, 0, 1 }, sizeof(cand[0]));
	if (peak_half_vector(n, s, px, cand[ncand]) == 0)
		ncand++;
	double best_chi2 = INFINITY, chi2_diff = INFINITY;
	for (int c = 0; c < ncand; c++) {
		struct planar_result cpr;
		if (nv_of(cand[c], px->v) <= NV_MIN)
			continue;
		bases_for_normal(job, s, px, cand[c]);
		chi2_diff = fmin(chi2_diff, diffuse_chi2(n, s, wall));
		/* The planar search uses only samples lit under that normal. */
		for (int j = 0; j < n; j++)
			s->w[j] = s->A[j] > 0 ? wall[j] : 0;
		solve_planar(job, s, &cpr);
		memcpy(s->w, wall, sizeof(double) * (size_t)n);
		double e2 = chi2_at(n, s, wall, cpr.kd, cpr.q, cpr.t, pred);
		if (e2 < best_chi2) {
			best_chi2 = e2;
			pr = cpr;
			memcpy(n0, cand[c], sizeof(n0));
		}
	}
	if (!isfinite(best_chi2)) {
		o->status = FACET_PX_BAD_NORMAL;
		return;
	}
	bases_for_normal(job, s, px, n0);

	double x[5];
	x[0] = pr.kd;
	x[2] = 1.0 / sqrt(pr.t);
	x[1] = fmin(pr.q / facet_c_norm(x[2]), ks_cap(n, s, wall, x[2]));
	x[3] = x[4] = 0;
	tangent_basis(n0, t1, t2);
	double nrm[3];
	memcpy(nrm, n0, sizeof(nrm));
	double lambda = 1e-3;
	double chi2 = chi2_at(n, s, wall, x[0], x[1] * facet_c_norm(x[2]), 1.0 / (x[2] * x[2]), pred);

	for (int iter = 0; iter < LM_MAX_ITER; iter++) {
		double M[SPD_MAX][SPD_MAX], g[5];
		lm_normal_matrix(job, s, px, n0, t1, t2, nrm, x, wall, Sall, pred, J, M, g);

		int accepted = 0;
		for (int tries = 0; tries < 10 && !accepted; tries++) {
			double dx[5];
			if (lm_step(M, g, lambda, dx) < 0) {
				lambda *= 10;
				continue;
			}
			double xn[5];
			for (int a = 0; a < 5; a++)
				xn[a] = x[a] + dx[a];
			xn[0] = fmax(xn[0], 0.0);
			xn[2] = fmin(fmax(xn[2], st->sigma_min), st->sigma_max);
			double nn[3];
			normal_from_tilt(n0, t1, t2, xn[3], xn[4], nn);
			double c2 = INFINITY;
			double newpred[FACET_FIT_MAX_LIGHTS] __attribute__((aligned(32)));
			if (nv_of(nn, px->v) > NV_MIN) {
				bases_for_normal(job, s, px, nn);
				xn[1] = fmin(fmax(xn[1], 0.0), ks_cap(n, s, wall, xn[2]));
				c2 = chi2_at(n, s, wall, xn[0], xn[1] * facet_c_norm(xn[2]),
					     1.0 / (xn[2] * xn[2]), newpred);
			}
			if (c2 <= chi2) {
				double rel = (chi2 - c2) / (chi2 > 0 ? chi2 : 1);
				memcpy(x, xn, sizeof(x));
				memcpy(nrm, nn, sizeof(nrm));
				memcpy(pred, newpred, sizeof(double) * (size_t)n);
				chi2 = c2;
				lambda = fmax(lambda * 0.3, 1e-12);
				accepted = 1;
				if (rel < 1e-10)
					iter = LM_MAX_ITER;
			} else {
				bases_for_normal(job, s, px, nrm);
				lambda *= 10;
			}
		}
		if (!accepted)
			break;
	}

	/* Outputs at the final normal. */
	if (nv_of(nrm, px->v) <= NV_MIN) {
		o->status = FACET_PX_BAD_NORMAL;
		return;
	}
	bases_for_normal(job, s, px, nrm);
	chi2_diff = fmin(chi2_diff, diffuse_chi2(n, s, wall));
	double t = 1.0 / (x[2] * x[2]);
	fk_exp_all(n, s->a, t, s->ek);
	double q = x[1] * facet_c_norm(x[2]);
	const int use[5] = { x[0] > 0, 1, 1, 1, 1 };
	const int p = 4 + use[0];
	struct pixel_verdict v;
	v.chi2 = chi2;
	v.chi2_diffuse = chi2_diff;
	v.dof = n_usable - p;
	v.q = q;
	v.t = t;
	v.bound = x[2] <= st->sigma_min * (1 + 1e-9) ? 1 : x[2] >= st->sigma_max * (1 - 1e-9) ? -1 : 0;
	v.n_peak = peak_samples(n, s, wall, t);
	v.structured = structured_residual(n, s, wall, x[0], q, v.dof);
	v.second_lobe_f = second_lobe_f(n, s, wall, x[0], q, t, v.dof);
	peak_scales(n, s, wall, &v.smax, &v.bmax);
	/* Standard error of sigma from the full 5-parameter Fisher matrix (the
	 * normal's uncertainty included), scaled by the reduced chi2; k_d held
	 * when it sits on its bound. */
	v.sigma_err = NAN;
	if (q > 0 && v.dof > 0) {
		double M[SPD_MAX][SPD_MAX], g[5];
		chi2_at(n, s, wall, x[0], q, t, pred);
		lm_normal_matrix(job, s, px, n0, t1, t2, nrm, x, wall, Sall, pred, J, M, g);
		double var = spd_inverse_diag(5, M, use, 2);
		v.sigma_err = var >= 0 ? sqrt(var * chi2 / v.dof) : NAN;
	}
	o->normal[0] = (float)nrm[0];
	o->normal[1] = (float)nrm[1];
	o->normal[2] = (float)nrm[2];
	o->bound = v.bound;
	pixel_finish(o, sigma_verdict(st, &v, x[2]), x[0], x[1], x[2], v.sigma_err,
		     residual_rel(n, s, x[0], q), v.dof > 0 ? chi2 / v.dof : NAN);
}
