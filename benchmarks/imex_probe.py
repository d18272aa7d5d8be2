"""Would an IMEX Runge–Kutta pair beat the explicit ``lowrank`` DP5(4)? A measuring prototype.

A Python/NumPy prototype of Kennedy & Carpenter's ARK4(3)6L[2]SA additive Runge–Kutta
pair on the learning network: the 7,680 adaptive weights (law (17), linear in Ŵ, non-stiff)
with the explicit tableau, the 246 other states (observers, controllers, plants, leader)
with the ESDIRK tableau. It counts what a C implementation would pay for (evaluations with
a fresh ŴᵀS(ν), i.e. one pass over the weights; Newton iterations; Jacobian and LU
refreshes; accepted and rejected steps), compares them with the ``lowrank`` DP5 loop run
over the same spans, and turns both into a C cost estimate (:func:`cost_model`) from the
DP5 loop's measured cost per step attempt and unit costs measured on the machine that
runs it (:func:`c_unit_costs`). The counts do not depend on the machine or its load; the
costs do.

Method (what the prototype does, per step from y_n = (Ŵ_n, x_n), size h, γ = 1/4):

* stage 1 is explicit: one full evaluation at y_n (ŴᵀS pass + kernels);
* stage i = 2..6: Ŵ_i = Ŵ_n + h Σ_{j<i} aᴱ_ij Ŵ̇_j (explicit, known before the solve), then
  x_i solves x_i = r_i + hγ f(x_i; Ŵ_i), r_i = x_n + h Σ_{j<i} aᴵ_ij k_j, by simplified
  Newton with M = I − hγ_LU J, J = ∂f/∂x exact (the controller's Ŵ_iᵀ ∂S/∂ν included,
  CasADi AD) and reused across stages and steps; each iteration is one evaluation of f
  (a fresh Ŵ_iᵀS(ν) pass + kernels). After convergence k_i = (x_i − r_i)/(hγ) (no extra
  evaluation of f) and Ŵ̇_i = −Γ(S(ν_i) z2_iᵀ + σŴ_i) needs S and z2 at x_i, which do not
  involve Ŵ: the kernels only, no weight pass;
* error: h Σ (b − b̂)_j (Ŵ̇_j, k_j) over all 7,926 states, the DP5 loop's norm
  sqrt(mean((e / (atol + rtol max(|y_n|, |y_n+1|)))²)), the same PI controller
  (Hairer's, exponent 1/4 for the embedded order 3: 0.25 − 0.75·0.04, β = 0.04,
  safety 0.9, ratio within [0.2, 10], no growth after a rejection);
* Newton (as in ARKODE/CVODE): convergence when ‖δ‖·min(1, rate) ≤ 0.1 in the step's
  error norm, at most 3 iterations; divergence (‖δ_m‖ > 2‖δ_{m−1}‖) or no convergence:
  refresh J (if it is older than this step) and retry, else h/4. LU refreshed when
  |hγ/(hγ)_LU − 1| > 0.3 (CVODE's DGMAX) or every 20 steps (msbp), J re-evaluated at such
  a set-up when it is 50 steps old (msbj), ARKODE's defaults; the stage predictor is the
  cubic Hermite of the last step, extrapolated.

Usage::

    PYTHONPATH=$PWD python benchmarks/imex_probe.py --quick     # 0–2 s from x(0)
    PYTHONPATH=$PWD python benchmarks/imex_probe.py --full      # 0–300 s and 300–1000 s
    PYTHONPATH=$PWD python benchmarks/imex_probe.py --full --msbp 1 --msbj 1 --json out.json

What it shows on ``scaled`` (docs/speed.md, "An implicit part"): after 300 s the pair
takes 0.25–0.3 s steps (2,786 in 300–1000 s against DP5's 17,365), but during learning its
Newton iteration fails often and it needs more evaluations than DP5; in C it would be
about 1.6× faster than the DP5 loop over 300–1000 s and about 1.5× slower over 0–1000 s.
``tests/test_imex_probe.py`` checks the tableau's order conditions, the split right-hand
side and the prototype's convergence against a tight CVODES run.

All times printed are CPU seconds of this process (``time.process_time``) unless labelled
wall; counts are counts.
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import json
import math
import sys
import time
from fractions import Fraction as Fr

import casadi as ca
import numpy as np
import scipy.linalg as sla

__all__ = ["ARK436", "order_residuals", "Physics", "ArkImex", "ArkStats", "main"]


# ---------------------------------------------------------------------------------------
# Kennedy & Carpenter (2003), ARK4(3)6L[2]SA: explicit (ERK) and ESDIRK tableaux sharing
# c, b and the embedded b̂. The explicit coefficients are rational approximations of
# irrational values (so the order conditions hold to ~1e-16, not exactly).
# ---------------------------------------------------------------------------------------
def _ark436() -> dict[str, list]:
    F = Fr
    g = F(1, 4)
    ai = [[0] * 6 for _ in range(6)]
    ai[1][:2] = [g, g]
    ai[2][:3] = [F(8611, 62500), F(-1743, 31250), g]
    ai[3][:4] = [F(5012029, 34652500), F(-654441, 2922500), F(174375, 388108), g]
    ai[4][:5] = [F(15267082809, 155376265600), F(-71443401, 120774400),
                 F(730878875, 902184768), F(2285395, 8070912), g]
    b = [F(82889, 524892), F(0), F(15625, 83664), F(69875, 102672), F(-2260, 8211), g]
    ai[5][:6] = b
    ae = [[0] * 6 for _ in range(6)]
    ae[1][:1] = [F(1, 2)]
    ae[2][:2] = [F(13861, 62500), F(6889, 62500)]
    ae[3][:3] = [F(-116923316275, 2393684061468), F(-2731218467317, 15368042101831),
                 F(9408046702089, 11113171139209)]
    ae[4][:4] = [F(-451086348788, 2902428689909), F(-2682348792572, 7519795681897),
                 F(12662868775082, 11960479115383), F(3355817975965, 11060851509271)]
    ae[5][:5] = [F(647845179188, 3216320057751), F(73281519250, 8382639484533),
                 F(552539513391, 3454668386233), F(3354512671639, 8306763924573),
                 F(4040, 17871)]
    bh = [F(4586570599, 29645900160), F(0), F(178811875, 945068544),
          F(814220225, 1159782912), F(-3700637, 11593932), F(61727, 225920)]
    c = [F(0), F(1, 2), F(83, 250), F(31, 50), F(17, 20), F(1)]
    return {"AE": ae, "AI": ai, "b": b, "bhat": bh, "c": c, "gamma": g}


_T = _ark436()


@dataclasses.dataclass(frozen=True)
class _Tableau:
    AE: np.ndarray
    AI: np.ndarray
    b: np.ndarray
    bhat: np.ndarray
    c: np.ndarray
    gamma: float


ARK436 = _Tableau(*(np.array([[float(v) for v in r] for r in _T[k]]) if k in ("AE", "AI")
                    else np.array([float(v) for v in _T[k]]) for k in ("AE", "AI", "b", "bhat", "c")),
                  float(_T["gamma"]))


def order_residuals(tab: _Tableau = ARK436) -> dict[str, float]:
    """Residuals of the additive order conditions (floating point).

    Row sums Aᴱ1 = Aᴵ1 = c; order 4 for (b, Aᴱ, Aᴵ) with every colouring of the trees
    (the coupling conditions), order 3 for b̂. Returns the largest |residual| per group.
    """
    A = {"E": tab.AE, "I": tab.AI}
    c, one = tab.c, np.ones(6)

    def conds(w, order):
        r = [w @ one - 1]
        if order >= 2:
            r += [w @ c - 1 / 2] + [w @ A[X] @ one - 1 / 2 for X in A]
        if order >= 3:
            r += [w @ c ** 2 - 1 / 3]
            r += [w @ A[X] @ c - 1 / 6 for X in A]
            r += [w @ ((A[X] @ one) * (A[Y] @ one)) - 1 / 3 for X in A for Y in A]
            r += [w @ A[X] @ A[Y] @ one - 1 / 6 for X in A for Y in A]
        if order >= 4:
            r += [w @ c ** 3 - 1 / 4]
            r += [w @ (c * (A[X] @ c)) - 1 / 8 for X in A]
            r += [w @ A[X] @ c ** 2 - 1 / 12 for X in A]
            r += [w @ A[X] @ A[Y] @ c - 1 / 24 for X in A for Y in A]
            # the bushy/tall trees with distinct colourings of every vertex
            r += [w @ ((A[X] @ one) * (A[Y] @ one) * (A[Z] @ one)) - 1 / 4
                  for X in A for Y in A for Z in A]
            r += [w @ ((A[X] @ one) * (A[Y] @ (A[Z] @ one))) - 1 / 8
                  for X in A for Y in A for Z in A]
            r += [w @ A[X] @ ((A[Y] @ one) * (A[Z] @ one)) - 1 / 12
                  for X in A for Y in A for Z in A]
            r += [w @ A[X] @ A[Y] @ A[Z] @ one - 1 / 24 for X in A for Y in A for Z in A]
        return float(np.max(np.abs(r)))

    return {"row_sums": float(max(np.max(np.abs(tab.AE @ one - c)),
                                  np.max(np.abs(tab.AI @ one - c)))),
            "b_order4": conds(tab.b, 4), "bhat_order3": conds(tab.bhat, 3),
            "bhat_not_order4": conds(tab.bhat, 4)}


# ---------------------------------------------------------------------------------------
# The physics: lr_axes / lr_rest (generated C of the lowrank library, called through
# ctypes), ŴᵀS in NumPy, the Newton block by CasADi AD on the virtual machine.
# ---------------------------------------------------------------------------------------
class _CKernel:
    """A CasADi-generated C function called through ctypes on fixed NumPy buffers."""

    def __init__(self, lib, name: str, n_in: list[int], n_out: list[int]):
        i64 = ctypes.c_longlong
        work = getattr(lib.kernels, name + "_work")
        work.argtypes = [ctypes.POINTER(i64)] * 4
        sz = [i64() for _ in range(4)]
        if work(*[ctypes.byref(s) for s in sz]):
            raise RuntimeError(f"{name}_work failed")
        self.ins = [np.zeros(n) for n in n_in]
        self.outs = [np.zeros(n) for n in n_out]
        self._arg = (ctypes.c_void_p * (sz[0].value + 1))(*[a.ctypes.data for a in self.ins])
        self._res = (ctypes.c_void_p * (sz[1].value + 1))(*[a.ctypes.data for a in self.outs])
        self._iw = (i64 * (sz[2].value + 1))()
        self._w = (ctypes.c_double * (sz[3].value + 1))()
        self._f = getattr(lib.kernels, name)
        self._f.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        self._f.restype = ctypes.c_int

    def __call__(self) -> None:
        if self._f(self._arg, self._res, self._iw, self._w, 0):
            raise RuntimeError("kernel failed")


class Physics:
    """The learning network split as the IMEX pair needs it.

    Weights are held as an (N, 3, N_n) array (the state layout: column-major N_n × 3 per
    agent), the rest as the 246-vector ``xr``.
    """

    def __init__(self, network):
        from formlearn_sym.solver.lowrank.build import build_lowrank
        from formlearn_sym.solver.lowrank.kernels import axes_function, rest_function

        sc, lay = network.scenario, network.layout
        self.net = network
        self.N = sc.n_agents
        self.n1, self.n2, self.n3 = sc.lattice.nodes
        self.nn = self.n1 * self.n2 * self.n3
        self.nw = lay.n_weights
        self.nr = lay.size - self.nw
        self.Gamma, self.sigma = float(sc.gains.Gamma), float(sc.gains.sigma)
        na = self.n1 + self.n2 + self.n3
        self.lib = build_lowrank(network)
        pn = network.params()[network.param_layout.n_weights:]  # the scenario's numbers
        self._axes = _CKernel(self.lib, "lr_axes", [self.nr, pn.size], [na * self.N])
        self._rest = _CKernel(self.lib, "lr_rest", [self.nr, 3 * self.N, 1, pn.size],
                              [self.nr, 3 * self.N])
        self._axes.ins[1][:] = pn
        self._rest.ins[3][:] = pn
        self.na = na
        # Newton block: ∂ẋr/∂xr through lr_rest and through Ŵᵀ S(ν) (CasADi AD, VM)
        ax, rs = axes_function(network), rest_function(network)
        xr = ca.MX.sym("xr", self.nr)
        W = ca.MX.sym("W", self.nw)
        E = ax(xr, pn)
        cols = []
        for a in range(self.N):
            e = E[:, a]
            S = ca.kron(e[0:self.n1], ca.kron(e[self.n1:self.n1 + self.n2], e[self.n1 + self.n2:]))
            cols.append(ca.mtimes(ca.reshape(W[a * self.nn * 3:(a + 1) * self.nn * 3], self.nn, 3).T, S))
        xd, _ = rs(xr, ca.horzcat(*cols), 0.0, pn)
        self._jac = ca.Function("imex_jac", [xr, W], [ca.jacobian(xd, xr)])
        self.n_eval = 0      # evaluations with a weight pass (ŴᵀS) + kernels
        self.n_kernels = 0   # kernel-only evaluations (S, z2 at a converged stage)
        self.n_jac = 0

    def S(self, xr: np.ndarray) -> np.ndarray:
        """S(ν) of every agent, (N, N_n) (the separable lattice, as lr_axes gives it)."""
        self._axes.ins[0][:] = xr
        self._axes()
        E = self._axes.outs[0].reshape(self.N, self.na)
        e1, e2, e3 = E[:, :self.n1], E[:, self.n1:self.n1 + self.n2], E[:, self.n1 + self.n2:]
        return (e1[:, :, None, None] * e2[:, None, :, None] * e3[:, None, None, :]).reshape(self.N, self.nn)

    def f(self, xr: np.ndarray, W: np.ndarray, count: bool = True):
        """(ẋr, z2 (3, N), S) at (xr, Ŵ): one weight pass (ŴᵀS) + the kernels."""
        S = self.S(xr)
        WS = np.einsum("acn,an->ac", W, S)  # (N, 3) = column-major 3 × N
        self._rest.ins[0][:] = xr
        self._rest.ins[1][:] = WS.ravel()
        self._rest()
        if count:
            self.n_eval += 1
        return self._rest.outs[0].copy(), self._rest.outs[1].reshape(self.N, 3).copy(), S

    def z2_S(self, xr: np.ndarray, W: np.ndarray):
        """z2 and S at a converged stage (they do not depend on Ŵ: in C no weight pass)."""
        self.n_kernels += 1
        _, z2, S = self.f(xr, W, count=False)
        return z2, S

    def wdot(self, W: np.ndarray, z2: np.ndarray, S: np.ndarray) -> np.ndarray:
        """Law (17): Ŵ̇ = −Γ(S z2ᵀ + σŴ), (N, 3, N_n)."""
        return -self.Gamma * (z2[:, :, None] * S[:, None, :] + self.sigma * W)

    def jac(self, xr: np.ndarray, W: np.ndarray) -> np.ndarray:
        """Dense ∂ẋr/∂xr (246 × 246), Ŵᵀ∂S/∂ν included."""
        self.n_jac += 1
        return np.asarray(self._jac(xr, W.ravel()).full())

    def split(self, x: np.ndarray):
        return x[:self.nw].reshape(self.N, 3, self.nn).copy(), x[self.nw:].copy()

    def join(self, W: np.ndarray, xr: np.ndarray) -> np.ndarray:
        return np.concatenate([W.ravel(), xr])


# ---------------------------------------------------------------------------------------
# The ARK integrator
# ---------------------------------------------------------------------------------------
@dataclasses.dataclass
class ArkStats:
    """Counters of an :class:`ArkImex` run (all counts)."""

    steps: int = 0
    rejected: int = 0          # error test failures
    newton_fails: int = 0      # step retries after a Newton failure
    stages: int = 0            # implicit stages solved (attempts included)
    newton_iters: int = 0      # = evaluations with a weight pass in the implicit stages
    jac: int = 0
    lu: int = 0
    evals: int = 0             # all evaluations with a weight pass (stage 1 + Newton)
    kernel_only: int = 0       # converged-stage S, z2 (no weight pass)
    weight_stage_passes: int = 0   # forming Ŵ_i (attempted stages 2..6)
    h_after: list = dataclasses.field(default_factory=list)

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        h = np.asarray(d.pop("h_after"))
        d["h_median_after_s"] = float(np.median(h)) if h.size else float("nan")
        d["h_mean_after_s"] = float(np.mean(h)) if h.size else float("nan")
        d["newton_per_stage"] = self.newton_iters / max(self.stages, 1)
        return d


class ArkImex:
    """ARK4(3)6L[2]SA: weights explicit, the 246 other states implicit (see the module)."""

    def __init__(self, phys: Physics, rtol: float = 1e-6, atol: float = 1e-8,
                 nlscoef: float = 0.1, maxcor: int = 3, msbj: int = 50, msbp: int = 20,
                 dgmax: float = 0.3,
                 newton_norm: str = "all", predictor: str = "hermite",
                 tab: _Tableau = ARK436):
        self.p, self.tab = phys, tab
        self.rtol, self.atol = rtol, atol
        self.nlscoef, self.maxcor, self.msbj, self.dgmax = nlscoef, maxcor, msbj, dgmax
        self.msbp = msbp
        self.lu_step = 0
        self.n = phys.nw + phys.nr
        # "all": the step's error norm (RMS over all 7,926 states, δ of the weights 0, as
        # ARKODE would with one error weight vector); "rest": RMS over the 246 implicit
        # states only, 5.7× stricter
        self.n_newton = self.n if newton_norm == "all" else phys.nr
        self.st = ArkStats()
        self.predictor = predictor
        self._prev = None
        self.J = None
        self.lu = None
        self.gam_lu = None
        self.jac_step = -10**9
        self.crate = 1.0

    def _norm2(self, dW, dr, scW, scr) -> float:
        """Sum of squares of the scaled errors (weights and rest)."""
        return float(np.sum((dW / scW) ** 2) + np.sum((dr / scr) ** 2))

    def _setup(self, W, xr, gam, new_jac: bool) -> None:
        if new_jac or self.J is None:
            self.J = self.p.jac(xr, W)
            self.st.jac += 1
            self.jac_step = self.st.steps
        self.lu = sla.lu_factor(np.eye(self.p.nr) - gam * self.J, check_finite=False)
        self.gam_lu = gam
        self.lu_step = self.st.steps
        self.crate = 1.0  # as CVODE: the rate estimate restarts with a new matrix
        self.st.lu += 1

    def _stage(self, r, z, Wi, gam, scr):
        """Simplified Newton for z = r + gam f(z; Wi). Returns z or None (failure)."""
        delp = None
        sqn = math.sqrt(self.n_newton)
        for m in range(self.maxcor):
            fz, _, _ = self.p.f(z, Wi)
            self.st.newton_iters += 1
            self.st.evals += 1
            d = sla.lu_solve(self.lu, r + gam * fz - z, check_finite=False)
            if self.gam_lu != gam:  # CVODE's correction for a stale hγ in M
                d *= 2.0 / (1.0 + gam / self.gam_lu)
            z = z + d
            # the step's error norm: RMS over all states, weights' δ = 0
            dl = float(np.sqrt(np.sum((d / scr) ** 2))) / sqn
            if not np.isfinite(dl):
                return None
            if delp is not None:
                self.crate = max(0.3 * self.crate, dl / delp)
                if dl > 2.0 * delp:
                    return None
            if dl * min(1.0, self.crate) <= self.nlscoef:
                return z
            delp = dl
        return None

    def _predict(self, i, h, r, gam, kI):
        """Stage predictor: the cubic Hermite through the last step (x_{n−1}, ẋ_{n−1},
        x_n, ẋ_n) extrapolated to t_n + c_i h ("hermite", as ARKODE's maximum-order
        predictor); "simple": r_i + hγ k_{i−1}; the first step uses "simple"."""
        if self.predictor == "hermite" and self._prev is not None:
            x0, f0, x1, f1, hp = self._prev
            s = 1.0 + self.tab.c[i] * h / hp
            h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
            h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
            return h00 * x0 + h10 * hp * f0 + h01 * x1 + h11 * hp * f1
        return r + gam * kI[i - 1]

    def step(self, W, xr, fE1, fI1, h):
        """One attempt. Returns (W1, xr1, err) or None on a Newton failure."""
        T, p = self.tab, self.p
        gam = h * T.gamma
        if (self.J is None or abs(gam / self.gam_lu - 1.0) > self.dgmax
                or self.st.steps - self.lu_step >= self.msbp):
            self._setup(W, xr, gam, new_jac=self.st.steps - self.jac_step >= self.msbj)
        kE, kI = [fE1], [fI1]
        scr = self.atol + self.rtol * np.abs(xr)
        for i in range(1, 6):
            Wi = W + h * sum(T.AE[i, j] * kE[j] for j in range(i))
            self.st.weight_stage_passes += 1
            r = xr + h * sum(T.AI[i, j] * kI[j] for j in range(i))
            z0 = self._predict(i, h, r, gam, kI)
            self.st.stages += 1
            z = self._stage(r, z0, Wi, gam, scr)
            if z is None:
                return None
            kI.append((z - r) / gam)
            z2, S = p.z2_S(z, Wi)
            self.st.kernel_only += 1
            kE.append(p.wdot(Wi, z2, S))
        W1 = W + h * sum(T.b[j] * kE[j] for j in range(6))
        xr1 = xr + h * sum(T.b[j] * kI[j] for j in range(6))
        d = T.b - T.bhat
        eW = h * sum(d[j] * kE[j] for j in range(6) if d[j] != 0)
        er = h * sum(d[j] * kI[j] for j in range(6) if d[j] != 0)
        scW = self.atol + self.rtol * np.maximum(np.abs(W), np.abs(W1))
        scr2 = self.atol + self.rtol * np.maximum(np.abs(xr), np.abs(xr1))
        err = math.sqrt(self._norm2(eW, er, scW, scr2) / self.n)
        return W1, xr1, err

    def initial_step(self, W, xr, fE1, fI1, t_end) -> float:
        """Hairer–Nørsett–Wanner's starting step (as the DP5 loop), order 4."""
        scW, scr = self.atol + self.rtol * np.abs(W), self.atol + self.rtol * np.abs(xr)
        d0 = math.sqrt(self._norm2(W, xr, scW, scr) / self.n)
        d1 = math.sqrt(self._norm2(fE1, fI1, scW, scr) / self.n)
        h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
        h0 = min(h0, t_end)
        W1, x1 = W + h0 * fE1, xr + h0 * fI1
        fI, z2, S = self.p.f(x1, W1)
        self.st.evals += 1
        fE = self.p.wdot(W1, z2, S)
        d2 = math.sqrt(self._norm2(fE - fE1, fI - fI1, scW, scr) / self.n) / h0
        dm = max(d1, d2)
        h1 = max(1e-6, h0 * 1e-3) if dm <= 1e-15 else (0.01 / dm) ** 0.25
        return min(100 * h0, h1, t_end)

    def run(self, x0: np.ndarray, t_end: float, h_after: float = math.inf,
            record_until: float = -1.0, h0: float | None = None,
            progress: float = 0.0):
        """Integrate from 0 to ``t_end``; returns (x_end, steps) where steps are
        (t, xr, ẋr) at every accepted step up to ``record_until`` (for interpolation)."""
        p = self.p
        W, xr = p.split(x0)
        fI1, z2, S = p.f(xr, W)
        self.st.evals += 1
        fE1 = p.wdot(W, z2, S)
        t = 0.0
        h = h0 if h0 else self.initial_step(W, xr, fE1, fI1, t_end)
        beta, safe = 0.04, 0.9
        expo1 = 0.25 - 0.75 * beta
        facold, reject = 1e-4, False
        rec = [(0.0, xr.copy(), fI1.copy())] if record_until > 0 else []
        next_print = progress
        while t < t_end * (1 - 1e-14):
            last = h >= (t_end - t) * (1 - 1e-12)
            if last:
                h = t_end - t
            out = self.step(W, xr, fE1, fI1, h)
            if out is None:
                self.st.newton_fails += 1
                if self.st.steps > self.jac_step:  # stale J: refresh it and retry
                    self._setup(W, xr, h * self.tab.gamma, new_jac=True)
                else:
                    h *= 0.25
                    self._setup(W, xr, h * self.tab.gamma, new_jac=False)
                reject = True
                continue
            W1, xr1, err = out
            fac11 = err ** expo1 if err > 0 else 0.0
            fac = fac11 / facold ** beta
            fac = max(0.1, min(5.0, fac / safe))
            hnew = h / fac
            if err > 1.0 or not np.isfinite(err):
                self.st.rejected += 1
                h = h / min(5.0, fac11 / safe) if np.isfinite(err) else h * 0.25
                reject = True
                continue
            facold = max(err, 1e-4)
            if reject and hnew > h:
                hnew = h
            reject = False
            self.st.steps += 1
            if t >= h_after:
                self.st.h_after.append(h)
            t = t_end if last else t + h
            xr_old, fI_old = xr, fI1
            W, xr = W1, xr1
            fI1, z2, S = p.f(xr, W)  # stage 1 of the next step (no FSAL for the pair)
            self.st.evals += 1
            self._prev = (xr_old, fI_old, xr, fI1, h)
            fE1 = p.wdot(W, z2, S)
            if t <= record_until + 1e-9 and record_until > 0:
                rec.append((t, xr.copy(), fI1.copy()))
            if progress and t >= next_print:
                print(f"  t = {t:8.2f} s  steps {self.st.steps}  h {h:.4f}", file=sys.stderr)
                next_print += progress
            h = hnew
        return p.join(W, xr), rec


def hermite(rec, times: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation of the recorded rest states at ``times`` (rows)."""
    ts = np.array([r[0] for r in rec])
    out = np.empty((times.size, idx.size))
    for k, tq in enumerate(times):
        j = min(max(np.searchsorted(ts, tq) - 1, 0), len(ts) - 2)
        t0, x0, f0 = rec[j]
        t1, x1, f1 = rec[j + 1]
        hh = t1 - t0
        s = (tq - t0) / hh
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        out[k] = (h00 * x0[idx] + h10 * hh * f0[idx] + h01 * x1[idx] + h11 * hh * f1[idx])
    return out


# ---------------------------------------------------------------------------------------
# References: the DP5 lowrank loop and a tight CVODES run
# ---------------------------------------------------------------------------------------
def dp5_span(net, x0: np.ndarray, span: float, rtol=1e-6, atol=1e-8):
    """The lowrank DP5 loop over [0, span] in one call from x0: (x_end, stats, CPU s)."""
    from formlearn_sym.solver.lowrank.integrator import LowRankSettings, lowrank_integrator

    integ = lowrank_integrator(net, np.array([span]), LowRankSettings(rtol=rtol, atol=atol))
    c0 = time.process_time()
    X = integ(x0=x0)["xf"][:, -1].copy()
    return X, integ.stats(), time.process_time() - c0


def tight_run(net, horizon: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A tight CVODES Adams run (rtol 1e-10, atol 1e-12), the speed benchmark's accuracy
    reference: (times, eta (n, N, 3) on the output grid, the full state at the end)."""
    from formlearn_sym.solver.engine import simulate

    sc = net.scenario
    tight = dataclasses.replace(sc.solver, method="adams", compile=False, rtol=1e-10, atol=1e-12)
    ref = simulate(net, horizon, settings=tight)
    return np.asarray(ref.time), np.asarray(ref.eta), np.asarray(ref.final_state)


def tight_eta(net, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """(times, eta) of :func:`tight_run`."""
    return tight_run(net, horizon)[:2]


def dp5_grid(net, x0: np.ndarray, grid: np.ndarray, rtol=1e-6, atol=1e-8):
    """The DP5 loop from x0 with dense output on ``grid`` (> 0): (X (n, len), stats)."""
    from formlearn_sym.solver.lowrank.integrator import LowRankSettings, lowrank_integrator

    integ = lowrank_integrator(net, grid, LowRankSettings(rtol=rtol, atol=atol))
    return integ(x0=x0)["xf"].copy(), integ.stats()


def window_accuracy(net, phys, x_start: np.ndarray, span: float = 20.0,
                    variants: dict | None = None) -> dict:
    """max |η − η_ref| over a window started from ``x_start``: the reference is the DP5
    loop at rtol 1e-10, atol 1e-12; compared are DP5 at 1e-6/1e-8 and the ARK variants
    (Hermite-interpolated onto the 0.1 s grid, and exactly at the window's end)."""
    grid = np.arange(1, int(round(span / 0.1)) + 1) * 0.1
    lay = net.layout
    idx = eta_rest_index(net)
    Xr, _ = dp5_grid(net, x_start, grid, 1e-10, 1e-12)
    ref = Xr[lay.n_weights:][idx].T
    Xd, std = dp5_grid(net, x_start, grid)
    out = {"dp5": {"grid_m": float(np.max(np.abs(Xd[lay.n_weights:][idx].T - ref))),
                   "end_m": float(np.max(np.abs(Xd[lay.n_weights:][idx, -1] - ref[-1]))),
                   "steps": std["nsteps"], "rejected": std["netfails"]}}
    for name, kw in (variants or {"ark": {}}).items():
        phys.n_eval = phys.n_kernels = 0
        ark = ArkImex(phys, **kw)
        x_end, rec = ark.run(x_start, span, record_until=span)
        eta = hermite(rec, grid, idx)
        d = ark.st.as_dict()
        out[name] = {"grid_m": float(np.max(np.abs(eta - ref))),
                     "end_m": float(np.max(np.abs(x_end[lay.n_weights:][idx] - ref[-1]))),
                     "steps": d["steps"], "rejected": d["rejected"],
                     "newton_fails": d["newton_fails"], "newton_per_stage": d["newton_per_stage"],
                     "h_median_s": float(np.median(np.diff([r[0] for r in rec])))}
    return out


def eta_rest_index(net) -> np.ndarray:
    lay = net.layout
    return np.concatenate([np.arange(lay.field(i, "eta").start, lay.field(i, "eta").stop)
                           for i in range(1, net.scenario.n_agents + 1)]) - lay.n_weights


# ---------------------------------------------------------------------------------------
# Unit costs (CPU, this machine) for the cost model
# ---------------------------------------------------------------------------------------
def c_unit_costs(phys: Physics, x: np.ndarray, reps: int = 3000) -> dict[str, float]:
    """CPU µs of generated C (CasADi CodeGenerator, the lowrank kernels' flags), called
    through ctypes on fixed buffers (≈ 0.5–1 µs of ctypes included):

    * ``jac_us``: ∂ẋr/∂xr and ∂ẋr/∂(ŴᵀS) of lr_rest (AD), what a C Newton set-up would
      evaluate; the chain Ŵᵀ∂S/∂ν (five 3 × 3 blocks) is left out (small);
    * ``factor_solve_us``: one sparse QR factorization of M = I − hγJ (J's pattern + I)
      and one solve, CasADi's generated ``casadi_qr`` (a stand-in for a sparse LU, which
      costs about half of a QR);
    * ``factor_us``, ``solve_us``: a sparse LU of M with a minimum-degree ordering
      (:func:`lu_counts`: 3.0 k nonzeros, 8.2 kflop; a solve 6 kflop) at the flop rate
      the generated QR reached (``flop_per_us``). casadi_qr itself orders for QR, fills
      to 30 k nonzeros and is no model of a good C factorization.
    """
    from formlearn_sym.solver.compile import _build_library
    from formlearn_sym.solver.lowrank.build import native_flags
    from formlearn_sym.solver.lowrank.kernels import rest_function

    W, xr = phys.split(x)
    Jd = phys.jac(xr, W)
    rs = rest_function(phys.net)
    xs = ca.MX.sym("xr", phys.nr)
    ws = ca.MX.sym("WS", 3, phys.N)
    xd, _ = rs(xs, ws)
    fjac = ca.Function("imex_cjac", [xs, ws], [ca.jacobian(xd, xs), ca.jacobian(xd, ca.vec(ws))])
    jr, jc = np.nonzero(Jd)
    pat = ca.Sparsity.triplet(phys.nr, phys.nr, [int(v) for v in jr], [int(v) for v in jc]) \
        + ca.Sparsity.diag(phys.nr)
    A = ca.MX.sym("A", pat)
    b = ca.MX.sym("b", phys.nr)
    flin = ca.Function("imex_csolve", [A, b], [ca.solve(A, b, "qr")])
    class _Lib:
        def __init__(self, fs, name):
            self.kernels = ctypes.CDLL(str(_build_library(fs, name, native_flags(), None).library))

    kj = _CKernel(_Lib([fjac], "imex_probe_jac"), "imex_cjac", [phys.nr, 3 * phys.N],
                  [fjac.sparsity_out(0).nnz(), fjac.sparsity_out(1).nnz()])
    kj.ins[0][:] = xr
    M = np.eye(phys.nr) - 0.075 * Jd
    rows, cols = pat.get_triplet()
    kl = _CKernel(_Lib([flin], "imex_probe_qr"), "imex_csolve", [pat.nnz(), phys.nr], [phys.nr])
    # CasADi's nonzeros are column-major: sort the triplets by (col, row)
    order = np.lexsort((np.asarray(rows), np.asarray(cols)))
    kl.ins[0][:] = M[np.asarray(rows)[order], np.asarray(cols)[order]]
    kl.ins[1][:] = 1.0
    out = {}
    for name, k, n in (("jac_us", kj, reps // 10), ("factor_solve_us", kl, reps)):
        k()
        c0 = time.process_time()
        for _ in range(n):
            k()
        out[name] = (time.process_time() - c0) / n * 1e6
    xsol = kl.outs[0].copy()
    out["solve_residual"] = float(np.max(np.abs(M @ xsol - 1.0)))
    # flops of the sparse QR and of one solve with its factors (symbolic counts)
    spA = ca.Sparsity(pat)
    sp_v, sp_r, prinv, pc = spA.qr_sparse()
    vc = np.diff(np.asarray(sp_v.colind()))
    rc = np.diff(np.asarray(sp_r.colind()))
    qr_flops = float(np.sum(4.0 * vc * rc))
    solve_flops = 4.0 * (sp_v.nnz() + sp_r.nnz())
    out.update({"qr_flops": qr_flops, "qr_solve_flops": solve_flops,
                "nnz_V": sp_v.nnz(), "nnz_R": sp_r.nnz(), "nnz_M": pat.nnz()})
    out.update(lu_counts(M))
    # a C sparse LU (CSparse/KLU) with a fill-reducing symmetric ordering, at the flop
    # rate the generated QR reached here
    rate = (qr_flops + solve_flops) / out["factor_solve_us"]  # flop per µs
    out["flop_per_us"] = rate
    out["factor_us"] = out["lu_flops"] / rate
    out["solve_us"] = out["lu_solve_flops"] / rate
    return out


def lu_counts(M: np.ndarray) -> dict:
    """Fill and flops of a sparse LU of M with SuperLU's minimum degree on Mᵀ+M (no
    pivoting needed: M = I − hγJ is dominated by its diagonal here)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    lu = spla.splu(sp.csc_matrix(M), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0)
    L, U = sp.csc_matrix(lu.L), sp.csr_matrix(lu.U)
    lc, ur = np.diff(L.indptr) - 1, np.diff(U.indptr) - 1
    return {"lu_nnz": int(L.nnz + U.nnz), "lu_flops": float(np.sum(lc + 2 * lc * ur)),
            "lu_solve_flops": float(2 * (L.nnz + U.nnz))}


def cost_model(ark: dict, dp5: dict, per_attempt_us: float, units: dict,
               share_stage: float = 0.40, share_end: float = 0.35, share_arith: float = 0.10,
               kernel_share: float = 15 / 24) -> dict:
    """C cost (µs) of the IMEX loop from its counts and the DP5 loop's unit costs.

    A DP5 attempt (six stage evaluations, the seventh is FSAL) costs ``per_attempt_us``
    P: its six ŴᵀS passes + kernels ``share_stage`` P (one evaluation e = share_stage
    P/6), the end-of-step weight pass (new weights and their share of the error norm: a
    read and a write of 7,680 values) w = ``share_end`` P, the 246-state stage arithmetic
    a = ``share_arith`` P/6 per stage, the rest (step control, output) o = (1 − ...) P.
    The IMEX loop pays, from its counts:

    * e per evaluation with a fresh ŴᵀS(ν) (stage 1 and every Newton iteration; the
      explicit weight stages in low-rank form as in DP5, whose combination cost is in e);
    * ``kernel_share`` e per converged stage (S(ν_i) and z2 for Ŵ̇_i: the kernels, no
      weight pass; the kernels are ≈ 15 % and the ŴᵀS passes ≈ 9 % of a DP5 attempt);
    * w + o per attempt that reaches the error test (accepted + rejected), o per
      Newton-failed attempt;
    * 2a per implicit stage (r_i, k_i and the Newton update are ~2× DP5's stage sum);
    * one sparse solve per Newton iteration, one factorization per set-up, one Jacobian
      evaluation per refresh (generated C and flop counts, :func:`c_unit_costs`).
    """
    P = per_attempt_us
    e = share_stage * P / 6
    w = share_end * P
    a = share_arith * P / 6
    o = (1 - share_stage - share_end - share_arith) * P
    attempts_d = dp5["steps"] + dp5["rejected"]
    tested = ark["steps"] + ark["rejected"]
    solve = units["solve_us"]
    fact = units["factor_us"]
    parts = {
        "evals": ark["evals"] * e,
        "kernel_only": ark["kernel_only"] * kernel_share * e,
        "end_weight_pass": tested * w,
        "stage_arith": ark["stages"] * 2 * a,
        "bookkeeping": tested * o + ark["newton_fails"] * o,
        "newton_solves": ark["newton_iters"] * solve,
        "factorizations": ark["lu"] * fact,
        "jacobians": ark["jac"] * units["jac_us"],
    }
    imex = sum(parts.values())
    dp5_us = attempts_d * P
    return {"dp5_s": dp5_us * 1e-6, "imex_s": imex * 1e-6, "speedup_dp5_over_imex": dp5_us / imex,
            "parts_s": {k: v * 1e-6 for k, v in parts.items()}, "e_us": e, "w_us": w,
            "dp5_attempts": attempts_d, "imex_attempts": tested + ark["newton_fails"]}


# ---------------------------------------------------------------------------------------
def _build(preset: str = "scaled"):
    from formlearn_sym.network.assembly import build_network
    from formlearn_sym.scenario import load_preset

    sc = load_preset(preset)
    return build_network(sc, "learning")


def check_split(phys: Physics, net, seed: int = 0) -> float:
    """max |split RHS − Network.rhs| / max |Network.rhs| at a random state."""
    rng = np.random.default_rng(seed)
    x = net.initial_state() + 0.05 * rng.standard_normal(net.layout.size)
    full = np.asarray(net.rhs(x, net.params()).full()).ravel()
    W, xr = phys.split(x)
    fI, z2, S = phys.f(xr, W, count=False)
    fE = phys.wdot(W, z2, S)
    mine = phys.join(fE, fI)
    return float(np.max(np.abs(mine - full)) / np.max(np.abs(full)))


def run_quick(horizon: float = 2.0) -> dict:
    """Short run from x(0): order conditions, the split's RHS, the prototype against a
    tight CVODES run and against the DP5 loop (max |Δη| over the 0.1 s output grid)."""
    net = _build()
    phys = Physics(net)
    x0 = net.initial_state()
    out = {"order": order_residuals(), "split_rel": check_split(phys, net)}
    ark = ArkImex(phys)
    c0 = time.process_time()
    x_end, rec = ark.run(x0, horizon, record_until=horizon)
    out["ark_cpu_s"] = time.process_time() - c0
    out["ark"] = ark.st.as_dict()
    ts, eta_ref = tight_eta(net, horizon)
    idx = eta_rest_index(net)
    eta = hermite(rec, ts, idx).reshape(ts.size, net.scenario.n_agents, 3)
    out["eta_err_vs_tight_m"] = float(np.max(np.abs(eta - eta_ref)))
    _, st, cpu = dp5_span(net, x0, horizon)
    out["dp5"] = {"steps": st["nsteps"], "rejected": st["netfails"], "nfevals": st["nfevals"],
                  "cpu_s": cpu}
    return out


def run_full(t_mid: float = 300.0, t_end: float = 1000.0, progress: float = 50.0,
             acc_s: float = 20.0, ark_kw: dict | None = None) -> dict:
    """0–t_mid from x(0) and t_mid–t_end from the DP5 state at t_mid, ARK and DP5; the
    accuracy over 0–acc_s against the tight run; unit costs; the cost model."""
    net = _build()
    phys = Physics(net)
    x0 = net.initial_state()
    res = {"order": order_residuals(), "split_rel": check_split(phys, net)}
    # DP5 (the C loop) over the same two spans, one call each
    x_mid, st1, cpu1 = dp5_span(net, x0, t_mid)
    _, st2, cpu2 = dp5_span(net, x_mid, t_end - t_mid)
    res["dp5"] = {"span1": {"steps": st1["nsteps"], "rejected": st1["netfails"],
                            "nfevals": st1["nfevals"], "cpu_s": cpu1},
                  "span2": {"steps": st2["nsteps"], "rejected": st2["netfails"],
                            "nfevals": st2["nfevals"], "cpu_s": cpu2}}
    print("DP5", res["dp5"], file=sys.stderr)
    # accuracy over 0–acc_s
    ts, eta_ref = tight_eta(net, acc_s)
    idx = eta_rest_index(net)
    for name, x_start, span, rec_until, h_after in (("span1", x0, t_mid, acc_s, 100.0),
                                                    ("span2", x_mid, t_end - t_mid, -1, 0.0)):
        phys.n_eval = phys.n_kernels = 0
        ark = ArkImex(phys, **(ark_kw or {}))
        c0 = time.process_time()
        _, rec = ark.run(x_start, span, h_after=h_after, record_until=rec_until,
                         progress=progress)
        d = ark.st.as_dict()
        d["python_cpu_s"] = time.process_time() - c0
        res[f"ark_{name}"] = d
        print(name, d, file=sys.stderr)
        if rec_until > 0:
            eta = hermite(rec, ts, idx).reshape(ts.size, net.scenario.n_agents, 3)
            res["eta_err_vs_tight_m"] = float(np.max(np.abs(eta - eta_ref)))
    res["ark_settings"] = dict(ark_kw or {})
    res["window_600"] = window_accuracy(net, phys, dp5_span(net, x0, 600.0)[0], 20.0,
                                        {"ark": dict(ark_kw or {})})
    res["units_c"] = c_unit_costs(phys, x_mid)
    res["cost"] = cost_report(res)
    return res


def cost_report(res: dict, per_attempt_us: float | None = None, lin_factor: float = 1.0) -> dict:
    """The cost model applied to a :func:`run_full` result (see :func:`cost_model`)."""
    d1, d2 = res["dp5"]["span1"], res["dp5"]["span2"]
    att = d1["steps"] + d1["rejected"] + d2["steps"] + d2["rejected"]
    measured = (d1["cpu_s"] + d2["cpu_s"]) / att * 1e6
    P = per_attempt_us or measured
    out = {"dp5_measured_cpu_s": d1["cpu_s"] + d2["cpu_s"], "dp5_us_per_attempt": measured}
    for span in ("span1", "span2", "total"):
        if span == "total":
            a = {k: res["ark_span1"][k] + res["ark_span2"][k] for k in _COUNT_KEYS}
            d = {"steps": d1["steps"] + d2["steps"], "rejected": d1["rejected"] + d2["rejected"]}
        else:
            a = {k: res[f"ark_{span}"][k] for k in _COUNT_KEYS}
            d = res["dp5"][span]
        u = dict(res["units_c"])
        u["factor_us"] *= lin_factor
        u["solve_us"] *= lin_factor
        out[span] = cost_model(a, d, P, u)
    return out


_COUNT_KEYS = ("steps", "rejected", "newton_fails", "evals", "kernel_only", "stages",
               "newton_iters", "lu", "jac")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 s from x(0) with checks")
    ap.add_argument("--full", action="store_true", help="0–300 s and 300–1000 s")
    ap.add_argument("--t-mid", type=float, default=300.0)
    ap.add_argument("--t-end", type=float, default=1000.0)
    ap.add_argument("--msbp", type=int, default=20, help="steps between Newton set-ups")
    ap.add_argument("--msbj", type=int, default=50, help="steps between Jacobians")
    ap.add_argument("--json", help="write the results here")
    a = ap.parse_args(argv)
    kw = {"msbp": a.msbp, "msbj": a.msbj}
    res = run_full(a.t_mid, a.t_end, ark_kw=kw) if a.full else run_quick()
    txt = json.dumps(res, indent=1, default=float)
    print(txt)
    if a.json:
        with open(a.json, "w") as fh:
            fh.write(txt)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
