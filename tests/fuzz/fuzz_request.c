/* libFuzzer harness: the control socket's request handler, one line in,
 * one reply out (daemon/commands.c facetd_handle_request on a real worker
 * whose rig is not open, as while facetd starts). Every line must give a
 * reply that serialises, or a wait for a measurement with an id: never
 * silence (issue 14, D1). daemon/main.c is not linked: its two functions
 * the handler calls are given below. */
#include <errno.h>
#include <stdlib.h>
#include <string.h>

#include "daemon/facetd.h"
#include "tests/fuzz/fuzz.h"

/* daemon/main.c's lights switch without the auto-off timer. */
int facetd_lights_set(struct facetd *d, int index, struct facet_err *err)
{
	return facetd_worker_light(d->worker, index, err);
}

/* daemon/main.c's reload, reduced to its failure reply: a list of errors. */
int facetd_reload(struct facetd *d, json_t **errors_out)
{
	(void)d;
	*errors_out = json_pack("[s]", "fuzz.conf:1: reload is not part of this harness");
	return -EINVAL;
}

static struct facetd *fuzz_daemon(void)
{
	static struct facetd d;
	static const char text[] =
		"[camera]\ndriver = replay\ndevice = /nonexistent\nwidth = 4\nheight = 3\n"
		"bit_depth = 12\nexposures_us = 1000\nfx = 10\nfy = 10\ncx = 1.5\ncy = 1\n"
		"f_number = 4\nposition = 0, 0, 300\nlook_at = 0, 0, 0\nup = 0, 1, 0\n"
		"[sample]\nrefractive_index = 1.5\n[acquisition]\nlight_driver = sim\n"
		"[light L1]\nposition = 0, 100, 300\nintensity = 1\n"
		"[light L2]\nposition = 100, 0, 300\nintensity = 1\n"
		"[light L3]\nposition = 0, -100, 300\nintensity = 1\n[fit]\nmin_samples = 3\n";
	struct facet_config_errors errs = { 0 };
	struct facet_err err = { "" };

	if (d.cfg)
		return &d;
	if (facet_config_load_string(text, "fuzz.conf", "/", &d.cfg, &errs) < 0 ||
	    facetd_worker_new(&d.worker, &err) < 0 || sd_event_new(&d.ev) < 0 ||
	    sd_event_add_time_relative(d.ev, &d.lights_timer, CLOCK_MONOTONIC, 1000000, 0, NULL,
				       NULL) < 0)
		abort();
	facet_config_errors_free(&errs);
	sd_event_source_set_enabled(d.lights_timer, SD_EVENT_OFF);
	snprintf(d.config_path, sizeof(d.config_path), "/etc/facet/fuzz.conf");
	return &d;
}

int FUZZ_ENTRY(const uint8_t *data, size_t size)
{
	struct facetd *d = fuzz_daemon();
	uint64_t wait_id = 0;
	const uint8_t *nl = memchr(data, '\n', size);
	json_t *reply;
	char *text;

	if (nl)
		size = (size_t)(nl - data);   /* one line, as the server hands it over */
	if (size == 0 || size > 65536)
		return 0;
	reply = facetd_handle_request(d, (const char *)data, size, &wait_id);
	if (!reply) {
		if (wait_id == 0)
			abort();   /* silence: no reply and nothing to wait for */
		return 0;
	}
	text = json_dumps(reply, JSON_COMPACT | JSON_ENSURE_ASCII);
	if (!text)
		abort();   /* a reply the server could not send */
	free(text);
	json_decref(reply);
	return 0;
}
