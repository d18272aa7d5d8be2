"""The [comms] part of ``formlearn check`` (issue 16): wired into the report, checked
against the hybrid simulation, joint connectivity of switching schedules."""

import numpy as np
import pytest

from formlearn_sym.check.comms import check_comms
from formlearn_sym.check.run import run_check
from formlearn_sym.network.assembly import build_network
from formlearn_sym.solver.engine import simulate

RING = [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [5, 1]]


@pytest.mark.parametrize("period, delay", [(1.0, 1.0), (2.0, 0.0)])
def test_simulated_decay_matches_spectral_radius(scaled, period, delay):
    # the hybrid network (oracle mode, propagating hold, Â = A0 from the start: the χ̃
    # dynamics are then exactly the linear map of the check) from perturbed estimates on a
    # 5-ring fed at agent 1; ‖χ̃(nT)‖ is fitted over the last 70 % of 40 periods. The issue
    # asks for 20 %; measured 0.8 % and 0.3 % (the fit sees the slowest mode plus the decay
    # of the faster ones)
    sc = scaled.with_updates({"graph.edges": RING, "solver.compile": False,
                              "comms.periods": period, "comms.delay": delay,
                              "comms.hold": "propagate"})
    rho = check_comms(sc).sampled["spectral_radius"]
    net = build_network(sc, "oracle")
    x0, lay = net.initial_state(), net.layout
    rng = np.random.default_rng(1)
    for i in range(1, 6):
        x0[lay.field(i, "chi_hat")] = np.asarray(sc.leader.chi0) + \
            rng.normal(size=6) * [1, 1, 0.1, 0.1, 0.1, 0.01]
        x0[lay.field(i, "A_hat")] = np.asarray(sc.leader.A0).ravel(order="F")
    n = 40
    r = simulate(net, n * period, x0=x0)
    assert r.ok and r.stats["comms"]["deliveries"] > 0
    err = np.linalg.norm((r.chi_hat - r.chi0[:, None, :]).reshape(len(r.time), -1), axis=1)
    idx = [int(np.argmin(abs(r.time - k * period))) for k in range(n + 1)]
    k0 = int(0.3 * n)
    fit = float(np.exp(np.polyfit(np.arange(k0, n + 1), np.log(err[idx][k0:]), 1)[0]))
    assert 0.5 < rho < 1  # a slow, non-trivial map (the acyclic preset digraph gives e^-5T)
    assert abs(fit - rho) <= 0.2 * rho, (fit, rho)


def _switching(scaled, window=0.0):
    # every mode misses agents: 0->1, 1->2, 1->3 for 10 s, then 3->4, 4->5, 2->5 (+ the
    # leader link) for 10 s, repeating: no mode has a spanning tree, the union over 20 s has
    return scaled.with_updates({
        "comms.periods": 1.0, "comms.hold": "propagate", "comms.window": window,
        "comms.topology": [{"start": 0.0, "edges": [[0, 1], [1, 2], [1, 3]]},
                           {"start": 10.0, "edges": [[0, 1], [3, 4], [4, 5], [2, 5]]}],
        "comms.topology_cycle": 20.0})


def test_joint_connectivity_of_a_schedule_disconnected_in_every_mode(scaled):
    rep = run_check(_switching(scaled))
    c = rep.comms.connectivity
    assert not c["every_mode_connected"] and c["jointly_connected"]
    assert all(not m["spanning_tree"] for m in c["modes"])
    assert c["modes"][0]["unreachable"] == [4, 5] and c["modes"][1]["unreachable"] == [2, 3, 4, 5]
    assert rep.comms.ok and rep.ok
    assert any(w.condition == "comms.modes_disconnected" for w in rep.warnings)
    # the switching product over the cycle contracts though each mode alone is marginal
    sw = rep.comms.sampled["switching"]
    assert all(abs(r - 1) < 1e-9 for r in sw["mode_radii"]) and sw["per_period_radius"] < 0.5
    text = rep.format_text()
    assert "Comms" in text and "joint connectivity over 20 s windows: yes" in text
    assert rep.to_dict()["comms"]["connectivity"]["jointly_connected"] is True


def test_window_shorter_than_a_mode_is_not_jointly_connected(scaled):
    rep = run_check(_switching(scaled, window=5.0))
    assert not rep.comms.connectivity["jointly_connected"]
    assert [f.condition for f in rep.failures] == ["comms.joint_connectivity"]
    assert "agents 4, 5 unreachable" in rep.failures[0].message
    assert not rep.ok


def test_ideal_scenario_has_no_comms_part(scaled):
    rep = run_check(scaled)
    assert rep.comms is None and "comms" not in rep.to_dict()
    assert "Comms" not in rep.format_text()


def test_tdma_frame_map_reported(scaled):
    sc = scaled.with_updates({"comms.tdma": {"slot": 0.2}, "comms.hold": "zoh"})
    c = check_comms(sc)
    assert c.sampled["period"] == pytest.approx(1.0)  # frame = 5 slots
    assert 0 < c.tdma_frame_radius < 1
    assert "TDMA frame map" in c.text
    assert any(w.condition == "comms.zoh_lag" for w in c.warnings)


@pytest.mark.parametrize("delay, hand", [
    # hand: k v (T + d − 1/b + T e^-bT / (1 − e^-bT)), b = β1 = 5, k = 1, v = 2 m/s, T = 1 s
    (0.0, 2 * (1 - 0.2 + np.exp(-5) / (1 - np.exp(-5)))),
    (0.5, 2 * (1.5 - 0.2 + np.exp(-5) / (1 - np.exp(-5)))),
])
def test_sampled_leader_zoh_lag_matches_hybrid_run(scaled, delay, hand):
    # the leader broadcasts every 1 s (agents continuous), zero-order hold, estimates
    # converged: agent 1 hears only the leader; its estimate lags by the periodic steady
    # state of the check. Measured max over 5-10 s: 1.6130 m vs 1.6136 (d = 0), 2.6115 vs
    # 2.6136 (d = 0.5 s); 1 % covers the leader's turn (ωT = 0.1 rad) the formula neglects
    sc = scaled.with_updates({"solver.compile": False, "leader.estimates0": "converged",
                              "comms.leader_period": 1.0, "comms.delay": delay})
    c = check_comms(sc)
    lead = c.sampled["leader"]
    assert lead["zoh_lag_m"] == pytest.approx(hand, rel=1e-12)
    assert any(w.condition == "comms.zoh_lag" for w in c.warnings)
    r = simulate(build_network(sc, "oracle"), 10.0)
    assert r.ok and r.stats["comms"]["deliveries"] > 0
    e = np.linalg.norm(r.chi_hat[:, 0, 0:2] - r.chi0[:, 0:2], axis=1)[r.time > 5]
    assert e.max() == pytest.approx(hand, rel=0.01)


# the propagating hold's simulation is ~7 s: slow (CI runs -m slow); zoh in the default run
@pytest.mark.parametrize("hold", [pytest.param("propagate", marks=pytest.mark.slow), "zoh"])
def test_sampled_leader_keeps_the_spectral_radius_and_the_decay(scaled, hold):
    # the leader's message is exact: its sampling (0.7 s, not a multiple of the agents' 1 s)
    # adds no error state, so ρ is that of a continuous leader, and the simulated decay
    # matches it. Under the zero-order hold the leader's lag forces the error (it does not
    # decay), so the decay is fitted on the difference of two runs from different
    # estimates (the forcing cancels: linear). Measured over 30 periods 0.9437 vs 0.9332
    # (propagate), 0.9360 vs 0.9331 (zoh), 7 and 9 CPU s; the issue asks 20 %
    sc = scaled.with_updates({"graph.edges": RING, "solver.compile": False,
                              "leader.estimates0": "converged", "comms.periods": 1.0,
                              "comms.delay": 1.0, "comms.hold": hold, "comms.leader_period": 0.7})
    rho = check_comms(sc).sampled["spectral_radius"]
    rho_cont = check_comms(sc.with_updates({"comms.leader_period": 0.0})).sampled["spectral_radius"]
    assert rho == rho_cont and 0.5 < rho < 1
    net = build_network(sc, "oracle")
    x0, lay = net.initial_state(), net.layout
    xp = x0.copy()
    rng = np.random.default_rng(1)
    for i in range(1, 6):
        xp[lay.field(i, "chi_hat")] += rng.normal(size=6) * [1, 1, 0.1, 0.1, 0.1, 0.01]
    n = 30  # 30 periods (the test above uses 40): enough for the fit, half the CPU
    rp = simulate(net, float(n), x0=xp)
    assert rp.ok and rp.stats["comms"]["sends"] > 5 * n  # the leader's sends counted too
    ref = simulate(net, float(n), x0=x0).chi_hat if hold == "zoh" else rp.chi0[:, None, :]
    err = np.linalg.norm((rp.chi_hat - ref).reshape(len(rp.time), -1), axis=1)
    idx = [int(np.argmin(abs(rp.time - k))) for k in range(n + 1)]
    k0 = int(0.3 * n)
    fit = float(np.exp(np.polyfit(np.arange(k0, n + 1), np.log(err[idx][k0:]), 1)[0]))
    assert abs(fit - rho) <= 0.2 * rho, (fit, rho)
