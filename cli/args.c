/* The shared argument layer of `facet` (cli/args.h). */
#include "cli/args.h"

#include <errno.h>
#include <getopt.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>

#include "common/parse.h"

#define KEY_HELP 'h'
#define KEY_VERSION 1000
#define KEY_JSON 1001
#define MAX_OPTS 64

static const struct facet_opt builtin_json = { "json", KEY_JSON, NULL,
	"print the result, or the failure, as JSON on stdout" };
static const struct facet_opt builtin_help = { "help", KEY_HELP, NULL, "print this help and exit" };
static const struct facet_opt builtin_version = { "version", KEY_VERSION, NULL,
	"print the version and exit" };

static struct {
	char name[64];
	bool json, json_failed;
} cur = { "", false, false };

void facet_args_begin(const char *name)
{
	snprintf(cur.name, sizeof(cur.name), "%s", name);
}

const char *facet_cmd_name(void)
{
	return cur.name;
}

bool facet_json(void)
{
	return cur.json;
}

void facet_json_set(bool on)
{
	cur.json = on;
}

static void vline(const char *kind, const char *fmt, va_list ap)
{
	char msg[2048];

	vsnprintf(msg, sizeof(msg), fmt, ap);
	fprintf(stderr, "facet%s%s: %s%s\n", cur.name[0] ? " " : "", cur.name, kind, msg);
}

void facet_json_print(const json_t *obj)
{
	char *text = json_dumps(obj, JSON_COMPACT | JSON_ENSURE_ASCII);

	if (text)
		printf("%s\n", text);
	free(text);
	fflush(stdout);
}

static int fail_v(int status, json_t *extra, const char *fmt, va_list ap)
{
	char msg[2048];

	vsnprintf(msg, sizeof(msg), fmt, ap);
	fprintf(stderr, "facet%s%s: %s\n", cur.name[0] ? " " : "", cur.name, msg);
	if (cur.json && !cur.json_failed) {
		json_t *o = json_pack("{s:b, s:s, s:i}", "ok", 0, "error", msg, "exit", status);
		if (o && extra)
			json_object_update_missing(o, extra);
		if (o)
			facet_json_print(o);
		json_decref(o);
		cur.json_failed = true;
	}
	json_decref(extra);
	return status;
}

int facet_usage_error(const char *fmt, ...)
{
	char msg[1800];
	va_list ap;

	va_start(ap, fmt);
	vsnprintf(msg, sizeof(msg), fmt, ap);
	va_end(ap);
	/* One line: the reason and where to look. */
	return facet_fail(FACET_EXIT_USAGE, "%s (usage: 'facet%s%s --help')", msg,
			  cur.name[0] ? " " : "", cur.name);
}

int facet_fail(int status, const char *fmt, ...)
{
	va_list ap;
	int r;

	va_start(ap, fmt);
	r = fail_v(status, NULL, fmt, ap);
	va_end(ap);
	return r;
}

int facet_fail_json(int status, json_t *extra, const char *fmt, ...)
{
	va_list ap;
	int r;

	va_start(ap, fmt);
	r = fail_v(status, extra, fmt, ap);
	va_end(ap);
	return r;
}

void facet_warn(const char *fmt, ...)
{
	va_list ap;

	va_start(ap, fmt);
	vline("warning: ", fmt, ap);
	va_end(ap);
}

void facet_note(const char *fmt, ...)
{
	va_list ap;

	va_start(ap, fmt);
	vline("note: ", fmt, ap);
	va_end(ap);
}

int facet_arg_double(const struct facet_opt *o, const char *arg, double *out)
{
	if (facet_parse_double(arg, out) < 0)
		return facet_usage_error("--%s: not a finite number: '%s'", o->name, arg);
	return 0;
}

int facet_arg_text(const struct facet_opt *o, const char *arg)
{
	size_t bad = 0;

	if (!facet_utf8_valid(arg, strlen(arg), &bad))
		return facet_usage_error("--%s: not valid UTF-8 (byte 0x%02x at offset %zu)", o->name,
					 (unsigned char)arg[bad], bad);
	if (facet_has_ctrl(arg))
		return facet_usage_error("--%s: contains a control character", o->name);
	return 0;
}

int facet_arg_double_range(const struct facet_opt *o, const char *arg, double lo, double hi,
			   double *out)
{
	if (facet_arg_double(o, arg, out))
		return FACET_EXIT_USAGE;
	if (!(*out >= lo && *out <= hi))
		return facet_usage_error("--%s: %s is out of range (must be between %g and %g)",
					 o->name, arg, lo, hi);
	return 0;
}

int facet_arg_long(const struct facet_opt *o, const char *arg, long lo, long hi, long *out)
{
	if (facet_parse_long(arg, out) < 0)
		return facet_usage_error("--%s: not an integer: '%s'", o->name, arg);
	if (*out < lo || *out > hi)
		return facet_usage_error("--%s: %s is out of range (must be between %ld and %ld)",
					 o->name, arg, lo, hi);
	return 0;
}

int facet_args_bad_option(const struct facet_opt *o)
{
	return facet_usage_error("--%s: not handled by this command (a bug)", o->name);
}

/* ---- --help -------------------------------------------------------------- */

static int opt_left(const struct facet_opt *o, char *buf, size_t len)
{
	bool has_short = o->key > ' ' && o->key < 127;

	return snprintf(buf, len, "  %c%c%s--%s%s%s", has_short ? '-' : ' ',
			has_short ? o->key : ' ', has_short ? ", " : "  ", o->name,
			o->arg ? " " : "", o->arg ? o->arg : "");
}

/* The help text from column col, wrapped at word boundaries before column 80. */
static void help_line(const struct facet_opt *o, int col, FILE *f)
{
	char left[128];
	int n = opt_left(o, left, sizeof(left)), at;
	const char *p = o->help;

	if (!p)
		return;
	fputs(left, f);
	at = n;
	if (n + 2 > col) {
		fputc('\n', f);
		at = 0;
	}
	while (*p) {
		int len = (int)strcspn(p, " ");
		if (at > col && at + 1 + len > 79) {
			fputc('\n', f);
			at = 0;
		}
		if (at < col) {
			fprintf(f, "%*s", col - at, "");
			at = col;
		} else {
			fputc(' ', f);
			at++;
		}
		fprintf(f, "%.*s", len, p);
		at += len;
		p += len;
		p += strspn(p, " ");
	}
	fputc('\n', f);
}

void facet_args_help(const struct facet_cmd *cmd, FILE *f)
{
	const struct facet_opt *extra[] = {
		cmd->flags & FACET_ARGS_JSON ? &builtin_json : NULL, &builtin_help, &builtin_version,
	};
	char left[128];
	int col = 0;

	for (const struct facet_opt *o = cmd->opts; o && o->name; o++) {
		int n = opt_left(o, left, sizeof(left)) + 2;
		if (o->help && n > col && n <= 30)
			col = n;
	}
	if (col < 24)
		col = 24;
	fprintf(f, "usage: facet %s %s\n", cmd->name, cmd->synopsis);
	fprintf(f, "%s\n\nOptions:\n", cmd->summary);
	for (const struct facet_opt *o = cmd->opts; o && o->name; o++)
		help_line(o, col, f);
	for (size_t i = 0; i < sizeof(extra) / sizeof(extra[0]); i++)
		if (extra[i])
			help_line(extra[i], col, f);
	if (cmd->details)
		fprintf(f, "\n%s", cmd->details);
	fprintf(f, "\nExit status: 0 success, 1 failure, 2 usage error, 3 facetd cannot be reached,\n"
		   "4 facetd busy, 5 measurement aborted. See facet(1).\n");
}

/* ---- parsing ------------------------------------------------------------- */

static const struct facet_opt *find_key(const struct facet_opt *tab, int key)
{
	for (const struct facet_opt *o = tab; o && o->name; o++)
		if (o->key == key)
			return o;
	return NULL;
}

static size_t build_tables(const struct facet_cmd *cmd, struct option *lo, char *so)
{
	size_t n = 0, k = 0;

	so[k++] = ':';  /* report a missing value as ':' */
	for (const struct facet_opt *o = cmd->opts; o && o->name && n < MAX_OPTS; o++, n++) {
		lo[n] = (struct option){ o->name, o->arg ? required_argument : no_argument, NULL, o->key };
		if (o->key > ' ' && o->key < 127) {
			so[k++] = (char)o->key;
			if (o->arg)
				so[k++] = ':';
		}
	}
	lo[n++] = (struct option){ "help", no_argument, NULL, KEY_HELP };
	lo[n++] = (struct option){ "version", no_argument, NULL, KEY_VERSION };
	if (cmd->flags & FACET_ARGS_JSON)
		lo[n++] = (struct option){ "json", no_argument, NULL, KEY_JSON };
	lo[n] = (struct option){ NULL, 0, NULL, 0 };
	so[k++] = 'h';
	so[k] = '\0';
	return n;
}

static int getopt_error(int c, char **argv)
{
	const char *word = argv[optind - 1];

	if (c == ':')
		return facet_usage_error("option '%s' needs a value", word);
	if (optopt && strncmp(word, "--", 2))
		return facet_usage_error("unknown option '-%c'", optopt);
	return facet_usage_error("unknown option '%s'", word);
}

int facet_args_parse(const struct facet_cmd *cmd, int argc, char **argv, facet_opt_fn fn,
		     void *ctx, int *next)
{
	struct option lo[MAX_OPTS + 4];
	char so[2 * MAX_OPTS + 4];
	int c;

	facet_args_begin(cmd->name);
	/* A --json anywhere makes even the usage errors below JSON. */
	for (int i = 1; i < argc && (cmd->flags & FACET_ARGS_JSON); i++)
		if (!strcmp(argv[i], "--json"))
			cur.json = true;
		else if (!strcmp(argv[i], "--"))
			break;
	build_tables(cmd, lo, so);
	optind = 0;  /* glibc: full re-initialisation */
	opterr = 0;
	while ((c = getopt_long(argc, argv, so, lo, NULL)) != -1) {
		const struct facet_opt *o;
		int rc;

		if (c == KEY_HELP) {
			facet_args_help(cmd, stdout);
			return FACET_EXIT_OK;
		}
		if (c == KEY_VERSION) {
			printf("facet %s\n", FACET_CLI_VERSION);
			return FACET_EXIT_OK;
		}
		if (c == KEY_JSON)
			continue;
		if (c == '?' || c == ':' || !(o = find_key(cmd->opts, c)))
			return getopt_error(c, argv);
		rc = fn(ctx, o, optarg);
		if (rc)
			return rc;
	}
	*next = optind;
	return FACET_ARGS_CONTINUE;
}
