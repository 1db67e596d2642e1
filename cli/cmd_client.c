/* `facet measure|status|abort|lights`: clients of facetd's control socket
 * (docs/protocol.md). The socket is --socket PATH, else [daemon] socket of
 * -c FILE, else /run/facet/facetd.sock. Human-readable output by default,
 * the daemon's JSON reply with --json. */
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <jansson.h>

#include "cli/commands.h"
#include "config/config.h"

#define DEFAULT_SOCKET "/run/facet/facetd.sock"
#define REPLY_MAX (4 * 1024 * 1024)
#define REPLY_TIMEOUT_MS 10000

struct client_opts {
	const char *name;          /* subcommand, for messages */
	const char *socket;
	const char *config;
	const char *sample;
	bool json, no_wait;
	char path[FACET_PATH_MAX];
};

static volatile sig_atomic_t interrupted;

static void on_sigint(int sig)
{
	(void)sig;
	interrupted = 1;
}

static int resolve_socket(struct client_opts *o)
{
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	int r;

	if (o->socket) {
		snprintf(o->path, sizeof(o->path), "%s", o->socket);
		return 0;
	}
	if (!o->config) {
		snprintf(o->path, sizeof(o->path), "%s", DEFAULT_SOCKET);
		return 0;
	}
	r = facet_config_load(o->config, &cfg, &errs);
	if (r < 0) {
		if (errs.n == 0)
			fprintf(stderr, "facet %s: %s: %s\n", o->name, o->config, strerror(-r));
		for (size_t i = 0; i < errs.n; i++)
			fprintf(stderr, "facet %s: %s\n", o->name, errs.lines[i]);
		facet_config_errors_free(&errs);
		return r;
	}
	facet_config_errors_free(&errs);
	snprintf(o->path, sizeof(o->path), "%s", cfg->daemon.socket);
	facet_config_free(cfg);
	return 0;
}

static int connect_daemon(const struct client_opts *o)
{
	struct sockaddr_un sa = { .sun_family = AF_UNIX };
	int fd, e;

	if (strlen(o->path) >= sizeof(sa.sun_path)) {
		fprintf(stderr, "facet %s: socket path too long: %s\n", o->name, o->path);
		return -ENAMETOOLONG;
	}
	snprintf(sa.sun_path, sizeof(sa.sun_path), "%s", o->path);
	fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
	if (fd < 0) {
		fprintf(stderr, "facet %s: socket: %s\n", o->name, strerror(errno));
		return -errno;
	}
	if (connect(fd, (struct sockaddr *)&sa, sizeof(sa)) < 0) {
		e = errno;
		fprintf(stderr, "facet %s: cannot connect to %s: %s%s\n", o->name, o->path, strerror(e),
			e == ENOENT || e == ECONNREFUSED ? " (is facetd running?)" :
			e == EACCES ? " (are you in the socket's group?)" : "");
		close(fd);
		return -e;
	}
	return fd;
}

static int send_all(int fd, const char *buf, size_t len)
{
	while (len > 0) {
		ssize_t n = send(fd, buf, len, MSG_NOSIGNAL);
		if (n < 0) {
			if (errno == EINTR)
				continue;
			return -errno;
		}
		buf += n;
		len -= (size_t)n;
	}
	return 0;
}

static int send_request(int fd, json_t *req)
{
	char *text = json_dumps(req, JSON_COMPACT);
	int r;

	if (!text)
		return -ENOMEM;
	r = send_all(fd, text, strlen(text));
	if (r == 0)
		r = send_all(fd, "\n", 1);
	free(text);
	return r;
}

/* Ctrl-C while `facet measure` waits: ask the daemon to abort, then keep
 * waiting for the (aborted) reply so no result is left half-known. */
static void send_abort(const struct client_opts *o)
{
	json_t *req = json_pack("{s:s}", "cmd", "abort");
	int fd = connect_daemon(o);

	if (fd >= 0) {
		if (send_request(fd, req) == 0)
			fprintf(stderr, "facet %s: interrupted; asked facetd to abort\n", o->name);
		close(fd);
	}
	json_decref(req);
}

/* Reads one reply line. timeout_ms < 0: wait as long as it takes. */
static json_t *read_reply(int fd, const struct client_opts *o, int timeout_ms)
{
	size_t len = 0, cap = 4096;
	char *buf = malloc(cap);
	bool abort_sent = false;
	json_error_t jerr;
	json_t *reply;

	if (!buf)
		return NULL;
	for (;;) {
		struct pollfd p = { .fd = fd, .events = POLLIN };
		char *nl;
		ssize_t n;
		int r;

		if (interrupted && !abort_sent) {
			send_abort(o);
			abort_sent = true;
		}
		r = poll(&p, 1, timeout_ms);
		if (r < 0 && errno == EINTR)
			continue;
		if (r <= 0) {
			fprintf(stderr, "facet %s: %s from facetd at %s\n", o->name,
				r == 0 ? "no reply within 10 s" : strerror(errno), o->path);
			free(buf);
			return NULL;
		}
		if (len + 1 >= cap) {
			char *nb = cap < REPLY_MAX ? realloc(buf, cap * 2) : NULL;
			if (!nb) {
				fprintf(stderr, "facet %s: reply from facetd too long\n", o->name);
				free(buf);
				return NULL;
			}
			buf = nb;
			cap *= 2;
		}
		n = recv(fd, buf + len, cap - len - 1, 0);
		if (n < 0 && errno == EINTR)
			continue;
		if (n <= 0) {
			fprintf(stderr, "facet %s: facetd closed the connection without a reply%s\n",
				o->name, n < 0 ? strerror(errno) : "");
			free(buf);
			return NULL;
		}
		len += (size_t)n;
		buf[len] = '\0';
		if ((nl = memchr(buf, '\n', len)))
			break;
	}
	reply = json_loadb(buf, (size_t)(strchr(buf, '\n') - buf), 0, &jerr);
	free(buf);
	if (!reply || !json_is_object(reply)) {
		fprintf(stderr, "facet %s: unreadable reply from facetd: %s\n", o->name,
			reply ? "not an object" : jerr.text);
		json_decref(reply);
		return NULL;
	}
	return reply;
}

/* Sends req (reference taken) and returns the reply, NULL after printing why. */
static json_t *transact(struct client_opts *o, json_t *req, int timeout_ms)
{
	json_t *reply = NULL;
	int fd, r;

	if (resolve_socket(o) < 0) {
		json_decref(req);
		return NULL;
	}
	fd = connect_daemon(o);
	if (fd >= 0) {
		r = send_request(fd, req);
		if (r < 0)
			fprintf(stderr, "facet %s: cannot send to %s: %s\n", o->name, o->path, strerror(-r));
		else
			reply = read_reply(fd, o, timeout_ms);
		close(fd);
	}
	json_decref(req);
	return reply;
}

static void print_json(const json_t *reply)
{
	char *text = json_dumps(reply, JSON_COMPACT);

	if (text)
		printf("%s\n", text);
	free(text);
}

/* ok:false -> one line on stderr, exit 1. */
static bool reply_ok(const struct client_opts *o, const json_t *reply)
{
	if (json_is_true(json_object_get(reply, "ok")))
		return true;
	if (!o->json) {
		const char *e = json_string_value(json_object_get(reply, "error"));
		json_t *errs = json_object_get(reply, "errors");
		size_t i;
		json_t *v;
		fprintf(stderr, "facet %s: %s\n", o->name, e ? e : "facetd reported a failure");
		json_array_foreach(errs, i, v)
			fprintf(stderr, "facet %s: %s\n", o->name, json_string_value(v));
	}
	return false;
}

static double jnum(const json_t *o, const char *key)
{
	const json_t *v = json_object_get(o, key);

	return json_is_number(v) ? json_number_value(v) : NAN;
}

static const char *jstr(const json_t *o, const char *key, const char *dflt)
{
	const char *s = json_string_value(json_object_get(o, key));

	return s ? s : dflt;
}

static void print_result(const json_t *r, const char *indent)
{
	long long id = (long long)json_integer_value(json_object_get(r, "id"));

	if (!json_is_true(json_object_get(r, "ok"))) {
		printf("%smeasurement %lld (sample %s) %s: %s\n", indent, id, jstr(r, "sample", "?"),
		       json_is_true(json_object_get(r, "aborted")) ? "aborted" : "failed",
		       jstr(r, "error", "?"));
		return;
	}
	printf("%smeasurement %lld (sample %s): %s\n", indent, id, jstr(r, "sample", "?"),
	       jstr(r, "path", "?"));
	printf("%s  sigma_alpha median %.3f deg (p05 %.3f, p95 %.3f); Sdq median %.4f (model-based "
	       "approximation, not a profilometer reading)\n",
	       indent, jnum(r, "sigma_deg_median"), jnum(r, "sigma_deg_p05"),
	       jnum(r, "sigma_deg_p95"), jnum(r, "sdq_median"));
	printf("%s  %lld of %lld pixels fitted, residual median %.4f, %.2f s\n", indent,
	       (long long)json_integer_value(json_object_get(r, "fitted")),
	       (long long)json_integer_value(json_object_get(r, "pixels")),
	       jnum(r, "residual_rel_median"), jnum(r, "seconds"));
}

enum opt_flags {
	OPT_SAMPLE = 1,
	OPT_NOWAIT = 2,
};

/* Common options; returns the index of the first operand, or -2 (usage). */
static int parse_opts(struct client_opts *o, int argc, char **argv, unsigned allowed,
		      const char *usage)
{
	static const struct option longopts[] = {
		{ "socket", required_argument, NULL, 'S' },
		{ "config", required_argument, NULL, 'c' },
		{ "json", no_argument, NULL, 'j' },
		{ "sample", required_argument, NULL, 's' },
		{ "no-wait", no_argument, NULL, 'n' },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	int c;

	o->name = argv[0];
	optind = 0;   /* glibc: full re-initialisation */
	while ((c = getopt_long(argc, argv, "+c:h", longopts, NULL)) != -1) {
		switch (c) {
		case 'S': o->socket = optarg; break;
		case 'c': o->config = optarg; break;
		case 'j': o->json = true; break;
		case 's':
			if (!(allowed & OPT_SAMPLE))
				goto bad;
			o->sample = optarg;
			break;
		case 'n':
			if (!(allowed & OPT_NOWAIT))
				goto bad;
			o->no_wait = true;
			break;
		case 'h': printf("usage: facet %s\n", usage); return -1;
		default: goto bad;
		}
	}
	return optind;
bad:
	fprintf(stderr, "usage: facet %s\n", usage);
	return -2;
}

int facet_cmd_measure(int argc, char **argv)
{
	static const char usage[] =
		"measure [--sample ID] [--json] [--no-wait] [--socket PATH | -c FILE]";
	struct client_opts o = { 0 };
	struct sigaction sa = { .sa_handler = on_sigint };
	json_t *req, *reply, *res;
	int i = parse_opts(&o, argc, argv, OPT_SAMPLE | OPT_NOWAIT, usage), rc;

	if (i < 0)
		return i == -1 ? 0 : 2;
	if (i < argc) {
		fprintf(stderr, "facet measure: unexpected argument '%s'\nusage: facet %s\n", argv[i], usage);
		return 2;
	}
	req = json_pack("{s:s, s:b}", "cmd", "measure", "wait", !o.no_wait);
	if (o.sample)
		json_object_set_new(req, "sample", json_string(o.sample));
	sigaction(SIGINT, &sa, NULL);
	reply = transact(&o, req, o.no_wait ? REPLY_TIMEOUT_MS : -1);
	if (!reply)
		return 1;
	res = json_object_get(reply, "result");
	if (!o.json && json_is_object(res) && !json_is_true(json_object_get(reply, "ok"))) {
		/* A measurement that ran and failed: say which one and why. */
		fprintf(stderr, "facet measure: measurement %lld (sample %s) %s: %s\n",
			(long long)json_integer_value(json_object_get(res, "id")), jstr(res, "sample", "?"),
			json_is_true(json_object_get(res, "aborted")) ? "aborted" : "failed",
			jstr(res, "error", "?"));
		json_decref(reply);
		return 1;
	}
	rc = reply_ok(&o, reply) ? 0 : 1;
	if (o.json)
		print_json(reply);
	else if (o.no_wait && rc == 0)
		printf("measurement %lld started (follow it with 'facet status')\n",
		       (long long)json_integer_value(json_object_get(reply, "id")));
	else if (rc == 0)
		print_result(json_object_get(reply, "result"), "");
	json_decref(reply);
	return rc;
}

static void print_status(const json_t *st)
{
	const json_t *m = json_object_get(st, "measurement"), *last = json_object_get(st, "last");
	const json_t *c = json_object_get(st, "counters"), *lights = json_object_get(st, "lights");
	double up = jnum(st, "uptime_s");

	printf("state:       %s\n", jstr(st, "state", "?"));
	if (json_is_string(json_object_get(st, "fault")))
		printf("fault:       %s\n", jstr(st, "fault", ""));
	printf("rig:         %s\n", jstr(st, "drivers", "(not open)"));
	printf("lights:      %s\n", !lights ? "(switched by the measurement)" :
			    json_is_string(lights) ? json_string_value(lights) : "all off");
	if (json_is_object(m))
		printf("measuring:   %lld (sample %s): %s %lld/%lld, %.0f%% done\n",
		       (long long)json_integer_value(json_object_get(m, "id")), jstr(m, "sample", "?"),
		       jstr(m, "stage", "?"), (long long)json_integer_value(json_object_get(m, "done")),
		       (long long)json_integer_value(json_object_get(m, "total")),
		       100.0 * jnum(m, "progress"));
	if (json_is_object(last)) {
		printf("last:\n");
		print_result(last, "  ");
	}
	printf("counters:    %lld ok, %lld failed, %lld aborted; %lld requests from %lld connections\n",
	       (long long)json_integer_value(json_object_get(c, "measurements_ok")),
	       (long long)json_integer_value(json_object_get(c, "measurements_failed")),
	       (long long)json_integer_value(json_object_get(c, "measurements_aborted")),
	       (long long)json_integer_value(json_object_get(c, "requests")),
	       (long long)json_integer_value(json_object_get(c, "connections")));
	printf("uptime:      %.0f d %02.0f:%02.0f:%02.0f (facetd %s, pid %lld, config %s)\n",
	       floor(up / 86400), floor(fmod(up, 86400) / 3600), floor(fmod(up, 3600) / 60),
	       floor(fmod(up, 60)), jstr(st, "version", "?"),
	       (long long)json_integer_value(json_object_get(st, "pid")), jstr(st, "config", "?"));
}

/* Runs a request with no operands and prints the reply with show(). */
static int simple_command(int argc, char **argv, const char *usage, json_t *req,
			  void (*show)(const json_t *))
{
	struct client_opts o = { 0 };
	json_t *reply;
	int i = parse_opts(&o, argc, argv, 0, usage), rc;

	if (i < 0 || i < argc) {
		if (i >= 0)
			fprintf(stderr, "facet %s: unexpected argument '%s'\nusage: facet %s\n", argv[0],
				argv[i], usage);
		json_decref(req);
		return i == -1 ? 0 : 2;
	}
	reply = transact(&o, req, REPLY_TIMEOUT_MS);
	if (!reply)
		return 1;
	rc = reply_ok(&o, reply) ? 0 : 1;
	if (o.json)
		print_json(reply);
	else if (rc == 0)
		show(reply);
	json_decref(reply);
	return rc;
}

int facet_cmd_status(int argc, char **argv)
{
	return simple_command(argc, argv, "status [--json] [--socket PATH | -c FILE]",
			      json_pack("{s:s}", "cmd", "status"), print_status);
}

static void print_abort(const json_t *reply)
{
	printf("%s\n", json_is_true(json_object_get(reply, "aborted")) ?
			       "abort requested: the running measurement stops and leaves no result" :
			       "no measurement running");
}

int facet_cmd_abort(int argc, char **argv)
{
	return simple_command(argc, argv, "abort [--json] [--socket PATH | -c FILE]",
			      json_pack("{s:s}", "cmd", "abort"), print_abort);
}

static void print_lights(const json_t *reply)
{
	const json_t *on = json_object_get(reply, "lights"), *avail = json_object_get(reply, "available");
	size_t i;
	json_t *v;

	if (json_is_true(json_object_get(reply, "sequencing")))
		printf("lights: switched by the running measurement\n");
	else if (json_is_string(on))
		printf("lights: %s on (switched off automatically after %lld s)\n",
		       json_string_value(on),
		       (long long)json_integer_value(json_object_get(reply, "auto_off_s")));
	else
		printf("lights: all off\n");
	printf("available:");
	json_array_foreach(avail, i, v)
		printf(" %s", json_string_value(v));
	printf("\n");
}

int facet_cmd_lights(int argc, char **argv)
{
	static const char usage[] = "lights [NAME|off] [--json] [--socket PATH | -c FILE]";
	int i;
	json_t *req = json_pack("{s:s}", "cmd", "lights");
	struct client_opts probe = { 0 };

	/* Find the operand first (options may follow it). */
	i = parse_opts(&probe, argc, argv, 0, usage);
	if (i < 0) {
		json_decref(req);
		return i == -1 ? 0 : 2;
	}
	if (i < argc) {
		const char *name = argv[i];
		if (i + 1 < argc && argv[i + 1][0] != '-') {
			fprintf(stderr, "facet lights: one light at a time\nusage: facet %s\n", usage);
			json_decref(req);
			return 2;
		}
		json_object_set_new(req, "on", strcmp(name, "off") ? json_string(name) : json_null());
		/* Drop the operand so the option parse below sees options only. */
		for (int k = i; k + 1 < argc; k++)
			argv[k] = argv[k + 1];
		argc--;
	}
	return simple_command(argc, argv, usage, req, print_lights);
}
