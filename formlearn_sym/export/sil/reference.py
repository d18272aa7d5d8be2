"""What the SIL is compared with: the engine's continuous closed loop, from a chosen state.

:func:`continuous_reference` runs the one simulation engine
(:func:`formlearn_sym.solver.engine.simulate`, at tight tolerances) on the network of
:func:`~formlearn_sym.network.assembly.build_network` with every option of the scenario,
the ``[comms]`` link events included, from the SIL's initial state
(:func:`network_initial_state`). The firmware is a sampled-data implementation of that
loop, so the two differ by O(h). :func:`on_orbit_initial` is the state on the converged
formation the comparisons start from.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ...network.assembly import Network, build_network
from ...scenario import Scenario
from ...solver.engine import simulate

__all__ = ["on_orbit_initial", "network_initial_state", "continuous_reference"]


def on_orbit_initial(scenario: Scenario, W: np.ndarray | None = None) -> dict[int, dict]:
    """A state on the converged formation at t = 0, for transient-free comparisons.

    Every agent sits at its desired pose η0(0) + d_i with the body velocity
    ν = J(ψ)ᵀ η̇0(0) (so z1 = 0 and, with exact estimates, z2 = 0), every observer holds
    the exact leader state and matrix (χ̂ = χ0(0), Â = A0), and the weights are ``W``
    (N, N_n, 3; default zero). From there the continuous loop is smooth, so the SIL
    difference is the discretization alone (from the scenario's own initial state the
    first second is a violent transient: observers start at zero, |z1| ≈ 18 m, yaw rates
    reach tens of rad/s, which no 100 Hz loop follows).

    Returns
    -------
    dict
        ``{agent_id: {"eta", "nu", "chi_hat", "A_hat", "W"}}`` (W only if given).
    """
    chi0 = np.asarray(scenario.leader.chi0, float)
    A0 = np.asarray(scenario.leader.A0, float)
    out = {}
    for k, a in enumerate(scenario.agents):
        eta = chi0[0:3] + np.asarray(a.offset, float)
        c, s_ = np.cos(eta[2]), np.sin(eta[2])
        J = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        st = {"eta": eta, "nu": J.T @ chi0[3:6], "chi_hat": chi0.copy(), "A_hat": A0.copy()}
        if W is not None:
            st["W"] = np.asarray(W[k], float).copy()
        out[a.id] = st
    return out


def network_initial_state(scenario: Scenario, mode: str,
                          initial: dict[int, dict] | None = None,
                          network: Network | None = None) -> np.ndarray:
    """x(0) of :func:`~formlearn_sym.network.assembly.build_network` with per-agent overrides
    (the ``initial`` layout of :func:`~formlearn_sym.export.sil.loop.run_sil`); ``network``:
    the network of (scenario, mode) if already built."""
    net = build_network(scenario, mode) if network is None else network
    lay = net.layout
    x = net.initial_state()
    for aid, st in (initial or {}).items():
        for key in ("eta", "nu", "chi_hat"):
            if key in st:
                x[lay.field(aid, key)] = np.asarray(st[key], float)
        if "A_hat" in st:
            x[lay.field(aid, "A_hat")] = np.asarray(st["A_hat"], float).ravel(order="F")
        if "W" in st and lay.with_weights:
            x[lay.weights(aid)] = np.asarray(st["W"], float).ravel(order="F")
    return x


def continuous_reference(scenario: Scenario, times: np.ndarray, mode: str = "learning",
                         W_bar: np.ndarray | None = None, initial: dict[int, dict] | None = None,
                         rtol: float = 1e-10, atol: float = 1e-10,
                         method: str = "auto") -> dict[str, np.ndarray]:
    """The continuous closed loop sampled at ``times``, for comparison (module docstring).

    Parameters
    ----------
    scenario : Scenario
        Every option is simulated, a non-ideal ``[comms]`` with its link events.
    times : (n,) array
        A uniform grid starting at 0 (the engine's output grid, ``solver.output_dt``).
    mode : {"learning", "experience"}
    W_bar : (N, N_n, 3) array, optional
        Required for ``experience``.
    initial : dict, optional
        Per-agent initial-state overrides, as for
        :func:`~formlearn_sym.export.sil.loop.run_sil`.
    rtol, atol : float
        The engine's tolerances.
    method : {"auto", "lowrank", "bdf", "adams"}
        The engine's integrator (``solver.method``); default ``auto``, the low-rank DP5
        loop in C where a compiler exists (the SIL needs one anyway). At these tolerances
        the integrators agree far below the SIL's O(h) difference (all options at once,
        4 s: lowrank and CVODES BDF to 3e-8 m).

    Returns
    -------
    dict
        ``time`` (n,), ``eta``, ``nu`` and ``tau`` (n, N, 3), and ``result``, the engine's
        :class:`~formlearn_sym.solver.result.SimulationResult` (``stats["comms"]``: the
        link events).

    Raises
    ------
    ValueError
        ``times`` is not a uniform grid from 0, or the mode needs W̄.
    RuntimeError
        The engine's run did not reach the end (its diagnosis in the message).
    """
    t = np.asarray(times, float)
    if t.ndim != 1 or t.size < 2 or t[0] != 0.0 or not np.allclose(
            np.diff(t), t[1] - t[0], rtol=0.0, atol=1e-9):
        raise ValueError("continuous_reference: times must be a uniform grid starting at 0")
    if mode == "experience" and W_bar is None:
        raise ValueError("continuous_reference: the experience mode needs W_bar")
    dt = float(t[1] - t[0])
    net = build_network(scenario, mode)
    x0 = network_initial_state(scenario, mode, initial, net)
    so = dataclasses.replace(scenario.solver, method=method, rtol=rtol, atol=atol, output_dt=dt,
                             chunk_s=max(scenario.solver.chunk_s, dt), max_num_steps=10 ** 6)
    r = simulate(net, float(t[-1]), x0=x0, weights=W_bar if mode == "experience" else None,
                 settings=so)
    if not r.ok:
        raise RuntimeError(f"continuous_reference: the engine's run {r.status}: {r.diagnosis}")
    if r.time.shape != t.shape or not np.allclose(r.time, t, rtol=0.0, atol=1e-9):
        raise RuntimeError("continuous_reference: the engine's output grid is not `times`")
    return {"time": r.time, "eta": r.eta, "nu": r.nu, "tau": r.tau, "result": r}
