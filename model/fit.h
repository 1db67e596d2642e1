/* Per-pixel fit of the Torrance–Sparrow model (SPEC §2) to merged signals.
 * No I/O, no logging; threads are created and joined inside facet_fit_run.
 *
 * Unknowns per pixel: k_d >= 0, k_s >= 0, sigma in [sigma_min, sigma_max]
 * (and, with fit_normals, the normal). k_d and k_s enter linearly, so the
 * planar fit is a bounded 1-D search in sigma with the 2x2 non-negative
 * least squares solved inside (variable projection); see docs/fit.md for
 * that, the weights, and which pixels get which numbers. */
#ifndef FACET_MODEL_FIT_H
#define FACET_MODEL_FIT_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "model/fit_types.h"
#include "model/geometry.h"

struct facet_fit_setup {
	struct facet_camera_model cam;
	const struct facet_light_model *lights;  /* [n_lights], same order as signals */
	int n_lights;
	double eta_n, eta_k;
	double sigma_min, sigma_max;             /* radians */
	int min_samples;
	bool fit_normals;
	/* Weights 1/var with var = noise + (model_error * S)^2. */
	double model_error;
	/* Identifiability: sigma is reported only where its standard error
	 * relative to sigma is at most this (docs/fit.md). */
	double max_sigma_rel_err;
	/* Goodness of fit: a reduced chi^2 above this is a model mismatch. */
	double max_chi2_red;
	/* Model mismatch: a second, broader lobe whose F statistic exceeds
	 * this (docs/fit.md). */
	double max_second_lobe_f;
	int threads;                             /* 0 = online CPUs */
	const uint8_t *pixel_mask;               /* npix, non-zero = fit; NULL = all */
	/* Called from worker threads, one call at a time and with done
	 * increasing, with the number of pixels done so far; non-zero return
	 * aborts the fit (-ECANCELED). May be NULL. */
	int (*progress)(size_t done, size_t total, void *user);
	void *user;
};

/* Defaults of the tunables above (the config keys of docs/config.md). */
#define FACET_FIT_MODEL_ERROR 0.03
#define FACET_FIT_MAX_SIGMA_REL_ERR 0.1
#define FACET_FIT_MAX_CHI2_RED 4.0
#define FACET_FIT_MAX_SECOND_LOBE_F 9.0

int facet_fit_run(const struct facet_fit_setup *setup, const struct facet_signals *sig,
		  struct facet_fit_maps **out);

void facet_fit_maps_free(struct facet_fit_maps *m);

/* Frame pixels p0 .. p0 + count of one map (values: m->sigma, m->kd, ...;
 * channels values per pixel, 3 for m->normal) into out (count * channels
 * floats), NaN where no pixel is stored: the full-frame rows a TIFF strip
 * or a whole frame needs (model/fit_types.h). */
void facet_fit_maps_scatter(const struct facet_fit_maps *m, const float *values, int channels,
			    size_t p0, size_t count, float *out);

#endif
