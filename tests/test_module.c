/* Modules (common/module.h): where they are looked up, the one-line error
 * for a missing or broken module naming the driver and the file, and the
 * registry's drivers that live in modules, loaded from this build tree. */
#include <errno.h>
#include <limits.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <cmocka.h>

#include "common/module.h"
#include "config/config.h"
#include "drivers/camera.h"

static char tmp[64];

static void write_file(const char *path, const char *text)
{
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs(text, f);
	assert_int_equal(fclose(f), 0);
}

/* build/tests/test_module -> build/lib/facet */
static void build_tree_dir(char *buf, size_t n)
{
	char exe[PATH_MAX];
	ssize_t len = readlink("/proc/self/exe", exe, sizeof(exe) - 1);
	assert_true(len > 0);
	exe[len] = '\0';
	*strrchr(exe, '/') = '\0';
	*strrchr(exe, '/') = '\0';
	snprintf(buf, n, "%s/lib/facet", exe);
}

static void test_missing_module(void **state)
{
	struct facet_err err = { "" };
	char want[256];
	const void *p = &err;
	(void)state;

	assert_int_equal(setenv("FACET_MODULE_DIR", tmp, 1), 0);
	assert_int_equal(facet_module_sym("facet-nonesuch", "x", "camera driver nonesuch", &p, &err), -ELIBACC);
	assert_null(p);
	snprintf(want, sizeof(want), "camera driver nonesuch: cannot load %s/facet-nonesuch.so: "
		 "No such file or directory", tmp);
	assert_string_equal(err.msg, want);
	assert_null(strchr(err.msg, '\n'));
}

static void test_broken_module(void **state)
{
	struct facet_err err = { "" };
	char path[128], want[256];
	const void *p;
	(void)state;

	snprintf(path, sizeof(path), "%s/facet-broken.so", tmp);
	write_file(path, "not an ELF file\n");
	assert_int_equal(setenv("FACET_MODULE_DIR", tmp, 1), 0);
	assert_int_equal(facet_module_sym("facet-broken", "x", "camera driver broken", &p, &err), -ELIBBAD);
	snprintf(want, sizeof(want), "camera driver broken: cannot load %s: ", path);
	assert_memory_equal(err.msg, want, strlen(want));
	assert_true(strlen(err.msg) > strlen(want));      /* the loader's reason follows */
	assert_null(strstr(err.msg + strlen(want), path)); /* and names the file only once */
	assert_null(strchr(err.msg, '\n'));
	unlink(path);
}

static void test_path(void **state)
{
	char got[PATH_MAX + 64], want[PATH_MAX + 64], dir[PATH_MAX + 32];
	(void)state;

	assert_int_equal(setenv("FACET_MODULE_DIR", "/opt/x", 1), 0);
	facet_module_path("facet-aravis", got, sizeof(got));
	assert_string_equal(got, "/opt/x/facet-aravis.so");
	assert_int_equal(unsetenv("FACET_MODULE_DIR"), 0);
	build_tree_dir(dir, sizeof(dir));
	if (access(dir, F_OK) < 0) {
		/* a build without any module has no build/lib/facet */
		facet_module_path("facet-aravis", got, sizeof(got));
		assert_int_equal(got[0], '/');
		assert_string_equal(got + strlen(got) - strlen("/facet/facet-aravis.so"),
				    "/facet/facet-aravis.so");
		return;
	}
	snprintf(want, sizeof(want), "%s/facet-aravis.so", dir);
	facet_module_path("facet-aravis", got, sizeof(got));
	assert_string_equal(got, want);
}

/* The registry's aravis driver, from build/lib/facet, or its one-line
 * error when the module directory lacks it. */
static void test_aravis_registry(void **state)
{
	struct facet_config cfg;
	struct facet_camera *cam = NULL;
	struct facet_err err = { "" };
	char want[256];
	(void)state;

	facet_config_defaults(&cfg);
	snprintf(cfg.camera.driver, sizeof(cfg.camera.driver), "aravis");
#if defined(FACET_HAVE_ARAVIS)
	assert_int_equal(setenv("FACET_MODULE_DIR", tmp, 1), 0);
	assert_int_equal(facet_camera_open(&cfg, &cam, &err), -ELIBACC);
	assert_null(cam);
	snprintf(want, sizeof(want), "camera driver aravis: cannot load %s/facet-aravis.so: "
		 "No such file or directory", tmp);
	assert_string_equal(err.msg, want);
	assert_null(facet_camera_driver("aravis"));
	assert_int_equal(unsetenv("FACET_MODULE_DIR"), 0);
	const struct facet_camera_ops *ops = facet_camera_driver("aravis");
	assert_non_null(ops);
	assert_string_equal(ops->name, "aravis");
	assert_ptr_equal(facet_camera_driver("aravis"), ops);   /* loaded once */
#else
	assert_int_equal(facet_camera_open(&cfg, &cam, &err), -ENOTSUP);
	assert_string_equal(err.msg, "camera: driver aravis not built into this facet");
	(void)want;
#endif
	snprintf(cfg.camera.driver, sizeof(cfg.camera.driver), "nonesuch");
	assert_int_equal(facet_camera_open(&cfg, &cam, &err), -EINVAL);
	assert_string_equal(err.msg, "camera: unknown driver 'nonesuch'");
	free(cfg.lights);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_missing_module),
		cmocka_unit_test(test_broken_module),
		cmocka_unit_test(test_path),
		cmocka_unit_test(test_aravis_registry),
	};
	int r;

	snprintf(tmp, sizeof(tmp), "/tmp/facet-module-XXXXXX");
	if (!mkdtemp(tmp))
		return 1;
	r = cmocka_run_group_tests(tests, NULL, NULL);
	rmdir(tmp);
	return r;
}
