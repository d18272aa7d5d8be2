/* Table of the generated functions, for the C test driver (formlearn_sym). */
#ifndef FL_REGISTRY_H
#define FL_REGISTRY_H
#include "fl_blocks.h"
#include "fl_firmware.h"

typedef struct {
  const char* name;
  int (*eval)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
  int (*work)(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
  casadi_int (*n_in)(void);
  casadi_int (*n_out)(void);
  const casadi_int* (*sparsity_in)(casadi_int i);
  const casadi_int* (*sparsity_out)(casadi_int i);
} fl_function_entry;

extern const fl_function_entry fl_registry[];
extern const int fl_registry_size;

#endif /* FL_REGISTRY_H */
