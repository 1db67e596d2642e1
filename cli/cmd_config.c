/* facet config --dump | --check [-c FILE]: the configuration as facet
 * reads it (SPEC §4, docs/config.md). */
#include <errno.h>
#include <stdio.h>
#include <string.h>

#include "cli/commands.h"
#include "config/config.h"

#define DEFAULT_CONFIG "/etc/facet/facet.conf"

static void config_usage(FILE *f)
{
	fprintf(f, "usage: facet config --dump [-c FILE]   print the effective configuration, defaults included\n"
		   "       facet config --check [-c FILE]  print every error, or 'configuration OK'\n"
		   "FILE defaults to " DEFAULT_CONFIG "\n");
}

enum config_action { ACT_NONE, ACT_DUMP, ACT_CHECK };

static int parse_args(int argc, char **argv, enum config_action *act, const char **path)
{
	for (int i = 1; i < argc; i++) {
		const char *a = argv[i];
		enum config_action want = ACT_NONE;
		if (!strcmp(a, "--dump"))
			want = ACT_DUMP;
		else if (!strcmp(a, "--check"))
			want = ACT_CHECK;
		else if (!strcmp(a, "-c") || !strcmp(a, "--config")) {
			if (++i >= argc) {
				fprintf(stderr, "facet config: %s needs a file name\n", a);
				return 2;
			}
			*path = argv[i];
			continue;
		} else if (!strcmp(a, "-h") || !strcmp(a, "--help")) {
			config_usage(stdout);
			return 0;
		} else {
			fprintf(stderr, "facet config: unknown argument '%s' (try 'facet config --help')\n", a);
			return 2;
		}
		if (*act != ACT_NONE && *act != want) {
			fprintf(stderr, "facet config: give one of --dump and --check\n");
			return 2;
		}
		*act = want;
	}
	if (*act == ACT_NONE) {
		config_usage(stderr);
		return 2;
	}
	return -1;
}

int facet_cmd_config(int argc, char **argv)
{
	enum config_action act = ACT_NONE;
	const char *path = DEFAULT_CONFIG;
	struct facet_config_errors errs = { 0 };
	struct facet_config *cfg = NULL;
	int r = parse_args(argc, argv, &act, &path);

	if (r >= 0)
		return r;
	r = facet_config_load(path, &cfg, &errs);
	if (r < 0) {
		facet_config_errors_print(&errs, stderr);
		if (!errs.n)
			fprintf(stderr, "facet config: %s: %s\n", path, strerror(-r));
		facet_config_errors_free(&errs);
		return 1;
	}
	if (act == ACT_CHECK) {
		printf("configuration OK\n");
	} else {
		r = facet_config_dump(cfg, stdout);
		if (r < 0)
			fprintf(stderr, "facet config: cannot write the configuration: %s\n", strerror(-r));
	}
	facet_config_free(cfg);
	return r < 0 ? 1 : 0;
}
