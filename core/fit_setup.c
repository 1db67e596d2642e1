/* Configuration -> fit setup (core/fit_setup.h). */
#include "core/fit_setup.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>

#include "model/reflectance.h"

_Static_assert(FACET_FIT_MAX_LIGHTS == FACET_MAX_LIGHTS, "light limits of model and config differ");
_Static_assert(FACET_FIT_MAX_EXPOSURES == FACET_MAX_EXPOSURES,
	       "exposure limits of model and config differ");

int facet_camera_from_config(const struct facet_camera_cfg *cc, struct facet_camera_model *cam)
{
	memset(cam, 0, sizeof(*cam));
	cam->width = cc->width;
	cam->height = cc->height;
	cam->orthographic = cc->projection == FACET_PROJ_ORTHOGRAPHIC;
	cam->fx = cc->fx;
	cam->fy = cc->fy;
	cam->cx = cc->cx;
	cam->cy = cc->cy;
	cam->pixel_mm = cc->pixel_mm;
	cam->f_number = cc->f_number;
	for (int i = 0; i < 5; i++)
		cam->dist[i] = cc->distortion[i];
	if (facet_camera_check(cam) < 0)
		return -EINVAL;
	if (cc->pose == FACET_POSE_RVEC) {
		facet_camera_set_rvec(cam, cc->rvec, cc->tvec);
		return 0;
	}
	return facet_camera_set_lookat(cam, cc->position, cc->look_at, cc->up);
}

void facet_light_from_config(const struct facet_light_cfg *lc, struct facet_light_model *lm)
{
	facet_light_model_init(lm, lc->distant, lc->intensity, lc->emission_exponent, lc->position,
			       lc->direction, lc->has_aim ? lc->aim : NULL);
}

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
	setup->max_second_lobe_f = cfg->fit.max_second_lobe_f;
	setup->threads = cfg->fit.threads;
	return 0;
}
