"""Network assembly: layout, the assembled RHS against a hand assembly, observer convergence."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from formlearn_sym.network.layout import StateLayout, pack_weights, unpack_weights
from formlearn_sym.network.assembly import build_network
from formlearn_sym.solver.engine import simulate
from formlearn_sym.upper.graph import Digraph

import handcalc as hc

rng = np.random.default_rng(7)


def test_layout_round_trip():
    lay = StateLayout(5, 512)
    assert lay.size == 7926  # 5·512·3 weights + 5·48 + 6 (the layout in docs/architecture.md)
    assert lay.weights(1) == slice(0, 1536)
    assert lay.describe(lay.field(3, "nu").start + 2) == (3, "nu[2] (r)")
    assert lay.describe(lay.leader.start)[0] is None
    W = rng.normal(size=(5, 512, 3))
    assert_allclose(unpack_weights(pack_weights(W), 5, 512), W, rtol=0)


def _hand_network_rhs(sc, lay, x):
    """The whole network of eqs. (1)-(4), (9)-(17), assembled by hand from handcalc."""
    N, nn = sc.n_agents, sc.lattice.size
    g = sc.gains
    A0 = np.asarray(sc.leader.A0)
    graph = Digraph(N, sc.edges)
    chi0 = x[lay.leader]
    st = {}
    for a in sc.agents:
        st[a.id] = dict(eta=x[lay.field(a.id, "eta")], nu=x[lay.field(a.id, "nu")],
                        chi=x[lay.field(a.id, "chi_hat")],
                        A=x[lay.field(a.id, "A_hat")].reshape(6, 6, order="F"),
                        W=unpack_weights(x[lay.weights(a.id)], 1, nn)[0])
    chi_dot = {0: A0 @ chi0}
    est = {0: (chi0, A0)}
    est.update({i: (s["chi"], s["A"]) for i, s in st.items()})
    first = {}
    for i in st:
        nb = [(w, est[j][0], est[j][1], None) for j, w in graph.neighbours(i)]
        c = st[i]["chi"]
        A = st[i]["A"]
        first[i] = (A @ c + g.beta1 * sum(w * (cj - c) for w, cj, _, _ in nb),
                    g.beta2 * sum(w * (Aj - A) for w, _, Aj, _ in nb))
        chi_dot[i] = first[i][0]
    xdot = np.zeros_like(x)
    for a in sc.agents:
        i = a.id
        s = st[i]
        nb = [(w, est[j][0], est[j][1], chi_dot[j]) for j, w in graph.neighbours(i)]
        cd, Ad, cdd = hc.observer(s["chi"], s["A"], nb, g.beta1, g.beta2)
        S = hc.rbf(sc.lattice, s["nu"])
        M = hc.mass(a.hydro)
        tau, z1, z2, _, _ = hc.controller(s["eta"], s["nu"], s["chi"][:3], cd[:3], cdd[:3],
                                          np.asarray(a.offset), s["W"], S, M,
                                          np.asarray(g.K1), np.asarray(g.K2))
        ed, nd = hc.plant(a, s["eta"], s["nu"], tau)
        Wd = -g.Gamma * (np.outer(S, z2) + g.sigma * s["W"])
        xdot[lay.field(i, "eta")] = ed
        xdot[lay.field(i, "nu")] = nd
        xdot[lay.field(i, "chi_hat")] = cd
        xdot[lay.field(i, "A_hat")] = Ad.ravel(order="F")
        xdot[lay.weights(i)] = Wd.ravel(order="F")
    xdot[lay.leader] = A0 @ chi0
    return xdot


@pytest.mark.parametrize("preset", ["scaled", "paper"])
def test_network_rhs_equals_hand_assembly(request, preset):
    sc = request.getfixturevalue(preset)
    net = build_network(sc, "learning")
    lay = net.layout
    for _ in range(3):
        x = net.initial_state()
        x[: lay.n_weights] = rng.normal(0, 0.5, lay.n_weights)
        for a in sc.agents:
            x[lay.field(a.id, "nu")] = rng.uniform(-1, 1, 3) * (np.asarray(sc.lattice.upper) / 2)
            x[lay.field(a.id, "eta")] += rng.normal(0, 1, 3)
            x[lay.field(a.id, "chi_hat")] = rng.normal(0, 1, 6)
            x[lay.field(a.id, "A_hat")] = rng.normal(0, 0.3, 36)
        got = np.asarray(net.rhs(x, net.params())).ravel()
        ref = _hand_network_rhs(sc, lay, x)
        # same formulas, different summation order; scale by the largest entry
        assert_allclose(got, ref, rtol=1e-10, atol=1e-11 * np.abs(ref).max())


def test_experience_network_uses_constant_weights(scaled):
    learn_net = build_network(scaled, "learning")
    exp_net = build_network(scaled, "experience")
    W = rng.normal(0, 0.3, (5, 512, 3))
    xl = learn_net.initial_state(W)
    xe = exp_net.initial_state()
    dl = np.asarray(learn_net.rhs(xl, learn_net.params())).ravel()[learn_net.layout.n_weights:]
    de = np.asarray(exp_net.rhs(xe, exp_net.params(W))).ravel()
    assert exp_net.layout.size == 246
    assert_allclose(de, dl, rtol=1e-14, atol=1e-14)


def test_observer_errors_decay_on_scaled(scaled):
    """Theorem 1 in simulation: |χ̂ − χ0| and ‖Â − A0‖ → 0 (from zero estimates)."""
    res = simulate(build_network(scaled, "learning"), 30.0)
    assert res.ok
    e = res.observer_error()
    assert np.all(e[0] > 10)          # starts at |χ0(0)| ≈ 20
    # min Re λ(H) = 1 and β = 5: decay ~e^{-5t} modulated by polynomial terms (the
    # chain 1->3->4->5 gives a Jordan-like cascade); after 30 s the error is at round-off
    assert np.all(e[-1] < 1e-8), e[-1]
    assert np.all(res.A_hat_error[-1] < 1e-8)
