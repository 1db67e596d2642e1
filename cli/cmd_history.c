/* `facet history [--sample ID] [--since T] [--limit N] [--json]` and
 * `facet show ID [--json]` (SPEC §9): ask facetd ("history"/"show" on its
 * control socket); when facetd is not running, read the archive
 * ([output] database of -c FILE, or --database PATH) directly, read-only. */
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <poll.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <jansson.h>

#include "cli/commands.h"
#include "common/parse.h"
#include "config/config.h"
#include "io/archive.h"

#define DEFAULT_CONFIG "/etc/facet/facet.conf"
#define DEFAULT_SOCKET "/run/facet/facetd.sock"
#define REPLY_TIMEOUT_MS 10000
#define REPLY_MAX (64 * 1024 * 1024)

struct hist_opts {
	const char *name, *config, *socket, *database;
	bool json;
};

/* -c FILE (or the default) gives the socket and the database; a missing
 * default configuration is not an error while --socket/--database say where. */
static struct facet_config *load_config(const struct hist_opts *o)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	const char *path = o->config ? o->config : DEFAULT_CONFIG;
	int r = facet_config_load(path, &cfg, &errs);

	if (r < 0 && o->config) {
		if (errs.n == 0)
			fprintf(stderr, "facet %s: %s: %s\n", o->name, path, strerror(-r));
		for (size_t i = 0; i < errs.n; i++)
			fprintf(stderr, "facet %s: %s\n", o->name, errs.lines[i]);
	}
	facet_config_errors_free(&errs);
	return r < 0 ? NULL : cfg;
}

/* Connected socket, or a negative errno (nothing printed: the caller
 * falls back to the database). */
static int connect_quiet(const char *path)
{
	struct sockaddr_un sa = { .sun_family = AF_UNIX };
	int fd, e;

	if (strlen(path) >= sizeof(sa.sun_path))
		return -ENAMETOOLONG;
	snprintf(sa.sun_path, sizeof(sa.sun_path), "%s", path);
	fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
	if (fd < 0)
		return -errno;
	if (connect(fd, (struct sockaddr *)&sa, sizeof(sa)) < 0) {
		e = errno;
		close(fd);
		return -e;
	}
	return fd;
}

/* One request line out, one reply line in. NULL after printing why. */
static json_t *ask(const struct hist_opts *o, int fd, const json_t *req)
{
	char *text = json_dumps(req, JSON_COMPACT), *buf = NULL;
	size_t len = 0, cap = 0;
	json_t *reply = NULL;
	json_error_t jerr;

	if (!text || dprintf(fd, "%s\n", text) < 0) {
		fprintf(stderr, "facet %s: cannot send to facetd: %s\n", o->name, strerror(errno));
		free(text);
		return NULL;
	}
	free(text);
	for (;;) {
		struct pollfd p = { .fd = fd, .events = POLLIN };
		ssize_t n;
		if (len + 4096 > cap) {
			char *nb = cap < REPLY_MAX ? realloc(buf, cap = cap ? 2 * cap : 65536) : NULL;
			if (!nb)
				break;
			buf = nb;
		}
		if (poll(&p, 1, REPLY_TIMEOUT_MS) <= 0 || (n = recv(fd, buf + len, cap - len - 1, 0)) <= 0)
			break;
		len += (size_t)n;
		if (memchr(buf + len - (size_t)n, '\n', (size_t)n)) {
			reply = json_loadb(buf, (size_t)((char *)memchr(buf, '\n', len) - buf), 0, &jerr);
			break;
		}
	}
	free(buf);
	if (!json_is_object(reply)) {
		fprintf(stderr, "facet %s: no readable reply from facetd\n", o->name);
		json_decref(reply);
		return NULL;
	}
	return reply;
}

/* Answer from the database file, in the daemon's reply format. */
static json_t *ask_database(const struct hist_opts *o, const struct facet_config *cfg,
			    const json_t *req, int *status)
{
	struct facet_archive *a = NULL;
	struct facet_archive_query q = { 0 };
	struct facet_err err = { "" };
	char path[FACET_PATH_MAX];
	json_t *out = NULL, *m;
	int r;

	if (o->database)
		snprintf(path, sizeof(path), "%s", o->database);
	else if (!cfg || facet_archive_path(cfg, path, sizeof(path)) < 0) {
		fprintf(stderr, "facet %s: facetd cannot be reached and no archive is known "
				"(give -c FILE or --database PATH)\n", o->name);
		*status = 3;
		return NULL;
	}
	if ((r = facet_archive_open(path, true, &a, &err)) < 0) {
		fprintf(stderr, "facet %s: facetd cannot be reached, and %s\n", o->name, err.msg);
		*status = r == -ENOENT ? 3 : 1;
		return NULL;
	}
	if (!strcmp(json_string_value(json_object_get(req, "cmd")), "show")) {
		r = facet_archive_show(a, (uint64_t)json_integer_value(json_object_get(req, "id")), &m,
				       &err);
		if (r == 0)
			out = json_pack("{s:b, s:o}", "ok", 1, "measurement", m);
	} else {
		q.sample = json_string_value(json_object_get(req, "sample"));
		q.limit = (int)json_integer_value(json_object_get(req, "limit"));
		if (json_object_get(req, "since"))
			facet_archive_parse_time(json_string_value(json_object_get(req, "since")),
						 &q.since_unix_ms);
		r = facet_archive_history(a, &q, &out, &err);
		if (r == 0)
			json_object_set_new(out, "ok", json_true());
	}
	facet_archive_close(a);
	if (r < 0)
		out = json_pack("{s:b, s:s}", "ok", 0, "error", err.msg);
	return out;
}

/* Through facetd when it runs, else from the database. */
static json_t *query(const struct hist_opts *o, const json_t *req, int *status)
{
	struct facet_config *cfg = load_config(o);
	const char *sock = o->socket ? o->socket : cfg ? cfg->daemon.socket : DEFAULT_SOCKET;
	json_t *reply;
	int fd;

	*status = 1;
	if (o->config && !cfg) {
		*status = 1;
		return NULL;
	}
	fd = connect_quiet(sock);
	if (fd >= 0) {
		reply = ask(o, fd, req);
		close(fd);
	} else {
		reply = ask_database(o, cfg, req, status);
	}
	facet_config_free(cfg);
	return reply;
}

/* Member key of a reply row: a number (NaN when absent or null), a
 * string (dflt when absent or null). */
static double num_of(const json_t *o, const char *key)
{
	const json_t *v = json_object_get(o, key);
	return json_is_number(v) ? json_number_value(v) : NAN;
}

static const char *text_of(const json_t *o, const char *key, const char *dflt)
{
	const json_t *v = json_object_get(o, key);
	return json_is_string(v) ? json_string_value(v) : dflt;
}

static void print_row(const json_t *m)
{
	double s = num_of(m, "sigma_alpha_deg_median");
	char sigma[32];

	if (isfinite(s))
		snprintf(sigma, sizeof(sigma), "%.3f", s);
	else
		snprintf(sigma, sizeof(sigma), "-");
	printf("%6lld  %-24s  %-16s  %-7s  %9s  %s%s\n",
	       (long long)json_integer_value(json_object_get(m, "id")), text_of(m, "started", "?"),
	       text_of(m, "sample", "?"), text_of(m, "state", "?"), sigma,
	       text_of(m, "path", text_of(m, "error", "")),
	       json_is_true(json_object_get(m, "pruned")) ? " (pruned)" : "");
}

static void print_show(const json_t *m)
{
	json_t *files = json_object_get(m, "files"), *v;
	size_t i;

	print_row(m);
	printf("  finished %s after %.2f s\n", text_of(m, "finished", "?"), num_of(m, "seconds"));
	if (json_object_get(m, "error") && !json_is_null(json_object_get(m, "error")))
		printf("  error: %s\n", text_of(m, "error", ""));
	if (json_array_size(files)) {
		printf("  files:");
		json_array_foreach(files, i, v)
			printf(" %s", json_string_value(v));
		printf("\n");
	} else if (json_is_true(json_object_get(m, "pruned"))) {
		printf("  files: removed by retention\n");
	}
}

/* Prints the reply; returns the exit status. */
static int finish(const struct hist_opts *o, json_t *reply, bool show)
{
	json_t *list, *v;
	size_t i;
	char *text;

	if (!json_is_true(json_object_get(reply, "ok"))) {
		fprintf(stderr, "facet %s: %s\n", o->name, text_of(reply, "error", "failed"));
		return 1;
	}
	json_object_del(reply, "ok");
	if (o->json) {
		text = json_dumps(show ? json_object_get(reply, "measurement") : reply,
				  JSON_COMPACT | JSON_REAL_PRECISION(17));
		if (text)
			printf("%s\n", text);
		free(text);
		return 0;
	}
	if (show) {
		print_show(json_object_get(reply, "measurement"));
		return 0;
	}
	list = json_object_get(reply, "measurements");
	printf("%6s  %-24s  %-16s  %-7s  %9s  %s\n", "ID", "STARTED", "SAMPLE", "STATE",
	       "SIGMA_DEG", "PATH");
	json_array_foreach(list, i, v)
		print_row(v);
	return 0;
}

static const struct option common_opts[] = {
	{ "config", required_argument, NULL, 'c' },
	{ "socket", required_argument, NULL, 'S' },
	{ "database", required_argument, NULL, 'D' },
	{ "json", no_argument, NULL, 'j' },
	{ "sample", required_argument, NULL, 's' },
	{ "since", required_argument, NULL, 't' },
	{ "limit", required_argument, NULL, 'n' },
	{ "help", no_argument, NULL, 'h' },
	{ NULL, 0, NULL, 0 },
};

#define HISTORY_USAGE \
	"usage: facet history [--sample ID] [--since ISO8601] [--limit N] [--json]\n" \
	"                     [-c FILE | --socket PATH] [--database PATH]\n" \
	"  newest first: id, start time, sample, state, sigma_alpha median (deg), result path;\n" \
	"  read from facetd, or from the archive file when facetd is not running\n"
#define SHOW_USAGE \
	"usage: facet show ID [--json] [-c FILE | --socket PATH] [--database PATH]\n" \
	"  one measurement: its archive row, summary and result files\n"

static int parse(struct hist_opts *o, json_t *req, int argc, char **argv, bool show)
{
	int c;
	long n;

	o->name = argv[0];
	optind = 0;
	while ((c = getopt_long(argc, argv, "c:h", common_opts, NULL)) != -1) {
		switch (c) {
		case 'c': o->config = optarg; break;
		case 'S': o->socket = optarg; break;
		case 'D': o->database = optarg; break;
		case 'j': o->json = true; break;
		case 'h': fputs(show ? SHOW_USAGE : HISTORY_USAGE, stdout); return -1;
		case 's':
			if (show)
				goto bad;
			json_object_set_new(req, "sample", json_string(optarg));
			break;
		case 't': {
			int64_t ms;
			if (show || facet_archive_parse_time(optarg, &ms) < 0) {
				fprintf(stderr, "facet %s: --since: expected an ISO 8601 time "
						"(2026-12-16 or 2026-12-16T05:42:00Z), got '%s'\n",
					o->name, optarg);
				return -2;
			}
			json_object_set_new(req, "since", json_string(optarg));
			break;
		}
		case 'n':
			if (show || facet_parse_long(optarg, &n) < 0 || n < 1 ||
			    n > FACET_ARCHIVE_MAX_LIMIT) {
				fprintf(stderr, "facet %s: --limit: expected 1 to %d\n", o->name,
					FACET_ARCHIVE_MAX_LIMIT);
				return -2;
			}
			json_object_set_new(req, "limit", json_integer(n));
			break;
		default:
			goto bad;
		}
	}
	if (show) {
		if (optind != argc - 1 || facet_parse_long(argv[optind], &n) < 0 || n < 1) {
			fprintf(stderr, "facet show: expected one measurement id (a number >= 1)\n");
			goto bad;
		}
		json_object_set_new(req, "id", json_integer(n));
	} else if (optind != argc) {
		fprintf(stderr, "facet history: unexpected argument '%s'\n", argv[optind]);
		goto bad;
	}
	return 0;
bad:
	fputs(show ? SHOW_USAGE : HISTORY_USAGE, stderr);
	return -2;
}

static int run(int argc, char **argv, bool show)
{
	struct hist_opts o = { 0 };
	json_t *req = json_pack("{s:s}", "cmd", show ? "show" : "history"), *reply;
	int r = parse(&o, req, argc, argv, show), status;

	if (r < 0) {
		json_decref(req);
		return r == -1 ? 0 : 2;
	}
	reply = query(&o, req, &status);
	json_decref(req);
	if (!reply)
		return status;
	r = finish(&o, reply, show);
	json_decref(reply);
	return r;
}

int facet_cmd_history(int argc, char **argv)
{
	return run(argc, argv, false);
}

int facet_cmd_show(int argc, char **argv)
{
	return run(argc, argv, true);
}
