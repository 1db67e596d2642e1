/* The facet.conf key table and the per-type parse/format/compare code. */
#include "config/keys.h"

#include <errno.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "common/parse.h"

#define C(f) offsetof(struct facet_config, f)
#define L(f) offsetof(struct facet_light_cfg, f)
#define SZ(type, f) sizeof(((type *)0)->f)
#define CSZ(f) SZ(struct facet_config, f)
#define LSZ(f) SZ(struct facet_light_cfg, f)
#define NDBL(type, f) (SZ(type, f) / sizeof(double))

static const char *const drivers[] = { "replay", "v4l2", "aravis", "libcamera", NULL };
/* Order of the enums in config.h. */
static const char *const pixel_formats[] = { "mono8", "mono16", "bayer_rggb8", "bayer_rggb16", NULL };

const char *facet_pixel_format_name(enum facet_pixel_format f)
{
	return (unsigned)f < sizeof(pixel_formats) / sizeof(pixel_formats[0]) - 1 ? pixel_formats[f] : "?";
}
static const char *const projections[] = { "perspective", "orthographic", NULL };
static const char *const light_drivers[] = { "sim", "gpiod", NULL };

#define BIG 1e300 /* "no upper bound" */

/* group, name, type, flags, min, max, offset, size, aux, min_count, choices, def, doc */
const struct cfg_key facet_cfg_keys[] = {
	/* [camera] */
	{ G_CAMERA, "driver", T_CHOICE, KF_REQUIRED, 0, 0, C(camera.driver), CSZ(camera.driver), 0, 0,
	  drivers, "replay", "which camera driver opens the camera" },
	{ G_CAMERA, "device", T_STRING, 0, 0, 0, C(camera.device), CSZ(camera.device), 0, 0,
	  NULL, "", "replay: frame-set directory (relative to this file; required); v4l2: /dev/videoN; aravis, libcamera: camera id (empty: the first camera found)" },
	{ G_CAMERA, "width", T_INT, KF_REQUIRED, 1, 65535, C(camera.width), 0, 0, 0,
	  NULL, "640", "image width, pixels" },
	{ G_CAMERA, "height", T_INT, KF_REQUIRED, 1, 65535, C(camera.height), 0, 0, 0,
	  NULL, "480", "image height, pixels" },
	{ G_CAMERA, "pixel_format", T_ENUM, 0, 0, 0, C(camera.pixel_format), 0, 0, 0,
	  pixel_formats, "mono16", "sample format delivered by the camera (bayer is converted to luminance)" },
	{ G_CAMERA, "bit_depth", T_INT, KF_REQUIRED, 1, 16, C(camera.bit_depth), 0, 0, 0,
	  NULL, "12", "significant bits per sample (at most 8 with an 8-bit pixel_format); values are LSB-aligned" },
	{ G_CAMERA, "black_level", T_DOUBLE, 0, 0, 65535, C(camera.black_level), 0, 0, 0,
	  NULL, "0", "DN subtracted when no dark frame exists; must be < saturation" },
	{ G_CAMERA, "saturation", T_DOUBLE, KF_MIN_EXCL, 0, 65535, C(camera.saturation), 0, 0, 0,
	  NULL, NULL, "DN at or above which a sample is discarded; default and maximum 2^bit_depth - 1" },
	{ G_CAMERA, "exposures_us", T_DLIST, KF_REQUIRED | KF_MIN_EXCL | KF_DISTINCT | KF_COUNT, 0, 1e9,
	  C(camera.exposures_us), FACET_MAX_EXPOSURES, C(camera.n_exposures), 1,
	  NULL, "1000, 8000", "exposure bracket, microseconds: 1 to 8 distinct values; several = HDR merge" },
	{ G_CAMERA, "gain_db", T_DOUBLE, 0, -100, 100, C(camera.gain_db), 0, 0, 0,
	  NULL, "0", "analogue gain, dB" },
	{ G_CAMERA, "frames_per_exposure", T_INT, 0, 1, 1000, C(camera.frames_per_exposure), 0, 0, 0,
	  NULL, "1", "frames averaged per light and exposure" },
	{ G_CAMERA, "read_noise_dn", T_DOUBLE, 0, 0, 65535, C(camera.read_noise_dn), 0, 0, 0,
	  NULL, "2", "read noise, DN rms (weights the fit)" },
	{ G_CAMERA, "electrons_per_dn", T_DOUBLE, KF_MIN_EXCL, 0, 1e6, C(camera.electrons_per_dn), 0, 0, 0,
	  NULL, "1", "conversion gain, photo-electrons per DN (shot-noise weight of the fit)" },
	{ G_CAMERA, "timeout_ms", T_INT, 0, 1, 3600000, C(camera.timeout_ms), 0, 0, 0,
	  NULL, "2000", "a frame not delivered within this time is lost (and retried)" },
	{ G_CAMERA, "readout_us", T_DOUBLE, 0, 0, 1e7, C(camera.readout_us), 0, 0, 0,
	  NULL, "0", "rolling-shutter readout time, us (first to last row); 0 = the driver's, else bounded by the frame interval" },
	{ G_CAMERA, "control_latency_frames", T_INT, 0, -1, 16, C(camera.control_latency_frames), 0, 0, 0,
	  NULL, "-1", "frames a new exposure may take to apply; -1 = the driver's, else 3" },
	{ G_CAMERA, "fx", T_DOUBLE, KF_REQUIRED | KF_MIN_EXCL, 0, 1e7, C(camera.fx), 0, 0, 0,
	  NULL, "1200", "focal length, pixels (OpenCV camera matrix)" },
	{ G_CAMERA, "fy", T_DOUBLE, KF_REQUIRED | KF_MIN_EXCL, 0, 1e7, C(camera.fy), 0, 0, 0,
	  NULL, "1200", "focal length, pixels" },
	{ G_CAMERA, "cx", T_DOUBLE, KF_REQUIRED, -1e7, 1e7, C(camera.cx), 0, 0, 0,
	  NULL, "319.5", "principal point, pixels (0-based, pixel centres at integers)" },
	{ G_CAMERA, "cy", T_DOUBLE, KF_REQUIRED, -1e7, 1e7, C(camera.cy), 0, 0, 0,
	  NULL, "239.5", "principal point, pixels" },
	{ G_CAMERA, "distortion", T_DLIST, 0, -1e6, 1e6, C(camera.distortion),
	  NDBL(struct facet_config, camera.distortion), 0, 4,
	  NULL, "0, 0, 0, 0, 0", "OpenCV k1, k2, p1, p2[, k3] (4 or 5 values; k3 = 0 when omitted)" },
	{ G_CAMERA, "f_number", T_DOUBLE, KF_REQUIRED | KF_MIN_EXCL, 0, 1000, C(camera.f_number), 0, 0, 0,
	  NULL, "4", "lens f-number (d/f = 1/f_number)" },
	{ G_CAMERA, "projection", T_ENUM, 0, 0, 0, C(camera.projection), 0, 0, 0,
	  projections, "perspective", "orthographic: telecentric lens, every pixel views along the optical axis (needs pixel_mm)" },
	{ G_CAMERA, "pixel_mm", T_DOUBLE, 0, 0, 1000, C(camera.pixel_mm), 0, 0, 0,
	  NULL, "0", "orthographic: pixel pitch on the sample, mm (> 0 required there)" },
	{ G_CAMERA, "position", T_DLIST, 0, -1e6, 1e6, C(camera.position), 3, 0, 3,
	  NULL, "0, 0, 300", "camera centre, mm (pose form 1, with look_at and up)" },
	{ G_CAMERA, "look_at", T_DLIST, 0, -1e6, 1e6, C(camera.look_at), 3, 0, 3,
	  NULL, "0, 0, 0", "point the optical axis passes through, mm" },
	{ G_CAMERA, "up", T_DLIST, 0, -1e6, 1e6, C(camera.up), 3, 0, 3,
	  NULL, "0, 1, 0", "direction whose image points to the top of the frame (camera -y)" },
	{ G_CAMERA, "rvec", T_DLIST, 0, -1e6, 1e6, C(camera.rvec), 3, 0, 3,
	  NULL, NULL, "OpenCV Rodrigues vector, radians (pose form 2, with tvec): X_cam = R X_world + t" },
	{ G_CAMERA, "tvec", T_DLIST, 0, -1e6, 1e6, C(camera.tvec), 3, 0, 3,
	  NULL, NULL, "OpenCV translation, mm" },

	/* [sample] */
	{ G_SAMPLE, "refractive_index", T_DOUBLE, KF_MIN_EXCL, 0, 100, C(sample.refractive_index), 0, 0, 0,
	  NULL, "1.5", "real part n of the complex refractive index n + ik" },
	{ G_SAMPLE, "extinction", T_DOUBLE, 0, 0, 100, C(sample.extinction), 0, 0, 0,
	  NULL, "0", "imaginary part k (> 0 for metals)" },
	{ G_SAMPLE, "roi", T_INT4, 0, 0, 65535, C(sample.roi), 0, 0, 0,
	  NULL, NULL, "x, y, width, height in pixels, inside the image (default: the whole image)" },
	{ G_SAMPLE, "mask", T_STRING, KF_PATH, 0, 0, C(sample.mask), CSZ(sample.mask), 0, 0,
	  NULL, "", "image, non-zero where the sample is (relative to this file; empty: none)" },
	{ G_SAMPLE, "id", T_STRING, 0, 0, 0, C(sample.id), CSZ(sample.id), 0, 0,
	  NULL, "", "default sample id for reports" },

	/* [light NAME] */
	{ G_LIGHT, "position", T_DLIST, 0, -1e6, 1e6, L(position), 3, 0, 3,
	  NULL, NULL, "point source position, mm (or direction)" },
	{ G_LIGHT, "direction", T_DLIST, 0, -1e6, 1e6, L(direction), 3, 0, 3,
	  NULL, NULL, "distant source: vector towards the source (normalised on loading)" },
	{ G_LIGHT, "intensity", T_DOUBLE, KF_MIN_EXCL, 0, 1e12, L(intensity), 0, 0, 0,
	  NULL, "1", "relative radiant intensity J" },
	{ G_LIGHT, "emission_exponent", T_DOUBLE, 0, 0, 10000, L(emission_exponent), 0, 0, 0,
	  NULL, "0", "m: emits J cos^m(phi) at angle phi off the aim axis (0 = isotropic)" },
	{ G_LIGHT, "aim", T_DLIST, 0, -1e6, 1e6, L(aim), 3, 0, 3,
	  NULL, NULL, "point the LED axis passes through, mm (point sources only; default 0, 0, 0)" },
	{ G_LIGHT, "gpio_chip", T_STRING, 0, 0, 0, L(gpio_chip), LSZ(gpio_chip), 0, 0,
	  NULL, "", "GPIO chip name, path or label (required with light_driver = gpiod)" },
	{ G_LIGHT, "gpio_line", T_STRING, 0, 0, 0, L(gpio_line), LSZ(gpio_line), 0, 0,
	  NULL, "", "line offset or line name (required with light_driver = gpiod; unique per chip)" },
	{ G_LIGHT, "active_low", T_BOOL, 0, 0, 0, L(active_low), 0, 0, 0,
	  NULL, "false", "true: the LED is on when the line is low" },

	/* [acquisition] */
	{ G_ACQ, "light_driver", T_ENUM, 0, 0, 0, C(acquisition.light_driver), 0, 0, 0,
	  light_drivers, NULL, "how LEDs are switched (default: sim with the replay camera, else gpiod)" },
	{ G_ACQ, "settle_ms", T_INT, 0, 0, 60000, C(acquisition.settle_ms), 0, 0, 0,
	  NULL, "20", "after a switch, frames exposed earlier than this are discarded" },
	{ G_ACQ, "dark_frames", T_BOOL, 0, 0, 0, C(acquisition.dark_frames), 0, 0, 0,
	  NULL, "true", "capture all-off frames at every exposure and subtract them" },
	{ G_ACQ, "max_retries", T_INT, 0, 0, 1000, C(acquisition.max_retries), 0, 0, 0,
	  NULL, "3", "lost-frame retries per frame before the measurement fails" },

	/* [fit] */
	{ G_FIT, "sigma_min_deg", T_DOUBLE, KF_MIN_EXCL | KF_MAX_EXCL, 0, 90, C(fit.sigma_min_deg), 0, 0, 0,
	  NULL, "0.2", "lower bound of sigma_alpha, degrees (< sigma_max_deg)" },
	{ G_FIT, "sigma_max_deg", T_DOUBLE, KF_MIN_EXCL | KF_MAX_EXCL, 0, 90, C(fit.sigma_max_deg), 0, 0, 0,
	  NULL, "30", "upper bound of sigma_alpha, degrees" },
	{ G_FIT, "min_samples", T_INT, 0, 3, 100000, C(fit.min_samples), 0, 0, 0,
	  NULL, "4", "usable (lit, unsaturated) samples needed per pixel; at most the number of lights" },
	{ G_FIT, "fit_normals", T_BOOL, 0, 0, 0, C(fit.fit_normals), 0, 0, 0,
	  NULL, "false", "true: estimate per-pixel normals too" },
	{ G_FIT, "threads", T_INT, 0, 0, 1024, C(fit.threads), 0, 0, 0,
	  NULL, "0", "fit threads (0 = one per online CPU)" },
	{ G_FIT, "model_error", T_DOUBLE, 0, 0, 1, C(fit.model_error), 0, 0, 0,
	  NULL, "0.03", "relative model-error floor of the weights: var = shot + read + (model_error * S)^2" },
	{ G_FIT, "max_sigma_rel_err", T_DOUBLE, KF_MIN_EXCL, 0, 10, C(fit.max_sigma_rel_err), 0, 0, 0,
	  NULL, "0.1", "sigma is reported only where its standard error / sigma is at most this" },
	{ G_FIT, "max_chi2_red", T_DOUBLE, KF_MIN_EXCL, 0, 1e6, C(fit.max_chi2_red), 0, 0, 0,
	  NULL, "4", "reduced chi^2 above which a pixel is a model mismatch (sigma NaN)" },
	{ G_FIT, "max_second_lobe_f", T_DOUBLE, KF_MIN_EXCL, 0, 1e6, C(fit.max_second_lobe_f), 0, 0, 0,
	  NULL, "9", "F statistic of a second, broader lobe above which a pixel is a model mismatch (sigma NaN)" },

	/* [output] */
	{ G_OUTPUT, "directory", T_STRING, KF_PATH | KF_NONEMPTY, 0, 0, C(output.directory), CSZ(output.directory), 0, 0,
	  NULL, "/var/lib/facet/measurements", "where measurement directories are created (relative to this file)" },
	{ G_OUTPUT, "save_frames", T_BOOL, 0, 0, 0, C(output.save_frames), 0, 0, 0,
	  NULL, "true", "keep the frame set of each measurement (replayable)" },
	{ G_OUTPUT, "keep_last", T_INT, 0, 0, INT_MAX, C(output.keep_last), 0, 0, 0,
	  NULL, "0", "keep only the newest N measurements (0 = unlimited)" },
	{ G_OUTPUT, "max_bytes", T_LLONG, 0, 0, 9.2e18, C(output.max_bytes), 0, 0, 0,
	  NULL, "0", "delete the oldest measurements beyond this many bytes (0 = unlimited)" },
	{ G_OUTPUT, "database", T_STRING, KF_NONEMPTY, 0, 0, C(output.database), CSZ(output.database), 0, 0,
	  NULL, "facet.db", "SQLite archive of every measurement (relative to directory)" },

	/* [daemon] */
	{ G_DAEMON, "socket", T_STRING, KF_NONEMPTY, 0, 0, C(daemon.socket), CSZ(daemon.socket), 0, 0,
	  NULL, "/run/facet/facetd.sock", "control socket path, used as given (at most 107 bytes)" },
	{ G_DAEMON, "socket_group", T_STRING, 0, 0, 0, C(daemon.socket_group), CSZ(daemon.socket_group), 0, 0,
	  NULL, "", "group owning the socket (empty: the daemon's primary group)" },
	{ G_DAEMON, "socket_mode", T_OCTAL, 0, 0, 0777, C(daemon.socket_mode), 0, 0, 0,
	  NULL, "0660", "permission bits of the socket, octal" },
	{ G_DAEMON, "lights_timeout_s", T_INT, 0, 1, 86400, C(daemon.lights_timeout_s), 0, 0, 0,
	  NULL, "60", "an alignment light switched on by 'facet lights' goes off after this" },

	/* [http] */
	{ G_HTTP, "listen", T_STRING, 0, 0, 0, C(http.listen), CSZ(http.listen), 0, 0,
	  NULL, "", "host:port of the HTTP API and web page (empty: off); off loopback it needs token_file" },
	{ G_HTTP, "token_file", T_STRING, KF_PATH, 0, 0, C(http.token_file), CSZ(http.token_file), 0, 0,
	  NULL, "", "file holding the bearer token every /api/ and /metrics request must send" },
	{ G_HTTP, "tls_cert", T_STRING, KF_PATH, 0, 0, C(http.tls_cert), CSZ(http.tls_cert), 0, 0,
	  NULL, "", "PEM certificate (with tls_key): serve HTTPS" },
	{ G_HTTP, "tls_key", T_STRING, KF_PATH, 0, 0, C(http.tls_key), CSZ(http.tls_key), 0, 0,
	  NULL, "", "PEM private key of tls_cert" },
	{ G_HTTP, "web_dir", T_STRING, KF_PATH, 0, 0, C(http.web_dir), CSZ(http.web_dir), 0, 0,
	  NULL, "", "directory of the web page's files (empty: the installed ones)" },
	{ G_HTTP, "live_fps", T_DOUBLE, KF_MIN_EXCL, 0, 60, C(http.live_fps), 0, 0, 0,
	  NULL, "15", "frames per second of the live view" },
	{ G_HTTP, "max_connections", T_INT, 0, 1, 4096, C(http.max_connections), 0, 0, 0,
	  NULL, "256", "HTTP connections served at once (more are refused)" },

	/* [mqtt] */
	{ G_MQTT, "broker", T_STRING, 0, 0, 0, C(mqtt.broker), CSZ(mqtt.broker), 0, 0,
	  NULL, "", "mqtt://HOST[:PORT] or mqtts://HOST[:PORT] (TLS); empty: no MQTT" },
	{ G_MQTT, "topic", T_STRING, 0, 0, 0, C(mqtt.topic), CSZ(mqtt.topic), 0, 0,
	  NULL, "", "topic prefix for TOPIC/state and TOPIC/measurements (empty: facet/HOSTNAME)" },
	{ G_MQTT, "username", T_STRING, 0, 0, 0, C(mqtt.username), CSZ(mqtt.username), 0, 0,
	  NULL, "", "user name at the broker (empty: anonymous)" },
	{ G_MQTT, "password_file", T_STRING, KF_PATH, 0, 0, C(mqtt.password_file), CSZ(mqtt.password_file), 0, 0,
	  NULL, "", "file whose first line is the password (relative to this file)" },
	{ G_MQTT, "ca_file", T_STRING, KF_PATH, 0, 0, C(mqtt.ca_file), CSZ(mqtt.ca_file), 0, 0,
	  NULL, "", "CA certificates (PEM) for mqtts:// (empty: the system's)" },
	{ G_MQTT, "queue", T_INT, 0, 1, 1000000, C(mqtt.queue), 0, 0, 0,
	  NULL, "1000", "measurement messages kept while the broker is unreachable; older ones are dropped (counted)" },
};

const size_t facet_cfg_n_keys = sizeof(facet_cfg_keys) / sizeof(facet_cfg_keys[0]);

const char *facet_cfg_group_name(enum cfg_group g)
{
	static const char *const names[G_COUNT] = {
		[G_CAMERA] = "camera", [G_SAMPLE] = "sample", [G_LIGHT] = "light",
		[G_ACQ] = "acquisition", [G_FIT] = "fit", [G_OUTPUT] = "output",
		[G_DAEMON] = "daemon", [G_HTTP] = "http", [G_MQTT] = "mqtt",
	};
	return (unsigned)g < G_COUNT ? names[g] : "?";
}

int facet_cfg_find(enum cfg_group g, const char *name)
{
	for (size_t i = 0; i < facet_cfg_n_keys; i++)
		if (facet_cfg_keys[i].group == g && !strcmp(facet_cfg_keys[i].name, name))
			return (int)i;
	return -1;
}

/* ---- bounds ------------------------------------------------------------ */

static void describe_range(const struct cfg_key *k, char *buf, size_t len, const char *what)
{
	bool lo_x = k->flags & KF_MIN_EXCL, hi_x = k->flags & KF_MAX_EXCL;

	if (k->max >= BIG)
		snprintf(buf, len, "%s %s %.15g", what, lo_x ? ">" : ">=", k->min);
	else if (lo_x && hi_x)
		snprintf(buf, len, "%s between %.15g and %.15g (exclusive)", what, k->min, k->max);
	else if (lo_x)
		snprintf(buf, len, "%s > %.15g and <= %.15g", what, k->min, k->max);
	else if (hi_x)
		snprintf(buf, len, "%s >= %.15g and < %.15g", what, k->min, k->max);
	else
		snprintf(buf, len, "%s between %.15g and %.15g", what, k->min, k->max);
}

void facet_cfg_describe_bounds(const struct cfg_key *k, char *buf, size_t len)
{
	if (k->type == T_OCTAL)
		snprintf(buf, len, "must be an octal mode between 0 and 0%o", (unsigned)k->max);
	else
		describe_range(k, buf, len, "must be");
}

static bool in_bounds(const struct cfg_key *k, double v)
{
	if (k->flags & KF_MIN_EXCL ? !(v > k->min) : !(v >= k->min))
		return false;
	if (k->flags & KF_MAX_EXCL ? !(v < k->max) : !(v <= k->max))
		return false;
	return true;
}

/* ---- parsing ----------------------------------------------------------- */

/* Quoted value for messages, shortened so one error stays one line. */
static const char *quote(const char *v, char *buf, size_t len)
{
	if (strlen(v) + 3 <= len)
		snprintf(buf, len, "'%s'", v);
	else
		snprintf(buf, len, "'%.*s...'", (int)(len - 6), v);
	return buf;
}

static int out_of_bounds(const struct cfg_key *k, const char *v, char *why, size_t n)
{
	char b[128], q[48];
	facet_cfg_describe_bounds(k, b, sizeof(b));
	snprintf(why, n, "%s (got %s)", b, quote(v, q, sizeof(q)));
	return -EINVAL;
}

static int parse_integer(const struct cfg_key *k, const char *v, long *out, char *why, size_t n)
{
	char q[48];
	int r = facet_parse_long(v, out);

	if (r == -ERANGE)
		return out_of_bounds(k, v, why, n);
	if (r < 0) {
		snprintf(why, n, "%s is not an integer", quote(v, q, sizeof(q)));
		return -EINVAL;
	}
	if (!in_bounds(k, (double)*out))
		return out_of_bounds(k, v, why, n);
	return 0;
}

/* "0660" as written: the decimal digits read as octal ones. */
static int parse_octal(const struct cfg_key *k, const char *v, int *out, char *why, size_t n)
{
	char q[48];
	long dec, oct = 0, scale = 1;

	if (facet_parse_long(v, &dec) < 0 || dec < 0 || dec > 7777777) {
		snprintf(why, n, "%s is not an octal mode (e.g. 0660)", quote(v, q, sizeof(q)));
		return -EINVAL;
	}
	for (long d = dec; d > 0; d /= 10, scale *= 8) {
		if (d % 10 > 7) {
			snprintf(why, n, "%s is not an octal mode (digits 0-7, e.g. 0660)",
				 quote(v, q, sizeof(q)));
			return -EINVAL;
		}
		oct += (d % 10) * scale;
	}
	if (oct > (long)k->max)
		return out_of_bounds(k, v, why, n);
	*out = (int)oct;
	return 0;
}

static int parse_dbl(const struct cfg_key *k, const char *v, double *out, char *why, size_t n)
{
	char q[48];
	int r = facet_parse_double(v, out);

	if (r == -ERANGE) {
		snprintf(why, n, "%s is not a finite number", quote(v, q, sizeof(q)));
		return -EINVAL;
	}
	if (r < 0) {
		snprintf(why, n, "%s is not a number", quote(v, q, sizeof(q)));
		return -EINVAL;
	}
	if (!in_bounds(k, *out))
		return out_of_bounds(k, v, why, n);
	return 0;
}

static int count_items(const char *v)
{
	int c = 1;
	for (; *v; v++)
		c += *v == ',';
	return c;
}

static void expects(const struct cfg_key *k, int got, char *why, size_t n)
{
	if (k->min_count == (int)k->size)
		snprintf(why, n, "expects %d comma-separated values, got %d", k->min_count, got);
	else
		snprintf(why, n, "expects %d to %zu comma-separated values, got %d",
			 k->min_count, k->size, got);
}

static int parse_list(const struct cfg_key *k, void *base, const char *v, char *why, size_t n)
{
	double tmp[16];
	char b[128], q[48];
	int cnt = facet_parse_double_list(v, tmp, k->size);

	if (cnt == -E2BIG || (cnt >= 0 && cnt < k->min_count)) {
		expects(k, cnt == -E2BIG ? count_items(v) : cnt, why, n);
		return -EINVAL;
	}
	if (cnt < 0) {
		snprintf(why, n, "%s is not a comma-separated list of numbers", quote(v, q, sizeof(q)));
		return -EINVAL;
	}
	for (int i = 0; i < cnt; i++) {
		if (!in_bounds(k, tmp[i])) {
			describe_range(k, b, sizeof(b), "must be");
			snprintf(why, n, "value %d %s (got %.15g)", i + 1, b, tmp[i]);
			return -EINVAL;
		}
		for (int j = 0; (k->flags & KF_DISTINCT) && j < i; j++) {
			if (tmp[j] == tmp[i]) {
				snprintf(why, n, "values must be distinct (%.15g appears twice)", tmp[i]);
				return -EINVAL;
			}
		}
	}
	double *dst = (double *)((char *)base + k->offset);
	memset(dst, 0, k->size * sizeof(double));
	memcpy(dst, tmp, (size_t)cnt * sizeof(double));
	if (k->flags & KF_COUNT)
		*(int *)((char *)base + k->aux) = cnt;
	return 0;
}

static int parse_int4(const struct cfg_key *k, void *base, const char *v, char *why, size_t n)
{
	static const char *const what[4] = { "x", "y", "width", "height" };
	double tmp[4];
	char q[48];
	int cnt = facet_parse_double_list(v, tmp, 4);

	if (cnt == -E2BIG || (cnt >= 0 && cnt != 4)) {
		snprintf(why, n, "expects 4 integers (x, y, width, height), got %d",
			 cnt == -E2BIG ? count_items(v) : cnt);
		return -EINVAL;
	}
	if (cnt < 0) {
		snprintf(why, n, "%s is not 4 comma-separated integers", quote(v, q, sizeof(q)));
		return -EINVAL;
	}
	for (int i = 0; i < 4; i++) {
		double lo = i < 2 ? 0 : 1;
		if (tmp[i] != floor(tmp[i]) || tmp[i] < lo || tmp[i] > k->max) {
			snprintf(why, n, "%s must be an integer between %g and %g (got %.15g)",
				 what[i], lo, k->max, tmp[i]);
			return -EINVAL;
		}
	}
	int *dst = (int *)((char *)base + k->offset);
	for (int i = 0; i < 4; i++)
		dst[i] = (int)tmp[i];
	return 0;
}

static int choice_index(const struct cfg_key *k, const char *v, char *why, size_t n)
{
	char list[160] = "", q[48];

	for (int i = 0; k->choices[i]; i++)
		if (!strcmp(k->choices[i], v))
			return i;
	for (int i = 0; k->choices[i]; i++) {
		size_t l = strlen(list);
		snprintf(list + l, sizeof(list) - l, "%s%s", i ? ", " : "", k->choices[i]);
	}
	snprintf(why, n, "%s is not one of: %s", quote(v, q, sizeof(q)), list);
	return -EINVAL;
}

static int parse_string(const struct cfg_key *k, char *dst, const char *v, char *why, size_t n)
{
	size_t len = strlen(v);

	if (len >= k->size) {
		snprintf(why, n, "is too long (at most %zu characters)", k->size - 1);
		return -EINVAL;
	}
	if (!len && (k->flags & KF_NONEMPTY)) {
		snprintf(why, n, "must not be empty");
		return -EINVAL;
	}
	/* Zero-filled so that copies compare equal byte for byte. */
	memset(dst, 0, k->size);
	memcpy(dst, v, len);
	return 0;
}

int facet_cfg_parse_value(const struct cfg_key *k, void *base, const char *v,
			  char *why, size_t n)
{
	void *field = (char *)base + k->offset;
	char q[48];
	long l;
	double d;
	bool b;
	int i, r;

	switch (k->type) {
	case T_INT:
		if ((r = parse_integer(k, v, &l, why, n)) < 0)
			return r;
		*(int *)field = (int)l;
		return 0;
	case T_LLONG:
		if ((r = parse_integer(k, v, &l, why, n)) < 0)
			return r;
		*(long long *)field = l;
		return 0;
	case T_OCTAL:
		return parse_octal(k, v, (int *)field, why, n);
	case T_DOUBLE:
		if ((r = parse_dbl(k, v, &d, why, n)) < 0)
			return r;
		*(double *)field = d;
		return 0;
	case T_BOOL:
		if (facet_parse_bool(v, &b) < 0) {
			snprintf(why, n, "%s is not a boolean (true/false, yes/no, on/off, 1/0)",
				 quote(v, q, sizeof(q)));
			return -EINVAL;
		}
		*(bool *)field = b;
		return 0;
	case T_STRING:
		return parse_string(k, field, v, why, n);
	case T_CHOICE:
		if ((i = choice_index(k, v, why, n)) < 0)
			return i;
		return parse_string(k, field, v, why, n);
	case T_ENUM:
		if ((i = choice_index(k, v, why, n)) < 0)
			return i;
		*(int *)field = i;
		return 0;
	case T_DLIST:
		return parse_list(k, base, v, why, n);
	case T_INT4:
		return parse_int4(k, base, v, why, n);
	}
	snprintf(why, n, "internal error: bad key type");
	return -EINVAL;
}

/* ---- formatting -------------------------------------------------------- */

/* Shortest of %.15g..%.17g that reads back to the same double: exact
 * round trip, and 0.2 stays "0.2" for the humans reading the dump. */
static int fmt_double(double v, char *buf, size_t len)
{
	for (int prec = 15; prec <= 17; prec++) {
		double back;
		int w = snprintf(buf, len, "%.*g", prec, v);
		if (w < 0 || (size_t)w >= len)
			return -ENAMETOOLONG;
		if (facet_parse_double(buf, &back) == 0 && back == v && signbit(back) == signbit(v))
			return 0;
	}
	return 0; /* %.17g always round-trips */
}

static int fmt_list(const double *v, int cnt, char *buf, size_t len)
{
	size_t used = 0;

	buf[0] = 0;
	for (int i = 0; i < cnt; i++) {
		char one[40];
		int r = fmt_double(v[i], one, sizeof(one));
		if (r < 0)
			return r;
		int w = snprintf(buf + used, len - used, "%s%s", i ? ", " : "", one);
		if (w < 0 || (size_t)w >= len - used)
			return -ENAMETOOLONG;
		used += (size_t)w;
	}
	return 0;
}

/* A string survives "key = value" only if the reader gives it back as is:
 * no comment starts, no edge blanks, no line breaks. */
static bool writable_string(const char *s)
{
	size_t len = strlen(s);

	if (!len)
		return true;
	if (s[0] == ' ' || s[0] == '\t' || s[len - 1] == ' ' || s[len - 1] == '\t')
		return false;
	if (s[0] == '#' || s[0] == ';')
		return false;
	for (size_t i = 0; i < len; i++) {
		if ((unsigned char)s[i] < 0x20 || s[i] == 0x7f)
			return false;
		if ((s[i] == '#' || s[i] == ';') && (s[i - 1] == ' ' || s[i - 1] == '\t'))
			return false;
	}
	return true;
}

static int fmt_checked(char *buf, size_t len, const char *fmt, ...)
	__attribute__((format(printf, 3, 4)));

static int fmt_checked(char *buf, size_t len, const char *fmt, ...)
{
	va_list ap;
	int w;

	va_start(ap, fmt);
	w = vsnprintf(buf, len, fmt, ap);
	va_end(ap);
	return w < 0 || (size_t)w >= len ? -ENAMETOOLONG : 0;
}

int facet_cfg_format_value(const struct cfg_key *k, const void *base, char *buf, size_t len)
{
	const void *field = (const char *)base + k->offset;
	int cnt, idx;

	switch (k->type) {
	case T_INT:
		return fmt_checked(buf, len, "%d", *(const int *)field);
	case T_LLONG:
		return fmt_checked(buf, len, "%lld", *(const long long *)field);
	case T_OCTAL:
		return fmt_checked(buf, len, "0%o", (unsigned)*(const int *)field);
	case T_DOUBLE:
		return fmt_double(*(const double *)field, buf, len);
	case T_BOOL:
		return fmt_checked(buf, len, "%s", *(const bool *)field ? "true" : "false");
	case T_CHOICE:
		for (idx = 0; k->choices[idx] && strcmp(k->choices[idx], field); idx++)
			;
		if (!k->choices[idx])
			return -EINVAL; /* set in code to something the file cannot say */
		return fmt_checked(buf, len, "%s", k->choices[idx]);
	case T_STRING:
		if (!writable_string(field))
			return -EINVAL;
		return fmt_checked(buf, len, "%s", (const char *)field);
	case T_ENUM:
		idx = *(const int *)field;
		for (int i = 0; k->choices[i]; i++)
			if (i == idx)
				return fmt_checked(buf, len, "%s", k->choices[i]);
		return -EINVAL;
	case T_DLIST:
		cnt = k->flags & KF_COUNT ? *(const int *)((const char *)base + k->aux) : (int)k->size;
		if (cnt < k->min_count || cnt > (int)k->size)
			return -EINVAL;
		return fmt_list(field, cnt, buf, len);
	case T_INT4: {
		const int *r = field;
		return fmt_checked(buf, len, "%d, %d, %d, %d", r[0], r[1], r[2], r[3]);
	}
	}
	return -EINVAL;
}

bool facet_cfg_value_equal(const struct cfg_key *k, const void *a, const void *b)
{
	const char *fa = (const char *)a + k->offset, *fb = (const char *)b + k->offset;
	int cnt;

	switch (k->type) {
	case T_INT:
	case T_OCTAL:
	case T_ENUM:
		return *(const int *)fa == *(const int *)fb;
	case T_LLONG:
		return *(const long long *)fa == *(const long long *)fb;
	case T_DOUBLE:
		return *(const double *)fa == *(const double *)fb;
	case T_BOOL:
		return *(const bool *)fa == *(const bool *)fb;
	case T_STRING:
	case T_CHOICE:
		return !strncmp(fa, fb, k->size);
	case T_DLIST:
		cnt = (int)k->size;
		if (k->flags & KF_COUNT) {
			cnt = *(const int *)((const char *)a + k->aux);
			if (cnt != *(const int *)((const char *)b + k->aux))
				return false;
		}
		for (int i = 0; i < cnt && i < (int)k->size; i++)
			if (((const double *)fa)[i] != ((const double *)fb)[i])
				return false;
		return true;
	case T_INT4:
		return !memcmp(fa, fb, 4 * sizeof(int));
	}
	return false;
}
