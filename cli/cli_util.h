/* Small helpers shared by the subcommands (printing, config loading). */
#ifndef FACET_CLI_UTIL_H
#define FACET_CLI_UTIL_H

#include <stddef.h>
#include <stdio.h>

#include "config/config.h"
#include "core/pipeline.h"

/* Loads path; on failure prints every error line on stderr prefixed with
 * "who: " and returns a negative errno. */
int facet_cli_load_config(const char *who, const char *path, struct facet_config **out);

/* Human summary of a fit (stdout of `facet fit`, `facet record --fit`). */
void facet_cli_print_summary(const struct facet_pipeline_summary *s, FILE *f);

/* Progress on stderr when it is a terminal ("fit  42%"); returns non-zero
 * after SIGINT/SIGTERM in `facet fit`. */
int facet_cli_progress(const char *stage, size_t done, size_t total, void *user);

#endif
