/* Module loading (common/module.h): one dlopen() per module and process,
 * looked up beside the executable first so that a build tree and a
 * relocated install use their own modules. */
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "common/module.h"

#ifndef FACET_MODULE_DIR
#define FACET_MODULE_DIR "/usr/local/lib/facet"
#endif

#define MAX_MODULES 8

struct loaded {
	char name[64];
	void *handle;
};

static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static struct loaded loaded[MAX_MODULES];
static int n_loaded;

static bool is_dir(const char *path)
{
	struct stat st;
	return stat(path, &st) == 0 && S_ISDIR(st.st_mode);
}

/* DIR/lib/facet or PARENT/lib/facet (PARENT: DIR's parent) beside the
 * executable DIR/NAME, into buf. */
static bool beside_exe(char *buf, size_t n)
{
	char exe[PATH_MAX];
	ssize_t len = readlink("/proc/self/exe", exe, sizeof(exe) - 1);
	char *slash;

	if (len <= 0)
		return false;
	exe[len] = '\0';
	for (int up = 0; up < 2; up++) {
		int k;

		slash = strrchr(exe, '/');
		if (!slash)
			return false;
		*slash = '\0';
		k = snprintf(buf, n, "%s/lib/facet", exe);
		if (k > 0 && (size_t)k < n && is_dir(buf))
			return true;
	}
	return false;
}

static void module_dir(char *buf, size_t n)
{
	const char *env = getenv("FACET_MODULE_DIR");

	if (env && env[0])
		snprintf(buf, n, "%s", env);
	else if (!beside_exe(buf, n))
		snprintf(buf, n, "%s", FACET_MODULE_DIR);
}

void facet_module_path(const char *name, char *buf, size_t n)
{
	char dir[PATH_MAX];

	module_dir(dir, sizeof(dir));
	snprintf(buf, n, "%s/%s.so", dir, name);
}

/* dlerror() begins with the file name: drop it, the message names it once. */
static const char *reason(const char *path)
{
	const char *e = dlerror();
	size_t n = strlen(path);

	if (!e)
		return "unknown error";
	if (!strncmp(e, path, n) && !strncmp(e + n, ": ", 2))
		return e + n + 2;
	return e;
}

static int open_module(const char *name, const char *what, void **out, struct facet_err *err)
{
	char path[PATH_MAX + 80];
	const char *abi;
	void *h;

	facet_module_path(name, path, sizeof(path));
	if (access(path, F_OK) < 0)
		return facet_err_set(err, -ELIBACC, "%s: cannot load %s: %s", what, path, strerror(errno));
	h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
	if (!h)
		return facet_err_set(err, -ELIBBAD, "%s: cannot load %s: %s", what, path, reason(path));
	abi = dlsym(h, "facet_module_abi");
	if (!abi || strcmp(abi, FACET_MODULE_ABI)) {
		/* Another build's module: its tables may not match ours. */
		int r = facet_err_set(err, -ELIBBAD, "%s: %s is from another build (\"%s\", want \"%s\")",
				      what, path, abi ? abi : "no facet_module_abi", FACET_MODULE_ABI);
		dlclose(h);
		return r;
	}
	*out = h;
	return 0;
}

static int find_or_open(const char *name, const char *what, void **out, struct facet_err *err)
{
	int r = 0;

	if (strlen(name) >= sizeof(loaded[0].name))
		return facet_err_set(err, -EINVAL, "%s: module name '%s' too long", what, name);
	pthread_mutex_lock(&lock);
	for (int i = 0; i < n_loaded; i++) {
		if (!strcmp(loaded[i].name, name)) {
			*out = loaded[i].handle;
			goto done;
		}
	}
	if (n_loaded == MAX_MODULES) {
		r = facet_err_set(err, -ENOMEM, "%s: too many modules", what);
		goto done;
	}
	r = open_module(name, what, out, err);
	if (r == 0) {
		snprintf(loaded[n_loaded].name, sizeof(loaded[0].name), "%s", name);
		loaded[n_loaded++].handle = *out;
	}
done:
	pthread_mutex_unlock(&lock);
	return r;
}

int facet_module_sym(const char *name, const char *symbol, const char *what, const void **addr,
		     struct facet_err *err)
{
	void *h;
	const void *p;
	int r = find_or_open(name, what, &h, err);

	*addr = NULL;
	if (r < 0)
		return r;
	p = dlsym(h, symbol);
	if (!p)
		return facet_err_set(err, -ENOSYS, "%s: module %s.so has no symbol %s", what, name, symbol);
	*addr = p;
	return 0;
}
