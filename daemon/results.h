/* Result directories under [output] directory: naming, retention, the
 * directory's lock and the clean-up of temporaries left by a crash. facetd
 * touches only directories whose names it could have created
 * ("YYYYmmddTHHMMSSZ-SAMPLE", and the hidden
 * ".YYYYmmddTHHMMSSZ-SAMPLE.tmp-facetd-XXXXXX" temporaries, common/fsutil.h),
 * never anything else a user keeps there: not the temporaries of a
 * `facet fit` or `facet record` writing into the same directory. */
#ifndef FACETD_RESULTS_H
#define FACETD_RESULTS_H

#include <stdbool.h>
#include <stddef.h>
#include <time.h>

#include "common/err.h"

#define FACETD_SAMPLE_MAX 64
/* Producer name in facetd's temporaries. */
#define FACETD_TMP_PRODUCER "facetd"

/* Sample id as it appears in a directory name: [A-Za-z0-9._-] kept, every
 * other byte becomes '_', at most FACETD_SAMPLE_MAX-1 characters, no
 * leading '.', "unnamed" when empty. */
void facetd_sanitize_sample(const char *sample, char *out, size_t len);

/* "DIR/YYYYmmddTHHMMSSZ-SAMPLE" (UTC); when that exists, "-2", "-3", ...
 * are appended to the sample part. -EEXIST after 99 attempts. */
int facetd_result_path(const char *outdir, const char *sample, time_t t, char *out, size_t len,
		       struct facet_err *err);

/* True for names facetd creates for finished results. */
bool facetd_result_name_is_ours(const char *name);
/* True for the hidden temporaries of facetd result directories. */
bool facetd_tmp_name_is_ours(const char *name);

/* Removes the oldest result directories until at most keep_last remain
 * (0: no limit) and their total size is at most max_bytes (0: no limit);
 * the newest one is always kept. *removed (may be NULL) gets the count. */
int facetd_retention_apply(const char *outdir, int keep_last, long long max_bytes, int *removed,
			   struct facet_err *err);

/* The same; pruned (may be NULL) is called with the path of each result
 * directory removed, after its removal (the archive marks its row). */
typedef void facetd_pruned_fn(const char *path, void *user);
int facetd_retention_apply_cb(const char *outdir, int keep_last, long long max_bytes,
			      facetd_pruned_fn *pruned, void *user, int *removed,
			      struct facet_err *err);

/* Removes temporaries a killed facetd left behind (those whose lock no
 * live process holds); returns how many. */
int facetd_remove_stale_tmp(const char *outdir);

/* Creates outdir if needed and locks it for the life of the process, so
 * that a second facetd on the same directory refuses to start: -EBUSY with
 * a message naming the running one's pid. Another negative errno when the
 * directory cannot be created (each measurement then reports it). */
int facetd_output_lock(const char *outdir, struct facet_err *err);

/* Total apparent size of a directory tree (no symlink following). */
long long facetd_tree_bytes(const char *path);

/* mkdir -p with mode for the components it creates. */
int facetd_mkdir_p(const char *path, unsigned mode);

#endif
