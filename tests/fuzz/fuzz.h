/* Shared by the libFuzzer harnesses in tests/fuzz/ (see README.md there).
 * Each harness defines FUZZ_ENTRY (LLVMFuzzerTestOneInput unless the
 * regression test renames it to link them all into one program). */
#include <stddef.h>
#include <stdint.h>

#ifndef FUZZ_ENTRY
#define FUZZ_ENTRY LLVMFuzzerTestOneInput
#endif

/* outside the include guard: one prototype per (renamed) entry point */
int FUZZ_ENTRY(const uint8_t *data, size_t size);

#ifndef FACET_TESTS_FUZZ_H
#define FACET_TESTS_FUZZ_H

/* An anonymous regular file (memfd) holding data, offset 0; -1 on failure. */
int fuzz_memfd(const uint8_t *data, size_t size);
/* A private directory, made once per process (for frame-set inputs). */
const char *fuzz_tmpdir(void);

#endif
