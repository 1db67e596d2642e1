/* facet eval: the reflectance model of SPEC §2 on geometries read from
 * stdin, one line "lx ly lz vx vy vz nx ny nz E cam" each, printing
 * "I Id Is F G alpha c" with %.17g. Lines where the camera cannot see the
 * surface (n.v <= 0) print their terms with I = Id = Is = 0. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli/args.h"
#include "cli/commands.h"
#include "common/parse.h"
#include "model/reflectance.h"

#define EVAL_FIELDS 11

enum { OPT_SIGMA = 256, OPT_KD, OPT_KS, OPT_ETA_N, OPT_ETA_K };

static const struct facet_opt eval_opts[] = {
	{ "sigma-deg", OPT_SIGMA, "S", "roughness sigma_alpha, degrees, 0 < S <= 90 (default 5)" },
	{ "kd", OPT_KD, "X", "diffuse coefficient k_d (default 1)" },
	{ "ks", OPT_KS, "Y", "specular coefficient k_s (default 1)" },
	{ "eta-n", OPT_ETA_N, "N", "refractive index n > 0 (default 1.5)" },
	{ "eta-k", OPT_ETA_K, "K", "extinction coefficient k >= 0 (default 0)" },
	{ 0 },
};

static const struct facet_cmd eval_cmd = {
	.name = "eval",
	.synopsis = "[--sigma-deg S] [--kd X] [--ks Y] [--eta-n N] [--eta-k K] [--json] < GEOMETRY",
	.summary = "Evaluate the Torrance-Sparrow reflectance model (SPEC section 2) on geometries\n"
		   "read from stdin.",
	.opts = eval_opts,
	.details = "stdin:  lines 'lx ly lz vx vy vz nx ny nz E cam' (vectors need not be unit;\n"
		   "        blank lines and lines starting with '#' are skipped)\n"
		   "stdout: 'I Id Is F G alpha c' per line with %.17g (alpha in radians; I = Id =\n"
		   "        Is = 0 where n.v <= 0); with --json one object per line\n"
		   "        {\"I\":...,\"Id\":...,\"Is\":...,\"F\":...,\"G\":...,\"alpha\":...,\"c\":...}\n",
	.flags = FACET_ARGS_JSON,
};

struct eval_args {
	struct facet_ts_params *p;
	double sigma_deg;
};

static int on_opt(void *ctx, const struct facet_opt *o, const char *arg)
{
	struct eval_args *a = ctx;

	switch (o->key) {
	case OPT_SIGMA: return facet_arg_double(o, arg, &a->sigma_deg);
	case OPT_KD: return facet_arg_double(o, arg, &a->p->kd);
	case OPT_KS: return facet_arg_double(o, arg, &a->p->ks);
	case OPT_ETA_N: return facet_arg_double(o, arg, &a->p->eta_n);
	case OPT_ETA_K: return facet_arg_double(o, arg, &a->p->eta_k);
	}
	return facet_args_bad_option(o);
}

/* Returns FACET_ARGS_CONTINUE, or the exit status (0 after --help). */
static int parse_eval_opts(int argc, char **argv, struct facet_ts_params *p)
{
	struct eval_args a = { p, 5.0 };
	int next, rc;

	p->kd = 1.0;
	p->ks = 1.0;
	p->eta_n = 1.5;
	p->eta_k = 0.0;
	rc = facet_args_parse(&eval_cmd, argc, argv, on_opt, &a, &next);
	if (rc != FACET_ARGS_CONTINUE)
		return rc;
	if (next < argc)
		return facet_usage_error("unexpected argument '%s'", argv[next]);
	if (!(a.sigma_deg > 0.0 && a.sigma_deg <= 90.0))
		return facet_usage_error("--sigma-deg: must be > 0 and <= 90");
	if (!(p->eta_n > 0.0))
		return facet_usage_error("--eta-n: must be > 0");
	if (!(p->eta_k >= 0.0))
		return facet_usage_error("--eta-k: must be >= 0");
	p->sigma = a.sigma_deg * FACET_DEG;
	return FACET_ARGS_CONTINUE;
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

	if (rc != FACET_ARGS_CONTINUE)
		return rc;
	rc = 0;
	while (getline(&line, &cap, stdin) >= 0) {
		double g[EVAL_FIELDS];
		struct facet_ts_terms t;
		lineno++;
		if (is_blank_or_comment(line))
			continue;
		if (parse_geometry_line(line, g) < 0) {
			rc = facet_fail(FACET_EXIT_FAILURE, "stdin:%ld: expected %d numbers", lineno,
					EVAL_FIELDS);
			break;
		}
		if (facet_ts_eval(&g[0], &g[3], &g[6], g[9], g[10], &p, &t) == -EINVAL) {
			rc = facet_fail(FACET_EXIT_FAILURE, "stdin:%ld: zero-length l, v or n", lineno);
			break;
		}
		if (facet_json())
			printf("{\"I\":%.17g,\"Id\":%.17g,\"Is\":%.17g,\"F\":%.17g,\"G\":%.17g,"
			       "\"alpha\":%.17g,\"c\":%.17g}\n", t.I, t.Id, t.Is, t.F, t.G, t.alpha, t.c);
		else
			printf("%.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", t.I, t.Id, t.Is, t.F, t.G,
			       t.alpha, t.c);
	}
	free(line);
	if (!rc && ferror(stdin)) {
		rc = facet_fail(FACET_EXIT_FAILURE, "stdin: read error");
	}
	if (fflush(stdout) != 0 || ferror(stdout)) {
		fprintf(stderr, "facet eval: stdout: write error\n");
		rc = FACET_EXIT_FAILURE;
	}
	return rc;
}
