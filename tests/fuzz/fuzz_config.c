/* libFuzzer harness: config/config.c, the whole facet.conf parser and
 * validator (facet_config_load_string), then the dump of what it accepted. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "config/config.h"
#include "tests/fuzz/fuzz.h"

int FUZZ_ENTRY(const uint8_t *data, size_t size)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	char *text = malloc(size + 1);

	if (!text)
		return 0;
	memcpy(text, data, size);
	text[size] = '\0';
	if (facet_config_load_string(text, "fuzz.conf", "/nonexistent", &cfg, &errs) == 0) {
		FILE *f = fopen("/dev/null", "w");
		if (f) {
			facet_config_dump(cfg, f);
			fclose(f);
		}
		facet_config_free(cfg);
	}
	facet_config_errors_free(&errs);
	free(text);
	return 0;
}
