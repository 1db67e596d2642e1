#include "daemon/http.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <openssl/crypto.h>
#include <openssl/sha.h>

#include "daemon/http_int.h"
#include "daemon/log.h"

#ifndef FACETD_WEB_DIR
#define FACETD_WEB_DIR "/usr/local/share/facet/web"
#endif

#define CONNECTION_TIMEOUT_S 30
#define CONNECTION_MEMORY (64 * 1024)   /* request line + headers + buffers */
#define MAX_FILE_BYTES (64 << 20)

static const char page_csp[] =
	"default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
	"connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

/* --- responses ------------------------------------------------------------- */

void http_headers(struct MHD_Response *r, const char *type, bool api)
{
	MHD_add_response_header(r, "Content-Type", type);
	MHD_add_response_header(r, "X-Content-Type-Options", "nosniff");
	MHD_add_response_header(r, "Referrer-Policy", "no-referrer");
	MHD_add_response_header(r, "X-Frame-Options", "DENY");
	MHD_add_response_header(r, "Cache-Control", api ? "no-store" : "no-cache");
	MHD_add_response_header(r, "Content-Security-Policy",
				api ? "default-src 'none'; frame-ancestors 'none'" : page_csp);
}

enum MHD_Result http_queue(struct MHD_Connection *c, unsigned status, struct MHD_Response *r,
			   const char *type, bool api)
{
	enum MHD_Result ret;

	http_headers(r, type, api);
	ret = MHD_queue_response(c, status, r);
	MHD_destroy_response(r);
	return ret;
}

enum MHD_Result http_fd(struct MHD_Connection *c, int fd, uint64_t size, const char *type,
			bool api)
{
	struct MHD_Response *r = MHD_create_response_from_fd(size, fd);

	if (!r) {
		close(fd);
		return MHD_NO;
	}
	return http_queue(c, MHD_HTTP_OK, r, type, api);
}

enum MHD_Result http_buffer(struct MHD_Connection *c, unsigned status, const char *type,
			    void *data, size_t len, bool api)
{
	struct MHD_Response *r = MHD_create_response_from_buffer_with_free_callback(len, data, free);

	if (!r) {
		free(data);
		return MHD_NO;
	}
	return http_queue(c, status, r, type, api);
}

const char *http_file_type(const char *name)
{
	static const struct { const char *ext, *type; } types[] = {
		{ ".html", "text/html; charset=utf-8" }, { ".css", "text/css; charset=utf-8" },
		{ ".js", "text/javascript; charset=utf-8" }, { ".svg", "image/svg+xml" },
		{ ".png", "image/png" }, { ".ico", "image/x-icon" }, { ".json", "application/json" },
		{ ".tiff", "image/tiff" }, { ".tif", "image/tiff" },
		{ ".conf", "text/plain; charset=utf-8" }, { ".txt", "text/plain; charset=utf-8" },
	};
	const char *dot = strrchr(name, '.');

	for (size_t i = 0; dot && i < sizeof(types) / sizeof(types[0]); i++)
		if (!strcmp(dot, types[i].ext))
			return types[i].type;
	return NULL;
}

enum MHD_Result http_json(struct MHD_Connection *c, unsigned status, json_t *o)
{
	char *text = json_dumps(o, JSON_COMPACT | JSON_ENSURE_ASCII);
	size_t n;

	json_decref(o);
	if (!text)
		return MHD_NO;
	n = strlen(text);
	text[n] = '\n';   /* json_dumps leaves room for the NUL: the newline takes it */
	return http_buffer(c, status, "application/json", text, n + 1, true);
}

enum MHD_Result http_error(struct MHD_Connection *c, unsigned status, const char *fmt, ...)
{
	char msg[FACET_ERR_MAX + 128];
	va_list ap;

	va_start(ap, fmt);
	vsnprintf(msg, sizeof(msg), fmt, ap);
	va_end(ap);
	return http_json(c, status, json_pack("{s:b, s:s}", "ok", 0, "error", msg));
}

unsigned http_status_of(int rc)
{
	switch (rc) {
	case 0: return MHD_HTTP_OK;
	case -EBUSY: return MHD_HTTP_CONFLICT;
	case -ENOENT: return MHD_HTTP_NOT_FOUND;
	case -ENODEV:
	case -ESHUTDOWN: return MHD_HTTP_SERVICE_UNAVAILABLE;
	case -EINVAL: return MHD_HTTP_BAD_REQUEST;
	default: return MHD_HTTP_INTERNAL_SERVER_ERROR;
	}
}

/* --- security ---------------------------------------------------------------- */

static int read_small_file(const char *path, char **out, size_t *len, struct facet_err *err)
{
	int fd = open(path, O_RDONLY | O_CLOEXEC);
	struct stat st;
	char *p;
	ssize_t n;

	if (fd < 0)
		return facet_err_set(err, -errno, "%s: %s", path, strerror(errno));
	if (fstat(fd, &st) < 0 || !S_ISREG(st.st_mode) || st.st_size > 1 << 20) {
		close(fd);
		return facet_err_set(err, -EINVAL, "%s: not a regular file of at most 1 MiB", path);
	}
	p = malloc((size_t)st.st_size + 1);
	n = p ? read(fd, p, (size_t)st.st_size) : -1;
	close(fd);
	if (n < 0) {
		free(p);
		return facet_err_set(err, -EIO, "%s: cannot read", path);
	}
	p[n] = '\0';
	*out = p;
	*len = (size_t)n;
	return 0;
}

static int load_token(struct facetd_http *h, const char *path, struct facet_err *err)
{
	char *tok;
	size_t n;
	int r;

	if ((r = read_small_file(path, &tok, &n, err)) < 0)
		return r;
	while (n > 0 && (tok[n - 1] == '\n' || tok[n - 1] == '\r' || tok[n - 1] == ' '))
		n--;
	if (n < 16) {
		OPENSSL_cleanse(tok, n);
		free(tok);
		return facet_err_set(err, -EINVAL, "[http] token_file %s: the token must have at least "
				     "16 characters", path);
	}
	SHA256((unsigned char *)tok, n, h->token_sha);
	OPENSSL_cleanse(tok, n);
	free(tok);
	h->have_token = true;
	return 0;
}

/* Bearer token check in constant time: both sides are hashed first, so
 * neither the comparison nor its length depends on the token's bytes. */
static bool authorized(const struct facetd_http *h, struct MHD_Connection *c)
{
	const char *auth;
	unsigned char sha[32];

	if (!h->have_token)
		return true;
	auth = MHD_lookup_connection_value(c, MHD_HEADER_KIND, "Authorization");
	if (!auth || strncasecmp(auth, "Bearer ", 7))
		return false;
	SHA256((const unsigned char *)auth + 7, strlen(auth + 7), sha);
	return CRYPTO_memcmp(sha, h->token_sha, sizeof(sha)) == 0;
}

static enum MHD_Result unauthorized(struct facetd_http *h, struct MHD_Connection *c)
{
	struct MHD_Response *r;
	static const char body[] = "{\"ok\":false,\"error\":\"a bearer token is required "
				   "(Authorization: Bearer TOKEN)\"}\n";

	h->unauthorized++;
	r = MHD_create_response_from_buffer(sizeof(body) - 1, (void *)body, MHD_RESPMEM_PERSISTENT);
	if (!r)
		return MHD_NO;
	MHD_add_response_header(r, "WWW-Authenticate", "Bearer realm=\"facet\"");
	return http_queue(c, MHD_HTTP_UNAUTHORIZED, r, "application/json", true);
}

/* --- the page's files ---------------------------------------------------------- */

/* Only plain names of known types directly in web_dir. */
static enum MHD_Result static_file(struct facetd_http *h, struct MHD_Connection *c, const char *url)
{
	const char *name = strcmp(url, "/") ? url + 1 : "index.html", *type = http_file_type(name);
	char path[FACET_PATH_MAX + 256];
	struct stat st;
	int fd;

	if (!type || name[0] == '.' || strspn(name, "abcdefghijklmnopqrstuvwxyz"
				  "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-") != strlen(name))
		return http_error(c, MHD_HTTP_NOT_FOUND, "no such page: %.100s", url);
	snprintf(path, sizeof(path), "%s/%s", h->web_dir, name);
	fd = open(path, O_RDONLY | O_CLOEXEC | O_NOFOLLOW);
	if (fd < 0 || fstat(fd, &st) < 0 || !S_ISREG(st.st_mode) || st.st_size > MAX_FILE_BYTES) {
		if (fd >= 0)
			close(fd);
		return http_error(c, MHD_HTTP_NOT_FOUND, "no such page: %.100s", url);
	}
	return http_fd(c, fd, (uint64_t)st.st_size, type, false);
}

/* --- dispatch ------------------------------------------------------------------ */

static enum MHD_Result route(struct facetd_http *h, struct MHD_Connection *c, const char *url,
			     const char *method, struct http_req *rq)
{
	bool get = !strcmp(method, "GET") || !strcmp(method, "HEAD");

	if (strncmp(url, "/api/", 5) && strcmp(url, "/metrics")) {
		if (!get)
			return http_error(c, MHD_HTTP_METHOD_NOT_ALLOWED, "%s: only GET", url);
		return static_file(h, c, url);
	}
	if (!authorized(h, c))
		return unauthorized(h, c);
	if (rq->too_big)
		return http_error(c, MHD_HTTP_CONTENT_TOO_LARGE, "request body over %d bytes",
				  HTTP_MAX_BODY);
	if (!strcmp(url, "/metrics"))
		return get ? http_metrics(h, c)
			   : http_error(c, MHD_HTTP_METHOD_NOT_ALLOWED, "/metrics: only GET");
	if (!strcmp(url, "/api/v1/events") && get)
		return http_events(h, c);
	if (!strcmp(url, "/api/v1/live.mjpg") && get)
		return http_live(h, c);
	if (!strcmp(url, "/api/v1/snapshot.png") && get)
		return http_snapshot(h, c);
	return http_api(h, c, url, method, rq);
}

static enum MHD_Result on_request(void *cls, struct MHD_Connection *c, const char *url,
				  const char *method, const char *version, const char *data,
				  size_t *data_size, void **con_cls)
{
	struct facetd_http *h = cls;
	struct http_req *rq = *con_cls;

	(void)version;
	if (!rq) {
		if (!(rq = calloc(1, sizeof(*rq))))
			return MHD_NO;
		*con_cls = rq;
		h->requests++;
		return MHD_YES;
	}
	if (*data_size) {
		if (!rq->too_big && rq->len + *data_size <= HTTP_MAX_BODY) {
			char *p = realloc(rq->body, rq->len + *data_size + 1);
			if (!p)
				return MHD_NO;
			rq->body = p;
			memcpy(rq->body + rq->len, data, *data_size);
			rq->len += *data_size;
			rq->body[rq->len] = '\0';
		} else {
			rq->too_big = true;
		}
		*data_size = 0;
		return MHD_YES;
	}
	return route(h, c, url, method, rq);
}

static void on_completed(void *cls, struct MHD_Connection *c, void **con_cls,
			 enum MHD_RequestTerminationCode toe)
{
	struct http_req *rq = *con_cls;
	const union MHD_ConnectionInfo *ci =
		MHD_get_connection_info(c, MHD_CONNECTION_INFO_HTTP_STATUS);

	(void)cls;
	(void)toe;
	if (ci) {
		struct facetd_http *h = cls;
		h->responses_4xx += ci->http_status >= 400 && ci->http_status < 500;
		h->responses_5xx += ci->http_status >= 500;
	}
	if (rq) {
		free(rq->body);
		free(rq);
	}
	*con_cls = NULL;
}

static void on_connection(void *cls, struct MHD_Connection *c, void **socket_context,
			  enum MHD_ConnectionNotificationCode toe)
{
	struct facetd_http *h = cls;

	(void)c;
	(void)socket_context;
	if (toe == MHD_CONNECTION_NOTIFY_STARTED) {
		h->connections++;
		h->clients++;
	} else if (h->clients > 0) {
		h->clients--;
	}
}

static void mhd_log(void *cls, const char *fmt, va_list ap)
{
	char msg[512];
	size_t n;

	(void)cls;
	vsnprintf(msg, sizeof(msg), fmt, ap);
	n = strlen(msg);
	while (n > 0 && msg[n - 1] == '\n')
		msg[--n] = '\0';
	log_debug("http: %s", msg);
}

/* --- the event loop ---------------------------------------------------------------- */

static void rearm(struct facetd_http *h)
{
	MHD_UNSIGNED_LONG_LONG ms;

	if (MHD_get_timeout(h->mhd, &ms) == MHD_YES) {
		sd_event_source_set_time_relative(h->timer, (uint64_t)ms * 1000ULL);
		sd_event_source_set_enabled(h->timer, SD_EVENT_ONESHOT);
	} else {
		sd_event_source_set_enabled(h->timer, SD_EVENT_OFF);
	}
}

/* A resumed connection waits for the next MHD_run: in external epoll mode
 * nothing on MHD's epoll fd says so. Run it from the loop at once. */
void http_kick(struct facetd_http *h)
{
	sd_event_source_set_time_relative(h->timer, 0);
	sd_event_source_set_enabled(h->timer, SD_EVENT_ONESHOT);
}

static int on_mhd_io(sd_event_source *src, int fd, uint32_t revents, void *user)
{
	struct facetd_http *h = user;

	(void)src;
	(void)fd;
	(void)revents;
	if (MHD_run(h->mhd) == MHD_NO)
		log_debug("http: MHD_run failed");
	rearm(h);
	return 0;
}

static int on_mhd_timer(sd_event_source *src, uint64_t usec, void *user)
{
	struct facetd_http *h = user;

	(void)src;
	(void)usec;
	/* The first run takes resumed connections back, the second serves them. */
	MHD_run(h->mhd);
	MHD_run(h->mhd);
	rearm(h);
	return 0;
}

static int listen_addr(const char *listen, struct sockaddr_storage *ss, bool *v6,
		       struct facet_err *err)
{
	char host[256];
	int port;
	bool loopback;

	memset(ss, 0, sizeof(*ss));
	if (facet_http_listen_parse(listen, host, sizeof(host), &port, &loopback) < 0)
		return facet_err_set(err, -EINVAL, "[http] listen %s: not HOST:PORT", listen);
	*v6 = strchr(host, ':') != NULL;
	if (*v6) {
		struct sockaddr_in6 *a = (struct sockaddr_in6 *)ss;
		a->sin6_family = AF_INET6;
		a->sin6_port = htons((uint16_t)port);
		inet_pton(AF_INET6, host, &a->sin6_addr);
	} else {
		struct sockaddr_in *a = (struct sockaddr_in *)ss;
		a->sin_family = AF_INET;
		a->sin_port = htons((uint16_t)port);
		inet_pton(AF_INET, host, &a->sin_addr);
	}
	return 0;
}

static int start_mhd(struct facetd_http *h, const struct facet_http_cfg *hc, struct facet_err *err)
{
	unsigned flags = MHD_USE_EPOLL | MHD_ALLOW_SUSPEND_RESUME | MHD_USE_ERROR_LOG;
	char *cert = NULL, *key = NULL;
	struct sockaddr_storage ss;
	size_t n;
	bool v6;
	int r;

	if ((r = listen_addr(hc->listen, &ss, &v6, err)) < 0)
		return r;
	if (v6)
		flags |= MHD_USE_IPv6;
	if (hc->tls_cert[0]) {
		if (MHD_is_feature_supported(MHD_FEATURE_TLS) != MHD_YES)
			return facet_err_set(err, -ENOTSUP, "[http] tls_cert: libmicrohttpd was "
					     "built without TLS");
		if ((r = read_small_file(hc->tls_cert, &cert, &n, err)) < 0 ||
		    (r = read_small_file(hc->tls_key, &key, &n, err)) < 0) {
			free(cert);
			return r;
		}
		flags |= MHD_USE_TLS;
	}
	/* MHD copies neither key nor certificate: they live until the stop. */
	h->mhd = MHD_start_daemon(
		flags, 0, NULL, NULL, on_request, h,
		MHD_OPTION_SOCK_ADDR, (struct sockaddr *)&ss,
		MHD_OPTION_CONNECTION_LIMIT, (unsigned)hc->max_connections,
		MHD_OPTION_CONNECTION_TIMEOUT, (unsigned)CONNECTION_TIMEOUT_S,
		MHD_OPTION_CONNECTION_MEMORY_LIMIT, (size_t)CONNECTION_MEMORY,
		MHD_OPTION_LISTEN_BACKLOG_SIZE, 256u,
		MHD_OPTION_NOTIFY_COMPLETED, on_completed, h,
		MHD_OPTION_NOTIFY_CONNECTION, on_connection, h,
		MHD_OPTION_EXTERNAL_LOGGER, mhd_log, h,
		cert ? MHD_OPTION_HTTPS_MEM_CERT : MHD_OPTION_END, cert,
		MHD_OPTION_HTTPS_MEM_KEY, key,
		MHD_OPTION_END);
	if (cert) {
		OPENSSL_cleanse(key, strlen(key));
		free(key);
		free(cert);
	}
	if (!h->mhd)
		return facet_err_set(err, -EADDRNOTAVAIL, "[http] listen %s: cannot serve there "
				     "(address in use or not local?)", hc->listen);
	return 0;
}

int facetd_http_new(sd_event *ev, struct facetd_ctl *ctl, struct facetd_http **out,
		    struct facet_err *err)
{
	const struct facet_http_cfg *hc = &facetd_ctl_config(ctl)->http;
	const union MHD_DaemonInfo *info;
	struct facetd_http *h;
	int r;

	*out = NULL;
	if (!hc->listen[0])
		return 0;
	if (!(h = calloc(1, sizeof(*h))))
		return facet_err_set(err, -ENOMEM, "out of memory");
	h->ev = sd_event_ref(ev);
	h->ctl = ctl;
	h->last_state = -1;
	snprintf(h->web_dir, sizeof(h->web_dir), "%s", hc->web_dir[0] ? hc->web_dir : FACETD_WEB_DIR);
	if ((hc->token_file[0] && (r = load_token(h, hc->token_file, err)) < 0) ||
	    (r = start_mhd(h, hc, err)) < 0)
		goto fail;
	info = MHD_get_daemon_info(h->mhd, MHD_DAEMON_INFO_EPOLL_FD);
	if (!info) {
		r = facet_err_set(err, -EIO, "libmicrohttpd has no epoll fd");
		goto fail;
	}
	if ((r = sd_event_add_io(ev, &h->io, info->epoll_fd, EPOLLIN, on_mhd_io, h)) < 0 ||
	    (r = sd_event_add_time_relative(ev, &h->timer, CLOCK_MONOTONIC, 0, 1, on_mhd_timer, h)) <
		    0) {
		facet_err_set(err, r, "sd-event: %s", strerror(-r));
		goto fail;
	}
	if ((r = http_streams_start(h, err)) < 0)
		goto fail;
	rearm(h);
	log_info("HTTP on %s%s%s", hc->tls_cert[0] ? "https://" : "http://", hc->listen,
		 h->have_token ? " (bearer token required)" : "");
	*out = h;
	return 0;
fail:
	facetd_http_free(h);
	return r;
}

void facetd_http_free(struct facetd_http *h)
{
	if (!h)
		return;
	h->stopping = true;
	http_streams_stop(h);   /* resumes every suspended stream: MHD must not stop with one */
	if (h->mhd) {
		MHD_run(h->mhd);
		MHD_stop_daemon(h->mhd);
	}
	http_streams_free(h);
	sd_event_source_disable_unref(h->io);
	sd_event_source_disable_unref(h->timer);
	sd_event_unref(h->ev);
	free(h);
}
