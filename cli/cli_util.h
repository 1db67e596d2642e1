/* Helpers shared by the subcommands: configuration loading, the fit
 * summary, progress lines and the report's warnings. Messages go through
 * cli/args.h (the current command's name, --json). */
#ifndef FACET_CLI_UTIL_H
#define FACET_CLI_UTIL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdio.h>

#include <jansson.h>

#include "config/config.h"
#include "core/pipeline.h"

/* Loads path; on failure prints every error line on stderr ("facet NAME:
 * FILE:LINE: key: reason"; with --json also the error object with an
 * "errors" array) and returns a negative errno. */
int facet_cli_load_config(const char *path, struct facet_config **out);

/* Human summary of a fit (stdout of `facet fit`, `facet record --fit`). */
void facet_cli_print_summary(const struct facet_pipeline_summary *s, FILE *f);
/* The same as a JSON object (new reference). */
json_t *facet_cli_summary_json(const struct facet_pipeline_summary *s, const char *dir);

/* The "warnings" array of DIR/report.json (new reference; an empty array
 * when there are none or the report cannot be read). */
json_t *facet_cli_report_warnings(const char *dir);
/* Prints each as "facet NAME: warning: ..." on stderr; returns the count. */
size_t facet_cli_print_warnings(const json_t *warnings);

/* Progress of a long command, on stderr: on a terminal one line updated in
 * place ("fit   42%  [12/80]"); otherwise one line per stage; with --json
 * one JSON object per line ({"stage":"fit","done":12,"total":80,
 * "progress":0.42}), per stage and at most once a second. quiet: nothing. */
void facet_progress_start(bool quiet);
/* overall: 0..1 over the whole command, or a negative number when unknown. */
void facet_progress(const char *stage, size_t done, size_t total, double overall);
/* Clears the terminal line (call before printing the result). */
void facet_progress_end(void);
/* For facet_pipeline_opts.progress: stage "fit" at its end becomes "write"
 * (the outputs are written next). user: unused. */
int facet_cli_fit_progress(const char *stage, size_t done, size_t total, void *user);

#endif
