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

	/* A last page at least 3/4 full is a huge page too (at most 512 KiB
	 * resident that is never written). */
	if (bytes % huge >= huge / 4 * 3)
		pages++;
	if (pages == 0)
		return malloc(bytes);
	p = aligned_alloc(huge, (bytes + huge - 1) / huge * huge);
#ifdef MADV_HUGEPAGE
	if (p)
		madvise(p, pages * huge, MADV_HUGEPAGE);
#endif
#ifdef MADV_POPULATE_WRITE
	/* The small pages of a last, partial huge page: mapped now, in one
	 * call, rather than by a page fault each as they are first written
	 * (on this project's VM a fault costs 11-14 us, populating about a
	 * tenth of that; the merge's signals at 320x240 end in 166 of them).
	 * Every buffer here is written whole, so nothing extra becomes
	 * resident. Older kernels refuse the advice (EINVAL): faults then. */
	if (p && bytes > pages * huge) {
		const size_t small = 4096, tail = pages * huge;
		madvise((char *)p + tail, (bytes - tail + small - 1) / small * small, MADV_POPULATE_WRITE);
	}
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
