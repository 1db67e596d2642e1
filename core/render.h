/* Synthesises a frame set from the model (SPEC §7 `facet render`). */
#ifndef FACET_CORE_RENDER_H
#define FACET_CORE_RENDER_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "common/err.h"
#include "config/config.h"

enum facet_render_surface {
	FACET_SURFACE_PLANE,          /* z = 0, normal +z */
	FACET_SURFACE_SPHERE,         /* sphere resting on z = 0 (fit_normals tests) */
};

struct facet_render_opts {
	double sigma_deg;             /* constant sigma (when no map/regions) */
	const char *sigma_map;        /* float32 TIFF, radians, width x height; NULL = none */
	const double *region_sigma_deg; /* n_regions vertical stripes of equal width; NULL = none */
	int n_regions;
	/* DN/s units: I (DN/s) = model; DN = I * t. NAN (the default) = chosen
	 * by facet_render_auto_k(). */
	double kd, ks;
	/* Noise: Poisson shot noise on electrons (electrons_per_dn from config),
	 * Gaussian read noise (read_noise_dn), ambient offset in DN added to
	 * every frame (dark frames too), then quantisation to bit_depth and
	 * clipping at 2^bit_depth - 1. */
	bool noise;
	double ambient_dn;
	uint64_t seed;
	enum facet_render_surface surface;
	double sphere_centre[3], sphere_radius;   /* mm */
	/* Optional ground-truth maps written beside the frames as
	 * truth_sigma.tiff / truth_kd.tiff / truth_ks.tiff / truth_normal.tiff. */
	bool write_truth;
	/* Optional: called after each frame written (done of total frames). */
	void (*progress)(size_t done, size_t total, void *user);
	void *progress_user;
};

/* sigma 5 deg, kd = ks = NAN (auto), no noise, no ambient, seed 1, plane. */
void facet_render_opts_defaults(struct facet_render_opts *o);

/* The k_d and k_s a render with these options uses: the given ones, or for
 * a NAN one the value that puts the brightest diffuse pixel at 25% of full
 * scale at the longest exposure (k_s then equals that k_d). */
int facet_render_auto_k(const struct facet_config *cfg, const struct facet_render_opts *opts,
			double *kd, double *ks, struct facet_err *err);

/* Renders every frame the acquisition would record for cfg (dark frames
 * when [acquisition] dark_frames, then each light at each exposure,
 * frames_per_exposure times) into out_dir (created; must not exist),
 * with frameset.json and a copy of the configuration as facet.conf whose
 * [camera] driver = replay and device = "." (so the set replays itself).
 * Written under OUT_DIR.partial-PID and renamed when complete: a failed
 * render leaves nothing behind. */
int facet_render_frameset(const struct facet_config *cfg, const char *out_dir,
			  const struct facet_render_opts *opts, struct facet_err *err);

#endif
