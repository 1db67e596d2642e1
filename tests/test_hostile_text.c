/* common/parse.c text and number helpers that guard against hostile input: UTF-8
 * validation, cutting on a character boundary, escaping for terminals and
 * JSON, decimal-only numbers that accept subnormals. */
#include <errno.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include <cmocka.h>

#include "common/parse.h"

static void test_utf8_valid(void **state)
{
	size_t at = 99;
	(void)state;
	assert_true(facet_utf8_valid("caf\xc3\xa9 \xe2\x82\xac \xf0\x9f\x98\x80", 14, &at));
	assert_false(facet_utf8_valid("caf\xe9", 4, &at));
	assert_int_equal(at, 3);
	assert_false(facet_utf8_valid("a\xc3", 2, &at));          /* cut in half */
	assert_int_equal(at, 1);
	assert_false(facet_utf8_valid("\xc0\xaf", 2, &at));       /* overlong '/' */
	assert_false(facet_utf8_valid("\xed\xa0\x80", 3, &at));   /* surrogate */
	assert_false(facet_utf8_valid("\xf4\x90\x80\x80", 4, &at)); /* above U+10FFFF */
	assert_false(facet_utf8_valid("a\0b", 3, &at));           /* NUL */
	assert_int_equal(at, 1);
}

static void test_utf8_prefix(void **state)
{
	(void)state;
	/* "a" + e-acute x 40: a 64-byte cut would split the 32nd e-acute */
	char s[100] = "a";
	for (int i = 0; i < 40; i++)
		strcat(s, "\xc3\xa9");
	assert_int_equal(facet_utf8_prefix(s, 64), 63);
	assert_int_equal(facet_utf8_prefix(s, 63), 63);
	assert_int_equal(facet_utf8_prefix(s, 1000), 81);
	assert_int_equal(facet_utf8_prefix("ab\xe9z", 3), 3);     /* a bad byte is one unit */
}

static void test_escape(void **state)
{
	char out[32];
	(void)state;
	assert_int_equal(facet_escape_text("a\x1b[2J\n\\\xe9\xc3\xa9", 10, out, sizeof(out)), 20);
	assert_string_equal(out, "a\\x1b[2J\\x0a\\\\\\xe9\xc3\xa9");
	/* cut at a boundary: never half an escape or half a character */
	facet_escape_text("ab\x1b", 3, out, 5);
	assert_string_equal(out, "ab");
	facet_escape_text("a\xc3\xa9\xc3\xa9", 5, out, 5);
	assert_string_equal(out, "a\xc3\xa9");
	assert_true(facet_has_ctrl("a\x7f"));
	assert_false(facet_has_ctrl("a\xc3\xa9 b"));
}

static void test_numbers(void **state)
{
	double v = 0;
	(void)state;
	assert_int_equal(facet_parse_double("0x1p9", &v), -EINVAL);   /* as strtol refuses 0x80 */
	assert_int_equal(facet_parse_double(" -0X10 ", &v), -EINVAL);
	assert_int_equal(facet_parse_double("1e-320", &v), 0);        /* subnormal: finite */
	assert_true(v > 0 && v < 1e-319);
	assert_int_equal(facet_parse_double("1e-400", &v), -ERANGE);  /* rounds to 0 */
	assert_int_equal(facet_parse_double("1e400", &v), -ERANGE);
	assert_int_equal(facet_parse_double("nan", &v), -ERANGE);
	assert_int_equal(facet_parse_double("0", &v), 0);
	assert_true(v == 0);
	assert_int_equal(facet_parse_double("2.5e3", &v), 0);
	assert_true(v == 2500);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_utf8_valid),
		cmocka_unit_test(test_utf8_prefix),
		cmocka_unit_test(test_escape),
		cmocka_unit_test(test_numbers),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
