"""Thrust limits wired end to end (issue 15): scenario, network, summary, simulation.

Hard saturation |τ_k| ≤ τ_max,k (and the smooth τ_max tanh(τ/τ_max)) between the controller
(16) and the plant (1); the adaptation law (17) unchanged. The firmware and SIL are tested in
tests/test_export_sil.py, the Newton Jacobian in tests/test_newton.py, ``check`` in
tests/test_check.py.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from formlearn_sym.lower.plant import plant_function
from formlearn_sym.results.metrics import SATURATION_UNITS, phase_summary, summary_legend
from formlearn_sym.network.assembly import build_network
from formlearn_sym.scenario import load_scenario, scenario_to_dict
from formlearn_sym.sea.actuators import saturation_function
from formlearn_sym.solver.engine import simulate

INF = math.inf


def _state(net, seed):
    rng = np.random.default_rng(seed)
    x = net.initial_state()
    if net.layout.with_weights:  # weights large enough that some commands exceed the limits
        x[: net.layout.n_weights] = rng.normal(0.0, 0.1, net.layout.n_weights)
    return x


# ----------------------------------------------------------------------------- scenario


def test_scenario_limits_per_agent_and_round_trip(tmp_path, scaled):
    f = tmp_path / "limits.toml"
    f.write_text('preset = "scaled"\n[actuators]\ntau_max = [100.0, inf, 20]\n')
    sc = load_scenario(f)
    assert sc.thrust_limited and sc.actuators.smooth is False
    assert_array_equal(sc.thrust_limits(), np.tile([100.0, INF, 20.0], (5, 1)))
    sc2 = sc.with_updates({"agents.3.tau_max": [50.0, 60.0, INF]})  # agent 4 only
    lim = sc2.thrust_limits()
    assert_array_equal(lim[3], [50.0, 60.0, INF])
    assert_array_equal(lim[[0, 1, 2, 4]], np.tile([100.0, INF, 20.0], (4, 1)))
    d = scenario_to_dict(sc2)
    assert d["actuators"] == {"tau_max": [100.0, INF, 20.0], "smooth": False}
    assert d["agents"][3]["tau_max"] == [50.0, 60.0, INF] and "tau_max" not in d["agents"][0]
    assert sc2.structure_hash() != sc.structure_hash() != scaled.structure_hash()
    # every limit inf is no limit at all: nothing is written, the hash is the preset's
    off = scaled.with_updates({"actuators.tau_max": [INF, INF, INF]})
    assert not off.thrust_limited and "actuators" not in scenario_to_dict(off)
    assert off.structure_hash() == scaled.structure_hash()


# ----------------------------------------------------------------------------- the clamp


def test_clamp_and_smooth_by_hand():
    tau, lim = [150.0, -30.0, 0.3], [100.0, 20.0, INF]
    hard = saturation_function(False)(tau, lim)
    assert_array_equal(np.asarray(hard[0]).ravel(), [100.0, -20.0, 0.3])
    assert_array_equal(np.asarray(hard[1]).ravel(), [-50.0, 10.0, 0.0])
    smooth = np.asarray(saturation_function(True)(tau, lim)[0]).ravel()
    # 100 tanh(1.5) = 90.5148..., 20 tanh(-1.5) = -18.1029..., inf: passed through
    assert_allclose(smooth, [90.51482536448664, -18.102965072897328, 0.3], rtol=1e-15)


@pytest.mark.parametrize("smooth", [False, True])
def test_network_rhs_is_the_plant_at_the_saturated_command(scaled, smooth):
    """ν̇ of the network with limits = plant (1) evaluated at sat(τ_cmd), τ_cmd from the
    unlimited network at the same state; the weights' rates (17) are unchanged."""
    lim = np.array([5.0, 3.0, 0.5])
    sc = scaled.with_updates({"actuators.tau_max": lim.tolist(), "actuators.smooth": smooth})
    free, net = build_network(scaled), build_network(sc)
    x = _state(free, 0)
    tau_cmd = np.asarray(free.outputs(x=x, p=free.params())["tau"])
    tau = np.asarray(net.outputs(x=x, p=net.params())["tau"])
    hand = lim[:, None] * np.tanh(tau_cmd / lim[:, None]) if smooth else \
        np.clip(tau_cmd, -lim[:, None], lim[:, None])
    assert np.sum(np.abs(tau_cmd) > lim[:, None]) >= 5  # the state really saturates
    # clamp: exact; tanh: CasADi's and NumPy's tanh agree to an ulp
    assert_allclose(tau, hand, rtol=1e-15 if smooth else 0, atol=0)
    xd_free, xd = (np.asarray(n.rhs(x, n.params())).ravel() for n in (free, net))
    lay = net.layout
    for k, a in enumerate(sc.agents):
        ed, nd = plant_function(a)(x[lay.field(a.id, "eta")], x[lay.field(a.id, "nu")], tau[:, k])
        assert_array_equal(np.asarray(nd).ravel(), xd[lay.field(a.id, "nu")])
        assert_array_equal(np.asarray(ed).ravel(), xd[lay.field(a.id, "eta")])
    # law (17) still trains on the controller's z2: the weights' rates do not see the clamp
    assert_array_equal(xd[: lay.n_weights], xd_free[: lay.n_weights])
    assert_array_equal(xd[lay.leader], xd_free[lay.leader])


@pytest.mark.parametrize("mode", ["learning", "experience", "oracle"])
def test_without_finite_limits_the_graph_is_the_papers(scaled, mode):
    off = scaled.with_updates({"actuators.tau_max": [INF, INF, INF]})
    a, b = build_network(scaled, mode), build_network(off, mode)
    assert a.rhs.serialize() == b.rhs.serialize()
    assert a.outputs.serialize() == b.outputs.serialize()


def test_limits_equal_to_inf_on_one_axis_leave_that_axis_free(scaled):
    sc = scaled.with_updates({"actuators.tau_max": [INF, 3.0, INF]})
    free, net = build_network(scaled), build_network(sc)
    x = _state(free, 1)
    t0 = np.asarray(free.outputs(x=x, p=free.params())["tau"])
    t1 = np.asarray(net.outputs(x=x, p=net.params())["tau"])
    assert_array_equal(t1[[0, 2]], t0[[0, 2]])
    assert_array_equal(t1[1], np.clip(t0[1], -3.0, 3.0))


# ----------------------------------------------------------------------------- simulation


def test_simulation_records_the_applied_force_and_the_saturated_fraction(scaled):
    """A short run: the recorded τ never leaves the box, the summary counts the samples at
    the limit, the legend has its unit; with no limits neither key appears."""
    lim = [30.0, 60.0, 8.0]
    sc = scaled.with_updates({"actuators.tau_max": lim, "solver.compile": False,
                              "solver.method": "adams"})
    res = simulate(build_network(sc, "learning"), 3.0, progress=False)
    assert res.ok
    assert np.all(np.abs(res.tau) <= np.array(lim) + 1e-12)
    s = phase_summary(res, 0.01, sc.thrust_limits())
    frac = np.asarray(s["saturated_fraction"])
    by_hand = np.mean(np.isclose(np.abs(res.tau), lim, rtol=0, atol=1e-9), axis=0)
    assert_array_equal(frac, by_hand)
    assert frac.shape == (5, 3) and frac.max() > 0  # the start-up transient hits the limits
    assert summary_legend(sc)["units"]["saturated_fraction"] == SATURATION_UNITS["saturated_fraction"]
    assert "saturated_fraction" not in phase_summary(res, 0.01)
    assert "saturated_fraction" not in summary_legend(scaled)["units"]


SEA_CASES = {
    "current": {"current.velocity": [0.2, -0.1]},
    "current_sinusoid": {"current.velocity": [0.1, 0.0], "current.sin_amplitude": [[0.05, 0.05]],
                         "current.sin_period_s": [40.0]},
    "waves": {"waves.amplitude": [[20.0, 20.0, 2.0]] * 3, "waves.frequency": [0.3, 0.7, 1.3]},
}


@pytest.mark.parametrize("case", sorted(SEA_CASES))
def test_thrust_need_at_sea_makes_the_plant_follow_the_reference(scaled, case):
    """By definition: with τ = τ_need(t) (plus the waves' τ_w(t), which the plant receives
    too) the plant in the current accelerates exactly like the reference, ν̇ = ν̇_ref, with
    ν̇_ref from central differences of the reference state along the orbit."""
    from formlearn_sym.check.lower_layer import (reference_state_function, sea_thrust_function,
                                                 _sea_samples)
    from formlearn_sym.network.kernels import current_horizon
    from formlearn_sym.sea.current import current_signal, plant_with_current_function
    from formlearn_sym.sea.waves import wave_train

    sc = scaled.with_updates(SEA_CASES[case])
    t, chi = _sea_samples(sc, float(sc.leader.period), 128)
    pick = np.array([3, 17, 250, 1001])
    ref_fn = reference_state_function(sc)
    need = sea_thrust_function(sc)
    A0 = np.asarray(sc.leader.A0, float)
    from scipy.linalg import expm
    d = 1e-4
    for k in pick:
        eta, nu, ref, rd, rdd = (np.asarray(v) for v in ref_fn(chi[k]))
        tau = np.asarray(need(eta, nu, ref, rd, rdd, t[k]))
        nu_p = np.asarray(ref_fn(expm(A0 * d) @ chi[k])[1])
        nu_m = np.asarray(ref_fn(expm(-A0 * d) @ chi[k])[1])
        nu_dot_ref = (nu_p - nu_m) / (2 * d)
        tau_w = wave_train(sc.waves).force(t[k])[0] if sc.waves.enabled else np.zeros(3)
        if sc.current.enabled:
            v_c, v_c_dot = (np.asarray(v).ravel() for v in
                            current_signal(sc.current, current_horizon(sc)).function()(t[k]))
        else:
            v_c = v_c_dot = np.zeros(2)
        for i, a in enumerate(sc.agents):
            nd = np.asarray(plant_with_current_function(a)(eta[:, i], nu[:, i], tau[:, i] + tau_w,
                                                          v_c, v_c_dot)[1]).ravel()
            # central differences with d = 1e-4 s: O(d²|ν'''|) ≈ 1e-8 of |ν̇|
            np.testing.assert_allclose(nd, nu_dot_ref[:, i], rtol=0,
                                       atol=1e-6 * max(1.0, np.abs(nu_dot_ref).max()))


def test_thrust_check_at_sea_reports_the_sea_and_changes_the_need(scaled):
    from formlearn_sym.check.lower_layer import reference_thrust

    still = reference_thrust(scaled)
    assert still.warnings == () and still.samples == 128
    waves = reference_thrust(scaled.with_updates(SEA_CASES["waves"]))
    assert waves.warnings[0].condition == "thrust.sea"
    # 16 samples per period of the fastest wave (1.3 rad/s) over the 1,000 s learning phase
    assert waves.samples == int(np.ceil(1000.0 / (2 * np.pi / 1.3 / 16))) + 1
    # surge needs ~9 N in still water; the 20 N wave force has to be cancelled on top
    for a, b in zip(still.agents, waves.agents):
        assert b.max_abs[0] > a.max_abs[0] + 20.0
