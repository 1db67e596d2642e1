/* Light registry and the wrappers that keep the state: the index that is
 * on is remembered here, so every driver reports it the same way, and
 * close always switches everything off before releasing the lines. */
#include <errno.h>
#include <stdlib.h>

#include "drivers/light.h"

extern const struct facet_light_ops facet_light_sim_ops;
/* Built only with libgpiod, under the FACET_HAVE_GPIOD the Makefile sets
 * then. A strong reference: a weak one would not pull drivers/gpiod.o out
 * of libfacet.a and the driver would be missing from every binary. */
#if defined(FACET_HAVE_GPIOD)
extern const struct facet_light_ops facet_light_gpiod_ops;
#define GPIOD_OPS (&facet_light_gpiod_ops)
#else
#define GPIOD_OPS NULL
#endif

struct facet_lights {
	const struct facet_light_ops *ops;
	void *priv;
	int n_lights;
	int state;                 /* -1 all off; FACET_LIGHT_UNKNOWN after a failed switch */
};

const struct facet_light_ops *facet_light_driver(enum facet_light_driver d)
{
	switch (d) {
	case FACET_LIGHTS_SIM:
		return &facet_light_sim_ops;
	case FACET_LIGHTS_GPIOD:
		return GPIOD_OPS;
	}
	return NULL;
}

int facet_lights_open(const struct facet_config *cfg, struct facet_lights **out, struct facet_err *err)
{
	const struct facet_light_ops *ops = facet_light_driver(cfg->acquisition.light_driver);
	struct facet_lights *l;
	int r;

	*out = NULL;
	if (!ops)
		return facet_err_set(err, -ENOTSUP, "lights: driver %s not built into this facet",
				     cfg->acquisition.light_driver == FACET_LIGHTS_GPIOD ? "gpiod" : "?");
	l = calloc(1, sizeof(*l));
	if (!l)
		return facet_err_set(err, -ENOMEM, "lights: out of memory");
	l->ops = ops;
	l->n_lights = cfg->n_lights;
	r = ops->open(cfg, &l->priv, err);
	if (r < 0) {
		free(l);
		return r;
	}
	l->state = FACET_LIGHT_UNKNOWN;
	r = facet_lights_set(l, -1, err);
	if (r < 0) {
		facet_lights_close(l);
		return r;
	}
	*out = l;
	return 0;
}

int facet_lights_set(struct facet_lights *l, int index, struct facet_err *err)
{
	int r;

	if (!l)
		return facet_err_set(err, -EINVAL, "lights: not open");
	if (index < -1 || index >= l->n_lights)
		return facet_err_set(err, -EINVAL, "lights: index %d out of range (%d lights)", index,
				     l->n_lights);
	r = l->ops->set(l->priv, index, err);
	/* After a failure the hardware state is unknown: report it as such
	 * rather than claiming the old or the new one. */
	l->state = r < 0 ? FACET_LIGHT_UNKNOWN : index;
	return r;
}

int facet_lights_state(const struct facet_lights *l)
{
	int index;

	if (!l)
		return -1;
	if (l->state == FACET_LIGHT_UNKNOWN || !l->ops->get)
		return l->state;
	/* What the lines say, where the driver can read them. */
	return l->ops->get(l->priv, &index) < 0 ? FACET_LIGHT_UNKNOWN : index;
}

const char *facet_lights_describe(const struct facet_lights *l)
{
	if (!l)
		return "none";
	return l->ops->describe ? l->ops->describe(l->priv) : l->ops->name;
}

void facet_lights_close(struct facet_lights *l)
{
	if (!l)
		return;
	/* close() switches off itself too; switching here first keeps the
	 * contract even for a driver whose close forgets. */
	l->ops->set(l->priv, -1, NULL);
	l->ops->close(l->priv);
	free(l);
}
