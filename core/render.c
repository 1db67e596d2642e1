/* Synthetic frame sets from the model (SPEC §7 `facet render`).
 *
 * Every pixel's centre ray meets the surface (plane z = 0, or a sphere
 * resting on it); the model of SPEC §2 gives its signal in DN/s for each
 * light; a frame is DN = signal * exposure + ambient, with optional shot and
 * read noise, quantised and clipped like a sensor. Rendered into a
 * temporary directory renamed into place when complete. */
#include "core/render.h"

#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "io/frameset.h"
#include "io/image.h"
#include "core/fit_setup.h"
#include "model/geometry.h"
#include "model/reflectance.h"

#define RENDER_MAX_THREADS 16
/* Above this mean electron count the Poisson draw uses the normal
 * approximation (relative error of the variance < 1/60). */
#define POISSON_NORMAL_ABOVE 30.0
/* Synthetic clock: frames are this far apart on top of their exposure. */
#define FRAME_GAP_NS 33000000LL
/* Auto-scaled k_d puts the brightest diffuse pixel at this fraction of
 * full scale at the longest exposure. */
#define AUTO_DIFFUSE_FRACTION 0.25

void facet_render_opts_defaults(struct facet_render_opts *o)
{
	memset(o, 0, sizeof(*o));
	o->sigma_deg = 5.0;
	o->kd = NAN;
	o->ks = NAN;
	o->seed = 1;
	o->surface = FACET_SURFACE_PLANE;
}

/* ---- random numbers: xoshiro256** seeded through splitmix64 ------------- */

struct rng {
	uint64_t s[4];
	double spare;        /* second normal deviate of the last pair */
	bool has_spare;
};

static uint64_t splitmix64(uint64_t *x)
{
	uint64_t z = (*x += 0x9E3779B97F4A7C15ull);
	z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
	z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
	return z ^ (z >> 31);
}

/* One independent stream per (seed, frame, row): the noise does not depend
 * on how rows are split between threads. */
static void rng_seed(struct rng *r, uint64_t seed, uint64_t frame, uint64_t row)
{
	uint64_t x = seed ^ (frame * 0xD1B54A32D192ED03ull) ^ (row * 0x8CB92BA72F3D8DD7ull);
	for (int i = 0; i < 4; i++)
		r->s[i] = splitmix64(&x);
	r->has_spare = false;
}

static uint64_t rotl(uint64_t x, int k)
{
	return (x << k) | (x >> (64 - k));
}

static uint64_t rng_next(struct rng *r)
{
	uint64_t *s = r->s;
	uint64_t result = rotl(s[1] * 5, 7) * 9;
	uint64_t t = s[1] << 17;
	s[2] ^= s[0];
	s[3] ^= s[1];
	s[1] ^= s[2];
	s[0] ^= s[3];
	s[2] ^= t;
	s[3] = rotl(s[3], 45);
	return result;
}

/* Uniform in (0, 1): never 0, so log() is safe. */
static double rng_uniform(struct rng *r)
{
	return ((double)(rng_next(r) >> 11) + 0.5) / 9007199254740992.0;
}

static double rng_gauss(struct rng *r)
{
	/* Marsaglia's polar method: a pair per accepted point, no trig. */
	double u, v, q;
	if (r->has_spare) {
		r->has_spare = false;
		return r->spare;
	}
	do {
		u = 2.0 * rng_uniform(r) - 1.0;
		v = 2.0 * rng_uniform(r) - 1.0;
		q = u * u + v * v;
	} while (q >= 1.0 || q == 0.0);
	q = sqrt(-2.0 * log(q) / q);
	r->spare = v * q;
	r->has_spare = true;
	return u * q;
}

static double rng_poisson(struct rng *r, double mean)
{
	if (!(mean > 0.0))
		return 0.0;
	if (mean > POISSON_NORMAL_ABOVE)
		return fmax(0.0, floor(mean + sqrt(mean) * rng_gauss(r) + 0.5));
	/* Knuth: multiply uniforms until the product drops below e^-mean. */
	double L = exp(-mean), p = 1.0;
	int k = 0;
	do {
		k++;
		p *= rng_uniform(r);
	} while (p > L);
	return k - 1;
}

/* ---- threads over rows -------------------------------------------------- */

typedef void (*row_fn)(void *ctx, int y);

struct row_job {
	row_fn fn;
	void *ctx;
	int y0, y1;
};

static void *row_worker(void *arg)
{
	struct row_job *j = arg;
	for (int y = j->y0; y < j->y1; y++)
		j->fn(j->ctx, y);
	return NULL;
}

static int thread_count(void)
{
	long n = sysconf(_SC_NPROCESSORS_ONLN);
	return n < 1 ? 1 : (n > RENDER_MAX_THREADS ? RENDER_MAX_THREADS : (int)n);
}

/* Runs fn on every row; falls back to the calling thread for any slice
 * whose thread cannot be created. */
static void for_rows(int height, row_fn fn, void *ctx)
{
	struct row_job jobs[RENDER_MAX_THREADS];
	pthread_t tid[RENDER_MAX_THREADS];
	bool started[RENDER_MAX_THREADS];
	int n = thread_count();

	if (n > height)
		n = height > 0 ? height : 1;
	for (int i = 0; i < n; i++) {
		jobs[i] = (struct row_job){ fn, ctx, (int)((long)height * i / n),
					    (int)((long)height * (i + 1) / n) };
		started[i] = i > 0 && pthread_create(&tid[i], NULL, row_worker, &jobs[i]) == 0;
	}
	row_worker(&jobs[0]);
	for (int i = 1; i < n; i++) {
		if (started[i])
			pthread_join(tid[i], NULL);
		else
			row_worker(&jobs[i]);
	}
}

/* ---- per-pixel surface geometry ---------------------------------------- */

struct pix {
	double P[3], v[3], n[3];
	double cam;
	double sigma;       /* radians */
	bool visible;
};

struct scene {
	const struct facet_config *cfg;
	const struct facet_render_opts *opts;
	struct facet_camera_model camera;
	struct facet_light_model *lights;
	int w, h;
	struct pix *pix;
	const float *sigma_map;   /* radians, or NULL */
	double kd, ks;
	/* per-frame work */
	const double *signal;     /* DN/s of the current light, NULL for dark */
	double exposure_s;
	uint64_t frame_no;
	uint16_t *frame;
	double full_scale;
};

static double dot3(const double a[3], const double b[3])
{
	return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* Nearest intersection in front of the origin, or 0 when none. */
static double ray_sphere(const double o[3], const double d[3], const double C[3], double R)
{
	double oc[3] = { o[0] - C[0], o[1] - C[1], o[2] - C[2] };
	double b = dot3(d, oc), c = dot3(oc, oc) - R * R;
	double disc = b * b - c;
	if (disc < 0.0)
		return 0.0;
	double q = sqrt(disc), s = -b - q;
	if (s <= 0.0)
		s = -b + q;   /* origin inside the sphere: nothing sensible, use far side */
	return s > 0.0 ? s : 0.0;
}

static double pixel_sigma(const struct scene *sc, int x, int y)
{
	const struct facet_render_opts *o = sc->opts;
	if (sc->sigma_map)
		return sc->sigma_map[(size_t)y * sc->w + x];
	if (o->region_sigma_deg && o->n_regions > 0) {
		int r = (int)((long)x * o->n_regions / sc->w);
		return o->region_sigma_deg[r] * FACET_DEG;
	}
	return o->sigma_deg * FACET_DEG;
}

static void setup_pixel(struct scene *sc, int x, int y, struct pix *p)
{
	const struct facet_camera_model *cm = &sc->camera;
	const struct facet_render_opts *o = sc->opts;
	struct facet_pixel_geom g;
	double org[3], dir[3];
	/* optical axis in world: third row of R */
	const double axis[3] = { cm->R[6], cm->R[7], cm->R[8] };

	memset(p, 0, sizeof(*p));
	p->sigma = pixel_sigma(sc, x, y);
	facet_camera_ray(cm, x, y, org, dir);
	double cg = cm->orthographic ? 1.0 : fmin(1.0, dot3(dir, axis));
	p->cam = 0.25 * FACET_PI / (cm->f_number * cm->f_number) * cg * cg * cg * cg;
	if (o->surface == FACET_SURFACE_SPHERE && o->sphere_radius > 0.0) {
		double s = ray_sphere(org, dir, o->sphere_centre, o->sphere_radius);
		if (s > 0.0) {
			for (int i = 0; i < 3; i++) {
				p->P[i] = org[i] + s * dir[i];
				p->n[i] = (p->P[i] - o->sphere_centre[i]) / o->sphere_radius;
				p->v[i] = -dir[i];
			}
			p->visible = dot3(p->n, p->v) > 0.0;
			return;
		}
	}
	if (facet_camera_pixel(cm, x, y, &g) < 0)
		return;
	memcpy(p->P, g.P, sizeof(p->P));
	memcpy(p->v, g.v, sizeof(p->v));
	p->n[2] = 1.0;
	p->visible = p->v[2] > 0.0;
}

static void setup_row(void *ctx, int y)
{
	struct scene *sc = ctx;
	for (int x = 0; x < sc->w; x++)
		setup_pixel(sc, x, y, &sc->pix[(size_t)y * sc->w + x]);
}

/* ---- signal and frames --------------------------------------------------- */

struct signal_job {
	struct scene *sc;
	const struct facet_light_model *light;
	double *out;
};

static double pixel_signal(const struct scene *sc, const struct pix *p,
			   const struct facet_light_model *lm)
{
	const struct facet_sample_cfg *smp = &sc->cfg->sample;
	struct facet_ts_params tp = { p->sigma, sc->kd, sc->ks, smp->refractive_index,
				      smp->extinction };
	struct facet_ts_terms t;
	double l[3], E;

	if (!p->visible)
		return 0.0;
	facet_light_at(lm, p->P, l, &E);
	if (facet_ts_eval(l, p->v, p->n, E, p->cam, &tp, &t) < 0)
		return 0.0;
	return t.I;
}

static void signal_row(void *ctx, int y)
{
	struct signal_job *j = ctx;
	size_t base = (size_t)y * j->sc->w;
	for (int x = 0; x < j->sc->w; x++)
		j->out[base + x] = pixel_signal(j->sc, &j->sc->pix[base + x], j->light);
}

static void frame_row(void *ctx, int y)
{
	struct scene *sc = ctx;
	const struct facet_camera_cfg *cc = &sc->cfg->camera;
	const struct facet_render_opts *o = sc->opts;
	size_t base = (size_t)y * sc->w;
	struct rng r;

	if (o->noise)
		rng_seed(&r, o->seed, sc->frame_no, (uint64_t)y);
	for (int x = 0; x < sc->w; x++) {
		double dn = o->ambient_dn + (sc->signal ? sc->signal[base + x] * sc->exposure_s : 0.0);
		if (o->noise) {
			/* ambient is light too: it carries shot noise */
			double e = rng_poisson(&r, dn * cc->electrons_per_dn);
			dn = e / cc->electrons_per_dn + cc->read_noise_dn * rng_gauss(&r);
		}
		dn = floor(dn + 0.5);
		sc->frame[base + x] = (uint16_t)(dn < 0.0 ? 0.0 : (dn > sc->full_scale ? sc->full_scale : dn));
	}
}

static int add_frame(struct scene *sc, struct facet_frameset_writer *wr, const char *light,
		     double exposure_us, int64_t *t_ns, struct facet_err *err)
{
	sc->exposure_s = exposure_us * 1e-6;
	for_rows(sc->h, frame_row, sc);
	int r = facet_frameset_writer_add(wr, light, exposure_us, sc->cfg->camera.gain_db, *t_ns,
					  sc->frame, err);
	*t_ns += (int64_t)(exposure_us * 1000.0) + FRAME_GAP_NS +
		 (int64_t)sc->cfg->acquisition.settle_ms * 1000000LL;
	sc->frame_no++;
	if (r == 0 && sc->opts->progress) {
		const struct facet_camera_cfg *cc = &sc->cfg->camera;
		size_t total = (size_t)cc->n_exposures * (size_t)cc->frames_per_exposure *
			       (size_t)(sc->cfg->n_lights + (sc->cfg->acquisition.dark_frames ? 1 : 0));
		sc->opts->progress((size_t)sc->frame_no, total, sc->opts->progress_user);
	}
	return r;
}

static int render_frames(struct scene *sc, struct facet_frameset_writer *wr, double *signal,
			 struct facet_err *err)
{
	const struct facet_config *cfg = sc->cfg;
	const struct facet_camera_cfg *cc = &cfg->camera;
	int64_t t_ns = 0;
	int r;

	if (cfg->acquisition.dark_frames) {
		sc->signal = NULL;
		for (int e = 0; e < cc->n_exposures; e++)
			for (int f = 0; f < cc->frames_per_exposure; f++)
				if ((r = add_frame(sc, wr, NULL, cc->exposures_us[e], &t_ns, err)) < 0)
					return r;
	}
	for (int li = 0; li < cfg->n_lights; li++) {
		struct signal_job job = { sc, &sc->lights[li], signal };
		for_rows(sc->h, signal_row, &job);
		sc->signal = signal;
		for (int e = 0; e < cc->n_exposures; e++)
			for (int f = 0; f < cc->frames_per_exposure; f++)
				if ((r = add_frame(sc, wr, cfg->lights[li].id, cc->exposures_us[e],
						   &t_ns, err)) < 0)
					return r;
	}
	return 0;
}

/* ---- set-up, checks, truth maps, configuration copy --------------------- */

static int check_inputs(const struct facet_config *cfg, const struct facet_render_opts *o,
			struct facet_err *err)
{
	const struct facet_camera_cfg *cc = &cfg->camera;

	if (cc->width <= 0 || cc->height <= 0)
		return facet_err_set(err, -EINVAL, "camera: width and height must be > 0");
	if (cc->bit_depth < 1 || cc->bit_depth > 16)
		return facet_err_set(err, -EINVAL, "camera: bit_depth must be between 1 and 16");
	if (cc->n_exposures < 1 || cc->frames_per_exposure < 1)
		return facet_err_set(err, -EINVAL, "camera: need at least one exposure and one frame per exposure");
	if (cfg->n_lights < 1)
		return facet_err_set(err, -EINVAL, "configuration has no [light ...] group");
	if (o->noise && !(cc->electrons_per_dn > 0.0))
		return facet_err_set(err, -EINVAL, "camera: electrons_per_dn must be > 0 for noise");
	if (o->noise && !(cc->read_noise_dn >= 0.0))
		return facet_err_set(err, -EINVAL, "camera: read_noise_dn must be >= 0");
	if (!(o->sigma_deg > 0.0 && o->sigma_deg <= 90.0) && !o->sigma_map && !o->region_sigma_deg)
		return facet_err_set(err, -EINVAL, "sigma: must be > 0 and <= 90 degrees");
	for (int i = 0; o->region_sigma_deg && i < o->n_regions; i++)
		if (!(o->region_sigma_deg[i] > 0.0 && o->region_sigma_deg[i] <= 90.0))
			return facet_err_set(err, -EINVAL, "sigma regions: value %d must be > 0 and <= 90 degrees",
					     i + 1);
	if (o->region_sigma_deg && (o->n_regions < 1 || o->n_regions > cc->width))
		return facet_err_set(err, -EINVAL, "sigma regions: need 1 to %d values", cc->width);
	if (!isfinite(o->ambient_dn) || o->ambient_dn < 0.0)
		return facet_err_set(err, -EINVAL, "ambient: must be >= 0 DN");
	if ((!isnan(o->kd) && !(o->kd >= 0.0 && isfinite(o->kd))) ||
	    (!isnan(o->ks) && !(o->ks >= 0.0 && isfinite(o->ks))))
		return facet_err_set(err, -EINVAL, "kd, ks: must be finite and >= 0");
	if (o->surface == FACET_SURFACE_SPHERE && !(o->sphere_radius > 0.0 && isfinite(o->sphere_radius)))
		return facet_err_set(err, -EINVAL, "sphere: radius must be > 0 mm");
	return 0;
}

static int load_sigma_map(struct scene *sc, float **map, struct facet_err *err)
{
	size_t n = (size_t)sc->w * sc->h;
	float *m = malloc(n * sizeof(*m));
	int r;

	if (!m)
		return facet_err_set(err, -ENOMEM, "out of memory");
	r = facet_image_read_f32(sc->opts->sigma_map, sc->w, sc->h, m, err);
	if (r < 0) {
		free(m);
		return r;
	}
	for (size_t i = 0; i < n; i++)
		if (!(m[i] > 0.0f && m[i] <= (float)(FACET_PI / 2))) {
			r = facet_err_set(err, -EINVAL,
					  "%s: sigma at (%zu, %zu) is %g; must be in (0, pi/2] radians",
					  sc->opts->sigma_map, i % (size_t)sc->w, i / (size_t)sc->w,
					  (double)m[i]);
			free(m);
			return r;
		}
	*map = m;
	return 0;
}

static int scene_init(struct scene *sc, const struct facet_config *cfg,
		      const struct facet_render_opts *o, float **sigma_map, struct facet_err *err)
{
	int r;

	memset(sc, 0, sizeof(*sc));
	*sigma_map = NULL;
	sc->cfg = cfg;
	sc->opts = o;
	sc->w = cfg->camera.width;
	sc->h = cfg->camera.height;
	sc->full_scale = (double)((1u << cfg->camera.bit_depth) - 1u);
	if ((r = check_inputs(cfg, o, err)) < 0)
		return r;
	if (facet_camera_from_config(&cfg->camera, &sc->camera) < 0)
		return facet_err_set(err, -EINVAL,
				     "camera: degenerate pose or intrinsics (look_at = position, up along the view, f_number, fx/fy or pixel_mm not > 0)");
	sc->lights = calloc((size_t)cfg->n_lights, sizeof(*sc->lights));
	sc->pix = calloc((size_t)sc->w * sc->h, sizeof(*sc->pix));
	if (!sc->lights || !sc->pix)
		return facet_err_set(err, -ENOMEM, "out of memory");
	for (int i = 0; i < cfg->n_lights; i++)
		facet_light_from_config(&cfg->lights[i], &sc->lights[i]);
	if (o->sigma_map) {
		if ((r = load_sigma_map(sc, sigma_map, err)) < 0)
			return r;
		sc->sigma_map = *sigma_map;
	}
	for_rows(sc->h, setup_row, sc);
	return 0;
}

static void scene_fini(struct scene *sc)
{
	free(sc->lights);
	free(sc->pix);
}

/* Brightest diffuse response cam * E * cos(theta_i) over pixels and lights. */
static double max_diffuse_unit(const struct scene *sc)
{
	double best = 0.0;
	for (size_t i = 0; i < (size_t)sc->w * sc->h; i++) {
		const struct pix *p = &sc->pix[i];
		if (!p->visible)
			continue;
		for (int li = 0; li < sc->cfg->n_lights; li++) {
			double l[3], E;
			facet_light_at(&sc->lights[li], p->P, l, &E);
			double nl = dot3(p->n, l);
			if (nl > 0.0)
				best = fmax(best, p->cam * E * nl);
		}
	}
	return best;
}

static double longest_exposure_s(const struct facet_camera_cfg *cc)
{
	double t = 0.0;
	for (int e = 0; e < cc->n_exposures; e++)
		t = fmax(t, cc->exposures_us[e] * 1e-6);
	return t;
}

static int resolve_k(struct scene *sc, struct facet_err *err)
{
	const struct facet_render_opts *o = sc->opts;
	sc->kd = o->kd;
	sc->ks = o->ks;
	if (!isnan(sc->kd) && !isnan(sc->ks))
		return 0;
	double unit = max_diffuse_unit(sc), t = longest_exposure_s(&sc->cfg->camera);
	if (!(unit > 0.0) || !(t > 0.0))
		return facet_err_set(err, -EINVAL,
				     "no pixel sees a lit surface: cannot choose k_d/k_s (give --kd and --ks)");
	double k = AUTO_DIFFUSE_FRACTION * sc->full_scale / (unit * t);
	if (isnan(sc->kd))
		sc->kd = k;
	if (isnan(sc->ks))
		sc->ks = k;
	return 0;
}

int facet_render_auto_k(const struct facet_config *cfg, const struct facet_render_opts *opts,
			double *kd, double *ks, struct facet_err *err)
{
	struct scene sc;
	float *map = NULL;
	int r = scene_init(&sc, cfg, opts, &map, err);
	if (r == 0)
		r = resolve_k(&sc, err);
	if (r == 0) {
		*kd = sc.kd;
		*ks = sc.ks;
	}
	scene_fini(&sc);
	free(map);
	return r;
}

static int write_map(const char *dir, const char *name, int w, int h, int channels,
		     float *data, struct facet_err *err)
{
	char path[FACET_PATH_MAX + 64];
	struct facet_image img = { w, h, channels, FACET_SAMPLE_F32, data };
	snprintf(path, sizeof(path), "%s/%s", dir, name);
	return facet_image_write_tiff(path, &img, err);
}

/* truth_*.tiff: NaN where the pixel sees no surface. */
static int write_truth(const struct scene *sc, const char *dir, struct facet_err *err)
{
	size_t n = (size_t)sc->w * sc->h;
	float *a = malloc(n * 3 * sizeof(float));
	int r = 0;

	if (!a)
		return facet_err_set(err, -ENOMEM, "out of memory");
	for (int which = 0; which < 3 && r == 0; which++) {
		static const char *const names[] = { "truth_sigma.tiff", "truth_kd.tiff", "truth_ks.tiff" };
		for (size_t i = 0; i < n; i++) {
			double val = which == 0 ? sc->pix[i].sigma : which == 1 ? sc->kd : sc->ks;
			a[i] = sc->pix[i].visible ? (float)val : NAN;
		}
		r = write_map(dir, names[which], sc->w, sc->h, 1, a, err);
	}
	if (r == 0 && sc->opts->surface == FACET_SURFACE_SPHERE) {
		for (size_t i = 0; i < n; i++)
			for (int c = 0; c < 3; c++)
				a[3 * i + c] = sc->pix[i].visible ? (float)sc->pix[i].n[c] : NAN;
		r = write_map(dir, "truth_normal.tiff", sc->w, sc->h, 3, a, err);
	}
	free(a);
	return r;
}

/* facet.conf of the set: the same bench, replaying itself. */
static int write_config_copy(const struct facet_config *cfg, const char *dir, struct facet_err *err)
{
	char path[FACET_PATH_MAX + 64];
	struct facet_config *copy = facet_config_dup(cfg);
	int fd, r = 0;
	FILE *f;

	if (!copy)
		return facet_err_set(err, -ENOMEM, "out of memory");
	snprintf(copy->camera.driver, sizeof(copy->camera.driver), "replay");
	snprintf(copy->camera.device, sizeof(copy->camera.device), ".");
	copy->acquisition.light_driver = FACET_LIGHTS_SIM;
	snprintf(path, sizeof(path), "%s/%s", dir, FACET_FRAMESET_CONF);
	fd = open(path, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
	f = fd >= 0 ? fdopen(fd, "w") : NULL;
	if (!f) {
		r = -errno;
		if (fd >= 0)
			close(fd);
		facet_config_free(copy);
		return facet_err_set(err, r, "%s: cannot create: %s", path, strerror(-r));
	}
	if (facet_config_dump(copy, f) < 0)
		r = facet_err_set(err, -EIO, "%s: write error", path);
	if (fclose(f) != 0 && r == 0)
		r = facet_err_set(err, -EIO, "%s: write error", path);
	facet_config_free(copy);
	return r;
}

/* Removes what this render wrote into its temporary directory. */
static void remove_partial(const char *dir)
{
	DIR *d = opendir(dir);
	struct dirent *e;

	if (d) {
		while ((e = readdir(d)))
			if (strcmp(e->d_name, ".") && strcmp(e->d_name, ".."))
				unlinkat(dirfd(d), e->d_name, 0);
		closedir(d);
	}
	rmdir(dir);
}

static int render_into(struct scene *sc, const char *tmp, struct facet_err *err)
{
	struct facet_frameset_writer *wr = NULL;
	size_t n = (size_t)sc->w * sc->h;
	double *signal = malloc(n * sizeof(*signal));
	int r;

	sc->frame = malloc(n * sizeof(*sc->frame));
	if (!signal || !sc->frame) {
		r = facet_err_set(err, -ENOMEM, "out of memory");
		goto out;
	}
	r = facet_frameset_writer_new(tmp, sc->w, sc->h, sc->cfg->camera.bit_depth, &wr, err);
	if (r == 0)
		r = render_frames(sc, wr, signal, err);
	if (r == 0)
		r = facet_frameset_writer_finish(wr, err);
	if (r == 0)
		r = write_config_copy(sc->cfg, tmp, err);
	if (r == 0 && sc->opts->write_truth)
		r = write_truth(sc, tmp, err);
out:
	facet_frameset_writer_free(wr);
	free(signal);
	free(sc->frame);
	sc->frame = NULL;
	return r;
}

int facet_render_frameset(const struct facet_config *cfg, const char *out_dir,
			  const struct facet_render_opts *opts, struct facet_err *err)
{
	char tmp[FACET_PATH_MAX];
	struct scene sc;
	struct stat st;
	float *map = NULL;
	int r;

	if (strlen(out_dir) + 32 >= sizeof(tmp))
		return facet_err_set(err, -ENAMETOOLONG, "%s: path too long", out_dir);
	if (lstat(out_dir, &st) == 0)
		return facet_err_set(err, -EEXIST, "%s: already exists (choose a new directory)", out_dir);
	snprintf(tmp, sizeof(tmp), "%s.partial-%ld", out_dir, (long)getpid());
	r = scene_init(&sc, cfg, opts, &map, err);
	if (r == 0)
		r = resolve_k(&sc, err);
	if (r == 0 && mkdir(tmp, 0755) != 0)
		r = facet_err_set(err, -errno, "%s: cannot create: %s", tmp, strerror(errno));
	else if (r == 0) {
		r = render_into(&sc, tmp, err);
		if (r == 0 && rename(tmp, out_dir) != 0)
			r = facet_err_set(err, -errno, "%s: cannot rename to %s: %s", tmp, out_dir,
					  strerror(errno));
		if (r < 0)
			remove_partial(tmp);
	}
	scene_fini(&sc);
	free(map);
	return r;
}
