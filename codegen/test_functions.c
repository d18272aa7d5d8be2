/* test_functions: every generated function against CasADi's own outputs.
 *
 * Usage: test_functions VECTORS [TOLERANCE]
 *
 * VECTORS is written by `python -m formlearn_sym.export.verify` (random inputs and the
 * outputs CasADi's virtual machine computed for them; format in flvec.h). For each point
 * the driver calls the generated function through the registry (fl_registry.c, or
 * fl_registry_f32.c when built with -DFL_F32) with caller-provided work arrays and checks
 * per output y the normwise relative error
 *     max|y_c - y_ref| / max|y_ref|  <=  TOLERANCE (default 1e-12).
 * It also checks that no function writes past the work and output sizes it declares
 * (guard words after every buffer) and that two calls give bitwise equal outputs.
 * Functions of the file that the registry does not hold are skipped.
 *
 * No dynamic allocation: all buffers are static, sized below.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "flvec.h"

#include "fl_registry_select.h"

#define MAX_VALUES 8192 /* nonzeros of all inputs (or all outputs) of one function */
#define MAX_WORK 32768  /* work array elements */
#define MAX_PTR 256     /* arg/res pointer slots */
#define GUARD 16        /* guard words after each buffer */
#define SENTINEL ((casadi_real)-1.25e30)
#define ISENTINEL ((casadi_int)-987654321)

static casadi_real w_buf[MAX_WORK + GUARD];
static casadi_int iw_buf[MAX_WORK + GUARD];
static const casadi_real* arg_buf[MAX_PTR];
static casadi_real* res_buf[MAX_PTR];
static casadi_real in_vals[MAX_VALUES];
static casadi_real out_vals[MAX_VALUES + FLVEC_MAX_IO * GUARD];
static casadi_real out_again[MAX_VALUES + FLVEC_MAX_IO * GUARD];
static double in_file[MAX_VALUES];
static double expected[MAX_VALUES];

static casadi_int nnz_of(const casadi_int* sp) {
  casadi_int ncol = sp[1];
  if (sp[2] == 1) return sp[0] * ncol; /* dense flag of CasADi's compressed format */
  return sp[2 + ncol];
}

static const fl_function_entry* find(const char* name) {
  int k;
  for (k = 0; k < REGISTRY_SIZE; ++k) {
    if (strcmp(REGISTRY[k].name, name) == 0) return &REGISTRY[k];
  }
  return NULL;
}

/* One evaluation with guard words; 0 ok, 1 eval failed, 2 work overrun, 3 output overrun. */
static int eval_once(const fl_function_entry* f, const flvec_header* h, casadi_real* out,
                     casadi_int sz_iw, casadi_int sz_w) {
  long k, g, off = 0;
  for (k = 0; k < h->n_in; ++k) {
    arg_buf[k] = in_vals + off;
    off += h->nnz_in[k];
  }
  off = 0;
  for (k = 0; k < h->n_out; ++k) {
    res_buf[k] = out + off;
    for (g = 0; g < GUARD; ++g) out[off + h->nnz_out[k] + g] = SENTINEL;
    off += h->nnz_out[k] + GUARD;
  }
  for (g = 0; g < GUARD; ++g) {
    w_buf[sz_w + g] = SENTINEL;
    iw_buf[sz_iw + g] = ISENTINEL;
  }
  if (f->eval(arg_buf, res_buf, iw_buf, w_buf, 0) != 0) return 1;
  for (g = 0; g < GUARD; ++g) {
    if (memcmp(&w_buf[sz_w + g], &(casadi_real){SENTINEL}, sizeof(casadi_real)) != 0 ||
        iw_buf[sz_iw + g] != ISENTINEL)
      return 2;
  }
  off = 0;
  for (k = 0; k < h->n_out; ++k) {
    for (g = 0; g < GUARD; ++g) {
      if (memcmp(&out[off + h->nnz_out[k] + g], &(casadi_real){SENTINEL}, sizeof(casadi_real)))
        return 3;
    }
    off += h->nnz_out[k] + GUARD;
  }
  return 0;
}

/* Worst normwise relative error of one point over the outputs; -1 if not reproducible. */
static double point_error(const flvec_header* h) {
  long k, j, off = 0, eoff = 0;
  double worst = 0.0;
  for (k = 0; k < h->n_out; ++k) {
    double scale = 0.0, diff = 0.0, err;
    for (j = 0; j < h->nnz_out[k]; ++j) {
      const double r = expected[eoff + j], c = (double)out_vals[off + j];
      if (memcmp(&out_vals[off + j], &out_again[off + j], sizeof(casadi_real)) != 0) return -1.0;
      if (fabs(r) > scale) scale = fabs(r);
      if (isnan(c)) diff = INFINITY;
      else if (fabs(c - r) > diff) diff = fabs(c - r);
    }
    err = scale > 0.0 ? diff / scale : (diff == 0.0 ? 0.0 : INFINITY);
    if (err > worst) worst = err;
    off += h->nnz_out[k] + GUARD;
    eoff += h->nnz_out[k];
  }
  return worst;
}

int main(int argc, char** argv) {
  FILE* fp;
  int n_functions, fi, failures = 0, tested = 0;
  double tol = 1e-12, worst_all = 0.0;
  if (argc < 2) {
    fprintf(stderr, "usage: %s VECTORS [TOLERANCE]\n", argv[0]);
    return 2;
  }
  if (argc > 2) tol = strtod(argv[2], NULL);
  fp = flvec_open(argv[1], &n_functions);
  if (!fp) {
    fprintf(stderr, "%s: cannot open or not a FLVEC02 file\n", argv[1]);
    return 2;
  }
  for (fi = 0; fi < n_functions; ++fi) {
    flvec_header h;
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    double worst = 0.0;
    const fl_function_entry* f;
    int p, k, bad = 0;
    if (flvec_header_read(fp, &h) != 0) {
      fprintf(stderr, "bad header of function %d\n", fi);
      fclose(fp);
      return 2;
    }
    f = find(h.name);
    if (!f) { /* e.g. the double blocks when testing the f32 registry */
      if (flvec_skip(fp, &h, h.n_points) != 0) { fclose(fp); return 2; }
      continue;
    }
    f->work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    if (f->n_in() != h.n_in || f->n_out() != h.n_out || sz_arg > MAX_PTR || sz_res > MAX_PTR ||
        sz_w > MAX_WORK || sz_iw > MAX_WORK || h.tot_in > MAX_VALUES || h.tot_out > MAX_VALUES) {
      fprintf(stderr, "%s: signature or sizes do not fit this driver\n", h.name);
      bad = 1;
    }
    for (k = 0; !bad && k < h.n_in; ++k) bad = nnz_of(f->sparsity_in(k)) != h.nnz_in[k];
    for (k = 0; !bad && k < h.n_out; ++k) bad = nnz_of(f->sparsity_out(k)) != h.nnz_out[k];
    for (p = 0; p < h.n_points; ++p) {
      long j;
      int rc;
      double e;
      if (bad) {
        if (flvec_skip(fp, &h, h.n_points - p) != 0) { fclose(fp); return 2; }
        break;
      }
      if (flvec_point(fp, &h, in_file, expected) != 0) { fclose(fp); return 2; }
      for (j = 0; j < h.tot_in; ++j) in_vals[j] = (casadi_real)in_file[j];
      rc = eval_once(f, &h, out_vals, sz_iw, sz_w);
      if (rc == 0) rc = eval_once(f, &h, out_again, sz_iw, sz_w);
      if (rc != 0) {
        fprintf(stderr, "%s point %d: %s\n", h.name, p,
                rc == 1 ? "evaluation failed" : rc == 2 ? "work array overrun" : "output overrun");
        bad = 1;
        continue;
      }
      e = point_error(&h);
      if (e < 0.0) {
        fprintf(stderr, "%s point %d: two calls differ\n", h.name, p);
        bad = 1;
        continue;
      }
      if (e > worst) worst = e;
    }
    tested++;
    if (worst > worst_all) worst_all = worst;
    printf("%-28s %4d points  max rel err %.3e  %s\n", h.name, h.n_points, worst,
           (!bad && worst <= tol) ? "ok" : "FAIL");
    if (bad || worst > tol) failures++;
  }
  fclose(fp);
  printf("%d functions, worst %.3e (tolerance %.1e): %s\n", tested, worst_all, tol,
         (failures || tested == 0) ? "FAIL" : "PASS");
  return (failures || tested == 0) ? 1 : 0;
}
