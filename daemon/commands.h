/* The control protocol's commands (docs/protocol.md) on top of the
 * controller: one implementation of each, used by the control socket (one
 * JSON line per request) and by the HTTP API (which builds the same
 * request objects). Every reply is {"ok":true,...} or
 * {"ok":false,"error":"..."}. */
#ifndef FACETD_COMMANDS_H
#define FACETD_COMMANDS_H

#include <stddef.h>
#include <stdint.h>

#include <jansson.h>

#include "daemon/controller.h"

/* Runs one request object {"cmd": ...}. Returns the reply, or NULL with
 * *wait_id set when the reply comes when that measurement ends (measure
 * with wait=true; facetd_result_reply() then). *rc gets 0, or the
 * negative errno of a refusal: -EINVAL (bad request), -ENOENT (no such
 * light), -EBUSY, -ENODEV, -ESHUTDOWN. who names the front end in logs. */
json_t *facetd_command(struct facetd_ctl *ctl, json_t *req, const char *who, uint64_t *wait_id,
		       int *rc);
/* One control-socket line (ctl: struct facetd_ctl *): a facetd_request_fn. */
json_t *facetd_handle_request(void *ctl, const char *line, size_t len, uint64_t *wait_id);

json_t *facetd_status_json(struct facetd_ctl *ctl);
/* {"ok", "id", "result"[, "error"]}: the late reply of measure wait=true. */
json_t *facetd_result_reply(const struct facetd_result *r);
json_t *facetd_error_reply(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
/* {"ok":false,"error":"internal error: cannot build the reply"}; NULL only
 * when out of memory. */
json_t *facetd_internal_error_reply(void);

#endif
