/* facet.conf: the parsed configuration (SPEC §4).
 *
 * A struct facet_config holds only what the file says (plus defaults);
 * runtime state lives in the objects built from it. It is plain data:
 * copy it by value, release it with facet_config_free(). Angles are stored
 * in the units the SPEC names for the file (degrees where the key has no
 * _rad suffix); lengths in mm; times in the unit of the key name. */
#ifndef FACET_CONFIG_H
#define FACET_CONFIG_H

#include <stdbool.h>
#include <stddef.h>
#include <limits.h>
#include <stdio.h>

#include "common/err.h"

#define FACET_MAX_EXPOSURES 8
#define FACET_MAX_LIGHTS 256
#define FACET_ID_MAX 64
#define FACET_PATH_MAX 4096

enum facet_pixel_format {
	FACET_PIXFMT_MONO8,
	FACET_PIXFMT_MONO16,
	FACET_PIXFMT_BAYER_RGGB8,
	FACET_PIXFMT_BAYER_RGGB16,
};

enum facet_projection {
	FACET_PROJ_PERSPECTIVE,
	FACET_PROJ_ORTHOGRAPHIC,
};

enum facet_pose_kind {
	FACET_POSE_LOOKAT, /* position, look_at, up */
	FACET_POSE_RVEC,   /* OpenCV rvec (rad), tvec (mm): X_cam = R X_world + t */
};

struct facet_camera_cfg {
	char driver[16];              /* replay | v4l2 | aravis | libcamera */
	char device[FACET_PATH_MAX];  /* replay: absolute frame-set dir after loading */
	int width, height;
	enum facet_pixel_format pixel_format;
	int bit_depth;                /* 1..16 */
	double black_level;           /* DN */
	double saturation;            /* DN; default 2^bit_depth - 1 */
	double exposures_us[FACET_MAX_EXPOSURES];
	int n_exposures;
	double gain_db;
	int frames_per_exposure;
	/* Noise model used to weight the fit (facet extension, docs/config.md). */
	double read_noise_dn;         /* default 2 */
	double electrons_per_dn;      /* default 1 */
	double fx, fy, cx, cy;
	double distortion[5];         /* k1 k2 p1 p2 k3 */
	double f_number;
	enum facet_projection projection;
	double pixel_mm;              /* orthographic only */
	enum facet_pose_kind pose;
	double position[3], look_at[3], up[3];
	double rvec[3], tvec[3];
	int timeout_ms;               /* frame timeout, default 2000 (extension) */
	double readout_us;            /* rolling readout; 0 = the driver's (extension) */
	int control_latency_frames;   /* exposure latch delay; -1 = the driver's (extension) */
};

struct facet_sample_cfg {
	double refractive_index;      /* n_r */
	double extinction;            /* k */
	bool has_roi;
	int roi[4];                   /* x, y, width, height */
	char mask[FACET_PATH_MAX];    /* absolute path after loading, "" if none */
	char id[FACET_ID_MAX];
};

struct facet_light_cfg {
	char id[FACET_ID_MAX];
	bool distant;                 /* true: direction given */
	double position[3];           /* point source, mm */
	double direction[3];          /* distant: unit vector towards the source */
	double intensity;             /* J */
	double emission_exponent;     /* m, 0 = isotropic */
	bool has_aim;
	double aim[3];                /* default: world origin */
	char gpio_chip[FACET_PATH_MAX];
	char gpio_line[FACET_ID_MAX]; /* offset or line name */
	bool active_low;
	int line_no;                  /* line of the [light …] header, for messages */
};

enum facet_light_driver {
	FACET_LIGHTS_SIM,
	FACET_LIGHTS_GPIOD,
};

struct facet_acq_cfg {
	enum facet_light_driver light_driver;
	int settle_ms;
	bool dark_frames;
	int max_retries;              /* lost-frame retries per frame, default 3 (extension) */
};

struct facet_fit_cfg {
	double sigma_min_deg, sigma_max_deg;
	int min_samples;
	bool fit_normals;
	int threads;                  /* 0 = one per online CPU (extension) */
	double model_error;           /* relative model-error floor of the weights (extension) */
	double max_sigma_rel_err;     /* identifiability: largest std error / sigma (extension) */
	double max_chi2_red;          /* goodness of fit: largest reduced chi^2 (extension) */
	double max_second_lobe_f;     /* model mismatch: largest F of a second lobe (extension) */
};

struct facet_output_cfg {
	char directory[FACET_PATH_MAX];
	bool save_frames;
	int keep_last;                /* 0 = unlimited (extension) */
	long long max_bytes;          /* 0 = unlimited (extension) */
	char database[FACET_PATH_MAX]; /* SQLite archive (SPEC §9), relative to directory */
};

struct facet_daemon_cfg {
	char socket[FACET_PATH_MAX];
	char socket_group[64];        /* "" = primary group of the daemon */
	int socket_mode;              /* default 0660 */
	int lights_timeout_s;         /* alignment light auto-off, default 60 */
};

struct facet_http_cfg {
	char listen[256];             /* "host:port"; "" = no HTTP server */
	char token_file[FACET_PATH_MAX];  /* bearer token; required off loopback */
	char tls_cert[FACET_PATH_MAX], tls_key[FACET_PATH_MAX];  /* both or neither: HTTPS */
	char web_dir[FACET_PATH_MAX]; /* the page's files; "" = installed ones (extension) */
	double live_fps;              /* live view frames per second, default 15 (extension) */
	int max_connections;          /* default 256 (extension) */
};

struct facet_mqtt_cfg {
	char broker[FACET_PATH_MAX];  /* "" = off; mqtt://HOST[:PORT] | mqtts://HOST[:PORT] */
	char topic[256];              /* "" = facet/<hostname> */
	char username[128];
	char password_file[FACET_PATH_MAX];
	char ca_file[FACET_PATH_MAX];
	int queue;                    /* measurement messages kept while disconnected */
};

/* Parses [mqtt] broker: "mqtt://HOST[:PORT]" (1883) or "mqtts://..." (8883).
 * -EINVAL for anything else. */
int facet_mqtt_url_parse(const char *url, bool *tls, char *host, size_t host_len, int *port);

struct facet_config {
	char path[FACET_PATH_MAX];    /* file it was loaded from ("" if built in code) */
	char dir[FACET_PATH_MAX];     /* its directory: base of relative paths */
	struct facet_camera_cfg camera;
	struct facet_sample_cfg sample;
	struct facet_light_cfg *lights;
	int n_lights;
	struct facet_acq_cfg acquisition;
	struct facet_fit_cfg fit;
	struct facet_output_cfg output;
	struct facet_daemon_cfg daemon;
	struct facet_http_cfg http;
	struct facet_mqtt_cfg mqtt;
};

/* All problems found in one pass, each "FILE:LINE: key: reason". */
struct facet_config_errors {
	char **lines;
	size_t n, cap;
};

void facet_config_errors_free(struct facet_config_errors *e);

/* Writes each error on its own line to f. */
void facet_config_errors_print(const struct facet_config_errors *e, FILE *f);

/* Sets every field to its default (no lights). */
void facet_config_defaults(struct facet_config *cfg);

/* Parses and validates path. Returns 0 and a new config in *out, or a
 * negative errno with every error collected in errs (the config is freed).
 * Relative paths inside (camera device for replay, sample mask, output
 * directory) are resolved against the file's directory. */
int facet_config_load(const char *path, struct facet_config **out,
		      struct facet_config_errors *errs);

/* Same, from a string; name is used in messages and dir for relative paths. */
int facet_config_load_string(const char *text, const char *name, const char *dir,
			     struct facet_config **out, struct facet_config_errors *errs);

/* Writes the effective configuration (defaults included) in facet.conf
 * syntax; the result parses back to an equal configuration. */
int facet_config_dump(const struct facet_config *cfg, FILE *f);

/* Deep copy (lights array included). NULL on ENOMEM. */
struct facet_config *facet_config_dup(const struct facet_config *cfg);

void facet_config_free(struct facet_config *cfg);

/* Same effective configuration: every key that is in force (the pose form
 * in use, position or direction, roi and aim where given), lights in order.
 * path, dir and line numbers are not compared. */
bool facet_config_equal(const struct facet_config *a, const struct facet_config *b);

/* [http] listen "HOST:PORT" or "[V6]:PORT" ("localhost" = 127.0.0.1):
 * numeric host into host (may be NULL), port, whether it is loopback. */
int facet_http_listen_parse(const char *listen, char *host, size_t host_len, int *port,
			    bool *loopback);

/* "mono8", "mono16", "bayer_rggb8", "bayer_rggb16" (the pixel_format key's
 * values); "?" for a value out of range. */
const char *facet_pixel_format_name(enum facet_pixel_format f);

/* Index of the light with this id, or -1. */
int facet_config_light_index(const struct facet_config *cfg, const char *id);

#endif
