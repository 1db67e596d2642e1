/* facet: the command-line tool (SPEC §7). This file only dispatches; each
 * subcommand lives in cli/cmd_*.c and parses its options with the shared
 * layer of cli/args.h. */
#include <stdio.h>
#include <string.h>

#include "cli/args.h"
#include "cli/commands.h"
#include "common/hugemem.h"

struct subcommand {
	const char *name;
	int (*run)(int argc, char **argv);
	const char *synopsis;
	const char *summary;
};

static const struct subcommand subcommands[] = {
	{ "eval", facet_cmd_eval, "[--sigma-deg S] [--kd X] [--ks Y] [--eta-n N] [--eta-k K] < GEOMETRY",
	  "evaluate the reflectance model on geometries read from stdin" },
	{ "render", facet_cmd_render, "-c FILE -o DIR [--sigma-deg S | --sigma-map TIFF | ...]",
	  "synthesise the frame set a bench would record" },
	{ "fit", facet_cmd_fit, "-i FRAMESET -o OUTDIR [-c FILE]",
	  "fit a recorded or rendered frame set: report, maps, preview" },
	{ "record", facet_cmd_record, "-c FILE -o DIR [--fit]",
	  "record a frame set without the daemon (and fit it)" },
	{ "measure", facet_cmd_measure, "[--sample ID] [--no-wait]",
	  "ask facetd for a measurement and follow its progress" },
	{ "status", facet_cmd_status, "", "show facetd's state, the running and the last measurement" },
	{ "abort", facet_cmd_abort, "", "stop facetd's running measurement" },
	{ "lights", facet_cmd_lights, "[NAME|off]", "show or switch an alignment light" },
	{ "reload", facet_cmd_reload, "", "make facetd re-read its configuration" },
	{ "calibrate", facet_cmd_calibrate, "camera|pose|lights|intensity ...",
	  "bench calibration: intrinsics, pose, LED positions, LED intensities" },
	{ "config", facet_cmd_config, "--dump|--check [-c FILE]",
	  "print the effective configuration, or check it" },
	{ "history", facet_cmd_history, "[--sample ID] [--since ISO8601] [--limit N] [--json]",
	  "list the archived measurements, newest first (also with facetd stopped)" },
	{ "show", facet_cmd_show, "ID [--json]", "one archived measurement: summary and files" },
};

#define N_SUBCOMMANDS (sizeof(subcommands) / sizeof(subcommands[0]))

static void usage(FILE *f)
{
	fprintf(f, "usage: facet COMMAND [OPTIONS] [ARGS]\n"
		   "       facet COMMAND --help     every option of COMMAND\n"
		   "       facet --version\n\nCommands:\n");
	for (size_t i = 0; i < N_SUBCOMMANDS; i++)
		fprintf(f, "  %-10s %s\n", subcommands[i].name, subcommands[i].summary);
	fprintf(f, "\nThe daemon commands (measure, status, abort, lights, reload) find facetd's socket\n"
		   "from --socket PATH, else -c FILE ([daemon] socket), else /run/facet/facetd.sock.\n"
		   "Configuration: -c FILE, default " FACET_DEFAULT_CONFIG ". See facet(1).\n"
		   "Exit status: 0 success, 1 failure, 2 usage error, 3 facetd cannot be reached,\n"
		   "4 facetd busy, 5 measurement aborted.\n");
}

int main(int argc, char **argv)
{
	/* The C locale, which a program starts in, is kept: numbers in and
	 * out always use ".", messages are the same on every bench, and
	 * loading the environment's locale would cost every command 0.6 ms. */
	facet_malloc_policy();
	if (argc < 2) {
		usage(stderr);
		return FACET_EXIT_USAGE;
	}
	if (!strcmp(argv[1], "-h") || !strcmp(argv[1], "--help") || !strcmp(argv[1], "help")) {
		usage(stdout);
		return FACET_EXIT_OK;
	}
	if (!strcmp(argv[1], "--version") || !strcmp(argv[1], "-V")) {
		printf("facet %s\n", FACET_CLI_VERSION);
		return FACET_EXIT_OK;
	}
	for (size_t i = 0; i < N_SUBCOMMANDS; i++)
		if (!strcmp(argv[1], subcommands[i].name))
			return subcommands[i].run(argc - 1, argv + 1);
	return facet_usage_error("unknown command '%s'", argv[1]);
}
