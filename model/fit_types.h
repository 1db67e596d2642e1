/* Plain data shared by the fit and the layers above it: the merged signals
 * the fit reads and the maps it writes. No functions, no includes beyond
 * the C library, so io/ can use these types without the fit's interface. */
#ifndef FACET_MODEL_FIT_TYPES_H
#define FACET_MODEL_FIT_TYPES_H

#include <stddef.h>
#include <stdint.h>

#define FACET_FIT_MAX_LIGHTS 256
#define FACET_FIT_MAX_EXPOSURES 8

/* One signal per light and pixel, in DN/s (io/merge.c builds it).
 * used[] says which exposures of the bracket contributed to each sample
 * (bit e set: exposure e, all of its frames_per_exposure frames
 * unsaturated; an exposure with any saturated frame at that pixel is
 * dropped whole); 0 = unusable. With T = frames_per_exposure * sum_{e in
 * mask} t_e (s), N = frames_per_exposure * popcount(mask) and g =
 * electrons_per_dn, the noise variance of a sample is
 *   var_noise(S) = (max(S,0) * T / g + N * read_var_dn2) / T^2
 * (docs/fit.md adds the model-error floor). One byte per sample keeps peak
 * memory low. */
struct facet_signals {
	int width, height;
	int n_lights;                   /* same order as the lights of the setup */
	size_t npix;                    /* width * height */
	float *S;                       /* [n_lights][plane], DN/s, NaN = unusable */
	uint8_t *used;                  /* same layout (the merge allocates it after S, in one block) */
	/* Samples from one light's plane to the next in S and used: 0 = the
	 * stored pixels (npix, or stride when pix is set); the merge pads the
	 * planes (facet_signals_plane), so that one pixel's samples of every
	 * light do not all map to one cache set: planes of 320x240 floats are
	 * 75 pages apart, and the fit, reading 40 of them per pixel, missed
	 * the L1 cache on every one. */
	size_t plane;
	/* Masked storage: when pix is not NULL only the pixels of the fit
	 * mask are stored, pix[q] (ascending) being the frame pixel of stored
	 * pixel q, its sample of light j at [j * plane + q]; NULL: full
	 * frames. 4 bytes per stored pixel, nothing per frame pixel. */
	const uint32_t *pix;            /* [stride] or NULL */
	size_t stride;                  /* stored pixels per light when pix != NULL */
	double exposure_s[FACET_FIT_MAX_EXPOSURES];
	int n_exposures;
	int frames_per_exposure;
	double read_var_dn2;            /* read^2 + variance of the dark estimate */
	double electrons_per_dn;
};

/* Light j's samples are S[j * plane + q], used[j * plane + q] for stored
 * pixel q. */
static inline size_t facet_signals_plane(const struct facet_signals *s)
{
	return s->plane ? s->plane : s->pix ? s->stride : s->npix;
}

/* Why a pixel has the numbers it has (docs/fit.md). FITTED and
 * SIGMA_DEFINED are the two kinds of SPEC pixels; every other value says
 * why a quantity is NaN there. */
enum facet_pixel_status {
	FACET_PX_OUTSIDE = 0,     /* outside ROI/mask, or the ray misses the sample */
	FACET_PX_TOO_FEW,         /* fewer than min_samples usable samples: not fitted */
	FACET_PX_NO_SIGNAL,       /* no sample above noise: not fitted */
	FACET_PX_BAD_NORMAL,      /* normal fit failed or n.v <= 0: not fitted */
	FACET_PX_NO_LOBE,         /* fitted; no significant specular lobe */
	FACET_PX_NOT_SAMPLED,     /* fitted; lobe present but too few samples near its peak */
	FACET_PX_AT_BOUND,        /* fitted; sigma on a bound of [sigma_min, sigma_max] */
	FACET_PX_MISMATCH,        /* fitted; reduced chi^2 above the limit (model mismatch) */
	FACET_PX_SIGMA_DEFINED,   /* fitted and sigma determined */
	FACET_PX_STATUS_COUNT
};

/* The maps cover the pixels the signals store: with masked signals only
 * those (n values per map, at frame pixels pix[0..n), ascending), else
 * every pixel of the frame (pix NULL, n = width * height). Full-frame
 * rows come from facet_fit_maps_scatter() (model/fit.h). */
struct facet_fit_maps {
	int width, height;
	size_t n;            /* stored pixels (ignored when pix is NULL: width * height) */
	const uint32_t *pix; /* [n] frame pixel of each stored pixel, or NULL */
	/* Finite exactly at sigma-defined pixels (SPEC §6): */
	float *sigma;        /* radians */
	float *sigma_err;    /* standard error of sigma, radians */
	float *ks;           /* DN/s units of the signal */
	/* Finite exactly at fitted pixels: */
	float *kd;           /* DN/s units of the signal */
	float *residual;     /* residual_rel of SPEC §6 */
	float *chi2_red;     /* reduced chi^2 under the noise + model-error weights */
	float *normal;       /* 3 * n when fit_normals, else NULL */
	uint8_t *status;     /* enum facet_pixel_status per stored pixel */
	size_t n_pixels;     /* pixels considered (inside ROI and mask) */
	size_t n_fitted;
	size_t n_sigma_defined;
	size_t n_status[FACET_PX_STATUS_COUNT];  /* pixels per status */
	size_t n_at_sigma_min, n_at_sigma_max;   /* FACET_PX_AT_BOUND split by bound */
	int *usable_per_light; /* [n_lights]: usable samples inside ROI and mask */
	double max_chi2_red;   /* the goodness-of-fit limit in force */
	double max_second_lobe_f; /* the second-lobe limit in force */
	double model_error;    /* the relative model-error floor in force */
	void *block;           /* where maps_new put the maps (freed with them) */
};

#endif
