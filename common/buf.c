/* Growable byte buffers (buf.h). */
#include "common/buf.h"

#include <errno.h>
#include <stdint.h>
#include <stdlib.h>

int facet_buf_reserve(char **buf, size_t *cap, size_t need, size_t first)
{
	size_t c = *cap ? *cap : (first ? first : 1);
	char *p;

	if (need <= *cap)
		return 0;
	while (c < need) {
		if (c > SIZE_MAX / 2)
			return -ENOMEM;
		c *= 2;
	}
	if (!(p = realloc(*buf, c)))
		return -ENOMEM;
	*buf = p;
	*cap = c;
	return 0;
}
