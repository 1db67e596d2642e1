/* facet: the command-line tool (SPEC §7). This file only dispatches; each
 * subcommand lives in cli/cmd_*.c. A subcommand whose backend was not built
 * (weak symbol left undefined) says so instead of crashing. */
#include <locale.h>
#include <stdio.h>
#include <string.h>

#include "cli/commands.h"

#pragma weak facet_cmd_eval
#pragma weak facet_cmd_render
#pragma weak facet_cmd_fit
#pragma weak facet_cmd_record
#pragma weak facet_cmd_measure
#pragma weak facet_cmd_status
#pragma weak facet_cmd_abort
#pragma weak facet_cmd_lights
#pragma weak facet_cmd_calibrate
#pragma weak facet_cmd_config
#pragma weak facet_cmd_history
#pragma weak facet_cmd_show

struct subcommand {
	const char *name;
	int (*run)(int argc, char **argv);
	const char *usage;
};

static const struct subcommand subcommands[] = {
	{ "eval", facet_cmd_eval, "eval [--sigma-deg S] [--kd X] [--ks Y] [--eta-n N] [--eta-k K] < geometry" },
	{ "render", facet_cmd_render, "render -c FILE -o DIR [--sigma-deg S | --sigma-map TIFF] [--kd X] [--ks Y] [--noise]" },
	{ "fit", facet_cmd_fit, "fit -i FRAMESET -o OUTDIR [-c FILE]" },
	{ "record", facet_cmd_record, "record -c FILE -o DIR [--fit]" },
	{ "measure", facet_cmd_measure, "measure [--sample ID] [--json]" },
	{ "status", facet_cmd_status, "status [--json]" },
	{ "abort", facet_cmd_abort, "abort" },
	{ "lights", facet_cmd_lights, "lights [NAME|off]" },
	{ "calibrate", facet_cmd_calibrate, "calibrate camera|pose|lights|intensity ..." },
	{ "config", facet_cmd_config, "config --dump|--check [-c FILE]" },
	{ "history", facet_cmd_history, "history [--sample ID] [--since ISO8601] [--limit N] [--json]" },
	{ "show", facet_cmd_show, "show ID [--json]" },
};

static void usage(FILE *f)
{
	fprintf(f, "usage: facet COMMAND [ARGS]   (-c FILE: configuration, default /etc/facet/facet.conf)\n");
	for (size_t i = 0; i < sizeof(subcommands) / sizeof(subcommands[0]); i++)
		fprintf(f, "  facet %s\n", subcommands[i].usage);
}

int main(int argc, char **argv)
{
	setlocale(LC_ALL, "");
	setlocale(LC_NUMERIC, "C"); /* numbers in and out always use "." */
	if (argc < 2) {
		usage(stderr);
		return 2;
	}
	if (!strcmp(argv[1], "-h") || !strcmp(argv[1], "--help") || !strcmp(argv[1], "help")) {
		usage(stdout);
		return 0;
	}
	for (size_t i = 0; i < sizeof(subcommands) / sizeof(subcommands[0]); i++) {
		const struct subcommand *sc = &subcommands[i];
		if (strcmp(argv[1], sc->name))
			continue;
		if (!sc->run) {
			fprintf(stderr, "facet %s: not available in this build\n", sc->name);
			return 1;
		}
		return sc->run(argc - 1, argv + 1);
	}
	fprintf(stderr, "facet: unknown command '%s' (try 'facet --help')\n", argv[1]);
	return 2;
}
