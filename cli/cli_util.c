#include "cli/cli_util.h"

#include <string.h>

int facet_cli_load_config(const char *who, const char *path, struct facet_config **out)
{
	struct facet_config_errors errs = { 0 };
	int r = facet_config_load(path, out, &errs);
	if (r < 0) {
		if (errs.n == 0)
			fprintf(stderr, "%s: %s: %s\n", who, path, strerror(-r));
		for (size_t i = 0; i < errs.n; i++)
			fprintf(stderr, "%s: %s\n", who, errs.lines[i]);
	}
	facet_config_errors_free(&errs);
	return r;
}
