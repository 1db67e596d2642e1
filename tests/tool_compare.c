/* Compares a fit's maps with the ground truth that `facet render --truth`
 * wrote beside the frames, per vertical region (the --sigma-regions
 * stripes), and optionally checks limits.
 *
 * usage: tool_compare RESULT_DIR FRAMESET_DIR N_REGIONS
 *            [--max-median R] [--max-p90 R] [--max-kd R] [--max-ks R]
 *            [--max-normal-deg D] [--cap-deg D]
 * Relative errors are |fit - true| / true. Region statistics use pixels
 * whose centre lies inside the stripe with a 3-pixel margin (the rendered
 * value at a stripe edge belongs to one stripe only). Prints one line per
 * region and exits 1 when a limit is exceeded. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "common/parse.h"
#include "io/image.h"
#include "model/reflectance.h"

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return x < y ? -1 : x > y;
}

static double quantile(double *v, size_t n, double q)
{
	if (n == 0)
		return NAN;
	qsort(v, n, sizeof(double), cmp_double);
	double pos = q * (double)(n - 1);
	size_t i = (size_t)pos;
	double f = pos - (double)i;
	return i + 1 < n ? v[i] * (1 - f) + v[i + 1] * f : v[i];
}

static float *load(const char *dir, const char *name, int *w, int *h, int channels)
{
	char path[4096];
	struct facet_image img;
	struct facet_err err = { "" };
	snprintf(path, sizeof(path), "%s/%s", dir, name);
	if (facet_map_read(path, &img, &err) < 0) {
		fprintf(stderr, "tool_compare: %s\n", err.msg);
		return NULL;
	}
	if (img.type != FACET_SAMPLE_F32 || img.channels != channels) {
		fprintf(stderr, "tool_compare: %s: not a float32 map\n", path);
		facet_image_free(&img);
		return NULL;
	}
	*w = img.width;
	*h = img.height;
	return img.data;
}

struct limits {
	double median, p90, kd, ks, normal_deg, cap_deg;
};

/* Mean angle between fitted and true normals over fitted pixels whose true
 * normal is tilted at most cap_deg from +z. Returns NAN when unavailable. */
static double normal_error(const char *result, const char *frames, double cap_deg, size_t *count)
{
	int w, h, w2, h2;
	float *n = load(result, "normal.tiff", &w, &h, 3);
	float *t = load(frames, "truth_normal.tiff", &w2, &h2, 3);
	double sum = 0, worst = 0, *angles;
	*count = 0;
	if (!n || !t || w != w2 || h != h2 || !(angles = malloc(sizeof(double) * (size_t)w * (size_t)h))) {
		free(n);
		free(t);
		return NAN;
	}
	for (size_t p = 0; p < (size_t)w * (size_t)h; p++) {
		const float *a = n + 3 * p, *b = t + 3 * p;
		if (!isfinite(a[0]) || !isfinite(b[0]) || acos(fmin(1.0, b[2])) > cap_deg * FACET_DEG)
			continue;
		double cx = a[1] * b[2] - a[2] * b[1], cy = a[2] * b[0] - a[0] * b[2], cz = a[0] * b[1] - a[1] * b[0];
		double ang = atan2(sqrt(cx * cx + cy * cy + cz * cz), a[0] * b[0] + a[1] * b[1] + a[2] * b[2]);
		sum += ang;
		worst = fmax(worst, ang);
		angles[(*count)++] = ang;
	}
	free(n);
	free(t);
	double p99 = quantile(angles, *count, 0.99);
	free(angles);
	printf("normals: %zu pixels (true tilt <= %.0f deg): mean angular error %.4f deg, p99 %.4f deg, worst %.4f deg\n",
	       *count, cap_deg, *count ? sum / (double)*count / FACET_DEG : NAN, p99 / FACET_DEG,
	       worst / FACET_DEG);
	return *count ? sum / (double)*count / FACET_DEG : NAN;
}

int main(int argc, char **argv)
{
	struct limits lim = { INFINITY, INFINITY, INFINITY, INFINITY, NAN, 90 };
	long nreg;
	int w, h, w2, h2, failed = 0;

	if (argc < 4 || facet_parse_long(argv[3], &nreg) < 0 || nreg < 1) {
		fprintf(stderr, "usage: tool_compare RESULT FRAMESET N_REGIONS [--max-median R] [--max-p90 R] [--max-kd R] [--max-ks R]\n");
		return 2;
	}
	for (int i = 4; i + 1 < argc; i += 2) {
		double v;
		if (facet_parse_double(argv[i + 1], &v) < 0)
			return 2;
		if (!strcmp(argv[i], "--max-median"))
			lim.median = v;
		else if (!strcmp(argv[i], "--max-p90"))
			lim.p90 = v;
		else if (!strcmp(argv[i], "--max-kd"))
			lim.kd = v;
		else if (!strcmp(argv[i], "--max-ks"))
			lim.ks = v;
		else if (!strcmp(argv[i], "--max-normal-deg"))
			lim.normal_deg = v;
		else if (!strcmp(argv[i], "--cap-deg"))
			lim.cap_deg = v;
		else
			return 2;
	}
	float *sig = load(argv[1], "sigma_alpha.tiff", &w, &h, 1);
	float *kd = load(argv[1], "k_d.tiff", &w2, &h2, 1);
	float *ks = load(argv[1], "k_s.tiff", &w2, &h2, 1);
	float *tsig = load(argv[2], "truth_sigma.tiff", &w2, &h2, 1);
	float *tkd = load(argv[2], "truth_kd.tiff", &w2, &h2, 1);
	float *tks = load(argv[2], "truth_ks.tiff", &w2, &h2, 1);
	if (!sig || !kd || !ks || !tsig || !tkd || !tks || w != w2 || h != h2) {
		fprintf(stderr, "tool_compare: missing or mismatched maps\n");
		return 1;
	}
	size_t npix = (size_t)w * (size_t)h;
	/* With a cap, only pixels whose true normal is within it count (the
	 * LED dome samples the specular lobe there). */
	float *tnorm = NULL;
	if (lim.cap_deg < 90)
		tnorm = load(argv[2], "truth_normal.tiff", &w2, &h2, 3);
	double *es = malloc(npix * sizeof(double)), *ed = malloc(npix * sizeof(double));
	double *ek = malloc(npix * sizeof(double));
	printf("region  true_sigma  fitted   median_fit  med|err|   p90|err|   kd_err     ks_err     (fraction)\n");
	for (long r = 0; r < nreg; r++) {
		size_t n = 0, nall = 0;
		double x0 = (double)w * (double)r / (double)nreg, x1 = (double)w * (double)(r + 1) / (double)nreg;
		double truth = NAN;
		double *fitv = malloc(npix * sizeof(double));
		size_t nf = 0;
		for (int y = 0; y < h; y++)
			for (int x = 0; x < w; x++) {
				size_t p = (size_t)y * (size_t)w + (size_t)x;
				if (x < x0 + 3 || x > x1 - 4 || !isfinite(tsig[p]))
					continue;
				if (tnorm && acos(fmin(1.0, tnorm[3 * p + 2])) > lim.cap_deg * FACET_DEG)
					continue;
				nall++;
				truth = tsig[p];
				if (!isfinite(sig[p]))
					continue;
				fitv[nf++] = sig[p];
				es[n] = fabs(sig[p] - tsig[p]) / tsig[p];
				ed[n] = fabs(kd[p] - tkd[p]) / tkd[p];
				ek[n] = fabs(ks[p] - tks[p]) / tks[p];
				n++;
			}
		double med = quantile(es, n, 0.5), p90 = quantile(es, n, 0.9);
		double mkd = quantile(ed, n, 0.5), mks = quantile(ek, n, 0.5);
		double mfit = quantile(fitv, nf, 0.5);
		free(fitv);
		int bad = n == 0 || n < nall * 9 / 10 || med > lim.median || p90 > lim.p90 ||
			  mkd > lim.kd || mks > lim.ks;
		printf("%-7ld %8.3f deg %7zu/%-7zu %8.4f deg %9.5f%% %9.4f%% %9.5f%% %9.5f%%%s\n", r,
		       truth / FACET_DEG, n, nall, mfit / FACET_DEG, 100 * med, 100 * p90, 100 * mkd,
		       100 * mks, bad ? "   <-- exceeds limit" : "");
		failed |= bad;
	}
	if (!isnan(lim.normal_deg)) {
		size_t cnt;
		double ne = normal_error(argv[1], argv[2], lim.cap_deg, &cnt);
		if (!(ne <= lim.normal_deg) || cnt == 0) {
			printf("normals: exceed %.3f deg limit\n", lim.normal_deg);
			failed = 1;
		}
	}
	free(tnorm);
	free(es);
	free(ed);
	free(ek);
	free(sig);
	free(kd);
	free(ks);
	free(tsig);
	free(tkd);
	free(tks);
	return failed ? 1 : 0;
}
