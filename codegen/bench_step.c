/* bench_step: cost of one firmware step on the host.
 *
 * Usage: bench_step VECTORS FUNCTION [STEPS [REPEATS]]
 *
 * Reads the first point of FUNCTION from VECTORS (the format of test_functions.c; the
 * benchmark writes a realistic closed-loop state there), then calls FUNCTION STEPS
 * times, REPEATS times, and prints the best ns per call. Under valgrind --tool=callgrind
 * with --toggle-collect=FUNCTION, Ir / STEPS is the instruction count per step.
 * Built with -DFL_F32 it times the single-precision registry.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "flvec.h"

#include "fl_registry_select.h"

#define MAX_VALUES 8192
#define MAX_WORK 32768
#define MAX_PTR 256

static casadi_real w_buf[MAX_WORK];
static casadi_int iw_buf[MAX_WORK];
static const casadi_real* arg_buf[MAX_PTR];
static casadi_real* res_buf[MAX_PTR];
static casadi_real in_vals[MAX_VALUES];
static casadi_real out_vals[MAX_VALUES];
static double in_file[MAX_VALUES], out_file[MAX_VALUES];

static double now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static int load_point(const char* path, const char* fname, flvec_header* h) {
  int n_functions, fi;
  FILE* fp = flvec_open(path, &n_functions);
  if (!fp) return 1;
  for (fi = 0; fi < n_functions; ++fi) {
    if (flvec_header_read(fp, h) != 0) break;
    if (strcmp(h->name, fname) == 0) {
      long j;
      if (h->tot_in > MAX_VALUES || h->tot_out > MAX_VALUES ||
          flvec_point(fp, h, in_file, out_file) != 0)
        break;
      for (j = 0; j < h->tot_in; ++j) in_vals[j] = (casadi_real)in_file[j];
      fclose(fp);
      return 0;
    }
    if (flvec_skip(fp, h, h->n_points) != 0) break;
  }
  fclose(fp);
  return 1;
}

int main(int argc, char** argv) {
  const fl_function_entry* f = NULL;
  flvec_header hd;
  int k, r, steps = 100000, repeats = 5;
  casadi_int sz_arg, sz_res, sz_iw, sz_w, off;
  double best = 1e300;
  if (argc < 3) {
    fprintf(stderr, "usage: %s VECTORS FUNCTION [STEPS [REPEATS]]\n", argv[0]);
    return 2;
  }
  if (argc > 3) steps = atoi(argv[3]);
  if (argc > 4) repeats = atoi(argv[4]);
  for (k = 0; k < REGISTRY_SIZE; ++k) {
    if (strcmp(REGISTRY[k].name, argv[2]) == 0) f = &REGISTRY[k];
  }
  if (!f || load_point(argv[1], argv[2], &hd) != 0) {
    fprintf(stderr, "%s: function not in registry or vectors\n", argv[2]);
    return 2;
  }
  f->work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  if (sz_arg > MAX_PTR || sz_res > MAX_PTR || sz_w > MAX_WORK || sz_iw > MAX_WORK) return 2;
  for (k = 0, off = 0; k < hd.n_in; ++k) { arg_buf[k] = in_vals + off; off += hd.nnz_in[k]; }
  for (k = 0, off = 0; k < hd.n_out; ++k) { res_buf[k] = out_vals + off; off += hd.nnz_out[k]; }
  for (r = 0; r < repeats; ++r) {
    double t0 = now_ns(), dt;
    for (k = 0; k < steps; ++k) {
      if (f->eval(arg_buf, res_buf, iw_buf, w_buf, 0) != 0) return 1;
    }
    dt = (now_ns() - t0) / steps;
    if (dt < best) best = dt;
  }
  printf("%s %d steps x %d repeats: best %.1f ns/step (tau[0] = %.6g)\n", argv[2], steps, repeats,
         best, (double)out_vals[0]);
  return 0;
}
