"""Tests of formlearn_sym.check: Assumptions 1–2, Theorem 1 (Jacobians), Theorem 2, partial PE, CLI."""

from __future__ import annotations

import argparse
import dataclasses
import json
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from timing import cpu_clock
from numpy.testing import assert_allclose

import formlearn_sym
from formlearn_sym.check import (
    ResultsFileError,
    add_check_arguments,
    block_eigvals,
    check_command,
    check_lower_layer,
    load_results,
    lower_layer_function,
    match_eigenvalues,
    observer_decay_rate,
    observer_error_jacobian_function,
    observer_network_function,
    partial_pe,
    reference_state_function,
    reference_thrust,
    run_check,
    tracking_error_function,
    tracking_error_jacobian_function,
)
from formlearn_sym.errors import ExitCode
from formlearn_sym.lower.plant import plant_function, rotation
from formlearn_sym.lower.rbf import rbf_basis_direct
from formlearn_sym.network.assembly import build_network
from formlearn_sym.scenario import PRESETS, ScenarioWarning, load_preset
from formlearn_sym.upper.graph import Digraph
from formlearn_sym.upper.leader import leader_state

EPS = np.finfo(float).eps


@pytest.fixture(scope="module", params=PRESETS)
def preset(request):
    return load_preset(request.param)


@pytest.fixture(scope="module")
def report(preset):
    return run_check(preset)


# ----------------------------------------------------------------------------- helpers


def _replace_gains(sc, **kw):
    return dataclasses.replace(sc, gains=dataclasses.replace(sc.gains, **kw))


def _replace_A0(sc, A0):
    return dataclasses.replace(sc, leader=dataclasses.replace(sc.leader, A0=tuple(map(tuple, A0))))


def _simulate_observers(sc, t_end, dt, rtol=1e-12, atol=1e-14):
    """Leader + DA observers of all agents (no plant), from zero estimates, with CVODES."""
    N = sc.n_agents
    f = observer_network_function(sc)
    x = ca.SX.sym("x", 42 * N + 6)
    o = f(chi_hat=x[:6 * N], A_hat=x[6 * N:42 * N], chi0=x[42 * N:])
    ode = {"x": x, "ode": ca.vertcat(o["chi_hat_dot"], o["A_hat_dot"], o["chi0_dot"])}
    tg = np.arange(0.0, t_end + dt / 2, dt)
    integ = ca.integrator("observers", "cvodes", ode, 0.0, tg, {"reltol": rtol, "abstol": atol})
    x0 = np.zeros(42 * N + 6)
    x0[42 * N:] = sc.leader.chi0
    X = np.asarray(integ(x0=x0)["xf"]).T
    return tg, X[:, :6 * N].reshape(-1, N, 6), X[:, 42 * N:]


def _ideal_orbit(sc, t):
    """ν of a follower that tracks its reference exactly: ν = Jᵀ(ψ0) η̇0 (eq. 10 with z1 = 0)."""
    # exact χ0(t) = exp(A0 t) χ0(0) in closed form for A0 = [[0, I], [-w² I, 0]]
    A0 = np.asarray(sc.leader.A0)
    w = float(np.sqrt(-A0[3, 0]))
    assert_allclose(A0, np.block([[np.zeros((3, 3)), np.eye(3)], [-w**2 * np.eye(3), np.zeros((3, 3))]]))
    p0, v0 = np.asarray(sc.leader.chi0[:3]), np.asarray(sc.leader.chi0[3:])
    c, s = np.cos(w * t)[:, None], np.sin(w * t)[:, None]
    chi0 = np.hstack([p0 * c + v0 / w * s, -p0 * w * s + v0 * c])
    psi, ed = chi0[:, 2], chi0[:, 3:6]
    u = np.cos(psi) * ed[:, 0] + np.sin(psi) * ed[:, 1]
    v = -np.sin(psi) * ed[:, 0] + np.cos(psi) * ed[:, 1]
    nu = np.stack([u, v, ed[:, 2]], axis=1)
    return chi0, np.repeat(nu[:, None, :], sc.n_agents, axis=1)


def _args(**kw):
    parser = argparse.ArgumentParser()
    add_check_arguments(parser)
    argv = []
    for k, v in kw.items():
        flag = "--" + k.replace("_", "-")
        argv += [flag] if v is True else [flag, str(v)]
    return parser.parse_args(argv)


# ----------------------------------------------------------------------------- presets pass


class TestPresets:
    def test_every_condition_holds(self, report):
        # issue 15: the lower-layer check (new in `formlearn check`) finds that `paper`'s lower
        # layer grows at hundreds of 1/s on the reference orbit, far faster than the adaptation
        # law can respond, which is why that run diverges within 0.011 s; so paper no longer
        # passes. Only this assertion changed (it was `assert report.ok`).
        assert report.ok == (report.scenario != "paper"), report.format_text()
        assert report.assumption1.ok and report.assumption2.ok
        assert report.theorem1.ok and report.theorem2.ok
        assert report.assumption2.unreachable == ()

    def test_blocks_hurwitz_and_decay_rate(self, preset, report):
        t1 = report.theorem1
        graph = Digraph(preset.n_agents, preset.edges)
        # the presets' digraph is acyclic, so eig(H) are exactly the in-degrees: an independent
        # closed form; the block-triangular eigen-solver is exact to round-off (rtol 1e-12)
        min_re_H = min(graph.in_degree(i) for i in range(1, preset.n_agents + 1))
        b1, b2 = preset.gains.beta1, preset.gains.beta2
        assert t1.observer_max_real < 0 and t1.estimator_max_real < 0
        assert_allclose(t1.observer_max_real, -b1 * min_re_H, rtol=1e-12)
        assert_allclose(t1.estimator_max_real, -b2 * min_re_H, rtol=1e-12)
        assert_allclose(t1.decay_rate, min(b1, b2) * min_re_H, rtol=1e-12)
        assert_allclose(t1.whole_max_real, max(t1.observer_max_real, t1.estimator_max_real),
                        rtol=1e-12)

    def test_reports_its_own_time(self, preset):
        run_check(preset)  # warm-up: lazy SciPy imports
        clock = cpu_clock()
        rep = run_check(preset)
        # the report's clock is the one the caller sees; how fast it is lives in benchmarks/
        assert 0.0 < rep.elapsed_s
        assert clock.elapsed() < 60.0  # CPU seconds: a hang guard, not a speed target

    def test_text_and_json(self, report):
        text = report.format_text()
        # issue 15: the lower-layer check (new in `formlearn check`) finds that `paper`'s lower
        # layer grows at hundreds of 1/s on the reference orbit, far faster than the adaptation
        # law can respond, which is why that run diverges within 0.011 s; so paper no longer
        # passes. Only these two assertions changed (they expected a pass).
        paper = report.scenario == "paper"
        assert ("Result: 1 condition failed." if paper else "Result: every condition holds.") in text
        data = json.loads(json.dumps(report.to_dict()))
        assert data["ok"] is (not paper)
        for key in ("assumption1", "assumption2", "theorem1", "theorem2"):
            assert data[key]["ok"] is True
        assert data["assumption2"]["unreachable"] == []
        assert data["theorem1"]["observer_max_real"] == report.theorem1.observer_max_real
        assert data["theorem1"]["estimator_max_real"] == report.theorem1.estimator_max_real

    def test_assumption1_figures(self, preset, report):
        a1 = report.assumption1
        w = float(np.sqrt(-preset.leader.A0[3][0]))  # A0 = [[0, I], [-w² I, 0]]
        assert a1.semisimple
        assert [g.multiplicity for g in a1.eigenvalues] == [3, 3]
        assert list(a1.geometric_multiplicities) == [3, 3]
        # eigenvalues ±i w, computed on 2×2 blocks: round-off level (atol 1e-12)
        assert_allclose(sorted(g.value.imag for g in a1.eigenvalues), [-w, w], atol=1e-12)
        assert a1.max_abs_real <= a1.tolerance


# ----------------------------------------------------------------------------- Theorem 1


class TestTheorem1Jacobian:
    def _jacobian(self, sc):
        N = sc.n_agents
        out = observer_error_jacobian_function(sc)(
            chi_tilde=np.zeros(6 * N), A_tilde=np.zeros(36 * N), chi0=np.asarray(sc.leader.chi0))
        return {k: np.asarray(ca.DM(v)) for k, v in out.items()}

    def test_blocks_equal_closed_form_matrices(self, preset):
        J = self._jacobian(preset)
        N = preset.n_agents
        H = Digraph(N, preset.edges).H
        A0 = np.asarray(preset.leader.A0)
        b1, b2 = preset.gains.beta1, preset.gains.beta2
        # the entries are sums of products of exact small numbers: equal to 1e-14
        assert_allclose(J["J_chi_chi"], np.kron(np.eye(N), A0) - b1 * np.kron(H, np.eye(6)),
                        rtol=0, atol=1e-14)
        assert_allclose(J["J_A_A"], -b2 * np.kron(H, np.eye(36)), rtol=0, atol=1e-14)
        assert_allclose(J["J_A_chi"], 0.0, atol=0)
        # coupling Ã_b (1⊗χ0) of eq. (5): d(Â_i χ̂_i)/d vec Ã_i = χ0ᵀ ⊗ I6 per agent
        coupling = np.kron(np.eye(N), np.kron(np.asarray(preset.leader.chi0)[None, :], np.eye(6)))
        assert_allclose(J["J_chi_A"], coupling, rtol=0, atol=1e-14)

    def test_eigenvalues_agree_with_closed_form_to_round_off(self, preset):
        J = self._jacobian(preset)
        H = Digraph(preset.n_agents, preset.edges).H
        A0 = np.asarray(preset.leader.A0)
        b1, b2 = preset.gains.beta1, preset.gains.beta2
        closed_chi = (np.linalg.eigvals(A0)[None, :] - b1 * np.linalg.eigvals(H)[:, None]).ravel()
        closed_A = np.repeat(-b2 * np.linalg.eigvals(H), 36)
        scale = np.linalg.norm(J["J"], 2)
        # block-triangular form: every diagonal block is at most 6×6 and well conditioned, so
        # the eigenvalues are backward stable: |error| ~ n·ε·‖J‖ ≈ 1e-13; tolerance 100 n ε ‖J‖
        tol = 100 * J["J"].shape[0] * EPS * scale
        assert match_eigenvalues(block_eigvals(J["J_chi_chi"]), closed_chi) <= tol
        assert match_eigenvalues(block_eigvals(J["J_A_A"]), closed_A) <= tol
        assert match_eigenvalues(block_eigvals(J["J"]), np.concatenate([closed_chi, closed_A])) <= tol
        rep = run_check(preset)
        assert rep.theorem1.closed_form_discrepancy <= tol
        assert rep.theorem1.structure_residual <= 1e-14

    def test_cyclic_digraph(self):
        # add the cycles 5 -> 1 -> 3 -> 4 -> 5 and 4 -> 3: H is no longer triangular, a 5×5
        # strongly connected block with distinct eigenvalues (dense eig is accurate, atol 1e-12)
        sc = load_preset("scaled")
        sc = dataclasses.replace(sc, edges=sc.edges + ((5, 1, 1.0), (4, 3, 0.5)))
        rep = run_check(sc)
        H = Digraph(sc.n_agents, sc.edges).H
        min_re = np.linalg.eigvals(H).real.min()
        assert rep.ok and 0 < min_re < 1
        assert_allclose(rep.theorem1.observer_max_real, -sc.gains.beta1 * min_re, atol=1e-12)
        assert rep.theorem1.closed_form_discrepancy < 1e-12

    def test_dense_eigensolver_is_only_jordan_accurate(self, preset):
        # H has eigenvalue 1 with a Jordan block of size 3 (tree digraph), so a dense solver
        # perturbs the χ̃-block eigenvalues by ~(ε‖J‖)^(1/3) ≈ 4e-5; they still agree to 1e-3.
        # This is why the check uses block_eigvals.
        J = self._jacobian(preset)["J_chi_chi"]
        H = Digraph(preset.n_agents, preset.edges).H
        closed = (np.linalg.eigvals(np.asarray(preset.leader.A0))[None, :]
                  - preset.gains.beta1 * np.diag(H)[:, None]).ravel()
        assert match_eigenvalues(np.linalg.eigvals(J), closed) < 1e-3

    def test_same_jacobian_as_network_rhs(self, preset):
        # restrict the closed-loop network (oracle mode: no weight states) to the observer states
        # at χ̂ = χ0, Â = A0: it must be the same matrix (identical arithmetic: atol 1e-14)
        net = build_network(preset, mode="oracle")
        lay, N = net.layout, preset.n_agents
        idx = np.concatenate([np.r_[lay.field(i, "chi_hat")] for i in range(1, N + 1)]
                             + [np.r_[lay.field(i, "A_hat")] for i in range(1, N + 1)]).tolist()
        x = ca.MX.sym("x", lay.size)
        xdot = net.rhs(x, net.params())  # the scenario's numbers are parameters of the graph
        jac = ca.Function("jac_obs", [x], [ca.jacobian(xdot[idx], x)[:, idx]], ["x"], ["J"])
        x0 = net.initial_state()
        for i in range(1, N + 1):
            x0[lay.field(i, "chi_hat")] = preset.leader.chi0
            x0[lay.field(i, "A_hat")] = np.asarray(preset.leader.A0).ravel(order="F")
        assert_allclose(np.asarray(jac(x0)), self._jacobian(preset)["J"], rtol=0, atol=1e-14)

    def test_observer_error_of_a_run_decays_at_the_reported_rate(self, preset):
        rate = run_check(preset).theorem1.decay_rate
        t, chi_hat, chi0 = _simulate_observers(preset, t_end=10.0, dt=0.01)
        # fit log max_i|χ̃_i| from 1e-4 of its peak down to 1e-11·|χ0| (above the cancellation
        # floor of χ̂ − χ0 at rtol 1e-12). Jordan blocks of H (and the Ã→χ̃ coupling at the
        # same rate) add polynomial factors t^k, so the fitted slope is r − k/t: below r
        # (measured 4.53 scaled, 4.39 paper against 5) but within the 20 %.
        fitted = observer_decay_rate(t, chi_hat, chi0, upper=1e-4, lower=1e-11)
        assert fitted is not None
        assert fitted <= rate * 1.001
        assert_allclose(fitted, rate, rtol=0.20)


# ----------------------------------------------------------------------------- Theorem 2


class TestTheorem2:
    def test_gain_figures(self, preset, report):
        t2 = report.theorem2
        k1, k2 = preset.gains.K1[0][0], preset.gains.K2[0][0]
        assert t2.K1_spd and t2.K2_spd
        assert_allclose(t2.K2_minus_K1_min_eig, k2 - k1, rtol=1e-12)
        assert_allclose(t2.stated_margin, k2 - 2 * k1, rtol=1e-12)
        for a in t2.agents:
            assert a.M_spd and a.nominal_max_real < 0
            assert a.rho > 0

    def test_printed_condition_is_a_warning_on_paper(self):
        rep = run_check(load_preset("paper"))
        # issue 15: paper's only failure is now the lower-layer instability (was `assert rep.ok`:
        # the printed Theorem 2 condition is still a warning, not a failure)
        assert rep.theorem2.ok and [f.condition for f in rep.failures] == ["lower_layer.local_stability"]
        assert rep.theorem2.stated_margin == pytest.approx(-10.0)
        conds = [w.condition for w in rep.warnings]
        assert "theorem2.printed_condition" in conds
        msg = next(w.message for w in rep.warnings if w.condition == "theorem2.printed_condition")
        assert "50" in msg and "60" in msg
        assert run_check(load_preset("scaled")).warnings == ()

    def test_nominal_jacobian_matches_hand_formula(self, preset):
        a = preset.agents[2]
        M, K1, K2 = a.hydro.mass_matrix(), np.asarray(preset.gains.K1), np.asarray(preset.gains.K2)
        jac = tracking_error_jacobian_function()
        for psi in (0.0, 0.7, -2.0):
            J = np.asarray(jac(psi_d=psi, M=M, K1=K1, K2=K2)["J"])
            R = np.asarray(ca.DM(rotation(psi)))
            Minv = np.linalg.inv(M)
            ref = np.block([[-K1, R], [-Minv @ R.T, -Minv @ K2]])
            # symbolic 3×3 solve vs numpy inverse: round-off of a condition-~14 matrix
            assert_allclose(J, ref, rtol=0, atol=1e-12)

    def test_tracking_error_dynamics_are_the_implemented_closed_loop(self):
        # In oracle mode (ŴᵀS replaced by the true F: W̃ = 0, ε = 0) the time derivative of the
        # network's (z1, z2) along its own vector field must be eq. (18) at any state.
        sc = load_preset("scaled")
        net = build_network(sc, mode="oracle")
        x = ca.MX.sym("x", net.layout.size)
        p = net.params()  # the scenario's numbers are parameters of the graph
        outs = net.outputs(x, p)
        z1, z2 = outs[1], outs[2]
        zdot = ca.jtimes(ca.vertcat(z1, z2), x, net.rhs(x, p))
        f = ca.Function("zdot", [x], [z1, z2, zdot], ["x"], ["z1", "z2", "zdot"])
        rng = np.random.default_rng(3)
        x0 = net.initial_state() + 0.3 * rng.standard_normal(net.layout.size)
        Z1, Z2, ZD = (np.asarray(v) for v in f(x0))  # 3×N, 3×N, 6×N
        zdot_fun = tracking_error_function()
        lay = net.layout
        for k, a in enumerate(sc.agents):
            psi_d = x0[lay.field(a.id, "eta")][2] - Z1[2, k]
            r1, r2 = zdot_fun(Z1[:, k], Z2[:, k], psi_d, a.hydro.mass_matrix(),
                              np.asarray(sc.gains.K1), np.asarray(sc.gains.K2))
            # the same expression evaluated two ways (AD vs formula): round-off, atol 1e-9
            assert_allclose(ZD[:, k], np.concatenate([r1.full().ravel(), r2.full().ravel()]),
                            rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- negative tests


class TestNegative:
    def test_agent_4_hears_nobody(self, scaled):
        sc = dataclasses.replace(scaled, edges=tuple(e for e in scaled.edges if e[1] != 4))
        rep = run_check(sc)
        assert not rep.ok and not rep.assumption2.ok
        assert rep.assumption2.unreachable == (4,)
        assert rep.assumption2.no_in_neighbours == (4,)
        msg = next(f.message for f in rep.failures if f.condition == "assumption2.spanning_tree")
        assert "[4]" in msg and "agent 4 hears nobody" in msg
        assert not rep.theorem1.ok  # H singular: blocks not Hurwitz
        assert rep.to_dict()["assumption2"]["unreachable"] == [4]

    def test_beta1_zero(self, scaled):
        rep = run_check(_replace_gains(scaled, beta1=0.0))
        assert not rep.ok and not rep.theorem1.ok
        conds = {f.condition: f.message for f in rep.failures}
        assert "theorem1.beta1" in conds and "beta1" in conds["theorem1.beta1"]
        assert "theorem1.observer_block" in conds
        assert rep.theorem1.observer_max_real == pytest.approx(0.0, abs=1e-12)
        assert rep.theorem1.estimator_max_real < 0  # β2 still works
        assert rep.assumption1.ok and rep.assumption2.ok and rep.theorem2.ok

    def test_A0_with_positive_real_part(self, scaled):
        A0 = np.asarray(scaled.leader.A0) + 0.05 * np.eye(6)
        rep = run_check(_replace_A0(scaled, A0))
        assert not rep.ok and not rep.assumption1.ok
        msg = next(f.message for f in rep.failures if f.condition == "assumption1.imaginary_axis")
        assert "positive real part" in msg and "0.05" in msg
        assert rep.assumption1.max_abs_real == pytest.approx(0.05, rel=1e-12)
        assert rep.theorem1.ok  # 0.05 − β1·1 < 0: observers still converge

    def test_A0_jordan_block(self, scaled):
        # double integrator: eigenvalues 0 (on the axis) but not semisimple
        A0 = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), np.zeros((3, 3))]])
        sc = dataclasses.replace(scaled, leader=dataclasses.replace(
            scaled.leader, A0=tuple(map(tuple, A0)), period_s=10.0))
        rep = run_check(sc)
        assert not rep.assumption1.ok and not rep.assumption1.semisimple
        msg = next(f.message for f in rep.failures if f.condition == "assumption1.semisimple")
        assert "Jordan block of size 2" in msg

    def test_K1_not_positive_definite(self, scaled):
        rep = run_check(_replace_gains(scaled, K1=((0.5, 0, 0), (0, 0.5, 0), (0, 0, -0.5))))
        assert not rep.ok and not rep.theorem2.ok
        conds = {f.condition: f.message for f in rep.failures}
        assert "not positive definite" in conds["theorem2.K1"] and "-0.5" in conds["theorem2.K1"]
        assert "theorem2.nominal" in conds  # the ψ error channel grows at +0.48
        assert rep.assumption1.ok and rep.assumption2.ok and rep.theorem1.ok

    def test_K1_not_symmetric(self, scaled):
        rep = run_check(_replace_gains(scaled, K1=((0.5, 0.1, 0), (0, 0.5, 0), (0, 0, 0.5))))
        msg = next(f.message for f in rep.failures if f.condition == "theorem2.K1")
        assert "not symmetric" in msg

    def test_K2_below_K1_fails_the_proof_condition(self, scaled):
        rep = run_check(_replace_gains(scaled, K1=((60.0, 0, 0), (0, 60.0, 0), (0, 0, 60.0))))
        conds = [f.condition for f in rep.failures]
        assert "theorem2.K2_minus_K1" in conds
        assert rep.theorem2.K2_minus_K1_min_eig == pytest.approx(-10.0)

    def test_sigma_zero(self, scaled):
        rep = run_check(_replace_gains(scaled, sigma=0.0))
        assert [f.condition for f in rep.failures] == ["theorem2.sigma"]


# ----------------------------------------------------------------------------- helpers


def test_block_eigvals_equals_dense_on_random_matrices():
    rng = np.random.default_rng(0)
    for n in (1, 4, 9):
        M = rng.standard_normal((n, n)) * (rng.random((n, n)) < 0.4)
        # generic (non-defective) random matrices: both solvers backward stable, atol 1e-10
        assert match_eigenvalues(block_eigvals(M), np.linalg.eigvals(M)) < 1e-10


# ----------------------------------------------------------------------------- partial PE


class TestPartialPE:
    @pytest.fixture(scope="class")
    @classmethod
    def results_file(cls, tmp_path_factory):
        """A results.npz of the scaled preset: ideal follower orbit + a real observer run."""
        sc = load_preset("scaled")
        t, chi_hat, chi0 = _simulate_observers(sc, t_end=70.0, dt=0.1, rtol=1e-10, atol=1e-12)
        chi0_exact, nu = _ideal_orbit(sc, t)
        # the simulated leader is the exact one (CVODES at rtol 1e-10 over 70 s: 1e-6 m)
        assert_allclose(chi0, chi0_exact, rtol=0, atol=1e-6)
        path = tmp_path_factory.mktemp("run") / "results.npz"
        np.savez(path, time=t, nu=nu, chi_hat=chi_hat, chi0=chi0_exact,
                 eta=chi0_exact[:, None, 0:3] + np.asarray([a.offset for a in sc.agents])[None])
        return path

    def test_levels_reported_per_agent(self, results_file):
        sc = load_preset("scaled")
        rep = run_check(sc, results_path=results_file)
        pe = rep.partial_pe
        assert pe is not None and rep.ok
        assert [a.id for a in pe.agents] == [1, 2, 3, 4, 5]
        T = sc.leader.period
        assert_allclose(pe.window[1] - pe.window[0], T, atol=0.1)  # one sample spacing
        for a in pe.agents:
            assert a.n_neurons > 0
            assert 0 < a.lambda_min <= a.lambda_max
            assert a.resolvable
            # s_j ≤ 1, so λ_max ≤ trace Φ ≤ |ζ| T
            assert a.lambda_max <= a.n_neurons * T
        # the observer error of this run decays at about the Theorem 1 rate (20 %)
        assert_allclose(pe.observer_decay_rate, rep.theorem1.decay_rate, rtol=0.2)
        data = rep.to_dict()["partial_pe"]
        assert data["agents"][0]["lambda_min"] == pe.agents[0].lambda_min
        assert "Partial PE" in rep.format_text()

    def test_phase_grouped_layout(self, results_file, tmp_path):
        # the layout of formlearn_sym.run.pipeline: "<phase>/<array>", plus "<phase>/status"
        sc = load_preset("scaled")
        flat = dict(np.load(results_file))
        grouped = {f"learning/{k}": v for k, v in flat.items()}
        grouped["learning/status"] = np.array("ok")
        short = {k: v[-300:] for k, v in flat.items()}  # the last 30 s: less than a period
        grouped.update({f"experience/{k}": v for k, v in short.items()})
        grouped["experience/status"] = np.array("diverged")
        path = tmp_path / "results.npz"
        np.savez(path, **grouped)
        ref = run_check(sc, results_path=results_file).partial_pe
        pe = run_check(sc, results_path=path).partial_pe  # default phase: learning
        assert pe.source.endswith("[learning]") and pe.warnings == ()
        assert [a.lambda_min for a in pe.agents] == [a.lambda_min for a in ref.agents]
        pe = run_check(sc, results_path=path, phase="experience").partial_pe
        conds = {w.condition for w in pe.warnings}
        assert {"partial_pe.window", "partial_pe.status"} <= conds
        with pytest.raises(ResultsFileError, match="no phase 'oracle'"):
            run_check(sc, results_path=path, phase="oracle")

    def test_more_neurons_lower_excitation(self, results_file):
        # ζ(0.95) ⊂ ζ(0.9) ⊂ ζ(0.5): Φ of the smaller set is a principal submatrix, so by Cauchy
        # interlacing λ_min can only decrease as neurons are added (exact, up to round-off)
        sc = load_preset("scaled")
        data = load_results(results_file, sc)
        levels = [partial_pe(sc, data["time"], data["nu"], th).agents[0] for th in (0.95, 0.9, 0.5)]
        assert levels[0].n_neurons <= levels[1].n_neurons <= levels[2].n_neurons
        assert levels[1].lambda_min <= levels[0].lambda_min * (1 + 1e-9)
        assert levels[2].lambda_min <= levels[1].lambda_min * (1 + 1e-9) + 1e-12

    def test_short_run_warns(self):
        sc = load_preset("scaled")
        t = np.linspace(0, 10, 101)
        _, nu = _ideal_orbit(sc, t)
        pe = partial_pe(sc, t, nu)
        assert any(w.condition == "partial_pe.window" for w in pe.warnings)

    def test_bad_results_files(self, tmp_path):
        sc = load_preset("scaled")
        with pytest.raises(ResultsFileError, match="does not exist"):
            load_results(tmp_path / "missing.npz")
        np.savez(tmp_path / "nonu.npz", time=np.arange(3.0))
        with pytest.raises(ResultsFileError, match="'nu' is missing"):
            load_results(tmp_path / "nonu.npz")
        np.savez(tmp_path / "n3.npz", time=np.arange(3.0), nu=np.zeros((3, 3, 3)))
        with pytest.raises(ResultsFileError, match="3 agents"):
            load_results(tmp_path / "n3.npz", sc)
        (tmp_path / "junk.npz").write_text("not a zip")
        with pytest.raises(ResultsFileError, match="cannot read"):
            load_results(tmp_path / "junk.npz")


# ----------------------------------------------------------------------------- CLI semantics


class TestCommand:
    @pytest.mark.parametrize("name", PRESETS)
    def test_presets_exit_codes(self, name, capsys):
        # issue 15: `check --preset paper` must now fail (exit 1) naming the lower-layer
        # instability; the other presets still exit 0. Only the paper case changed.
        if name == "paper":
            assert check_command(_args(preset=name)) == ExitCode.FAILS
            assert "lower_layer.local_stability" in capsys.readouterr().out
            return
        assert check_command(_args(preset=name)) == 0
        assert "every condition holds" in capsys.readouterr().out

    def test_default_is_scaled_and_json(self, capsys):
        assert check_command(_args(json=True)) == 0
        data = json.loads(capsys.readouterr().out)
        assert data["scenario"] == "scaled" and data["ok"] is True
        for key in ("assumption1", "assumption2", "theorem1", "theorem2"):
            assert data[key]["ok"] is True
        assert data["assumption2"]["unreachable"] == []
        assert data["theorem1"]["observer_max_real"] < 0
        assert data["theorem1"]["estimator_max_real"] < 0
        assert data["failures"] == []

    def test_thrust_limits_of_the_scenario_are_checked(self, tmp_path, capsys):
        # scaled needs max |Y| = 134-163 N on its orbit (agent 4 the most, 162.7 N): a
        # scenario-wide 200 N passes, agent 4's own 150 N fails, naming agent 4 and sway
        preset = Path(formlearn_sym.__file__).parent / "presets" / "scaled.toml"
        text = preset.read_text(encoding="utf-8") + "\n[actuators]\ntau_max = [inf, 200.0, inf]\n"
        f = tmp_path / "limits.toml"
        f.write_text(text)
        assert check_command(_args(scenario=f)) == ExitCode.OK
        assert "margin to tau_max" in capsys.readouterr().out
        f.write_text(text.replace("id = 4\n", "id = 4\ntau_max = [inf, 150.0, inf]\n"))
        assert check_command(_args(scenario=f, json=True)) == ExitCode.FAILS
        out = json.loads(capsys.readouterr().out)
        (fail,) = [x for x in out["failures"] if x["condition"].startswith("thrust.")]
        assert fail["condition"] == "thrust.agent[4]"
        assert "agent 4, axis Y (sway force)" in fail["message"]
        th = {a["id"]: a for a in out["thrust"]["agents"]}
        assert th[4]["margin"][1] == pytest.approx(150.0 - th[4]["max_abs"][1], rel=1e-12)
        assert th[4]["margin"][1] < 0 < th[1]["margin"][1]

    def test_unstable_leader_file_exits_1(self, tmp_path, capsys):
        A0 = np.asarray(load_preset("scaled").leader.A0) + 0.05 * np.eye(6)
        rows = ",\n  ".join("[" + ", ".join(repr(float(v)) for v in r) + "]" for r in A0)
        f = tmp_path / "unstable.toml"
        f.write_text(f'preset = "scaled"\n[leader]\nchi0 = [0.0, 20.0, 0.0, 2.0, 0.0, 0.05]\n'
                     f'A0 = [\n  {rows}\n]\n')
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ScenarioWarning)
            assert check_command(_args(scenario=f, json=True)) == 1
        data = json.loads(capsys.readouterr().out)
        assert data["ok"] is False and data["assumption1"]["ok"] is False
        assert any("positive real part" in x["message"] for x in data["failures"])

    @pytest.mark.parametrize("body, fragment", [
        ('[graph]\nedges = [[0, 1], [1, 2], [1, 3], [4, 5], [2, 5]]\n', "agents [4] cannot be reached"),
        ('[gains]\nbeta1 = 0.0\n', "gains.beta1"),
        ('[gains]\nK1 = [0.5, 0.5, -0.5]\n', "gains.K1"),
        ('this is = = not toml', "not valid TOML"),
    ])
    def test_loader_rejections_exit_2(self, tmp_path, capsys, body, fragment):
        f = tmp_path / "bad.toml"
        f.write_text('preset = "scaled"\n' + body if "toml" not in fragment else body)
        assert check_command(_args(scenario=f)) == 2
        assert fragment in capsys.readouterr().err
        assert check_command(_args(scenario=f, json=True)) == 2
        out = capsys.readouterr()
        data = json.loads(out.out)
        assert data["ok"] is False and fragment in data["error"]["message"]

    def test_unknown_preset_and_missing_file_exit_2(self, tmp_path, capsys):
        assert check_command(_args(preset="scaledd")) == 2
        assert "did you mean 'scaled'" in capsys.readouterr().err
        assert check_command(_args(scenario=tmp_path / "nope.toml")) == 2
        assert check_command(_args(preset="scaled", results=tmp_path / "nope.npz")) == 2
        assert "does not exist" in capsys.readouterr().err

    def test_preset_and_scenario_are_exclusive(self):
        parser = argparse.ArgumentParser()
        add_check_arguments(parser)
        with pytest.raises(SystemExit):
            parser.parse_args(["--preset", "scaled", "--scenario", "x.toml"])


# ----------------------------------------------------------------------------- lower layer (issue 15)


def _one_agent(scaled, hydro, *, gains=None, A0=None, chi0=(0.0,) * 6, delta=("0", "0", "0")):
    """A one-agent scenario hearing the leader, at rest at its offset 0 unless told otherwise."""
    agent = dataclasses.replace(scaled.agents[0], hydro=hydro, delta=delta, eta0=(0.0, 0.0, 0.0),
                                nu0=(0.0, 0.0, 0.0), offset=(0.0, 0.0, 0.0))
    A0 = np.zeros((6, 6)) if A0 is None else A0
    leader = dataclasses.replace(scaled.leader, A0=tuple(map(tuple, A0)), chi0=tuple(chi0),
                                 period_s=10.0)
    return dataclasses.replace(scaled, agents=(agent,), edges=((0, 1, 1.0),), leader=leader,
                               gains=gains if gains is not None else scaled.gains)


def _linear_agent(scaled, X_u=-1.0, Gamma=30.0):
    """M = 2 I, D = diag(-X_u, 1, 1), no Coriolis at rest, K1 = I, K2 = 3 I."""
    from formlearn_sym.scenario import Hydrodynamics

    hydro = Hydrodynamics(m=2.0, I_z=2.0, X_u=X_u, Y_v=-1.0, N_r=-1.0)
    gains = dataclasses.replace(scaled.gains, K1=((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0)),
                                K2=((3.0, 0, 0), (0, 3.0, 0), (0, 0, 3.0)), Gamma=Gamma)
    return _one_agent(scaled, hydro, gains=gains)


class TestLowerLayer:
    def test_paper_names_the_instability(self, paper):
        rep = run_check(paper)
        ll = rep.lower_layer
        # figures of an independent model of the same equations, given to 3 digits (rtol 1 %):
        # -1.34 1/s at the initial state, +252 1/s at the start of the reference orbit
        assert_allclose(ll.initial_max_real, -1.34, rtol=1e-2)
        assert_allclose(max(a.reference_start_max_real for a in ll.agents), 252.0, rtol=1e-2)
        assert ll.reference_max_real >= 252.0 and not ll.ok
        (f,) = ll.failures
        assert f.condition == "lower_layer.local_stability"
        assert "LOCAL" in f.message and "grows e-fold in" in f.message
        assert all(a.growth_ratio > 10 for a in ll.agents)  # far beyond the margin, every agent
        text = rep.format_text()
        assert "[FAIL] Lower layer" in text and "Result: 1 condition failed." in text

    def test_scaled_passes_although_locally_unstable(self, scaled):
        ll = run_check(scaled).lower_layer
        # independent model: -0.5 1/s initially, +0.18 1/s at the start of the reference
        assert_allclose(ll.initial_max_real, -0.50, rtol=2e-2)
        assert_allclose(max(a.reference_start_max_real for a in ll.agents), 0.18, rtol=5e-2)
        assert ll.reference_max_real > 0 and ll.ok
        assert all(a.growth_ratio < 0.5 for a in ll.agents)

    def test_one_agent_linear_eigenvalues_by_hand(self, scaled):
        # per axis, z = (z1, z2) at psi = 0: [[-k1, 1], [(d k1 - 1)/m, -(k2 + d)/m]], whose
        # characteristic polynomial s^2 + (k1 + (k2 + d)/m) s + (k1 k2 + 1)/m is, for k1 = 1,
        # k2 = 3, m = 2, d = 1: s^2 + 3 s + 2 = (s + 1)(s + 2); the (eta, nu) Jacobian is similar
        sc = _linear_agent(scaled)
        f = lower_layer_function(sc)
        z = np.zeros((3, 1))
        J = np.asarray(f(eta=z, nu=z, eta_ref=z, eta_ref_dot=z, eta_ref_ddot=z)["J"])
        # a 6×6 eigenproblem with double roots but distinct axes: round-off (atol 1e-12)
        assert_allclose(np.sort(np.linalg.eigvals(J).real), [-2, -2, -2, -1, -1, -1], atol=1e-12)
        ll = check_lower_layer(sc)
        assert_allclose([ll.initial_max_real, ll.reference_max_real], [-1.0, -1.0], atol=1e-12)
        assert ll.ok

    @pytest.mark.parametrize("Gamma_times_S2, fails", [(0.5, True), (8.0, False)])
    def test_one_agent_unstable_surge_and_the_learning_rule(self, scaled, Gamma_times_S2, fails):
        # d = -9 in surge: s^2 - 2 s + 2, eigenvalues 1 ± i; the learning rate is
        # omega = sqrt(Gamma |S(0)|^2 / lambda_max(M)) with |S(0)|^2 from the textbook formula
        S2 = float(np.sum(rbf_basis_direct(scaled.lattice, np.zeros(3)) ** 2))
        sc = _linear_agent(scaled, X_u=9.0, Gamma=Gamma_times_S2 / S2)
        ll = check_lower_layer(sc)
        (a,) = ll.agents
        assert_allclose(a.reference_slowest.real, 1.0, atol=1e-12)
        assert_allclose(abs(a.reference_slowest.imag), 1.0, atol=1e-12)
        omega = np.sqrt(Gamma_times_S2 / 2.0)
        assert_allclose(a.learning_rate, omega, rtol=1e-12)
        assert_allclose(a.growth_ratio, 1.0 / omega, rtol=1e-12)
        assert (not ll.ok) is fails

    def test_straight_line_thrust_is_the_damping_force(self, scaled):
        # a constant-velocity straight line in x: nu_ref = (u0, 0, 0), nu_ref_dot = 0, so
        # tau_ref = F = D(nu) nu = (-(X_u + X_uu |u0|) u0, 0, 0) (C(nu) nu = 0 for v = r = 0)
        h = scaled.agents[0].hydro
        u0 = 1.5
        A0 = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), np.zeros((3, 3))]])
        sc = _one_agent(scaled, h, A0=A0, chi0=(0.0, 0.0, 0.0, u0, 0.0, 0.0))
        hand = np.array([-(h.X_u + h.X_uu * u0) * u0, 0.0, 0.0])
        th = reference_thrust(sc)
        (a,) = th.agents
        # exact arithmetic on the same few numbers: round-off (atol 1e-12)
        assert_allclose(a.max_abs, np.abs(hand), atol=1e-12)
        assert_allclose(a.rms, np.abs(hand), atol=1e-12)
        assert th.ok and a.margin is None
        lim = reference_thrust(sc, tau_max=[hand[0] - 0.25, 1.0, 1.0])
        assert not lim.ok and lim.agents[0].margin[0] == pytest.approx(-0.25)
        assert "thrust.agent[1]" in lim.failures[0].condition
        assert reference_thrust(sc, tau_max=[hand[0] + 0.25, 1.0, 1.0]).ok

    def test_reference_thrust_holds_the_orbit(self, scaled):
        # the plant (1) driven by tau_ref on the reference accelerates exactly as the reference:
        # nu_ref = J(psi)^T eta0_dot, nu_ref_dot = r dJ^T/dpsi eta0_dot + J^T eta0_ddot (by hand)
        from formlearn_sym.network.kernels import kernel_functions
        kern = kernel_functions(scaled)
        ref_fun = reference_state_function(scaled, kern)
        low = lower_layer_function(scaled, kern, jacobian=False)
        A0 = np.asarray(scaled.leader.A0)
        for t in (0.0, 7.0, 40.0):
            c = leader_state(A0, np.asarray(scaled.leader.chi0), [t])[0]
            eta, nu, r, rd, rdd = (np.asarray(v) for v in ref_fun(c))
            out = low(eta=eta, nu=nu, eta_ref=r, eta_ref_dot=rd, eta_ref_ddot=rdd)
            tau = np.asarray(out["tau"]) + np.asarray(out["F"])
            for k, a in enumerate(scaled.agents):
                psi = eta[2, k]
                R = np.asarray(ca.DM(rotation(psi)))
                dR = np.array([[-np.sin(psi), -np.cos(psi), 0], [np.cos(psi), -np.sin(psi), 0],
                               [0, 0, 0]])
                ed, edd = (A0 @ c)[:3], (A0 @ A0 @ c)[:3]
                assert_allclose(nu[:, k], R.T @ ed, atol=1e-14)
                nu_dot = plant_function(a)(eta[:, k], nu[:, k], tau[:, k])[1]  # the agent's numbers
                # tau_ref is O(100) N, M^-1 of it cancels F to round-off: atol 1e-10
                assert_allclose(np.asarray(nu_dot).ravel(), ed[2] * dR.T @ ed + R.T @ edd,
                                atol=1e-10)

    def test_report_names_the_kinds(self, paper):
        rep = run_check(paper)
        data = json.loads(json.dumps(rep.to_dict()))
        assert data["theorem1"]["kind"] == "sufficient"
        assert data["lower_layer"]["kind"] == "local" and data["thrust"]["kind"] == "necessary"
        assert data["lower_layer"]["ok"] is False and data["thrust"]["ok"] is True
        assert data["lower_layer"]["reference_max_real"] == rep.lower_layer.reference_max_real
        assert len(data["thrust"]["agents"][0]["max_abs"]) == 3
        text = rep.format_text()
        for word in ("SUFFICIENT", "NECESSARY", "LOCAL", "e-fold"):
            assert word in text

    def test_diverged_run_is_compared_with_the_growth_rate(self, paper, tmp_path):
        # a run that stopped at 0.011 s: the report counts the e-folding times it lasted
        t = np.linspace(0.0, 0.011, 12)
        path = tmp_path / "results.npz"
        np.savez(path, **{"learning/time": t, "learning/nu": np.zeros((12, 5, 3)),
                          "learning/status": np.array("diverged")})
        rep = run_check(paper, results_path=path)
        n = 0.011 * rep.lower_layer.reference_max_real
        assert f"= {n:.3g} e-folding times" in rep.format_text()


# ----------------------------------------------------------------------------- bad input (issue 12)


def _bad_results(tmp_path, name, **arrays):
    path = tmp_path / f"{name}.npz"
    np.savez(path, **arrays)
    return path


_T5 = np.arange(5.0)
_NU = np.zeros((5, 5, 3))


@pytest.mark.parametrize("name, arrays, fragment", [
    ("str_time", dict(time=np.array(["a", "b"]), nu=np.zeros((2, 5, 3))), "'time' must hold real"),
    ("str_nu", dict(time=_T5, nu=np.full((5, 5, 3), "a")), "'nu' must hold real"),
    ("str_chi_hat", dict(time=_T5, nu=_NU, chi_hat=np.full((5, 5, 6), "a"), chi0=np.zeros((5, 6))),
     "'chi_hat' must hold real"),
    ("complex_time", dict(time=_T5 + 0j, nu=_NU), "'time' must hold real"),
    ("bool_nu", dict(time=_T5, nu=np.zeros((5, 5, 3), bool)), "'nu' must hold real"),
    ("nan_time", dict(time=np.array([0, 1, np.nan, 3, 4.0]), nu=_NU), "time must be finite"),
    ("inf_time", dict(time=np.array([0, 1, 2, 3, np.inf]), nu=_NU), "time must be finite"),
    ("0d", dict(time=np.array(3.0), nu=np.array(1.0)), "expected time (n,)"),
    ("wrong_nu", dict(time=_T5, nu=np.zeros((5, 5, 2))), "expected time (n,)"),
    ("0d_chi_hat", dict(time=_T5, nu=_NU, chi_hat=np.array(1.0), chi0=np.zeros((5, 6))),
     "expected chi_hat"),
    ("str_status", dict(time=_T5, nu=_NU, status=np.zeros(3)), "'status' must be one string"),
    ("pickled", dict(time=_T5, nu=np.array([object()] * 75).reshape(5, 5, 3)), "cannot read array 'nu'"),
])
def test_bad_results_exit_2_in_one_line(tmp_path, capsys, name, arrays, fragment):
    path = _bad_results(tmp_path, name, **arrays)
    assert check_command(_args(results=path)) == ExitCode.BAD_INPUT
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_results_reads_only_the_needed_arrays(tmp_path):
    # an unrelated member that cannot be read without pickle (or is huge) is never loaded
    path = _bad_results(tmp_path, "extra", time=_T5, nu=_NU,
                        junk=np.array([object()], dtype=object))
    data = load_results(path)
    assert set(data) == {"time", "nu", "phase"}


def test_results_size_cap(tmp_path, monkeypatch):
    import formlearn_sym.check.excitation as pp

    path = _bad_results(tmp_path, "big", time=_T5, nu=_NU)
    monkeypatch.setattr(pp, "MAX_MEMBER_BYTES", 500)  # time: 168 bytes with its header, nu 728
    with pytest.raises(ResultsFileError, match="'nu' holds 728 bytes, more than the limit of 500 bytes"):
        load_results(path)


@pytest.mark.parametrize("field, value", [("A0", "1e300"), ("chi0", "1e300")])
def test_huge_leader_exits_2_in_one_line(tmp_path, capsys, field, value):
    sc = load_preset("scaled")
    A0 = [list(map(float, r)) for r in sc.leader.A0]
    chi0 = list(map(float, sc.leader.chi0))
    if field == "A0":
        A0[0][3] = value
    else:
        chi0[1] = value
    rows = ",\n  ".join("[" + ", ".join(str(v) for v in r) + "]" for r in A0)
    f = tmp_path / "huge.toml"
    f.write_text(f'preset = "scaled"\n[leader]\nchi0 = [{", ".join(str(v) for v in chi0)}]\n'
                 f'A0 = [\n  {rows}\n]\n')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        code = check_command(_args(scenario=f))
    err = capsys.readouterr().err
    assert code == ExitCode.BAD_INPUT, err
    assert f"leader.{field}" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- report and helpers


def test_report_serialiser():
    from formlearn_sym.check import EigenGroup, to_data

    assert to_data(EigenGroup(1 - 2j, 3)) == {"value": [1.0, -2.0], "multiplicity": 3}
    assert to_data(EigenGroup(0j, 1, 1))["geometric_multiplicity"] == 1
    assert to_data({"a": (np.float64(1.5), np.arange(2))}) == {"a": [1.5, [0, 1]]}
    rep = run_check(load_preset("scaled"))
    eig = rep.to_dict()["assumption1"]["eigenvalues"][0]
    assert set(eig) == {"value", "multiplicity", "geometric_multiplicity"}
    assert list(rep.assumption1.geometric_multiplicities) == [3, 3]


@pytest.mark.parametrize("K, ok, symmetric", [
    (np.diag([1.0, 2.0, 3.0]), True, True),
    (np.array([[1.0, 2.0], [2.0, 1.0]]), False, True),  # eigenvalues 3 and -1
    (np.array([[1.0, 0.1], [0.0, 1.0]]), False, False),
    (np.array([[np.inf, 0.0], [0.0, 1.0]]), False, False),
])
def test_is_spd(K, ok, symmetric):
    from formlearn_sym.linalg import is_spd

    t = is_spd(K)
    assert bool(t) is ok and t.ok is ok and t.symmetric is symmetric
    if ok:
        assert_allclose(t.eigenvalues, [1, 2, 3], rtol=1e-15)


@pytest.mark.parametrize("tau_max, match", [([1.0, 2.0], "shape"), ([1.0, 0.0, 1.0], "positive")])
def test_tau_max_is_validated(scaled, tau_max, match):
    with pytest.raises(ValueError, match=match):
        reference_thrust(scaled, tau_max=tau_max)


def test_json_is_standard_with_infinite_margins(tmp_path, capsys):
    """An axis without a limit has an infinite margin: the JSON says null, not Infinity."""
    import json

    from formlearn_sym.check import main as check_main

    p = tmp_path / "limits.toml"
    p.write_text('preset = "scaled"\n[actuators]\ntau_max = [200.0, inf, 30.0]\n')
    check_main(["--scenario", str(p), "--json"])
    text = capsys.readouterr().out
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
