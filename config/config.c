/* facet.conf: reading, validation, defaults and dump (SPEC §4).
 *
 * libinih drives the line loop through ini_parse_stream() with our own
 * reader. The reader counts lines (inih's handler is not told them), strips
 * comments and blanks, handles [group] headers itself, and hands inih each
 * "key=value" line in canonical form; the handler then sets the key. inih
 * caps section and key names at 50 bytes and lines at INI_MAX_LINE, so the
 * full-length key and value are taken from the reader's own split of the
 * same line, and a line too long for inih's buffer is set directly.
 *
 * Every problem is collected as "FILE:LINE: group.key: reason"; nothing is
 * opened but the file itself. What each key is, its bounds and default
 * come from the table in config/keys.c. */
#include "config/config.h"

#include <errno.h>
#include <ini.h>
#include <limits.h>
#include <locale.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <arpa/inet.h>
#include <unistd.h>

#include "common/parse.h"
#include "config/keys.h"

#define GROUP_NONE (-1) /* before the first [group] */
#define GROUP_SKIP (-2) /* inside a bad or unknown group: its keys are ignored */

struct cfg_error {
	char *msg;
};

struct parser {
	const char *name;    /* file name used in messages */
	FILE *f;             /* input: a file ... */
	const char *text;    /* ... or the rest of a string */
	char *raw;           /* the current line, whole */
	size_t raw_cap;
	int line;
	int read_errno;
	size_t bytes;        /* read so far */
	bool too_big;

	struct facet_config *cfg;
	int lights_cap;
	int group;           /* enum cfg_group, GROUP_NONE or GROUP_SKIP */
	int light;           /* index into cfg->lights when group == G_LIGHT */
	int group_line[G_COUNT];
	/* Per key: line where it was set, -line when its value was bad, 0 absent. */
	int *seen;           /* [facet_cfg_n_keys] for the fixed groups */
	int *light_seen;     /* [n_lights * facet_cfg_n_keys] */

	const char *key, *value; /* the key line just handed to inih */
	bool kv_pending;
	bool bad_light; /* a [light ...] header was rejected: light counts are unknown */

	struct cfg_error *errs;
	size_t n_errs, cap_errs;
	bool oom;
};

/* ---- errors ------------------------------------------------------------ */

static int errors_append(struct facet_config_errors *e, char *line)
{
	if (e->n == e->cap) {
		size_t cap = e->cap ? 2 * e->cap : 16;
		char **l = realloc(e->lines, cap * sizeof(*l));
		if (!l)
			return -ENOMEM;
		e->lines = l;
		e->cap = cap;
	}
	e->lines[e->n++] = line;
	return 0;
}

void facet_config_errors_free(struct facet_config_errors *e)
{
	if (!e)
		return;
	for (size_t i = 0; i < e->n; i++)
		free(e->lines[i]);
	free(e->lines);
	e->lines = NULL;
	e->n = e->cap = 0;
}

void facet_config_errors_print(const struct facet_config_errors *e, FILE *f)
{
	for (size_t i = 0; e && i < e->n; i++)
		fprintf(f, "%s\n", e->lines[i]);
}

static void add_error(struct parser *p, int line, const char *field, const char *fmt, ...)
	__attribute__((format(printf, 4, 5)));

static void add_error(struct parser *p, int line, const char *field, const char *fmt, ...)
{
	char reason[FACET_ERR_MAX], *msg;
	va_list ap;

	va_start(ap, fmt);
	vsnprintf(reason, sizeof(reason), fmt, ap);
	va_end(ap);
	if (p->n_errs == p->cap_errs) {
		size_t cap = p->cap_errs ? 2 * p->cap_errs : 16;
		struct cfg_error *e = realloc(p->errs, cap * sizeof(*e));
		if (!e) {
			p->oom = true;
			return;
		}
		p->errs = e;
		p->cap_errs = cap;
	}
	if (asprintf(&msg, "%s:%d: %s: %s", p->name, line, field, reason) < 0) {
		p->oom = true;
		return;
	}
	p->errs[p->n_errs] = (struct cfg_error){ .msg = msg };
	p->n_errs++;
}

/* Moves the collected errors to the caller's list, in the order found:
 * the line-by-line pass first (so a misspelt key comes before the
 * "required key missing" it causes), then the checks across keys. */
static void hand_over_errors(struct parser *p, struct facet_config_errors *out)
{
	for (size_t i = 0; i < p->n_errs; i++) {
		if (out && errors_append(out, p->errs[i].msg) == 0)
			continue;
		free(p->errs[i].msg);
	}
	free(p->errs);
	p->errs = NULL;
}

/* ---- defaults ---------------------------------------------------------- */

static void set_group_defaults(void *base, bool lights)
{
	char why[256];

	for (size_t i = 0; i < facet_cfg_n_keys; i++) {
		const struct cfg_key *k = &facet_cfg_keys[i];
		if ((k->group == G_LIGHT) != lights || !k->def)
			continue;
		/* The table's defaults are valid values (tests/test_config.c checks). */
		(void)facet_cfg_parse_value(k, base, k->def, why, sizeof(why));
	}
}

void facet_config_defaults(struct facet_config *cfg)
{
	memset(cfg, 0, sizeof(*cfg));
	set_group_defaults(cfg, false);
	/* Derived defaults, for the table's bit_depth and driver. */
	cfg->camera.saturation = ldexp(1.0, cfg->camera.bit_depth) - 1;
	cfg->acquisition.light_driver =
		strcmp(cfg->camera.driver, "replay") ? FACET_LIGHTS_GPIOD : FACET_LIGHTS_SIM;
	cfg->camera.pose = FACET_POSE_LOOKAT;
}

static void light_defaults(struct facet_light_cfg *l)
{
	memset(l, 0, sizeof(*l));
	set_group_defaults(l, true);
}

/* ---- lines ------------------------------------------------------------- */

static bool read_text_line(struct parser *p)
{
	size_t n;
	const char *nl;

	if (!*p->text)
		return false;
	nl = strchr(p->text, '\n');
	n = nl ? (size_t)(nl - p->text) + 1 : strlen(p->text);
	if (n + 1 > p->raw_cap) {
		char *r = realloc(p->raw, n + 1);
		if (!r) {
			p->oom = true;
			return false;
		}
		p->raw = r;
		p->raw_cap = n + 1;
	}
	memcpy(p->raw, p->text, n);
	p->raw[n] = 0;
	p->text += n;
	return true;
}

/* Longest line and largest file read: a configuration is a few kB, so
 * anything far larger is the wrong file, not a reason to use all memory. */
#define MAX_LINE_BYTES (64 * 1024)
#define MAX_FILE_BYTES (16 * 1024 * 1024)

static bool put_char(struct parser *p, size_t n, char c)
{
	if (n + 1 >= p->raw_cap) {
		size_t cap = p->raw_cap ? 2 * p->raw_cap : 256;
		char *r = realloc(p->raw, cap);
		if (!r) {
			p->oom = true;
			return false;
		}
		p->raw = r;
		p->raw_cap = cap;
	}
	p->raw[n] = c;
	return true;
}

static bool read_file_line(struct parser *p)
{
	size_t n = 0;
	bool nul = false, too_long = false;
	int c;

	errno = 0;
	while ((c = getc_unlocked(p->f)) != EOF) {
		if (++p->bytes > MAX_FILE_BYTES) {
			add_error(p, p->line + 1, "file", "larger than %d MiB: not a configuration file?",
				  MAX_FILE_BYTES >> 20);
			p->too_big = true;
			return false;
		}
		if (c == '\n')
			break;
		nul |= c == 0;
		if (n >= MAX_LINE_BYTES) {
			too_long = true;
			continue;
		}
		if (!put_char(p, n++, (char)c))
			return false;
	}
	if (ferror(p->f)) {
		p->read_errno = errno ? errno : EIO;
		return false;
	}
	if (c == EOF && n == 0 && !too_long)
		return false;
	if (!put_char(p, n, 0))
		return false;
	if (nul || too_long) {
		add_error(p, p->line + 1, "syntax", nul ? "line contains a NUL byte (not a text file?)"
						      : "line longer than %d bytes", MAX_LINE_BYTES);
		p->raw[0] = 0;
	}
	return true;
}

/* Next line into p->raw without its line break; false at the end. */
/* Text only: UTF-8 (every value may end up in report.json or a socket
 * reply) and no control characters but tab (nothing for a terminal to act
 * on when a line is quoted back). A bad line is reported and skipped. */
static void check_text(struct parser *p, size_t n)
{
	size_t at = 0;
	bool utf8 = facet_utf8_valid(p->raw, n, &at);

	if (utf8)
		for (at = 0; at < n; at++)
			if (((unsigned char)p->raw[at] < 0x20 && p->raw[at] != '\t') || p->raw[at] == 0x7f)
				break;
	if (utf8 && at == n)
		return;
	add_error(p, p->line, "line", "%s (byte 0x%02x at column %zu)",
		  utf8 ? "control character" : "not valid UTF-8", (unsigned char)p->raw[at], at + 1);
	p->raw[0] = 0;
}

static bool next_line(struct parser *p)
{
	size_t n;

	if (!(p->f ? read_file_line(p) : read_text_line(p)))
		return false;
	p->line++;
	n = strlen(p->raw);
	while (n && (p->raw[n - 1] == '\n' || p->raw[n - 1] == '\r'))
		p->raw[--n] = 0;
	check_text(p, n);
	return true;
}

static char *trim(char *s)
{
	size_t n;

	while (*s == ' ' || *s == '\t')
		s++;
	n = strlen(s);
	while (n && (s[n - 1] == ' ' || s[n - 1] == '\t'))
		s[--n] = 0;
	return s;
}

/* '#' or ';' start a comment at the beginning of a line or after a blank
 * (so "device = cam#2" keeps its '#'). Leading blanks are dropped, which
 * also keeps inih's indented-continuation-line rule from ever applying. */
static char *strip_line(struct parser *p)
{
	char *s = p->raw;

	if (p->line == 1 && !strncmp(s, "\xEF\xBB\xBF", 3))
		s += 3;
	s = trim(s);
	if (*s == '#' || *s == ';')
		return s + strlen(s);
	for (char *c = s; *c; c++) {
		if ((*c == '#' || *c == ';') && c > s && (c[-1] == ' ' || c[-1] == '\t')) {
			*c = 0;
			break;
		}
	}
	return trim(s);
}

/* ---- groups ------------------------------------------------------------ */

/* ASCII only, whatever the locale (isalnum() would take 'é' in Latin-1). */
static bool ascii_alnum(char c)
{
	return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9');
}

static bool valid_id(const char *id)
{
	size_t n = strlen(id);

	if (n < 1 || n >= FACET_ID_MAX)
		return false;
	for (size_t i = 0; i < n; i++)
		if (!ascii_alnum(id[i]) && !strchr("_.-", id[i]))
			return false;
	return true;
}

static int grow_lights(struct parser *p)
{
	struct facet_config *cfg = p->cfg;
	int cap = p->lights_cap ? 2 * p->lights_cap : 8;
	struct facet_light_cfg *l;
	int *s;

	if (cap > FACET_MAX_LIGHTS)
		cap = FACET_MAX_LIGHTS;
	l = realloc(cfg->lights, (size_t)cap * sizeof(*l));
	if (!l)
		return -ENOMEM;
	cfg->lights = l;
	s = realloc(p->light_seen, (size_t)cap * facet_cfg_n_keys * sizeof(*s));
	if (!s)
		return -ENOMEM;
	p->light_seen = s;
	p->lights_cap = cap;
	return 0;
}

static void enter_light(struct parser *p, const char *id)
{
	struct facet_config *cfg = p->cfg;
	char field[FACET_ID_MAX + 8];
	int dup;

	p->group = GROUP_SKIP;
	if (!*id) {
		add_error(p, p->line, "light", "missing light id: write [light NAME]");
		return;
	}
	if (!valid_id(id)) {
		add_error(p, p->line, "light", "'%.80s' is not a valid light id (1 to %d characters of A-Z a-z 0-9 _ . -)",
			  id, FACET_ID_MAX - 1);
		return;
	}
	snprintf(field, sizeof(field), "light.%s", id);
	if ((dup = facet_config_light_index(cfg, id)) >= 0) {
		add_error(p, p->line, field, "duplicate light (first at line %d)", cfg->lights[dup].line_no);
		return;
	}
	if (cfg->n_lights >= FACET_MAX_LIGHTS) {
		add_error(p, p->line, field, "too many lights (at most %d)", FACET_MAX_LIGHTS);
		return;
	}
	if (cfg->n_lights == p->lights_cap && grow_lights(p) < 0) {
		p->oom = true;
		return;
	}
	struct facet_light_cfg *l = &cfg->lights[cfg->n_lights];
	light_defaults(l);
	snprintf(l->id, sizeof(l->id), "%s", id);
	l->line_no = p->line;
	memset(&p->light_seen[(size_t)cfg->n_lights * facet_cfg_n_keys], 0,
	       facet_cfg_n_keys * sizeof(int));
	p->light = cfg->n_lights++;
	p->group = G_LIGHT;
}

static void enter_group(struct parser *p, char *s)
{
	size_t n = strlen(s);

	p->group = GROUP_SKIP;
	if (s[n - 1] != ']') {
		add_error(p, p->line, "syntax", "group header must end with ']'");
		return;
	}
	s[n - 1] = 0;
	s = trim(s + 1);
	if (!*s) {
		add_error(p, p->line, "syntax", "empty group name '[]'");
		return;
	}
	if (!strncmp(s, "light", 5) && (!s[5] || s[5] == ' ' || s[5] == '\t')) {
		enter_light(p, trim(s + 5));
		if (p->group != G_LIGHT)
			p->bad_light = true;
		return;
	}
	for (int g = 0; g < G_COUNT; g++) {
		if (g == G_LIGHT || strcmp(s, facet_cfg_group_name(g)))
			continue;
		if (p->group_line[g]) {
			add_error(p, p->line, s, "duplicate group (first at line %d)", p->group_line[g]);
			return;
		}
		p->group_line[g] = p->line;
		p->group = g;
		return;
	}
	add_error(p, p->line, s[0] ? s : "?",
		  "unknown group (expected camera, sample, light NAME, acquisition, fit, output, daemon, http, mqtt)");
}

/* ---- keys -------------------------------------------------------------- */

static int *seen_slot(struct parser *p, int light, int ki)
{
	if (light >= 0)
		return &p->light_seen[(size_t)light * facet_cfg_n_keys + (size_t)ki];
	return &p->seen[ki];
}

static void field_name(const struct parser *p, int group, int light, const char *key,
		       char *buf, size_t len)
{
	if (group == G_LIGHT)
		snprintf(buf, len, "light.%s.%s", p->cfg->lights[light].id, key);
	else
		snprintf(buf, len, "%s.%s", facet_cfg_group_name(group), key);
}

/* Levenshtein distance, capped: keys are short. */
static size_t edit_distance(const char *a, const char *b)
{
	size_t la = strlen(a), lb = strlen(b), row[64];

	if (la >= 64 || lb >= 64)
		return SIZE_MAX;
	for (size_t j = 0; j <= lb; j++)
		row[j] = j;
	for (size_t i = 1; i <= la; i++) {
		size_t diag = row[0];
		row[0] = i;
		for (size_t j = 1; j <= lb; j++) {
			size_t up = row[j], best = diag + (a[i - 1] != b[j - 1]);
			if (up + 1 < best)
				best = up + 1;
			if (row[j - 1] + 1 < best)
				best = row[j - 1] + 1;
			diag = up;
			row[j] = best;
		}
	}
	return row[lb];
}

/* The known key closest to a misspelt one, as a hint; NULL if none is close. */
static const char *close_key(int group, const char *key)
{
	const char *best = NULL;
	size_t best_d = SIZE_MAX, len = strlen(key);

	for (size_t i = 0; i < facet_cfg_n_keys; i++) {
		size_t d;
		if ((int)facet_cfg_keys[i].group != group)
			continue;
		d = edit_distance(key, facet_cfg_keys[i].name);
		if (d < best_d) {
			best_d = d;
			best = facet_cfg_keys[i].name;
		}
	}
	return best_d <= 2 && 2 * best_d < len ? best : NULL;
}

static void set_key(struct parser *p, const char *key, const char *value)
{
	char field[160], why[FACET_ERR_MAX / 2];
	const struct cfg_key *k;
	void *base;
	int ki, *seen;

	if (p->group == GROUP_NONE) {
		add_error(p, p->line, key, "key outside of any group (put it under [camera], [sample], ...)");
		return;
	}
	if (p->group == GROUP_SKIP)
		return;
	field_name(p, p->group, p->light, key, field, sizeof(field));
	ki = facet_cfg_find(p->group, key);
	if (ki < 0) {
		const char *hint = close_key(p->group, key);
		if (hint)
			add_error(p, p->line, field, "unknown key (did you mean '%s'?)", hint);
		else
			add_error(p, p->line, field, "unknown key");
		return;
	}
	seen = seen_slot(p, p->group == G_LIGHT ? p->light : -1, ki);
	if (*seen) {
		add_error(p, p->line, field, "duplicate key (first at line %d)", abs(*seen));
		return;
	}
	k = &facet_cfg_keys[ki];
	base = p->group == G_LIGHT ? (void *)&p->cfg->lights[p->light] : (void *)p->cfg;
	if (facet_cfg_parse_value(k, base, value, why, sizeof(why)) < 0) {
		*seen = -p->line;
		add_error(p, p->line, field, "%s", why);
		return;
	}
	*seen = p->line;
}

/* ---- the inih callbacks ------------------------------------------------ */

static void key_line(struct parser *p, char *s, char *str, int num)
{
	char *eq = strchr(s, '='), *colon = strchr(s, ':');
	char *key, *value;

	if (!eq) {
		add_error(p, p->line, "syntax", "expected 'key = value', '[group]' or a comment");
		return;
	}
	if (colon && colon < eq) {
		add_error(p, p->line, "syntax", "':' before '=': write 'key = value'");
		return;
	}
	*eq = 0;
	key = trim(s);
	value = trim(eq + 1);
	if (!*key) {
		add_error(p, p->line, "syntax", "missing key before '='");
		return;
	}
	size_t kl = strlen(key), vl = strlen(value);
	if (kl + vl + 2 <= (size_t)num) {
		memcpy(str, key, kl);
		str[kl] = '=';
		memcpy(str + kl + 1, value, vl + 1);
		p->key = key;
		p->value = value;
		p->kv_pending = true;
	} else {
		set_key(p, key, value); /* longer than inih's line buffer */
	}
}

static char *reader(char *str, int num, void *stream)
{
	struct parser *p = stream;
	char *s;

	p->kv_pending = false;
	if (num < 2 || !next_line(p))
		return NULL;
	str[0] = 0;
	s = strip_line(p);
	if (!*s)
		return str;
	if (*s == '[')
		enter_group(p, s);
	else
		key_line(p, s, str, num);
	return str;
}

static int handler(void *user, const char *section, const char *name, const char *value)
{
	struct parser *p = user;

	(void)section; /* groups are tracked by the reader: see the top of this file */
	(void)name;
	(void)value;
	if (p->kv_pending) {
		p->kv_pending = false;
		set_key(p, p->key, p->value);
	}
	return 1;
}

/* ---- validation across keys ------------------------------------------- */

/* Key of a fixed group: line where set, -line if bad, 0 if absent. */
static int seen_key(struct parser *p, enum cfg_group g, const char *key)
{
	int ki = facet_cfg_find(g, key);
	return ki < 0 ? 0 : p->seen[ki];
}

static int seen_light(struct parser *p, int light, const char *key)
{
	int ki = facet_cfg_find(G_LIGHT, key);
	return ki < 0 ? 0 : *seen_slot(p, light, ki);
}

/* Where to point a message about key: its line, else its group's header. */
static int line_key(struct parser *p, enum cfg_group g, const char *key)
{
	int s = seen_key(p, g, key);
	return s ? abs(s) : p->group_line[g];
}

static bool ok_key(struct parser *p, enum cfg_group g, const char *key)
{
	return seen_key(p, g, key) >= 0;
}

static void check_required(struct parser *p)
{
	char missing[G_COUNT][256] = { { 0 } };

	for (size_t i = 0; i < facet_cfg_n_keys; i++) {
		const struct cfg_key *k = &facet_cfg_keys[i];
		char field[96];
		if (!(k->flags & KF_REQUIRED) || k->group == G_LIGHT || p->seen[i])
			continue;
		if (p->group_line[k->group]) {
			field_name(p, k->group, -1, k->name, field, sizeof(field));
			add_error(p, p->group_line[k->group], field, "required key missing");
		} else {
			size_t l = strlen(missing[k->group]);
			snprintf(missing[k->group] + l, sizeof(missing[0]) - l, "%s%s", l ? ", " : "", k->name);
		}
	}
	for (int g = 0; g < G_COUNT; g++)
		if (missing[g][0])
			add_error(p, 0, facet_cfg_group_name(g), "group [%s] missing (required keys: %s)",
				  facet_cfg_group_name(g), missing[g]);
}

static bool eight_bit(enum facet_pixel_format f)
{
	return f == FACET_PIXFMT_MONO8 || f == FACET_PIXFMT_BAYER_RGGB8;
}

static void check_levels(struct parser *p)
{
	struct facet_camera_cfg *c = &p->cfg->camera;
	double full;

	if (!ok_key(p, G_CAMERA, "bit_depth"))
		return;
	if (ok_key(p, G_CAMERA, "pixel_format") && eight_bit(c->pixel_format) && c->bit_depth > 8) {
		add_error(p, line_key(p, G_CAMERA, "bit_depth"), "camera.bit_depth",
			  "must be between 1 and 8 with an 8-bit pixel_format (got %d)", c->bit_depth);
		return;
	}
	full = ldexp(1.0, c->bit_depth) - 1;
	if (!seen_key(p, G_CAMERA, "saturation"))
		c->saturation = full;
	if (!ok_key(p, G_CAMERA, "saturation"))
		return;
	if (c->saturation > full) {
		add_error(p, line_key(p, G_CAMERA, "saturation"), "camera.saturation",
			  "must be <= %.15g (2^bit_depth - 1) (got %.15g)", full, c->saturation);
		return;
	}
	if (ok_key(p, G_CAMERA, "black_level") && c->black_level >= c->saturation)
		add_error(p, line_key(p, G_CAMERA, "black_level"), "camera.black_level",
			  "must be < saturation (%.15g) (got %.15g)", c->saturation, c->black_level);
}

static double norm3(const double v[3])
{
	return sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
}

static void check_lookat(struct parser *p)
{
	struct facet_camera_cfg *c = &p->cfg->camera;
	double d[3], x[3];

	for (int i = 0; i < 3; i++)
		d[i] = c->look_at[i] - c->position[i];
	x[0] = d[1] * c->up[2] - d[2] * c->up[1];
	x[1] = d[2] * c->up[0] - d[0] * c->up[2];
	x[2] = d[0] * c->up[1] - d[1] * c->up[0];
	if (norm3(d) == 0)
		add_error(p, line_key(p, G_CAMERA, "look_at"), "camera.look_at", "must differ from camera.position");
	else if (norm3(c->up) == 0)
		add_error(p, line_key(p, G_CAMERA, "up"), "camera.up", "must not be zero");
	else if (norm3(x) <= 1e-9 * norm3(d) * norm3(c->up))
		add_error(p, line_key(p, G_CAMERA, "up"), "camera.up", "must not be parallel to the viewing direction");
}

static void check_pose(struct parser *p)
{
	static const char *const keys[5] = { "position", "look_at", "up", "rvec", "tvec" };
	int s[5], n_look = 0, n_rvec = 0, first[2] = { 0, 0 }, first_i[2] = { 0, 3 };
	char field[32];

	for (int i = 0; i < 5; i++) {
		int form = i >= 3;
		s[i] = seen_key(p, G_CAMERA, keys[i]);
		if (s[i] < 0)
			return; /* already reported */
		if (!s[i])
			continue;
		*(form ? &n_rvec : &n_look) += 1;
		if (!first[form] || s[i] < first[form]) {
			first[form] = s[i];
			first_i[form] = i;
		}
	}
	if (n_look && n_rvec) {
		int later = first[1] > first[0]; /* the form that was started second */
		snprintf(field, sizeof(field), "camera.%s", keys[first_i[later]]);
		add_error(p, first[later], field, "give either position, look_at, up or rvec, tvec, not both");
		return;
	}
	if (!n_look && !n_rvec) {
		if (p->group_line[G_CAMERA])
			add_error(p, p->group_line[G_CAMERA], "camera.position",
				  "camera pose missing: give position, look_at, up (or rvec, tvec)");
		return;
	}
	int lo = n_look ? 0 : 3, hi = n_look ? 3 : 5;
	for (int i = lo; i < hi; i++) {
		if (s[i])
			continue;
		snprintf(field, sizeof(field), "camera.%s", keys[i]);
		add_error(p, p->group_line[G_CAMERA], field, "missing: the pose needs %s",
			  n_look ? "position, look_at and up" : "rvec and tvec");
	}
	if (n_look == 3) {
		p->cfg->camera.pose = FACET_POSE_LOOKAT;
		check_lookat(p);
	} else if (n_rvec == 2) {
		p->cfg->camera.pose = FACET_POSE_RVEC;
	}
}

static void check_camera(struct parser *p)
{
	struct facet_camera_cfg *c = &p->cfg->camera;

	if (ok_key(p, G_CAMERA, "driver") && ok_key(p, G_CAMERA, "device") && !strcmp(c->driver, "replay") &&
	    !c->device[0] && p->group_line[G_CAMERA])
		add_error(p, line_key(p, G_CAMERA, "device"), "camera.device",
			  "required with driver = replay (the frame-set directory)");
	check_levels(p);
	if (ok_key(p, G_CAMERA, "projection") && ok_key(p, G_CAMERA, "pixel_mm") &&
	    c->projection == FACET_PROJ_ORTHOGRAPHIC && !(c->pixel_mm > 0))
		add_error(p, line_key(p, G_CAMERA, seen_key(p, G_CAMERA, "pixel_mm") ? "pixel_mm" : "projection"),
			  "camera.pixel_mm", "must be > 0 with projection = orthographic");
	check_pose(p);
}

static void check_sample(struct parser *p)
{
	struct facet_config *cfg = p->cfg;
	const int *r = cfg->sample.roi;

	cfg->sample.has_roi = seen_key(p, G_SAMPLE, "roi") > 0;
	if (!cfg->sample.has_roi || !ok_key(p, G_CAMERA, "width") || !ok_key(p, G_CAMERA, "height"))
		return;
	if ((long)r[0] + r[2] > cfg->camera.width || (long)r[1] + r[3] > cfg->camera.height)
		add_error(p, line_key(p, G_SAMPLE, "roi"), "sample.roi",
			  "must lie inside the %d x %d image (x + width <= %d, y + height <= %d)",
			  cfg->camera.width, cfg->camera.height, cfg->camera.width, cfg->camera.height);
}

static void check_fit(struct parser *p)
{
	struct facet_fit_cfg *f = &p->cfg->fit;
	int smin = seen_key(p, G_FIT, "sigma_min_deg"), smax = seen_key(p, G_FIT, "sigma_max_deg");

	if (smin >= 0 && smax >= 0 && f->sigma_min_deg >= f->sigma_max_deg) {
		if (smin)
			add_error(p, smin > smax ? smin : smax, "fit.sigma_min_deg",
				  "must be < fit.sigma_max_deg (%.15g) (got %.15g)", f->sigma_max_deg, f->sigma_min_deg);
		else
			add_error(p, smax, "fit.sigma_max_deg",
				  "must be > fit.sigma_min_deg (%.15g) (got %.15g)", f->sigma_min_deg, f->sigma_max_deg);
	}
	if (ok_key(p, G_FIT, "min_samples") && !p->bad_light && p->cfg->n_lights > 0 &&
	    f->min_samples > p->cfg->n_lights)
		add_error(p, line_key(p, G_FIT, "min_samples"), "fit.min_samples",
			  "%d is more than the number of lights (%d); each light gives one sample per pixel",
			  f->min_samples, p->cfg->n_lights);
}

static void light_error(struct parser *p, int i, const char *key, const char *fmt, ...)
	__attribute__((format(printf, 4, 5)));

static void light_error(struct parser *p, int i, const char *key, const char *fmt, ...)
{
	struct facet_light_cfg *l = &p->cfg->lights[i];
	char field[160], reason[FACET_ERR_MAX];
	int s = key ? seen_light(p, i, key) : 0;
	va_list ap;

	va_start(ap, fmt);
	vsnprintf(reason, sizeof(reason), fmt, ap);
	va_end(ap);
	if (key)
		snprintf(field, sizeof(field), "light.%s.%s", l->id, key);
	else
		snprintf(field, sizeof(field), "light.%s", l->id);
	add_error(p, s ? abs(s) : l->line_no, field, "%s", reason);
}

static void check_light_geometry(struct parser *p, int i)
{
	struct facet_light_cfg *l = &p->cfg->lights[i];
	int pos = seen_light(p, i, "position"), dir = seen_light(p, i, "direction");
	int aim = seen_light(p, i, "aim");

	if (pos < 0 || dir < 0 || aim < 0)
		return;
	if (!pos && !dir) {
		light_error(p, i, NULL, "needs position (point source) or direction (distant source)");
		return;
	}
	if (pos && dir) {
		light_error(p, i, "direction", "give position or direction, not both");
		return;
	}
	l->distant = dir > 0;
	l->has_aim = aim > 0;
	if (l->distant) {
		double n = norm3(l->direction);
		if (n == 0) {
			light_error(p, i, "direction", "must not be zero");
			return;
		}
		for (int k = 0; k < 3; k++)
			l->direction[k] /= n;
		if (aim)
			light_error(p, i, "aim", "only valid with position (a distant source has no axis)");
		return;
	}
	double d[3] = { l->aim[0] - l->position[0], l->aim[1] - l->position[1], l->aim[2] - l->position[2] };
	if (l->emission_exponent > 0 && norm3(d) == 0)
		light_error(p, i, aim ? "aim" : "position",
			    "the LED axis is undefined: aim (default 0, 0, 0) must differ from position");
}

/* "gpiochip0" and "/dev/gpiochip0" name the same chip; "17" and "017" the
 * same line. Labels and line names are compared as written. */
static bool same_gpio(const struct facet_light_cfg *a, const struct facet_light_cfg *b)
{
	const char *ca = a->gpio_chip, *cb = b->gpio_chip;
	long la, lb;

	if (!strncmp(ca, "/dev/", 5))
		ca += 5;
	if (!strncmp(cb, "/dev/", 5))
		cb += 5;
	if (strcmp(ca, cb))
		return false;
	if (facet_parse_long(a->gpio_line, &la) == 0 && facet_parse_long(b->gpio_line, &lb) == 0)
		return la == lb;
	return !strcmp(a->gpio_line, b->gpio_line);
}

static void check_light_gpio(struct parser *p, int i)
{
	struct facet_light_cfg *l = &p->cfg->lights[i];
	long off;

	if (!l->gpio_chip[0]) {
		light_error(p, i, "gpio_chip", "required with light_driver = gpiod");
		return;
	}
	if (!l->gpio_line[0]) {
		light_error(p, i, "gpio_line", "required with light_driver = gpiod");
		return;
	}
	if (facet_parse_long(l->gpio_line, &off) == 0 && off < 0) {
		light_error(p, i, "gpio_line", "must be a line offset >= 0 or a line name (got %ld)", off);
		return;
	}
	for (int j = 0; j < i; j++) {
		if (same_gpio(&p->cfg->lights[j], l)) {
			light_error(p, i, "gpio_line", "chip %s line %s is already used by light %s",
				    l->gpio_chip, l->gpio_line, p->cfg->lights[j].id);
			return;
		}
	}
}

static void check_lights(struct parser *p)
{
	struct facet_config *cfg = p->cfg;
	bool gpiod;

	if (!seen_key(p, G_ACQ, "light_driver") && ok_key(p, G_CAMERA, "driver"))
		cfg->acquisition.light_driver =
			strcmp(cfg->camera.driver, "replay") ? FACET_LIGHTS_GPIOD : FACET_LIGHTS_SIM;
	if (cfg->n_lights == 0 && !p->bad_light) {
		add_error(p, 0, "light", "no [light NAME] group: at least one light is required");
		return;
	}
	gpiod = cfg->acquisition.light_driver == FACET_LIGHTS_GPIOD && ok_key(p, G_ACQ, "light_driver") &&
		ok_key(p, G_CAMERA, "driver");
	for (int i = 0; i < cfg->n_lights; i++) {
		check_light_geometry(p, i);
		if (gpiod && seen_light(p, i, "gpio_chip") >= 0 && seen_light(p, i, "gpio_line") >= 0)
			check_light_gpio(p, i);
	}
}

static void check_daemon(struct parser *p)
{
	size_t max = sizeof(((struct sockaddr_un *)0)->sun_path) - 1;

	if (ok_key(p, G_DAEMON, "socket") && strlen(p->cfg->daemon.socket) > max)
		add_error(p, line_key(p, G_DAEMON, "socket"), "daemon.socket",
			  "is too long for a Unix socket (at most %zu bytes)", max);
}

/* [http]: listen is host:port ([v6]:port); only loopback goes without a token. */
static void check_http(struct parser *p)
{
	const struct facet_http_cfg *h = &p->cfg->http;
	int line = line_key(p, G_HTTP, "listen");
	bool loopback;

	if (!ok_key(p, G_HTTP, "listen") || !h->listen[0])
		return;
	if (facet_http_listen_parse(h->listen, NULL, 0, NULL, &loopback) < 0)
		add_error(p, line, "http.listen", "\"%s\" is not HOST:PORT (an IP address or "
			  "localhost, [IPv6]:PORT; port 1-65535)", h->listen);
	else if (!loopback && !h->token_file[0])
		add_error(p, line, "http.listen", "%s is not a loopback address: token_file is required",
			  h->listen);
	if (!h->tls_cert[0] != !h->tls_key[0])
		add_error(p, line_key(p, G_HTTP, h->tls_cert[0] ? "tls_cert" : "tls_key"), "http.tls",
			  "tls_cert and tls_key go together");
}

int facet_http_listen_parse(const char *listen, char *host, size_t host_len, int *port,
			    bool *loopback)
{
	char h[256];
	const char *colon, *start = listen, *end;
	struct in6_addr a6;
	struct in_addr a4;
	char *e;
	long pn;
	bool lo;

	if (listen[0] == '[') {
		end = strchr(listen, ']');
		if (!end || end[1] != ':')
			return -EINVAL;
		start = listen + 1;
		colon = end + 1;
	} else {
		colon = strrchr(listen, ':');
		if (!colon)
			return -EINVAL;
		end = colon;
	}
	if ((size_t)(end - start) >= sizeof(h) || end == start)
		return -EINVAL;
	memcpy(h, start, (size_t)(end - start));
	h[end - start] = '\0';
	errno = 0;
	pn = strtol(colon + 1, &e, 10);
	if (errno || *e || e == colon + 1 || pn < 1 || pn > 65535)
		return -EINVAL;
	if (!strcmp(h, "localhost"))
		snprintf(h, sizeof(h), "127.0.0.1");
	if (inet_pton(AF_INET, h, &a4) == 1)
		lo = (ntohl(a4.s_addr) >> 24) == 127;
	else if (listen[0] == '[' && inet_pton(AF_INET6, h, &a6) == 1)
		lo = IN6_IS_ADDR_LOOPBACK(&a6);
	else
		return -EINVAL;
	if (loopback)
		*loopback = lo;
	if (host)
		snprintf(host, host_len, "%s", h);
	if (port)
		*port = (int)pn;
	return 0;
}

int facet_mqtt_url_parse(const char *url, bool *tls, char *host, size_t host_len, int *port)
{
	const char *h, *colon;
	size_t n;
	long v = 0;

	if (!strncmp(url, "mqtt://", 7))
		*tls = false, h = url + 7;
	else if (!strncmp(url, "mqtts://", 8))
		*tls = true, h = url + 8;
	else
		return -EINVAL;
	colon = strrchr(h, ':');
	n = colon ? (size_t)(colon - h) : strlen(h);
	if (n == 0 || n >= host_len || strchr(h, '/') || strchr(h, '@'))
		return -EINVAL;
	memcpy(host, h, n);
	host[n] = 0;
	if (colon && (facet_parse_long(colon + 1, &v) < 0 || v < 1 || v > 65535))
		return -EINVAL;
	*port = colon ? (int)v : *tls ? 8883 : 1883;
	return 0;
}

static void check_mqtt(struct parser *p)
{
	char host[256];
	bool tls;
	int port;

	if (p->cfg->mqtt.broker[0] && ok_key(p, G_MQTT, "broker") &&
	    facet_mqtt_url_parse(p->cfg->mqtt.broker, &tls, host, sizeof(host), &port) < 0)
		add_error(p, line_key(p, G_MQTT, "broker"), "mqtt.broker",
			  "expected mqtt://HOST[:PORT] or mqtts://HOST[:PORT] (port 1 to 65535)");
}

/* ---- relative paths ---------------------------------------------------- */

/* Lexically: "a//b/./c/../d" -> "a/b/d". Works in place on an absolute path. */
static void clean_path(char *path)
{
	char *out = path, *in = path;

	while (*in) {
		while (*in == '/')
			in++;
		char *seg = in;
		while (*in && *in != '/')
			in++;
		size_t n = (size_t)(in - seg);
		if (n == 0 || (n == 1 && seg[0] == '.'))
			continue;
		if (n == 2 && seg[0] == '.' && seg[1] == '.') {
			while (out > path && *--out != '/')
				;
			continue;
		}
		*out++ = '/';
		memmove(out, seg, n);
		out += n;
	}
	if (out == path)
		*out++ = '/';
	*out = 0;
}

static void resolve_path(struct parser *p, enum cfg_group g, const char *key, char *path)
{
	char buf[2 * FACET_PATH_MAX + 2], field[96];

	if (!path[0] || path[0] == '/' || !ok_key(p, g, key))
		return;
	snprintf(buf, sizeof(buf), "%s/%s", p->cfg->dir, path);
	clean_path(buf);
	if (strlen(buf) >= FACET_PATH_MAX) {
		snprintf(field, sizeof(field), "%s.%s", facet_cfg_group_name(g), key);
		add_error(p, line_key(p, g, key), field, "path too long after adding the directory %s",
			  p->cfg->dir);
		return;
	}
	memset(path, 0, FACET_PATH_MAX); /* zero-filled: see parse_string() */
	memcpy(path, buf, strlen(buf));
}

static void resolve_paths(struct parser *p)
{
	struct facet_config *cfg = p->cfg;

	/* Only the replay device is a path; v4l2 names /dev nodes, others ids. */
	if (!strcmp(cfg->camera.driver, "replay"))
		resolve_path(p, G_CAMERA, "device", cfg->camera.device);
	for (size_t i = 0; i < facet_cfg_n_keys; i++) {
		const struct cfg_key *k = &facet_cfg_keys[i];
		if ((k->flags & KF_PATH) && k->group != G_LIGHT)
			resolve_path(p, k->group, k->name, (char *)cfg + k->offset);
	}
}

static void validate(struct parser *p)
{
	check_required(p);
	check_camera(p);
	check_sample(p);
	check_lights(p);
	check_fit(p);
	check_daemon(p);
	check_http(p);
	check_mqtt(p);
	resolve_paths(p);
}

/* ---- loading ----------------------------------------------------------- */

static int absolute_dir(const char *dir, char *out)
{
	char cwd[FACET_PATH_MAX];

	if (dir[0] == '/') {
		if (strlen(dir) >= FACET_PATH_MAX)
			return -ENAMETOOLONG;
		strcpy(out, dir);
	} else {
		if (!getcwd(cwd, sizeof(cwd)))
			return -errno;
		if (snprintf(out, FACET_PATH_MAX, "%s/%s", cwd, dir) >= FACET_PATH_MAX)
			return -ENAMETOOLONG;
	}
	clean_path(out);
	return 0;
}

static void parser_free(struct parser *p)
{
	free(p->raw);
	free(p->seen);
	free(p->light_seen);
	for (size_t i = 0; p->errs && i < p->n_errs; i++)
		free(p->errs[i].msg);
	free(p->errs);
}

static int parse(struct parser *p, const char *dir, struct facet_config **out,
		 struct facet_config_errors *errs)
{
	struct facet_config *cfg = calloc(1, sizeof(*cfg));
	int r, rc;

	p->group = GROUP_NONE;
	p->seen = calloc(facet_cfg_n_keys, sizeof(int));
	if (!cfg || !p->seen) {
		free(cfg);
		return -ENOMEM;
	}
	p->cfg = cfg;
	facet_config_defaults(cfg);
	snprintf(cfg->path, sizeof(cfg->path), "%s", p->f ? p->name : "");
	r = absolute_dir(dir, cfg->dir);
	if (r < 0)
		add_error(p, 0, "path", "cannot resolve directory '%.200s': %s", dir, strerror(-r));
	rc = ini_parse_stream(reader, p, handler, p);
	if (rc == -2)
		p->oom = true;
	else if (rc > 0 && p->n_errs == 0)
		add_error(p, rc, "syntax", "not understood");
	if (p->read_errno)
		add_error(p, p->line + 1, "file", "cannot read: %s", strerror(p->read_errno));
	else if (!p->too_big)
		validate(p); /* on a half-read file it would only add noise */
	r = p->oom ? -ENOMEM : p->n_errs ? -EINVAL : 0;
	hand_over_errors(p, errs);
	if (r < 0) {
		facet_config_free(cfg);
		return r;
	}
	*out = cfg;
	return 0;
}

static void dir_of(const char *path, char *dir, size_t len)
{
	const char *slash = strrchr(path, '/');

	if (!slash)
		snprintf(dir, len, ".");
	else if (slash == path)
		snprintf(dir, len, "/");
	else
		snprintf(dir, len, "%.*s", (int)(slash - path), path);
}

/* "FILE: cannot open: REASON" (reason NULL: the errno's text). */
static int file_error(const char *path, int code, const char *reason, struct facet_config_errors *errs)
{
	char *msg;

	if (errs && asprintf(&msg, "%s: cannot open: %s", path, reason ? reason : strerror(-code)) >= 0 &&
	    errors_append(errs, msg) < 0)
		free(msg);
	return code;
}

int facet_config_load(const char *path, struct facet_config **out,
		      struct facet_config_errors *errs)
{
	struct parser p = { .name = path };
	char dir[FACET_PATH_MAX];
	struct stat st;
	int r;

	*out = NULL;
	if (strlen(path) >= FACET_PATH_MAX)
		return file_error(path, -ENAMETOOLONG, NULL, errs);
	p.f = fopen(path, "re");
	if (!p.f)
		return file_error(path, -errno, NULL, errs);
	if (fstat(fileno(p.f), &st) == 0 && !S_ISREG(st.st_mode) && !S_ISFIFO(st.st_mode)) {
		fclose(p.f);
		/* a directory, or a device such as /dev/zero that never ends */
		if (S_ISDIR(st.st_mode))
			return file_error(path, -EISDIR, NULL, errs);
		return file_error(path, -EINVAL, "not a regular file", errs);
	}
	dir_of(path, dir, sizeof(dir));
	r = parse(&p, dir, out, errs);
	fclose(p.f);
	parser_free(&p);
	return r;
}

int facet_config_load_string(const char *text, const char *name, const char *dir,
			     struct facet_config **out, struct facet_config_errors *errs)
{
	struct parser p = { .name = name ? name : "<string>", .text = text ? text : "" };
	int r;

	*out = NULL;
	r = parse(&p, dir ? dir : ".", out, errs);
	parser_free(&p);
	return r;
}

/* ---- dump, copy, compare ----------------------------------------------- */

/* Keys that are part of the effective configuration given the flags that
 * pick a form: one pose, position or direction, optional roi and aim. */
static bool key_in_effect(const struct cfg_key *k, const struct facet_config *cfg,
			  const struct facet_light_cfg *l)
{
	bool lookat = cfg->camera.pose == FACET_POSE_LOOKAT;

	if (k->group == G_CAMERA) {
		if (!strcmp(k->name, "position") || !strcmp(k->name, "look_at") || !strcmp(k->name, "up"))
			return lookat;
		if (!strcmp(k->name, "rvec") || !strcmp(k->name, "tvec"))
			return !lookat;
	}
	if (k->group == G_SAMPLE && !strcmp(k->name, "roi"))
		return cfg->sample.has_roi;
	if (k->group == G_LIGHT) {
		if (!strcmp(k->name, "position"))
			return !l->distant;
		if (!strcmp(k->name, "direction"))
			return l->distant;
		if (!strcmp(k->name, "aim"))
			return l->has_aim && !l->distant;
	}
	return true;
}

static int dump_keys(const struct facet_config *cfg, const struct facet_light_cfg *l,
		     enum cfg_group g, FILE *f)
{
	char buf[FACET_PATH_MAX + 64];
	const void *base = l ? (const void *)l : (const void *)cfg;

	if (l) {
		if (!valid_id(l->id))
			return -EINVAL;
		fprintf(f, "\n[light %s]\n", l->id);
	} else {
		fprintf(f, "\n[%s]\n", facet_cfg_group_name(g));
	}
	for (size_t i = 0; i < facet_cfg_n_keys; i++) {
		const struct cfg_key *k = &facet_cfg_keys[i];
		int r;
		if (k->group != g || !key_in_effect(k, cfg, l))
			continue;
		r = facet_cfg_format_value(k, base, buf, sizeof(buf));
		if (r < 0)
			return r;
		fprintf(f, "%s =%s%s\n", k->name, buf[0] ? " " : "", buf);
	}
	return 0;
}

static locale_t c_loc;

static void make_c_locale(void)
{
	c_loc = newlocale(LC_NUMERIC_MASK, "C", (locale_t)0);
}

static locale_t c_numeric(void)
{
	static pthread_once_t once = PTHREAD_ONCE_INIT;
	pthread_once(&once, make_c_locale);
	return c_loc;
}

static int dump_all(const struct facet_config *cfg, FILE *f)
{
	static const enum cfg_group after[] = { G_ACQ, G_FIT, G_OUTPUT, G_DAEMON, G_HTTP, G_MQTT };
	int r;

	fprintf(f, "# facet configuration: effective values, defaults included\n");
	if (cfg->path[0])
		fprintf(f, "# loaded from %s\n", cfg->path);
	if ((r = dump_keys(cfg, NULL, G_CAMERA, f)) < 0 || (r = dump_keys(cfg, NULL, G_SAMPLE, f)) < 0)
		return r;
	for (int i = 0; i < cfg->n_lights; i++)
		if ((r = dump_keys(cfg, &cfg->lights[i], G_LIGHT, f)) < 0)
			return r;
	for (size_t i = 0; i < sizeof(after) / sizeof(after[0]); i++)
		if ((r = dump_keys(cfg, NULL, after[i], f)) < 0)
			return r;
	return 0;
}

int facet_config_dump(const struct facet_config *cfg, FILE *f)
{
	locale_t c = c_numeric(), old = (locale_t)0;
	int r;

	if (c)
		old = uselocale(c); /* "%g" writes '.' whatever the process locale */
	r = dump_all(cfg, f);
	if (c)
		uselocale(old);
	if (r == 0 && (fflush(f) != 0 || ferror(f)))
		r = -EIO;
	return r;
}

struct facet_config *facet_config_dup(const struct facet_config *cfg)
{
	struct facet_config *d = malloc(sizeof(*d));

	if (!d)
		return NULL;
	memcpy(d, cfg, sizeof(*d));
	d->lights = NULL;
	if (cfg->n_lights > 0) {
		d->lights = malloc((size_t)cfg->n_lights * sizeof(*d->lights));
		if (!d->lights) {
			free(d);
			return NULL;
		}
		memcpy(d->lights, cfg->lights, (size_t)cfg->n_lights * sizeof(*d->lights));
	}
	return d;
}

void facet_config_free(struct facet_config *cfg)
{
	if (!cfg)
		return;
	free(cfg->lights);
	free(cfg);
}

int facet_config_light_index(const struct facet_config *cfg, const char *id)
{
	for (int i = 0; cfg && id && i < cfg->n_lights; i++)
		if (!strcmp(cfg->lights[i].id, id))
			return i;
	return -1;
}

static bool lights_equal(const struct facet_config *a, const struct facet_light_cfg *la,
			 const struct facet_light_cfg *lb)
{
	if (strcmp(la->id, lb->id) || la->distant != lb->distant || la->has_aim != lb->has_aim)
		return false;
	for (size_t i = 0; i < facet_cfg_n_keys; i++) {
		const struct cfg_key *k = &facet_cfg_keys[i];
		if (k->group == G_LIGHT && key_in_effect(k, a, la) && !facet_cfg_value_equal(k, la, lb))
			return false;
	}
	return true;
}

bool facet_config_equal(const struct facet_config *a, const struct facet_config *b)
{
	if (a->camera.pose != b->camera.pose || a->sample.has_roi != b->sample.has_roi ||
	    a->n_lights != b->n_lights)
		return false;
	for (size_t i = 0; i < facet_cfg_n_keys; i++) {
		const struct cfg_key *k = &facet_cfg_keys[i];
		if (k->group != G_LIGHT && key_in_effect(k, a, NULL) && !facet_cfg_value_equal(k, a, b))
			return false;
	}
	for (int i = 0; i < a->n_lights; i++)
		if (!lights_equal(a, &a->lights[i], &b->lights[i]))
			return false;
	return true;
}
