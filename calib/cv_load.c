/* OpenCV on demand: the table of calib/cv_shim.h from the module
 * facet-opencv (common/module.h), looked up once per call site's use. */
#include "calib/cv_shim.h"
#include "common/module.h"

const struct facet_cv_ops *facet_cv(const char *what, struct facet_err *err)
{
	const void *p;

	if (facet_module_sym("facet-opencv", "facet_cv_opencv", what, &p, err) < 0)
		return NULL;
	return p;
}
