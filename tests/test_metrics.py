"""Figures of merit against hand-computed values: control effort, compute cost, drift windows."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from formlearn_sym.export.cost import _count, compute_cost, step_cost
from formlearn_sym.results.metrics import (AXES, UNITS, control_effort, phase_summary, summary_legend,
                                           weight_drift, weight_drift_windows)
from formlearn_sym.solver.result import SimulationResult


def synthetic_result(t, tau=None, nu=None, period=10.0, n_agents=2, pmw=None, mode="learning",
                     eta=None, chi0=None):
    """A SimulationResult with the given signals and zeros elsewhere (no simulation)."""
    n = t.size
    z = np.zeros((n, n_agents, 3))
    return SimulationResult(
        mode=mode, period=period, offsets=np.zeros((n_agents, 3)), time=t,
        eta=z.copy() if eta is None else eta, nu=z.copy() if nu is None else nu,
        tau=z.copy() if tau is None else tau, z1=z.copy(), z2=z.copy(), WS=z.copy(), F=z.copy(),
        eta_ref=z.copy(), chi_hat=np.zeros((n, n_agents, 6)), A_hat_error=np.zeros((n, n_agents)),
        chi0=np.zeros((n, 6)) if chi0 is None else chi0, weight_norms=z.copy(),
        period_mean_weights=np.zeros((0, n_agents, 4, 3)) if pmw is None else pmw,
        window_mean_weights=None, window=None, final_state=np.zeros(1),
        stats={"wall_s": 1.0, "create_s": 0.5, "nsteps": 10})


class TestControlEffort:
    def test_constant_signals(self):
        # τ = c, ν = d constant over [0, T]: RMS τ = |c| per axis, ∫|τᵀν| dt = |c·d| T
        t = np.linspace(0.0, 30.0, 301)
        c, d = np.array([2.0, -3.0, 0.5]), np.array([1.0, 2.0, -4.0])
        tau = np.broadcast_to(c, (t.size, 2, 3)).copy()
        nu = np.broadcast_to(d, (t.size, 2, 3)).copy()
        nu[:, 1] *= -1  # agent 2 brakes: τᵀν < 0, the energy counts |τᵀν|
        eff = control_effort(synthetic_result(t, tau, nu))
        # exact for constants (the trapezoidal rule integrates them without error)
        assert_allclose(eff.tau_rms, np.abs(np.tile(c, (2, 1))), rtol=1e-14)
        assert_allclose(eff.energy_J, [abs(c @ d) * 30.0] * 2, rtol=1e-13)
        assert eff.window_s == (0.0, 30.0)

    @pytest.mark.parametrize("amp,omega", [(4.0, 2 * np.pi / 10.0), (0.3, 2 * np.pi / 5.0)])
    def test_sinusoid_rms(self, amp, omega):
        # RMS of A sin(ωt) over whole periods is A/√2; 2001 samples over 30 s: the trapezoidal
        # rule on a periodic integrand over whole periods is exact up to round-off
        t = np.linspace(0.0, 30.0, 2001)
        tau = np.zeros((t.size, 1, 3))
        tau[:, 0, 1] = amp * np.sin(omega * t)
        nu = np.zeros((t.size, 1, 3))
        nu[:, 0, 1] = np.cos(omega * t)
        eff = control_effort(synthetic_result(t, tau, nu, n_agents=1))
        assert_allclose(eff.tau_rms[0], [0, amp / np.sqrt(2), 0], atol=1e-12)
        # ∫|A sin cos| dt = A/2 ∫|sin 2ωt| dt = A/2 · (2/π) · 30 over whole half-periods of 2ωt;
        # |sin| has kinks at its zeros (up to 24 here), each costing O(A ω dt²) in the
        # trapezoidal rule: 1.3e-5 relative measured, 1e-4 allowed
        assert_allclose(eff.energy_J[0], amp / 2 * 2 / np.pi * 30.0, rtol=1e-4)

    def test_last_periods_and_window(self):
        # τ = 1 before t = 20, τ = 3 after: the last period (10 s) sees only 3
        t = np.linspace(0.0, 30.0, 301)
        tau = np.where(t[:, None, None] < 20.0 - 1e-9, 1.0, 3.0) * np.ones((1, 1, 3))
        nu = np.ones((t.size, 1, 3))
        last = control_effort(synthetic_result(t, tau, nu, n_agents=1), periods=1.0)
        assert last.window_s == pytest.approx((20.0, 30.0))
        assert_allclose(last.tau_rms, 3.0, rtol=1e-14)
        assert_allclose(last.energy_J, 3 * 3.0 * 10.0, rtol=1e-13)  # |τᵀν| = 9 W for 10 s
        first = control_effort(synthetic_result(t, tau, nu, n_agents=1), window=(0.0, 10.0))
        assert_allclose(first.energy_J, 3 * 1.0 * 10.0, rtol=1e-13)


class TestWeightDrift:
    def test_windows_and_value(self):
        # three complete periods of T = 10: drift compares [10, 20] with [20, 30]
        P = np.zeros((3, 1, 4, 3))
        P[1, 0] = 1.0
        P[2, 0] = 1.0
        P[2, 0, 0, 0] = 2.0  # ‖a − b‖ = 1, ‖a‖ = sqrt(11 + 4)
        t = np.linspace(0.0, 35.0, 351)  # 5 s after the last complete period do not enter
        res = synthetic_result(t, pmw=P, n_agents=1)
        assert weight_drift_windows(res) == [[10.0, 20.0], [20.0, 30.0]]
        assert_allclose(weight_drift(res), [1 / np.sqrt(15.0)], rtol=1e-15)

    def test_needs_two_periods(self):
        res = synthetic_result(np.linspace(0, 15, 16), pmw=np.zeros((1, 2, 4, 3)))
        assert weight_drift_windows(res) is None
        assert np.isnan(weight_drift(res)).all()


class TestComputeCost:
    def test_counts_an_sx_function(self):
        import casadi as ca

        x, y = ca.SX.sym("x"), ca.SX.sym("y")
        f = ca.Function("f", [x, y], [x * y + ca.sin(x) - 2.0], ["x", "y"], ["z"])
        c = _count(f)
        # x*y, sin(x), +, − 2.0 (a constant is not an operation; the subtraction is)
        assert (c.flops, c.transcendental) == (4, 1)

    def test_learning_step_costs_the_adaptation(self, scaled):
        # the learning step has every operation of the experience step plus the update of
        # eq. (17) in its exact discrete form, Ŵ⁺ = φŴ + S gᵀ, done row by row: per weight
        # one product φŴ, one product (g_k p)·e3 and one sum, 3 N_n × 3 operations, and
        # g_k p once per row and output (3 N_n / n3); a handful more form g and φ (scalars)
        nn, n3 = scaled.lattice.size, scaled.lattice.nodes[2]
        W = np.random.default_rng(1).normal(size=(nn, 3)) + 0.1
        learn = step_cost(scaled, 1, "learning")
        exp = step_cost(scaled, 1, "experience", W)
        update = 3 * nn * 3 + 3 * nn // n3
        assert update <= learn.flops - exp.flops <= update + 50
        out = compute_cost(scaled, np.tile(W, (scaled.n_agents, 1, 1)))
        assert len(out["learning_step"]["flops"]) == scaled.n_agents
        assert_allclose(out["ratio"][0], exp.flops / learn.flops, rtol=1e-15)


def test_phase_summary_and_legend(scaled):
    t = np.linspace(0.0, 30.0, 301)
    tau = np.ones((t.size, 2, 3))
    s = phase_summary(synthetic_result(t, tau, tau), periods=1.0)
    # existing keys keep their layout: one number per agent
    assert len(s["tracking_rms"]) == 2 and len(s["observer_error_final"]) == 2
    assert np.asarray(s["tau_rms"]).shape == (2, 3)
    assert_allclose(s["energy_J"], [3.0 * 10.0] * 2, rtol=1e-13)
    assert_allclose(s["energy_J_phase"], [3.0 * 30.0] * 2, rtol=1e-13)
    assert s["effort_window_s"] == pytest.approx([20.0, 30.0])
    assert s["wall_s"] == 1.5
    leg = summary_legend(scaled)
    assert leg["agents"] == [1, 2, 3, 4, 5] and leg["axes"] == list(AXES) == ["u", "v", "r"]
    for key in ("tracking_rms", "tau_rms", "energy_J", "weight_drift", "approx_rel_rms"):
        assert key in UNITS and leg["units"][key] == UNITS[key]
