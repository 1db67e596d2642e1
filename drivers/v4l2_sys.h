/* The seam between the v4l2 camera driver (drivers/v4l2.c) and the kernel:
 * every system call the driver makes goes through one of these function
 * pointers. They default to the real syscalls; a test installs a fake
 * "kernel" with facet_v4l2_sys_set() before opening the camera (the driver
 * captures the table at open, so one camera keeps one kernel for its life). */
#ifndef FACET_DRIVERS_V4L2_SYS_H
#define FACET_DRIVERS_V4L2_SYS_H

#include <poll.h>
#include <stddef.h>
#include <sys/types.h>

#include "drivers/camera.h"

struct facet_v4l2_sys {
	/* Same contracts as open(2), close(2), ioctl(2), mmap(2), munmap(2),
	 * poll(2): -1 with errno on failure (mmap: MAP_FAILED). */
	int (*open)(const char *path, int flags);
	int (*close)(int fd);
	int (*ioctl)(int fd, unsigned long request, void *arg);
	void *(*mmap)(void *addr, size_t length, int prot, int flags, int fd, off_t offset);
	int (*munmap)(void *addr, size_t length);
	int (*poll)(struct pollfd *fds, nfds_t nfds, int timeout_ms);
};

/* The real system calls. */
extern const struct facet_v4l2_sys facet_v4l2_sys_real;

/* Installs sys for cameras opened from now on; NULL restores the real one.
 * Not thread-safe: tests call it before opening. */
void facet_v4l2_sys_set(const struct facet_v4l2_sys *sys);
const struct facet_v4l2_sys *facet_v4l2_sys_get(void);

/* The driver's ops table (drivers/v4l2.c), referenced by the registry. */
extern const struct facet_camera_ops facet_camera_v4l2_ops;

#endif
