/* Large buffers on transparent huge pages, where the kernel offers them to
 * who asks ("madvise" mode): a fresh 4 KiB page costs a page fault of
 * several microseconds on a virtual machine, so filling a few megabytes
 * page by page costs milliseconds that one 2 MiB fault does not. */
#ifndef FACET_COMMON_HUGEMEM_H
#define FACET_COMMON_HUGEMEM_H

#include <stddef.h>

/* 2 MiB-aligned, with the whole 2 MiB pages inside the buffer asked for as
 * huge pages, and the last, partial one when it is at least 3/4 full (the
 * resident size stays within 512 KiB of the bytes written); malloc() when
 * there is no such page. Free with free(). Small buffers are better
 * joined into one block than rounded up: a 2 MiB page costs one fault
 * where 512 4 KiB pages cost 512 (11-14 us each on this project's VM,
 * ~0.14 ms for the huge page). */
void *facet_alloc_huge(size_t bytes);

/* The allocator's policy in a process that fits frame sets (facet,
 * facetd): blocks of 4 MiB or more (frames of 2 Mpx and up, every huge-
 * page buffer with its alignment) are mappings of their own, returned to
 * the system when freed, and up to 32 MiB freed at the top of a heap stay
 * there for reuse (the merge's PNG files of up to 2 MiB, read whole, one
 * after another). glibc by default raises its mmap threshold (up
 * to 32 MiB) each time a large block is freed, after which frame-sized
 * blocks come from the heap and the fragments around them stay resident
 * (3-7 MiB more at the peak of the 5 Mpx masked fit); and it trims a
 * heap above 128 KiB, so a freed buffer reused later is faulted in again
 * page by page. Call once, first thing in main(), before any thread. */
void facet_malloc_policy(void);

#endif
