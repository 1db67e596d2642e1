/* facetd's MQTT publisher (see mqtt.h). */
#include "daemon/mqtt.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <time.h>
#include <unistd.h>

#include <mosquitto.h>

#include "common/clock.h"
#include "daemon/log.h"

#define KEEPALIVE_S 30
#define BACKOFF_MAX_S 10
#define STATE_MIN_INTERVAL_USEC 500000
#define OFFLINE "{\"state\":\"offline\"}"

struct qmsg {
	char *payload;
	size_t len;
};

struct facetd_mqtt {
	sd_event *ev;
	struct mosquitto *mosq;
	sd_event_source *io, *timer;
	int io_fd;
	char url[FACET_PATH_MAX], host[256];
	int port;
	char topic_state[320], topic_meas[320];
	bool connected, ever_connected, loss_logged;
	bool down;                         /* lost: reconnect at retry_at_usec */
	unsigned backoff_s;
	uint64_t retry_at_usec, connect_usec;   /* CLOCK_MONOTONIC */
	int offline_mid;
	bool offline_acked;
	/* Measurement messages, oldest at head; q[head] is in flight when inflight. */
	struct qmsg *q;
	size_t cap, head, n;
	bool inflight;
	int inflight_mid;
	uint64_t sent, dropped, reconnects;
	/* Latest state: published when it changes and on every (re)connect. */
	char *state, *state_key;
	uint64_t state_usec;
	bool state_dirty;
};

static void update_io(struct facetd_mqtt *m);

/* ---- the queue --------------------------------------------------------- */

static void queue_pop(struct facetd_mqtt *m)
{
	free(m->q[m->head].payload);
	m->head = (m->head + 1) % m->cap;
	m->n--;
}

/* Sends the oldest queued message when connected and nothing is in flight:
 * one at a time keeps the order and makes "sent" mean acknowledged. */
static void pump(struct facetd_mqtt *m)
{
	struct qmsg *q;
	int rc;

	if (!m->connected || m->inflight || m->n == 0)
		return;
	q = &m->q[m->head];
	rc = mosquitto_publish(m->mosq, &m->inflight_mid, m->topic_meas, (int)q->len, q->payload, 1,
			       false);
	if (rc == MOSQ_ERR_SUCCESS)
		m->inflight = true;
	else
		log_debug("mqtt: publish: %s", mosquitto_strerror(rc));
}

void facetd_mqtt_measurement(struct facetd_mqtt *m, json_t *msg)
{
	char *text;

	if (!m || !msg)
		return;
	text = json_dumps(msg, JSON_COMPACT | JSON_REAL_PRECISION(10));
	if (!text)
		return;
	if (m->n == m->cap) {
		/* Full: the oldest message that is not in flight goes. */
		size_t victim = m->inflight && m->n > 1 ? (m->head + 1) % m->cap : m->head;
		if (m->inflight && m->n == 1) {
			free(text);
			m->dropped++;
			return;
		}
		free(m->q[victim].payload);
		if (victim != m->head)
			m->q[victim] = m->q[m->head];
		m->head = (m->head + 1) % m->cap;
		m->n--;
		m->dropped++;
		if (m->dropped == 1 || m->dropped % 100 == 0)
			log_warn("mqtt: queue full (%zu): %llu measurement message%s dropped so far", m->cap,
				 (unsigned long long)m->dropped, m->dropped == 1 ? "" : "s");
	}
	m->q[(m->head + m->n) % m->cap] = (struct qmsg){ text, strlen(text) };
	m->n++;
	pump(m);
	update_io(m);
}

/* ---- state ------------------------------------------------------------- */

static void publish_state(struct facetd_mqtt *m)
{
	if (!m->connected || !m->state)
		return;
	if (mosquitto_publish(m->mosq, NULL, m->topic_state, (int)strlen(m->state), m->state, 1,
			      true) == MOSQ_ERR_SUCCESS) {
		m->state_dirty = false;
		m->state_usec = facet_mono_us();
	}
}

static json_t *state_json(const struct facetd_snapshot *s)
{
	json_t *o = json_pack("{s:s, s:f}", "state", facetd_state_name(s->state), "progress",
			      s->progress);

	if (s->current_id)
		json_object_set_new(o, "measurement",
				    json_pack("{s:I, s:s, s:s}", "id", (json_int_t)s->current_id,
					      "sample", s->current_sample, "stage", s->stage));
	else
		json_object_set_new(o, "measurement", json_null());
	if (s->last.id)
		json_object_set_new(o, "last",
				    json_pack("{s:I, s:s, s:s}", "id", (json_int_t)s->last.id, "sample",
					      s->last.sample, "state",
					      s->last.ok ? "done" : s->last.aborted ? "aborted" : "failed"));
	if (s->state == FACETD_FAULT)
		json_object_set_new(o, "fault", json_string(s->fault));
	return o;
}

void facetd_mqtt_state(struct facetd_mqtt *m, const struct facetd_snapshot *s)
{
	char key[128], *text;
	bool progress_only;
	json_t *o;

	if (!m)
		return;
	o = state_json(s);
	text = json_dumps(o, JSON_COMPACT | JSON_REAL_PRECISION(6));
	json_decref(o);
	if (!text || (m->state && !strcmp(text, m->state))) {
		free(text);
		return;
	}
	/* A change of anything but progress is published at once; progress
	 * alone at most twice a second (the timer sends what is left). */
	snprintf(key, sizeof(key), "%d %llu %s %llu", (int)s->state,
		 (unsigned long long)s->current_id, s->stage, (unsigned long long)s->last.id);
	progress_only = m->state_key && !strcmp(key, m->state_key);
	free(m->state);
	m->state = text;
	free(m->state_key);
	m->state_key = strdup(key);
	m->state_dirty = true;
	if (!progress_only || facet_mono_us() - m->state_usec >= STATE_MIN_INTERVAL_USEC) {
		publish_state(m);
		update_io(m);
	}
}

/* ---- connection ---------------------------------------------------------- */

static void lost(struct facetd_mqtt *m, const char *why)
{
	sd_event_source_disable_unref(m->io);
	m->io = NULL;
	m->io_fd = -1;
	if (m->connected || !m->loss_logged)
		log_warn("mqtt: %s: %s; measurement messages are queued (retrying)", m->url, why);
	m->loss_logged = true;
	m->down = true;
	m->connected = false;
	m->inflight = false;    /* sent again after the reconnect */
	m->backoff_s = m->backoff_s ? m->backoff_s * 2 : 1;
	if (m->backoff_s > BACKOFF_MAX_S)
		m->backoff_s = BACKOFF_MAX_S;
	m->retry_at_usec = facet_mono_us() + (uint64_t)m->backoff_s * 1000000ULL;
}

static void on_connect(struct mosquitto *mosq, void *user, int rc)
{
	struct facetd_mqtt *m = user;

	(void)mosq;
	if (rc != 0) {
		lost(m, mosquitto_connack_string(rc));
		return;
	}
	log_info("mqtt: connected to %s (topic %s)", m->url, m->topic_meas);
	if (m->ever_connected)
		m->reconnects++;
	m->ever_connected = true;
	m->connected = true;
	m->down = false;
	m->loss_logged = false;
	m->backoff_s = 0;
	publish_state(m);
	pump(m);
}

static void on_disconnect(struct mosquitto *mosq, void *user, int rc)
{
	struct facetd_mqtt *m = user;

	(void)mosq;
	(void)rc;
	m->connected = false;
	m->inflight = false;
}

static void on_publish(struct mosquitto *mosq, void *user, int mid)
{
	struct facetd_mqtt *m = user;

	(void)mosq;
	if (mid == m->offline_mid)
		m->offline_acked = true;
	else if (m->inflight && mid == m->inflight_mid) {
		m->inflight = false;
		queue_pop(m);
		m->sent++;
		pump(m);
	}
}

static int on_io(sd_event_source *src, int fd, uint32_t revents, void *user)
{
	struct facetd_mqtt *m = user;
	int rc = MOSQ_ERR_SUCCESS;

	(void)src;
	(void)fd;
	if (revents & (EPOLLIN | EPOLLHUP | EPOLLERR))
		rc = mosquitto_loop_read(m->mosq, 1);
	if (rc == MOSQ_ERR_SUCCESS && (revents & EPOLLOUT))
		rc = mosquitto_loop_write(m->mosq, 1);
	if (rc != MOSQ_ERR_SUCCESS || mosquitto_socket(m->mosq) < 0)
		lost(m, rc == MOSQ_ERR_ERRNO ? strerror(errno) : mosquitto_strerror(rc));
	else
		update_io(m);
	return 0;
}

/* The io source follows libmosquitto's socket and its wish to write. */
static void update_io(struct facetd_mqtt *m)
{
	int fd = mosquitto_socket(m->mosq);
	uint32_t events = EPOLLIN | (mosquitto_want_write(m->mosq) ? EPOLLOUT : 0);

	if (fd != m->io_fd) {
		sd_event_source_disable_unref(m->io);
		m->io = NULL;
		m->io_fd = -1;
		if (fd < 0)
			return;
		if (sd_event_add_io(m->ev, &m->io, fd, events, on_io, m) < 0) {
			log_err("mqtt: cannot watch the broker socket");
			return;
		}
		m->io_fd = fd;
		return;
	}
	if (m->io)
		sd_event_source_set_io_events(m->io, events);
}

/* The first connect sets host and port; later ones reuse them (and close
 * whatever socket is left). */
static void try_connect(struct facetd_mqtt *m, bool first)
{
	int rc = first ? mosquitto_connect_async(m->mosq, m->host, m->port, KEEPALIVE_S)
		       : mosquitto_reconnect_async(m->mosq);

	m->down = false;
	m->connect_usec = facet_mono_us();
	if (rc != MOSQ_ERR_SUCCESS) {
		lost(m, rc == MOSQ_ERR_ERRNO ? strerror(errno) : mosquitto_strerror(rc));
		return;
	}
	update_io(m);
}

/* Once a second: keepalive and timeouts (loop_misc), reconnects. */
static int on_timer(sd_event_source *src, uint64_t usec, void *user)
{
	struct facetd_mqtt *m = user;

	if (m->down) {
		if (facet_mono_us() >= m->retry_at_usec)
			try_connect(m, false);
	} else if (!m->connected && facet_mono_us() - m->connect_usec > 10000000ULL) {
		lost(m, "no answer to CONNECT within 10 s");
	} else if (mosquitto_loop_misc(m->mosq) != MOSQ_ERR_SUCCESS || mosquitto_socket(m->mosq) < 0) {
		lost(m, "connection lost");
	} else {
		if (m->state_dirty)
			publish_state(m);
		update_io(m);
	}
	sd_event_source_set_time(src, usec + 1000000ULL);
	return 0;
}

/* ---- setup --------------------------------------------------------------- */

static int read_password(const char *path, char *pw, size_t len)
{
	FILE *f = fopen(path, "re");
	int r = 0;

	if (!f)
		return -errno;
	if (!fgets(pw, (int)len, f))
		r = -EINVAL;
	fclose(f);
	pw[strcspn(pw, "\r\n")] = '\0';
	return r;
}

static int configure(struct facetd_mqtt *m, const struct facet_mqtt_cfg *c, bool tls)
{
	char pw[512] = "";
	int r;

	mosquitto_int_option(m->mosq, MOSQ_OPT_PROTOCOL_VERSION, MQTT_PROTOCOL_V311);
	if (mosquitto_will_set(m->mosq, m->topic_state, (int)strlen(OFFLINE), OFFLINE, 1, true))
		return -EINVAL;
	if (c->password_file[0] && (r = read_password(c->password_file, pw, sizeof(pw))) < 0) {
		log_err("mqtt: %s: cannot read the password: %s", c->password_file, strerror(-r));
		return r;
	}
	if ((c->username[0] || pw[0]) &&
	    mosquitto_username_pw_set(m->mosq, c->username[0] ? c->username : NULL,
				      pw[0] ? pw : NULL) != MOSQ_ERR_SUCCESS)
		return -EINVAL;
	memset(pw, 0, sizeof(pw));
	if (!tls)
		return 0;
	if (!c->ca_file[0])
		return mosquitto_int_option(m->mosq, MOSQ_OPT_TLS_USE_OS_CERTS, 1) ? -EINVAL : 0;
	if (mosquitto_tls_set(m->mosq, c->ca_file, NULL, NULL, NULL, NULL) != MOSQ_ERR_SUCCESS) {
		log_err("mqtt: %s: cannot use these CA certificates", c->ca_file);
		return -EINVAL;
	}
	return 0;
}

static int set_topics(struct facetd_mqtt *m, const struct facet_mqtt_cfg *c)
{
	char host[256] = "localhost", base[300];

	gethostname(host, sizeof(host) - 1);
	if (c->topic[0])
		snprintf(base, sizeof(base), "%s", c->topic);
	else
		snprintf(base, sizeof(base), "facet/%s", host);
	base[strcspn(base, "#+")] = '\0';   /* wildcards are not for publishing */
	while (base[0] && base[strlen(base) - 1] == '/')
		base[strlen(base) - 1] = '\0';
	snprintf(m->topic_state, sizeof(m->topic_state), "%s/state", base);
	snprintf(m->topic_meas, sizeof(m->topic_meas), "%s/measurements", base);
	return 0;
}

int facetd_mqtt_new(sd_event *ev, const struct facet_config *cfg, struct facetd_mqtt **out)
{
	const struct facet_mqtt_cfg *c = &cfg->mqtt;
	struct facetd_mqtt *m;
	char id[64], host[64] = "facet";
	bool tls;
	int r;

	*out = NULL;
	if (!c->broker[0])
		return 0;
	m = calloc(1, sizeof(*m));
	if (!m)
		return -ENOMEM;
	m->ev = ev;
	m->io_fd = -1;
	m->offline_mid = -1;
	m->cap = (size_t)(c->queue > 0 ? c->queue : 1000);
	snprintf(m->url, sizeof(m->url), "%s", c->broker);
	if (facet_mqtt_url_parse(c->broker, &tls, m->host, sizeof(m->host), &m->port) < 0 ||
	    !(m->q = calloc(m->cap, sizeof(*m->q)))) {
		facetd_mqtt_free(m);
		return -EINVAL;
	}
	set_topics(m, c);
	mosquitto_lib_init();
	gethostname(host, sizeof(host) - 1);
	snprintf(id, sizeof(id), "facetd-%.40s-%d", host, (int)getpid());
	m->mosq = mosquitto_new(id, true, m);
	if (!m->mosq || (r = configure(m, c, tls)) < 0 ||
	    sd_event_add_time_relative(ev, &m->timer, CLOCK_MONOTONIC, 1000000, 100000, on_timer,
				       m) < 0) {
		facetd_mqtt_free(m);
		return -EINVAL;
	}
	sd_event_source_set_enabled(m->timer, SD_EVENT_ON);
	mosquitto_connect_callback_set(m->mosq, on_connect);
	mosquitto_disconnect_callback_set(m->mosq, on_disconnect);
	mosquitto_publish_callback_set(m->mosq, on_publish);
	try_connect(m, true);
	*out = m;
	return 0;
}

/* Shutdown only: a bounded blocking wait for the broker to take the
 * retained "offline" state (the last will covers every other exit). */
static void flush_offline(struct facetd_mqtt *m)
{
	uint64_t until = facet_mono_us() + 1000000ULL;

	if (!m->connected)
		return;
	m->offline_acked = false;
	if (mosquitto_publish(m->mosq, &m->offline_mid, m->topic_state, (int)strlen(OFFLINE), OFFLINE,
			      1, true) != MOSQ_ERR_SUCCESS)
		return;
	while (!m->offline_acked && m->connected && facet_mono_us() < until)
		if (mosquitto_loop(m->mosq, 100, 1) != MOSQ_ERR_SUCCESS)
			break;
	mosquitto_disconnect(m->mosq);
	mosquitto_loop(m->mosq, 100, 1);
}

void facetd_mqtt_free(struct facetd_mqtt *m)
{
	if (!m)
		return;
	if (m->mosq) {
		flush_offline(m);
		mosquitto_destroy(m->mosq);
		mosquitto_lib_cleanup();
	}
	sd_event_source_disable_unref(m->io);
	sd_event_source_disable_unref(m->timer);
	while (m->q && m->n)
		queue_pop(m);
	free(m->q);
	free(m->state);
	free(m->state_key);
	free(m);
}

json_t *facetd_mqtt_status_json(const struct facetd_mqtt *m)
{
	if (!m)
		return json_null();
	return json_pack("{s:s, s:b, s:I, s:I, s:I, s:I}", "broker", m->url, "connected",
			 m->connected, "queued", (json_int_t)m->n, "sent", (json_int_t)m->sent,
			 "dropped", (json_int_t)m->dropped, "reconnects", (json_int_t)m->reconnects);
}
