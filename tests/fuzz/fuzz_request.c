/* libFuzzer harness: the control socket's request handler, one line in,
 * one reply out (daemon/commands.c facetd_handle_request on a real worker
 * whose rig is not open, as while facetd starts). Every line must give a
 * reply that serialises, or a wait for a measurement with an id: never
 * silence. daemon/main.c is not linked: the handler needs only the
 * controller. */
#include <errno.h>
#include <stdlib.h>
#include <string.h>

#include <systemd/sd-event.h>

#include "daemon/commands.h"
#include "daemon/controller.h"
#include "tests/fuzz/fuzz.h"

/* A controller that was never started: no rig, as while facetd starts. */
static struct facetd_ctl *fuzz_ctl(void)
{
	static struct facetd_ctl *ctl;
	static sd_event *ev;
	static const char text[] =
		"[camera]\ndriver = replay\ndevice = /nonexistent\nwidth = 4\nheight = 3\n"
		"bit_depth = 12\nexposures_us = 1000\nfx = 10\nfy = 10\ncx = 1.5\ncy = 1\n"
		"f_number = 4\nposition = 0, 0, 300\nlook_at = 0, 0, 0\nup = 0, 1, 0\n"
		"[sample]\nrefractive_index = 1.5\n[acquisition]\nlight_driver = sim\n"
		"[light L1]\nposition = 0, 100, 300\nintensity = 1\n"
		"[light L2]\nposition = 100, 0, 300\nintensity = 1\n"
		"[light L3]\nposition = 0, -100, 300\nintensity = 1\n[fit]\nmin_samples = 3\n";
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	struct facet_err err = { "" };

	if (ctl)
		return ctl;
	if (facet_config_load_string(text, "fuzz.conf", "/", &cfg, &errs) < 0 ||
	    sd_event_new(&ev) < 0 ||
	    facetd_ctl_new(ev, "/nonexistent/fuzz.conf", cfg, &ctl, &err) < 0)
		abort();
	facet_config_errors_free(&errs);
	return ctl;
}

int FUZZ_ENTRY(const uint8_t *data, size_t size)
{
	struct facetd_ctl *ctl = fuzz_ctl();
	uint64_t wait_id = 0;
	const uint8_t *nl = memchr(data, '\n', size);
	json_t *reply;
	char *text;

	if (nl)
		size = (size_t)(nl - data);   /* one line, as the server hands it over */
	if (size == 0 || size > 65536)
		return 0;
	reply = facetd_handle_request(ctl, (const char *)data, size, &wait_id);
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
