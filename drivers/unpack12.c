/* 12-bit packed pixels (GigE Vision / PFNC) to 16-bit DN, for the aravis
 * driver; outside its module so that its unit test needs no Aravis. */
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "drivers/camera.h"

void facet_aravis_unpack12(const uint8_t *src, uint16_t *dst, size_t n, bool pfnc)
{
	/* 2 pixels in 3 bytes; an odd last pixel has only its 2 bytes. */
	for (size_t i = 0; i < n; i += 2, src += 3) {
		if (pfnc) {          /* PFNC Mono12p: LSB first */
			dst[i] = (uint16_t)(src[0] | (src[1] & 0x0f) << 8);
			if (i + 1 < n)
				dst[i + 1] = (uint16_t)(src[1] >> 4 | src[2] << 4);
		} else {             /* GigE Vision Mono12Packed */
			dst[i] = (uint16_t)(src[0] << 4 | (src[1] & 0x0f));
			if (i + 1 < n)
				dst[i + 1] = (uint16_t)(src[2] << 4 | src[1] >> 4);
		}
	}
}
