"""The anti-windup system in the firmware step, and the SIL with rate-limited thrusters.

With ``actuators.anti_windup`` the learning step carries ξ = [ξ1; ξ2] (input ``xi``, output
``xi_next``) and trains (17) on z2 − ξ2; with ``actuators.rate_max`` it also reads the
delivered thrust (``tau_applied``), and the SIL's plants carry the actuator lag.
"""

from __future__ import annotations

import shutil

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from formlearn_sym.export.firmware import anti_windup_step, firmware_step_function, n_slots
from formlearn_sym.lower.rbf import rbf_function

TAU_MAX = [20.0, 100.0, 12.0]
RATE = {"actuators.rate_max": [200.0, 1000.0, 120.0], "actuators.time_constant_s": 0.05}


def _aw_matrix(M, K1, K2, psi):
    """[ξ̇1; ξ̇2] = A ξ + B Δτ, written out by hand from ξ̇1 = −K1 ξ1 + J ξ2,
    ξ̇2 = M⁻¹(−Jᵀ ξ1 − K2 ξ2 + Δτ)."""
    c, s = np.cos(psi), np.sin(psi)
    J = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    Mi = np.linalg.inv(M)
    A = np.block([[-K1, J], [-Mi @ J.T, -Mi @ K2]])
    B = np.vstack([np.zeros((3, 3)), Mi])
    return A, B


@pytest.mark.parametrize("h", [0.001, 0.01, 0.02])
@pytest.mark.parametrize("psi", [0.0, 0.7, -2.5])
def test_anti_windup_step_is_rk4_of_the_linear_system(scaled, h, psi):
    a, g = scaled.agents[2], scaled.gains
    M = np.asarray(a.hydro.mass_matrix(), float)
    A, B = _aw_matrix(M, np.asarray(g.K1, float), np.asarray(g.K2, float), psi)
    rng = np.random.default_rng(3)
    xi, dtau = rng.normal(size=6), rng.normal(scale=5.0, size=3)
    hs, ps, xs, ds = ca.MX.sym("h"), ca.MX.sym("psi"), ca.MX.sym("xi", 6), ca.MX.sym("d", 3)
    f = ca.Function("f", [hs, ps, xs, ds], [anti_windup_step(M, g.K1, g.K2, ps, xs, ds, hs)])
    got = np.asarray(f(h, psi, xi, dtau)).ravel()
    # RK4 on x' = Ax + b with b constant is the degree-4 Taylor polynomial of the exact flow
    hA = h * A
    P = np.eye(6) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    Q = h * (np.eye(6) + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24)
    want = P @ xi + Q @ (B @ dtau)
    # the same polynomial evaluated in another order: round-off of O(|x|) values
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    # and close to the exact flow: the local error is O((h|λ|)^5)
    E = expm(np.block([[A, (B @ dtau)[:, None]], [np.zeros((1, 7))]]) * h)
    exact = E[:6, :6] @ xi + E[:6, 6]
    lam = np.abs(np.linalg.eigvals(A)).max()
    assert np.abs(got - exact).max() <= 0.05 * (h * lam) ** 5 * np.abs(exact).max() + 1e-14


@pytest.mark.parametrize("updates, extra_in, extra_out", [
    ({}, [], []),
    ({"actuators.tau_max": TAU_MAX}, [], []),
    ({"actuators.tau_max": TAU_MAX, "actuators.anti_windup": True}, ["xi"], ["xi_next"]),
    ({"actuators.tau_max": TAU_MAX, "actuators.anti_windup": True, **RATE},
     ["xi", "tau_applied"], ["xi_next"]),
])
@pytest.mark.parametrize("mode", ["learning", "experience"])
def test_step_signature_gains_the_anti_windup_state_last(scaled, updates, extra_in, extra_out,
                                                         mode):
    sc = scaled.with_updates(updates)
    W_bar = np.zeros((sc.lattice.size, 3)) if mode == "experience" else None
    f = firmware_step_function(sc, 1, mode, W_bar=W_bar)
    base_in = ["h", "nbr_msgs", "nbr_weights", "eta", "nu", "chi_hat", "A_hat"]
    base_out = ["tau", "chi_hat_next", "A_hat_next"]
    if mode == "learning":
        base_in, base_out = base_in + ["W"], base_out + ["W_next"]
    else:  # no adaptation in (27): nothing to protect from windup
        extra_in, extra_out = [], []
    assert f.name_in() == base_in + extra_in
    assert f.name_out() == base_out + ["msg", "z1"] + extra_out


@pytest.fixture(scope="module")
def aw_scenario(scaled):
    return scaled.with_updates({"actuators.tau_max": TAU_MAX, "actuators.anti_windup": True})


def _step_inputs(sc, rng):
    K = n_slots(sc)
    chi = np.array([5.0, -3.0, 0.4, 0.8, 0.2, 0.05])
    msgs = np.tile(np.r_[chi, np.eye(6).ravel(), np.zeros(6)][:, None], (1, K))
    return {"h": 0.01, "nbr_msgs": msgs, "nbr_weights": np.r_[1.0, np.zeros(K - 1)],
            "eta": chi[0:3] + rng.normal(scale=0.3, size=3), "nu": rng.normal(scale=0.5, size=3),
            "chi_hat": chi, "A_hat": np.eye(6),
            "W": rng.normal(scale=0.1, size=(sc.lattice.size, 3))}


def test_windup_state_shifts_the_weight_update_by_the_law(scaled, aw_scenario):
    """(17) trains on z2 − ξ2: over one exact step Ŵ⁺ = φŴ − ((1−φ)/σ) S (z2 − ξ2)ᵀ, so
    Ŵ⁺(ξ) − Ŵ⁺(0) = ((1−φ)/σ) S ξ2ᵀ, by hand; ξ = 0 unclamped gives the plain step."""
    rng = np.random.default_rng(7)
    ins = _step_inputs(aw_scenario, rng)
    f_aw = firmware_step_function(aw_scenario, 1, "learning")
    f_plain = firmware_step_function(scaled, 1, "learning")
    xi = np.r_[0.1, -0.2, 0.03, 0.5, -0.4, 0.2]
    out0 = f_aw(**ins, xi=np.zeros(6))
    out1 = f_aw(**ins, xi=xi)
    g = scaled.gains
    gs = g.Gamma * g.sigma * ins["h"]
    S = np.asarray(rbf_function(scaled.lattice)(ins["nu"])).ravel()
    want = (-np.expm1(-gs) / g.sigma) * np.outer(S, xi[3:6])
    dW = np.asarray(out1["W_next"]) - np.asarray(out0["W_next"])
    # a difference of two O(|W|) results: round-off of |W| ≈ 0.3
    np.testing.assert_allclose(dW, want, rtol=0, atol=1e-13)
    # limits that never bind: Δτ = 0, ξ stays 0 and the step is the paper's, bit for bit
    loose = firmware_step_function(scaled.with_updates({"actuators.tau_max": [1e9] * 3,
                                                        "actuators.anti_windup": True}),
                                   1, "learning")(**ins, xi=np.zeros(6))
    np.testing.assert_array_equal(np.asarray(loose["W_next"]), np.asarray(f_plain(**ins)["W_next"]))
    np.testing.assert_array_equal(np.asarray(loose["xi_next"]).ravel(), np.zeros(6))


def test_clamped_command_drives_the_windup_state(aw_scenario):
    """A command far beyond τ_max: Δτ = sat(τ) − τ ≠ 0 enters ξ̇2 = M⁻¹(Δτ − …), so after one
    step from ξ = 0, ξ2 ≈ h M⁻¹ Δτ (first order in h, K2 and the coupling second order)."""
    rng = np.random.default_rng(11)
    ins = _step_inputs(aw_scenario, rng)
    ins["eta"] = ins["chi_hat"][0:3] + np.array([40.0, -30.0, 0.0])  # a huge z1: τ clamps
    f = firmware_step_function(aw_scenario, 1, "learning")
    out = f(**ins, xi=np.zeros(6))
    tau = np.asarray(out["tau"]).ravel()
    assert np.any(np.isclose(np.abs(tau), TAU_MAX, rtol=0, atol=1e-12))
    core = firmware_step_function(aw_scenario.with_updates({"actuators.tau_max": [1e12] * 3}),
                                  1, "learning")
    tau_cmd = np.asarray(core(**ins, xi=np.zeros(6))["tau"]).ravel()  # the unclamped command
    a = aw_scenario.agents[[x.id for x in aw_scenario.agents].index(1)]
    xi2 = np.asarray(out["xi_next"]).ravel()[3:6]
    lead = ins["h"] * np.linalg.solve(np.asarray(a.hydro.mass_matrix(), float), tau - tau_cmd)
    # the neglected terms are O(h·K2/m) ≈ 0.5 of the leading one at worst (yaw: K2/m ≈ 50):
    # the sign and the order of magnitude are what a missing Δτ would get wrong
    assert np.all(np.sign(xi2[np.abs(lead) > 1e-9]) == np.sign(lead[np.abs(lead) > 1e-9]))
    np.testing.assert_allclose(xi2, lead, rtol=0.6, atol=1e-12)


# the C SIL: two resolutions per case against the continuous network (~60 s per case)
@pytest.mark.slow
@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")
@pytest.mark.parametrize("case, bound", [("clamp", 0.01), ("rate", 0.025)])
def test_sil_with_anti_windup_tracks_continuous(tmp_path, scaled, case, bound):
    """Measured (10 s from the converged formation, committed W̄): clamp 2.9 mm at 10 ms and
    1.4 mm at 5 ms; rate-limited thrusters (T_a = 50 ms) 13.8 mm and 6.4 mm; without the
    anti-windup system the continuous run ends 0.10 m away (rate case), far beyond the SIL
    error, so the test sees the ξ states."""
    from formlearn_sym.export.build import build_shared
    from formlearn_sym.export.codegen import generate
    from formlearn_sym.learning.knowledge import load_knowledge
    from formlearn_sym.export.sil import (FirmwareLibrary, continuous_reference,
                                          on_orbit_initial, run_sil)
    from test_export_sil import WEIGHTS, _max_diff

    upd = {"actuators.tau_max": TAU_MAX, "actuators.anti_windup": True}
    if case == "rate":
        upd.update(RATE)
    sc = scaled.with_updates(upd)
    generate(sc, tmp_path, source={"preset": "scaled"})
    lib = FirmwareLibrary(build_shared(tmp_path, ["fl_firmware"]), "double")
    init = on_orbit_initial(sc, load_knowledge(WEIGHTS, scaled))
    T = 10.0
    grid = np.arange(0.0, T + 1e-9, 0.1)
    ref = continuous_reference(sc, grid, "learning", initial=init)
    r10 = run_sil(sc, lib, 0.01, T, "learning", initial=init)
    assert np.isclose(np.abs(r10.tau), TAU_MAX, rtol=0, atol=1e-9)[:, :, 1].mean() > 0.1
    d10 = _max_diff(r10, ref)
    d5 = _max_diff(run_sil(sc, lib, 0.005, T, "learning", initial=init), ref)
    assert d5 < 0.65 * d10, (d10, d5)  # first order in h
    assert d10 < bound, d10
    if case == "rate":
        plain = continuous_reference(sc.with_updates({"actuators.anti_windup": False}), grid,
                                     "learning", initial=init)
        assert np.abs(plain["eta"] - ref["eta"]).max() > 3 * d10
