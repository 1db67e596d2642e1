/* facet's version: one number for the CLI, facetd, report.json and the
 * Software tag of the maps. */
#ifndef FACET_COMMON_VERSION_H
#define FACET_COMMON_VERSION_H

#define FACET_VERSION "0.1"

#endif
