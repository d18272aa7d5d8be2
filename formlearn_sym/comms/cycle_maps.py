"""Maps over one cycle longer than a period: a TDMA frame (staggered senders) and a switching
topology's sequence of modes.

Both are products of the flows of :mod:`~formlearn_sym.comms.error_map` between events; the
observer is exponentially stable iff the product's spectral radius is < 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ScenarioError
from ..linalg import expm
from .error_map import (_HOLDS, ErrorJacobian, SamplingSettings, _age, error_jacobian, period_map,
                        spectral_radius)

__all__ = ["FrameMap", "tdma_frame_map", "SwitchingReport", "switching_map"]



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
