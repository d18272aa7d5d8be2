/* Dormand–Prince 5(4) for the formation-learning network with the weights in low-rank
 * stage form (formlearn_sym.lowrank; the derivation is in docs/speed.md).
 *
 * State x = [ vec W_1 .. vec W_N | xr ] (W_i: nn x 3 column-major, xr: the non-weight
 * states). The adaptation law W' = -Gamma (S z2^T + sigma W) is linear in W with a
 * rank-1 forcing, so every stage value of an explicit RK step from W_n is
 *     Y_s = alpha_s W_n + sum_{l<s} S_l u_{s,l}^T        (alpha_s scalar, u 3-vectors)
 * and the controller needs only Y_s^T S_s = alpha_s (W_n^T S_s) + sum_l u_{s,l}(S_l . S_s),
 * where S_l . S_s on the separable lattice is a product of three per-axis dot products.
 * The weights are read once per stage and written once per accepted step.
 *
 * The physics comes from two CasADi-generated functions passed in as pointers:
 *     axes(xr, pn) -> E[(n1+n2+n3) x N]     Gaussian axis factors of every agent
 *     rest(xr, WS[3 x N], t, pn) -> (xr_dot, z2[3 x N])
 * with pn the parameters after the weights (the scenario's numbers and the held inputs of
 * the segment) and t the time from the segment's start (the network may depend on time:
 * a current, waves), so the stages are evaluated at t + c_s h. z2 is what trains the
 * weights (z2 - xi2 with anti-windup).
 * Weight modes: 1 = weights are states (learning), 2 = weights are the first block of p
 * (experience: WS = Wbar^T S), 0 = no weights at all (WS unused, oracle).
 *
 * Sizes are run-time arguments, so one compiled loop serves every scenario; so are Gamma
 * and sigma (opts of lr_run).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef long long lr_int; /* casadi_int of the generated code */
typedef int (*lr_fun)(const double **arg, double **res, lr_int *iw, double *w, int mem);
typedef int (*lr_work)(lr_int *sz_arg, lr_int *sz_res, lr_int *sz_iw, lr_int *sz_w);

#define NS 7 /* DP5 stages (the 7th is the FSAL stage at the new point) */

/* The lattice sizes are compile-time constants (-DLR_N1=.. -DLR_N2=.. -DLR_N3=..), so the
 * innermost loops over the last axis have a fixed length and vectorize; the library is
 * built once per lattice shape. */
#if !defined(LR_N1) || !defined(LR_N2) || !defined(LR_N3)
#error "compile with -DLR_N1=<n1> -DLR_N2=<n2> -DLR_N3=<n3> (the lattice nodes)"
#endif
#define N1 LR_N1
#define N2 LR_N2
#define N3 LR_N3
#define N12 (N1 * N2)
#define NNEU (N1 * N2 * N3)
#define NA (N1 + N2 + N3)
#define MAXF(a, b) ((a) > (b) ? (a) : (b))
/* loops over the last axis are elementwise across lanes: ask for vector code explicitly
 * (gcc's own choice, unrolling them and vectorizing across the outer loop, measured 6x
 * slower); needs -fopenmp-simd, no OpenMP runtime */
#define SIMD _Pragma("omp simd")

/* Dormand & Prince (1980) 5(4), as in Hairer–Nørsett–Wanner and SciPy's RK45 */
static const double C_[NS] = {0.0, 1.0 / 5, 3.0 / 10, 4.0 / 5, 8.0 / 9, 1.0, 1.0};
static const double A_[NS][NS] = {
    {0},
    {1.0 / 5},
    {3.0 / 40, 9.0 / 40},
    {44.0 / 45, -56.0 / 15, 32.0 / 9},
    {19372.0 / 6561, -25360.0 / 2187, 64448.0 / 6561, -212.0 / 729},
    {9017.0 / 3168, -355.0 / 33, 46732.0 / 5247, 49.0 / 176, -5103.0 / 18656},
    {35.0 / 384, 0, 500.0 / 1113, 125.0 / 192, -2187.0 / 6784, 11.0 / 84}};
/* error weights b - bhat (5th minus 4th order), including the FSAL stage */
static const double E_[NS] = {71.0 / 57600,      0, -71.0 / 16695, 71.0 / 1920,
                              -17253.0 / 339200, 22.0 / 525, -1.0 / 40};
/* continuous extension: b_j(theta) = sum_m P[j][m] theta^(m+1) (SciPy's RK45 dense output) */
static const double P_[NS][4] = {
    {1, -8048581381.0 / 2820520608, 8663915743.0 / 2820520608, -12715105075.0 / 11282082432},
    {0, 0, 0, 0},
    {0, 131558114200.0 / 32700410799, -68118460800.0 / 10900136933,
     87487479700.0 / 32700410799},
    {0, -1754552775.0 / 470086768, 14199869525.0 / 1410260304, -10690763975.0 / 1880347072},
    {0, 127303824393.0 / 49829197408, -318862633887.0 / 49829197408,
     701980252875.0 / 199316789632},
    {0, -282668133.0 / 205662961, 2019193451.0 / 616988883, -1453857185.0 / 822651844},
    {0, 40617522.0 / 29380423, -110615467.0 / 29380423, 69997945.0 / 29380423}};

typedef struct {
  int N, n1, n2, n3, nn, nr, nw, wmode, na, npw;
  double Gamma, sigma;
  const double *pn; /* the parameters after the weights, for the kernels */
  lr_fun axes, rest;
  /* CasADi work memory of the two functions */
  const double **arg;
  double **res;
  lr_int *iw;
  double *w;
  /* stage data */
  double *E[NS];   /* axis factors, na x N per stage */
  double *kr[NS];  /* xr derivatives */
  double *z2[NS];  /* 3 x N */
  double *WS;      /* 3 x N */
  double *WnS;     /* 3 x N: W_n^T S_s */
  double *v;       /* [N][NS][NS][3]: k_j^W = beta_j W_n + sum_{l<=j} S_l v_{j,l}^T */
  double beta[NS];
  double *yr, *yr_new, *xr_tmp, *errr;
  double *wbuf[2]; /* W_n and W_{n+1} (learning mode) */
  double *S;       /* NS x NNEU: one agent's stage regressors (wpass) */
  long long nfevals;
} lr_ctx;

static int work_size(lr_work f, lr_int *a, lr_int *r, lr_int *i, lr_int *w) {
  lr_int sa, sr, si, sw;
  if (f(&sa, &sr, &si, &sw)) return 1;
  if (sa > *a) *a = sa;
  if (sr > *r) *r = sr;
  if (si > *i) *i = si;
  if (sw > *w) *w = sw;
  return 0;
}

void lr_free(lr_ctx *c) {
  if (!c) return;
  free(c->arg); free(c->res); free(c->iw); free(c->w);
  for (int s = 0; s < NS; ++s) { free(c->E[s]); free(c->kr[s]); free(c->z2[s]); }
  free(c->WS); free(c->WnS); free(c->v);
  free(c->yr); free(c->yr_new); free(c->xr_tmp); free(c->errr);
  free(c->wbuf[0]); free(c->wbuf[1]); free(c->S);
  free(c);
}

lr_ctx *lr_create(int N, int n1, int n2, int n3, int nr, int wmode, double Gamma,
                  double sigma, void *axes, void *axes_work, void *rest, void *rest_work) {
  if (n1 != N1 || n2 != N2 || n3 != N3) return NULL; /* built for another lattice */
  lr_ctx *c = (lr_ctx *)calloc(1, sizeof(lr_ctx));
  if (!c) return NULL;
  c->N = N; c->n1 = n1; c->n2 = n2; c->n3 = n3; c->nn = n1 * n2 * n3; c->nr = nr;
  c->na = NA; c->wmode = wmode;
  c->nw = wmode == 1 ? N * c->nn * 3 : 0;
  c->Gamma = Gamma; c->sigma = sigma;
  c->axes = (lr_fun)axes; c->rest = (lr_fun)rest;
  lr_int sa = 0, sr = 0, si = 0, sw = 0;
  if (work_size((lr_work)axes_work, &sa, &sr, &si, &sw) ||
      work_size((lr_work)rest_work, &sa, &sr, &si, &sw)) { lr_free(c); return NULL; }
  c->arg = (const double **)calloc(sa + 2, sizeof(double *));
  c->res = (double **)calloc(sr + 2, sizeof(double *));
  c->iw = (lr_int *)calloc(si + 1, sizeof(lr_int));
  c->w = (double *)calloc(sw + 1, sizeof(double));
  for (int s = 0; s < NS; ++s) {
    c->E[s] = (double *)calloc((size_t)c->na * N, sizeof(double));
    c->kr[s] = (double *)calloc(nr, sizeof(double));
    c->z2[s] = (double *)calloc(3 * N, sizeof(double));
  }
  c->WS = (double *)calloc(3 * N, sizeof(double));
  c->WnS = (double *)calloc(3 * N, sizeof(double));
  c->v = (double *)calloc((size_t)N * NS * NS * 3, sizeof(double));
  c->yr = (double *)calloc(nr, sizeof(double));
  c->yr_new = (double *)calloc(nr, sizeof(double));
  c->xr_tmp = (double *)calloc(nr, sizeof(double));
  c->errr = (double *)calloc(nr, sizeof(double));
  c->wbuf[0] = (double *)calloc(c->nw + 1, sizeof(double));
  c->wbuf[1] = (double *)calloc(c->nw + 1, sizeof(double));
  c->S = (double *)calloc((size_t)NS * NNEU, sizeof(double));
  if (!c->S) { lr_free(c); return NULL; }
  return c;
}

#define V(c, a, j, l) ((c)->v + ((((size_t)(a) * NS + (j)) * NS + (l)) * 3))

/* W^T S for every agent, S from the axis factors E (NA x N); W: NNEU x 3 per agent.
 * Contract the first two axes as a vector over the last: acc = sum_q e12[q] W[q, :].
 * The three columns share the pass over q: six independent accumulator chains instead
 * of two per column (the FMA latency, not the instruction count, bounds this loop). */
static void wts(const lr_ctx *c, const double *W, const double *E, double *out) {
  for (int a = 0; a < c->N; ++a) {
    const double *e1 = E + (size_t)a * NA, *e2 = e1 + N1, *e3 = e2 + N2;
    double e12[N12];
    for (int i1 = 0; i1 < N1; ++i1)
      for (int i2 = 0; i2 < N2; ++i2) e12[i1 * N2 + i2] = e1[i1] * e2[i2];
    const double *restrict W0 = W + (size_t)a * NNEU * 3, *restrict W1 = W0 + NNEU,
                 *restrict W2 = W1 + NNEU;
    double acc0[N3] = {0}, acc1[N3] = {0}, acc2[N3] = {0};
    _Pragma("GCC unroll 2")
    for (int q = 0; q < N12; ++q) {
      const double f = e12[q];
      SIMD
      for (int i3 = 0; i3 < N3; ++i3) {
        acc0[i3] += f * W0[q * N3 + i3];
        acc1[i3] += f * W1[q * N3 + i3];
        acc2[i3] += f * W2[q * N3 + i3];
      }
    }
    double s0 = 0.0, s1 = 0.0, s2 = 0.0;
    for (int i3 = 0; i3 < N3; ++i3) {
      s0 += acc0[i3] * e3[i3]; s1 += acc1[i3] * e3[i3]; s2 += acc2[i3] * e3[i3];
    }
    out[3 * a] = s0; out[3 * a + 1] = s1; out[3 * a + 2] = s2;
  }
}

/* S_l . S_s of agent a: a product of three per-axis dot products */
static double sdot(const lr_ctx *c, int a, int l, int s) {
  const double *x = c->E[l] + (size_t)a * NA, *y = c->E[s] + (size_t)a * NA;
  double d1 = 0, d2 = 0, d3 = 0;
  _Pragma("omp simd reduction(+:d1)")
  for (int k = 0; k < N1; ++k) d1 += x[k] * y[k];
  _Pragma("omp simd reduction(+:d2)")
  for (int k = N1; k < N1 + N2; ++k) d2 += x[k] * y[k];
  _Pragma("omp simd reduction(+:d3)")
  for (int k = N1 + N2; k < NA; ++k) d3 += x[k] * y[k];
  return d1 * d2 * d3;
}

/* Coefficients of a weight combination: alpha W_n + sum_{l<=last} S_l u_l^T, where
 * u_l = h sum_{j=l..last} g_j v_{j,l} and alpha = 1 (if one) + h sum_j g_j beta_j */
static double combo(const lr_ctx *c, int a, const double *g, int last, double h, int one,
                    double *u /* [NS][3] */) {
  double alpha = one ? 1.0 : 0.0;
  for (int j = 0; j <= last; ++j) alpha += h * g[j] * c->beta[j];
  for (int l = 0; l <= last; ++l) {
    double s0 = 0, s1 = 0, s2 = 0;
    for (int j = l; j <= last; ++j) {
      const double *vv = V(c, a, j, l);
      s0 += g[j] * vv[0]; s1 += g[j] * vv[1]; s2 += g[j] * vv[2];
    }
    u[3 * l] = h * s0; u[3 * l + 1] = h * s1; u[3 * l + 2] = h * s2;
  }
  return alpha;
}

/* Evaluate stage s at xr (rest states); the weight stage Y_s is given implicitly by the
 * tableau row g = A_[s] (learning mode). Fills E[s], kr[s], z2[s] and v_{s,.}. */
static int stage(lr_ctx *c, int s, const double *xr, const double *Wn, const double *g,
                 double h, const double *p, double ts) {
  c->arg[0] = xr;
  c->arg[1] = c->pn;
  c->res[0] = c->E[s];
  if (c->axes(c->arg, c->res, c->iw, c->w, 0)) return 1;
  const int N = c->N;
  if (c->wmode == 1) {
    double u[NS * 3];
    wts(c, Wn, c->E[s], c->WnS);
    for (int a = 0; a < N; ++a) {
      double alpha = s ? combo(c, a, g, s - 1, h, 1, u) : 1.0;
      double ws0 = alpha * c->WnS[3 * a], ws1 = alpha * c->WnS[3 * a + 1],
             ws2 = alpha * c->WnS[3 * a + 2];
      for (int l = 0; l < s; ++l) {
        double d = sdot(c, a, l, s);
        ws0 += u[3 * l] * d; ws1 += u[3 * l + 1] * d; ws2 += u[3 * l + 2] * d;
      }
      c->WS[3 * a] = ws0; c->WS[3 * a + 1] = ws1; c->WS[3 * a + 2] = ws2;
      /* k_s^W = -Gamma sigma Y_s - Gamma S_s z2_s^T */
      for (int l = 0; l < s; ++l) {
        double *vv = V(c, a, s, l);
        vv[0] = -c->Gamma * c->sigma * u[3 * l];
        vv[1] = -c->Gamma * c->sigma * u[3 * l + 1];
        vv[2] = -c->Gamma * c->sigma * u[3 * l + 2];
      }
      if (a == 0) c->beta[s] = -c->Gamma * c->sigma * alpha;
    }
  } else if (c->wmode == 2) {
    wts(c, p, c->E[s], c->WS);
  }
  c->arg[0] = xr;
  c->arg[1] = c->WS;
  c->arg[2] = &ts;
  c->arg[3] = c->pn;
  c->res[0] = c->kr[s];
  c->res[1] = c->z2[s];
  if (c->rest(c->arg, c->res, c->iw, c->w, 0)) return 1;
  c->nfevals++;
  if (c->wmode == 1)
    for (int a = 0; a < N; ++a) {
      double *vv = V(c, a, s, s);
      for (int k = 0; k < 3; ++k) vv[k] = -c->Gamma * c->z2[s][3 * a + k];
    }
  /* any non-finite derivative? k - k is 0 for finite k and NaN otherwise: one vectorized
   * pass instead of a branch per state */
  const double *restrict kr = c->kr[s];
  double nonfin = 0.0;
  _Pragma("omp simd reduction(+:nonfin)")
  for (int k = 0; k < c->nr; ++k) nonfin += kr[k] - kr[k];
  return nonfin == 0.0 ? 0 : 2;
}

/* The regressors S_l = kron(e1_l, kron(e2_l, e3_l)) of agent a at the stages l < nl, from
 * the axis factors (nl x NNEU, row l at S + l NNEU). Formed once per agent and pass, they
 * serve the three weight columns, so the column loops below are plain axpys over the
 * neurons with the stage coefficients as scalars (registers). */
static void stage_basis(const lr_ctx *c, int a, int nl, double *restrict S) {
  for (int l = 0; l < nl; ++l) {
    const double *E = c->E[l] + (size_t)a * NA, *e2 = E + N1, *e3 = e2 + N2;
    for (int i1 = 0; i1 < N1; ++i1) {
      double t[N3]; /* e1[i1] e3: the product is e2[i2] (e1[i1] e3) */
      SIMD
      for (int i3 = 0; i3 < N3; ++i3) t[i3] = E[i1] * e3[i3];
      double *restrict s = S + (size_t)l * NNEU + (size_t)i1 * N2 * N3;
      _Pragma("GCC unroll 16")
      for (int i2 = 0; i2 < N2; ++i2) {
        const double f = e2[i2];
        SIMD
        for (int i3 = 0; i3 < N3; ++i3) s[i2 * N3 + i3] = f * t[i3];
      }
    }
  }
}

#define INLINE static inline __attribute__((always_inline))

/* one weight column: o = af w + sum_{l<nl} cf_l S_l. Inlined with a constant nl, the
 * stage sum is unrolled and every coefficient stays in a register. */
INLINE void wcol(const int nl, const double *restrict w, double *restrict o,
                 const double *restrict S, double af, const double *cf) {
  SIMD
  for (int j = 0; j < NNEU; ++j) {
    double y = af * w[j];
    for (int l = 0; l < nl; ++l) y += cf[l] * S[(size_t)l * NNEU + j];
    o[j] = y;
  }
}

/* the error of one weight column, o its new value (wcol): the sum over its neurons of
 * (e / (atol + rtol max(|w|, |o|)))^2 with e = ae w + sum_{l<nl} ce_l S_l. A loop of its
 * own rather than fused into wcol: the two sets of coefficients together do not fit the
 * 16 vector registers (measured: the fused loop spills, 42 instructions per 4 weights). */
INLINE double wcol_err(const int nl, const double *restrict w, const double *restrict o,
                       const double *restrict S, double ae, const double *ce, double rtol,
                       double atol) {
  double acc = 0.0;
  _Pragma("omp simd reduction(+:acc)")
  for (int j = 0; j < NNEU; ++j) {
    double e = ae * w[j];
    for (int l = 0; l < nl; ++l) e += ce[l] * S[(size_t)l * NNEU + j];
    const double r = e / (atol + rtol * MAXF(fabs(w[j]), fabs(o[j])));
    acc += r * r;
  }
  return acc;
}

/* the loops with the stage count as a constant for the counts that occur (a step: 6
 * stages for the new value, all NS for the error; a dense output point: NS; the starting
 * step: 1), any other count through the generic loop */
#define BY_NL(nl, call)                                                                   \
  switch (nl) {                                                                           \
  case 1: { const int nl_ = 1; call; } break;                                             \
  case NS - 1: { const int nl_ = NS - 1; call; } break;                                   \
  case NS: { const int nl_ = NS; call; } break;                                           \
  default: { const int nl_ = nl; call; }                                                  \
  }

/* One pass over the weights of every agent:
 *   out = alpha_f W + sum_{l<=lastf} S_l uf_l^T
 *   and, if ge, returns the sum of (e / (atol + rtol max(|W|, |out|)))^2 with
 *   e = alpha_e W + sum_{l<=laste} S_l ue_l^T.
 * The coefficient vectors are formed per agent from the tableau weights gf, ge; the
 * stage regressors once per agent (stage_basis), then per column two vectorized loops
 * over the neurons (new value, error), unrolled over the stages (BY_NL). */
static double wpass(lr_ctx *c, const double *W, double *out, const double *gf, int lastf,
                    int onef, const double *ge, int laste, double h, double rtol,
                    double atol) {
  double uf[NS * 3] = {0}, ue[NS * 3] = {0};
  const int nl = (ge && laste > lastf ? laste : lastf) + 1; /* stages that contribute */
  double *S = c->S;
  double sum = 0.0;
  for (int a = 0; a < c->N; ++a) {
    double af = combo(c, a, gf, lastf, h, onef, uf);
    double ae = ge ? combo(c, a, ge, laste, h, 0, ue) : 0.0;
    stage_basis(c, a, nl, S);
    const double *Wa = W + (size_t)a * NNEU * 3;
    double *Oa = out + (size_t)a * NNEU * 3;
    for (int col = 0; col < 3; ++col) {
      double cf[NS], ce[NS];
      for (int l = 0; l < NS; ++l) {
        cf[l] = l <= lastf ? uf[3 * l + col] : 0.0;
        ce[l] = (ge && l <= laste) ? ue[3 * l + col] : 0.0;
      }
      const double *w = Wa + (size_t)col * NNEU;
      double *o = Oa + (size_t)col * NNEU;
      BY_NL(lastf + 1, wcol(nl_, w, o, S, af, cf));
      if (ge) BY_NL(laste + 1, sum += wcol_err(nl_, w, o, S, ae, ce, rtol, atol));
    }
  }
  return sum;
}

/* x = y + sum_{j<ns} g_j k_j over the rest states in one pass (y NULL: from 0), the
 * terms added in the order of j like the axpy loops this replaces (the same bits; a zero
 * g_j adds an exact zero). Inlined with a constant ns: one load and store of x per
 * element instead of one per term. */
INLINE void rsum_n(const int ns, double *restrict x, const double *restrict y,
                   const double *g, double *const *k, int nr) {
  const double *restrict kj[NS];
  double gj[NS];
  for (int j = 0; j < ns; ++j) { kj[j] = k[j]; gj[j] = g[j]; }
  SIMD
  for (int i = 0; i < nr; ++i) {
    double v = y ? y[i] : 0.0;
    for (int j = 0; j < ns; ++j) v += gj[j] * kj[j][i];
    x[i] = v;
  }
}

static void rsum(int ns, double *restrict x, const double *restrict y, const double *g,
                 double *const *k, int nr) {
  switch (ns) {
  case 1: rsum_n(1, x, y, g, k, nr); break;
  case 2: rsum_n(2, x, y, g, k, nr); break;
  case 3: rsum_n(3, x, y, g, k, nr); break;
  case 4: rsum_n(4, x, y, g, k, nr); break;
  case 5: rsum_n(5, x, y, g, k, nr); break;
  case 6: rsum_n(6, x, y, g, k, nr); break;
  case 7: rsum_n(7, x, y, g, k, nr); break;
  default: rsum_n(ns, x, y, g, k, nr);
  }
}

static double rest_err(const lr_ctx *c, const double *restrict yr,
                       const double *restrict yn, double h, double rtol, double atol) {
  double *restrict e = c->errr;
  const int nr = c->nr;
  double g[NS];
  for (int j = 0; j < NS; ++j) g[j] = h * E_[j];
  rsum(NS, e, NULL, g, c->kr, nr);
  double sum = 0.0;
  for (int k = 0; k < nr; ++k) {
    double r = e[k] / (atol + rtol * MAXF(fabs(yr[k]), fabs(yn[k])));
    sum += r * r;
  }
  return sum;
}

/* stages 2..7 of a step of size h from (Wn, yr) with stage 1 in slot 0 already
 * evaluated. Writes the new rest state to yr_new and, in learning mode, the new
 * weights to Wout. Returns 0 and the error norm in *err, or a stage failure code. */
static int dp5_step(lr_ctx *c, const double *Wn, const double *yr, double t, double h,
                    const double *p, double rtol, double atol, double *Wout, double *err) {
  for (int s = 1; s < NS; ++s) {
    double *restrict xs = s == NS - 1 ? c->yr_new : c->xr_tmp;
    double g[NS];
    for (int j = 0; j < s; ++j) g[j] = h * A_[s][j];
    rsum(s, xs, yr, g, c->kr, c->nr);
    int rc = stage(c, s, xs, Wn, A_[s], h, p, t + C_[s] * h);
    if (rc) return rc;
  }
  double sum = rest_err(c, yr, c->yr_new, h, rtol, atol);
  if (c->wmode == 1) sum += wpass(c, Wn, Wout, A_[NS - 1], NS - 2, 1, E_, NS - 1, h, rtol, atol);
  *err = sqrt(sum / (c->nr + c->nw));
  return isfinite(*err) ? 0 : 2;
}

/* the state at t_n + theta h from the stages of the last accepted step */
static void dense(lr_ctx *c, const double *Wn, const double *yr, double h, double theta,
                  double *xout) {
  double g[NS];
  for (int j = 0; j < NS; ++j) {
    double t = theta, s = 0.0;
    for (int m = 0; m < 4; ++m) { s += P_[j][m] * t; t *= theta; }
    g[j] = s;
  }
  double hg[NS];
  for (int j = 0; j < NS; ++j) hg[j] = h * g[j];
  rsum(NS, xout + c->nw, yr, hg, c->kr, c->nr);
  if (c->wmode == 1) wpass(c, Wn, xout, g, NS - 1, 1, NULL, 0, h, 0, 0);
}

static void set_msg(char *msg, int n, const char *fmt, double a, double b, double t) {
  if (msg && n > 0) snprintf(msg, n, fmt, a, b, t);
}

/* Weighted RMS norm of a full vector split into weights (learning mode) and rest */
static double wrms_rest(const lr_ctx *c, const double *d, const double *y, double rtol,
                        double atol) {
  double s = 0.0;
  for (int k = 0; k < c->nr; ++k) {
    double e = d[k] / (atol + rtol * fabs(y[k]));
    s += e * e;
  }
  return s;
}

/* Initial step (Hairer–Nørsett–Wanner II.4 / SciPy): needs stage 0 evaluated. Uses the
 * slot 1 stage as scratch (it is recomputed by the first step). */
static int initial_step(lr_ctx *c, const double *Wn, const double *yr, const double *p,
                        double rtol, double atol, double hmax, double *h_out) {
  /* at t = 0 of the call; the explicit Euler probe at h0 */
  double d0 = wrms_rest(c, yr, yr, rtol, atol), d1 = wrms_rest(c, c->kr[0], yr, rtol, atol);
  double *f0w = NULL;
  if (c->wmode == 1) {
    /* f0^W = beta_0 W + S_0 v_00^T, formed explicitly once */
    f0w = c->wbuf[1];
    double g0[NS] = {1.0};
    c->beta[0] = -c->Gamma * c->sigma;
    wpass(c, Wn, f0w, g0, 0, 0, NULL, 0, 1.0, 0, 0);
    for (int k = 0; k < c->nw; ++k) {
      double sc = atol + rtol * fabs(Wn[k]);
      d0 += (Wn[k] / sc) * (Wn[k] / sc);
      d1 += (f0w[k] / sc) * (f0w[k] / sc);
    }
  }
  int n = c->nr + c->nw;
  d0 = sqrt(d0 / n); d1 = sqrt(d1 / n);
  double h0 = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
  if (h0 > hmax) h0 = hmax;
  for (int k = 0; k < c->nr; ++k) c->xr_tmp[k] = yr[k] + h0 * c->kr[0][k];
  double g[NS] = {1.0};
  int rc = stage(c, 1, c->xr_tmp, Wn, g, h0, p, h0);
  if (rc) { *h_out = h0 * 1e-3; return 0; }
  double d2 = 0.0;
  for (int k = 0; k < c->nr; ++k) {
    double e = (c->kr[1][k] - c->kr[0][k]) / (atol + rtol * fabs(yr[k]));
    d2 += e * e;
  }
  if (c->wmode == 1) {
    /* f1^W - f0^W = beta_0 (Y_1 - W_n) + S_1 v_11^T - S_0 v_00^T, Y_1 - W_n = h0 f0^W */
    for (int a = 0; a < c->N; ++a) {
      const double *v00 = V(c, a, 0, 0), *v11 = V(c, a, 1, 1);
      const double *E0 = c->E[0] + (size_t)a * NA, *E1 = c->E[1] + (size_t)a * NA;
      for (int col = 0; col < 3; ++col)
        for (int i1 = 0; i1 < N1; ++i1)
          for (int i2 = 0; i2 < N2; ++i2)
            for (int i3 = 0; i3 < N3; ++i3) {
              size_t k = (size_t)a * NNEU * 3 + (size_t)col * NNEU + (i1 * N2 + i2) * N3 + i3;
              double s0 = E0[i1] * E0[N1 + i2] * E0[N1 + N2 + i3];
              double s1 = E1[i1] * E1[N1 + i2] * E1[N1 + N2 + i3];
              double dd = -c->Gamma * c->sigma * h0 * f0w[k] + s1 * v11[col] - s0 * v00[col];
              double e = dd / (atol + rtol * fabs(Wn[k]));
              d2 += e * e;
            }
    }
  }
  d2 = sqrt(d2 / n) / h0;
  double dm = d1 > d2 ? d1 : d2;
  double h1 = dm <= 1e-15 ? fmax(1e-6, h0 * 1e-3) : pow(0.01 / dm, 1.0 / 5);
  double h = 100 * h0;
  if (h1 < h) h = h1;
  if (hmax < h) h = hmax;
  *h_out = h;
  return 0;
}

/* Integrate from t = 0 to t_out[n_out-1], writing the state at every t_out (increasing,
 * > 0) into X (column k at X + k n), through n_seg segments: segment k ends at seg_end[k]
 * (increasing, the last one t_out[n_out-1]) and has the parameters P + k ldp; its kernels
 * see the time from its own start. At a segment's end the step lands on it, the first
 * stage is evaluated again with the next parameters (their held inputs jump: the FSAL
 * stage is not the next one's) and the step size carries on. opts: rtol, atol, min_step,
 * max_steps (per output interval, like CVODES' mxstep), h_fixed (> 0: fixed steps, no
 * error control), h0 (> 0: first step), Gamma, sigma (law 17), npw (the length of the
 * weight block of p, > 0 in experience mode). stats (out): nsteps, nfevals, netfails,
 * h_last, t_reached, err_last, h_free (the step the controller proposed before the last
 * one was cut to the end). Returns 0, or 1 (non-finite), 2 (step below min_step), 3 (too
 * many steps), 4 (kernel failure) with a message in msg. */
int lr_run(lr_ctx *c, const double *x0, const double *P, int ldp, int n_seg,
           const double *seg_end, const double *t_out, int n_out, double *X,
           const double *opts, double *stats, char *msg, int msg_len) {
  const double rtol = opts[0], atol = opts[1], min_step = opts[2];
  const long long max_steps = (long long)opts[3];
  const double h_fixed = opts[4], h_first = opts[5];
  c->Gamma = opts[6];
  c->sigma = opts[7];
  c->npw = (int)opts[8];
  int seg = 0;
  const double *p = P;
  c->pn = p + c->npw;
  double seg_start = 0.0;
  const int n = c->nw + c->nr;
  /* Hairer's dopri5 controller: PI with beta = 0.04, safety 0.9, factors in [0.2, 10] */
  const double beta_pi = 0.04, expo1 = 0.2 - beta_pi * 0.75, safe = 0.9;
  const double facc1 = 1.0 / 0.2, facc2 = 1.0 / 10.0;
  double facold = 1e-4;
  long long nsteps = 0, netfails = 0, steps_here = 0;
  int reject = 0, fails_nonfinite = 0, rc = 0, k_out = 0;
  double *Wn = c->wbuf[0], *Wnew = c->wbuf[1];
  c->nfevals = 0;
  if (c->wmode == 1) memcpy(Wn, x0, sizeof(double) * c->nw);
  memcpy(c->yr, x0 + c->nw, sizeof(double) * c->nr);
  double t = 0.0, h = 0.0, err = 0.0, h_free = 0.0;
  double g0[NS] = {0};
  c->beta[0] = -c->Gamma * c->sigma;
  rc = stage(c, 0, c->yr, Wn, g0, 0.0, p, 0.0);
  if (rc) {
    set_msg(msg, msg_len, "lowrank DP5: the right-hand side is not finite at the initial "
            "state (t = %.6g s)%.0g%.0g", 0.0, 0, 0);
    rc = rc == 2 ? 1 : 4;
    goto done;
  }
  if (h_fixed > 0) h = h_fixed;
  else if (h_first > 0) h = h_first;
  else {
    initial_step(c, Wn, c->yr, p, rtol, atol, seg_end[0], &h);
  }
  while (k_out < n_out) {
    const double t_end = seg_end[seg];
    double hmax = t_end - t;
    int last = 0;
    if (h >= hmax * (1 - 1e-12)) { h_free = h; h = hmax; last = 1; }
    if (h_fixed <= 0 && reject && h < min_step) {
      /* like CVODES' hmin: steps are never below min_step, a rejection there fails */
      if (fails_nonfinite)
        set_msg(msg, msg_len, "lowrank DP5: non-finite state or derivative; the step shrank to "
                "%.3g s (solver.min_step = %.3g s) at t = %.9g s", h, min_step, t);
      else
        set_msg(msg, msg_len, "lowrank DP5: step size %.3g s below solver.min_step = %.3g s at "
                "t = %.9g s (error test failed repeatedly)", h, min_step, t);
      rc = fails_nonfinite ? 1 : 2;
      goto done;
    }
    if (h_fixed <= 0 && h < min_step && !last) h = min_step;
    if (steps_here >= max_steps) {
      set_msg(msg, msg_len, "lowrank DP5: more than solver.max_num_steps = %.0f steps in one "
              "output interval (before output point %.0f) at t = %.9g s", (double)max_steps,
              (double)(k_out + 1), t);
      rc = 3;
      goto done;
    }
    int src = dp5_step(c, Wn, c->yr, t - seg_start, h, p, rtol, atol, Wnew, &err);
    if (src == 1) {
      set_msg(msg, msg_len, "lowrank DP5: a CasADi kernel failed at t = %.9g s%.0g%.0g", t, 0, 0);
      rc = 4;
      goto done;
    }
    if (h_fixed > 0 && src) {
      set_msg(msg, msg_len, "lowrank DP5: non-finite state or derivative at t = %.9g s "
              "(fixed step %.3g s)%.0g", t, h, 0);
      rc = 1;
      goto done;
    }
    steps_here++;
    if (src == 2) {
      /* non-finite stage: retry with a much smaller step (CVODES does the same) */
      netfails++;
      fails_nonfinite = 1;
      h *= 0.25;
      reject = 1;
      continue;
    }
    double hnew;
    if (h_fixed > 0) {
      hnew = h_fixed;
    } else {
      double fac11 = pow(err, expo1);
      double fac = fac11 / pow(facold, beta_pi);
      fac = fmax(facc2, fmin(facc1, fac / safe));
      hnew = h / fac;
      if (err > 1.0) {
        /* rejected */
        netfails++;
        h = h / fmin(facc1, fac11 / safe);
        reject = 1;
        continue;
      }
      facold = fmax(err, 1e-4);
      if (reject && hnew > h) hnew = h;
    }
    reject = 0;
    fails_nonfinite = 0;
    nsteps++;
    double t_new = last ? t_end : t + h;
    /* dense output for every output time in (t, t_new] */
    while (k_out < n_out && t_out[k_out] <= t_new + 1e-12 * (fabs(t_new) + 1.0)) {
      double *col = X + (size_t)k_out * n;
      double theta = (t_out[k_out] - t) / h;
      if (k_out == n_out - 1 || fabs(theta - 1.0) < 1e-12 || (last && t_out[k_out] >= t_end)) {
        if (c->wmode == 1) memcpy(col, Wnew, sizeof(double) * c->nw);
        memcpy(col + c->nw, c->yr_new, sizeof(double) * c->nr);
      } else {
        dense(c, Wn, c->yr, h, theta, col);
      }
      k_out++;
      steps_here = 0;
    }
    /* accept: FSAL, swap weight buffers */
    { double *tmp = Wn; Wn = Wnew; Wnew = tmp; }
    memcpy(c->yr, c->yr_new, sizeof(double) * c->nr);
    {
      double *tE = c->E[0]; c->E[0] = c->E[NS - 1]; c->E[NS - 1] = tE;
      double *tk = c->kr[0]; c->kr[0] = c->kr[NS - 1]; c->kr[NS - 1] = tk;
      double *tz = c->z2[0]; c->z2[0] = c->z2[NS - 1]; c->z2[NS - 1] = tz;
      if (c->wmode == 1)
        for (int a = 0; a < c->N; ++a) {
          double *d = V(c, a, 0, 0), *s6 = V(c, a, NS - 1, NS - 1);
          d[0] = s6[0]; d[1] = s6[1]; d[2] = s6[2];
        }
      c->beta[0] = -c->Gamma * c->sigma;
    }
    t = t_new;
    h = hnew;
    if (last && seg < n_seg - 1 && k_out < n_out) {
      /* the next segment: its parameters, its own time origin, the first stage again */
      seg++;
      p = P + (size_t)seg * ldp;
      c->pn = p + c->npw;
      seg_start = t;
      rc = stage(c, 0, c->yr, Wn, g0, 0.0, p, 0.0);
      if (rc) {
        set_msg(msg, msg_len, "lowrank DP5: the right-hand side is not finite at the start of "
                "a segment (t = %.9g s)%.0g%.0g", t, 0, 0);
        rc = rc == 2 ? 1 : 4;
        goto done;
      }
      if (h_fixed <= 0 && h_free > 0) h = h_free; /* carry the step the controller wanted */
    }
  }
done:
  /* keep buffer 0 = current weights for the next call's bookkeeping */
  if (Wn != c->wbuf[0]) { c->wbuf[1] = c->wbuf[0]; c->wbuf[0] = Wn; }
  stats[0] = (double)nsteps;
  stats[1] = (double)c->nfevals;
  stats[2] = (double)netfails;
  stats[3] = h;
  stats[4] = t;
  stats[5] = err;
  stats[6] = h_free;
  return rc;
}

/* Gamma, sigma and the weight block's length of p for lr_step (lr_run takes them in opts) */
int lr_set(lr_ctx *c, double Gamma, double sigma, int npw) {
  c->Gamma = Gamma;
  c->sigma = sigma;
  c->npw = npw;
  return 0;
}

/* One step of size h from x0 without control (tests): x1 = the 5th-order solution,
 * returns the error norm in *err; 0 or a failure code. */
int lr_step(lr_ctx *c, const double *x0, const double *p, double h, double rtol, double atol,
            double *x1, double *err) {
  double g0[NS] = {0};
  double *Wn = c->wbuf[0];
  c->pn = p + c->npw;
  c->beta[0] = -c->Gamma * c->sigma;
  if (c->wmode == 1) memcpy(Wn, x0, sizeof(double) * c->nw);
  memcpy(c->yr, x0 + c->nw, sizeof(double) * c->nr);
  int rc = stage(c, 0, c->yr, Wn, g0, 0.0, p, 0.0);
  if (rc) return rc;
  rc = dp5_step(c, Wn, c->yr, 0.0, h, p, rtol, atol, x1, err);
  memcpy(x1 + c->nw, c->yr_new, sizeof(double) * c->nr);
  return rc;
}

/* the dense output of lr_step's step at theta (tests) */
int lr_dense(lr_ctx *c, double h, double theta, double *xout) {
  dense(c, c->wbuf[0], c->yr, h, theta, xout);
  return 0;
}
