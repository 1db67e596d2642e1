#include "common/fsutil.h"

#include <dirent.h>
#include <errno.h>
#include <limits.h>
#include <sha2.h>              /* libmd: the CLI does not load OpenSSL for one hash */
#include <fcntl.h>
#include <ftw.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <sys/sysmacros.h>
#include <unistd.h>


#define TMP_TAG ".tmp-"
#define TMP_RANDOM 6   /* the XXXXXX of mkdtemp */

/* Splits path into parent and last component (no trailing slash handling
 * beyond what callers pass: result paths never end in '/'). */
static int split_path(const char *path, char *parent, size_t plen, const char **base)
{
	const char *slash = strrchr(path, '/');

	if (!slash) {
		snprintf(parent, plen, ".");
		*base = path;
		return *path ? 0 : -EINVAL;
	}
	if ((size_t)(slash - path) >= plen)
		return -ENAMETOOLONG;
	if (slash == path)
		snprintf(parent, plen, "/");
	else
		snprintf(parent, plen, "%.*s", (int)(slash - path), path);
	*base = slash + 1;
	return **base ? 0 : -EINVAL;
}

static void fsync_dir(const char *path)
{
	int fd = open(path, O_RDONLY | O_DIRECTORY | O_CLOEXEC);

	if (fd >= 0) {
		fsync(fd);
		close(fd);
	}
}

/* Result directories are readable by the service's group: the process
 * umask applied to 0777, never narrower than 0750 (mkdtemp makes 0700).
 * The umask is read from /proc (umask(2) cannot read it without changing
 * it under the other threads); 022 where /proc is absent. */
static mode_t result_dir_mode(void)
{
	char line[128];
	unsigned mask = 022;
	FILE *f = fopen("/proc/self/status", "re");

	while (f && fgets(line, sizeof(line), f))
		if (sscanf(line, "Umask: %o", &mask) == 1)
			break;
	if (f)
		fclose(f);
	return (mode_t)((0777 & ~mask) | 0750);
}

/* mkdtemp, open, lock. A stale-temporary clean-up may remove the directory
 * between mkdtemp and flock (it finds it unlocked): then the directory has
 * no links left once the lock is ours, and a new one is made. */
static int make_locked(struct facet_tmpdir *t, const char *pattern)
{
	for (int attempt = 0; attempt < 8; attempt++) {
		struct stat st;

		snprintf(t->path, sizeof(t->path), "%s", pattern);
		if (!mkdtemp(t->path))
			return -errno;
		t->fd = open(t->path, O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC);
		if (t->fd < 0) {
			if (errno == ENOENT)
				continue;
			return -errno;
		}
		if (flock(t->fd, LOCK_EX) < 0 || fstat(t->fd, &st) < 0) {
			int e = errno;
			close(t->fd);
			t->fd = -1;
			rmdir(t->path);
			return -e;
		}
		if (st.st_nlink > 0)
			return fchmod(t->fd, result_dir_mode()) < 0 ? -errno : 0;
		close(t->fd);
		t->fd = -1;
	}
	return -EAGAIN;
}

/* Removes the temporaries of final name base by this producer that a
 * killed process left in parent (unlocked ones: a live writer holds its
 * lock). Best effort: what cannot be removed stays. */
static void remove_own_stale(const char *parent, const char *base, const char *producer)
{
	char prefix[NAME_MAX + 64], path[PATH_MAX];
	size_t n;
	struct dirent *e;
	DIR *dir;

	n = (size_t)snprintf(prefix, sizeof(prefix), ".%s" TMP_TAG "%s-", base, producer);
	if (n >= sizeof(prefix) || !(dir = opendir(parent)))
		return;
	while ((e = readdir(dir)))
		if (strlen(e->d_name) == n + TMP_RANDOM && !strncmp(e->d_name, prefix, n) &&
		    (size_t)snprintf(path, sizeof(path), "%s/%s", parent, e->d_name) < sizeof(path))
			facet_tmpdir_remove_stale(path);
	closedir(dir);
}

int facet_tmpdir_create(struct facet_tmpdir *t, const char *final_dir, const char *producer,
			struct facet_err *err)
{
	char parent[PATH_MAX], pattern[PATH_MAX];
	const char *base;
	struct stat st;
	int r;

	t->fd = -1;
	t->path[0] = '\0';
	if ((size_t)snprintf(t->final, sizeof(t->final), "%s", final_dir) >= sizeof(t->final))
		return facet_err_set(err, -ENAMETOOLONG, "%s: path too long", final_dir);
	r = split_path(final_dir, parent, sizeof(parent), &base);
	if (r == -EINVAL || (r == 0 && (!strcmp(base, ".") || !strcmp(base, ".."))))
		return facet_err_set(err, -EINVAL, "\"%s\": not the name of a directory to create",
				     final_dir);
	if (r < 0)
		return facet_err_set(err, r, "%s: path too long", final_dir);
	if (lstat(final_dir, &st) == 0)
		return facet_err_set(err, -EEXIST, "%s: already exists (results are never overwritten)",
				     final_dir);
	if (stat(parent, &st) < 0 || !S_ISDIR(st.st_mode))
		return facet_err_set(err, -ENOENT, "%s: parent directory %s does not exist", final_dir,
				     parent);
	if ((size_t)snprintf(pattern, sizeof(pattern), "%s/.%s" TMP_TAG "%s-XXXXXX", parent, base,
			     producer) >= sizeof(pattern))
		return facet_err_set(err, -ENAMETOOLONG, "%s: path too long", final_dir);
	remove_own_stale(parent, base, producer);
	r = make_locked(t, pattern);
	if (r < 0)
		return facet_err_set(err, r, "%s: cannot create temporary directory: %s", pattern,
				     strerror(-r));
	return 0;
}

int facet_tmpdir_commit(struct facet_tmpdir *t, struct facet_err *err)
{
	char parent[PATH_MAX];
	const char *base;
	int r;

	if (t->fd < 0)
		return facet_err_set(err, -EINVAL, "%s: not in flight", t->final);
	r = facet_fsync_tree(t->path);
	if (r < 0)
		return facet_err_set(err, r, "%s: cannot sync: %s", t->path, strerror(-r));
	r = renameat2(AT_FDCWD, t->path, AT_FDCWD, t->final, RENAME_NOREPLACE);
	if (r < 0 && errno == EINVAL) {
		/* A file system without RENAME_NOREPLACE: reserve the name with
		 * mkdir (atomic), then replace that empty directory, which
		 * fails if anyone else wrote into it. */
		r = mkdir(t->final, 0700);
		if (r == 0 && (r = rename(t->path, t->final)) < 0)
			rmdir(t->final);
	}
	if (r < 0) {
		if (errno == EEXIST || errno == ENOTEMPTY)
			return facet_err_set(err, -EEXIST, "%s: already exists", t->final);
		return facet_err_set(err, -errno, "%s: cannot rename into place: %s", t->final,
				     strerror(errno));
	}
	if (split_path(t->final, parent, sizeof(parent), &base) == 0)
		fsync_dir(parent);
	close(t->fd);
	t->fd = -1;
	return 0;
}

void facet_tmpdir_discard(struct facet_tmpdir *t)
{
	if (t->fd < 0)
		return;
	facet_rmtree(t->path);
	close(t->fd);
	t->fd = -1;
}

bool facet_tmpdir_name_is(const char *name, const char *producer)
{
	const char *tag = NULL, *p = name;
	size_t plen = strlen(producer);

	if (name[0] != '.')
		return false;
	while ((p = strstr(p, TMP_TAG)))   /* the last ".tmp-" */
		tag = p++;
	if (!tag || tag == name + 1)
		return false;
	tag += strlen(TMP_TAG);
	return !strncmp(tag, producer, plen) && tag[plen] == '-' &&
	       strlen(tag + plen + 1) == TMP_RANDOM;
}

int facet_tmpdir_remove_stale(const char *path)
{
	int fd = open(path, O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC);
	int r;

	if (fd < 0)
		return errno == ENOENT ? 0 : -errno;
	if (flock(fd, LOCK_EX | LOCK_NB) < 0) {
		r = errno == EWOULDBLOCK ? 0 : -errno;
		close(fd);
		return r;
	}
	r = facet_rmtree(path);
	close(fd);
	return r < 0 ? r : 1;
}

static int rm_entry(const char *path, const struct stat *sb, int flag, struct FTW *ftw)
{
	(void)sb;
	(void)ftw;
	if (flag == FTW_DP)
		return rmdir(path) < 0 ? -1 : 0;
	return unlink(path) < 0 ? -1 : 0;
}

int facet_rmtree(const char *path)
{
	struct stat st;

	if (lstat(path, &st) < 0)
		return errno == ENOENT ? 0 : -errno;
	if (!S_ISDIR(st.st_mode))
		return unlink(path) < 0 ? -errno : 0;
	return nftw(path, rm_entry, 16, FTW_DEPTH | FTW_PHYS) < 0 ? -errno : 0;
}

static int sync_entry(const char *path, const struct stat *sb, int flag, struct FTW *ftw)
{
	int fd;

	(void)ftw;
	if (flag == FTW_DP)
		fd = open(path, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
	else if (flag == FTW_F && S_ISREG(sb->st_mode))
		fd = open(path, O_RDONLY | O_NOFOLLOW | O_CLOEXEC);
	else
		return flag == FTW_DNR || flag == FTW_NS ? -1 : 0;
	if (fd < 0)
		return -1;
	if (fsync(fd) < 0) {
		int e = errno;
		close(fd);
		errno = e;
		return -1;
	}
	close(fd);
	return 0;
}

void facet_file_start_writeback(const char *path)
{
	int fd = open(path, O_RDONLY | O_NOFOLLOW | O_CLOEXEC);

	if (fd >= 0) {
		sync_file_range(fd, 0, 0, SYNC_FILE_RANGE_WRITE);
		close(fd);
	}
}

static int start_writeback(const char *path, const struct stat *sb, int flag, struct FTW *ftw)
{
	(void)ftw;
	if (flag == FTW_F && S_ISREG(sb->st_mode))
		facet_file_start_writeback(path);
	return 0;
}

int facet_fsync_tree(const char *path)
{
	/* Every file's write-back is started first, so that the disk writes
	 * them together and the first fsync's journal commit covers the
	 * blocks of all (one commit instead of one per file); then, depth
	 * first, the fsync of each file and of the directories holding
	 * their names. */
	nftw(path, start_writeback, 16, FTW_PHYS);
	return nftw(path, sync_entry, 16, FTW_DEPTH | FTW_PHYS) < 0 ? -errno : 0;
}

int facet_file_write_new(const char *path, const void *data, size_t len, struct facet_err *err)
{
	int fd = open(path, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0666), e = 0;

	if (fd < 0)
		return facet_err_set(err, -errno, "%s: cannot create: %s", path, strerror(errno));
	for (size_t off = 0; off < len && !e;) {
		ssize_t n = write(fd, (const char *)data + off, len - off);
		if (n < 0 && errno != EINTR)
			e = errno;
		else if (n > 0)
			off += (size_t)n;
	}
	if (close(fd) != 0 && !e)
		e = errno;
	if (e) {
		unlink(path);
		return facet_err_set(err, -e, "%s: cannot write: %s", path, strerror(e));
	}
	return 0;
}

static void digest_hex(const unsigned char md[SHA256_DIGEST_LENGTH], char hex[65])
{
	static const char digits[] = "0123456789abcdef";

	for (int i = 0; i < SHA256_DIGEST_LENGTH; i++) {
		hex[2 * i] = digits[md[i] >> 4];
		hex[2 * i + 1] = digits[md[i] & 15];
	}
	hex[64] = 0;
}

int facet_file_sha256(const char *path, char hex[65])
{
	unsigned char buf[65536], md[SHA256_DIGEST_LENGTH];
	SHA2_CTX ctx;
	ssize_t n;
	int fd;

	fd = open(path, O_RDONLY | O_CLOEXEC);
	if (fd < 0)
		return -errno;
	SHA256Init(&ctx);
	while ((n = read(fd, buf, sizeof(buf))) > 0)
		SHA256Update(&ctx, buf, (size_t)n);
	if (n < 0) {
		int e = errno;
		close(fd);
		return -e;
	}
	close(fd);
	SHA256Final(md, &ctx);
	digest_hex(md, hex);
	return 0;
}

void facet_sha256_hex(const void *data, size_t len, char hex[65])
{
	unsigned char md[SHA256_DIGEST_LENGTH];
	SHA2_CTX ctx;

	SHA256Init(&ctx);
	SHA256Update(&ctx, data, len);
	SHA256Final(md, &ctx);
	digest_hex(md, hex);
}

/* The pid holding a flock on (dev, ino), from /proc/locks; 0 if unknown. */
static long lock_holder(dev_t dev, ino_t ino)
{
	char line[256];
	long pid = 0;
	FILE *f = fopen("/proc/locks", "re");

	if (!f)
		return 0;
	while (!pid && fgets(line, sizeof(line), f)) {
		unsigned maj, min;
		unsigned long long i;
		long p;
		if (sscanf(line, "%*d: FLOCK %*s %*s %ld %x:%x:%llu", &p, &maj, &min, &i) == 4 &&
		    maj == major(dev) && min == minor(dev) && i == (unsigned long long)ino)
			pid = p;
	}
	fclose(f);
	return pid;
}

int facet_dir_lock(const char *dir, int *fd_out, struct facet_err *err)
{
	struct stat st;
	long pid;
	int fd = open(dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);

	if (fd < 0)
		return facet_err_set(err, -errno, "%s: cannot open: %s", dir, strerror(errno));
	if (flock(fd, LOCK_EX | LOCK_NB) == 0) {
		*fd_out = fd;
		return 0;
	}
	if (errno != EWOULDBLOCK) {
		int e = errno;
		close(fd);
		return facet_err_set(err, -e, "%s: cannot lock: %s", dir, strerror(e));
	}
	pid = fstat(fd, &st) == 0 ? lock_holder(st.st_dev, st.st_ino) : 0;
	close(fd);
	if (pid > 0)
		return facet_err_set(err, -EBUSY, "pid %ld holds its lock", pid);
	return facet_err_set(err, -EBUSY, "another process holds its lock");
}
