"""The Newton-matrix Jacobian of BDF (formlearn_sym.solver.newton) and the zero-copy calls.

The Newton Jacobian is meant to equal the exact Jacobian on the whole non-weight block
and to carry the weights only through their diagonal; both are checked against CasADi's
AD of the network right-hand side at random states.
"""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from formlearn_sym.solver.compile import compiler_available
from formlearn_sym.solver.compiled_rhs import compile_network_rhs
from formlearn_sym.network.layout import MODES
from formlearn_sym.network.assembly import build_network
from formlearn_sym.solver.newton import (_index_sets, newton_jacobian_function, newton_sparsity,
                                  rhs_with_newton_jacobian)
from formlearn_sym.solver.backend import BufferedCall
from formlearn_sym.solver.engine import simulate


@pytest.fixture(scope="module", params=MODES)
def net(request, scaled):
    return build_network(scaled, request.param)


def _state(net, seed):
    rng = np.random.default_rng(seed)
    x = net.initial_state() + 0.2 * rng.normal(size=net.layout.size)
    sc = net.scenario
    W = 0.5 * rng.normal(size=(sc.n_agents, sc.lattice.size, 3))  # W̄ of the experience mode
    p = net.params(W if net.mode == "experience" else None)  # the scenario's numbers besides
    return x, p


def _exact_non_weight_block(net, x, p):
    """AD Jacobian of the non-weight rows w.r.t. the non-weight states (the reference)."""
    lay = net.layout
    nw, n = lay.n_weights, lay.size
    xa = ca.MX.sym("xa", n - nw)
    xw = ca.MX.sym("xw", nw)
    ps = ca.MX.sym("p", net.n_params)
    f = ca.Function("ref", [xa, xw, ps], [ca.jacobian(net.rhs(ca.vertcat(xw, xa), ps)[nw:], xa)])
    return np.asarray(f(x[nw:], x[:nw], p).full())


@pytest.mark.parametrize("seed", [1, 2])
def test_newton_jacobian_is_exact_on_the_non_weight_block(net, seed):
    x, p = _state(net, seed)
    J = ca.DM(newton_jacobian_function(net)(x, p))
    nw, n = net.layout.n_weights, net.layout.size
    ref = _exact_non_weight_block(net, x, p)
    # both are AD of the same graph: they agree to round-off (measured 1e-13 at entries
    # up to ~500)
    np.testing.assert_allclose(J[nw:, nw:].full(), ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    if nw:
        g = net.scenario.gains
        Jw = J[:nw, :]
        assert Jw.sparsity() == ca.Sparsity.diag(nw, n)
        np.testing.assert_array_equal(np.asarray(Jw.nonzeros()), -g.Gamma * g.sigma)
        assert ca.DM(J[nw:, :nw]).nnz() == 0  # ∂ν̇/∂Ŵ is the part that is left out


@pytest.fixture(scope="module", params=["hard", "smooth"])
def saturated_net(request, scaled):
    """Learning network with limits low enough that most commands saturate at random states."""
    sc = scaled.with_updates({"actuators.tau_max": [20.0, 20.0, 2.0],
                              "actuators.smooth": request.param == "smooth"})
    return build_network(sc, "learning")


@pytest.mark.parametrize("seed", [1, 2])
def test_newton_jacobian_is_exact_with_thrust_limits(saturated_net, seed):
    """The clamp (derivative 0 or 1) and tanh enter the Newton block exactly as AD of the rhs."""
    net = saturated_net
    x, p = _state(net, seed)
    tau = np.asarray(net.outputs(x=x, p=p)["tau"])
    if not net.scenario.actuators.smooth:  # the state really saturates some axes
        assert np.sum(np.abs(tau) == np.array([[20.0], [20.0], [2.0]])) >= 3
    J = ca.DM(newton_jacobian_function(net)(x, p))
    nw = net.layout.n_weights
    ref = _exact_non_weight_block(net, x, p)
    # AD of the same graph on both sides: round-off (as the unsaturated test above)
    np.testing.assert_allclose(J[nw:, nw:].full(), ref, rtol=0, atol=1e-10 * np.abs(ref).max())


@pytest.mark.slow  # AD of the clamped learning network on the VM (~9 s); CI runs -m slow
def test_fully_saturated_agent_is_open_loop_in_the_newton_matrix(scaled):
    """Hand-derived: with every axis clamped, τ is a constant, so ν̇ no longer depends on the
    observer (the controller's references) and ∂ν̇/∂ν is the plant's own, at τ = ±τ_max."""
    from formlearn_sym.lower.plant import plant_function

    lim = np.array([1e-3, 1e-3, 1e-4])
    sc = scaled.with_updates({"actuators.tau_max": lim.tolist()})
    net = build_network(sc, "learning")
    x, p = _state(net, 3)
    lay = net.layout
    tau = np.asarray(net.outputs(x=x, p=p)["tau"])
    assert np.array_equal(np.abs(tau), np.repeat(lim[:, None], sc.n_agents, axis=1))
    J = ca.DM(newton_jacobian_function(net)(x, p)).full()
    for k, a in enumerate(sc.agents):
        rows = np.arange(lay.field(a.id, "nu").start, lay.field(a.id, "nu").stop)
        obs = np.arange(lay.field(a.id, "chi_hat").start, lay.field(a.id, "A_hat").stop)
        assert np.all(J[np.ix_(rows, obs)] == 0.0), a.id
        eta_s, nu_s = ca.SX.sym("eta", 3), ca.SX.sym("nu", 3)
        nd = plant_function(a)(eta_s, nu_s, ca.DM(tau[:, k]))[1]
        Jp = ca.Function("jp", [eta_s, nu_s], [ca.jacobian(nd, ca.vertcat(eta_s, nu_s))])
        Jp = np.asarray(Jp(x[lay.field(a.id, "eta")], x[lay.field(a.id, "nu")]))
        cols = np.arange(lay.field(a.id, "eta").start, lay.field(a.id, "nu").stop)
        # the same plant graph differentiated two ways: round-off
        np.testing.assert_allclose(J[np.ix_(rows, cols)], Jp, rtol=1e-12, atol=1e-12)


def test_newton_sparsity_covers_the_values(net):
    x, p = _state(net, 3)
    J = ca.DM(newton_jacobian_function(net)(x, p))
    sp = newton_sparsity(net)
    assert J.sparsity() == sp
    # small: block diagonal after the weights (the LU stays cheap)
    assert sp.nnz() < net.layout.n_weights + 12_000


def test_index_sets_partition_the_non_weight_states(net):
    lower, obs = _index_sets(net)
    lay = net.layout
    assert sorted(lower + obs) == list(range(lay.n_weights, lay.size))
    assert len(lower) == 6 * net.scenario.n_agents


def _jac_of(f, net, x, p) -> ca.DM:
    return ca.DM(f.jacobian()(x=x, p=p, out_x_dot=np.zeros(net.layout.size))["jac_x_dot_x"])


def test_rhs_with_newton_jacobian_keeps_the_values(net):
    f = rhs_with_newton_jacobian(net)
    x, p = _state(net, 4)
    np.testing.assert_array_equal(np.asarray(f(x, p)), np.asarray(net.rhs(x, p)))
    J = _jac_of(f, net, x, p)
    ref = ca.DM(newton_jacobian_function(net)(x, p))
    assert J.sparsity() == ref.sparsity()
    np.testing.assert_array_equal(np.asarray(J.nonzeros()), np.asarray(ref.nonzeros()))


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
@pytest.mark.slow  # a cold build of the BDF library with its Newton matrix (~15 s); CI runs -m slow
def test_compiled_library_carries_the_newton_jacobian(scaled):
    net = build_network(scaled, "learning")
    f, _ = compile_network_rhs(net)
    x, p = _state(net, 5)
    J_c = _jac_of(f, net, x, p)
    J_vm = ca.DM(newton_jacobian_function(net)(x, p))
    assert J_c.sparsity() == J_vm.sparsity()
    # generated C vs the virtual machine: same operations, round-off only
    np.testing.assert_allclose(np.asarray(J_c.nonzeros()), np.asarray(J_vm.nonzeros()),
                               rtol=1e-12, atol=1e-12)


# on the virtual machine it takes ~17 s: slow (CI runs -m slow)
@pytest.mark.parametrize("compile_", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_bdf_close_to_adams(scaled, compile_):
    if compile_ and not compiler_available():
        pytest.skip("no C compiler")
    net = build_network(scaled, "learning")
    so = dataclasses.replace(scaled.solver, compile=compile_)
    a = simulate(net, 5.0, settings=dataclasses.replace(so, method="adams"))
    b = simulate(net, 5.0, settings=dataclasses.replace(so, method="bdf"))
    assert a.ok and b.ok
    # two methods at rtol 1e-6, each ~1e-2 m from an rtol-1e-10 run within 20 s
    # (docs/speed.md): they agree within that
    assert np.max(np.abs(a.eta - b.eta)) < 3e-2
    assert b.stats["nncfails"] == 0  # the Newton Jacobian is good enough to converge
    assert b.stats["nlinsetups"] > 0


@pytest.mark.parametrize("shapes", [[(3, 1), (2, 4)], [(5, 7)], [(1, 1), (0, 1)]])
def test_buffered_call_equals_casadi_call(shapes):
    syms = [ca.MX.sym(f"a{i}", *s) for i, s in enumerate(shapes)]
    outs = [ca.sum1(ca.vec(s)) * 2 if s.numel() else ca.MX(1, 1) for s in syms]
    outs.append(ca.mtimes(syms[0], syms[0].T) + 1)
    f = ca.Function("f", syms, outs, [f"a{i}" for i in range(len(syms))],
                    [f"o{j}" for j in range(len(outs))])
    rng = np.random.default_rng(0)
    args = {f"a{i}": rng.normal(size=s) for i, s in enumerate(shapes)}
    call = BufferedCall(f)
    got = call(**args)
    want = f(**args)
    for k in want:
        np.testing.assert_array_equal(got[k], np.asarray(want[k]))
    first = {k: v.copy() for k, v in got.items()}
    call(**{k: v + 1 for k, v in args.items()})
    for k in first:  # results are fresh arrays: a later call does not overwrite them
        np.testing.assert_array_equal(got[k], first[k])


def test_buffered_stats_are_per_call():
    x = ca.MX.sym("x", 20)
    integ = ca.integrator("I", "cvodes", {"x": x, "ode": -x + ca.sin(x) ** 2}, 0, [1.0, 2.0])
    call = BufferedCall(integ)
    counts = []
    for _ in range(3):
        call(x0=np.ones(20))
        st = call.stats()
        counts.append((st["nfevals"], st["n_call_daeF"]))
    # the same problem three times: identical per-call counts (CasADi's own counter
    # n_call_daeF keeps running across buffered calls; stats() returns differences)
    assert counts[0] == counts[1] == counts[2]
    assert counts[0][0] == counts[0][1] > 0


def test_buffered_call_refuses_a_changed_input_set():
    x = ca.MX.sym("x", 2)
    y = ca.MX.sym("y", 2)
    call = BufferedCall(ca.Function("f", [x, y], [x + y], ["x", "y"], ["s"]))
    np.testing.assert_array_equal(call(x=[1, 2], y=[3, 4])["s"].ravel(), [4, 6])
    with pytest.raises(ValueError, match="same inputs"):
        call(x=[1, 2])
