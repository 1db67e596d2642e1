/* In-place update of facet.conf keys (`--write-config`): the user's
 * comments, blank lines, order and every other line stay byte for byte. */
#include "calib/calib.h"

#include <ctype.h>
#include <errno.h>
#include <fcntl.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

struct lines {
	char **v;
	size_t n, cap;
};

static void lines_free(struct lines *l)
{
	for (size_t i = 0; i < l->n; i++)
		free(l->v[i]);
	free(l->v);
}

static int lines_insert(struct lines *l, size_t at, char *s)
{
	if (!s)
		return -ENOMEM;
	if (l->n == l->cap) {
		size_t cap = l->cap ? 2 * l->cap : 64;
		char **q = realloc(l->v, cap * sizeof(*q));
		if (!q) {
			free(s);
			return -ENOMEM;
		}
		l->v = q;
		l->cap = cap;
	}
	memmove(l->v + at + 1, l->v + at, (l->n - at) * sizeof(*l->v));
	l->v[at] = s;
	l->n++;
	return 0;
}

static int read_lines(const char *path, struct lines *l, struct facet_err *err)
{
	FILE *f = fopen(path, "re");
	char *buf = NULL;
	size_t cap = 0;
	ssize_t len;
	if (!f)
		return facet_err_set(err, -errno, "%s: %s", path, strerror(errno));
	while ((len = getline(&buf, &cap, f)) >= 0) {
		if (len > 0 && buf[len - 1] == '\n')
			buf[len - 1] = '\0';
		if (lines_insert(l, l->n, strdup(buf))) {
			free(buf);
			fclose(f);
			return facet_err_set(err, -ENOMEM, "out of memory");
		}
	}
	free(buf);
	fclose(f);
	return 0;
}

/* "[ light   L1 ]" -> "light L1"; returns 0 when s is a group header. */
static int header_name(const char *s, char *out, size_t n)
{
	while (isspace((unsigned char)*s))
		s++;
	if (*s != '[')
		return -1;
	const char *e = strchr(s, ']');
	if (!e)
		return -1;
	size_t k = 0;
	bool space = false;
	for (const char *p = s + 1; p < e && k + 1 < n; p++) {
		if (isspace((unsigned char)*p)) {
			space = k > 0;
			continue;
		}
		if (space && k + 2 < n)
			out[k++] = ' ';
		space = false;
		out[k++] = *p;
	}
	out[k] = '\0';
	return 0;
}

/* Is s a "key = value" line for this key? */
static bool is_key_line(const char *s, const char *key)
{
	while (isspace((unsigned char)*s))
		s++;
	size_t kl = strlen(key);
	if (strncmp(s, key, kl))
		return false;
	s += kl;
	while (isspace((unsigned char)*s))
		s++;
	return *s == '=';
}

/* New text for an existing key line: indentation, key and '=' spacing and
 * any trailing " # comment" kept; only the value changes. */
static char *replace_value(const char *line, const char *value)
{
	const char *eq = strchr(line, '=');
	const char *v = eq + 1;
	while (*v == ' ' || *v == '\t')
		v++;
	const char *comment = NULL;
	for (const char *p = v; *p; p++)
		if (*p == '#' && p > v && isspace((unsigned char)p[-1])) {
			comment = p;
			break;
		}
	char *out = NULL;
	int pre = (int)(v - line);
	if (v == eq + 1)
		pre = (int)(eq + 1 - line); /* "key=value": keep it tight */
	if (asprintf(&out, "%.*s%s%s%s", pre, line, value, comment ? "  " : "", comment ? comment : "") < 0)
		return NULL;
	return out;
}

static char *key_line(const char *key, const char *value)
{
	char *out = NULL;
	return asprintf(&out, "%s = %s", key, value) < 0 ? NULL : out;
}

static int apply(struct lines *l, const char *group, const struct facet_conf_kv *kv, int n)
{
	char name[256];
	size_t start = l->n, end = l->n;
	for (size_t i = 0; i < l->n; i++) {
		if (header_name(l->v[i], name, sizeof(name)))
			continue;
		if (start < l->n) {
			end = i;
			break;
		}
		if (!strcmp(name, group))
			start = i;
	}
	if (start == l->n) {
		char *hdr = NULL;
		if ((l->n && l->v[l->n - 1][0] && lines_insert(l, l->n, strdup(""))) ||
		    asprintf(&hdr, "[%s]", group) < 0 || lines_insert(l, l->n, hdr))
			return -ENOMEM;
		start = l->n - 1;
		end = l->n;
	}
	size_t ins = 0; /* missing keys go right after the header, in order */
	for (int k = 0; k < n; k++) {
		bool done = false;
		for (size_t i = start + 1; i < end; i++) {
			if (!is_key_line(l->v[i], kv[k].key))
				continue;
			char *s = NULL;
			if (kv[k].value)
				s = replace_value(l->v[i], kv[k].value);
			else if (asprintf(&s, "# %s", l->v[i]) < 0)
				s = NULL;
			if (!s)
				return -ENOMEM;
			free(l->v[i]);
			l->v[i] = s;
			done = true;
		}
		if (!done && kv[k].value) {
			if (lines_insert(l, start + 1 + ins++, key_line(kv[k].key, kv[k].value)))
				return -ENOMEM;
			end++;
		}
	}
	return 0;
}

static int write_atomic(const char *path, const struct lines *l, struct facet_err *err)
{
	char *tmp = NULL;
	struct stat st;
	if (asprintf(&tmp, "%s.tmp.XXXXXX", path) < 0)
		return facet_err_set(err, -ENOMEM, "out of memory");
	int fd = mkostemp(tmp, O_CLOEXEC);
	if (fd < 0) {
		int e = errno;
		free(tmp);
		return facet_err_set(err, -e, "%s: cannot create a temporary file beside it: %s", path, strerror(e));
	}
	if (!stat(path, &st))
		(void)fchmod(fd, st.st_mode & 07777);
	FILE *f = fdopen(fd, "w");
	int rc = 0;
	if (!f) {
		close(fd);
		rc = -errno;
	} else {
		for (size_t i = 0; i < l->n; i++)
			fprintf(f, "%s\n", l->v[i]);
		if (fflush(f) || fsync(fileno(f)))
			rc = -errno;
		if (fclose(f) && !rc)
			rc = -errno;
	}
	if (!rc && rename(tmp, path))
		rc = -errno;
	if (rc) {
		unlink(tmp);
		facet_err_set(err, rc, "%s: cannot write: %s", path, strerror(-rc));
	}
	free(tmp);
	return rc;
}

int facet_conf_update(const char *path, const char *group, const struct facet_conf_kv *kv, int n,
		      struct facet_err *err)
{
	struct lines l = { 0 };
	int rc = read_lines(path, &l, err);
	if (!rc && apply(&l, group, kv, n))
		rc = facet_err_set(err, -ENOMEM, "out of memory");
	if (!rc)
		rc = write_atomic(path, &l, err);
	lines_free(&l);
	return rc;
}
