#include "common/hugemem.h"

#include <stdlib.h>
#include <sys/mman.h>

void *facet_alloc_huge(size_t bytes)
{
	const size_t huge = (size_t)2 << 20;
	void *p;

	if (bytes < huge)
		return malloc(bytes);
	p = aligned_alloc(huge, (bytes + huge - 1) / huge * huge);
#ifdef MADV_HUGEPAGE
	if (p)
		madvise(p, bytes / huge * huge, MADV_HUGEPAGE);
#endif
	return p;
}
