#include "daemon/results.h"

#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "common/fsutil.h"
#include "core/pipeline.h"

static bool sample_char_ok(char c)
{
	return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') ||
	       c == '.' || c == '_' || c == '-';
}

void facetd_sanitize_sample(const char *sample, char *out, size_t len)
{
	size_t n = 0;

	if (len == 0)
		return;
	if (len > FACETD_SAMPLE_MAX)
		len = FACETD_SAMPLE_MAX;
	for (const char *p = sample ? sample : ""; *p && n + 1 < len; p++)
		out[n++] = sample_char_ok(*p) ? *p : '_';
	out[n] = '\0';
	if (out[0] == '.')
		out[0] = '_';
	if (n == 0)
		snprintf(out, len, "unnamed");
}

int facetd_result_path(const char *outdir, const char *sample, time_t t, char *out, size_t len,
		       struct facet_err *err)
{
	char clean[FACETD_SAMPLE_MAX], stamp[32];
	struct tm tm;
	struct stat st;

	facetd_sanitize_sample(sample, clean, sizeof(clean));
	if (!gmtime_r(&t, &tm) || !strftime(stamp, sizeof(stamp), "%Y%m%dT%H%M%SZ", &tm))
		return facet_err_set(err, -EINVAL, "cannot format the time of the measurement");
	for (int i = 1; i < 100; i++) {
		int n = i == 1 ? snprintf(out, len, "%s/%s-%s", outdir, stamp, clean)
			       : snprintf(out, len, "%s/%s-%s-%d", outdir, stamp, clean, i);
		if (n < 0 || (size_t)n >= len)
			return facet_err_set(err, -ENAMETOOLONG, "%s: result path too long", outdir);
		/* A temporary of the same name may be in flight as well. */
		if (lstat(out, &st) < 0 && errno == ENOENT)
			return 0;
	}
	return facet_err_set(err, -EEXIST, "%s/%s-%s: 99 results with this name already exist",
			     outdir, stamp, clean);
}

/* "YYYYmmddTHHMMSSZ-": digits, except for the letters at 8 and 15. */
static bool stamp_prefix_ok(const char *s)
{
	for (int i = 0; i < 17; i++) {
		char want = i == 8 ? 'T' : i == 15 ? 'Z' : i == 16 ? '-' : 0;
		if (want ? s[i] != want : (s[i] < '0' || s[i] > '9'))
			return false;
	}
	return true;
}

bool facetd_result_name_is_ours(const char *name)
{
	size_t n = strlen(name);

	if (n < 17 || !stamp_prefix_ok(name))
		return false;
	for (size_t i = 17; i < n; i++)
		if (!sample_char_ok(name[i]))
			return false;
	return name[17] != '\0' && name[17] != '.';
}

bool facetd_tmp_name_is_ours(const char *name)
{
	char base[256];
	const char *tail;
	size_t n;

	if (!facet_tmpdir_name_is(name, FACETD_TMP_PRODUCER))
		return false;
	tail = strstr(name, ".tmp-" FACETD_TMP_PRODUCER "-");
	n = (size_t)(tail - (name + 1));
	if (n >= sizeof(base))
		return false;
	memcpy(base, name + 1, n);
	base[n] = '\0';
	return facetd_result_name_is_ours(base);
}

static long long tree_bytes_at(int dirfd)
{
	long long total = 0;
	DIR *d = fdopendir(dirfd);
	struct dirent *e;

	if (!d) {
		close(dirfd);
		return 0;
	}
	while ((e = readdir(d))) {
		struct stat st;
		if (!strcmp(e->d_name, ".") || !strcmp(e->d_name, ".."))
			continue;
		if (fstatat(dirfd, e->d_name, &st, AT_SYMLINK_NOFOLLOW) < 0)
			continue;
		total += st.st_size;
		if (S_ISDIR(st.st_mode)) {
			int sub = openat(dirfd, e->d_name,
					 O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC);
			if (sub >= 0)
				total += tree_bytes_at(sub);
		}
	}
	closedir(d);
	return total;
}

long long facetd_tree_bytes(const char *path)
{
	int fd = open(path, O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC);

	return fd < 0 ? 0 : tree_bytes_at(fd);
}

struct result_entry {
	char name[256];
	long long bytes;
	struct timespec mtime;
};

/* Oldest first: by the time in the name (seconds), then, for results of
 * the same second, by when the directory was last written. */
static int cmp_entry(const void *pa, const void *pb)
{
	const struct result_entry *a = pa, *b = pb;
	int r = strncmp(a->name, b->name, 16);

	if (r)
		return r;
	if (a->mtime.tv_sec != b->mtime.tv_sec)
		return a->mtime.tv_sec < b->mtime.tv_sec ? -1 : 1;
	if (a->mtime.tv_nsec != b->mtime.tv_nsec)
		return a->mtime.tv_nsec < b->mtime.tv_nsec ? -1 : 1;
	return strcmp(a->name, b->name);
}

/* Our result directories in outdir, oldest first (the names sort by time). */
static int list_results(const char *outdir, struct result_entry **out, size_t *n_out)
{
	DIR *d = opendir(outdir);
	struct result_entry *v = NULL;
	size_t n = 0, cap = 0;
	struct dirent *e;

	if (!d)
		return errno == ENOENT ? 0 : -errno;
	while ((e = readdir(d))) {
		char path[FACET_PATH_MAX + 300];
		struct stat st;
		if (!facetd_result_name_is_ours(e->d_name) || strlen(e->d_name) >= sizeof(v->name))
			continue;
		snprintf(path, sizeof(path), "%s/%s", outdir, e->d_name);
		if (lstat(path, &st) < 0 || !S_ISDIR(st.st_mode))
			continue;
		if (n == cap) {
			size_t ncap = cap ? cap * 2 : 64;
			struct result_entry *nv = realloc(v, ncap * sizeof(*v));
			if (!nv) {
				free(v);
				closedir(d);
				return -ENOMEM;
			}
			v = nv;
			cap = ncap;
		}
		snprintf(v[n].name, sizeof(v[n].name), "%s", e->d_name);
		v[n].bytes = facetd_tree_bytes(path);
		v[n].mtime = st.st_mtim;
		n++;
	}
	closedir(d);
	if (n)
		qsort(v, n, sizeof(*v), cmp_entry);
	*out = v;
	*n_out = n;
	return 0;
}

int facetd_retention_apply(const char *outdir, int keep_last, long long max_bytes, int *removed,
			   struct facet_err *err)
{
	return facetd_retention_apply_cb(outdir, keep_last, max_bytes, NULL, NULL, removed, err);
}

int facetd_retention_apply_cb(const char *outdir, int keep_last, long long max_bytes,
			      facetd_pruned_fn *pruned, void *user, int *removed,
			      struct facet_err *err)
{
	struct result_entry *v = NULL;
	size_t n = 0, first = 0;
	long long total = 0;
	int r, count = 0;

	if (removed)
		*removed = 0;
	if (keep_last <= 0 && max_bytes <= 0)
		return 0;
	r = list_results(outdir, &v, &n);
	if (r < 0)
		return facet_err_set(err, r, "%s: cannot list results: %s", outdir, strerror(-r));
	for (size_t i = 0; i < n; i++)
		total += v[i].bytes;
	while (n - first > 1 && ((keep_last > 0 && n - first > (size_t)keep_last) ||
				 (max_bytes > 0 && total > max_bytes))) {
		char path[FACET_PATH_MAX + 300];
		snprintf(path, sizeof(path), "%s/%s", outdir, v[first].name);
		r = facet_rmtree(path);
		if (r < 0) {
			facet_err_set(err, r, "%s: cannot remove: %s", path, strerror(-r));
			free(v);
			return r;
		}
		if (pruned)
			pruned(path, user);
		total -= v[first].bytes;
		first++;
		count++;
	}
	free(v);
	if (removed)
		*removed = count;
	return 0;
}

int facetd_remove_stale_tmp(const char *outdir)
{
	DIR *d = opendir(outdir);
	struct dirent *e;
	int count = 0;

	if (!d)
		return 0;
	while ((e = readdir(d))) {
		char path[FACET_PATH_MAX + 300];
		if (!facetd_tmp_name_is_ours(e->d_name))
			continue;
		snprintf(path, sizeof(path), "%s/%s", outdir, e->d_name);
		if (facet_tmpdir_remove_stale(path) == 1)
			count++;
	}
	closedir(d);
	return count;
}

int facetd_output_lock(const char *outdir, struct facet_err *err)
{
	static int lock_fd = -1;
	struct facet_err why = { "" };
	int r;

	if (lock_fd >= 0)
		return 0;
	r = facetd_mkdir_p(outdir, 0750);
	if (r < 0)
		return facet_err_set(err, r, "%s: cannot create: %s", outdir, strerror(-r));
	r = facet_dir_lock(outdir, &lock_fd, &why);
	if (r == -EBUSY)
		return facet_err_set(err, r, "[output] directory %s is in use by another facetd (%s): "
					     "give each instance its own directory", outdir, why.msg);
	return r < 0 ? facet_err_set(err, r, "%s", why.msg) : 0;
}

int facetd_mkdir_p(const char *path, unsigned mode)
{
	char buf[FACET_PATH_MAX];
	size_t n = strlen(path);

	if (n == 0 || n >= sizeof(buf))
		return -ENAMETOOLONG;
	memcpy(buf, path, n + 1);
	for (char *p = buf + 1; *p; p++) {
		if (*p != '/')
			continue;
		*p = '\0';
		if (mkdir(buf, mode) < 0 && errno != EEXIST)
			return -errno;
		*p = '/';
	}
	if (mkdir(buf, mode) < 0 && errno != EEXIST)
		return -errno;
	return 0;
}
