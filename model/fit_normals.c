/* Per-pixel normal estimation (fit_normals = true), on the scratch buffers
 * and inline kernels of model/fit_internal.h.
 *
 * 1. Photometric stereo: S_j / (cam E_j) = k_d (n . l_j) on the samples
 *    that are diffuse-dominated. Specular samples are the ones far above
 *    the Lambertian prediction, so the fit is repeated a few times, each
 *    time leaving out the samples with the largest positive residuals.
 * 2. The planar fit's grid in t with that normal (and the vertex of the
 *    parabola through its best point) gives the start's k_d, k_s and
 *    sigma; Levenberg–Marquardt refines them with the normal.
 * 3. Levenberg–Marquardt on (k_d, k_s, sigma, two tilts of the normal).
 *    Samples with n.l <= 0 stay in the fit with I = 0: a dark sample is
 *    evidence about the normal too.
 *
 * Speed: the half vectors, v.h and the Fresnel factor do not depend on the
 * normal and are computed once per pixel (struct nfixed); a trial normal
 * costs one vectorised pass for its bases (struct nbases, two of them, so
 * a refused step restores nothing), with acos by a rational kernel
 * (fk_acos_rat); chi^2 keeps its exponentials for the Jacobian at the same
 * point; the Jacobian, the normal matrix, chi^2 and photometric stereo
 * are FK_LANES-lane loops, and the 5x5 steps are L D L^T solves. */

#include "model/fit_internal.h"

#define LM_MAX_ITER 25
#define NL FACET_FIT_MAX_LIGHTS
#define AL64 __attribute__((aligned(64)))

/* Steps that tilt the normal to n.v <= NV_MIN are refused (the camera
 * could not see such a facet). */
#define NV_MIN 0.02

FK_INLINE double nv_of(const double n[3], const double v[3])
{
	return n[0] * v[0] + n[1] * v[1] + n[2] * v[2];
}

/* What does not depend on the normal, per sample: the unit half vector,
 * 2 / (v.h), cam E and cam E F / 4 (F at l.h). Padded to whole vectors like the scratch
 * (pads have E = 0, so both products are 0 there). */
struct nfixed {
	double hx[NL] AL64, hy[NL] AL64, hz[NL] AL64;
	double two_vh[NL] AL64;
	double cE[NL] AL64, cEF[NL] AL64;
	double smax;                /* brightest usable sample */
};

/* The model bases of one normal: A, B, a as planar_bases() defines them for +z,
 * n.l, n.h, alpha for the Jacobian, and exp(-a t) at the last chi2_at(). */
struct nbases {
	double A[NL] AL64, B[NL] AL64, a[NL] AL64;
	double nl[NL] AL64, nh[NL] AL64, al[NL] AL64, e[NL] AL64;
	double n[3], nv;
};

FK_INLINE void pixel_fixed(int np, const struct scratch *s, const struct pixel_in *px,
			   double eta_n, double eta_k, struct nfixed *f)
{
	const double vx = px->v[0], vy = px->v[1], vz = px->v[2], cam = px->cam;
	const double *restrict Lx = s->lx, *restrict Ly = s->ly, *restrict Lz = s->lz;
	const double *restrict Ej = s->E;
#pragma GCC ivdep
	for (int j = 0; j < np; j++) {
		double lx = Lx[j], ly = Ly[j], lz = Lz[j];
		double hx = lx + vx, hy = ly + vy, hz = lz + vz;
		double hinv = 1.0 / sqrt(hx * hx + hy * hy + hz * hz);
		hx *= hinv;
		hy *= hinv;
		hz *= hinv;
		double lh = lx * hx + ly * hy + lz * hz;
		lh = lh > 0.0 ? (lh < 1.0 ? lh : 1.0) : 0.0;
		double cE = cam * Ej[j];
		f->hx[j] = hx;
		f->hy[j] = hy;
		f->hz[j] = hz;
		f->two_vh[j] = 2.0 / (vx * hx + vy * hy + vz * hz);
		f->cE[j] = cE;
		f->cEF[j] = 0.25 * cE * fk_fresnel(lh, eta_n, eta_k);
	}
}

/* Bases for unit normal nrm (n.v > NV_MIN); I = 0 where n.l <= 0. */
FK_INLINE void normal_bases(int np, const struct scratch *s, const struct nfixed *f,
			    const double v[3], const double nrm[3], struct nbases *b)
{
	const double nx = nrm[0], ny = nrm[1], nz = nrm[2];
	const double nv = nx * v[0] + ny * v[1] + nz * v[2], inv_nv = 1.0 / nv;
	const double *restrict Lx = s->lx, *restrict Ly = s->ly, *restrict Lz = s->lz;
	b->n[0] = nx;
	b->n[1] = ny;
	b->n[2] = nz;
	b->nv = nv;
#pragma GCC ivdep
	for (int j = 0; j < np; j++) {
		double nl = nx * Lx[j] + ny * Ly[j] + nz * Lz[j];
		double nh = nx * f->hx[j] + ny * f->hy[j] + nz * f->hz[j];
		double mn = nv < nl ? nv : nl;
		double g = nh * mn * f->two_vh[j];
		g = g < 1.0 ? g : 1.0;
		g = g > 0.0 ? g : 0.0;
		double alpha = fk_acos_rat(nh);
		double lit = nl > 0 ? 1.0 : 0.0;
		b->al[j] = alpha;
		b->a[j] = 0.5 * alpha * alpha;
		b->A[j] = lit * f->cE[j] * nl;
		b->B[j] = lit * f->cEF[j] * g * inv_nv;
		b->nl[j] = nl;
		b->nh[j] = nh;
	}
}

/* A view of the scratch with the bases b (and their exponentials) and
 * weights w, for the shared kernels of fit_internal.h (planar search,
 * verdict). */
FK_INLINE struct scratch scratch_view(const struct scratch *s, struct nbases *b, double *w)
{
	struct scratch v = *s;
	v.A = b->A;
	v.B = b->B;
	v.a = b->a;
	v.ek = b->e;
	v.w = w;
	return v;
}

/* Tangent basis (t1, t2) of unit n. */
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

/* The k-th smallest of x[0..m) (x is overwritten; m <= NL): quickselect around
 * the median of three, each round splitting the values below and above
 * the pivot into two other buffers without a branch (the data decide each
 * comparison, so a branch would be mispredicted half the time; in place,
 * each store would wait for the previous one). The pivot's own copies are
 * only counted, so every round shrinks the range. */
FK_INLINE double quickselect(double *x, int m, int k)
{
	double b1[NL], b2[NL];
	double *buf[3] = { x, b1, b2 };
	int src = 0;
	while (m > 2) {
		double a = buf[src][0], b = buf[src][m / 2], c = buf[src][m - 1];
		double p = fmax(fmin(a, b), fmin(fmax(a, b), c));
		double *v = buf[src], *lt = buf[(src + 1) % 3], *gt = buf[(src + 2) % 3];
		int nl = 0, ng = 0;
		for (int j = 0; j < m; j++) {
			double e = v[j];
			lt[nl] = e;
			gt[ng] = e;
			nl += e < p;
			ng += e > p;
		}
		if (k < nl) {
			src = (src + 1) % 3;
			m = nl;
		} else if (k < m - ng) {
			return p;
		} else {
			k -= m - ng;
			src = (src + 2) % 3;
			m = ng;
		}
	}
	const double *v = buf[src];
	return m == 1 ? v[0] : k == 0 ? fmin(v[0], v[1]) : fmax(v[0], v[1]);
}

/* The smallest and the largest lane of v. */
FK_INLINE double lanes_min(fk_vd v)
{
	double m = v[0];
	for (int l = 1; l < FK_LANES; l++)
		m = fmin(m, v[l]);
	return m;
}

FK_INLINE double lanes_max(fk_vd v)
{
	double m = v[0];
	for (int l = 1; l < FK_LANES; l++)
		m = fmax(m, v[l]);
	return m;
}

/* Counts of the values of x[0..mp) below each of the pivots p[0..8),
 * FK_LANES lanes; then the bracket of rank k: *lo, the largest pivot with at
 * most k values below it (*below of them), and *hi, the smallest with more
 * (*below_hi): the counts grow with the pivot, so rank k lies in
 * [*lo, *hi). Pivots need not be values of x. */
FK_INLINE void count_bracket(const double *x, int mp, int k, const double p[8], double *lo,
			     int *below, double *hi, int *below_hi)
{
	fk_vi c[8] = { { 0 } };
	for (int j = 0; j < mp; j += FK_LANES) {
		fk_vd v = fk_load(x + j);
		for (int i = 0; i < 8; i++)
			c[i] -= fk_lt(v, fk_splat(p[i]));
	}
	for (int i = 0; i < 8; i++) {
		long long ci_sum = 0;
		for (int l = 0; l < FK_LANES; l++)
			ci_sum += c[i][l];
		int ci = (int)ci_sum;
		int up = (ci <= k) & (p[i] >= *lo), dn = (ci > k) & (p[i] < *hi);
		*lo = up ? p[i] : *lo;
		*below = up ? ci : *below;
		*hi = dn ? p[i] : *hi;
		*below_hi = dn ? ci : *below_hi;
	}
}

/* The k-th smallest of x[0..m) (values >= 0, not NaN; m <= NL; x
 * overwritten, with room for FK_LANES - 1 more values): the same value as
 * quickselect() (the k-th order statistic is unique), without its
 * data-dependent branches. Counting passes (count_bracket) narrow the
 * bracket [lo, hi) of rank k: first with eight of the values as pivots
 * (about m / 9 values stay inside), then with eight evenly spaced inside
 * the bracket, until rank k is the smallest or the largest value inside;
 * one vector pass then finds it (a minimum or a maximum). Ties the
 * brackets cannot split go to quickselect(). */
FK_INLINE double select_kth(double *x, int m, int k)
{
	if (m < 32)
		return quickselect(x, m, k);
	const int mp = FK_ROUND(m);
	double p[8];
	for (int i = 0; i < 8; i++)
		p[i] = x[(2 * i + 1) * m / 16];
	for (int j = m; j < mp; j++)
		x[j] = INFINITY;               /* below no pivot */
	double lo = -INFINITY, hi = INFINITY;
	int below = 0, below_hi = m;
	count_bracket(x, mp, k, p, &lo, &below, &hi, &below_hi);
	for (int level = 0; level < 3; level++) {
		const int r = k - below, in = below_hi - below;
		if (r == 0 || r == in - 1)
			break;
		if (!(lo > -INFINITY && hi < INFINITY))
			return quickselect(x, m, k);
		for (int i = 0; i < 8; i++)
			p[i] = lo + (hi - lo) * ((i + 1) / 9.0);
		count_bracket(x, mp, k, p, &lo, &below, &hi, &below_hi);
	}
	const int r = k - below, in = below_hi - below;
	const fk_vd vlo = fk_splat(lo), vhi = fk_splat(hi), inf = fk_splat(INFINITY);
	if (r == 0) {
		/* the smallest value >= lo */
		fk_vd mn = inf;
		for (int j = 0; j < mp; j += FK_LANES) {
			fk_vd v = fk_load(x + j);
			v = fk_select(fk_ge(v, vlo), v, inf);
			mn = fk_select(fk_lt(v, mn), v, mn);
		}
		return lanes_min(mn);
	}
	if (r == in - 1 && hi < INFINITY) {
		/* the largest value < hi */
		fk_vd mx = -inf;
		for (int j = 0; j < mp; j += FK_LANES) {
			fk_vd v = fk_load(x + j);
			v = fk_select(fk_lt(v, vhi), v, -inf);
			mx = fk_select(fk_gt(v, mx), v, mx);
		}
		return lanes_max(mx);
	}
	return quickselect(x, m, k);
}

/* A lane mask as 0.0 / 1.0. */
FK_INLINE fk_vd mask01(fk_vi m)
{
	return (fk_vd)(m & (fk_vi)fk_splat(1.0));
}

/* Photometric stereo with trimming, in vector loops over the padded
 * samples (pads have w = 0 and are never kept). keep[] is 1.0 for the
 * samples in the fit. */
FK_INLINE int photometric_normal(int n, const struct scratch *s, double cam, double nout[3])
{
	const int np = FK_ROUND(n);
	const fk_vd zero = { 0 };
	double keep[NL] AL64, y[NL] AL64, res[NL] AL64, absres[NL] AL64;
	double b[3] = { 0, 0, 1 };
	fk_vd cnt = { 0 };

	for (int j = 0; j < np; j += FK_LANES) {
		fk_vd S4 = fk_load(s->S + j), E4 = fk_load(s->E + j);
		fk_vi k = fk_gt(fk_load(s->w + j), zero) & fk_gt(S4, zero) & fk_gt(E4, zero);
		fk_vd den = fk_select(k, cam * E4, zero + 1.0);
		fk_vd k01 = mask01(k);
		fk_store(keep + j, k01);
		fk_store(y + j, k01 * (S4 / den));
		cnt += k01;
	}
	int m = (int)fk_hsum(cnt);
	for (int round = 0; round < 4; round++) {
		double M[SPD_MAX][SPD_MAX];
		struct gram3 g = { 0 };
		fk_vd r0 = { 0 }, r1 = { 0 }, r2 = { 0 };
		if (m < 3)
			return -1;
		for (int j = 0; j < np; j += FK_LANES) {
			fk_vd k4 = fk_load(keep + j), ky = k4 * fk_load(y + j);
			fk_vd lx = fk_load(s->lx + j), ly = fk_load(s->ly + j), lz = fk_load(s->lz + j);
			gram3_add(&g, k4, lx, ly, lz);
			r0 += ky * lx;
			r1 += ky * ly;
			r2 += ky * lz;
		}
		gram3_sum(&g, M);
		const double r[3] = { fk_hsum(r0), fk_hsum(r1), fk_hsum(r2) };
		if (spd_solve(3, M, r, b) < 0)
			return -1;
		/* Leave out the samples far above the Lambertian prediction
		 * (specular) and the ones the current normal says are unlit. */
		/* |res| of the samples in the fit, +inf for the others: the
		 * (q/2)-th smallest of all np is that of the q in the fit. */
		const fk_vi nosign = (fk_vi){ 0 } + INT64_MAX;
		fk_vd kept = { 0 };
		for (int j = 0; j < np; j += FK_LANES) {
			fk_vd pred = b[0] * fk_load(s->lx + j) + b[1] * fk_load(s->ly + j) +
				      b[2] * fk_load(s->lz + j);
			fk_vd rj = fk_load(y + j) - pred, k4 = fk_load(keep + j);
			fk_store(res + j, rj);
			fk_store(absres + j, fk_select(fk_gt(k4, zero), (fk_vd)((fk_vi)rj & nosign), zero + INFINITY));
			kept += k4;
		}
		const int q = (int)fk_hsum(kept);
		double mad = select_kth(absres, np, q / 2);
		double bl = sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2]);
		const fk_vd vrmax = fk_splat(3.0 * mad + 1e-6 * bl), vpmin = fk_splat(0.02 * bl);
		fk_vd dropped = { 0 };
		for (int j = 0; j < np; j += FK_LANES) {
			fk_vd lx = fk_load(s->lx + j), ly = fk_load(s->ly + j), lz = fk_load(s->lz + j);
			fk_vd pred = b[0] * lx + b[1] * ly + b[2] * lz, k4 = fk_load(keep + j);
			fk_vd drop = k4 * mask01(fk_gt(fk_load(res + j), vrmax) | fk_le(pred, vpmin));
			fk_store(keep + j, k4 - drop);
			dropped += drop;
		}
		int nd = (int)fk_hsum(dropped);
		m -= nd;
		if (!nd)
			break;
	}
	double bl = sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2]);
	if (!(bl > 0))
		return -1;
	nout[0] = b[0] / bl;
	nout[1] = b[1] / bl;
	nout[2] = b[2] / bl;
	return 0;
}

/* The photometric normal, or +z where photometric stereo fails (out of
 * line: it is called from three places, once per pixel at most). */
__attribute__((noinline))
static void photometric_or_z(int n, const struct scratch *s, double cam, double nout[3])
{
	if (photometric_normal(n, s, cam, nout) < 0) {
		nout[0] = nout[1] = 0;
		nout[2] = 1;
	}
}

/* Normal estimate from the specular peak: the intensity-weighted half
 * vector of the three samples brightest relative to their irradiance. */
FK_INLINE int peak_half_vector(int n, const struct scratch *s, const struct nfixed *f, double nout[3])
{
	const int np = FK_ROUND(n);
	const fk_vd zero = { 0 };
	int top[3] = { -1, -1, -1 };
	double val[3] = { -INFINITY, -INFINITY, -INFINITY }, ys[NL] AL64;
	/* S / E where usable, -inf elsewhere (never among the top three). */
	for (int j = 0; j < np; j += FK_LANES) {
		fk_vd E4 = fk_load(s->E + j);
		fk_vi use = fk_gt(fk_load(s->w + j), zero) & fk_gt(E4, zero);
		fk_vd den = fk_select(use, E4, zero + 1.0);
		fk_vd y = fk_load(s->S + j) / den;
		fk_store(ys + j, fk_select(use, y, zero - INFINITY));
	}
	for (int j = 0; j < n; j++) {
		double y = ys[j];
		if (!(y > val[2]))
			continue;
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
		h[0] += val[k] * f->hx[top[k]];
		h[1] += val[k] * f->hy[top[k]];
		h[2] += val[k] * f->hz[top[k]];
	}
	double l = sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
	if (!(l > 0))
		return -1;
	nout[0] = h[0] / l;
	nout[1] = h[1] / l;
	nout[2] = h[2] / l;
	return 0;
}

/* chi^2 over all gathered samples and the predictions (arrays padded to
 * whole vectors); b->e receives exp(-a t). */
FK_INLINE double chi2_at(int np, struct nbases *b, const double *w, const double *S,
			 double kd, double q, double t, double *pred)
{
	fk_vd chi2 = { 0 };
	for (int j = 0; j < np; j += FK_LANES) {
		fk_vd e = fk_exp_neg(-fk_load(b->a + j) * t);
		fk_vd I = kd * fk_load(b->A + j) + q * fk_load(b->B + j) * e;
		fk_vd r = fk_load(S + j) - I;
		fk_store(b->e + j, e);
		fk_store(pred + j, I);
		chi2 += fk_load(w + j) * r * r;
	}
	return fk_hsum(chi2);
}

/* chi^2 of the best diffuse-only model (k_s = 0) for the bases b. */
FK_INLINE double diffuse_chi2(int np, const struct nbases *b, const double *w, const double *S)
{
	double d[3];
	fk_diffuse_sums(np, b->A, w, S, d);
	return diffuse_chi2_of(d);
}

/* max(m, x) lane by lane. */
FK_INLINE fk_vd vec_max(fk_vd m, fk_vd x)
{
	return fk_select(fk_gt(x, m), x, m);
}

/* max(0, the largest v over the usable samples (w > 0)). */
FK_INLINE double usable_max(int np, const double *w, const double *v)
{
	const fk_vd zero = { 0 };
	fk_vd m = zero;
	for (int j = 0; j < np; j += FK_LANES) {
		fk_vi use = fk_gt(fk_load(w + j), zero);
		m = vec_max(m, (fk_vd)(use & (fk_vi)fk_load(v + j)));
	}
	return lanes_max(m);
}

/* Largest k_s the data can support at sigma (KS_PEAK_RATIO) for the bases
 * b, with smax the brightest usable sample and c = facet_c_norm(sigma);
 * INFINITY when no usable sample has a specular basis. */
FK_INLINE double ks_cap(int np, const struct nbases *b, const double *w, double smax, double c)
{
	double bmax = usable_max(np, w, b->B);
	return bmax > 0 ? KS_PEAK_RATIO * smax / (bmax * c) : INFINITY;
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

/* The tilt frame: n = (n0 + p t1 + q t2) / |...|. */
struct tilt {
	double n0[3], t1[3], t2[3];
};

/* Jacobian of the model at x = (kd, ks, sigma, p, q), analytic, at the
 * bases b of the normal of x (SPEC §2):
 *   d(n.l)/dn = l,   d a/dn = -(alpha / sin alpha) h   (a = alpha^2 / 2),
 *   d ln B/dn = d ln G/dn - v / (n.v), with G = 2 (n.h)(n.m)/(v.h) on its
 *   active branch (m = v or l; 0 where G = 1),
 * so dI/dn = k_d cam E l + q B e (d ln B/dn - t da/dn) on lit samples, and
 * dn/dp = (t1 - n (n.t1)) / |n0 + p t1 + q t2|. The branch switches of G
 * and of n.l are not differentiable; the active branch is used. b->e
 * must hold exp(-a t) at x (chi2_at() left it there); c and dc are
 * facet_c_norm2(x[2]). */
FK_INLINE void jacobian(int np, const struct scratch *s, const struct nfixed *f,
			const struct nbases *b, const double v[3], const struct tilt *tf,
			const double x[5], double c, double dc, double J[5][NL])
{
	const double t = 1.0 / (x[2] * x[2]), k2 = c * 2.0 / (x[2] * x[2] * x[2]);
	const double kd = x[0], ks = x[1], q = x[1] * c;
	const double nv = b->nv, inv_nv = 1.0 / nv;
	double m[3], dn[2][3];
	for (int i = 0; i < 3; i++)
		m[i] = tf->n0[i] + x[3] * tf->t1[i] + x[4] * tf->t2[i];
	const double ml = sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2]);
	const double nt1 = nv_of(b->n, tf->t1), nt2 = nv_of(b->n, tf->t2);
	for (int i = 0; i < 3; i++) {
		dn[0][i] = (tf->t1[i] - b->n[i] * nt1) / ml;
		dn[1][i] = (tf->t2[i] - b->n[i] * nt2) / ml;
	}
	const double vd0 = nv_of(v, dn[0]) * inv_nv, vd1 = nv_of(v, dn[1]) * inv_nv;
	const double *restrict Lx = s->lx, *restrict Ly = s->ly, *restrict Lz = s->lz;
	double *restrict J0 = J[0], *restrict J1 = J[1], *restrict J2 = J[2];
	double *restrict J3 = J[3], *restrict J4 = J[4];

	const double *restrict ek = b->e;
#pragma GCC ivdep
	for (int j = 0; j < np; j++) {
		double e = ek[j], B = b->B[j], Be = B * e, nl = b->nl[j], nh = b->nh[j];
		double hx = f->hx[j], hy = f->hy[j], hz = f->hz[j];
		double lx = Lx[j], ly = Ly[j], lz = Lz[j];
		J0[j] = b->A[j];
		J1[j] = c * Be;
		J2[j] = ks * Be * (dc + k2 * b->a[j]);
		double ld0 = lx * dn[0][0] + ly * dn[0][1] + lz * dn[0][2];
		double ld1 = lx * dn[1][0] + ly * dn[1][1] + lz * dn[1][2];
		double hd0 = hx * dn[0][0] + hy * dn[0][1] + hz * dn[0][2];
		double hd1 = hx * dn[1][0] + hy * dn[1][1] + hz * dn[1][2];
		int lit = nl > 0, spec = B > 0;
		/* 1/(n.h), 1/(n.l) and 1/sin(alpha) from one division. B > 0
		 * implies n.h > 0 and n.l > 0: the guards only keep the unused
		 * lanes finite (and the product far from underflow). */
		double s2 = 1 - nh * nh, sa = sqrt(s2 > 0 ? s2 : 0.0);
		double nhg = spec && nh > 1e-100 ? nh : 1.0, nlg = nl > 1e-100 ? nl : 1.0;
		double sag = sa > 1e-12 ? sa : 1.0, nhl = nhg * nlg, rinv = 1.0 / (nhl * sag);
		double inh = nlg * sag * rinv, inl = nhg * sag * rinv;
		double gv = nh * nv * f->two_vh[j], gl = nh * nl * f->two_vh[j];
		int on_v = (gv < 1) & (gv <= gl), on_l = !on_v & (gl < 1);
		double dg0 = on_v ? hd0 * inh + vd0 : on_l ? hd0 * inh + ld0 * inl : 0.0;
		double dg1 = on_v ? hd1 * inh + vd1 : on_l ? hd1 * inh + ld1 * inl : 0.0;
		double tr = t * (sa > 1e-12 ? b->al[j] * (nhl * rinv) : 1.0);
		double sp = q * Be, kdE = kd * f->cE[j];
		double jp = kdE * ld0 + (spec ? sp * (dg0 - vd0 + tr * hd0) : 0.0);
		double jq = kdE * ld1 + (spec ? sp * (dg1 - vd1 + tr * hd1) : 0.0);
		J3[j] = lit ? jp : 0.0;
		J4[j] = lit ? jq : 0.0;
	}
}

/* Weighted normal matrix M = J^T W J and gradient g = J^T W (S - pred). */
FK_INLINE void normal_matrix(int np, const double J[5][NL], const double *w, const double *S,
			     const double *pred, double M[SPD_MAX][SPD_MAX], double g[5])
{
	fk_vd acc[5][5], gacc[5];
	memset(acc, 0, sizeof(acc));
	memset(gacc, 0, sizeof(gacc));
	for (int j = 0; j < np; j += FK_LANES) {
		fk_vd w4 = fk_load(w + j), wr = w4 * (fk_load(S + j) - fk_load(pred + j));
		fk_vd Jv[5];
		for (int a = 0; a < 5; a++)
			Jv[a] = fk_load(J[a] + j);
		for (int a = 0; a < 5; a++) {
			fk_vd wJ = w4 * Jv[a];
			gacc[a] += Jv[a] * wr;
			for (int c = a; c < 5; c++)
				acc[a][c] += wJ * Jv[c];
		}
	}
	for (int a = 0; a < 5; a++) {
		g[a] = fk_hsum(gacc[a]);
		for (int c = a; c < 5; c++)
			M[a][c] = M[c][a] = fk_hsum(acc[a][c]);
	}
}

/* x = A^-1 r for a 5x5 symmetric positive-definite A (lower triangle read)
 * by L D L^T: no square root and one division per column, where the
 * Cholesky factorisation of spd.h waits on a square root and four
 * divisions per column. Returns -1 under spd_factor()'s test (a pivot
 * D_j <= 1e-13 A_jj: D_j is the squared Cholesky pivot). */
FK_INLINE int ldl5_solve(const double A[SPD_MAX][SPD_MAX], const double r[5], double x[5])
{
	double L[5][5], W[5][5], inv[5], y[5];   /* W = L D */
	for (int j = 0; j < 5; j++) {
		double d0 = A[j][j], d = d0;
		if (!(d0 > 0) || !isfinite(d0))
			return -1;
		for (int k = 0; k < j; k++)
			d -= W[j][k] * L[j][k];
		if (!(d > 1e-13 * d0))
			return -1;
		inv[j] = 1.0 / d;
		for (int i = j + 1; i < 5; i++) {
			double v = A[i][j];
			for (int k = 0; k < j; k++)
				v -= W[i][k] * L[j][k];
			W[i][j] = v;
			L[i][j] = v * inv[j];
		}
	}
	for (int i = 0; i < 5; i++) {
		double v = r[i];
		for (int k = 0; k < i; k++)
			v -= L[i][k] * y[k];
		y[i] = v;
	}
	for (int i = 4; i >= 0; i--) {
		double v = y[i] * inv[i];
		for (int k = i + 1; k < 5; k++)
			v -= L[k][i] * x[k];
		x[i] = v;
	}
	return 0;
}

/* One damped Gauss–Newton step: (M + lambda diag M) dx = g, with the
 * parameters in held[] kept where they are (dx = 0). */
FK_INLINE int lm_step(const double M[SPD_MAX][SPD_MAX], const double g[5], double lambda,
		      const int held[5], double dx[5])
{
	double A[SPD_MAX][SPD_MAX], r[5];
	for (int a = 0; a < 5; a++) {
		for (int b = 0; b < a; b++)
			A[a][b] = held[a] || held[b] ? 0 : M[a][b];
		A[a][a] = held[a] ? 1 : M[a][a] + lambda * (M[a][a] > 0 ? M[a][a] : 1e-30);
		r[a] = held[a] ? 0 : g[a];
	}
	return ldl5_solve(A, r, dx);
}

/* State of the joint fit from one start. */
struct lm_state {
	double x[5], chi2, cap;      /* cap: ks_cap() at x */
	double c, dc;                /* facet_c_norm2(x[2]) */
	struct nbases *cur, *trial;  /* bases of x's normal; scratch for a step */
	double *pred, *pred_trial;
	double M[SPD_MAX][SPD_MAX], g[5];   /* at x */
};

/* Which bounded parameters stay on their bound this step: those the
 * gradient (the descent direction is +g) or the unconstrained step dx
 * pushes outwards. sigma is held with k_s = 0 (it has no effect then). */
FK_INLINE void held_params(const struct lm_state *st, const struct facet_fit_setup *set,
			   const double d[5], int held[5])
{
	const double *x = st->x;
	held[0] = x[0] <= 0 && d[0] < 0;
	held[1] = (x[1] <= 0 && d[1] < 0) || (x[1] >= st->cap && d[1] > 0);
	held[2] = (x[1] <= 0 && held[1]) || (x[2] <= set->sigma_min && d[2] < 0) ||
		  (x[2] >= set->sigma_max && d[2] > 0);
	held[3] = held[4] = 0;
}

/* Levenberg–Marquardt on x = (kd, ks, sigma, p, q) from st->x (its bases
 * and predictions in st->cur and st->pred), k_d >= 0, 0 <= k_s <= ks_cap(),
 * sigma in [sigma_min, sigma_max]: a parameter on its bound that the step
 * would push outwards is held there (so the step and its predicted
 * decrease stay those of the free parameters). It stops when the step
 * would lower chi^2 by less than LM_PRED_TOL (x is then within about
 * sqrt(LM_PRED_TOL) standard errors of the minimum), when chi^2 stops
 * decreasing, or after LM_MAX_ITER steps. On return M and g are those of
 * the final x, and st->cur->e holds exp(-a t) there. */
#define LM_PRED_TOL 1e-5
FK_INLINE void lm_run(const struct fit_job *job, const struct scratch *s, const struct nfixed *f,
		      const struct pixel_in *px, const struct tilt *tf, const double *w,
		      const double *S, struct lm_state *st, double J[5][NL])
{
	const int n = job->L.n, np = FK_ROUND(n);
	const struct facet_fit_setup *set = job->setup;
	double lambda = 1e-3;

	jacobian(np, s, f, st->cur, px->v, tf, st->x, st->c, st->dc, J);
	normal_matrix(np, J, w, S, st->pred, st->M, st->g);
	for (int iter = 0; iter < LM_MAX_ITER; iter++) {
		int accepted = 0, held[5];
		held_params(st, set, st->g, held);
		for (int tries = 0; tries < 10 && !accepted; tries++) {
			double dx[5], xn[5], nn[3], c2 = INFINITY;
			if (lm_step(st->M, st->g, lambda, held, dx) < 0) {
				lambda *= 10;
				continue;
			}
			if (tries == 0) {
				/* A bounded parameter the step pushes out stays too. */
				int more[5], again = 0;
				held_params(st, set, dx, more);
				for (int a = 0; a < 5; a++) {
					again |= more[a] && !held[a];
					held[a] |= more[a];
				}
				if (again && lm_step(st->M, st->g, lambda, held, dx) < 0) {
					lambda *= 10;
					continue;
				}
				/* Predicted decrease g.dx (chi^2 is quadratic to first order). */
				double pd = 0;
				for (int a = 0; a < 5; a++)
					pd += st->g[a] * dx[a];
				if (pd < LM_PRED_TOL)
					return;
			}
			for (int a = 0; a < 5; a++)
				xn[a] = st->x[a] + dx[a];
			xn[0] = fmax(xn[0], 0.0);
			xn[2] = fmin(fmax(xn[2], set->sigma_min), set->sigma_max);
			normal_from_tilt(tf->n0, tf->t1, tf->t2, xn[3], xn[4], nn);
			double cap = INFINITY, cn = 0, dcn = 0;
			if (nv_of(nn, px->v) > NV_MIN) {
				cn = facet_c_norm2(xn[2], &dcn);
				normal_bases(np, s, f, px->v, nn, st->trial);
				cap = ks_cap(np, st->trial, w, f->smax, cn);
				xn[1] = fmin(fmax(xn[1], 0.0), cap);
				c2 = chi2_at(np, st->trial, w, S, xn[0], xn[1] * cn,
					     1.0 / (xn[2] * xn[2]), st->pred_trial);
			}
			if (c2 <= st->chi2) {
				struct nbases *tb = st->cur;
				double *tp = st->pred;
				accepted = st->chi2 - c2 > 1e-12 * st->chi2 ? 1 : -1;
				memcpy(st->x, xn, sizeof(st->x));
				st->cap = cap;
				st->c = cn;
				st->dc = dcn;
				st->cur = st->trial;
				st->trial = tb;
				st->pred = st->pred_trial;
				st->pred_trial = tp;
				st->chi2 = c2;
				lambda = fmax(lambda * 0.3, 1e-12);
			} else {
				lambda *= 10;
			}
		}
		if (!accepted)
			return;
		jacobian(np, s, f, st->cur, px->v, tf, st->x, st->c, st->dc, J);
		normal_matrix(np, J, w, S, st->pred, st->M, st->g);
		if (accepted < 0)
			return;
	}
}

/* Scratch of one pixel's fit: the samples, per-sample constants, and the
 * bases of up to three normals (two for the running fit, one holding the
 * best result so far). */
struct nwork {
	double wall[NL] AL64, wlit[NL] AL64, S[NL] AL64;
	double pred[3][NL] AL64;
	double J[5][NL] AL64;
	struct nfixed fx;
	struct nbases bases[3];
};

/* kn consecutive points of the planar start's grid in one pass over the
 * samples: the first at t (its own exponentials when own, else the square
 * of e), each further one the square of the one before (exp(-a 2t) =
 * exp(-a t)^2 on the doubling grid); each point's chi^2 sums in its own
 * accumulators, so they are those of one pass per point, to the bit. e
 * keeps the pass's last point. kn is a constant at every call (the
 * accumulators stay in registers). */
FK_INLINE void grid_pass(int np, const struct scratch *v, double *restrict e, int own, double t,
			 const int kn, double *sAE, double *sEE, double *sSE)
{
	const double *restrict w = v->w, *restrict S = v->S, *restrict A = v->A;
	const double *restrict B = v->B, *restrict a = v->a;
	fk_vd vAE[4] = { { 0 } }, vEE[4] = { { 0 } }, vSE[4] = { { 0 } };
	for (int j = 0; j < np; j += FK_LANES) {
		fk_vd Aj = fk_load(A + j), Bj = fk_load(B + j), wj = fk_load(w + j);
		fk_vd Sj = fk_load(S + j), ej = fk_load(e + j);
		ej = own ? fk_exp_neg(-fk_load(a + j) * t) : ej * ej;
		fk_chi_add(&vAE[0], &vEE[0], &vSE[0], Aj, Bj, wj, Sj, ej);
		for (int i = 1; i < kn; i++) {
			ej = ej * ej;
			fk_chi_add(&vAE[i], &vEE[i], &vSE[i], Aj, Bj, wj, Sj, ej);
		}
		fk_store(e + j, ej);
	}
	for (int i = 0; i < kn; i++) {
		sAE[i] = fk_hsum(vAE[i]);
		sEE[i] = fk_hsum(vEE[i]);
		sSE[i] = fk_hsum(vSE[i]);
	}
}

/* The start of the joint fit at a fixed normal: (k_d, q, t) at the best
 * point of the planar fit's grid in t (docs/fit.md), moved to the vertex
 * of the parabola in log t through it and its neighbours where that lowers
 * chi^2. Levenberg–Marquardt refines sigma with the normal, so the
 * planar fit's root search would be spent twice. d: fk_diffuse_sums() of
 * v's weights (out->chi2_diffuse is theirs); v->ek is scratch here. */
FK_INLINE void planar_start(const struct fit_job *job, const struct scratch *v, const double d[3],
			    struct planar_result *out)
{
	const int np = FK_ROUND(job->L.n), ng = job->n_grid;
	double *restrict e = v->ek;
	const double SS = d[0], SA = d[1], AA = d[2];
	double chi[MAX_GRID + 3] AL64, sAE[MAX_GRID + 3] AL64, sEE[MAX_GRID + 3] AL64;
	double sSE[MAX_GRID + 3] AL64;
	struct fk_solution sol, best;
	int kb = 0;
	/* The grid's chi^2 sums in passes of up to four points (grid_pass),
	 * each pass starting at a point with its own exponentials or after
	 * four squarings; then the chi^2, four points at once
	 * (fk_nnls2_chi2_4 is fk_nnls2's chi^2 lane by lane). */
	for (int k0 = 0; k0 < ng;) {
		const int own = k0 == 0 || job->grid_t[k0] != 2.0 * job->grid_t[k0 - 1];
		int kn = 1;
		while (kn < 4 && k0 + kn < ng && job->grid_t[k0 + kn] == 2.0 * job->grid_t[k0 + kn - 1])
			kn++;
		const double t = job->grid_t[k0];
		switch (kn) {
		case 4:
			grid_pass(np, v, e, own, t, 4, sAE + k0, sEE + k0, sSE + k0);
			break;
		case 3:
			grid_pass(np, v, e, own, t, 3, sAE + k0, sEE + k0, sSE + k0);
			break;
		case 2:
			grid_pass(np, v, e, own, t, 2, sAE + k0, sEE + k0, sSE + k0);
			break;
		default:
			grid_pass(np, v, e, own, t, 1, sAE + k0, sEE + k0, sSE + k0);
			break;
		}
		k0 += kn;
	}
	for (int k = ng; k < ((ng + 3) & ~3); k++)
		sAE[k] = sEE[k] = sSE[k] = 0;
	for (int k0 = 0; k0 < ng; k0 += 4)
		*(fk_v4d *)(chi + k0) = fk_nnls2_chi2_4(SS, SA, AA, *(const fk_v4d *)(sAE + k0),
							*(const fk_v4d *)(sEE + k0),
							*(const fk_v4d *)(sSE + k0));
	for (int k = 1; k < ng; k++)
		if (chi[k] < chi[kb])
			kb = k;
	{
		struct fk_sums sums = { .AE = sAE[kb], .EE = sEE[kb], .SE = sSE[kb] };
		fk_nnls2(SS, SA, AA, &sums, &best);
	}
	out->t = job->grid_t[kb];
	if (kb > 0 && kb < ng - 1 && job->grid_t[kb + 1] == 2.0 * job->grid_t[kb] &&
	    job->grid_t[kb] == 2.0 * job->grid_t[kb - 1]) {
		/* Vertex in u = log2 t through (u_k, chi_k), k = kb-1, kb, kb+1
		 * (evenly spaced), at u_kb + s; t = t_kb 2^s by the call-free
		 * exp, so no libm result enters the fit here. */
		double curv = chi[kb - 1] - 2.0 * chi[kb] + chi[kb + 1];
		if (curv > 0) {
			double sh = fmin(fmax(0.5 * (chi[kb - 1] - chi[kb + 1]) / curv, -1.0), 1.0);
			double x = 0.6931471805599453 * (sh > 0 ? sh - 1.0 : sh);
			fk_vd e2 = fk_exp_neg(fk_splat(x));
			double t = job->grid_t[sh > 0 ? kb + 1 : kb] * e2[0];
			/* chi^2 and (k_d, q) there: the three sums of the grid (the
			 * t-derivative of eval_t() is not needed). */
			struct fk_sums sv = { 0 };
			grid_pass(np, v, e, 1, t, 1, &sv.AE, &sv.EE, &sv.SE);
			fk_nnls2(SS, SA, AA, &sv, &sol);
			if (sol.chi2 < best.chi2) {
				best = sol;
				out->t = t;
			}
		}
	}
	out->kd = best.kd;
	out->q = best.q;
	out->chi2 = best.chi2;
	out->chi2_diffuse = diffuse_chi2_of(d);
	out->ek_valid = 0;
	out->at_bound = 0;
}

/* The planar search at normal n0 and the joint fit's start from there,
 * into st (bases and predictions in slots slot0, slot1 of w). *chi2_diff
 * takes the diffuse-only chi^2 at n0. Returns -1 when n0 faces away from
 * the camera. */
FK_INLINE int start_at(const struct fit_job *job, const struct scratch *s, const struct pixel_in *px,
		       struct nwork *w, const double n0[3], int slot0, int slot1,
		       struct tilt *tf, struct lm_state *st, double *chi2_diff)
{
	const int n = job->L.n, np = FK_ROUND(n);
	struct planar_result pr;
	struct nbases *b = &w->bases[slot0];

	if (nv_of(n0, px->v) <= NV_MIN)
		return -1;
	normal_bases(np, s, &w->fx, px->v, n0, b);
	/* The planar search uses only samples lit under that normal (wlit).
	 * The diffuse sums of both weights in one pass, each as
	 * fk_diffuse_sums() forms them. */
	fk_vd aSS = { 0 }, aSA = { 0 }, aAA = { 0 }, lSS = { 0 }, lSA = { 0 }, lAA = { 0 };
	const fk_vd zero = { 0 };
	for (int j = 0; j < np; j += FK_LANES) {
		fk_vd Aj = fk_load(b->A + j), Sj = fk_load(w->S + j), wa = fk_load(w->wall + j);
		fk_vd wl = fk_select(fk_gt(Aj, zero), wa, zero);
		fk_store(w->wlit + j, wl);
		fk_vd waS = wa * Sj, wlS = wl * Sj;
		aSS += waS * Sj;
		aSA += waS * Aj;
		aAA += wa * Aj * Aj;
		lSS += wlS * Sj;
		lSA += wlS * Aj;
		lAA += wl * Aj * Aj;
	}
	const double da[3] = { fk_hsum(aSS), fk_hsum(aSA), fk_hsum(aAA) };
	const double dl[3] = { fk_hsum(lSS), fk_hsum(lSA), fk_hsum(lAA) };
	*chi2_diff = fmin(*chi2_diff, diffuse_chi2_of(da));
	struct scratch view = scratch_view(s, b, w->wlit);
	planar_start(job, &view, dl, &pr);

	memcpy(tf->n0, n0, sizeof(tf->n0));
	tangent_basis(tf->n0, tf->t1, tf->t2);
	st->cur = b;
	st->trial = &w->bases[slot1];
	st->pred = w->pred[slot0];
	st->pred_trial = w->pred[slot1];
	st->x[0] = pr.kd;
	st->x[2] = 1.0 / sqrt(pr.t);
	st->c = facet_c_norm2(st->x[2], &st->dc);
	st->cap = ks_cap(np, b, w->wall, w->fx.smax, st->c);
	st->x[1] = fmin(pr.q / st->c, st->cap);
	st->x[3] = st->x[4] = 0;
	st->chi2 = chi2_at(np, b, w->wall, w->S, st->x[0], st->x[1] * st->c,
			   1.0 / (st->x[2] * st->x[2]), st->pred);
	return 0;
}

static inline void swap_starts(struct lm_state *a, struct tilt *ta, struct lm_state *b,
			       struct tilt *tb)
{
	struct lm_state t = *a;
	struct tilt tt = *ta;
	*a = *b;
	*b = t;
	*ta = *tb;
	*tb = tt;
}

/* A joint fit that ends with chi^2 above the noise level (reduced chi^2
 * above this) or with sigma on a bound is repeated from the other start. */
#define GOOD_CHI2_RED 1.0

void FIT_ISA_NAME(facet_fit_normal_pixel)(const struct fit_job *job, struct scratch *s,
					  struct pixel_in *px, int n_usable, struct pixel_out *o)
{
	const int n = job->L.n, np = FK_ROUND(n);
	const struct facet_fit_setup *st = job->setup;
	struct nwork w;
	struct lm_state ls, ls2;
	struct tilt tf, tf2;
	double chi2_diff = INFINITY, cand[3];

	/* Copies padded to whole vectors with zero weight (the vector loops
	 * read the pads; scratch arrays are zero there already). */
	memcpy(w.wall, s->w, sizeof(double) * (size_t)np);
	memcpy(w.S, s->S, sizeof(double) * (size_t)np);
	pixel_fixed(np, s, px, st->eta_n, st->eta_k, &w.fx);
	w.fx.smax = usable_max(np, w.wall, w.S);

	/* Two starting normals: the half vector of the brightest samples (good
	 * when the lobe dominates) and photometric stereo (good when some LEDs
	 * are far from every specular direction; +z where it fails), computed
	 * only where needed. The planar search runs at the second only where
	 * the one at the first leaves chi^2 above the noise level; the better
	 * of the two starts the joint fit, and the other one is fitted too
	 * where that ends badly (GOOD_CHI2_RED, sigma on a bound). */
	double cand2[3];
	int have_pk = peak_half_vector(n, s, &w.fx, cand2) == 0;
	if (!have_pk)
		photometric_or_z(n, s, px->cam, cand);
	const double *first = have_pk ? cand2 : cand, *second = have_pk ? cand : NULL;
	const int dof = n_usable - 5;
	const double good = GOOD_CHI2_RED * (dof > 0 ? dof : 1);
	int ok = start_at(job, s, px, &w, first, 0, 1, &tf, &ls, &chi2_diff) == 0;
	int ok2 = 0, started2 = 0;
	if (second && !(ok && ls.chi2 <= good)) {
		started2 = 1;
		photometric_or_z(n, s, px->cam, cand);
		ok2 = start_at(job, s, px, &w, second, 2, 1, &tf2, &ls2, &chi2_diff) == 0;
		if (ok2 && (!ok || ls2.chi2 < ls.chi2)) {
			swap_starts(&ls, &tf, &ls2, &tf2);
			ok2 = ok;
			ok = 1;
		}
	}
	if (ok) {
		lm_run(job, s, &w.fx, px, &tf, w.wall, w.S, &ls, w.J);
		int bad = !(ls.chi2 <= good) ||
			  (ls.x[1] > 0 && (ls.x[2] <= st->sigma_min || ls.x[2] >= st->sigma_max));
		if (bad && second) {
			int keep = (int)(ls.cur - w.bases);
			if (!started2) {
				photometric_or_z(n, s, px->cam, cand);
				ok2 = start_at(job, s, px, &w, second, keep == 0 ? 1 : 0, 2, &tf2, &ls2,
					       &chi2_diff) == 0;
			} else if (ok2) {
				/* ls2's start is in its own slot; its trial slot is the
				 * one neither start holds now. */
				int free_slot = 3 - keep - (int)(ls2.cur - w.bases);
				ls2.trial = &w.bases[free_slot];
				ls2.pred_trial = w.pred[free_slot];
			}
			if (ok2) {
				lm_run(job, s, &w.fx, px, &tf2, w.wall, w.S, &ls2, w.J);
				if (ls2.chi2 < ls.chi2) {
					ls = ls2;
					tf = tf2;
				}
			}
		}
	}
	if (!ok) {
		o->status = FACET_PX_BAD_NORMAL;
		return;
	}

	/* Outputs at the final normal (ls.cur, its e at the final t). */
	const double *x = ls.x, *nrm = ls.cur->n;
	double chi2 = ls.chi2;
	struct scratch view = scratch_view(s, ls.cur, w.wall);
	chi2_diff = fmin(chi2_diff, diffuse_chi2(np, ls.cur, w.wall, w.S));
	double t = 1.0 / (x[2] * x[2]);
	double q = x[1] * ls.c;
	const int use[5] = { x[0] > 0, 1, 1, 1, 1 };
	const int p = 4 + use[0];
	struct pixel_verdict v;
	v.chi2 = chi2;
	v.chi2_diffuse = chi2_diff;
	v.dof = n_usable - p;
	v.q = q;
	v.t = t;
	v.bound = x[2] <= st->sigma_min * (1 + 1e-9) ? 1 : x[2] >= st->sigma_max * (1 - 1e-9) ? -1 : 0;
	v.n_peak = peak_samples(n, &view, w.wall, t);
	double chi2n = noise_chi2(n, &view, w.wall, x[0], q);
	v.structured = structured_residual(n, &view, w.wall, x[0], q, v.dof, chi2n);
	v.second_lobe_f = second_lobe_f(n, &view, w.wall, t, v.dof, chi2n);
	peak_scales(n, &view, w.wall, &v.smax, &v.bmax);
	/* Standard error of sigma from the full 5-parameter Fisher matrix (the
	 * normal's uncertainty included), scaled by the reduced chi2; k_d held
	 * when it sits on its bound. */
	v.sigma_err = NAN;
	if (q > 0 && v.dof > 0) {
		double var = spd_inverse_diag(5, ls.M, use, 2);
		v.sigma_err = var >= 0 ? sqrt(var * chi2 / v.dof) : NAN;
	}
	o->normal[0] = (float)nrm[0];
	o->normal[1] = (float)nrm[1];
	o->normal[2] = (float)nrm[2];
	o->bound = v.bound;
	pixel_finish(o, sigma_verdict(st, &v, x[2]), x[0], x[1], x[2], v.sigma_err,
		     residual_rel(n, &view, x[0], q), v.dof > 0 ? chi2 / v.dof : NAN);
}
