/* Bench geometry (SPEC §3): camera rays, surface points, light vectors.
 * Pure functions on plain structs (core/fit_setup.c fills them from the
 * configuration). World frame = sample frame, mm; sample plane z = 0,
 * normal +z. */
#ifndef FACET_MODEL_GEOMETRY_H
#define FACET_MODEL_GEOMETRY_H

#include <stdbool.h>

struct facet_camera_model {
	int width, height;
	bool orthographic;
	double fx, fy, cx, cy;
	double dist[5];           /* k1 k2 p1 p2 k3 */
	bool has_dist;
	double R[9];              /* world -> camera rotation, row-major */
	double t[3];              /* X_cam = R X_world + t */
	double centre[3];         /* camera centre in world = -R^T t */
	double pixel_mm;          /* orthographic pixel pitch on the sample */
	double f_number;
};

struct facet_light_model {
	bool distant;
	double pos[3];            /* point source */
	double dir[3];            /* distant: unit vector towards source */
	double J;                 /* intensity */
	double m;                 /* emission exponent */
	double axis[3];           /* unit LED axis (towards aim), point sources */
};

/* What one pixel sees on the sample plane. */
struct facet_pixel_geom {
	double P[3];              /* surface point on z = 0 */
	double v[3];              /* unit vector P -> camera centre (ortho: constant) */
	double cos_gamma;         /* angle between viewing ray and optical axis */
	double cam;               /* (pi/4) (1/f_number)^2 cos^4(gamma) */
};

/* Pose of the camera: the look-at form (-EINVAL when look_at == position
 * or up is parallel to the view) or Rodrigues rvec and tvec. */
int facet_camera_set_lookat(struct facet_camera_model *cam, const double position[3],
			    const double look_at[3], const double up[3]);
void facet_camera_set_rvec(struct facet_camera_model *cam, const double rvec[3], const double tvec[3]);

/* Sets has_dist from dist[]; -EINVAL for f_number <= 0, fx or fy <= 0
 * (perspective) or pixel_mm <= 0 (orthographic). */
int facet_camera_check(struct facet_camera_model *cam);

/* A light: distant (dir, unit after this) or a point source at pos with
 * emission exponent m about the axis towards aim (NULL: the origin). */
void facet_light_model_init(struct facet_light_model *lm, bool distant, double J, double m,
			    const double pos[3], const double dir[3], const double *aim);

/* Rotation matrix <-> Rodrigues vector (OpenCV convention). */
void facet_rodrigues_to_matrix(const double rvec[3], double R[9]);
void facet_matrix_to_rodrigues(const double R[9], double rvec[3]);

/* Unit ray direction in world for pixel (u, v) (distortion removed), pointing
 * from the camera into the scene; and its origin (camera centre, or for
 * orthographic cameras the point on the plane through the centre). */
void facet_camera_ray(const struct facet_camera_model *cam, double u, double v,
		      double origin[3], double dir[3]);

/* Intersects pixel (u,v)'s ray with z = 0. Returns 0, or -EDOM when the ray
 * does not hit the plane in front of the camera. */
int facet_camera_pixel(const struct facet_camera_model *cam, double u, double v,
		       struct facet_pixel_geom *out);

/* Projects a world point to a (distorted) pixel. Returns -EDOM behind the camera. */
int facet_camera_project(const struct facet_camera_model *cam, const double X[3],
			 double *u, double *v);

/* Unit l (P -> source) and E = J cos^m(phi) / r^2 (point) or J (distant). */
void facet_light_at(const struct facet_light_model *lm, const double P[3],
		    double l[3], double *E);

#endif
