/* The order statistic behind the normal fit's robust photometric stereo
 * (select_kth() in model/fit_normals.c, a static function: this program
 * compiles that file in): for every size, rank and kind of data it must
 * return exactly the value a full sort puts at that rank, so that the fit
 * drops the same samples as a sort would. Kinds: continuous values, few
 * distinct values (ties everywhere), heavy tails (the specular samples),
 * one constant, and +inf among them (photometric_normal() marks the samples
 * out of the fit so). */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>

#include <cmocka.h>

#include "model/fit_normals.c"

enum { KINDS = 5 };

static uint64_t rng_state = 0x9e3779b97f4a7c15u;

static uint64_t rng(void)
{
	/* xorshift64*: reproducible, no libc state */
	rng_state ^= rng_state >> 12;
	rng_state ^= rng_state << 25;
	rng_state ^= rng_state >> 27;
	return rng_state * 0x2545f4914f6cdd1du;
}

static double uniform(void)
{
	return (double)(rng() >> 11) * 0x1p-53;
}

static double draw(int kind)
{
	switch (kind) {
	case 0:
		return uniform();
	case 1:
		return (double)(rng() % 5);
	case 2:
		return rng() % 8 == 0 ? 1e6 * uniform() : uniform();
	case 3:
		return 0.5;
	default:
		return rng() % 5 == 0 ? INFINITY : uniform();
	}
}

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return x < y ? -1 : x > y;
}

/* One array of m values of a kind, rank k: select_kth() and quickselect()
 * against qsort. */
static void check_one(int m, int k, int kind)
{
	double x[NL + FK_LANES - 1] AL64, q[NL + FK_LANES - 1], sorted[NL];
	for (int j = 0; j < m; j++)
		x[j] = q[j] = sorted[j] = draw(kind);
	qsort(sorted, (size_t)m, sizeof(double), cmp_double);
	double want = sorted[k];
	double got = select_kth(x, m, k);
	if (!(got == want))
		fail_msg("select_kth: m %d k %d kind %d: %.17g, sorted %.17g", m, k, kind, got, want);
	got = quickselect(q, m, k);
	if (!(got == want))
		fail_msg("quickselect: m %d k %d kind %d: %.17g, sorted %.17g", m, k, kind, got, want);
}

static void test_select_matches_sort(void **state)
{
	(void)state;
	for (int m = 1; m <= NL; m++)
		for (int kind = 0; kind < KINDS; kind++) {
			/* the MAD's rank, both ends, and random ranks */
			check_one(m, m / 2, kind);
			check_one(m, 0, kind);
			check_one(m, m - 1, kind);
			for (int r = 0; r < 8; r++)
				check_one(m, (int)(rng() % (uint64_t)m), kind);
		}
}

/* The sizes photometric stereo sees (96 lights, some out of the fit as
 * +inf), many times over: the counting passes' brackets get every kind of
 * split. */
static void test_select_photometric_sizes(void **state)
{
	(void)state;
	for (int it = 0; it < 20000; it++) {
		int m = 64 + (int)(rng() % 33), kind = (int)(rng() % KINDS);
		check_one(m, m / 2, kind);
	}
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_select_matches_sort),
		cmocka_unit_test(test_select_photometric_sizes),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
