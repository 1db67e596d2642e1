/* facetd's MQTT publisher (SPEC §10, docs/fleet.md), on libmosquitto
 * driven by the daemon's sd-event loop: mosquitto_socket() is an io
 * source, loop_read/loop_write run when it is ready and loop_misc on a
 * timer, so nothing here ever blocks the loop or the measurement.
 *   TOPIC/state         retained JSON on every change; the broker's last
 *                       will sets {"state": "offline"}
 *   TOPIC/measurements  QoS 1, one JSON message per finished measurement
 * Measurement messages wait in a bounded queue while the broker is away
 * and are sent, oldest first, once it is back; the oldest are dropped
 * (and counted) when the queue is full. Delivery is at least once: a
 * message in flight when the connection drops is sent again (its "id"
 * tells duplicates apart). Event-loop thread only. */
#ifndef FACETD_MQTT_H
#define FACETD_MQTT_H

#include <jansson.h>
#include <systemd/sd-event.h>

#include "config/config.h"
#include "daemon/worker.h"

struct facetd_mqtt;

/* Starts connecting to [mqtt] broker. *out = NULL (and 0) when no broker
 * is configured; a broker that is down is not an error (it is retried). */
int facetd_mqtt_new(sd_event *ev, const struct facet_config *cfg, struct facetd_mqtt **out);

/* Publishes {"state": "offline"} (retained), disconnects and frees,
 * waiting at most about a second for the broker. Accepts NULL. */
void facetd_mqtt_free(struct facetd_mqtt *m);

/* The daemon's state as of snapshot s: published (retained) when it
 * differs from the last one; progress at most twice a second. */
void facetd_mqtt_state(struct facetd_mqtt *m, const struct facetd_snapshot *s);

/* Queues msg (a reference is taken) for TOPIC/measurements. */
void facetd_mqtt_measurement(struct facetd_mqtt *m, json_t *msg);

/* {"connected", "queued", "sent", "dropped", "reconnects"}, or null
 * without MQTT: for status and /metrics. */
json_t *facetd_mqtt_status_json(const struct facetd_mqtt *m);

#endif
