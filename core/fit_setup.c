/* Configuration -> fit setup (core/fit_setup.h). */
#include "core/fit_setup.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>

#include "model/reflectance.h"

_Static_assert(FACET_FIT_MAX_LIGHTS == FACET_MAX_LIGHTS, "light limits of model and config differ");
_Static_assert(FACET_FIT_MAX_EXPOSURES == FACET_MAX_EXPOSURES,
	       "exposure limits of model and config differ");

int facet_fit_setup_from_config(const struct facet_config *cfg, struct facet_fit_setup *setup)
{
	struct facet_light_model *lights;
	int r;

	memset(setup, 0, sizeof(*setup));
	r = facet_camera_from_config(&cfg->camera, &setup->cam);
	if (r < 0)
		return r;
	lights = calloc((size_t)(cfg->n_lights > 0 ? cfg->n_lights : 1), sizeof(*lights));
	if (!lights)
		return -ENOMEM;
	for (int j = 0; j < cfg->n_lights; j++)
		facet_light_from_config(&cfg->lights[j], &lights[j]);
	setup->lights = lights;
	setup->n_lights = cfg->n_lights;
	setup->eta_n = cfg->sample.refractive_index;
	setup->eta_k = cfg->sample.extinction;
	setup->sigma_min = cfg->fit.sigma_min_deg * FACET_DEG;
	setup->sigma_max = cfg->fit.sigma_max_deg * FACET_DEG;
	setup->min_samples = cfg->fit.min_samples;
	setup->fit_normals = cfg->fit.fit_normals;
	setup->model_error = cfg->fit.model_error;
	setup->max_sigma_rel_err = cfg->fit.max_sigma_rel_err;
	setup->max_chi2_red = cfg->fit.max_chi2_red;
	setup->threads = cfg->fit.threads;
	return 0;
}
