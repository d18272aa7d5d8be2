"""The ``[comms]`` part of ``formlearn check``: the sampled, delayed observer and joint connectivity.

Only for a scenario whose ``[comms]`` is not ideal (:func:`formlearn_sym.comms.setup.
comms_active`); the report of an ideal scenario has no ``comms`` part (its JSON and text
are unchanged). Built from :mod:`formlearn_sym.comms.stability`:

* the spectral radius of the exact error map of χ̃ over one period (period = the largest
  broadcast period, or the TDMA frame; delay = the link model's largest delay) and of the
  Â estimates, the largest stable period (delay kept at the same number of periods) and
  delay by bisection (``boundaries``: the search costs a few dozen period maps, so a run's
  report leaves it out), the fully discrete radius for contrast;
* with TDMA, the exact staggered frame map;
* with ``[[comms.topology]]``, each mode's radius and the product over one cycle;
* Assumption 2 per mode (links in outage removed) and joint connectivity over windows.

The map is exact for the linear χ̃ dynamics once Â has converged (``kind = "local"``). The
text of the part is :func:`formlearn_sym.check.text.format_comms_lines`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from ..errors import ScenarioError
from .findings import Finding, _Conditions

__all__ = ["zero_start_jump", "CommsCheckReport", "check_comms",
           "MAX_MAP_LAGS", "MAX_CYCLE_PERIODS", "MAX_CHECK_MODES"]

#: Most delayed samples the exact error map carries (delay / period): the map is a dense
#: 6N(L + 1)-state eigenproblem, solved some 30 times by the boundary searches (16 lags of
#: 5 agents: 510 states, a second in all; 1,000 lags would be 30,030 states, 7 GB each).
MAX_MAP_LAGS = 16
#: Most broadcast periods in one topology cycle (one period map product each).
MAX_CYCLE_PERIODS = 10_000
#: Most modes (topology switches and outage transitions) of the joint-connectivity check;
#: beyond it the check covers the first part of the horizon that has this many (a caveat
#: says so). Measured: about 2 s for 20,000 modes of 5 agents.
MAX_CHECK_MODES = 20_000


@dataclass(frozen=True)
class CommsCheckReport(_Conditions):
    """The ``comms`` part of the check report.

    Attributes
    ----------
    sampled : dict
        :meth:`~formlearn_sym.comms.stability.SampledObserverReport.to_dict` (radii,
        boundaries, switching product; without the boundaries when they were not searched),
        and ``leader`` for a sampled leader.
    tdma_frame_radius : float or None
        ρ of the exact TDMA frame map (TDMA only).
    connectivity : dict
        Assumption 2 per mode and joint connectivity (``modes``, ``windows``, ``window``,
        ``every_mode_connected``, ``jointly_connected``).
    caveats : tuple of str
        What the map does not cover for this link model.
    text : str
        The sampled-observer and connectivity lines of the text report.
    """

    sampled: dict
    tdma_frame_radius: float | None
    connectivity: dict
    caveats: tuple[str, ...]
    text: str
    failures: tuple[Finding, ...] = ()
    warnings: tuple[Finding, ...] = ()

    kind: ClassVar[str] = "local"


@dataclass
class _Parts:
    """What the pieces of :func:`check_comms` collect."""

    sampled: dict
    caveats: list
    failures: list
    warnings: list
    horizon: float
    tdma_rho: float | None = None


def _sequence(topology, period: float) -> tuple[int, ...] | None:
    """Mode index of each period of one cycle (None without switching)."""
    if len(topology.graphs) == 1:
        return None
    if topology.cycle is None:
        return (len(topology.graphs) - 1,)  # the last mode holds forever
    n = max(1, int(round(topology.cycle / period)))
    return tuple(topology.graphs.index(topology.graph_at(k * period + 1e-9)) for k in range(n))


def check_comms(sc, boundaries: bool = True) -> CommsCheckReport | None:
    """The comms part for scenario ``sc`` (None when ``[comms]`` is ideal).

    ``boundaries``: also search the largest stable period and delay (about 25 period maps
    instead of 3; ``formlearn check`` does, a run's report does not).
    """
    from ..comms.setup import comms_setup
    from .text import format_comms_lines

    setup = comms_setup(sc)
    if setup.ideal:
        return None
    parts = _Parts({}, [], [], [], sc.phases.learning_s)
    senders = [j for j in setup.link_model.senders(sc.n_agents) if j > 0]
    if senders:
        _sampled_observer(sc, setup, senders, boundaries, parts)
    _sampled_leader_part(sc, setup, parts)
    conn = _connectivity(sc, setup, parts)
    rep = CommsCheckReport(parts.sampled, parts.tdma_rho, conn, tuple(parts.caveats), "",
                           tuple(parts.failures), tuple(parts.warnings))
    return replace(rep, text="\n".join(format_comms_lines(rep)))


def _caveats(setup, lm, periods: list[float]) -> list[str]:
    """What the map does not cover for this link model."""
    out = []
    if len(set(periods)) > 1:
        out.append("heterogeneous broadcast periods are checked at the largest one")
    if lm.link.jitter or any(o.jitter for o in lm.overrides):
        out.append("a random delay is checked at the largest delay; stability at every "
                   "constant delay does not prove it for a time-varying one")
    if lm.link.loss.loss_rate > 0 or any(o.loss for o in lm.overrides):
        out.append("a burst of b lost packets ages the held estimate by b periods: hold "
                   "delay + b x period against the delay boundary")
    if setup.quant.format != "float64":
        out.append(f"{setup.quant.format} quantisation adds a bounded error, not in the map")
    return out


def _radii(graph, A0, b1, b2, settings, modes, seq, boundaries: bool) -> dict:
    """The sampled observer's radii (and, with ``boundaries``, where they cross 1) as a dict."""
    from ..comms.error_map import error_jacobian, period_map
    from ..comms.stability import check_sampled_observer, switching_map

    if boundaries:
        return check_sampled_observer(graph, A0, b1, settings, beta2=b2, modes=modes, sequence=seq,
                                      delay_search=(0.0, min(6.0 * settings.period, 1e300))).to_dict()
    # the same three maps check_sampled_observer starts from, without the searches
    hyb = replace(settings, own="continuous")
    jac = error_jacobian(graph, A0, b1, b2)
    rho = period_map(jac, hyb).spectral_radius
    d = {"period": hyb.period, "delay": hyb.delay, "hold": hyb.hold, "beta1": float(b1),
         "beta2": float(b2), "spectral_radius": rho,
         "fully_discrete_radius": period_map(jac, replace(hyb, own="held")).spectral_radius}
    zero = np.zeros((6, 6))
    if modes is None:
        d["estimator_radius"] = period_map(error_jacobian(graph, zero, b2, b2),
                                           replace(hyb, hold="zoh")).spectral_radius
        d["ok"] = bool(rho < 1 and d["estimator_radius"] < 1)
        return d
    sw = switching_map(modes, seq, A0, b1, hyb, b2)
    d["estimator_radius"] = switching_map(modes, seq, zero, b2, replace(hyb, hold="zoh"),
                                          b2).per_period_radius
    d["switching"] = {"mode_radii": list(sw.mode_radii), "sequence": list(sw.sequence),
                      "product_radius": sw.product_radius,
                      "per_period_radius": sw.per_period_radius, "product_norm": sw.product_norm}
    d["ok"] = bool(sw.stable and d["estimator_radius"] < 1)
    return d


def _sampled_observer(sc, setup, senders: list[int], boundaries: bool, parts: _Parts) -> None:
    """The period map of the sampled agent-to-agent links (and the TDMA frame map)."""
    from ..comms.error_map import SamplingSettings

    N, lm = sc.n_agents, setup.link_model
    periods = [lm.period(j, N) for j in senders]
    period, delay = max(periods), lm.max_delay()
    _check_map_size(lm, setup.topology, period, delay)
    parts.caveats += _caveats(setup, lm, periods)
    seq = _sequence(setup.topology, period)
    modes = list(setup.topology.graphs) if seq is not None else None
    cycle = setup.topology.cycle
    if seq is not None and cycle is not None and abs(cycle / period - round(cycle / period)) > 1e-6:
        parts.caveats.append("the topology cycle is not a whole number of periods: switches are "
                             "taken at period boundaries")
    A0, b1, b2 = np.asarray(sc.leader.A0, float), sc.gains.beta1, sc.gains.beta2
    with np.errstate(all="ignore"):  # a map that overflows has radius inf: it fails
        parts.sampled = _radii(setup.graph, A0, b1, b2, SamplingSettings(period, delay, setup.hold),
                               modes, seq, boundaries)
    s = parts.sampled
    if lm.tdma is not None:
        parts.tdma_rho = _tdma_radius(sc, setup, period)
    if not s["ok"]:
        sw = s.get("switching")
        parts.failures.append(Finding(
            "comms.sampled_observer",
            f"spectral radius of the period map {s['spectral_radius']:.4g} (A_hat "
            f"{s['estimator_radius']:.4g}) >= 1 at period {period:g} s, delay {delay:g} s"
            + ("" if sw is None else f"; switching product per period {sw['per_period_radius']:.4g}")))
    if parts.tdma_rho is not None and parts.tdma_rho >= 1:
        parts.failures.append(Finding("comms.tdma_frame",
                                      f"TDMA frame map spectral radius {parts.tdma_rho:.4g} >= 1"))
    if setup.hold == "zoh":
        parts.warnings.append(Finding(
            "comms.zoh_lag", "with the zero-order hold the held estimates lag the moving leader "
            "by about |chi0_dot| x (period + delay) per sampled hop (an accuracy loss the map "
            "does not show; hold = \"propagate\" removes it once A_hat has converged)"))
    jump = zero_start_jump(sc, setup)
    if jump is not None:
        parts.warnings.append(Finding("comms.zero_estimates", jump[1]))
    if math.isfinite(10 * period):
        parts.horizon = max(parts.horizon, 10 * period)


def _tdma_radius(sc, setup, period: float) -> float:
    """ρ of the exact staggered TDMA frame map."""
    from ..comms.cycle_maps import tdma_frame_map
    from ..comms.error_map import error_jacobian

    N, lm = sc.n_agents, setup.link_model
    jac = error_jacobian(setup.graph, np.asarray(sc.leader.A0, float), sc.gains.beta1,
                         sc.gains.beta2)
    offs = {j: lm.offset(j, N) for j in range(1, N + 1)}
    dels = {j: max(lm.link_settings(j, i).max_delay for i in range(1, N + 1) if i != j)
            for j in range(1, N + 1)}
    with np.errstate(all="ignore"):
        return float(tdma_frame_map(jac, period, offs, dels, setup.hold).spectral_radius)


def _sampled_leader_part(sc, setup, parts: _Parts) -> None:
    """A sampled leader: its entry in ``sampled`` and the zero-order-hold lag warning."""
    lead = _sampled_leader(sc, setup)
    if lead is None:
        return
    parts.sampled = {**parts.sampled, "leader": lead}
    if setup.hold == "zoh" and not any(w.condition == "comms.zoh_lag" for w in parts.warnings):
        parts.warnings.append(Finding(
            "comms.zoh_lag", f"with the zero-order hold the estimates of the agents hearing the "
            f"sampled leader lag it by up to {lead['zoh_lag_m']:.3g} m (hold = \"propagate\" "
            "removes it)"))
    if math.isfinite(10 * setup.link_model.leader_period):
        parts.horizon = max(parts.horizon, 10 * setup.link_model.leader_period)


def _connectivity(sc, setup, parts: _Parts) -> dict:
    """Assumption 2 per mode and joint connectivity over windows (findings into ``parts``)."""
    from ..comms.schedule import EventSchedule
    from ..comms.topology import connectivity_report

    horizon = parts.horizon
    window = setup.window or setup.topology.cycle or horizon
    span = _connectivity_span(sc, horizon)
    if span < horizon:
        parts.caveats.append(f"joint connectivity is checked over the first {span:.4g} s (about "
                             f"{MAX_CHECK_MODES} topology modes and outages), not all {horizon:g} s")
    modes = EventSchedule(setup.link_model, setup.topology, span,
                          setup.outages).effective_modes(0.0, span)
    conn = connectivity_report(modes, min(window, span))
    bad = next((w for w in conn.windows if not w.spanning_tree), None)
    if not conn.jointly_connected:
        parts.failures.append(Finding(
            "comms.joint_connectivity",
            f"the union of the digraphs over [{bad.start:g}, {bad.end:g}) s has no spanning "
            f"tree rooted at the leader (agents {', '.join(map(str, bad.unreachable))} unreachable)"))
    elif not conn.every_mode_connected:
        parts.warnings.append(Finding(
            "comms.modes_disconnected",
            f"{sum(not m.spanning_tree for m in conn.modes)} of {len(conn.modes)} modes have no "
            f"spanning tree; jointly connected over {window:g} s windows"))
    return {"modes": [{"start": m.start, "end": m.end, "spanning_tree": m.spanning_tree,
                       "unreachable": list(m.unreachable)} for m in conn.modes[:50]],
            "n_modes": len(conn.modes), "window": conn.window,
            "modes_with_tree": sum(m.spanning_tree for m in conn.modes),
            "n_windows": len(conn.windows),
            "windows_without_tree": sum(not w.spanning_tree for w in conn.windows),
            "first_window_without_tree": None if bad is None else {
                "start": bad.start, "end": bad.end, "unreachable": list(bad.unreachable)},
            "every_mode_connected": conn.every_mode_connected,
            "jointly_connected": conn.jointly_connected}


def _check_map_size(lm, topology, period: float, delay: float) -> None:
    """Refuse (ScenarioError) a delay or topology cycle the exact maps cannot hold."""
    lags = delay / period
    if not lags <= MAX_MAP_LAGS:
        sources = [("comms.delay", lm.link.delay), ("comms.jitter", lm.link.jitter)]
        sources += [(f"comms.overrides[{k}]", lm.link_settings(o.sender, o.receiver).max_delay)
                    for k, o in enumerate(lm.overrides)]
        field = max(sources, key=lambda x: x[1])[0]
        raise ScenarioError(field, f"the largest delay {delay:g} s is {lags:.3g} broadcast periods "
                            f"({period:g} s): the check's exact error map carries one copy of the "
                            f"6N errors per period of delay, at most {MAX_MAP_LAGS}")
    if len(topology.graphs) > 1 and topology.cycle is not None:
        n = topology.cycle / period
        if not n <= MAX_CYCLE_PERIODS:
            raise ScenarioError("comms.topology_cycle", f"the cycle {topology.cycle:g} s holds "
                                f"{n:.3g} broadcast periods ({period:g} s): the check multiplies "
                                f"one period map per period, at most {MAX_CYCLE_PERIODS}")


def _connectivity_span(sc, horizon: float) -> float:
    """The part of [0, horizon] whose modes (switches, outage transitions) the check counts:
    all of it, or the first part with about MAX_CHECK_MODES of them (counted analytically)."""
    from ..comms.event_counts import comms_events

    sources, _ = comms_events(sc, horizon)
    n = sum(s.count for s in sources if s.kind in ("switches", "outages"))
    if n <= MAX_CHECK_MODES:
        return horizon
    return max(horizon * MAX_CHECK_MODES / n, 1e-3)


def _sampled_leader(sc, setup) -> dict[str, Any] | None:
    """The sampled leader's part: no error state (its message is exact), the zero-order-hold lag."""
    from ..comms.error_map import leader_hold_lag

    lm = setup.link_model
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
    return {"period": float(lm.leader_period), "error_state": False, "hold": setup.hold,
            "speed": speed, "zoh_lag_m": max(lags.values()) if lags else 0.0,
            "lag_per_agent_m": {str(i): v for i, v in lags.items()}}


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
