/* The HTTP API and web page ([http], docs/http.md): libmicrohttpd driven
 * by the daemon's event loop — its epoll fd is an sd-event io source and
 * its timeout an sd-event timer, as systemd-journal-remote does — so no
 * HTTP client can block the control socket or a measurement: every socket
 * is non-blocking, streams suspend while they have nothing to send, and
 * the live view's decoding and JPEG encoding run in their own thread. */
#ifndef FACETD_HTTP_H
#define FACETD_HTTP_H

#include <systemd/sd-event.h>

#include "common/err.h"
#include "daemon/controller.h"

struct facetd_http;

/* Starts serving [http] listen of the controller's configuration; *out
 * stays NULL (and 0 is returned) when listen is empty. Reads the token,
 * certificate and key files here: a missing one is an error. */
int facetd_http_new(sd_event *ev, struct facetd_ctl *ctl, struct facetd_http **out,
		    struct facet_err *err);
/* ends every stream and stops serving; accepts NULL. */
void facetd_http_free(struct facetd_http *h);

#endif
