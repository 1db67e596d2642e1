/* facet eval: the reflectance model of SPEC §2 on geometries read from
 * stdin, one line "lx ly lz vx vy vz nx ny nz E cam" each, printing
 * "I Id Is F G alpha c" with %.17g. Lines where the camera cannot see the
 * surface (n.v <= 0) print their terms with I = Id = Is = 0. */
#include <errno.h>
#include <getopt.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli/commands.h"
#include "common/parse.h"
#include "model/reflectance.h"

#define EVAL_FIELDS 11

static void eval_usage(FILE *f)
{
	fprintf(f, "usage: facet eval [--sigma-deg S] [--kd X] [--ks Y] [--eta-n N] [--eta-k K] < geometry\n"
		   "  stdin: lines 'lx ly lz vx vy vz nx ny nz E cam' (blank and '#' lines skipped)\n"
		   "  stdout: 'I Id Is F G alpha c' per line (alpha in radians; I = 0 where n.v <= 0)\n");
}

/* Returns 0, or 2 after printing why (usage error). */
static int parse_eval_opts(int argc, char **argv, struct facet_ts_params *p)
{
	static const struct option longopts[] = {
		{ "sigma-deg", required_argument, NULL, 's' },
		{ "kd", required_argument, NULL, 'd' },
		{ "ks", required_argument, NULL, 'k' },
		{ "eta-n", required_argument, NULL, 'n' },
		{ "eta-k", required_argument, NULL, 'e' },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	double sigma_deg = 5.0;
	int c;

	p->kd = 1.0;
	p->ks = 1.0;
	p->eta_n = 1.5;
	p->eta_k = 0.0;
	optind = 1;
	opterr = 0;
	while ((c = getopt_long(argc, argv, "h", longopts, NULL)) != -1) {
		double *dst = c == 's' ? &sigma_deg : c == 'd' ? &p->kd : c == 'k' ? &p->ks :
			      c == 'n' ? &p->eta_n : c == 'e' ? &p->eta_k : NULL;
		if (c == 'h') {
			eval_usage(stdout);
			exit(0);
		}
		if (!dst) {
			fprintf(stderr, "facet eval: unknown or incomplete option '%s'\n", argv[optind - 1]);
			eval_usage(stderr);
			return 2;
		}
		if (facet_parse_double(optarg, dst) < 0) {
			fprintf(stderr, "facet eval: %s: not a finite number: '%s'\n",
				argv[optind - 1], optarg);
			eval_usage(stderr);
			return 2;
		}
	}
	if (optind < argc) {
		fprintf(stderr, "facet eval: unexpected argument '%s'\n", argv[optind]);
		eval_usage(stderr);
		return 2;
	}
	if (!(sigma_deg > 0.0 && sigma_deg <= 90.0) || !(p->eta_n > 0.0) || !(p->eta_k >= 0.0)) {
		fprintf(stderr, "facet eval: need 0 < --sigma-deg <= 90, --eta-n > 0, --eta-k >= 0\n");
		eval_usage(stderr);
		return 2;
	}
	p->sigma = sigma_deg * FACET_DEG;
	return 0;
}

/* Splits line in place into exactly EVAL_FIELDS numbers. */
static int parse_geometry_line(char *line, double vals[EVAL_FIELDS])
{
	char *save = NULL, *tok;
	int n = 0;

	for (tok = strtok_r(line, " \t\r\n", &save); tok; tok = strtok_r(NULL, " \t\r\n", &save)) {
		if (n == EVAL_FIELDS || facet_parse_double(tok, &vals[n]) < 0)
			return -EINVAL;
		n++;
	}
	return n == EVAL_FIELDS ? 0 : -EINVAL;
}

static int is_blank_or_comment(const char *s)
{
	s += strspn(s, " \t\r\n");
	return *s == '\0' || *s == '#';
}

int facet_cmd_eval(int argc, char **argv)
{
	struct facet_ts_params p;
	char *line = NULL;
	size_t cap = 0;
	long lineno = 0;
	int rc = parse_eval_opts(argc, argv, &p);

	if (rc)
		return rc;
	while (getline(&line, &cap, stdin) >= 0) {
		double g[EVAL_FIELDS];
		struct facet_ts_terms t;
		lineno++;
		if (is_blank_or_comment(line))
			continue;
		if (parse_geometry_line(line, g) < 0) {
			fprintf(stderr, "facet eval: stdin:%ld: expected %d numbers\n", lineno, EVAL_FIELDS);
			rc = 1;
			break;
		}
		if (facet_ts_eval(&g[0], &g[3], &g[6], g[9], g[10], &p, &t) == -EINVAL) {
			fprintf(stderr, "facet eval: stdin:%ld: zero-length l, v or n\n", lineno);
			rc = 1;
			break;
		}
		printf("%.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", t.I, t.Id, t.Is, t.F, t.G,
		       t.alpha, t.c);
	}
	free(line);
	if (!rc && ferror(stdin)) {
		fprintf(stderr, "facet eval: stdin: read error\n");
		rc = 1;
	}
	if (fflush(stdout) != 0 || ferror(stdout)) {
		fprintf(stderr, "facet eval: stdout: write error\n");
		rc = 1;
	}
	return rc;
}
