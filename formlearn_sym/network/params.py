"""The network's parameters p: the scenario's numbers, held inputs, W̄ — structure compiled, numbers not.

A compiled library is keyed by the structure of the network (agent count, lattice, the Δ
expressions, which options are on, how many wave components), never by a number: every
number of the scenario that enters the right-hand side is an entry of p. Two scenarios that
differ only in numbers (gains, hydrodynamic coefficients, thrust limits, current, wave
amplitudes, frequencies and phases) share every library; a sweep over any numeric field
builds its libraries once.

    p = [ W̄ (experience mode) | numbers | held inputs ]

``numbers`` (constant over a run; :func:`number_blocks`, values :func:`number_values`):

``beta``      β1, β2 of (3)(4)
``A0``        vec A0 (column-major), the leader (2) and its message
``K1, K2``    the gain matrices of (10), (16) (3×3, column-major)
``adapt``     Γ, σ of (17)
``offset``    d_i of (9), 3 per agent
``M, Minv``   M_i and M_i⁻¹ of (1), 9 each per agent (column-major)
``hydro``     the damping coefficients of D_i(ν) (:data:`~formlearn_sym.network.kernels.HYDRO_FIELDS`), per agent
``tau_max``   thrust limits, 3 per agent (with finite limits)
``rate``      rate limits ρ_max (3 per agent) and the lag T_a (with ``actuators.rate_max``)
``current``   v_c's constant part (2) and sinusoids (amplitudes 2K, ω K, phases 2K)
``waves``     τ_w's amplitudes (3K), ω (K), phases (3K)
``wave_filter`` the filter's ω_j (K_f), ζ, ζ_z, g, λ (with ``[wave_filter]``)

``held inputs`` (constant between two events, set by the engine's event sources):

``t0``        the segment's start (time-dependent networks: t_abs = t0 + t)
``nav``       the navigation noise held since the last navigation update (6 per agent)
``gm``        the Gauss–Markov current's piece since the last sample: its knot and 4 × 2 cubic coefficients
``a``         a_ij(t) of every link of ``[graph]`` (a switching topology, a non-ideal link)
``held``      the last message received over every sampled link (48 each)
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..scenario import Scenario
from ..sea.current import current_signal
from ..sea.waves import wave_train
from .inputs import HeldInputs
from .kernels import HYDRO_FIELDS, current_horizon, filter_components, wave_components
from .layout import ParamLayout

__all__ = ["number_blocks", "number_values", "held_blocks", "param_layout"]


def number_blocks(sc: Scenario) -> list[tuple[str, int]]:
    """The number blocks of ``sc`` (module docstring) with their lengths."""
    N = sc.n_agents
    out = [("beta", 2), ("A0", 36), ("K1", 9), ("K2", 9), ("adapt", 2), ("offset", 3 * N),
           ("M", 9 * N), ("Minv", 9 * N), ("hydro", len(HYDRO_FIELDS) * N)]
    if sc.thrust_limited:
        out.append(("tau_max", 3 * N))
    if sc.rate_limited:
        out.append(("rate", 3 * N + 1))
    if sc.current.enabled:
        out.append(("current", 2 + 5 * len(sc.current.sin_amplitude)))
    if sc.waves.enabled:
        out.append(("waves", 7 * wave_components(sc)))
    if sc.wave_filtered:
        out.append(("wave_filter", filter_components(sc) + 4))
    return out


def _col(a) -> np.ndarray:
    return np.asarray(a, float).ravel(order="F")


def number_values(sc: Scenario) -> dict[str, np.ndarray]:
    """The values of :func:`number_blocks` for ``sc``, computed exactly as the graph used them
    when they were constants (the same NumPy operations, so the same bits)."""
    g, ags = sc.gains, sc.agents
    Ms = [a.hydro.mass_matrix() for a in ags]
    vals = {
        "beta": np.array([g.beta1, g.beta2], float),
        "A0": _col(sc.leader.A0),
        "K1": _col(g.K1), "K2": _col(g.K2),
        "adapt": np.array([g.Gamma, g.sigma], float),
        "offset": np.concatenate([np.asarray(a.offset, float) for a in ags]),
        "M": np.concatenate([_col(M) for M in Ms]),
        "Minv": np.concatenate([_col(np.linalg.inv(M)) for M in Ms]),
        "hydro": np.array([getattr(a.hydro, f) for a in ags for f in HYDRO_FIELDS], float),
    }
    if sc.thrust_limited:
        vals["tau_max"] = sc.thrust_limits().ravel()
    if sc.rate_limited:
        rate = np.tile(np.asarray(sc.actuators.rate_max, float), sc.n_agents)
        vals["rate"] = np.concatenate([rate, [float(sc.actuators.time_constant_s)]])
    if sc.current.enabled:
        c = sc.current
        sig = current_signal(c, current_horizon(sc))
        vals["current"] = np.concatenate([
            np.asarray(c.velocity, float),
            np.asarray(c.sin_amplitude, float).ravel(),
            np.array([2 * np.pi / T for T in c.sin_period_s], float),
            np.asarray(sig.sin_phase, float).ravel()])
    if sc.waves.enabled:
        q = wave_train(sc.waves).params()  # the quadrature coefficients: one cos, sin per ω_j
        vals["waves"] = np.concatenate([_col(q["a_cos"]), np.asarray(q["omega"], float),
                                        _col(q["a_sin"])])
    if sc.wave_filtered:
        from ..sea.wave_filter import filter_numbers

        vals["wave_filter"] = filter_numbers(sc.wave_filter, sc.waves)
    return vals


def number_dm(sc: Scenario) -> dict:
    """The number blocks of ``sc`` as CasADi constants, by name: the ``num`` argument of the
    graph builders where a check evaluates the graph at the scenario's own numbers (and the
    Gauss–Markov current's piece at t = 0, the checks' frozen-time view)."""
    out = {k: ca.DM(v) for k, v in number_values(sc).items()}
    layout = param_layout(sc, "learning")
    if layout.has("gm"):
        out["gm"] = ca.DM(HeldInputs(sc, layout, None).gm_at(0.0))
    return out


def held_blocks(sc: Scenario, comms=None) -> list[tuple[str, int]]:
    """The held-input blocks of ``sc`` with their lengths; ``comms`` the network's
    :class:`~formlearn_sym.network.links.LinkStructure` (None: ideal links)."""
    out = []
    if sc.time_varying:
        out.append(("t0", 1))
    if sc.navigation.enabled:
        out.append(("nav", 6 * sc.n_agents))
    if sc.current.enabled and any(s > 0 for s in sc.current.gm_sigma):
        out.append(("gm", 9))
    if comms is not None:
        out.append(("a", len(comms.links)))
        if comms.sampled:
            out.append(("held", 48 * len(comms.sampled)))
    return out


def param_layout(sc: Scenario, mode: str, comms=None) -> ParamLayout:
    """The whole layout of p for ``sc`` in ``mode`` (module docstring)."""
    W = [("W", sc.n_agents * sc.lattice.size * 3)] if mode == "experience" else []
    return ParamLayout(tuple(W + number_blocks(sc) + held_blocks(sc, comms)))


def symbols(layout: ParamLayout, pn) -> dict:
    """The blocks of ``pn`` (p without W̄) as MX, by name (a convenience for the builders)."""
    return layout.rest.split(pn)


__all__ += ["symbols", "number_dm"]


def mat(v, n: int = 3):
    """An n×n MX/SX matrix from its column-major vector."""
    return ca.reshape(v, n, n)


__all__ += ["mat"]
