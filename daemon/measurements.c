#include "daemon/measurements.h"

#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "config/config.h"
#include "daemon/results.h"

static int cmp_desc(const void *a, const void *b)
{
	return strcmp(*(char *const *)b, *(char *const *)a);
}

/* Result names, newest first (the name starts with its UTC time). */
static char **result_names(const char *outdir, size_t *n_out)
{
	DIR *d = opendir(outdir);
	struct dirent *e;
	char **names = NULL;
	size_t n = 0, cap = 0;

	*n_out = 0;
	if (!d)
		return NULL;
	while ((e = readdir(d))) {
		if (!facetd_result_name_is_ours(e->d_name))
			continue;
		if (n == cap) {
			char **p = realloc(names, (cap = cap ? cap * 2 : 64) * sizeof(*names));
			if (!p)
				break;
			names = p;
		}
		if (!(names[n] = strdup(e->d_name)))
			break;
		n++;
	}
	closedir(d);
	if (n > 1)   /* names is NULL for an empty directory */
		qsort(names, n, sizeof(*names), cmp_desc);
	*n_out = n;
	return names;
}

static json_t *row(const char *outdir, const char *name, json_t *report)
{
	json_t *stats = json_object_get(json_object_get(report, "stats"), "sigma_alpha_deg");
	json_t *o = json_pack("{s:s, s:O, s:s, s:O, s:O, s:O, s:O, s:I}", "id", name, "sample",
			      json_object_get(report, "sample_id") ?: json_null(), "state", "done",
			      "started", json_object_get(report, "started") ?: json_null(),
			      "finished", json_object_get(report, "finished") ?: json_null(),
			      "sigma_alpha_deg_median",
			      json_object_get(stats, "median") ?: json_null(), "fitted",
			      json_object_get(json_object_get(report, "counts"), "fitted") ?:
				      json_null(),
			      "warnings",
			      (json_int_t)json_array_size(json_object_get(report, "warnings")));

	if (o)
		json_object_set_new(o, "path", json_sprintf("%s/%s", outdir, name));
	return o;
}

json_t *facetd_measurements_list(const char *outdir, const char *sample, int limit,
				 struct facet_err *err)
{
	size_t n = 0;
	char **names = result_names(outdir, &n);
	json_t *arr = json_array();

	(void)err;
	for (size_t i = 0; i < n; i++) {
		char path[FACET_PATH_MAX + 300];
		json_t *report, *sid;
		if ((int)json_array_size(arr) < limit) {
			snprintf(path, sizeof(path), "%s/%s/report.json", outdir, names[i]);
			report = json_load_file(path, 0, NULL);
			sid = json_object_get(report, "sample_id");
			if (report && (!sample || (json_is_string(sid) &&
						   !strcmp(json_string_value(sid), sample))))
				json_array_append_new(arr, row(outdir, names[i], report));
			json_decref(report);
		}
		free(names[i]);
	}
	free(names);
	return json_pack("{s:b, s:o}", "ok", 1, "measurements", arr);
}

int facetd_measurement_open(const char *outdir, const char *id)
{
	int dfd, fd;

	if (!facetd_result_name_is_ours(id))
		return -ENOENT;
	if ((dfd = open(outdir, O_RDONLY | O_DIRECTORY | O_CLOEXEC)) < 0)
		return -ENOENT;
	fd = openat(dfd, id, O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC);
	close(dfd);
	return fd < 0 ? -ENOENT : fd;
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
