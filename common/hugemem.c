#include "common/hugemem.h"

#include <stdlib.h>
#ifdef __GLIBC__
#include <malloc.h>
#endif
#include <sys/mman.h>

void *facet_alloc_huge(size_t bytes)
{
	const size_t huge = (size_t)2 << 20;
	size_t pages = bytes / huge;
	void *p;

	/* A partial last page is a huge page too when it is at least 3/8
	 * full, or, in a buffer under 2 MiB, an eighth full: one 2 MiB fault
	 * costs about what 10-15 faults of 4 KiB pages do on a virtual
	 * machine (~0.14 ms against 11-14 us each, measured on this project's
	 * VM), so a 256 KiB buffer filled page by page costs more than a huge
	 * page. At most 1.25 MiB (1.75 MiB in buffers under 2 MiB) are then
	 * resident without ever being written. */
	size_t tail = bytes % huge;
	if (pages == 0 ? tail >= huge / 8 : tail >= huge / 8 * 3)
		pages++;
	if (pages == 0)
		return malloc(bytes);
	p = aligned_alloc(huge, (bytes + huge - 1) / huge * huge);
#ifdef MADV_HUGEPAGE
	if (p)
		madvise(p, pages * huge, MADV_HUGEPAGE);
#endif
	return p;
}

void facet_malloc_policy(void)
{
#ifdef __GLIBC__
	mallopt(M_MMAP_THRESHOLD, 4 << 20);
	mallopt(M_TRIM_THRESHOLD, 32 << 20);
#endif
}
