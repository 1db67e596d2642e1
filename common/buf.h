/* Growable byte buffers: room for more bytes, the capacity doubling. */
#ifndef FACET_COMMON_BUF_H
#define FACET_COMMON_BUF_H

#include <stddef.h>

/* Makes *buf (of *cap bytes) hold at least need bytes, keeping its
 * contents: the capacity doubles, from *cap or from first when the buffer
 * is empty, until need fits. Returns 0, or -ENOMEM with *buf and *cap as
 * they were. */
int facet_buf_reserve(char **buf, size_t *cap, size_t need, size_t first);

#endif
