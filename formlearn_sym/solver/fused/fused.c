/* The network right-hand side with a fused weight kernel (formlearn_sym.solver.fused).
 *
 * This file is not compiled on its own: the build appends it to the CasADi-generated C of
 *     lr_axes(xr, pn) -> E[(n1+n2+n3) x N]      Gaussian axis factors of every agent
 *     lr_rest(xr, WS[3 x N], t, pn) -> (xr_dot, z2[3 x N])   the non-weight derivative
 *     jac_fused_rhs(x, p[, t], out_x_dot) -> (J, ...)       the block Newton matrix (newton.py)
 * and a block of defines (FU_N, FU_N1..3, FU_NR, FU_NP, FU_WMODE, FU_NPW, FU_ADAPT,
 * FU_TIMED). pn = p + FU_NPW are the parameters after the weights (the scenario's numbers,
 * the held inputs); Gamma and sigma are read from p[FU_ADAPT], p[FU_ADAPT + 1]. It exports
 * fused_rhs(x, p[, t]) -> x_dot (t, the integrator's time, with FU_TIMED) in CasADi's
 * external C API, so casadi.external loads it (and its jac_ symbol) like the compiled graph
 * of formlearn_sym.solver.compile.
 *
 * State x = [ vec W_1 .. vec W_N | xr ] (W_i: nn x 3 column-major). Weight modes:
 * 1 = weights are states (learning, law (17)), 2 = weights are the parameter p
 * (experience), 0 = no weights (oracle: WS is unused by lr_rest).
 *
 * Learning mode in two passes over each agent's weights, because z2 depends on W^T S
 * through the controller:
 *   pass 1: W^T S with S = kron(e1, kron(e2, e3)) formed on the fly (read W);
 *   lr_rest: xr_dot and z2 of every agent;
 *   pass 2: W' = -Gamma (S z2^T + sigma W), S formed again (read W, write W').
 * S and the adaptation law are evaluated with the same products in the same order as
 * the graph (e1 (e2 e3); (-Gamma) (S z2 + sigma W)), and the build turns off FMA
 * contraction, so given the same z2 the weight derivative is the graph's to the bit; only
 * the summation order of W^T S differs (a few ulp of sum |W_j S_j|).
 */
#include <string.h>

#define FU_NNEU (FU_N1 * FU_N2 * FU_N3)
#define FU_NA (FU_N1 + FU_N2 + FU_N3)
#define FU_N23 (FU_N2 * FU_N3)
#define FU_NW (FU_WMODE == 1 ? FU_N * FU_NNEU * 3 : 0)
#define FU_NX (FU_NW + FU_NR)
#define FU_MAX(a, b) ((a) > (b) ? (a) : (b))
/* loops over the last lattice axis are elementwise: vector code (needs -fopenmp-simd) */
#define FU_SIMD _Pragma("omp simd")

static const casadi_int fu_sp_x[3] = {FU_NX, 1, 1};
static const casadi_int fu_sp_p[3] = {FU_NP, 1, 1};
/* what a NULL input (CasADi: all zeros) reads */
static const double fu_zeros[FU_MAX(FU_NX, FU_NP) + 1];

#if FU_WMODE != 0
/* e2 (x) e3 of one agent, as kron(e2, e3) forms it */
static void fu_e23(const double *e, double *e23) {
  const double *e2 = e + FU_N1, *e3 = e2 + FU_N2;
  for (int i2 = 0; i2 < FU_N2; ++i2)
    for (int i3 = 0; i3 < FU_N3; ++i3) e23[i2 * FU_N3 + i3] = e2[i2] * e3[i3];
}

/* pass 1: W^T S of one agent (W: nn x 3 column-major, e: its axis factors) */
static void fu_wts(const double *restrict W, const double *restrict e, double *ws) {
  double e23[FU_N23];
  fu_e23(e, e23);
  double a0[FU_N3] = {0}, a1[FU_N3] = {0}, a2[FU_N3] = {0};
  const double *W1 = W + FU_NNEU, *W2 = W + 2 * FU_NNEU;
  for (int i1 = 0; i1 < FU_N1; ++i1) {
    const double f = e[i1];
    for (int i2 = 0; i2 < FU_N2; ++i2) {
      const int q = (i1 * FU_N2 + i2) * FU_N3;
      const double *s23 = e23 + i2 * FU_N3;
      FU_SIMD
      for (int i3 = 0; i3 < FU_N3; ++i3) {
        const double s = f * s23[i3];
        a0[i3] += W[q + i3] * s;
        a1[i3] += W1[q + i3] * s;
        a2[i3] += W2[q + i3] * s;
      }
    }
  }
  double s0 = 0, s1 = 0, s2 = 0;
  for (int i3 = 0; i3 < FU_N3; ++i3) { s0 += a0[i3]; s1 += a1[i3]; s2 += a2[i3]; }
  ws[0] = s0; ws[1] = s1; ws[2] = s2;
}
#endif

#if FU_WMODE == 1
/* pass 2: W' = (-Gamma) (S z2^T + sigma W) of one agent */
static void fu_wdot(const double *restrict W, const double *restrict e, const double *z2,
                    double gamma, double sg, double *restrict Wd) {
  double e23[FU_N23];
  fu_e23(e, e23);
  const double mg = -gamma;
  const double z0 = z2[0], z1 = z2[1], zz = z2[2];
  for (int i1 = 0; i1 < FU_N1; ++i1) {
    const double f = e[i1];
    for (int i2 = 0; i2 < FU_N2; ++i2) {
      const int q = (i1 * FU_N2 + i2) * FU_N3;
      const double *s23 = e23 + i2 * FU_N3;
      FU_SIMD
      for (int i3 = 0; i3 < FU_N3; ++i3) {
        const double s = f * s23[i3];
        const int j = q + i3;
        Wd[j] = mg * (s * z0 + sg * W[j]);
        Wd[FU_NNEU + j] = mg * (s * z1 + sg * W[FU_NNEU + j]);
        Wd[2 * FU_NNEU + j] = mg * (s * zz + sg * W[2 * FU_NNEU + j]);
      }
    }
  }
}
#endif

/* the work of the kernels this calls, and of this function (E, WS, z2) after it */
static int fu_kernel_work(casadi_int *a, casadi_int *r, casadi_int *i, casadi_int *w) {
  casadi_int sa = 0, sr = 0, si = 0, sw = 0;
  *a = *r = *i = *w = 0;
#if FU_WMODE != 0
  if (lr_axes_work(&sa, &sr, &si, &sw)) return 1;
  *a = sa; *r = sr; *i = si; *w = sw;
#endif
  if (lr_rest_work(&sa, &sr, &si, &sw)) return 1;
  *a = FU_MAX(*a, sa); *r = FU_MAX(*r, sr); *i = FU_MAX(*i, si); *w = FU_MAX(*w, sw);
  return 0;
}

#define FU_NIN (2 + FU_TIMED)
static const casadi_int fu_sp_t[3] = {1, 1, 1};

CASADI_SYMBOL_EXPORT int fused_rhs(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                                   casadi_real *w, int mem) {
  casadi_real *xd = res[0];
  if (!xd) return 0;
  const double *x = arg[0] ? arg[0] : fu_zeros;
  const double *p = arg[1] ? arg[1] : fu_zeros;
  const double *xr = x + FU_NW, *pn = p + FU_NPW;
  const double t = (FU_TIMED && arg[FU_NIN - 1]) ? arg[FU_NIN - 1][0] : 0.0;
  /* the kernels' own argument and result slots follow this function's (CasADi layout) */
  const casadi_real **arg1 = arg + FU_NIN;
  casadi_real **res1 = res + 1;
  casadi_real *E = w, *WS = E + FU_NA * FU_N, *z2 = WS + 3 * FU_N, *wk = z2 + 3 * FU_N;
#if FU_WMODE != 0
  arg1[0] = xr;
  arg1[1] = pn;
  res1[0] = E;
  if (lr_axes(arg1, res1, iw, wk, 0)) return 1;
  const double *W = FU_WMODE == 1 ? x : p;
  for (int a = 0; a < FU_N; ++a)
    fu_wts(W + (size_t)a * FU_NNEU * 3, E + (size_t)a * FU_NA, WS + 3 * a);
#else
  for (int k = 0; k < 3 * FU_N; ++k) WS[k] = 0.0;
#endif
  arg1[0] = xr;
  arg1[1] = WS;
  arg1[2] = &t;
  arg1[3] = pn;
  res1[0] = xd + FU_NW;
  res1[1] = z2;
  if (lr_rest(arg1, res1, iw, wk, 0)) return 1;
#if FU_WMODE == 1
  for (int a = 0; a < FU_N; ++a)
    fu_wdot(x + (size_t)a * FU_NNEU * 3, E + (size_t)a * FU_NA, z2 + 3 * a, p[FU_ADAPT],
            p[FU_ADAPT + 1], xd + (size_t)a * FU_NNEU * 3);
#endif
  (void)mem;
  return 0;
}

CASADI_SYMBOL_EXPORT int fused_rhs_work(casadi_int *sz_arg, casadi_int *sz_res,
                                        casadi_int *sz_iw, casadi_int *sz_w) {
  casadi_int a, r, i, w;
  if (fu_kernel_work(&a, &r, &i, &w)) return 1;
  if (sz_arg) *sz_arg = FU_NIN + FU_MAX(a, 4);
  if (sz_res) *sz_res = 1 + FU_MAX(r, 2);
  if (sz_iw) *sz_iw = i;
  if (sz_w) *sz_w = w + FU_NA * FU_N + 6 * FU_N;
  return 0;
}

CASADI_SYMBOL_EXPORT int fused_rhs_checkout(void) { return 0; }
CASADI_SYMBOL_EXPORT void fused_rhs_release(int mem) { (void)mem; }
CASADI_SYMBOL_EXPORT void fused_rhs_incref(void) {}
CASADI_SYMBOL_EXPORT void fused_rhs_decref(void) {}
CASADI_SYMBOL_EXPORT casadi_int fused_rhs_n_in(void) { return FU_NIN; }
CASADI_SYMBOL_EXPORT casadi_int fused_rhs_n_out(void) { return 1; }
CASADI_SYMBOL_EXPORT casadi_real fused_rhs_default_in(casadi_int i) { (void)i; return 0; }

CASADI_SYMBOL_EXPORT const char *fused_rhs_name_in(casadi_int i) {
  return i == 0 ? "x" : i == 1 ? "p" : (FU_TIMED && i == 2) ? "t" : 0;
}

CASADI_SYMBOL_EXPORT const char *fused_rhs_name_out(casadi_int i) { return i == 0 ? "x_dot" : 0; }

CASADI_SYMBOL_EXPORT const casadi_int *fused_rhs_sparsity_in(casadi_int i) {
  return i == 0 ? fu_sp_x : i == 1 ? fu_sp_p : (FU_TIMED && i == 2) ? fu_sp_t : 0;
}

CASADI_SYMBOL_EXPORT const casadi_int *fused_rhs_sparsity_out(casadi_int i) {
  return i == 0 ? fu_sp_x : 0;
}
