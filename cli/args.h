/* The one argument convention of every `facet` subcommand (SPEC §7).
 *
 * A subcommand describes its options in a table and hands argv to
 * facet_args_parse(), which runs getopt_long over it and gives each option
 * to the subcommand's handler. The layer adds -h/--help (to stdout, exit 0,
 * every option described), --version and, with FACET_ARGS_JSON, --json.
 * Errors are one line on stderr, "facet NAME: message", naming the option;
 * with --json the same failure is also a JSON object on stdout:
 *   {"ok":false, "error":"message", "exit":N}
 *
 * Example (a new subcommand `facet history`):
 *
 *   enum { OPT_LIMIT = 256 };
 *   static const struct facet_opt history_opts[] = {
 *       { "config", 'c', "FILE", "configuration (default " FACET_DEFAULT_CONFIG ")" },
 *       { "limit", OPT_LIMIT, "N", "show the N newest (default 20)" },
 *       { 0 },
 *   };
 *   static const struct facet_cmd history_cmd = {
 *       .name = "history", .synopsis = "[-c FILE] [--limit N] [--json]",
 *       .summary = "List the measurements kept in the archive.",
 *       .opts = history_opts, .flags = FACET_ARGS_JSON,
 *   };
 *   static int on_opt(void *ctx, const struct facet_opt *o, const char *arg)
 *   {
 *       struct history_args *a = ctx;
 *       switch (o->key) {
 *       case 'c': a->config = arg; return 0;
 *       case OPT_LIMIT: return facet_arg_long(o, arg, 1, 100000, &a->limit);
 *       }
 *       return facet_args_bad_option(o);
 *   }
 *   int facet_cmd_history(int argc, char **argv)
 *   {
 *       struct history_args a = { .config = FACET_DEFAULT_CONFIG, .limit = 20 };
 *       int next, rc = facet_args_parse(&history_cmd, argc, argv, on_opt, &a, &next);
 *       if (rc != FACET_ARGS_CONTINUE)
 *           return rc;                       // --help, --version or a usage error
 *       if (next < argc)
 *           return facet_usage_error("unexpected argument '%s'", argv[next]);
 *       ...
 *       if (failed)
 *           return facet_fail(FACET_EXIT_FAILURE, "%s: %s", path, strerror(-r));
 *       if (facet_json())
 *           facet_json_print(reply);         // the result, one JSON object
 *   }
 *
 * Table format: one struct facet_opt per option, ended by { 0 }.
 *   name   long name without "--" (required)
 *   key    a printable short letter ('c' gives -c), or a value >= 256 for
 *          a long-only option; unique within the table; handed back to the
 *          handler in o->key
 *   arg    the value's name in --help ("FILE"), or NULL for a flag
 *   help   one line for --help; NULL hides an alias from --help
 * The handler returns 0, or an exit status (2 from facet_arg_*() or
 * facet_args_bad_option() after they printed why).
 */
#ifndef FACET_CLI_ARGS_H
#define FACET_CLI_ARGS_H

#include <stdbool.h>
#include <stdio.h>

#include <jansson.h>

#define FACET_CLI_VERSION "0.1"   /* the same as facetd's (daemon/facetd.h) */
#define FACET_DEFAULT_CONFIG "/etc/facet/facet.conf"

/* Exit statuses (SPEC §7, facet(1) EXIT STATUS). */
enum facet_exit {
	FACET_EXIT_OK = 0,
	FACET_EXIT_FAILURE = 1,
	FACET_EXIT_USAGE = 2,
	FACET_EXIT_UNREACHABLE = 3,  /* the daemon cannot be reached */
	FACET_EXIT_BUSY = 4,         /* the daemon is busy (another measurement, opening) */
	FACET_EXIT_ABORTED = 5,      /* the measurement was aborted */
};

struct facet_opt {
	const char *name;
	int key;
	const char *arg;
	const char *help;
};

enum facet_args_flags {
	FACET_ARGS_JSON = 1,       /* add --json (the command prints a result) */
	FACET_ARGS_OPERANDS = 2,   /* options may follow operands (GNU permutation) */
};

struct facet_cmd {
	const char *name;          /* "render", "calibrate camera" */
	const char *synopsis;      /* what follows "usage: facet NAME " */
	const char *summary;       /* one sentence: what the command does */
	const struct facet_opt *opts;
	const char *details;       /* more lines after the options, or NULL */
	unsigned flags;
};

typedef int (*facet_opt_fn)(void *ctx, const struct facet_opt *o, const char *arg);

#define FACET_ARGS_CONTINUE (-1)

/* Parses argv (argv[0] is the subcommand's name) and makes cmd the current
 * command for the messages below. Returns FACET_ARGS_CONTINUE with *next
 * the index of the first operand, or an exit status to return at once: 0
 * after --help or --version, 2 after a usage error (already reported). */
int facet_args_parse(const struct facet_cmd *cmd, int argc, char **argv, facet_opt_fn fn,
		     void *ctx, int *next);

/* Prints --help of cmd to f. */
void facet_args_help(const struct facet_cmd *cmd, FILE *f);

/* Makes name the current command without parsing (facet.c, calibrate). */
void facet_args_begin(const char *name);
const char *facet_cmd_name(void);

/* True when --json was given: results and failures as JSON on stdout. */
bool facet_json(void);
void facet_json_set(bool on);

/* "facet NAME: message" on stderr plus "try 'facet NAME --help'"; returns 2. */
int facet_usage_error(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
/* "facet NAME: message" on stderr (and, with --json, the error object on
 * stdout, once per run); returns status. */
int facet_fail(int status, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
/* Same with extra fields merged into the JSON error object (reference taken). */
int facet_fail_json(int status, json_t *extra, const char *fmt, ...)
	__attribute__((format(printf, 3, 4)));
/* "facet NAME: warning: message" on stderr. */
void facet_warn(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
/* "facet NAME: note: message" on stderr. */
void facet_note(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

/* Prints obj compactly on one line of stdout (reference kept). */
void facet_json_print(const json_t *obj);

/* Checked option values; on a bad value print "facet NAME: --OPT: ..." and
 * return 2, else 0. */
int facet_arg_double(const struct facet_opt *o, const char *arg, double *out);
/* Text that ends up in JSON (a sample id): valid UTF-8, no control characters. */
int facet_arg_text(const struct facet_opt *o, const char *arg);
int facet_arg_double_range(const struct facet_opt *o, const char *arg, double lo, double hi,
			   double *out);
int facet_arg_long(const struct facet_opt *o, const char *arg, long lo, long hi, long *out);
/* For the handler's default case (an option in the table it does not know). */
int facet_args_bad_option(const struct facet_opt *o);

#endif
