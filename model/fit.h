/* Per-pixel fit of the Torrance–Sparrow model (SPEC §2) to merged signals.
 * No I/O, no logging; threads are created and joined inside facet_fit_run.
 *
 * Unknowns per pixel: k_d >= 0, k_s >= 0, sigma in [sigma_min, sigma_max]
 * (and, with fit_normals, the normal). k_d and k_s enter linearly, so the
 * planar fit is a bounded 1-D search in sigma with the 2x2 non-negative
 * least squares solved inside (variable projection); see docs/fit.md. */
#ifndef FACET_MODEL_FIT_H
#define FACET_MODEL_FIT_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "model/geometry.h"
#include "io/merge.h"

struct facet_fit_setup {
	struct facet_camera_model cam;
	const struct facet_light_model *lights;  /* [n_lights], same order as signals */
	int n_lights;
	double eta_n, eta_k;
	double sigma_min, sigma_max;             /* radians */
	int min_samples;
	bool fit_normals;
	int threads;                             /* 0 = online CPUs */
	const uint8_t *pixel_mask;               /* npix, non-zero = fit; NULL = all */
	/* Called from worker threads with the number of pixels done so far;
	 * non-zero return aborts the fit (-ECANCELED). May be NULL. */
	int (*progress)(size_t done, size_t total, void *user);
	void *user;
};

struct facet_fit_maps {
	int width, height;
	float *sigma;        /* radians, NaN where not fitted */
	float *sigma_err;    /* standard error of sigma, radians */
	float *kd, *ks;      /* DN/s units of the signal */
	float *residual;     /* residual_rel of SPEC §6 */
	float *normal;       /* 3 * npix when fit_normals, else NULL */
	size_t n_pixels;     /* pixels considered (inside ROI and mask) */
	size_t n_fitted;
	int *usable_per_light; /* [n_lights]: usable samples inside ROI and mask */
	size_t n_at_sigma_bound; /* fitted pixels whose sigma sits on a bound of [sigma_min, sigma_max] */
	size_t n_no_specular;  /* pixels with k_s = 0: roughness undefined (NaN) */
	size_t n_too_few;      /* pixels with fewer than min_samples usable samples */
};

/* Builds the setup's camera and light models from a configuration (sigma
 * bounds, material, min_samples, fit_normals, threads). The light array is
 * malloc'd and owned by the caller (free(setup->lights)). */
int facet_fit_setup_from_config(const struct facet_config *cfg, struct facet_fit_setup *setup);

int facet_fit_run(const struct facet_fit_setup *setup, const struct facet_signals *sig,
		  struct facet_fit_maps **out);

void facet_fit_maps_free(struct facet_fit_maps *m);

#endif
