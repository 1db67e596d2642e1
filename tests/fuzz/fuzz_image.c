/* libFuzzer harness: io/image.c's decoders on an in-memory file, both
 * paths (native image and the merge's float sink with an expected size).
 * Built three times with FUZZ_FORMAT pinning the format (1 PNG, 2 TIFF,
 * 3 PGM): the input's first bytes are replaced by the format's magic so
 * every run reaches that decoder. */
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "io/image.h"
#include "tests/fuzz/fuzz.h"

#if FUZZ_FORMAT == 1
#define FUZZ_MAGIC "\x89PNG\r\n\x1a\n"
#elif FUZZ_FORMAT == 2
#define FUZZ_MAGIC "II*"   /* and a NUL: the terminator below */
#elif FUZZ_FORMAT == 3
#define FUZZ_MAGIC "P5"
#else
#error "FUZZ_FORMAT must be 1 (PNG), 2 (TIFF) or 3 (PGM)"
#endif

int FUZZ_ENTRY(const uint8_t *data, size_t size)
{
	static const char magic[] = FUZZ_MAGIC;
	const size_t m = sizeof(magic) - (FUZZ_FORMAT == 2 ? 0 : 1);
	struct facet_err err = { "" };
	struct facet_image img;
	uint8_t *buf;
	int fd;

	if (size < m || size > (1u << 20))
		return 0;
	buf = malloc(size);
	if (!buf)
		return 0;
	memcpy(buf, data, size);
	memcpy(buf, magic, m);
	fd = fuzz_memfd(buf, size);
	free(buf);
	if (fd < 0)
		return 0;
	if (facet_image_read_fd(fd, "fuzz", 0, 0, NULL, &img, &err) == 0) {
		/* the same file into a float buffer of its own size */
		float *f = malloc((size_t)img.width * (size_t)img.height * sizeof(float));
		if (f && img.width <= 4096 && img.height <= 4096)
			facet_image_read_f32_fd(fd, "fuzz", img.width, img.height, f, NULL, &err);
		free(f);
		facet_image_free(&img);
	}
	close(fd);
	return 0;
}
#undef FUZZ_MAGIC
