/* Bayer mosaic -> luminance, shared by the v4l2 and libcamera drivers.
 *
 * Output size = input size, and output pixel (x, y) is centred on input
 * pixel (x, y): it is the mean of the four 2x2 blocks that contain (x, y),
 * i.e. the 3x3 binomial kernel
 *     1 2 1
 *     2 4 2   / 16
 *     1 2 1
 * centred there. Every 2x2 block of a Bayer mosaic (any order) holds one
 * R, two G and one B, so the result is (R + 2G + B) / 4 of the
 * neighbourhood at every site, rounded to nearest, and stays within the
 * input range. At the borders the mosaic is mirrored about the edge pixel
 * (index -1 reads 1, index w reads w - 2), which keeps the colour phase. */
#include "drivers/camera.h"

static int mirror(int i, int n)
{
	return i < 0 ? 1 : i >= n ? n - 2 : i;
}

void facet_bayer_to_luminance(const uint16_t *raw, int w, int h, uint16_t *dst)
{
	for (int y = 0; y < h; y++) {
		const uint16_t *ra = raw + (size_t)mirror(y - 1, h) * (size_t)w;
		const uint16_t *rb = raw + (size_t)y * (size_t)w;
		const uint16_t *rc = raw + (size_t)mirror(y + 1, h) * (size_t)w;
		uint16_t *out = dst + (size_t)y * (size_t)w;
		for (int x = 0; x < w; x++) {
			int l = mirror(x - 1, w), r = mirror(x + 1, w);
			uint32_t sum = (uint32_t)ra[l] + 2u * ra[x] + ra[r] +
				       2u * ((uint32_t)rb[l] + 2u * rb[x] + rb[r]) +
				       rc[l] + 2u * rc[x] + rc[r];
			out[x] = (uint16_t)((sum + 8) / 16);
		}
	}
}
