/* Modules: the drivers and shims over heavy optional libraries (Aravis,
 * libcamera, OpenCV) are shared objects that facet and facetd load with
 * dlopen() the first time one is used, so that a process that never opens
 * such a camera nor calibrates does not pay for mapping and relocating
 * those libraries at every start (docs/architecture.md, "Modules").
 *
 * A module NAME is the file NAME.so in the module directory:
 *   $FACET_MODULE_DIR when set (and then only there), else
 *   DIR/lib/facet or DIR/../lib/facet (as a path without ".."), whichever
 *   exists first, where DIR
 *   holds the running executable (the build tree: build/facet and
 *   build/tests/test_x both find build/lib/facet; an installed
 *   PREFIX/bin/facet finds PREFIX/lib/facet, also under a DESTDIR), else
 *   the directory compiled in (make install's LIBDIR/facet).
 * Every module exports facet_module_abi, the FACET_MODULE_ABI it was built
 * with: a module from another build is refused, not called. Loaded
 * modules stay loaded until the process ends. Thread-safe. */
#ifndef FACET_COMMON_MODULE_H
#define FACET_COMMON_MODULE_H

#include "common/err.h"
#include "common/version.h"

/* Changes whenever an ops table or shim interface changes shape. */
#define FACET_MODULE_ABI "facet " FACET_VERSION " modules 1"

/* What a module exports (its ops table, facet_module_abi): declared with
 * it, since modules are compiled with -fvisibility=hidden. */
#define FACET_MODULE_EXPORT __attribute__((visibility("default")))

/* Defined by each module. */
#define FACET_MODULE_DEFINE_ABI                                  \
	extern FACET_MODULE_EXPORT const char facet_module_abi[]; \
	const char facet_module_abi[] = FACET_MODULE_ABI

/* Loads module name once and stores the address of symbol in *addr.
 * what names the user of the module in the one-line error, e.g.
 * "camera driver aravis": "camera driver aravis: cannot load
 * /usr/lib/facet/facet-aravis.so: cannot open shared object file: No such
 * file or directory". Returns 0, -ELIBACC (no such file), -ELIBBAD (not
 * loadable, or from another build) or -ENOSYS (symbol missing). */
int facet_module_sym(const char *name, const char *symbol, const char *what, const void **addr,
		     struct facet_err *err);

/* The file that facet_module_sym() loads for name, into buf (n bytes). */
void facet_module_path(const char *name, char *buf, size_t n);

#endif
