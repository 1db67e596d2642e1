#include "tests/helpers/tmpdir.h"

#include <stdio.h>
#include <stdlib.h>

#include "common/fsutil.h"

char facet_test_tmpdir[256];

int facet_test_tmpdir_setup(void **state)
{
	(void)state;
	snprintf(facet_test_tmpdir, sizeof(facet_test_tmpdir), "/tmp/facet-test-XXXXXX");
	return mkdtemp(facet_test_tmpdir) ? 0 : -1;
}

int facet_test_tmpdir_teardown(void **state)
{
	(void)state;
	return facet_rmtree(facet_test_tmpdir) == 0 ? 0 : -1;
}
