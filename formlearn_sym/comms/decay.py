"""An independent check of the period map: integrate the sampled observer and fit its decay.

:func:`simulate_sampled_error` integrates the observer itself (CVODES, held inputs) and
fits the decay per period, to compare with the spectral radius of
:func:`~formlearn_sym.comms.error_map.period_map`. Under a zero-order hold every held
estimate also lags the moving leader: the error equation gets the forcing
β1 Σ_j a_ij (χ0(t_s) − χ0(t)) (t_s the send time), which does not depend on χ̃ and so does not
change stability, but costs accuracy of the order of |χ̇0|·(T + d). With the propagating hold
it vanishes once Â = A0. :func:`simulate_sampled_error` with ``chi0`` shows that cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..upper.graph import Digraph
from .error_map import ErrorJacobian, SamplingSettings, _age, sampled_observer_error_function

__all__ = ["SimulatedDecay", "simulate_sampled_error"]


@dataclass(frozen=True)
class SimulatedDecay:
    """Direct simulation of the sampled observer error.

    Attributes
    ----------
    times : (n+1,) array
        Period boundaries t_k = kT.
    states : (n+1, 6N) array
        χ̃(t_k).
    log_norms : (n+1,) array
        log ‖χ̃(t_k)‖ (kept as logarithms: an unstable or fast map over- or underflows).
    fitted_rate : float
        exp of the least-squares slope of log ‖χ̃(t_k)‖ over the fitting window: the decay per
        period.
    window : (int, int)
        Periods used for the fit.
    """

    times: np.ndarray
    states: np.ndarray
    log_norms: np.ndarray
    fitted_rate: float
    window: tuple[int, int]


def _segment_integrators(graph: Digraph, A0: np.ndarray, beta1: float, beta2: float,
                         s: SamplingSettings, rtol: float, atol: float):
    """One CVODES integrator per segment of a period, and the segments (length, lag, age).

    The state is [χ; held estimates; leader], the parameter the own estimate held at the
    last sample.
    """
    N = graph.n
    n = 6 * N
    f = sampled_observer_error_function(graph, A0, beta1, beta2)
    x = ca.MX.sym("x", n)
    u = ca.MX.sym("u", n)
    w = ca.MX.sym("w", n)
    c0 = ca.MX.sym("c0", 6)
    cont, held = f(x, u, w, c0)
    xdot = cont if s.own == "continuous" else held
    udot = (ca.mtimes(ca.DM(np.kron(np.eye(N), A0)), u) if s.hold == "propagate"
            else ca.MX.zeros(n))
    m, th = s.delay_periods
    T = s.period
    segs = [(th * T, m + 1, (m + 1) * T), ((1 - th) * T, m, (m + th) * T)] if th > 0 else \
        [(T, m, m * T)]
    ode = ca.vertcat(xdot, udot, ca.mtimes(ca.DM(A0), c0))
    ints = [ca.integrator(f"sampled_observer_segment{k}", "cvodes",
                          {"x": ca.vertcat(x, u, c0), "p": w, "ode": ode},
                          0.0, tau, {"reltol": rtol, "abstol": atol})
            for k, (tau, _, _) in enumerate(segs)]
    return ints, segs


def _fitted_decay(T: float, X: list, log_nrm: list, n_periods: int,
                  fit_from: float) -> SimulatedDecay:
    """The least-squares decay per period over the last (1 − ``fit_from``) of the run."""
    X = np.array(X)
    log_nrm = np.array(log_nrm)
    k0 = min(int(fit_from * n_periods), n_periods - 2)
    kk = np.arange(k0, n_periods + 1)
    slope = float(np.polyfit(kk, log_nrm[kk], 1)[0])
    return SimulatedDecay(T * np.arange(n_periods + 1), X, log_nrm, math.exp(slope),
                          (int(k0), int(n_periods)))


def simulate_sampled_error(graph: Digraph, A0: np.ndarray, beta1: float,
                           settings: SamplingSettings, x0: np.ndarray, n_periods: int,
                           beta2: float = 1.0, rtol: float = 1e-10, atol: float = 1e-14,
                           fit_from: float = 0.3, chi0: np.ndarray | None = None) -> SimulatedDecay:
    """Integrate the sampled observer with held inputs (CVODES) and fit its decay per period.

    The integrator is built once per segment length and re-initialised at each reception, as
    the hybrid simulation does. Until the first delivery the receivers hold x0 stamped t = 0
    (the boot exchange; the propagating hold ages it from 0). The fit
    uses periods ``fit_from``·n_periods to n_periods (the transient and any Jordan-block
    polynomial factor fade with the window's length).

    Parameters
    ----------
    graph, A0, beta1, settings, beta2
        As for :func:`sampled_observer_error_function` and :func:`period_map`.
    x0 : (6N,) array
        χ̃(0) (error coordinates), or χ̂(0) when ``chi0`` is given.
    n_periods : int
    rtol, atol : float
        CVODES tolerances (``atol`` relative to the state's scale: a linear run is rescaled).
    chi0 : (6,) array or None
        ``None``: error coordinates, the leader at the origin (the homogeneous error, the
        period map's system). Else the leader's initial state: the estimates χ̂ are integrated
        with the leader moving (χ̇0 = A0 χ0, its message continuous), so a zero-order hold's
        lag behind the leader shows; the states returned are still χ̃ = χ̂ − 1⊗χ0.
    """
    s = settings
    N = graph.n
    n = 6 * N
    _, th = s.delay_periods
    T = s.period
    ints, segs = _segment_integrators(graph, A0, beta1, beta2, s, rtol, atol)
    jac = ErrorJacobian(np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n)),
                        np.asarray(A0, float))
    linear = chi0 is None
    lead = np.zeros(6) if linear else np.asarray(chi0, float).copy()
    # a linear run's working samples are rescaled together when they leave [1e-6, 1e6];
    # each output sample keeps its true log-norm
    keep = max(seg[1] for seg in segs) + 1
    hist = [np.asarray(x0, float).copy()]
    log_scale = 0.0
    X = [hist[0] - np.tile(lead, N)]
    a0 = float(np.linalg.norm(X[0]))
    log_nrm = [math.log(a0) if a0 > 0 else -math.inf]
    holds: dict[float, np.ndarray] = {}  # the hold applied at reception, by message age

    def hold(age: float) -> np.ndarray:
        key = round(age, 12)
        if key not in holds:
            holds[key] = _age(jac, s.hold, age)
        return holds[key]

    starts = [0.0, th * T]
    for k in range(n_periods):
        xn = hist[-1]
        xc = xn
        for I, (tau, lag, age), off in zip(ints, segs, starts):
            # before the first delivery the receivers hold the boot message, stamped t = 0
            if k - lag < 0:
                age = k * T + off
            src = hist[max(0, len(hist) - 1 - lag)]
            r = np.asarray(I(x0=np.concatenate([xc, hold(age) @ src, lead]), p=xn)["xf"]).ravel()
            xc, lead = r[:n], r[2 * n:]
        hist = (hist + [xc])[-keep:]
        err = xc - np.tile(lead, N)
        a = float(np.linalg.norm(err))
        log_nrm.append(math.log(a) + log_scale if a > 0 else -math.inf)
        with np.errstate(over="ignore", under="ignore"):
            X.append(err * math.exp(min(log_scale, 700.0)))
        if linear and a > 0 and not (1e-6 < a < 1e6):
            hist = [v / a for v in hist]
            log_scale += math.log(a)
    return _fitted_decay(T, X, log_nrm, n_periods, fit_from)
