"""The ``[comms]`` part of ``formlearn check``: the sampled, delayed observer and joint connectivity.

Only for a scenario whose ``[comms]`` is not ideal (:func:`formlearn_sym.comms.setup.
comms_active`); the report of an ideal scenario has no ``comms`` part (its JSON and text
are unchanged). Built from :mod:`formlearn_sym.comms.stability`:

* the spectral radius of the exact error map of χ̃ over one period (period = the largest
  broadcast period, or the TDMA frame; delay = the link model's largest delay) and of the
  Â estimates, the largest stable period (delay kept at the same number of periods) and
  delay by bisection, the fully discrete radius for contrast;
* with TDMA, the exact staggered frame map;
* with ``[[comms.topology]]``, each mode's radius and the product over one cycle;
* Assumption 2 per mode (links in outage removed) and joint connectivity over windows.

The map is exact for the linear χ̃ dynamics once Â has converged (``kind = "local"``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .report import Finding, _Conditions

__all__ = ["zero_start_jump", "CommsCheckReport", "check_comms", "format_comms"]


@dataclass(frozen=True)
class CommsCheckReport(_Conditions):
    """The ``comms`` part of the check report.

    Attributes
    ----------
    sampled : dict
        :meth:`~formlearn_sym.comms.stability.SampledObserverReport.to_dict` (radii,
        boundaries, switching product).
    tdma_frame_radius : float or None
        ρ of the exact TDMA frame map (TDMA only).
    connectivity : dict
        Assumption 2 per mode and joint connectivity (``modes``, ``windows``, ``window``,
        ``every_mode_connected``, ``jointly_connected``).
    caveats : tuple of str
        What the map does not cover for this link model.
    text : str
        The sampled-observer lines of the text report.
    """

    sampled: dict
    tdma_frame_radius: float | None
    connectivity: dict
    caveats: tuple[str, ...]
    text: str
    failures: tuple[Finding, ...] = ()
    warnings: tuple[Finding, ...] = ()

    kind: ClassVar[str] = "local"


def _sequence(topology, period: float) -> tuple[int, ...] | None:
    """Mode index of each period of one cycle (None without switching)."""
    if len(topology.graphs) == 1:
        return None
    if topology.cycle is None:
        return (len(topology.graphs) - 1,)  # the last mode holds forever
    n = max(1, int(round(topology.cycle / period)))
    return tuple(topology.graphs.index(topology.graph_at(k * period + 1e-9)) for k in range(n))


def check_comms(sc) -> CommsCheckReport | None:
    """The comms part for scenario ``sc`` (None when ``[comms]`` is ideal)."""
    from ..comms.cycle_maps import tdma_frame_map
    from ..comms.error_map import SamplingSettings, error_jacobian
    from ..comms.schedule import EventSchedule
    from ..comms.setup import comms_setup
    from ..comms.stability import check_sampled_observer
    from ..comms.topology import connectivity_report

    setup = comms_setup(sc)
    if setup.ideal:
        return None
    N = sc.n_agents
    lm = setup.link_model
    senders = [j for j in lm.senders(N) if j > 0]
    caveats = []
    failures, warnings = [], []
    A0 = np.asarray(sc.leader.A0, float)
    b1, b2 = sc.gains.beta1, sc.gains.beta2
    sampled: dict[str, Any] = {}
    text = ""
    tdma_rho = None
    horizon = sc.phases.learning_s
    if senders:
        periods = [lm.period(j, N) for j in senders]
        period = max(periods)
        delay = lm.max_delay()
        if len(set(periods)) > 1:
            caveats.append("heterogeneous broadcast periods are checked at the largest one")
        if lm.link.jitter or any(o.jitter for o in lm.overrides):
            caveats.append("a random delay is checked at the largest delay; stability at every "
                           "constant delay does not prove it for a time-varying one")
        if lm.link.loss.loss_rate > 0 or any(o.loss for o in lm.overrides):
            caveats.append("a burst of b lost packets ages the held estimate by b periods: hold "
                           "delay + b x period against the delay boundary")
        if setup.quant.format != "float64":
            caveats.append(f"{setup.quant.format} quantisation adds a bounded error, not in the map")
        settings = SamplingSettings(period, delay, setup.hold)
        graph = setup.graph
        seq = _sequence(setup.topology, period)
        modes = list(setup.topology.graphs) if seq is not None else None
        if seq is not None and setup.topology.cycle is not None and \
                abs(setup.topology.cycle / period - round(setup.topology.cycle / period)) > 1e-6:
            caveats.append("the topology cycle is not a whole number of periods: switches are "
                           "taken at period boundaries")
        rep = check_sampled_observer(graph, A0, b1, settings, beta2=b2, modes=modes, sequence=seq)
        sampled = rep.to_dict()
        text = rep.format_text()
        if lm.tdma is not None:
            jac = error_jacobian(graph, A0, b1, b2)
            offs = {j: lm.offset(j, N) for j in range(1, N + 1)}
            dels = {j: max(lm.link_settings(j, i).max_delay for i in range(1, N + 1) if i != j)
                    for j in range(1, N + 1)}
            tdma_rho = float(tdma_frame_map(jac, period, offs, dels, setup.hold).spectral_radius)
            text += f"\n      TDMA frame map ({period:g} s frame, staggered slots): spectral radius {tdma_rho:.4g}"
        if not rep.ok:
            failures.append(Finding("comms.sampled_observer",
                                    f"spectral radius of the period map {rep.spectral_radius:.4g} "
                                    f"(A_hat {rep.estimator_radius:.4g}) >= 1 at period {period:g} s, "
                                    f"delay {delay:g} s" + ("" if rep.switching is None else
                                                           f"; switching product per period "
                                                           f"{rep.switching.per_period_radius:.4g}")))
        if tdma_rho is not None and tdma_rho >= 1:
            failures.append(Finding("comms.tdma_frame", f"TDMA frame map spectral radius {tdma_rho:.4g} >= 1"))
        if setup.hold == "zoh":
            warnings.append(Finding("comms.zoh_lag", "with the zero-order hold the held estimates "
                                    "lag the moving leader by about |chi0_dot| x (period + delay) "
                                    "per sampled hop (an accuracy loss the map does not show; "
                                    "hold = \"propagate\" removes it once A_hat has converged)"))
        jump = zero_start_jump(sc, setup)
        if jump is not None:
            warnings.append(Finding("comms.zero_estimates", jump[1]))
        horizon = max(horizon, 10 * period)
    lead = _sampled_leader(sc, setup)
    if lead is not None:
        sampled = {**sampled, "leader": lead[0]}
        text = "\n".join(x for x in (text, lead[1]) if x)
        if setup.hold == "zoh" and not any(w.condition == "comms.zoh_lag" for w in warnings):
            warnings.append(Finding("comms.zoh_lag", f"with the zero-order hold the estimates of "
                                    f"the agents hearing the sampled leader lag it by up to "
                                    f"{lead[0]['zoh_lag_m']:.3g} m (hold = \"propagate\" removes it)"))
        horizon = max(horizon, 10 * lm.leader_period)
    window = setup.window or setup.topology.cycle or horizon
    modes = EventSchedule(lm, setup.topology, horizon, setup.outages).effective_modes(0.0, horizon)
    conn = connectivity_report(modes, window)
    if not conn.jointly_connected:
        bad = next(w for w in conn.windows if not w.spanning_tree)
        failures.append(Finding("comms.joint_connectivity",
                                f"the union of the digraphs over [{bad.start:g}, {bad.end:g}) s has "
                                f"no spanning tree rooted at the leader (agents "
                                f"{', '.join(map(str, bad.unreachable))} unreachable)"))
    elif not conn.every_mode_connected:
        warnings.append(Finding("comms.modes_disconnected",
                                f"{sum(not m.spanning_tree for m in conn.modes)} of {len(conn.modes)} "
                                f"modes have no spanning tree; jointly connected over {window:g} s windows"))
    cdict = {"modes": [{"start": m.start, "end": m.end, "spanning_tree": m.spanning_tree,
                        "unreachable": list(m.unreachable)} for m in conn.modes[:50]],
             "n_modes": len(conn.modes), "window": conn.window,
             "n_windows": len(conn.windows),
             "windows_without_tree": sum(not w.spanning_tree for w in conn.windows),
             "every_mode_connected": conn.every_mode_connected,
             "jointly_connected": conn.jointly_connected}
    text = "\n".join(x for x in (text, "      " + conn.format_text().replace("\n", "\n      ")) if x)
    if caveats:
        text += "\n      caveats: " + "; ".join(caveats)
    return CommsCheckReport(sampled, tdma_rho, cdict, tuple(caveats), text, tuple(failures),
                            tuple(warnings))


def _sampled_leader(sc, setup) -> tuple[dict, str] | None:
    """The sampled leader's part: no error state (its message is exact), the zero-order-hold lag."""
    from ..comms.error_map import leader_hold_lag

    lm, N = setup.link_model, sc.n_agents
    if not lm.leader_period > 0:
        return None
    A0, chi0 = np.asarray(sc.leader.A0, float), np.asarray(sc.leader.chi0, float)
    speed = float(np.linalg.norm((A0 @ chi0)[0:2]))  # |χ̇0| is constant on the orbit
    deg: dict[int, float] = {}
    a0: dict[int, float] = {}
    for j, i, a in setup.graph.edges:
        deg[i] = deg.get(i, 0.0) + a
        if j == 0:
            a0[i] = a
    lags = {i: (0.0 if setup.hold == "propagate" else
                leader_hold_lag(sc.gains.beta1, a0[i], deg[i], speed, lm.leader_period,
                                lm.link_settings(0, i).max_delay)) for i in sorted(a0)}
    worst = max(lags.values()) if lags else 0.0
    d = {"period": float(lm.leader_period), "error_state": False, "hold": setup.hold,
         "speed": speed, "zoh_lag_m": worst, "lag_per_agent_m": {str(i): v for i, v in lags.items()}}
    txt = (f"      sampled leader every {lm.leader_period:g} s: its message is exact, no error "
           f"state, the spectral radius is unchanged; "
           + ("propagating hold: no lag" if setup.hold == "propagate" else
              f"zero-order hold: lag of the agents hearing it up to {worst:.3g} m "
              f"(|chi0_dot| = {speed:.3g} m/s)"))
    return d, txt


def zero_start_jump(sc, setup) -> tuple[float, str] | None:
    """The reference-velocity jump the first sampled deliveries make from zero estimates.

    With ``leader.estimates0 = "zero"`` every agent boots holding its sampled neighbours'
    χ̂_j(0) = 0; agents that hear the leader converge to χ0 within ~1/β1 s, so the first
    delivery from them jumps the held estimate by about |χ0(0)| (position part) and the
    reference velocity χ̂̇_i of eq. (3) by β1 · Σ_{sampled j} a_ij · |χ0(0)|. Returns
    (jump in m/s, message) for the largest receiver, or None when the estimates start
    converged or no agent-to-agent link is sampled.
    """
    if sc.leader.estimates0 != "zero":
        return None
    senders = {j for j in setup.link_model.senders(sc.n_agents) if j > 0}
    w = {}
    for j, i, a in setup.graph.edges:
        if j in senders:
            w[i] = w.get(i, 0.0) + a
    if not w:
        return None
    pos = float(np.linalg.norm(np.asarray(sc.leader.chi0, float)[0:2]))
    if pos == 0.0:
        return None
    i = max(w, key=w.get)
    jump = sc.gains.beta1 * w[i] * pos
    return jump, (f"from zero observer estimates the first sampled deliveries jump the held "
                  f"estimate by |chi0(0)| = {pos:.3g} m and agent {i}'s reference velocity by "
                  f"beta1 x {w[i]:g} x {pos:.3g} m = {jump:.3g} m/s (the run may leave the "
                  f"envelope or fail); set leader.estimates0 = \"converged\"")


def format_comms(r) -> list[str]:
    """The text lines of the comms part (empty without one)."""
    c = getattr(r, "comms", None)
    if c is None:
        return []
    tag = "ok" if c.ok else "FAIL"
    head = f"[{tag}] Comms         sampled, delayed observer (exact error map once A_hat converged, LOCAL)"
    return [head] + ["       " + line.strip() for line in c.text.splitlines() if line.strip()]
