/* Unit tests of common/buf: the capacity starts at "first" and doubles
 * until the need fits, the contents are kept, a need that already fits
 * changes nothing, a need no size_t can double to is refused. */
#include <errno.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "common/buf.h"

static void test_grow_and_keep(void **state)
{
	char *b = NULL;
	size_t cap = 0;

	(void)state;
	assert_int_equal(facet_buf_reserve(&b, &cap, 10, 16), 0);
	assert_non_null(b);
	assert_int_equal(cap, 16);
	memcpy(b, "0123456789abcdef", 16);
	assert_int_equal(facet_buf_reserve(&b, &cap, 16, 16), 0);   /* fits: unchanged */
	assert_int_equal(cap, 16);
	assert_int_equal(facet_buf_reserve(&b, &cap, 17, 16), 0);
	assert_int_equal(cap, 32);
	assert_int_equal(facet_buf_reserve(&b, &cap, 100, 16), 0);  /* 32 -> 64 -> 128 */
	assert_int_equal(cap, 128);
	assert_memory_equal(b, "0123456789abcdef", 16);
	free(b);
}

static void test_too_large(void **state)
{
	char *b = NULL;
	size_t cap = 0;

	(void)state;
	assert_int_equal(facet_buf_reserve(&b, &cap, 8, 8), 0);
	char *before = b;
	assert_int_equal(facet_buf_reserve(&b, &cap, SIZE_MAX, 8), -ENOMEM);
	assert_ptr_equal(b, before);
	assert_int_equal(cap, 8);
	free(b);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_grow_and_keep),
		cmocka_unit_test(test_too_large),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
