/* Helpers for the harnesses (tests/fuzz/fuzz.h). */
#include <stdio.h>
#include <stdlib.h>
#include <sys/mman.h>
#include <unistd.h>

#include "tests/fuzz/fuzz.h"

int fuzz_memfd(const uint8_t *data, size_t size)
{
	int fd = memfd_create("fuzz", MFD_CLOEXEC);
	size_t off = 0;

	if (fd < 0)
		return -1;
	while (off < size) {
		ssize_t n = write(fd, data + off, size - off);
		if (n <= 0) {
			close(fd);
			return -1;
		}
		off += (size_t)n;
	}
	if (lseek(fd, 0, SEEK_SET) < 0) {
		close(fd);
		return -1;
	}
	return fd;
}

static char fuzz_dir[64];

static void fuzz_rmdir(void)
{
	char path[128];

	snprintf(path, sizeof(path), "%s/frameset.json", fuzz_dir);
	unlink(path);
	rmdir(fuzz_dir);
}

const char *fuzz_tmpdir(void)
{
	if (!fuzz_dir[0]) {
		/* tmpfs where there is one: a file is written for every input */
		snprintf(fuzz_dir, sizeof(fuzz_dir), "/dev/shm/facet-fuzz-XXXXXX");
		if (!mkdtemp(fuzz_dir)) {
			snprintf(fuzz_dir, sizeof(fuzz_dir), "/tmp/facet-fuzz-XXXXXX");
			if (!mkdtemp(fuzz_dir))
				abort();
		}
		atexit(fuzz_rmdir);
	}
	return fuzz_dir;
}
