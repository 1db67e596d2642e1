/* tool_mapdiff A B MAX_REL: compares the float32 maps of two result
 * directories (the same frame set fitted on two machines): the same size,
 * NaN at the same pixels, and |a - b| <= MAX_REL * max(|a|, |b|) elsewhere.
 * Prints one line per map with the largest relative difference; exits 1
 * when a map differs by more, is missing from B, or cannot be read. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <unistd.h>

#include "io/image.h"

static const char *const maps[] = { "sigma_alpha", "sigma_alpha_err", "k_d", "k_s", "residual",
				    "normal" };

/* 0 within limit, 1 beyond, -1 unreadable or a different shape. */
static int compare(const char *a_dir, const char *b_dir, const char *name, double max_rel)
{
	char pa[4096], pb[4096];
	struct facet_image a = { 0 }, b = { 0 };
	struct facet_err err = { "" };
	double worst = 0.0;
	size_t n, finite = 0, nan_mismatch = 0;
	int r = -1;

	snprintf(pa, sizeof(pa), "%s/%s.tiff", a_dir, name);
	snprintf(pb, sizeof(pb), "%s/%s.tiff", b_dir, name);
	if (access(pa, F_OK) != 0)
		return 0;                        /* not written (normal without fit_normals) */
	if (facet_map_read(pa, &a, &err) < 0 || facet_map_read(pb, &b, &err) < 0) {
		printf("%s: %s\n", name, err.msg);
		goto out;
	}
	if (a.width != b.width || a.height != b.height || a.channels != b.channels) {
		printf("%s: %dx%dx%d against %dx%dx%d\n", name, a.width, a.height, a.channels,
		       b.width, b.height, b.channels);
		goto out;
	}
	n = (size_t)a.width * (size_t)a.height * (size_t)a.channels;
	for (size_t i = 0; i < n; i++) {
		double x = ((const float *)a.data)[i], y = ((const float *)b.data)[i];
		double m = fmax(fabs(x), fabs(y));
		if (isnan(x) || isnan(y)) {
			nan_mismatch += isnan(x) != isnan(y);
			continue;
		}
		finite++;
		if (m > 0 && fabs(x - y) / m > worst)
			worst = fabs(x - y) / m;
	}
	r = nan_mismatch > 0 || worst > max_rel;
	printf("%s %s: %zu finite values, %zu NaN mismatches, max relative difference %.3g (limit %g)\n",
	       r ? "FAIL" : "ok  ", name, finite, nan_mismatch, worst, max_rel);
out:
	facet_image_free(&a);
	facet_image_free(&b);
	return r;
}

int main(int argc, char **argv)
{
	int bad = 0;

	if (argc != 4) {
		fprintf(stderr, "usage: tool_mapdiff RESULT_A RESULT_B MAX_REL\n");
		return 2;
	}
	for (size_t i = 0; i < sizeof(maps) / sizeof(maps[0]); i++)
		bad |= compare(argv[1], argv[2], maps[i], atof(argv[3])) != 0;
	return bad;
}
