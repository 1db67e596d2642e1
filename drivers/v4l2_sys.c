/* Real system calls behind the v4l2 seam (see drivers/v4l2_sys.h). */
#include "drivers/v4l2_sys.h"

#include <fcntl.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

/* open(2) is variadic; the driver never creates files, so no mode. */
static int sys_open(const char *path, int flags)
{
	return open(path, flags);
}

static int sys_ioctl(int fd, unsigned long request, void *arg)
{
	return ioctl(fd, request, arg);
}

const struct facet_v4l2_sys facet_v4l2_sys_real = {
	.open = sys_open,
	.close = close,
	.ioctl = sys_ioctl,
	.mmap = mmap,
	.munmap = munmap,
	.poll = poll,
};

static const struct facet_v4l2_sys *current_sys = &facet_v4l2_sys_real;

void facet_v4l2_sys_set(const struct facet_v4l2_sys *sys)
{
	current_sys = sys ? sys : &facet_v4l2_sys_real;
}

const struct facet_v4l2_sys *facet_v4l2_sys_get(void)
{
	return current_sys;
}
