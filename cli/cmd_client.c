/* `facet measure|status|abort|lights|reload`: clients of facetd's control
 * socket (docs/protocol.md, facetd(8)). The socket is --socket PATH, else
 * [daemon] socket of -c FILE, else /run/facet/facetd.sock. Human-readable
 * output by default, the daemon's JSON reply with --json. Exit status 3
 * when facetd cannot be reached, 4 when it is busy, 5 when the measurement
 * was aborted. */
#include <errno.h>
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

#include "cli/args.h"
#include "cli/cli_util.h"
#include "cli/commands.h"
#include "config/config.h"

#define DEFAULT_SOCKET "/run/facet/facetd.sock"
#define REPLY_MAX (4 * 1024 * 1024)
#define REPLY_TIMEOUT_MS 10000
#define POLL_STATUS_MS 150

enum { OPT_SOCKET = 256, OPT_SAMPLE, OPT_NO_WAIT };

#define CLIENT_OPTS \
	{ "socket", OPT_SOCKET, "PATH", "facetd's control socket (default " DEFAULT_SOCKET ")" }, \
	{ "config", 'c', "FILE", "take the socket from [daemon] socket of FILE" }

struct client {
	const char *socket, *config, *sample;
	bool no_wait, quiet;
	char path[FACET_PATH_MAX];
};

static volatile sig_atomic_t interrupted;

static void on_sigint(int sig)
{
	(void)sig;
	interrupted = 1;
}

static int on_opt(void *ctx, const struct facet_opt *o, const char *arg)
{
	struct client *c = ctx;

	switch (o->key) {
	case OPT_SOCKET: c->socket = arg; return 0;
	case 'c': c->config = arg; return 0;
	case OPT_SAMPLE: c->sample = arg; return facet_arg_text(o, arg);
	case OPT_NO_WAIT: c->no_wait = true; return 0;
	case 'q': c->quiet = true; return 0;
	}
	return facet_args_bad_option(o);
}

/* Returns 0, or an exit status after printing why. */
static int resolve_socket(struct client *c)
{
	struct facet_config *cfg = NULL;

	if (c->socket) {
		snprintf(c->path, sizeof(c->path), "%s", c->socket);
		return 0;
	}
	if (!c->config) {
		snprintf(c->path, sizeof(c->path), "%s", DEFAULT_SOCKET);
		return 0;
	}
	if (facet_cli_load_config(c->config, &cfg) < 0)
		return FACET_EXIT_FAILURE;
	snprintf(c->path, sizeof(c->path), "%s", cfg->daemon.socket);
	facet_config_free(cfg);
	return 0;
}

/* Returns the connected fd, or -1 after printing why (quiet: silently). */
static int connect_daemon(const struct client *c, bool quiet)
{
	struct sockaddr_un sa = { .sun_family = AF_UNIX };
	int fd, e;

	if (strlen(c->path) >= sizeof(sa.sun_path)) {
		if (!quiet)
			facet_fail(FACET_EXIT_UNREACHABLE, "socket path too long: %s", c->path);
		return -1;
	}
	snprintf(sa.sun_path, sizeof(sa.sun_path), "%s", c->path);
	fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
	if (fd >= 0 && connect(fd, (struct sockaddr *)&sa, sizeof(sa)) == 0)
		return fd;
	e = errno;
	if (fd >= 0)
		close(fd);
	if (!quiet)
		facet_fail(FACET_EXIT_UNREACHABLE, "cannot connect to %s: %s%s", c->path, strerror(e),
			   e == ENOENT || e == ECONNREFUSED ? " (is facetd running?)" :
			   e == EACCES ? " (are you in the socket's group, facet?)" : "");
	return -1;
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

/* Sends req (reference taken) as one line. */
static int send_request(int fd, json_t *req)
{
	char *text = json_dumps(req, JSON_COMPACT);
	int r = text ? send_all(fd, text, strlen(text)) : -ENOMEM;

	if (r == 0)
		r = send_all(fd, "\n", 1);
	free(text);
	json_decref(req);
	return r;
}

struct line_buf {
	char *buf;
	size_t len, cap;
};

/* Reads one reply line; timeout_ms < 0 waits as long as it takes. Returns
 * 1 with a line, 0 on a timeout, a negative errno on failure; -EPIPE when
 * facetd closed the connection. */
static int read_line(int fd, struct line_buf *b, int timeout_ms)
{
	for (;;) {
		struct pollfd p = { .fd = fd, .events = POLLIN };
		ssize_t n;
		int r;

		if (b->buf && memchr(b->buf, '\n', b->len))
			return 1;
		r = poll(&p, 1, timeout_ms);
		if (r < 0 && errno == EINTR)
			return 0;   /* the caller looks at `interrupted` */
		if (r <= 0)
			return r < 0 ? -errno : 0;
		if (b->len + 4096 > b->cap) {
			char *nb = b->cap < REPLY_MAX ? realloc(b->buf, b->cap ? b->cap * 2 : 8192) : NULL;
			if (!nb)
				return -EMSGSIZE;
			b->buf = nb;
			b->cap = b->cap ? b->cap * 2 : 8192;
		}
		n = recv(fd, b->buf + b->len, b->cap - b->len - 1, 0);
		if (n < 0 && errno == EINTR)
			continue;
		if (n <= 0)
			return n < 0 ? -errno : -EPIPE;
		b->len += (size_t)n;
	}
}

/* Takes the first line out of b as a JSON object (NULL if unreadable). */
static json_t *take_reply(struct line_buf *b)
{
	char *nl = memchr(b->buf, '\n', b->len);
	size_t n = (size_t)(nl - b->buf);
	json_t *reply = json_loadb(b->buf, n, 0, NULL);

	memmove(b->buf, nl + 1, b->len - n - 1);
	b->len -= n + 1;
	if (!json_is_object(reply)) {
		json_decref(reply);
		return NULL;
	}
	return reply;
}

/* One request and its reply; NULL after printing why (*status set). */
static json_t *transact(const struct client *c, json_t *req, int timeout_ms, int *status)
{
	struct line_buf b = { 0 };
	json_t *reply = NULL;
	int fd = connect_daemon(c, false), r;

	*status = FACET_EXIT_UNREACHABLE;
	if (fd < 0) {
		json_decref(req);
		return NULL;
	}
	r = send_request(fd, req);
	if (r == 0)
		r = read_line(fd, &b, timeout_ms);
	if (r == 1 && !(reply = take_reply(&b)))
		*status = facet_fail(FACET_EXIT_FAILURE, "unreadable reply from facetd at %s", c->path);
	else if (r <= 0)
		facet_fail(FACET_EXIT_UNREACHABLE, "%s from facetd at %s",
			   r == 0 ? "no reply within 10 s" : r == -EPIPE ? "connection closed, no reply" :
			   strerror(-r), c->path);
	free(b.buf);
	close(fd);
	return reply;
}

static double jnum(const json_t *o, const char *key)
{
	const json_t *v = json_object_get(o, key);

	return json_is_number(v) ? json_number_value(v) : NAN;
}

static long long jint(const json_t *o, const char *key)
{
	return (long long)json_integer_value(json_object_get(o, key));
}

static const char *jstr(const json_t *o, const char *key, const char *dflt)
{
	const char *s = json_string_value(json_object_get(o, key));

	return s ? s : dflt;
}

/* An ok:false reply: exit 4 for busy, 5 for aborted, else 1, with the
 * daemon's message (and every "errors" line) on stderr. */
static int refused(const json_t *reply)
{
	const char *e = jstr(reply, "error", "facetd reported a failure");
	const json_t *res = json_object_get(reply, "result"), *errs = json_object_get(reply, "errors");
	int status = !strncmp(e, "busy", 4) ? FACET_EXIT_BUSY :
		     json_is_true(json_object_get(res, "aborted")) || !strcmp(e, "aborted") ?
		     FACET_EXIT_ABORTED : FACET_EXIT_FAILURE;
	size_t i;
	json_t *v;

	if (json_is_object(res))
		facet_fail_json(status, json_deep_copy(reply), "measurement %lld (sample %s) %s: %s",
				jint(res, "id"), jstr(res, "sample", "?"),
				status == FACET_EXIT_ABORTED ? "aborted" : "failed", e);
	else
		facet_fail_json(status, json_deep_copy(reply), "%s", e);
	json_array_foreach(errs, i, v)
		fprintf(stderr, "facet %s: %s\n", facet_cmd_name(), json_string_value(v));
	return status;
}

static void print_result(const json_t *r, const char *indent)
{
	if (!json_is_true(json_object_get(r, "ok"))) {
		printf("%smeasurement %lld (sample %s) %s: %s\n", indent, jint(r, "id"),
		       jstr(r, "sample", "?"),
		       json_is_true(json_object_get(r, "aborted")) ? "aborted" : "failed",
		       jstr(r, "error", "?"));
		return;
	}
	printf("%smeasurement %lld (sample %s): %s\n", indent, jint(r, "id"), jstr(r, "sample", "?"),
	       jstr(r, "path", "?"));
	printf("%s  sigma_alpha median %.3f deg (p05 %.3f, p95 %.3f); Sdq median %.4f (model-based "
	       "approximation, not a profilometer reading)\n",
	       indent, jnum(r, "sigma_deg_median"), jnum(r, "sigma_deg_p05"),
	       jnum(r, "sigma_deg_p95"), jnum(r, "sdq_median"));
	printf("%s  %lld of %lld pixels fitted, residual median %.4f, %.2f s\n", indent,
	       jint(r, "fitted"), jint(r, "pixels"), jnum(r, "residual_rel_median"),
	       jnum(r, "seconds"));
}

/* The report's warnings of a result, added to it as "warnings". */
static json_t *attach_warnings(json_t *result)
{
	const char *path = jstr(result, "path", NULL);
	json_t *w = path ? facet_cli_report_warnings(path) : json_array();

	if (json_is_object(result))
		json_object_set(result, "warnings", w);
	return w;
}

/* ---- measure ------------------------------------------------------------- */

static const struct facet_opt measure_opts[] = {
	{ "sample", OPT_SAMPLE, "ID", "sample id for report.json (default [sample] id, else unnamed)" },
	{ "no-wait", OPT_NO_WAIT, NULL, "return at once with the measurement's id (follow it with status)" },
	{ "quiet", 'q', NULL, "no progress lines" },
	CLIENT_OPTS,
	{ 0 },
};

static const struct facet_cmd measure_cmd = {
	.name = "measure",
	.synopsis = "[--sample ID] [--no-wait] [--quiet] [--json] [--socket PATH | -c FILE]",
	.summary = "Ask facetd for one measurement (record, merge, fit, write) and wait for it.",
	.opts = measure_opts,
	.details = "While it waits, facet follows facetd's progress on stderr: one updating line on a\n"
		   "terminal, one line per stage (record, merge, fit, write) otherwise, and JSON lines\n"
		   "{\"stage\":...,\"done\":...,\"total\":...,\"progress\":...} with --json. The result\n"
		   "and the report's warnings follow. Ctrl-C asks facetd to abort (exit 5).\n",
	.flags = FACET_ARGS_JSON,
};

/* Polls status over its own connection and shows the running stage. */
static void follow_status(const struct client *c, int *sfd, struct line_buf *b, uint64_t id)
{
	json_t *st, *m;

	if (*sfd < 0 && (*sfd = connect_daemon(c, true)) < 0)
		return;
	if (send_request(*sfd, json_pack("{s:s}", "cmd", "status")) < 0 ||
	    read_line(*sfd, b, 2000) != 1) {
		close(*sfd);
		*sfd = -1;
		b->len = 0;
		return;
	}
	st = take_reply(b);
	m = json_object_get(st, "measurement");
	if (json_is_object(m) && (!id || (uint64_t)jint(m, "id") == id))
		facet_progress(jstr(m, "stage", "?"), (size_t)jint(m, "done"), (size_t)jint(m, "total"),
			       jnum(m, "progress"));
	json_decref(st);
}

static void send_abort(const struct client *c)
{
	int fd = connect_daemon(c, true);

	if (fd < 0)
		return;
	if (send_request(fd, json_pack("{s:s}", "cmd", "abort")) == 0)
		facet_note("interrupted; asked facetd to abort");
	close(fd);
}

/* Waits on fd for the measurement's reply, following its progress. */
static json_t *wait_measurement(const struct client *c, int fd, int *status)
{
	struct line_buf b = { 0 }, sb = { 0 };
	bool abort_sent = false;
	json_t *reply = NULL;
	int sfd = -1, r;

	facet_progress_start(c->quiet);
	for (;;) {
		if (interrupted && !abort_sent) {
			facet_progress_end();
			send_abort(c);
			abort_sent = true;
		}
		r = read_line(fd, &b, POLL_STATUS_MS);
		if (r == 1 || r < 0)
			break;
		follow_status(c, &sfd, &sb, 0);
	}
	if (r == 1 && (reply = take_reply(&b)) &&
	    json_is_true(json_object_get(json_object_get(reply, "result"), "ok")))
		/* The last stage may be shorter than the poll interval; a measurement
		 * that answered ok has written its result. */
		facet_progress("write", 1, 1, 1.0);
	facet_progress_end();
	if (r == 1 && !reply)
		*status = facet_fail(FACET_EXIT_FAILURE, "unreadable reply from facetd at %s", c->path);
	else if (r < 0)
		*status = facet_fail(FACET_EXIT_UNREACHABLE, "facetd at %s: %s", c->path,
				     r == -EPIPE ? "connection closed before the result" : strerror(-r));
	if (sfd >= 0)
		close(sfd);
	free(b.buf);
	free(sb.buf);
	return reply;
}

static int show_measurement(const json_t *reply, bool no_wait)
{
	json_t *res = json_object_get(reply, "result"), *w;

	if (no_wait) {
		if (facet_json())
			facet_json_print(reply);
		else
			printf("measurement %lld started (follow it with 'facet status')\n",
			       jint(reply, "id"));
		return FACET_EXIT_OK;
	}
	w = attach_warnings(res);
	if (facet_json())
		facet_json_print(reply);
	else
		print_result(res, "");
	fflush(stdout);
	facet_cli_print_warnings(w);
	json_decref(w);
	return FACET_EXIT_OK;
}

int facet_cmd_measure(int argc, char **argv)
{
	struct client c = { 0 };
	struct sigaction sa = { .sa_handler = on_sigint };
	json_t *req, *reply;
	int next, fd, status = FACET_EXIT_OK;
	int rc = facet_args_parse(&measure_cmd, argc, argv, on_opt, &c, &next);

	if (rc != FACET_ARGS_CONTINUE)
		return rc;
	if (next < argc)
		return facet_usage_error("unexpected argument '%s'", argv[next]);
	if ((rc = resolve_socket(&c)))
		return rc;
	req = json_pack("{s:s, s:b}", "cmd", "measure", "wait", !c.no_wait);
	if (c.sample)
		json_object_set_new(req, "sample", json_string(c.sample));
	if ((fd = connect_daemon(&c, false)) < 0) {
		json_decref(req);
		return FACET_EXIT_UNREACHABLE;
	}
	sigaction(SIGINT, &sa, NULL);
	sigaction(SIGTERM, &sa, NULL);
	if (send_request(fd, req) < 0) {
		close(fd);
		return facet_fail(FACET_EXIT_UNREACHABLE, "cannot send to %s", c.path);
	}
	reply = wait_measurement(&c, fd, &status);
	close(fd);
	if (!reply)
		return status;
	rc = json_is_true(json_object_get(reply, "ok")) ? show_measurement(reply, c.no_wait)
							 : refused(reply);
	json_decref(reply);
	return rc;
}

/* ---- status, abort, lights, reload --------------------------------------- */

static void print_measuring(const json_t *m)
{
	printf("measuring:   %lld (sample %s): %s", jint(m, "id"), jstr(m, "sample", "?"),
	       jstr(m, "stage", "?"));
	if (jint(m, "total") > 0)
		printf(" %lld/%lld", jint(m, "done"), jint(m, "total"));
	printf(", %.0f%% done\n", 100.0 * jnum(m, "progress"));
}

static void print_status(json_t *st)
{
	const json_t *m = json_object_get(st, "measurement"), *c = json_object_get(st, "counters");
	const json_t *lights = json_object_get(st, "lights");
	json_t *last = json_object_get(st, "last"), *w;
	double up = jnum(st, "uptime_s");
	size_t i;
	json_t *v;

	printf("state:       %s\n", jstr(st, "state", "?"));
	if (json_is_string(json_object_get(st, "fault")))
		printf("fault:       %s\n", jstr(st, "fault", ""));
	printf("rig:         %s\n", jstr(st, "drivers", "(not open)"));
	printf("lights:      %s\n", !lights ? "(switched by the measurement)" :
			    json_is_string(lights) ? json_string_value(lights) : "all off");
	if (json_is_object(m))
		print_measuring(m);
	if (json_is_object(last)) {
		printf("last:\n");
		print_result(last, "  ");
		w = attach_warnings(last);
		json_array_foreach(w, i, v)
			printf("    warning: %s\n", json_string_value(v));
		json_decref(w);
	}
	printf("counters:    %lld ok, %lld failed, %lld aborted; %lld requests from %lld connections\n",
	       jint(c, "measurements_ok"), jint(c, "measurements_failed"),
	       jint(c, "measurements_aborted"), jint(c, "requests"), jint(c, "connections"));
	printf("uptime:      %.0f d %02.0f:%02.0f:%02.0f (facetd %s, pid %lld, config %s)\n",
	       floor(up / 86400), floor(fmod(up, 86400) / 3600), floor(fmod(up, 3600) / 60),
	       floor(fmod(up, 60)), jstr(st, "version", "?"), jint(st, "pid"), jstr(st, "config", "?"));
}

static void print_abort(json_t *reply)
{
	(void)reply;
	printf("abort requested: the running measurement stops and leaves no result\n");
}

static void print_lights(json_t *reply)
{
	const json_t *on = json_object_get(reply, "lights"), *avail = json_object_get(reply, "available");
	size_t i;
	json_t *v;

	if (json_is_true(json_object_get(reply, "sequencing")))
		printf("lights: switched by the running measurement\n");
	else if (json_is_string(on))
		printf("lights: %s on (switched off automatically after %lld s)\n",
		       json_string_value(on), jint(reply, "auto_off_s"));
	else
		printf("lights: all off\n");
	printf("available:");
	json_array_foreach(avail, i, v)
		printf(" %s", json_string_value(v));
	printf("\n");
}

static void print_reload(json_t *reply)
{
	printf("configuration reloaded; applied %s\n", jstr(reply, "applied", "now"));
}

/* Sends req (reference taken), prints the reply with show() or as JSON. */
static int run_simple(struct client *c, json_t *req, void (*show)(json_t *))
{
	json_t *reply;
	int rc;

	if ((rc = resolve_socket(c))) {
		json_decref(req);
		return rc;
	}
	reply = transact(c, req, REPLY_TIMEOUT_MS, &rc);
	if (!reply)
		return rc;
	if (!json_is_true(json_object_get(reply, "ok"))) {
		rc = refused(reply);
	} else if (show == print_abort && !json_is_true(json_object_get(reply, "aborted"))) {
		rc = facet_fail_json(FACET_EXIT_FAILURE, json_deep_copy(reply), "no measurement running");
	} else {
		if (facet_json()) {
			if (show == print_status)
				json_decref(attach_warnings(json_object_get(reply, "last")));
			facet_json_print(reply);
		} else {
			show(reply);
		}
		rc = FACET_EXIT_OK;
	}
	json_decref(reply);
	return rc;
}

static const struct facet_opt client_opts[] = { CLIENT_OPTS, { 0 } };

static int simple_command(const struct facet_cmd *cmd, int argc, char **argv, const char *name,
			  void (*show)(json_t *))
{
	struct client c = { 0 };
	int next, rc = facet_args_parse(cmd, argc, argv, on_opt, &c, &next);

	if (rc != FACET_ARGS_CONTINUE)
		return rc;
	if (next < argc)
		return facet_usage_error("unexpected argument '%s'", argv[next]);
	return run_simple(&c, json_pack("{s:s}", "cmd", name), show);
}

int facet_cmd_status(int argc, char **argv)
{
	static const struct facet_cmd cmd = {
		.name = "status", .synopsis = "[--json] [--socket PATH | -c FILE]",
		.summary = "Show facetd's state, the running measurement (its real stage: record, merge,\n"
			   "fit or write) and the last result with its warnings.",
		.opts = client_opts, .flags = FACET_ARGS_JSON,
	};

	return simple_command(&cmd, argc, argv, "status", print_status);
}

int facet_cmd_abort(int argc, char **argv)
{
	static const struct facet_cmd cmd = {
		.name = "abort", .synopsis = "[--json] [--socket PATH | -c FILE]",
		.summary = "Stop the running measurement: every LED off, no result directory. Exit 1\n"
			   "when none runs.",
		.opts = client_opts, .flags = FACET_ARGS_JSON,
	};

	return simple_command(&cmd, argc, argv, "abort", print_abort);
}

int facet_cmd_reload(int argc, char **argv)
{
	static const struct facet_cmd cmd = {
		.name = "reload", .synopsis = "[--json] [--socket PATH | -c FILE]",
		.summary = "Make facetd re-read its configuration file (like SIGHUP). A file with errors\n"
			   "is refused (every error printed, exit 1) and the old configuration stays.",
		.opts = client_opts, .flags = FACET_ARGS_JSON,
	};

	return simple_command(&cmd, argc, argv, "reload", print_reload);
}

int facet_cmd_lights(int argc, char **argv)
{
	static const struct facet_cmd cmd = {
		.name = "lights", .synopsis = "[NAME|off] [--json] [--socket PATH | -c FILE]",
		.summary = "Show the alignment light, or switch light NAME on (every other off) or all\n"
			   "off. It goes off by itself after [daemon] lights_timeout_s.",
		.opts = client_opts, .flags = FACET_ARGS_JSON,
	};
	struct client c = { 0 };
	json_t *req;
	int next, rc = facet_args_parse(&cmd, argc, argv, on_opt, &c, &next);

	if (rc != FACET_ARGS_CONTINUE)
		return rc;
	if (next + 1 < argc)
		return facet_usage_error("one light at a time ('%s' is one too many)", argv[next + 1]);
	req = json_pack("{s:s}", "cmd", "lights");
	if (next < argc)
		json_object_set_new(req, "on", strcmp(argv[next], "off") ? json_string(argv[next])
									 : json_null());
	return run_simple(&c, req, print_lights);
}
