/* libFuzzer harness: io/frameset.c's manifest reader (size limit, JSON,
 * every field) on DIR/frameset.json, then the check against a fixed
 * configuration (no frame files exist: the file check must fail cleanly). */
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "io/frameset.h"
#include "tests/fuzz/fuzz.h"

static struct facet_config *fuzz_manifest_cfg(void)
{
	static struct facet_config *cfg;
	static const char text[] =
		"[camera]\ndriver = replay\ndevice = .\nwidth = 4\nheight = 3\nbit_depth = 12\n"
		"exposures_us = 1000, 8000\nfx = 10\nfy = 10\ncx = 1.5\ncy = 1\nf_number = 4\n"
		"position = 0, 0, 300\nlook_at = 0, 0, 0\nup = 0, 1, 0\n"
		"[sample]\nrefractive_index = 1.5\n[acquisition]\nlight_driver = sim\n"
		"[light L1]\nposition = 0, 100, 300\nintensity = 1\n"
		"[light L2]\nposition = 100, 0, 300\nintensity = 1\n"
		"[light L3]\nposition = 0, -100, 300\nintensity = 1\n[fit]\nmin_samples = 3\n";
	struct facet_config_errors errs = { 0 };

	if (!cfg && facet_config_load_string(text, "fuzz.conf", "/", &cfg, &errs) < 0)
		abort();   /* the harness's own configuration must be valid */
	facet_config_errors_free(&errs);
	return cfg;
}

int FUZZ_ENTRY(const uint8_t *data, size_t size)
{
	const char *dir = fuzz_tmpdir();
	struct facet_err err = { "" };
	struct facet_frameset *fs;
	char path[128];
	int fd;

	snprintf(path, sizeof(path), "%s/frameset.json", dir);
	fd = open(path, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
	if (fd < 0)
		return 0;
	if (write(fd, data, size) != (ssize_t)size) {
		close(fd);
		return 0;
	}
	close(fd);
	if (facet_frameset_read(dir, &fs, &err) == 0) {
		facet_frameset_check_config(fs, fuzz_manifest_cfg(), &err);
		facet_frameset_free(fs);
	}
	return 0;
}
