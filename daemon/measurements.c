#include "daemon/measurements.h"

#include <errno.h>
#include <fcntl.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "daemon/results.h"
#include "io/archive.h"

/* The directory name of a result, without its output directory. */
static int open_name(const char *outdir, const char *name)
{
	int dfd, fd;

	if (!facetd_result_name_is_ours(name))
		return -ENOENT;
	if ((dfd = open(outdir, O_RDONLY | O_DIRECTORY | O_CLOEXEC)) < 0)
		return -ENOENT;
	fd = openat(dfd, name, O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC);
	close(dfd);
	return fd < 0 ? -ENOENT : fd;
}

static bool is_number(const char *s)
{
	size_t n = strspn(s, "0123456789");

	return n > 0 && n <= 18 && !s[n] && s[0] != '0';
}

/* Measurement number id of the archive: its result directory, which must
 * still be under outdir (a reload may have moved the output directory). */
static int open_number(struct facet_archive *a, const char *outdir, const char *ref,
		       struct facet_err *err)
{
	unsigned long long id = strtoull(ref, NULL, 10);
	json_t *m = NULL;
	const char *state, *path, *base;
	int fd;

	if (!a)
		return facet_err_set(err, -ENOENT, "no archive: measurements are named by their "
				     "result directory");
	int r = facet_archive_get(a, id, &m, err);

	if (r == -ENOENT)
		return facet_err_set(err, -ENOENT, "no measurement %llu", id);
	if (r < 0)
		return -ENOENT;
	state = json_string_value(json_object_get(m, "state"));
	path = json_string_value(json_object_get(m, "path"));
	if (!path || strcmp(state ? state : "", "done")) {
		facet_err_set(err, -ENOENT, "measurement %llu %s: it has no result files", id,
			      state ? state : "has no state");
		json_decref(m);
		return -ENOENT;
	}
	if (json_is_true(json_object_get(m, "pruned"))) {
		json_decref(m);
		return facet_err_set(err, -ENOENT, "measurement %llu: retention removed its files",
				     id);
	}
	base = strrchr(path, '/');
	fd = open_name(outdir, base ? base + 1 : path);
	if (fd < 0)
		facet_err_set(err, -ENOENT, "measurement %llu: %s is not in the output directory "
			      "%s", id, path, outdir);
	json_decref(m);
	return fd;
}

int facetd_measurement_open(struct facet_archive *archive, const char *outdir, const char *ref,
			    struct facet_err *err)
{
	int fd;

	if (is_number(ref))
		return open_number(archive, outdir, ref, err);
	fd = open_name(outdir, ref);
	if (fd < 0)
		facet_err_set(err, -ENOENT, "no measurement %.200s", ref);
	return fd;
}

int facetd_measurement_file(int dirfd, const char *name)
{
	struct stat st;
	int fd;

	if (!name[0] || name[0] == '.' || strchr(name, '/'))
		return -ENOENT;
	fd = openat(dirfd, name, O_RDONLY | O_NOFOLLOW | O_CLOEXEC | O_NONBLOCK);
	if (fd < 0)
		return -ENOENT;
	if (fstat(fd, &st) < 0 || !S_ISREG(st.st_mode)) {
		close(fd);
		return -ENOENT;
	}
	return fd;
}
