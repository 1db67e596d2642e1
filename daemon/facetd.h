/* facetd's names shared by its modules. The daemon is layered one way:
 * main.c wires server.c (control socket: connections, framing) and http.c
 * (the HTTP API and page) to commands.c (protocol -> actions), which acts
 * through controller.c (state, timers, the worker); worker.c owns the rig. */
#ifndef FACETD_FACETD_H
#define FACETD_FACETD_H

#define FACETD_VERSION "0.1"
#define FACETD_DEFAULT_CONFIG "/etc/facet/facet.conf"

#endif
