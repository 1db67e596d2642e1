/* The table of facet.conf keys (internal to config/).
 *
 * One row per key: where it lives, its type, bounds and default. Parsing,
 * defaults, validation of single values, the dump and the equality test in
 * config.c all walk this table, so a new key is one new row. */
#ifndef FACET_CONFIG_KEYS_H
#define FACET_CONFIG_KEYS_H

#include <stdbool.h>
#include <stddef.h>

#include "config/config.h"

enum cfg_group {
	G_CAMERA,
	G_SAMPLE,
	G_LIGHT, /* [light NAME]: offsets are into struct facet_light_cfg */
	G_ACQ,
	G_FIT,
	G_OUTPUT,
	G_DAEMON,
	G_HTTP,
	G_MQTT,
	G_COUNT,
};

enum cfg_type {
	T_INT,    /* int */
	T_LLONG,  /* long long */
	T_OCTAL,  /* int, written in octal in the file (0660) */
	T_DOUBLE, /* double */
	T_BOOL,   /* bool */
	T_STRING, /* char[size] */
	T_CHOICE, /* char[size], one of choices */
	T_ENUM,   /* enum stored as int: index into choices */
	T_DLIST,  /* double[size], min_count..size values; count at aux (or zero-filled) */
	T_INT4,   /* int[4]: x, y, width, height */
};

#define KF_REQUIRED 0x01u /* must appear in the file (def is only for facet_config_defaults) */
#define KF_MIN_EXCL 0x02u /* bound min is exclusive */
#define KF_MAX_EXCL 0x04u /* bound max is exclusive */
#define KF_PATH     0x08u /* relative path: resolved against the file's directory */
#define KF_NONEMPTY 0x10u /* string must not be empty */
#define KF_DISTINCT 0x20u /* list values must be distinct */
#define KF_COUNT    0x40u /* T_DLIST: aux is the offset of an int count */

struct cfg_key {
	enum cfg_group group;
	const char *name;
	enum cfg_type type;
	unsigned flags;
	double min, max;       /* bounds of the value (each element of a list) */
	size_t offset;         /* into struct facet_config, or facet_light_cfg for G_LIGHT */
	size_t size;           /* T_STRING/T_CHOICE: buffer size; T_DLIST: most values */
	size_t aux;            /* T_DLIST with KF_COUNT: offset of the int count */
	int min_count;         /* T_DLIST: fewest values */
	const char *const *choices; /* T_CHOICE/T_ENUM: NULL-terminated */
	const char *def;       /* default in file syntax; NULL: none or derived */
	const char *doc;       /* one line for docs and --help */
};

extern const struct cfg_key facet_cfg_keys[];
extern const size_t facet_cfg_n_keys;

const char *facet_cfg_group_name(enum cfg_group g);

/* Index of the key name in group g, or -1. */
int facet_cfg_find(enum cfg_group g, const char *name);

/* Parses value into the field of k in base (struct facet_config or
 * facet_light_cfg). On error the field is left as it was, 'why' gets the
 * reason (no prefix) and -EINVAL is returned. */
int facet_cfg_parse_value(const struct cfg_key *k, void *base, const char *value,
			  char *why, size_t why_len);

/* Formats the field in file syntax (C locale must be in force). Returns
 * 0, or -EINVAL when a string cannot be written back unchanged, or
 * -ENAMETOOLONG when buf is too small. */
int facet_cfg_format_value(const struct cfg_key *k, const void *base, char *buf, size_t len);

bool facet_cfg_value_equal(const struct cfg_key *k, const void *a, const void *b);

/* "must be between 1 and 65535" and the like. */
void facet_cfg_describe_bounds(const struct cfg_key *k, char *buf, size_t len);

#endif
