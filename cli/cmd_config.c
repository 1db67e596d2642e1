/* facet config --dump | --check [-c FILE]: the configuration as facet
 * reads it (SPEC §4, docs/config.md). */
#include <errno.h>
#include <stdio.h>
#include <string.h>

#include "cli/args.h"
#include "cli/commands.h"
#include "config/config.h"

enum config_action { ACT_NONE, ACT_DUMP, ACT_CHECK };

static const struct facet_opt config_opts[] = {
	{ "config", 'c', "FILE", "configuration file (default " FACET_DEFAULT_CONFIG ")" },
	{ "dump", 'd', NULL, "print the effective configuration, every default filled in" },
	{ "check", 'k', NULL, "print every error as FILE:LINE: key: reason, or 'configuration OK'" },
	{ 0 },
};

static const struct facet_cmd config_cmd = {
	.name = "config",
	.synopsis = "--dump|--check [-c FILE] [--json]",
	.summary = "Show the configuration as facet and facetd read it, or check it.",
	.opts = config_opts,
	.details = "With --json, --check prints {\"ok\":true} or the error object with an \"errors\"\n"
		   "array; --dump stays the configuration text.\n",
	.flags = FACET_ARGS_JSON,
};

struct config_args {
	enum config_action act;
	const char *path;
};

static int on_opt(void *ctx, const struct facet_opt *o, const char *arg)
{
	struct config_args *a = ctx;
	enum config_action want = o->key == 'd' ? ACT_DUMP : ACT_CHECK;

	if (o->key == 'c') {
		a->path = arg;
		return 0;
	}
	if (o->key != 'd' && o->key != 'k')
		return facet_args_bad_option(o);
	if (a->act != ACT_NONE && a->act != want)
		return facet_usage_error("give one of --dump and --check");
	a->act = want;
	return 0;
}

/* Errors exactly as SPEC section 4 has them ("FILE:LINE: key: reason", one
 * a line, unprefixed, the same as facetd --check-config). */
static int load(const char *path, struct facet_config **cfg)
{
	struct facet_config_errors errs = { 0 };
	int r = facet_config_load(path, cfg, &errs);
	json_t *list;

	if (r < 0) {
		facet_config_errors_print(&errs, stderr);
		if (!errs.n)
			fprintf(stderr, "%s: %s\n", path, strerror(-r));
		if (facet_json()) {
			list = json_array();
			for (size_t i = 0; i < errs.n; i++)
				json_array_append_new(list, json_string(errs.lines[i]));
			json_t *o = json_pack("{s:b, s:s, s:i, s:o}", "ok", 0, "error",
					      errs.n ? errs.lines[0] : strerror(-r), "exit",
					      FACET_EXIT_FAILURE, "errors", list);
			facet_json_print(o);
			json_decref(o);
		}
	}
	facet_config_errors_free(&errs);
	return r;
}

int facet_cmd_config(int argc, char **argv)
{
	struct config_args a = { ACT_NONE, FACET_DEFAULT_CONFIG };
	struct facet_config *cfg = NULL;
	int next, r = facet_args_parse(&config_cmd, argc, argv, on_opt, &a, &next);

	if (r != FACET_ARGS_CONTINUE)
		return r;
	if (next < argc)
		return facet_usage_error("unexpected argument '%s'", argv[next]);
	if (a.act == ACT_NONE)
		return facet_usage_error("give --dump or --check");
	if (load(a.path, &cfg) < 0)
		return FACET_EXIT_FAILURE;
	if (a.act == ACT_CHECK) {
		if (facet_json()) {
			json_t *o = json_pack("{s:b, s:s}", "ok", 1, "config", cfg->path);
			facet_json_print(o);
			json_decref(o);
		} else {
			printf("configuration OK\n");
		}
	} else {
		r = facet_config_dump(cfg, stdout);
		if (r < 0) {
			facet_config_free(cfg);
			return facet_fail(FACET_EXIT_FAILURE, "cannot write the configuration: %s",
					  strerror(-r));
		}
	}
	facet_config_free(cfg);
	return FACET_EXIT_OK;
}
