"""The sampled, delayed observer error and its exact map over one communication period.

Once Â_0^i has converged to A0 (eq. (6) does not involve χ̂, and Theorem 1 makes Ã → 0), the
χ̂ part of eq. (3) is linear. With neighbour messages received every T s after a delay d, the
error χ̃ = χ̂ − 1⊗χ0 of all agents obeys, between receptions,

    χ̃̇(t) = F χ̃(t) + G u(t),            (own estimate continuous, "hybrid")
    χ̃̇(t) = (I⊗A0) χ̃(t) + G u(t) + E χ̃(t_n)   (own estimate held too, "fully discrete")

with F = I⊗A0 − β1 D⊗I6 (D = diag of in-degrees Σ_{j=0..N} a_ij), G = β1 A⊗I6 (A = [a_ij] over
the agents) and E = −β1 D⊗I6, all taken from the CasADi Jacobian of the observer Function of
:mod:`formlearn_sym.upper.observer`. u is what the receivers hold: the neighbours' estimates
sent at t_{n−m} (d = (m + θ)T), either held constant (zero-order hold, u̇ = 0) or propagated from
their time stamp with A0 (u̇ = (I⊗A0) u). The leader's message adds no error state, continuous
or sampled (``comms.leader_period > 0``): it is χ0 itself, exact at its stamp, so the
propagating hold delivers exp(A0·age) χ0(t_s) = χ0(t) and the map is unchanged; the zero-order
hold adds the forcing β1 a_i0 (χ0(t_s) − χ0(t)), independent of χ̃ (stability unchanged, an
accuracy loss :func:`leader_hold_lag` computes).

Over one period the exact solution of the augmented linear system ż = [[F, G, E], [0, Q, 0],
[0, 0, 0]] z is the matrix exponential; stacking x_n, x_{n−1}, …, x_{n−L} turns the delay into
state, and the period map M has x_{n+1} = Σ_k C_k x_{n−k}. The sampled observer is exponentially
stable iff the spectral radius ρ(M) < 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import ScenarioError
from ..linalg import expm
from ..upper.graph import Digraph
from ..upper.observer import MESSAGE_SIZE, observer_function

__all__ = [
    "SamplingSettings",
    "ErrorJacobian",
    "PeriodMap",
    "sampled_observer_error_function",
    "sampled_observer_error_jacobian_function",
    "error_jacobian",
    "period_map",
    "spectral_radius",
    "leader_hold_lag",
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
    """max |λ(M)|; inf when M is not finite (a map that overflowed is not a contraction)."""
    if not M.size:
        return 0.0
    if not np.all(np.isfinite(M)):
        return math.inf
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def leader_hold_lag(beta1: float, a_i0: float, degree: float, speed: float, period: float,
                    delay: float = 0.0) -> float:
    """Lag of agent i's estimate behind a sampled, zero-order-held leader (periodic steady state).

    Agent i hears the leader with weight a_i0 and has in-degree D_i = Σ_j a_ij. With its
    neighbours' errors neglected and the leader moving at ``speed`` along a straight line
    (ω·T ≪ 1), the error of eq. (3) obeys ė = −b e − b k v·age(t), b = β1 D_i, k = a_i0 / D_i,
    age(t) = d + (t − t_n) ∈ [d, d + T). Its periodic solution e(s) = −k v (d + s − 1/b)
    + C e^(−bs), C = −k v T / (1 − e^(−bT)), is concave and largest in magnitude at the
    deliveries:

        |e|_max = k v (T + d − 1/b + T e^(−bT) / (1 − e^(−bT)))

    (``scaled``, agent 1: β1 = 5, k = 1, v = 2 m/s, T = 1 s, d = 0: 1.61 m, the measured
    1.61 m of docs/comms.md). Under the propagating hold the lag is 0 (the leader's message is
    exact).

    Parameters
    ----------
    beta1 : float
        Observer gain β1.
    a_i0, degree : float
        Weight of the leader link and agent i's in-degree (both > 0).
    speed : float
        |χ̇0| of the position, m/s.
    period, delay : float
        The leader's broadcast period (> 0) and the delay of its link, s.
    """
    b = beta1 * degree
    k = a_i0 / degree
    q = math.exp(-b * period)
    return k * speed * (period + delay - 1.0 / b + period * q / (1.0 - q))
