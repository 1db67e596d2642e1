/* Large buffers on transparent huge pages, where the kernel offers them to
 * who asks ("madvise" mode): a fresh 4 KiB page costs a page fault of
 * several microseconds on a virtual machine, so filling a few megabytes
 * page by page costs milliseconds that one 2 MiB fault does not. */
#ifndef FACET_COMMON_HUGEMEM_H
#define FACET_COMMON_HUGEMEM_H

#include <stddef.h>

/* 2 MiB-aligned, with the whole 2 MiB pages inside the buffer asked for as
 * huge pages, and the last, partial one when it is at least 3/8 full (a
 * quarter in a buffer under 2 MiB: 512 KiB of 4 KiB faults cost more
 * than one huge page), so the resident size stays within 1.25 MiB of the
 * bytes written (1.5 MiB under 2 MiB); malloc() when there is no such
 * page. Free with free(). */
void *facet_alloc_huge(size_t bytes);

#endif
