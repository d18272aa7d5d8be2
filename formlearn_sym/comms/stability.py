"""Stability of the distributed observer with sampled, delayed neighbour messages.

Once Â_0^i has converged to A0 (eq. (6) does not involve χ̂, and Theorem 1 makes Ã → 0), the
χ̂ part of eq. (3) is linear. With neighbour messages received every T s after a delay d, the
error χ̃ = χ̂ − 1⊗χ0 of all agents obeys, between receptions,

    χ̃̇(t) = F χ̃(t) + G u(t),            (own estimate continuous, "hybrid")
    χ̃̇(t) = (I⊗A0) χ̃(t) + G u(t) + E χ̃(t_n)   (own estimate held too, "fully discrete")

with F = I⊗A0 − β1 D⊗I6 (D = diag of in-degrees Σ_{j=0..N} a_ij), G = β1 A⊗I6 (A = [a_ij] over
the agents) and E = −β1 D⊗I6, all taken from the CasADi Jacobian of the observer Function of
:mod:`formlearn_sym.upper.observer`. u is what the receivers hold: the neighbours' estimates
sent at t_{n−m} (d = (m + θ)T), either held constant (zero-order hold, u̇ = 0) or propagated from
their time stamp with A0 (u̇ = (I⊗A0) u). The leader's message is continuous (its state is a
reference the agents that see it compute) and adds no error term. Under a zero-order hold
every held estimate also lags the moving leader: the error equation gets the forcing
β1 Σ_j a_ij (χ0(t_s) − χ0(t)) (t_s the send time), which does not depend on χ̃ and so does not
change stability, but costs accuracy of the order of |χ̇0|·(T + d). With the propagating hold
it vanishes once Â = A0. :func:`simulate_sampled_error` with ``chi0`` shows that cost.

Over one period the exact solution of the augmented linear system ż = [[F, G, E], [0, Q, 0],
[0, 0, 0]] z is the matrix exponential; stacking x_n, x_{n−1}, …, x_{n−L} turns the delay into
state, and the period map M has x_{n+1} = Σ_k C_k x_{n−k}. The sampled observer is exponentially
stable iff the spectral radius ρ(M) < 1. :func:`largest_stable_period` and
:func:`largest_stable_delay` find where ρ crosses 1 by a grid scan and bisection;
:func:`simulate_sampled_error` integrates the observer itself (CVODES, held inputs) as an
independent check of ρ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
from scipy.linalg import expm

from ..errors import ScenarioError
from ..upper.graph import Digraph
from ..upper.observer import MESSAGE_SIZE, observer_function

__all__ = [
    "SamplingSettings",
    "ErrorJacobian",
    "PeriodMap",
    "Boundary",
    "SwitchingReport",
    "SimulatedDecay",
    "sampled_observer_error_function",
    "sampled_observer_error_jacobian_function",
    "error_jacobian",
    "period_map",
    "spectral_radius",
    "largest_stable_period",
    "largest_stable_delay",
    "switching_map",
    "RadiusGrid",
    "radius_grid",
    "FrameMap",
    "tdma_frame_map",
    "simulate_sampled_error",
    "SampledObserverReport",
    "check_sampled_observer",
]

_HOLDS = ("zoh", "propagate")
_OWN = ("continuous", "held")


@dataclass(frozen=True)
class SamplingSettings:
    """How the neighbours' estimates reach an agent.

    Parameters
    ----------
    period : float
        Communication period T, s (> 0).
    delay : float
        Delay d ≥ 0 of every message, s (need not be a multiple of T) (default 0).
    hold : {"zoh", "propagate"}
        Between receptions the held neighbour estimate is used as is (``"zoh"``, default) or
        propagated with A0 from its time stamp (``"propagate"``).
    own : {"continuous", "held"}
        The agent's own estimate in eq. (3) is continuous (``"continuous"``, default: the
        hybrid scheme the simulation runs) or also held at the last sample (``"held"``: a fully
        discrete observer, for contrast).
    """

    period: float
    delay: float = 0.0
    hold: str = "zoh"
    own: str = "continuous"

    def __post_init__(self):
        if not (math.isfinite(self.period) and self.period > 0):
            raise ScenarioError("comms.period", f"must be a finite number > 0, got {self.period!r}")
        if not (math.isfinite(self.delay) and self.delay >= 0):
            raise ScenarioError("comms.delay", f"must be a finite number >= 0, got {self.delay!r}")
        if self.hold not in _HOLDS:
            raise ScenarioError("comms.hold", f"must be one of {', '.join(_HOLDS)}, got {self.hold!r}")
        if self.own not in _OWN:
            raise ScenarioError("comms.own", f"must be one of {', '.join(_OWN)}, got {self.own!r}")

    @property
    def delay_periods(self) -> tuple[int, float]:
        """(m, θ) with d = (m + θ)·T, 0 ≤ θ < 1."""
        r = self.delay / self.period
        m = math.floor(r + 1e-12)
        th = r - m
        return m, (0.0 if th < 1e-12 else th)


def sampled_observer_error_function(graph: Digraph, A0: np.ndarray, beta1: float,
                                    beta2: float = 1.0,
                                    name: str = "sampled_observer_error") -> ca.Function:
    """The χ̂ part of eq. (3) of all agents with Â = A0 and held neighbour estimates.

    Each agent's right-hand side is the observer Function of
    :func:`~formlearn_sym.upper.observer.observer_function` with ``nbr_sum`` built from the
    *held* neighbour estimates and the leader's (continuous) state. With ``chi0 = 0`` these are
    the error dynamics χ̃̇ in the coordinates χ̃ = χ̂ − 1⊗χ0 (the equations are linear in χ̂ once
    Â = A0, and the leader's state drops out of the error equation when messages are exact
    or exactly propagated).

    Parameters
    ----------
    graph : Digraph
    A0 : (6, 6) array
    beta1, beta2 : float
        Observer gains (β2 does not enter: Â is converged).
    name : str

    Returns
    -------
    casadi.Function
        Inputs ``chi_tilde`` (6N, agent-major), ``held_nbr`` (6N: the estimate each agent last
        received from each neighbour), ``held_own`` (6N: each agent's own estimate at the last
        sample), ``chi0`` (6: the leader's state, 0 in error coordinates). Outputs
        ``chi_tilde_dot`` (own estimate continuous) and ``chi_tilde_dot_own_held`` (the
        coupling term uses ``held_own``).
    """
    N = graph.n
    A0 = np.asarray(A0, float)
    obs = observer_function(float(beta1), float(beta2))
    x = ca.SX.sym("chi_tilde", 6 * N)
    u = ca.SX.sym("held_nbr", 6 * N)
    w = ca.SX.sym("held_own", 6 * N)
    c0 = ca.SX.sym("chi0", 6)
    vecA = ca.vec(ca.DM(A0))
    A_hat = ca.DM(A0)
    zero = ca.SX.zeros(MESSAGE_SIZE)
    cont, held = [], []
    for i in range(1, N + 1):
        nbr = ca.SX.zeros(MESSAGE_SIZE)
        for j, a in graph.neighbours(i):
            chi = c0 if j == 0 else u[6 * (j - 1):6 * j]
            nbr += a * ca.vertcat(chi, vecA, ca.SX.zeros(6))
        deg = graph.in_degree(i)
        xi, wi = x[6 * (i - 1):6 * i], w[6 * (i - 1):6 * i]
        cont.append(obs(chi_hat=xi, A_hat=A_hat, nbr_sum=nbr, deg=deg)["chi_hat_dot"])
        # own estimate held: A0 x_i + β1 Σ a_ij u_j from the observer with deg 0, and
        # −β1 deg w_i as the difference of the observer at w_i with and without its degree
        free = obs(chi_hat=xi, A_hat=A_hat, nbr_sum=nbr, deg=0)["chi_hat_dot"]
        dw = (obs(chi_hat=wi, A_hat=A_hat, nbr_sum=zero, deg=deg)["chi_hat_dot"]
              - obs(chi_hat=wi, A_hat=A_hat, nbr_sum=zero, deg=0)["chi_hat_dot"])
        held.append(free + dw)
    return ca.Function(name, [x, u, w, c0], [ca.vertcat(*cont), ca.vertcat(*held)],
                       ["chi_tilde", "held_nbr", "held_own", "chi0"],
                       ["chi_tilde_dot", "chi_tilde_dot_own_held"])


def sampled_observer_error_jacobian_function(
        f: ca.Function, name: str = "sampled_observer_error_jacobian") -> ca.Function:
    """``casadi.jacobian`` of :func:`sampled_observer_error_function`.

    Returns
    -------
    casadi.Function
        Inputs as ``f``. Outputs ``F`` = ∂χ̃̇/∂χ̃ (own continuous: I⊗A0 − β1 D⊗I6), ``G`` =
        ∂χ̃̇/∂held_nbr (β1 A⊗I6), ``F_own_held`` = ∂χ̃̇_own_held/∂χ̃ (I⊗A0), ``E`` =
        ∂χ̃̇_own_held/∂held_own (−β1 D⊗I6).
    """
    x, u, w, c0 = f.sx_in()
    c, h = f(x, u, w, c0)
    return ca.Function(name, [x, u, w, c0],
                       [ca.jacobian(c, x), ca.jacobian(c, u), ca.jacobian(h, x), ca.jacobian(h, w)],
                       ["chi_tilde", "held_nbr", "held_own", "chi0"], ["F", "G", "F_own_held", "E"])


@dataclass(frozen=True)
class ErrorJacobian:
    """Numeric blocks of the sampled error dynamics (see the module docstring)."""

    F: np.ndarray
    G: np.ndarray
    F_own_held: np.ndarray
    E: np.ndarray
    A0: np.ndarray

    @property
    def n_agents(self) -> int:
        return self.F.shape[0] // 6


def error_jacobian(graph: Digraph, A0: np.ndarray, beta1: float, beta2: float = 1.0) -> ErrorJacobian:
    """Evaluate :func:`sampled_observer_error_jacobian_function` (at the origin: it is linear)."""
    f = sampled_observer_error_function(graph, A0, beta1, beta2)
    jac = sampled_observer_error_jacobian_function(f)
    z = np.zeros(6 * graph.n)
    out = jac(chi_tilde=z, held_nbr=z, held_own=z, chi0=np.zeros(6))
    blk = {k: np.asarray(ca.DM(out[k]).full()) for k in ("F", "G", "F_own_held", "E")}
    return ErrorJacobian(blk["F"], blk["G"], blk["F_own_held"], blk["E"], np.asarray(A0, float))


@dataclass(frozen=True)
class PeriodMap:
    """The exact error map over one communication period.

    Attributes
    ----------
    settings : SamplingSettings
    matrix : numpy.ndarray
        M, acting on [x_n; x_{n−1}; …; x_{n−L}] (6N(L+1) states).
    lags : int
        L, the number of past samples carried (m, or m + 1 for a fractional delay).
    spectral_radius : float
        ρ(M); the sampled observer is exponentially stable iff ρ < 1.
    """

    settings: SamplingSettings
    matrix: np.ndarray
    lags: int
    spectral_radius: float

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    @property
    def n_states(self) -> int:
        return self.matrix.shape[0]


def _segment(jac: ErrorJacobian, tau: float, hold: str, own: str):
    """Blocks (P_xx, P_xu, P_xw) of exp(Aug·tau) for ż = Aug z, z = [x; u; w]."""
    n = jac.F.shape[0]
    N = n // 6
    Fx = jac.F if own == "continuous" else jac.F_own_held
    E = np.zeros((n, n)) if own == "continuous" else jac.E
    Q = np.kron(np.eye(N), jac.A0) if hold == "propagate" else np.zeros((n, n))
    Aug = np.zeros((3 * n, 3 * n))
    Aug[:n, :n], Aug[:n, n:2 * n], Aug[:n, 2 * n:] = Fx, jac.G, E
    Aug[n:2 * n, n:2 * n] = Q
    P = expm(Aug * tau)
    return P[:n, :n], P[:n, n:2 * n], P[:n, 2 * n:]


def _age(jac: ErrorJacobian, hold: str, seconds: float) -> np.ndarray:
    """S: what the hold makes of an estimate ``seconds`` old at the start of a segment."""
    n = jac.F.shape[0]
    if hold == "zoh":
        return np.eye(n)
    return np.kron(np.eye(n // 6), expm(jac.A0 * seconds))


def period_map(jac: ErrorJacobian, settings: SamplingSettings) -> PeriodMap:
    """The exact error map over one period, the delay as augmented state.

    With d = (m + θ)T: if θ = 0 the receivers hold x_{n−m} over the whole period; otherwise
    x_{n−m−1} on [t_n, t_n + θT) and x_{n−m} on [t_n + θT, t_{n+1}).

    Parameters
    ----------
    jac : ErrorJacobian
    settings : SamplingSettings

    Returns
    -------
    PeriodMap
    """
    s = settings
    T = s.period
    n = jac.F.shape[0]
    m, th = s.delay_periods
    L = m + (1 if th > 0 else 0)
    C = [np.zeros((n, n)) for _ in range(L + 1)]
    if th == 0:
        Pxx, Pxu, Pxw = _segment(jac, T, s.hold, s.own)
        C[0] += Pxx + Pxw
        C[m] += Pxu @ _age(jac, s.hold, m * T)
    else:
        P1 = _segment(jac, th * T, s.hold, s.own)
        P2 = _segment(jac, (1 - th) * T, s.hold, s.own)
        # x' = P1xx x_n + P1xu S(m+1) x_{n-m-1} + P1xw x_n; x_{n+1} = P2xx x' + P2xu S(m+θ) x_{n-m} + P2xw x_n
        C[0] += P2[0] @ (P1[0] + P1[2]) + P2[2]
        C[m + 1] += P2[0] @ P1[1] @ _age(jac, s.hold, (m + 1) * T)
        C[m] += P2[1] @ _age(jac, s.hold, (m + th) * T)
    M = np.zeros((n * (L + 1), n * (L + 1)))
    M[:n, :] = np.hstack(C)
    if L:
        M[n:, :-n] = np.eye(n * L)
    return PeriodMap(s, M, L, spectral_radius(M))


def spectral_radius(M: np.ndarray) -> float:
    """max |λ(M)|."""
    return float(np.max(np.abs(np.linalg.eigvals(M)))) if M.size else 0.0


@dataclass(frozen=True)
class Boundary:
    """Where the spectral radius of the period map crosses 1 along one parameter.

    Attributes
    ----------
    quantity : {"period", "delay"}
    search_range : (float, float)
    value : float
        Largest stable value found (the range's upper end if stable throughout; NaN if
        unstable already at the lower end).
    bracket : (float, float)
        Last stable and first unstable value (equal to ``value`` and inf if stable throughout).
    stable_throughout : bool
    radius_at_value : float
        ρ at ``value``.
    evaluations : int
        Period maps computed.
    """

    quantity: str
    search_range: tuple[float, float]
    value: float
    bracket: tuple[float, float]
    stable_throughout: bool
    radius_at_value: float
    evaluations: int


def _bisect(rho, grid: np.ndarray, quantity: str, rtol: float) -> Boundary:
    n_eval = 0
    last_ok, r_ok = None, math.nan
    for v in grid:
        r = rho(v)
        n_eval += 1
        if r >= 1.0:
            if last_ok is None:
                return Boundary(quantity, (grid[0], grid[-1]), math.nan, (math.nan, float(v)),
                                False, r, n_eval)
            lo, hi = last_ok, float(v)
            while hi - lo > rtol * max(hi, 1e-12):
                mid = 0.5 * (lo + hi)
                rm = rho(mid)
                n_eval += 1
                if rm < 1.0:
                    lo, r_ok = mid, rm
                else:
                    hi = mid
            return Boundary(quantity, (float(grid[0]), float(grid[-1])), lo, (lo, hi), False,
                            r_ok, n_eval)
        last_ok, r_ok = float(v), r
    return Boundary(quantity, (float(grid[0]), float(grid[-1])), float(grid[-1]),
                    (float(grid[-1]), math.inf), True, r_ok, n_eval)


def largest_stable_period(jac: ErrorJacobian, settings: SamplingSettings,
                          search: tuple[float, float] = (0.01, 60.0), n_grid: int = 25,
                          delay_in_periods: float | None = None, rtol: float = 1e-3) -> Boundary:
    """Largest period T for which ρ < 1, other settings fixed.

    A log-spaced grid of ``n_grid`` periods over ``search`` (default 0.01–60 s) finds the first
    unstable period; bisection between it and the last stable one then narrows the crossing to
    ``rtol``. Stability is assumed to be lost only once along the grid (a crossing and a return
    between two grid points would be missed).

    Parameters
    ----------
    delay_in_periods : float or None
        If given, the delay scales with the period (d = this × T); else ``settings.delay`` s.
    """
    def rho(T):
        d = settings.delay if delay_in_periods is None else delay_in_periods * T
        return period_map(jac, replace(settings, period=float(T), delay=d)).spectral_radius
    grid = np.geomspace(search[0], search[1], n_grid)
    return _bisect(rho, grid, "period", rtol)


def largest_stable_delay(jac: ErrorJacobian, settings: SamplingSettings,
                         search: tuple[float, float] | None = None, n_grid: int = 13,
                         rtol: float = 1e-3) -> Boundary:
    """Largest delay d for which ρ < 1 at ``settings.period``.

    Linear grid of ``n_grid`` delays over ``search`` (default 0 to 6 periods), then bisection.
    """
    search = (0.0, 6.0 * settings.period) if search is None else search

    def rho(d):
        return period_map(jac, replace(settings, delay=float(d))).spectral_radius
    return _bisect(rho, np.linspace(search[0], search[1], n_grid), "delay", rtol)


@dataclass(frozen=True)
class RadiusGrid:
    """Spectral radii over a grid of periods and delays (for drawing the stability boundary).

    Attributes
    ----------
    periods : (P,) array
    delays : (Q,) array
        In seconds, or in periods if ``delay_in_periods``.
    delay_in_periods : bool
    radii : (P, Q) array
        ρ of the period map at each (period, delay).
    """

    periods: np.ndarray
    delays: np.ndarray
    delay_in_periods: bool
    radii: np.ndarray


def radius_grid(jac: ErrorJacobian, periods, delays, hold: str = "zoh", own: str = "continuous",
                delay_in_periods: bool = False) -> RadiusGrid:
    """ρ of :func:`period_map` for every period × delay (the axes of a period/delay sweep)."""
    P = np.asarray(periods, float)
    Q = np.asarray(delays, float)
    R = np.array([[period_map(jac, SamplingSettings(float(T), float(d * T if delay_in_periods else d),
                                                    hold, own)).spectral_radius for d in Q]
                  for T in P])
    return RadiusGrid(P, Q, bool(delay_in_periods), R)


@dataclass(frozen=True)
class FrameMap:
    """The exact error map over one TDMA frame (staggered senders).

    Attributes
    ----------
    frame : float
        Frame length T (every sender transmits once per frame), s.
    offsets : dict of int to float
        Send time of each agent within the frame, s.
    delays : dict of int to float
        Delay of each sender's packets, s.
    matrix : numpy.ndarray
        M acting on [χ̃; u; h], u the held estimates (one block per sender), h each sender's
        last ⌊d_j/T⌋ + 1 sent samples.
    spectral_radius : float
    """

    frame: float
    offsets: dict
    delays: dict
    hold: str
    matrix: np.ndarray
    spectral_radius: float

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0


def tdma_frame_map(jac: ErrorJacobian, frame: float, offsets: dict[int, float],
                   delays: dict[int, float] | float = 0.0, hold: str = "zoh") -> FrameMap:
    """Exact error map over one frame when the agents send at different times (TDMA).

    Agent j sends its estimate at ``offsets[j]`` (mod ``frame``) and every receiver gets it
    ``delays[j]`` later; the own estimate is continuous (the hybrid scheme). Between events the
    flow is that of :func:`period_map`; a send pushes χ̃_j onto j's history of sent samples, a
    delivery sets the receivers' held estimate of j to the sample sent ``delays[j]`` earlier
    (propagated by exp(A0·delay) with ``hold="propagate"``). At equal times sends come first,
    so the sample delivered is the ⌊d_j/T⌋-th newest. With all offsets equal this is the
    common-period map of :func:`period_map` in other coordinates (same spectral radius).

    Parameters
    ----------
    jac : ErrorJacobian
    frame : float
        T, s (> 0).
    offsets : dict
        Send time of each agent 1..N within [0, frame).
    delays : dict or float
        Delay per sender, s (≥ 0), or one for all.
    hold : {"zoh", "propagate"}
    """
    N = jac.n_agents
    n = 6 * N
    T = float(frame)
    if not (math.isfinite(T) and T > 0):
        raise ScenarioError("comms.tdma.slot", f"frame must be > 0, got {frame!r}")
    if hold not in _HOLDS:
        raise ScenarioError("comms.hold", f"must be one of {', '.join(_HOLDS)}, got {hold!r}")
    if set(offsets) != set(range(1, N + 1)):
        raise ScenarioError("comms.tdma.order", f"needs one offset per agent 1..{N}")
    dl = {j: float(delays) for j in offsets} if not isinstance(delays, dict) else \
        {j: float(delays.get(j, 0.0)) for j in offsets}
    m = {j: math.floor(dl[j] / T + 1e-12) for j in offsets}
    # state layout: x (n), u (n), then per sender j its m_j + 1 sent samples, newest first
    base, pos = 2 * n, {}
    for j in sorted(offsets):
        pos[j] = base
        base += 6 * (m[j] + 1)
    dim = base
    ev = []
    for j in sorted(offsets):
        o = float(offsets[j]) % T
        ev.append((o, 0, j))                       # send (first at equal times)
        ev.append(((o + dl[j]) % T, 1, j))          # delivery
    ev.sort()
    Q = np.kron(np.eye(N), jac.A0) if hold == "propagate" else np.zeros((n, n))
    Lam = np.zeros((dim, dim))
    Lam[:n, :n], Lam[:n, n:2 * n], Lam[n:2 * n, n:2 * n] = jac.F, jac.G, Q
    Sd = {j: _age(jac, "propagate", dl[j])[:6, :6] if hold == "propagate" else np.eye(6)
          for j in offsets}

    def flow(tau):
        return expm(Lam * tau) if tau > 0 else np.eye(dim)

    M = np.eye(dim)
    t = 0.0
    for te, kind, j in ev:
        M = flow(te - t) @ M
        t = te
        R = np.eye(dim)
        b = pos[j]
        if kind == 0:
            for k in range(m[j], 0, -1):           # shift the history, newest first
                R[b + 6 * k:b + 6 * k + 6, :] = 0
                R[b + 6 * k:b + 6 * k + 6, b + 6 * (k - 1):b + 6 * k] = np.eye(6)
            R[b:b + 6, :] = 0
            R[b:b + 6, 6 * (j - 1):6 * j] = np.eye(6)
        else:
            r = n + 6 * (j - 1)
            R[r:r + 6, :] = 0
            R[r:r + 6, b + 6 * m[j]:b + 6 * m[j] + 6] = Sd[j]
        M = R @ M
    M = flow(T - t) @ M
    return FrameMap(T, dict(offsets), dl, hold, M, spectral_radius(M))


@dataclass(frozen=True)
class SwitchingReport:
    """Period maps of a switching topology.

    Attributes
    ----------
    mode_radii : tuple of float
        ρ of each mode's period map (as if that mode held forever).
    sequence : tuple of int
        Mode index of each period of the cycle.
    product_radius : float
        ρ of the product of the period maps over one cycle.
    per_period_radius : float
        product_radius ** (1 / len(sequence)): the equivalent contraction per period.
    product_norm : float
        Spectral norm of the product (≥ its radius; < 1 means contraction in one cycle).
    """

    mode_radii: tuple[float, ...]
    sequence: tuple[int, ...]
    product_radius: float
    per_period_radius: float
    product_norm: float

    @property
    def stable(self) -> bool:
        return self.product_radius < 1.0


def switching_map(graphs, sequence, A0: np.ndarray, beta1: float, settings: SamplingSettings,
                  beta2: float = 1.0) -> SwitchingReport:
    """Product of the period maps over one cycle of a switching topology.

    Parameters
    ----------
    graphs : sequence of Digraph
        The modes.
    sequence : sequence of int
        Which mode is active in each period of the cycle (switches at period boundaries).
    A0, beta1, settings, beta2
        As for :func:`error_jacobian` and :func:`period_map`.
    """
    maps = [period_map(error_jacobian(g, A0, beta1, beta2), settings) for g in graphs]
    P = np.eye(maps[0].n_states)
    for k in sequence:
        P = maps[k].matrix @ P
    rp = spectral_radius(P)
    return SwitchingReport(tuple(m.spectral_radius for m in maps), tuple(int(k) for k in sequence),
                           rp, rp ** (1.0 / len(sequence)), float(np.linalg.norm(P, 2)))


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
    X = np.array(X)
    log_nrm = np.array(log_nrm)
    k0 = min(int(fit_from * n_periods), n_periods - 2)
    kk = np.arange(k0, n_periods + 1)
    slope = float(np.polyfit(kk, log_nrm[kk], 1)[0])
    return SimulatedDecay(T * np.arange(n_periods + 1), X, log_nrm, math.exp(slope),
                          (int(k0), int(n_periods)))


@dataclass(frozen=True)
class SampledObserverReport:
    """What ``formlearn check`` reports about the sampled, delayed observer.

    Attributes
    ----------
    settings : SamplingSettings
        The scenario's period, delay and hold (own estimate continuous).
    beta1, beta2 : float
    spectral_radius : float
        ρ of the hybrid period map of χ̃ at ``settings``.
    estimator_radius : float
        ρ of the same map for the Â estimates: eq. (4) is eq. (3) with A0 → 0 and β1 → β2
        (entry by entry), so its sampled map is :func:`period_map` of that system; with
        switching, the per-period radius of its product over the cycle.
    fully_discrete_radius : float
        ρ with the own estimate held too (contrast: a discrete-time implementation).
    period_boundary : Boundary
        Largest stable period, the delay kept at the same number of periods.
    delay_boundary : Boundary
        Largest stable delay at the scenario's period.
    switching : SwitchingReport or None
        Per-mode radii and the product over one cycle, if modes were given.
    """

    settings: SamplingSettings
    beta1: float
    beta2: float
    spectral_radius: float
    estimator_radius: float
    fully_discrete_radius: float
    period_boundary: Boundary
    delay_boundary: Boundary
    switching: SwitchingReport | None = None

    @property
    def ok(self) -> bool:
        """ρ < 1 at the scenario's settings; with switching, ρ of the cycle's product < 1
        (single modes may be marginal: joint connectivity is enough)."""
        if self.switching is not None:
            return self.switching.stable and self.estimator_radius < 1
        return self.spectral_radius < 1 and self.estimator_radius < 1

    def to_dict(self) -> dict:
        def bnd(b: Boundary) -> dict:
            return {"quantity": b.quantity, "search_range": list(b.search_range),
                    "value": b.value, "bracket": list(b.bracket),
                    "stable_throughout": b.stable_throughout,
                    "radius_at_value": b.radius_at_value, "evaluations": b.evaluations}
        d = {"period": self.settings.period, "delay": self.settings.delay,
             "hold": self.settings.hold, "beta1": self.beta1, "beta2": self.beta2,
             "spectral_radius": self.spectral_radius, "estimator_radius": self.estimator_radius,
             "fully_discrete_radius": self.fully_discrete_radius,
             "period_boundary": bnd(self.period_boundary),
             "delay_boundary": bnd(self.delay_boundary), "ok": self.ok}
        if self.switching is not None:
            sw = self.switching
            d["switching"] = {"mode_radii": list(sw.mode_radii), "sequence": list(sw.sequence),
                              "product_radius": sw.product_radius,
                              "per_period_radius": sw.per_period_radius,
                              "product_norm": sw.product_norm}
        return d

    def format_text(self) -> str:
        s = self.settings
        tag = "ok" if self.ok else "FAIL"

        def bnd(b: Boundary, unit: str = "s") -> str:
            lo, hi = b.search_range
            if b.stable_throughout:
                return f"stable over the whole search range {lo:g}-{hi:g} {unit}"
            if math.isnan(b.value):
                return f"unstable already at {lo:g} {unit}"
            return f"{b.value:.4g} {unit} (unstable from {b.bracket[1]:.4g} {unit})"
        L = [f"[{tag}] sampled observer  period {s.period:g} s, delay {s.delay:g} s, "
             f"{s.hold} hold: spectral radius of the period map {self.spectral_radius:.4g} "
             f"(chi_hat), {self.estimator_radius:.4g} (A_hat)",
             f"      largest stable period (delay {s.delay / s.period:g} periods): "
             + bnd(self.period_boundary),
             f"      largest stable delay at {s.period:g} s: " + bnd(self.delay_boundary),
             f"      for contrast, own estimate held too: spectral radius "
             f"{self.fully_discrete_radius:.4g}"]
        if self.switching is not None:
            sw = self.switching
            L.append(f"      switching: mode radii {', '.join(f'{r:.4g}' for r in sw.mode_radii)}; "
                     f"product over the cycle {sw.product_radius:.4g} "
                     f"({sw.per_period_radius:.4g} per period, norm {sw.product_norm:.4g})")
        return "\n".join(L)


def check_sampled_observer(graph: Digraph, A0: np.ndarray, beta1: float,
                           settings: SamplingSettings, beta2: float = 1.0,
                           period_search: tuple[float, float] = (0.01, 60.0),
                           delay_search: tuple[float, float] | None = None,
                           modes=None, sequence=None, n_grid: tuple[int, int] = (13, 7)
                           ) -> SampledObserverReport:
    """The sampled-observer part of ``formlearn check``.

    Parameters
    ----------
    graph : Digraph
        The scenario's digraph.
    A0 : (6, 6) array
    beta1, beta2 : float
    settings : SamplingSettings
        The scenario's communication (``own`` is ignored: the hybrid scheme is checked, the
        fully discrete one reported for contrast).
    period_search, delay_search
        Search ranges of :func:`largest_stable_period` (default 0.01–60 s) and
        :func:`largest_stable_delay` (default 0 to 6 periods).
    modes, sequence : optional
        Digraphs of a switching topology and the mode of each period of its cycle
        (:func:`switching_map`).
    n_grid : (int, int)
        Grid points of the period and delay scans before bisection (default 13 and 7: each
        point is one dense eigenproblem of size 6N × (lags + 1)).

    Returns
    -------
    SampledObserverReport
    """
    hyb = replace(settings, own="continuous")
    jac = error_jacobian(graph, A0, beta1, beta2)
    rho = period_map(jac, hyb).spectral_radius
    rho_d = period_map(jac, replace(hyb, own="held")).spectral_radius
    # Â: eq. (4) is eq. (3) with A0 = 0 and gain β2, the zero-order hold then being exact
    rho_A = period_map(error_jacobian(graph, np.zeros((6, 6)), beta2, beta2),
                       replace(hyb, hold="zoh")).spectral_radius
    pb = largest_stable_period(jac, hyb, search=period_search, n_grid=n_grid[0],
                               delay_in_periods=hyb.delay / hyb.period)
    db = largest_stable_delay(jac, hyb, search=delay_search, n_grid=n_grid[1])
    sw = None
    if modes is not None:
        seq = tuple(sequence) if sequence is not None else tuple(range(len(modes)))
        sw = switching_map(modes, seq, A0, beta1, hyb, beta2)
        rho_A = switching_map(modes, seq, np.zeros((6, 6)), beta2, replace(hyb, hold="zoh"),
                              beta2).per_period_radius
    return SampledObserverReport(hyb, float(beta1), float(beta2), rho, rho_A, rho_d, pb, db, sw)
