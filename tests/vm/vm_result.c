/* Guest program for the VM tier: checks the mechanics of what a whole
 * measurement wrote (SPEC §5, §6), not its roughness (vivid's test pattern
 * is no surface):
 *
 *   vm_result frameset DIR LIGHTS N_EXPOSURES FRAMES_PER_EXPOSURE
 *   vm_result result   DIR LIGHTS N_EXPOSURES FRAMES_PER_EXPOSURE
 *     LIGHTS  light ids in configured order, e.g. N,E,S,W
 *
 * frameset: frameset.json has the format, the dark frames first (all LEDs
 * off), then each light's frames in the configured order and as many as
 * the bracket needs, every file present. result: report.json's format and
 * counts, its acquisition counters consistent with the frame set (kept =
 * frames written, captured >= kept), the maps present, and DIR/frames
 * checked as a frame set. Prints "RESULT ok ..." or "RESULT FAIL ...". */
#include <jansson.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "common/parse.h"

#define MAX_IDS 64

static int fails;

static void bad(const char *what, const char *detail)
{
	printf("RESULT FAIL %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
	fails++;
}

static const char *jstr(const json_t *o, const char *k)
{
	const char *s = json_string_value(json_object_get(o, k));

	return s ? s : "";
}

static int split_ids(char *s, char **ids)
{
	char *save = NULL, *tok;
	int n = 0;

	for (tok = strtok_r(s, ",", &save); tok && n < MAX_IDS; tok = strtok_r(NULL, ",", &save))
		ids[n++] = tok;
	return n;
}

static json_t *load(const char *dir, const char *name)
{
	char path[4096];
	json_error_t e;
	json_t *j;

	snprintf(path, sizeof(path), "%s/%s", dir, name);
	j = json_load_file(path, 0, &e);
	if (!j) {
		printf("RESULT FAIL %s: %s (line %d)\n", path, e.text, e.line);
		fails++;
	}
	return j;
}

/* Returns the number of frames, or -1. */
static long check_frameset(const char *dir, char **ids, int n_ids, long per_light)
{
	json_t *m = load(dir, "frameset.json"), *frames;
	long n, i, expect = per_light * (n_ids + 1);

	if (!m)
		return -1;
	frames = json_object_get(m, "frames");
	if (strcmp(jstr(m, "format"), "facet-frameset/1"))
		bad("frameset.json", "format is not facet-frameset/1");
	n = json_is_array(frames) ? (long)json_array_size(frames) : -1;
	printf("RESULT frameset %ld frames (expected %ld: %ld dark + %ld per light x %d)\n", n, expect,
	       per_light, per_light, n_ids);
	if (n != expect)
		bad("frameset.json", "wrong number of frames");
	for (i = 0; i < n && fails == 0; i++) {
		json_t *f = json_array_get(frames, (size_t)i);
		json_t *light = json_object_get(f, "light");
		const char *file = json_string_value(json_object_get(f, "file"));
		int want = (int)(i / per_light) - 1;
		char path[4096];

		snprintf(path, sizeof(path), "%s/%s", dir, file ? file : "");
		if (!file || access(path, R_OK) != 0)
			bad("frame file missing", file ? path : "(no file key)");
		else if (want < 0 && !json_is_null(light))
			bad("frameset.json", "a lit frame among the leading dark frames");
		else if (want >= 0 && (!json_is_string(light) ||
				       strcmp(json_string_value(light), ids[want])))
			printf("RESULT FAIL frame %ld: light %s, expected %s (configured order)\n", i,
			       json_is_string(light) ? json_string_value(light) : "null", ids[want]),
				fails++;
	}
	json_decref(m);
	return fails ? -1 : n;
}

static json_int_t jint(const json_t *o, const char *k)
{
	return json_integer_value(json_object_get(o, k));
}

static void check_result(const char *dir, char **ids, int n_ids, long per_light)
{
	static const char *maps[] = { "sigma_alpha.tiff", "sigma_alpha_err.tiff", "k_d.tiff",
				      "k_s.tiff", "residual.tiff", "preview.png" };
	char frames_dir[4096], path[4096];
	json_t *r = load(dir, "report.json"), *acq, *counts;
	long n_frames;
	size_t i;

	if (!r)
		return;
	if (strcmp(jstr(r, "format"), "facet-report/1"))
		bad("report.json", "format is not facet-report/1");
	counts = json_object_get(r, "counts");
	acq = json_object_get(r, "acquisition");
	printf("RESULT report: pixels %lld fitted %lld; acquisition captured %lld kept %lld dropped "
	       "%lld stale_rejected %lld timeouts %lld retried %lld\n",
	       (long long)jint(counts, "pixels"), (long long)jint(counts, "fitted"),
	       (long long)jint(acq, "captured"), (long long)jint(acq, "kept"),
	       (long long)jint(acq, "dropped"), (long long)jint(acq, "stale_rejected"),
	       (long long)jint(acq, "timeouts"), (long long)jint(acq, "retried"));
	if (jint(counts, "pixels") <= 0)
		bad("report.json", "counts.pixels is not positive");
	for (i = 0; i < sizeof(maps) / sizeof(maps[0]); i++) {
		snprintf(path, sizeof(path), "%s/%s", dir, maps[i]);
		if (access(path, R_OK) != 0)
			bad("output missing", path);
	}
	snprintf(frames_dir, sizeof(frames_dir), "%s/frames", dir);
	n_frames = check_frameset(frames_dir, ids, n_ids, per_light);
	if (!json_is_object(acq))
		bad("report.json", "no acquisition counters");
	else if (n_frames >= 0 && (jint(acq, "kept") != n_frames || jint(acq, "captured") < n_frames))
		bad("report.json", "acquisition counters disagree with the frame set");
	json_decref(r);
}

int main(int argc, char **argv)
{
	char *ids[MAX_IDS];
	long n_exp, fpe;
	int n_ids;

	if (argc != 6 || facet_parse_long(argv[4], &n_exp) < 0 || facet_parse_long(argv[5], &fpe) < 0 ||
	    n_exp < 1 || fpe < 1 || (n_ids = split_ids(argv[3], ids)) < 1) {
		fprintf(stderr, "usage: vm_result frameset|result DIR LIGHTS N_EXPOSURES FRAMES_PER_EXPOSURE\n");
		return 2;
	}
	if (!strcmp(argv[1], "frameset"))
		check_frameset(argv[2], ids, n_ids, n_exp * fpe);
	else if (!strcmp(argv[1], "result"))
		check_result(argv[2], ids, n_ids, n_exp * fpe);
	else
		return 2;
	if (fails)
		return 1;
	printf("RESULT ok %s %s\n", argv[1], argv[2]);
	return 0;
}
