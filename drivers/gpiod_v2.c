/* libgpiod 2.x backend of the gpiod light driver (GPIO uAPI v2: works on
 * kernels built without CONFIG_GPIO_CDEV_V1). One request per line, so
 * active_low can differ from line to line and a failure names its line. */
#include "drivers/gpiod_backend.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <gpiod.h>

struct v2_line {
	struct gpiod_line_request *request;
	unsigned int offset;
};

static int err_or(int fallback)
{
	return errno ? -errno : fallback;
}

static int v2_chip_open(const char *path, void **chip)
{
	struct gpiod_chip *c;
	errno = 0;
	c = gpiod_chip_open(path);   /* O_RDWR | O_CLOEXEC; checks it is a GPIO chip */
	if (!c)
		return err_or(-ENODEV);
	*chip = c;
	return 0;
}

static int v2_chip_info(void *chip, struct facet_gpiod_chip_info *info)
{
	struct gpiod_chip_info *ci;
	errno = 0;
	ci = gpiod_chip_get_info(chip);
	if (!ci)
		return err_or(-EIO);
	snprintf(info->name, sizeof(info->name), "%s", gpiod_chip_info_get_name(ci));
	snprintf(info->label, sizeof(info->label), "%s", gpiod_chip_info_get_label(ci));
	info->num_lines = (unsigned)gpiod_chip_info_get_num_lines(ci);
	gpiod_chip_info_free(ci);
	return 0;
}

static int v2_line_name(void *chip, unsigned offset, char *buf, size_t n)
{
	struct gpiod_line_info *li;
	const char *name;
	errno = 0;
	li = gpiod_chip_get_line_info(chip, offset);
	if (!li)
		return err_or(-EINVAL);
	name = gpiod_line_info_get_name(li);
	snprintf(buf, n, "%s", name ? name : "");
	gpiod_line_info_free(li);
	return 0;
}

static struct gpiod_line_request *request_one(struct gpiod_chip *chip, unsigned int offset,
					      bool active_low, const char *consumer)
{
	struct gpiod_line_settings *ls = gpiod_line_settings_new();
	struct gpiod_line_config *lc = gpiod_line_config_new();
	struct gpiod_request_config *rc = gpiod_request_config_new();
	struct gpiod_line_request *req = NULL;

	if (ls && lc && rc &&
	    gpiod_line_settings_set_direction(ls, GPIOD_LINE_DIRECTION_OUTPUT) == 0 &&
	    gpiod_line_settings_set_output_value(ls, GPIOD_LINE_VALUE_INACTIVE) == 0) {
		/* the kernel inverts active-low lines: INACTIVE = LED off */
		gpiod_line_settings_set_active_low(ls, active_low);
		if (gpiod_line_config_add_line_settings(lc, &offset, 1, ls) == 0) {
			gpiod_request_config_set_consumer(rc, consumer);
			req = gpiod_chip_request_lines(chip, rc, lc);
		}
	}
	int saved = errno;
	gpiod_request_config_free(rc);
	gpiod_line_config_free(lc);
	gpiod_line_settings_free(ls);
	errno = saved;
	return req;
}

static int v2_request_output(void *chip, unsigned offset, bool active_low, const char *consumer,
			     void **line)
{
	struct v2_line *l = calloc(1, sizeof(*l));
	if (!l)
		return -ENOMEM;
	errno = 0;
	l->offset = offset;
	l->request = request_one(chip, offset, active_low, consumer);
	if (!l->request) {
		int r = err_or(-EIO);
		free(l);
		return r;
	}
	*line = l;
	return 0;
}

static int v2_set_value(void *line, int value)
{
	struct v2_line *l = line;
	errno = 0;
	if (gpiod_line_request_set_value(l->request, l->offset,
					 value ? GPIOD_LINE_VALUE_ACTIVE : GPIOD_LINE_VALUE_INACTIVE) < 0)
		return err_or(-EIO);
	return 0;
}

static int v2_get_value(void *line, int *value)
{
	struct v2_line *l = line;
	errno = 0;
	enum gpiod_line_value v = gpiod_line_request_get_value(l->request, l->offset);
	if (v == GPIOD_LINE_VALUE_ERROR)
		return err_or(-EIO);
	*value = v == GPIOD_LINE_VALUE_ACTIVE;
	return 0;
}

static void v2_release(void *line)
{
	struct v2_line *l = line;
	gpiod_line_request_release(l->request);
	free(l);
}

static void v2_chip_close(void *chip)
{
	gpiod_chip_close(chip);
}

static const char *v2_version(void)
{
	static char text[48];
	snprintf(text, sizeof(text), "libgpiod %s", gpiod_api_version());
	return text;
}

const struct facet_gpiod_backend facet_gpiod_backend_lib = {
	.list_chips = facet_gpiod_list_dev,
	.chip_open = v2_chip_open,
	.chip_info = v2_chip_info,
	.line_name = v2_line_name,
	.request_output = v2_request_output,
	.set_value = v2_set_value,
	.get_value = v2_get_value,
	.release = v2_release,
	.chip_close = v2_chip_close,
	.version = v2_version,
};
