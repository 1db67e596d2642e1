/* The adapter between the configuration and the model layer: builds the
 * fit's parameter structs (camera, lights, tunables) from a facet_config,
 * so that model/ never sees the configuration. */
#ifndef FACET_CORE_FIT_SETUP_H
#define FACET_CORE_FIT_SETUP_H

#include "config/config.h"
#include "model/fit.h"
#include "model/geometry.h"

/* The camera from the [camera] config (either pose form). Returns 0 or
 * -EINVAL (degenerate pose: look_at == position, up parallel to view). */
int facet_camera_from_config(const struct facet_camera_cfg *cc, struct facet_camera_model *cam);

void facet_light_from_config(const struct facet_light_cfg *lc, struct facet_light_model *lm);

/* Builds the setup's camera and light models from a configuration (sigma
 * bounds, material, min_samples, fit_normals, weights, identifiability
 * and goodness-of-fit limits, threads). The light array is malloc'd and
 * owned by the caller (free(setup->lights)). Returns 0, -EINVAL (camera
 * pose or intrinsics) or -ENOMEM. */
int facet_fit_setup_from_config(const struct facet_config *cfg, struct facet_fit_setup *setup);

#endif
