/* One scratch directory per cmocka test group: made under /tmp by the
 * group setup, removed with everything in it by the teardown. */
#ifndef FACET_TESTS_TMPDIR_H
#define FACET_TESTS_TMPDIR_H

extern char facet_test_tmpdir[256];

int facet_test_tmpdir_setup(void **state);
int facet_test_tmpdir_teardown(void **state);

#endif
