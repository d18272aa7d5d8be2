"""Each block of the scheme against hand-computed values at random points."""

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from formlearn_sym.lower import (
    adaptation_function,
    controller_core_function,
    controller_function,
    plant_function,
    rbf_basis_direct,
    rbf_function,
    unknown_dynamics_function,
)
from formlearn_sym.upper import leader_message, observer_function

import handcalc as hc

# Same double-precision formulas evaluated in a different order: agreement to a few
# ulps of the largest term is expected; 1e-12 relative leaves room for that and for
# libm differences, and is far below any modelling effect.
RTOL = 1e-12

rng = np.random.default_rng(20261213)


def _rand_state():
    eta = rng.uniform([-30, -30, -np.pi], [30, 30, np.pi])
    nu = rng.uniform([-3, -3, -0.5], [3, 3, 0.5])
    return eta, nu


@pytest.mark.parametrize("agent_id", [1, 2, 3, 4, 5])
def test_plant_matches_hand_computation(scaled, agent_id):
    agent = scaled.agents[agent_id - 1]
    f = plant_function(agent)
    Ff = unknown_dynamics_function(agent)
    for _ in range(25):
        eta, nu = _rand_state()
        tau = rng.normal(0, 20, 3)
        ed, nd = f(eta=eta, nu=nu, tau=tau).values()
        ed_ref, nd_ref = hc.plant(agent, eta, nu, tau)
        assert_allclose(np.asarray(ed).ravel(), ed_ref, rtol=RTOL, atol=1e-13)
        assert_allclose(np.asarray(nd).ravel(), nd_ref, rtol=RTOL, atol=1e-12)
        assert_allclose(np.asarray(Ff(eta, nu)).ravel(), hc.F(agent, nu), rtol=RTOL, atol=1e-12)


def test_functions_have_named_io(scaled):
    f = plant_function(scaled.agents[0])
    assert f.name_in() == ["eta", "nu", "tau"] and f.name_out() == ["eta_dot", "nu_dot"]
    g = controller_function(scaled.lattice)
    assert g.name_out()[0] == "tau" and "W" in g.name_in()
    o = observer_function(5.0, 5.0)
    assert o.name_out() == ["chi_hat_dot", "A_hat_dot", "chi_hat_ddot", "msg"]


@pytest.mark.parametrize("preset", ["scaled", "paper"])
def test_rbf_separable_equals_direct(request, preset):
    lat = request.getfixturevalue(preset).lattice
    f = rbf_function(lat)
    half = (np.asarray(lat.upper) - np.asarray(lat.lower)) / 2
    for _ in range(20):
        Z = rng.uniform(-1.2, 1.2, 3) * half
        S = np.asarray(f(Z)).ravel()
        # separable product vs one exp per neuron: products of 3 rounded exps vs one
        # rounded exp of a sum, equal to ~1e-15 absolute (values are <= 1)
        assert_allclose(S, rbf_basis_direct(lat, Z), rtol=0, atol=1e-14)
        assert_allclose(S, hc.rbf(lat, Z), rtol=0, atol=1e-14)


def _rand_controller_args(scaled, agent):
    eta, nu = _rand_state()
    ref = eta + rng.normal(0, 2, 3)
    ref_dot = rng.normal(0, 2, 3)
    ref_ddot = rng.normal(0, 0.5, 3)
    d = np.asarray(agent.offset)
    W = rng.normal(0, 1, (scaled.lattice.size, 3))
    M = agent.hydro.mass_matrix()
    K1 = np.diag(rng.uniform(0.2, 2, 3))
    K2 = np.diag(rng.uniform(10, 60, 3))
    return dict(eta=eta, nu=nu, eta_ref=ref, eta_ref_dot=ref_dot, eta_ref_ddot=ref_ddot,
                offset=d, W=W, M=M, K1=K1, K2=K2)


@pytest.mark.parametrize("agent_id", [1, 3, 5])
def test_controller_matches_hand_computation(scaled, agent_id):
    agent = scaled.agents[agent_id - 1]
    f = controller_function(scaled.lattice)
    for _ in range(20):
        a = _rand_controller_args(scaled, agent)
        out = f(**a)
        S = hc.rbf(scaled.lattice, a["nu"])
        ref = hc.controller(a["eta"], a["nu"], a["eta_ref"], a["eta_ref_dot"], a["eta_ref_ddot"],
                            a["offset"], a["W"], S, a["M"], a["K1"], a["K2"])
        for name, val in zip(("tau", "z1", "z2", "alpha", "alpha_dot"), ref):
            assert_allclose(np.asarray(out[name]).ravel(), val, rtol=RTOL, atol=1e-11, err_msg=name)
        assert_allclose(np.asarray(out["S"]).ravel(), S, rtol=0, atol=1e-14)


def test_alpha_dot_formula_equals_ad(scaled):
    """Eq. (13) typed by hand vs forward-mode AD of α along the vector field."""
    f_formula = controller_function(scaled.lattice, alpha_dot="formula")
    f_ad = controller_function(scaled.lattice, alpha_dot="ad")
    worst = 0.0
    for _ in range(100):
        a = _rand_controller_args(scaled, scaled.agents[0])
        x = np.asarray(f_formula(**a)["alpha_dot"]).ravel()
        y = np.asarray(f_ad(**a)["alpha_dot"]).ravel()
        worst = max(worst, np.abs(x - y).max() / max(1.0, np.abs(x).max()))
    # the same quantity by two exact routes: round-off only
    assert worst < 1e-13


def test_alpha_dot_is_time_derivative_of_alpha(scaled):
    """Finite-difference check of (13) along an actual motion, independent of both routes."""
    f = controller_function(scaled.lattice)
    a = _rand_controller_args(scaled, scaled.agents[1])
    h = 1e-6
    def alpha_at(t):
        b = dict(a)
        b["eta"] = a["eta"] + t * hc.J(a["eta"][2]) @ a["nu"]
        b["eta_ref"] = a["eta_ref"] + t * a["eta_ref_dot"]
        b["eta_ref_dot"] = a["eta_ref_dot"] + t * a["eta_ref_ddot"]
        return np.asarray(f(**b)["alpha"]).ravel()
    fd = (alpha_at(h) - alpha_at(-h)) / (2 * h)
    # central difference: O(h^2) truncation plus O(eps/h) round-off ~ 1e-9
    assert_allclose(fd, np.asarray(f(**a)["alpha_dot"]).ravel(), rtol=1e-6, atol=1e-7)


def test_controller_core_equals_full_controller(scaled):
    full = controller_function(scaled.lattice)
    core = controller_core_function()
    a = _rand_controller_args(scaled, scaled.agents[2])
    out = full(**a)
    b = {k: v for k, v in a.items() if k != "W"}
    b["WS"] = np.asarray(out["WS"]).ravel()
    assert_allclose(np.asarray(core(**b)["tau"]).ravel(), np.asarray(out["tau"]).ravel(), rtol=RTOL)


def test_constants_are_baked(scaled):
    agent = scaled.agents[3]
    consts = {"M": agent.hydro.mass_matrix(), "K1": np.eye(3), "K2": 50 * np.eye(3),
              "offset": np.asarray(agent.offset)}
    f = controller_function(scaled.lattice, constants=consts)
    assert set(f.name_in()) == {"eta", "nu", "eta_ref", "eta_ref_dot", "eta_ref_ddot", "W"}
    with pytest.raises(ValueError, match="unknown"):
        controller_function(scaled.lattice, constants={"bogus": 1})


def test_adaptation_law(scaled):
    nn = scaled.lattice.size
    f = adaptation_function(nn)
    S, z2, W = rng.uniform(0, 1, nn), rng.normal(0, 1, 3), rng.normal(0, 1, (nn, 3))
    Gamma, sigma = 10.0, 1e-4
    ref = -Gamma * (np.outer(S, z2) + sigma * W)
    assert_allclose(np.asarray(f(S=S, z2=z2, W=W, Gamma=Gamma, sigma=sigma)["W_dot"]), ref, rtol=RTOL)


def test_observer_matches_hand_computation():
    beta1, beta2 = 5.0, 3.0
    f = observer_function(beta1, beta2)
    for _ in range(20):
        chi, A = rng.normal(0, 1, 6), rng.normal(0, 1, (6, 6))
        nbrs = [(rng.uniform(0.5, 2), rng.normal(0, 1, 6), rng.normal(0, 1, (6, 6)), rng.normal(0, 1, 6))
                for _ in range(2)]
        msg_sum = sum(a * np.concatenate([c, Aj.ravel(order="F"), cd]) for a, c, Aj, cd in nbrs)
        deg = sum(a for a, *_ in nbrs)
        out = f(chi_hat=chi, A_hat=A, nbr_sum=msg_sum, deg=deg)
        cd, Ad, cdd = hc.observer(chi, A, nbrs, beta1, beta2)
        assert_allclose(np.asarray(out["chi_hat_dot"]).ravel(), cd, rtol=RTOL, atol=1e-13)
        assert_allclose(np.asarray(out["A_hat_dot"]), Ad, rtol=RTOL, atol=1e-13)
        assert_allclose(np.asarray(out["chi_hat_ddot"]).ravel(), cdd, rtol=RTOL, atol=1e-12)
        msg = np.asarray(out["msg"]).ravel()
        assert_allclose(msg, np.concatenate([chi, A.ravel(order="F"), cd]), rtol=RTOL, atol=1e-13)


def test_message_is_estimate_only():
    """Remark 5: the broadcast depends on the observer state and received messages only."""
    f = observer_function(5.0, 5.0)
    chi, A = ca.SX.sym("chi", 6), ca.SX.sym("A", 6, 6)
    nbr, deg = ca.SX.sym("nbr", 48), ca.SX.sym("deg")
    msg = f(chi, A, nbr, deg)[3]
    # and it does not depend on the neighbours' derivative block (formed before summing)
    assert not ca.depends_on(msg, nbr[42:48])
    assert ca.depends_on(msg, chi) and ca.depends_on(msg, nbr[0:6])


def test_leader_message():
    A0 = rng.normal(0, 1, (6, 6))
    chi0 = rng.normal(0, 1, 6)
    m = np.asarray(ca.DM(leader_message(A0, ca.DM(chi0)))).ravel()
    assert_allclose(m, np.concatenate([chi0, A0.ravel(order="F"), A0 @ chi0]), rtol=1e-15)
