/* Time a function of CasADi's external C API outside any integrator (formlearn_sym.fused).
 *
 * fu_time(f, work, x, p, out, n, cpu): calls f(x, p) -> out n times with work memory sized
 * by work(); returns the seconds per call (CPU time of the process if cpu, else wall
 * time), or -1 if f or the allocation fails. Used by formlearn_sym.fused.timing to compare
 * the fused right-hand side with the compiled graph on the same footing. */
#include <stdlib.h>
#include <time.h>

typedef long long fu_int;
typedef int (*fu_fun)(const double **arg, double **res, fu_int *iw, double *w, int mem);
typedef int (*fu_work)(fu_int *sz_arg, fu_int *sz_res, fu_int *sz_iw, fu_int *sz_w);

double fu_time(void *f, void *work, const double *x, const double *p, double *out, long n,
               int cpu) {
  fu_int sa = 0, sr = 0, si = 0, sw = 0;
  if (((fu_work)work)(&sa, &sr, &si, &sw)) return -1;
  const double **arg = calloc(sa + 2, sizeof(double *));
  double **res = calloc(sr + 1, sizeof(double *));
  fu_int *iw = calloc(si + 1, sizeof(fu_int));
  double *w = calloc(sw + 1, sizeof(double));
  double dt = -1;
  if (arg && res && iw && w) {
    struct timespec t0, t1;
    clockid_t clk = cpu ? CLOCK_PROCESS_CPUTIME_ID : CLOCK_MONOTONIC;
    clock_gettime(clk, &t0);
    long k;
    for (k = 0; k < n; ++k) {
      arg[0] = x; arg[1] = p; res[0] = out;
      if (((fu_fun)f)(arg, res, iw, w, 0)) break;
    }
    clock_gettime(clk, &t1);
    if (k == n) dt = ((t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec)) / n;
  }
  free(arg); free(res); free(iw); free(w);
  return dt;
}
