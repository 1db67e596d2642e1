/* The control socket's connections (daemon/server.h). Requests are lines
 * of JSON; each client has bounded input and output buffers, an idle
 * timeout, and never blocks the loop: all sockets are non-blocking. */
#include <errno.h>
#include <fcntl.h>
#include <grp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <time.h>
#include <unistd.h>

#include <systemd/sd-daemon.h>

#include "daemon/server.h"

#include "common/buf.h"
#include "daemon/commands.h"
#include "daemon/log.h"
#include "daemon/results.h"

#define MAX_REQUEST 65536          /* bytes per request line, newline excluded */
#define MAX_OUTPUT (1024 * 1024)   /* unread replies before a client is dropped */
#define MAX_CLIENTS 1024
#define DEFAULT_IDLE_MS 30000

struct client {
	struct facetd_server *srv;
	int fd;
	sd_event_source *io, *timer;
	char *in;
	size_t in_len, in_cap;     /* grows from 4 KiB up to MAX_REQUEST + 1 */
	char *out;
	size_t out_len, out_cap;
	uint64_t wait_id;
	uint64_t active_usec;      /* accept or last complete line (CLOCK_MONOTONIC) */
	bool waiting, read_eof, closing;
	struct client *prev, *next;
};

struct facetd_server {
	sd_event *ev;
	facetd_request_fn *handler;
	void *user;
	struct facetd_server_counters counters;
	int fd;
	bool activated;            /* fd came from systemd */
	char path[sizeof(((struct sockaddr_un *)0)->sun_path)];
	dev_t dev;
	ino_t ino;
	sd_event_source *listen_src;
	sd_event_source *pause_timer;  /* out of fds: accept paused for a moment */
	bool emfile_logged;
	uint64_t evict_logged_usec;    /* last "evicting" warning */
	struct client *clients;
	unsigned n_clients;
	uint64_t idle_usec;
};

static void client_free(struct client *c)
{
	struct facetd_server *s = c->srv;

	if (c->prev)
		c->prev->next = c->next;
	else
		s->clients = c->next;
	if (c->next)
		c->next->prev = c->prev;
	s->n_clients--;
	sd_event_source_disable_unref(c->io);
	sd_event_source_disable_unref(c->timer);
	close(c->fd);
	free(c->in);
	free(c->out);
	free(c);
}

static void client_update(struct client *c);

static uint64_t now_usec(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (uint64_t)ts.tv_sec * 1000000ULL + (uint64_t)ts.tv_nsec / 1000;
}

/* The idle timer runs from the last complete line (or the accept), not the
 * last byte: a client dribbling a request that never ends times out. */
static void client_touch(struct client *c)
{
	c->active_usec = now_usec();
	if (c->waiting) {
		sd_event_source_set_enabled(c->timer, SD_EVENT_OFF);
		return;
	}
	sd_event_source_set_time_relative(c->timer, c->srv->idle_usec);
	sd_event_source_set_enabled(c->timer, SD_EVENT_ONESHOT);
}

/* Sends what is buffered; false when the client is gone. */
static bool client_flush(struct client *c)
{
	while (c->out_len > 0) {
		ssize_t n = send(c->fd, c->out, c->out_len, MSG_NOSIGNAL | MSG_DONTWAIT);
		if (n < 0) {
			if (errno == EINTR)
				continue;
			if (errno == EAGAIN)
				break;
			return false;
		}
		memmove(c->out, c->out + n, c->out_len - (size_t)n);
		c->out_len -= (size_t)n;
	}
	return true;
}

static const char internal_error_line[] =
	"{\"ok\":false,\"error\":\"internal error: cannot build the reply\"}";

static int client_send(struct client *c, json_t *reply)
{
	char *text = reply ? json_dumps(reply, JSON_COMPACT | JSON_ENSURE_ASCII) : NULL;
	size_t n;

	json_decref(reply);
	if (!text)
		text = strdup(internal_error_line);
	if (!text)
		return -ENOMEM;
	n = strlen(text);
	if (c->out_len + n + 1 > MAX_OUTPUT) {
		free(text);
		return -ENOBUFS;   /* a client that never reads its replies */
	}
	if (facet_buf_reserve(&c->out, &c->out_cap, c->out_len + n + 1, 4096) < 0) {
		free(text);
		return -ENOMEM;
	}
	memcpy(c->out + c->out_len, text, n);
	c->out[c->out_len + n] = '\n';
	c->out_len += n + 1;
	free(text);
	return 0;
}

static void handle_line(struct client *c, char *line, size_t len)
{
	struct facetd_server *s = c->srv;
	uint64_t wait_id = 0;
	json_t *reply;

	while (len > 0 && (line[len - 1] == '\r' || line[len - 1] == ' ' || line[len - 1] == '\t'))
		len--;
	client_touch(c);
	if (len == 0)
		return;   /* blank lines are keep-alives */
	s->counters.requests++;
	reply = s->handler(s->user, line, len, &wait_id);
	if (!reply && wait_id != 0) {
		c->waiting = true;
		c->wait_id = wait_id;
		client_touch(c);
		return;
	}
	if (!reply)
		reply = facetd_internal_error_reply();   /* never silence */
	if (json_is_false(json_object_get(reply, "ok")))
		s->counters.bad_requests++;
	if (client_send(c, reply) < 0)
		c->closing = true;
}

/* Handles every complete line; the last one may end at EOF without '\n'. */
static void client_process(struct client *c)
{
	while (!c->waiting && !c->closing && c->in_len > 0) {
		char *nl = memchr(c->in, '\n', c->in_len);
		size_t n;
		if (!nl && !c->read_eof) {
			if (c->in_len > MAX_REQUEST) {
				c->srv->counters.requests++;
				c->srv->counters.bad_requests++;
				client_send(c, facetd_error_reply("request too long (more than %d bytes "
								  "without a newline); closing",
								  MAX_REQUEST));
				c->closing = true;
				c->in_len = 0;
			}
			return;
		}
		n = nl ? (size_t)(nl - c->in) : c->in_len;
		handle_line(c, c->in, n);
		n = nl ? n + 1 : n;
		memmove(c->in, c->in + n, c->in_len - n);
		c->in_len -= n;
	}
}

/* Room for more input; false when out of memory. */
static bool client_grow_input(struct client *c)
{
	size_t cap;
	char *p;

	if (c->in_len < c->in_cap)
		return true;
	cap = c->in_cap * 2 > MAX_REQUEST + 1 ? MAX_REQUEST + 1 : c->in_cap * 2;
	p = realloc(c->in, cap);
	if (!p)
		return false;
	c->in = p;
	c->in_cap = cap;
	return true;
}

static int client_read(struct client *c)
{
	while (!c->read_eof && c->in_len <= MAX_REQUEST) {
		ssize_t n;
		if (!client_grow_input(c))
			return -ENOMEM;
		n = recv(c->fd, c->in + c->in_len, c->in_cap - c->in_len, MSG_DONTWAIT);
		if (n < 0) {
			if (errno == EINTR)
				continue;
			if (errno == EAGAIN)
				return 0;
			return -errno;
		}
		if (n == 0) {
			c->read_eof = true;
			break;
		}
		c->in_len += (size_t)n;
		/* Handle what is complete before reading more, so a pipelined
		 * burst of requests never looks like one oversized line. */
		if (memchr(c->in + c->in_len - (size_t)n, '\n', (size_t)n))
			client_process(c);
		if (c->waiting || c->closing)
			return 0;
	}
	return 0;
}

/* Flushes, then closes or re-arms the client's event mask. */
static void client_update(struct client *c)
{
	uint32_t ev = 0;

	if (!client_flush(c)) {
		client_free(c);
		return;
	}
	if (c->out_len == 0 && (c->closing || (c->read_eof && !c->waiting && c->in_len == 0))) {
		client_free(c);
		return;
	}
	if (!c->read_eof && !c->closing)
		ev |= c->waiting ? EPOLLRDHUP : EPOLLIN;
	if (c->out_len > 0)
		ev |= EPOLLOUT;
	sd_event_source_set_io_events(c->io, ev);
}

static int on_client_io(sd_event_source *src, int fd, uint32_t revents, void *user)
{
	struct client *c = user;

	(void)src;
	(void)fd;
	if (revents & (EPOLLERR | EPOLLHUP)) {
		/* Peer gone for good: nobody left to read a reply. */
		if (!(revents & EPOLLIN) || c->waiting) {
			client_free(c);
			return 0;
		}
	}
	if (revents & EPOLLRDHUP && c->waiting)
		c->read_eof = true;
	if (revents & EPOLLIN) {
		if (client_read(c) < 0) {
			client_free(c);
			return 0;
		}
		client_process(c);
	}
	client_update(c);
	return 0;
}

static int on_client_idle(sd_event_source *src, uint64_t usec, void *user)
{
	struct client *c = user;

	(void)src;
	(void)usec;
	/* Abandoned or half-written: drop it without a word (it may not read). */
	client_free(c);
	return 0;
}

/* The client longest without a complete line that is not waiting for a
 * measurement (its reply is owed), or NULL. */
static struct client *stalest_client(struct facetd_server *s)
{
	struct client *best = NULL;

	for (struct client *c = s->clients; c; c = c->next)
		if (!c->waiting && (!best || c->active_usec < best->active_usec))
			best = c;
	return best;
}

/* Table (or descriptors) full: the stalest client makes room for a new
 * one, so idle or dribbling connections cannot lock everybody out. */
static bool evict_stalest(struct facetd_server *s)
{
	static const char msg[] = "{\"ok\":false,\"error\":\"too many clients: closing the "
				  "longest idle connection\"}\n";
	struct client *c = stalest_client(s);

	if (!c)
		return false;
	s->counters.rejected_clients++;
	if (send(c->fd, msg, sizeof(msg) - 1, MSG_NOSIGNAL | MSG_DONTWAIT) < 0)
		log_debug("evict: %s", strerror(errno));
	client_free(c);
	return true;
}

static void accept_one(struct facetd_server *s, int fd)
{
	struct client *c;

	s->counters.connections++;
	if (s->n_clients >= MAX_CLIENTS)
		evict_stalest(s);
	if (s->n_clients >= MAX_CLIENTS) {
		static const char msg[] = "{\"ok\":false,\"error\":\"too many clients\"}\n";
		s->counters.rejected_clients++;
		if (send(fd, msg, sizeof(msg) - 1, MSG_NOSIGNAL | MSG_DONTWAIT) < 0)
			log_debug("reject: %s", strerror(errno));
		close(fd);
		return;
	}
	c = calloc(1, sizeof(*c));
	if (c) {
		c->in_cap = 4096;
		c->in = malloc(c->in_cap);
	}
	if (!c || !c->in ||
	    sd_event_add_io(s->ev, &c->io, fd, EPOLLIN, on_client_io, c) < 0 ||
	    sd_event_add_time_relative(s->ev, &c->timer, CLOCK_MONOTONIC, s->idle_usec, 0,
				       on_client_idle, c) < 0) {
		if (c) {
			sd_event_source_disable_unref(c->io);
			free(c->in);
		}
		free(c);
		close(fd);
		return;
	}
	c->srv = s;
	c->fd = fd;
	c->active_usec = now_usec();
	c->next = s->clients;
	if (s->clients)
		s->clients->prev = c;
	s->clients = c;
	s->n_clients++;
}

static int on_accept_resume(sd_event_source *src, uint64_t usec, void *user)
{
	struct facetd_server *s = user;

	(void)src;
	(void)usec;
	sd_event_source_set_enabled(s->listen_src, SD_EVENT_ON);
	return 0;
}

/* Out of file descriptors: the pending connection stays queued and the
 * socket stays readable, so accepting again at once would spin. Pause
 * accepting for 200 ms (idle clients time out meanwhile); log it once. */
static void pause_accept(struct facetd_server *s, int e)
{
	if (!s->emfile_logged)
		log_warn("accept: %s: pausing new connections (%u clients)", strerror(e), s->n_clients);
	s->emfile_logged = true;
	sd_event_source_set_enabled(s->listen_src, SD_EVENT_OFF);
	if (!s->pause_timer &&
	    sd_event_add_time_relative(s->ev, &s->pause_timer, CLOCK_MONOTONIC, 200000, 0,
				       on_accept_resume, s) < 0) {
		sd_event_source_set_enabled(s->listen_src, SD_EVENT_ON);
		return;
	}
	sd_event_source_set_time_relative(s->pause_timer, 200000);
	sd_event_source_set_enabled(s->pause_timer, SD_EVENT_ONESHOT);
}

/* Once a minute at most: it repeats for every connection while it lasts. */
static void log_evicting(struct facetd_server *s, int e)
{
	uint64_t now = now_usec();

	if (s->evict_logged_usec && now - s->evict_logged_usec < 60000000ULL)
		return;
	s->evict_logged_usec = now;
	log_warn("accept: %s: evicting the longest-idle client for each new one (%u clients)",
		 strerror(e), s->n_clients);
}

static int on_listen(sd_event_source *src, int fd, uint32_t revents, void *user)
{
	struct facetd_server *s = user;

	(void)src;
	(void)revents;
	for (int i = 0; i < 256; i++) {   /* bounded: let clients run in between */
		int cfd = accept4(fd, NULL, NULL, SOCK_NONBLOCK | SOCK_CLOEXEC);
		if (cfd < 0) {
			/* Out of descriptors counts as a full table. */
			int e = errno;
			if ((e == EMFILE || e == ENFILE) && evict_stalest(s)) {
				log_evicting(s, e);
				continue;
			}
			errno = e;
			if (errno == EMFILE || errno == ENFILE || errno == ENOBUFS || errno == ENOMEM)
				pause_accept(s, errno);
			else if (errno != EAGAIN && errno != EINTR && errno != ECONNABORTED)
				log_warn("accept: %s", strerror(errno));
			break;
		}
		s->emfile_logged = false;
		accept_one(s, cfd);
	}
	return 0;
}

/* A socket file nobody listens on is left over from a crash: replace it.
 * One somebody listens on belongs to a running facetd: refuse. */
static int clear_stale(const char *path, struct facet_err *err)
{
	struct sockaddr_un sa = { .sun_family = AF_UNIX };
	struct stat st;
	int fd, r;

	if (lstat(path, &st) < 0)
		return errno == ENOENT ? 0 : facet_err_set(err, -errno, "%s: %s", path, strerror(errno));
	if (!S_ISSOCK(st.st_mode))
		return facet_err_set(err, -EEXIST, "%s: exists and is not a socket; not replacing it",
				     path);
	fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
	if (fd < 0)
		return facet_err_set(err, -errno, "socket: %s", strerror(errno));
	snprintf(sa.sun_path, sizeof(sa.sun_path), "%s", path);
	r = connect(fd, (struct sockaddr *)&sa, sizeof(sa));
	r = r == 0 ? 0 : -errno;
	close(fd);
	if (r == 0)
		return facet_err_set(err, -EADDRINUSE,
				     "%s: another facetd is already listening there", path);
	if (r != -ECONNREFUSED)
		return facet_err_set(err, r, "%s: cannot check the existing socket: %s", path,
				     strerror(-r));
	if (unlink(path) < 0)
		return facet_err_set(err, -errno, "%s: cannot remove the stale socket: %s", path,
				     strerror(errno));
	log_notice("removed stale socket %s", path);
	return 0;
}

static int set_owner_mode(const char *path, const struct facet_daemon_cfg *dc, struct facet_err *err)
{
	int mode = dc->socket_mode;

	if (dc->socket_group[0]) {
		struct group gr, *res = NULL;
		char buf[4096];
		int r = getgrnam_r(dc->socket_group, &gr, buf, sizeof(buf), &res);
		if (r != 0 || !res)
			return facet_err_set(err, r ? -r : -ENOENT, "[daemon] socket_group: %s: %s",
					     dc->socket_group, r ? strerror(r) : "no such group");
		if (chown(path, (uid_t)-1, gr.gr_gid) < 0)
			return facet_err_set(err, -errno, "%s: cannot give it to group %s: %s", path,
					     dc->socket_group, strerror(errno));
	}
	if (chmod(path, (mode_t)mode) < 0)
		return facet_err_set(err, -errno, "%s: chmod %o: %s", path, mode, strerror(errno));
	return 0;
}

static int make_socket(struct facetd_server *s, const struct facet_daemon_cfg *dc, struct facet_err *err)
{
	struct sockaddr_un sa = { .sun_family = AF_UNIX };
	char parent[FACET_PATH_MAX];
	struct stat st;
	mode_t old_umask;
	char *slash;
	int r;

	if (!dc->socket[0] || strlen(dc->socket) >= sizeof(sa.sun_path))
		return facet_err_set(err, -ENAMETOOLONG, "[daemon] socket: %s: %s", dc->socket,
				     dc->socket[0] ? "longer than 107 bytes" : "empty");
	snprintf(s->path, sizeof(s->path), "%s", dc->socket);
	snprintf(parent, sizeof(parent), "%s", dc->socket);
	slash = strrchr(parent, '/');
	if (slash && slash != parent) {
		*slash = '\0';
		if ((r = facetd_mkdir_p(parent, 0755)) < 0)
			return facet_err_set(err, r, "%s: cannot create: %s", parent, strerror(-r));
	}
	if ((r = clear_stale(s->path, err)) < 0)
		return r;
	s->fd = socket(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
	if (s->fd < 0)
		return facet_err_set(err, -errno, "socket: %s", strerror(errno));
	snprintf(sa.sun_path, sizeof(sa.sun_path), "%s", s->path);
	/* Born private; opened up to socket_mode once it has its group. */
	old_umask = umask(0177);
	r = bind(s->fd, (struct sockaddr *)&sa, sizeof(sa)) < 0 ? -errno : 0;
	umask(old_umask);
	if (r < 0)
		return facet_err_set(err, r, "%s: bind: %s", s->path, strerror(-r));
	if (lstat(s->path, &st) == 0) {
		s->dev = st.st_dev;
		s->ino = st.st_ino;
	}
	if ((r = set_owner_mode(s->path, dc, err)) < 0)
		return r;
	if (listen(s->fd, SOMAXCONN) < 0)
		return facet_err_set(err, -errno, "%s: listen: %s", s->path, strerror(errno));
	return 0;
}

static int activated_socket(struct facetd_server *s, int n, struct facet_err *err)
{
	int fd = SD_LISTEN_FDS_START, fl;

	if (n != 1)
		return facet_err_set(err, -EINVAL, "socket activation passed %d sockets; expected 1", n);
	if (sd_is_socket_unix(fd, SOCK_STREAM, 1, NULL, 0) <= 0)
		return facet_err_set(err, -EINVAL,
				     "socket activation: fd %d is not a listening Unix stream socket", fd);
	fl = fcntl(fd, F_GETFL);
	if (fl < 0 || fcntl(fd, F_SETFL, fl | O_NONBLOCK) < 0 || fcntl(fd, F_SETFD, FD_CLOEXEC) < 0)
		return facet_err_set(err, -errno, "socket activation: fcntl: %s", strerror(errno));
	s->fd = fd;
	s->activated = true;
	return 0;
}

static uint64_t idle_usec_from_env(void)
{
	const char *v = getenv("FACETD_CLIENT_IDLE_MS");
	char *end;
	unsigned long ms;

	if (!v || !*v)
		return DEFAULT_IDLE_MS * 1000ULL;
	errno = 0;
	ms = strtoul(v, &end, 10);
	if (errno || *end || ms == 0 || ms > 3600000UL) {
		log_warn("FACETD_CLIENT_IDLE_MS=%s: not a number of ms in 1..3600000; using %d", v,
			 DEFAULT_IDLE_MS);
		return DEFAULT_IDLE_MS * 1000ULL;
	}
	return ms * 1000ULL;
}

int facetd_server_new(sd_event *ev, const struct facet_daemon_cfg *dc, facetd_request_fn *handler,
		      void *user, struct facetd_server **out, struct facet_err *err)
{
	struct facetd_server *s = calloc(1, sizeof(*s));
	int n, r;

	if (!s)
		return facet_err_set(err, -ENOMEM, "out of memory");
	s->ev = ev;
	s->handler = handler;
	s->user = user;
	s->fd = -1;
	s->idle_usec = idle_usec_from_env();
	n = sd_listen_fds(1);
	if (n < 0)
		r = facet_err_set(err, n, "sd_listen_fds: %s", strerror(-n));
	else if (n > 0)
		r = activated_socket(s, n, err);
	else
		r = make_socket(s, dc, err);
	if (r == 0 && (r = sd_event_add_io(ev, &s->listen_src, s->fd, EPOLLIN, on_listen, s)) < 0)
		facet_err_set(err, r, "sd_event_add_io: %s", strerror(-r));
	if (r < 0) {
		facetd_server_free(s);
		return r;
	}
	if (s->activated)
		log_info("listening on the socket passed by systemd");
	else
		log_info("listening on %s", s->path);
	*out = s;
	return 0;
}

void facetd_server_free(struct facetd_server *s)
{
	struct stat st;

	if (!s)
		return;
	while (s->clients) {
		client_flush(s->clients);
		client_free(s->clients);
	}
	sd_event_source_disable_unref(s->listen_src);
	sd_event_source_disable_unref(s->pause_timer);
	if (s->fd >= 0)
		close(s->fd);
	/* Remove our socket file, not one a successor created meanwhile. */
	if (!s->activated && s->path[0] && s->ino && lstat(s->path, &st) == 0 &&
	    st.st_dev == s->dev && st.st_ino == s->ino)
		unlink(s->path);
	free(s);
}

void facetd_server_complete(struct facetd_server *s, uint64_t id, json_t *reply)
{
	struct client *c = s->clients, *next;

	for (; c; c = next) {
		next = c->next;
		if (!c->waiting || c->wait_id != id)
			continue;
		c->waiting = false;
		if (client_send(c, json_deep_copy(reply)) < 0)
			c->closing = true;
		client_process(c);   /* requests that queued behind the wait */
		client_touch(c);
		client_update(c);
	}
}

void facetd_server_fail_waiting(struct facetd_server *s, const char *why)
{
	struct client *c = s->clients, *next;

	for (; c; c = next) {
		next = c->next;
		if (!c->waiting)
			continue;
		c->waiting = false;
		c->closing = true;
		client_send(c, facetd_error_reply("%s", why));
		client_update(c);
	}
}

unsigned facetd_server_clients(const struct facetd_server *s)
{
	return s ? s->n_clients : 0;
}

void facetd_server_counters_json(void *srv, json_t *counters)
{
	const struct facetd_server *s = srv;

	json_object_set_new(counters, "connections", json_integer((json_int_t)s->counters.connections));
	json_object_set_new(counters, "clients", json_integer((json_int_t)s->n_clients));
	json_object_set_new(counters, "requests", json_integer((json_int_t)s->counters.requests));
	json_object_set_new(counters, "bad_requests",
			    json_integer((json_int_t)s->counters.bad_requests));
	json_object_set_new(counters, "rejected_clients",
			    json_integer((json_int_t)s->counters.rejected_clients));
}
