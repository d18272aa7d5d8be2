/* fl_registry_select.h: the registry of generated functions a host harness iterates,
 * double precision by default, single precision when built with -DFL_F32.
 * Shared by test_functions.c and bench_step.c. */
#ifndef FL_REGISTRY_SELECT_H
#define FL_REGISTRY_SELECT_H

#ifdef FL_F32
#include "fl_registry_f32.h"
#define REGISTRY fl_registry_f32
#define REGISTRY_SIZE fl_registry_f32_size
#else
#include "fl_registry.h"
#define REGISTRY fl_registry
#define REGISTRY_SIZE fl_registry_size
#endif

#endif /* FL_REGISTRY_SELECT_H */
