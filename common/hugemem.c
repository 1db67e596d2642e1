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
	return p;
}

void facet_malloc_policy(void)
{
#ifdef __GLIBC__
	mallopt(M_MMAP_THRESHOLD, 4 << 20);
	mallopt(M_TRIM_THRESHOLD, 32 << 20);
#endif
}
