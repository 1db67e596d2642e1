/* libgpiod 1.6 backend of the gpiod light driver (Debian 12). It uses GPIO
 * uAPI v1, which kernels built without CONFIG_GPIO_CDEV_V1 reject (every
 * request fails with EINVAL): build against libgpiod 2.x there. */
#include "drivers/gpiod_backend.h"

#include <errno.h>
#include <stdio.h>
#include <string.h>

#include <gpiod.h>

static int v1_chip_open(const char *path, void **chip)
{
	struct gpiod_chip *c;
	errno = 0;
	c = gpiod_chip_open(path);   /* O_RDWR | O_CLOEXEC */
	if (!c)
		return errno ? -errno : -ENODEV;
	*chip = c;
	return 0;
}

static int v1_chip_info(void *chip, struct facet_gpiod_chip_info *info)
{
	struct gpiod_chip *c = chip;
	snprintf(info->name, sizeof(info->name), "%s", gpiod_chip_name(c));
	snprintf(info->label, sizeof(info->label), "%s", gpiod_chip_label(c));
	info->num_lines = gpiod_chip_num_lines(c);
	return 0;
}

static int v1_line_name(void *chip, unsigned offset, char *buf, size_t n)
{
	struct gpiod_line *l = gpiod_chip_get_line(chip, offset);
	const char *name;
	if (!l)
		return errno ? -errno : -EINVAL;
	name = gpiod_line_name(l);
	snprintf(buf, n, "%s", name ? name : "");
	return 0;
}

static int v1_request_output(void *chip, unsigned offset, bool active_low, const char *consumer,
			     void **line)
{
	struct gpiod_line *l;
	errno = 0;
	l = gpiod_chip_get_line(chip, offset);
	if (!l)
		return errno ? -errno : -EINVAL;
	if (gpiod_line_request_output_flags(l, consumer,
					    active_low ? GPIOD_LINE_REQUEST_FLAG_ACTIVE_LOW : 0,
					    0) < 0)
		return errno ? -errno : -EIO;
	*line = l;
	return 0;
}

static int v1_set_value(void *line, int value)
{
	return gpiod_line_set_value(line, value) < 0 ? (errno ? -errno : -EIO) : 0;
}

static int v1_get_value(void *line, int *value)
{
	errno = 0;
	int v = gpiod_line_get_value(line);
	if (v < 0)
		return errno ? -errno : -EIO;
	*value = v;
	return 0;
}

static void v1_release(void *line)
{
	gpiod_line_release(line);
}

static void v1_chip_close(void *chip)
{
	gpiod_chip_close(chip);
}

static const char *v1_version(void)
{
	static char text[48];
	snprintf(text, sizeof(text), "libgpiod %s", gpiod_version_string());
	return text;
}

const struct facet_gpiod_backend facet_gpiod_backend_lib = {
	.list_chips = facet_gpiod_list_dev,
	.chip_open = v1_chip_open,
	.chip_info = v1_chip_info,
	.line_name = v1_line_name,
	.request_output = v1_request_output,
	.set_value = v1_set_value,
	.get_value = v1_get_value,
	.release = v1_release,
	.chip_close = v1_chip_close,
	.version = v1_version,
};
