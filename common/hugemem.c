#include "common/hugemem.h"

#include <stdlib.h>
#include <sys/mman.h>

void *facet_alloc_huge(size_t bytes)
{
	const size_t huge = (size_t)2 << 20;
	size_t pages = bytes / huge;
	void *p;

	/* A last page at least 1/4 full is a huge page too (at most 1.5 MiB
	 * resident that is never written): one 2 MiB fault costs about what
	 * 10-15 faults of 4 KiB pages do on a virtual machine (~0.14 ms
	 * against 11-14 us each, measured on this project's VM), so filling
	 * 512 KiB page by page costs more than a whole huge page. */
	if (bytes % huge >= huge / 4)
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
