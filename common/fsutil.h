/* File-system helpers shared by the rig, the pipeline, the daemon and the
 * CLI: atomic result directories, recursive removal, file hashes and
 * advisory locks.
 *
 * An atomic directory is built under a hidden sibling name
 *   ".NAME.tmp-PRODUCER-XXXXXX"          (PRODUCER: "facetd", "record", "fit")
 * whose producer holds an exclusive flock(2) on it until it is committed or
 * discarded. Commit fsyncs every file and directory of the tree, renames it
 * into place with renameat2(RENAME_NOREPLACE) (an existing NAME, even an
 * empty directory, is never replaced) and fsyncs the parent. A temporary
 * whose lock can be taken has no live owner (its process died): only such a
 * temporary may be cleaned up. */
#ifndef FACET_COMMON_FSUTIL_H
#define FACET_COMMON_FSUTIL_H

#include <limits.h>
#include <stdbool.h>
#include <stddef.h>

#include "common/err.h"

/* An atomic directory in flight. */
struct facet_tmpdir {
	char path[PATH_MAX];   /* the temporary directory, to write into */
	char final[PATH_MAX];  /* where commit puts it */
	int fd;                /* the temporary, flock'd while in flight; -1 when done */
};

/* Creates the temporary beside final_dir and locks it. -EEXIST when
 * final_dir exists, -ENOENT when its parent does not. */
int facet_tmpdir_create(struct facet_tmpdir *t, const char *final_dir, const char *producer,
			struct facet_err *err);
/* fsync of the tree, renameat2(RENAME_NOREPLACE) to t->final, fsync of the
 * parent, unlock. On failure the temporary is left for facet_tmpdir_discard. */
int facet_tmpdir_commit(struct facet_tmpdir *t, struct facet_err *err);
/* Removes an uncommitted temporary and unlocks it; no-op after commit. */
void facet_tmpdir_discard(struct facet_tmpdir *t);

/* True when name (a directory entry) is a temporary of producer. */
bool facet_tmpdir_name_is(const char *name, const char *producer);
/* Removes the temporary at path if no live process holds its lock:
 * 1 removed, 0 in use (left alone), negative errno on failure. */
int facet_tmpdir_remove_stale(const char *path);

/* Recursive removal (no symlink following). Accepts a path that does not exist. */
int facet_rmtree(const char *path);
/* fsync of every regular file and directory under path, path included. */
int facet_fsync_tree(const char *path);

/* Starts the write-back of a regular file's dirty pages without waiting
 * for it (best effort: an fsync is what makes them durable). A result's
 * files get it as soon as each is written, so that the disk writes them
 * while the others are computed, and the fsyncs of the commit find
 * little left to wait for. */
void facet_file_start_writeback(const char *path);

/* A new file (0666 less the umask) holding len bytes of data, inside a
 * temporary directory: not fsync'd here, since facet_tmpdir_commit fsyncs
 * every file of the tree once, after all writes. On failure the file is
 * removed. */
int facet_file_write_new(const char *path, const void *data, size_t len, struct facet_err *err);

/* Hex SHA-256 of a file's bytes, into hex[65]. */
int facet_file_sha256(const char *path, char hex[65]);
/* Hex SHA-256 of len bytes at data, into hex[65]. */
void facet_sha256_hex(const void *data, size_t len, char hex[65]);

/* Exclusive advisory lock on directory dir itself (flock(2) on it: nothing
 * is created inside). -EBUSY, with the message "pid N holds its lock" (the
 * holder from /proc/locks), when another open file description holds it.
 * *fd_out gets the lock's descriptor (close it to release). */
int facet_dir_lock(const char *dir, int *fd_out, struct facet_err *err);

#endif
