#include "io/jsonfile.h"
#include "common/fsutil.h"

#include <errno.h>
#include <fcntl.h>
#include <libgen.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

static void fsync_parent(const char *path)
{
	char tmp[4096];
	int fd;

	snprintf(tmp, sizeof(tmp), "%s", path);
	fd = open(dirname(tmp), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
	if (fd >= 0) {
		fsync(fd); /* best effort: some file systems refuse it on directories */
		close(fd);
	}
}

#define JSON_FLAGS (JSON_INDENT(2) | JSON_PRESERVE_ORDER | JSON_REAL_PRECISION(17))

int facet_json_write_new(const char *path, const json_t *root, struct facet_err *err)
{
	char *text = json_dumps(root, JSON_FLAGS);
	size_t len = text ? strlen(text) : 0;
	char *all = text ? realloc(text, len + 2) : NULL;
	int r;

	if (!all) {
		free(text);
		return facet_err_set(err, -ENOMEM, "%s: out of memory", path);
	}
	all[len] = '\n';
	all[len + 1] = '\0';
	r = facet_file_write_new(path, all, len + 1, err);
	free(all);
	return r;
}

int facet_json_write_atomic(const char *path, const json_t *root, struct facet_err *err)
{
	char tmp[4096 + 16];
	int fd, e = 0;

	if (snprintf(tmp, sizeof(tmp), "%s.tmpXXXXXX", path) >= (int)sizeof(tmp))
		return facet_err_set(err, -ENAMETOOLONG, "%s: path too long", path);
	fd = mkostemp(tmp, O_CLOEXEC);
	if (fd < 0) {
		e = errno;
		return facet_err_set(err, -e, "%s: cannot create: %s", path, strerror(e));
	}
	/* mkostemp makes 0600; results and manifests are meant to be shared */
	if (fchmod(fd, 0644) != 0)
		e = errno;
	else if (json_dumpfd(root, fd, JSON_FLAGS) != 0)
		e = errno ? errno : EIO;
	else if (write(fd, "\n", 1) != 1 || fsync(fd) != 0)
		e = errno ? errno : EIO;
	if (close(fd) != 0 && !e)
		e = errno;
	if (!e && rename(tmp, path) != 0)
		e = errno;
	if (e) {
		unlink(tmp);
		return facet_err_set(err, -e, "%s: cannot write: %s", path, strerror(e));
	}
	fsync_parent(path);
	return 0;
}
