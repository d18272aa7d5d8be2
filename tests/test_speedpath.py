"""Correctness of the speed paths (issue 5): NumPy baseline, compiled RHS, solver options.

No wall-time assertions; the timings live in benchmarks/bench_speed.py.
"""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from numpy_baseline import NumpyNetwork  # noqa: E402

from formlearn_sym.solver.compile import compiler_available  # noqa: E402
from formlearn_sym.solver.compiled_rhs import compile_network_rhs  # noqa: E402
from formlearn_sym.network.assembly import build_network  # noqa: E402
from formlearn_sym.solver.engine import simulate  # noqa: E402

needs_cc = pytest.mark.skipif(not compiler_available(), reason="no C compiler")


@pytest.fixture(scope="module")
def net(scaled):
    return build_network(scaled, "learning")


def _random_states(net, n=4, seed=1):
    rng = np.random.default_rng(seed)
    x0 = net.initial_state()
    return [x0 + 0.3 * rng.normal(size=x0.size) for _ in range(n)]


def _blocks(lay):
    return [slice(0, lay.n_weights), slice(lay.n_weights, lay.leader.start), lay.leader]


def test_numpy_baseline_equals_casadi_rhs(scaled, net):
    nb = NumpyNetwork(scaled)
    for x in _random_states(net):
        a = np.asarray(net.rhs(x, net.params())).ravel()
        b = nb.rhs(0.0, x)
        for s in _blocks(net.layout):
            assert np.max(np.abs(a[s] - b[s])) <= 1e-12 * np.max(np.abs(a[s]))


@pytest.fixture(scope="module")
def compiled(net, tmp_path_factory):
    if not compiler_available():
        pytest.skip("no C compiler")
    return compile_network_rhs(net)


@needs_cc
def test_compiled_rhs_and_forward_equal_vm(net, compiled):
    f, info = compiled
    assert info.source_bytes < 2_000_000  # composed, not one expanded SX function
    fwd_vm = net.rhs.forward(1)
    fwd_c = f.forward(1)
    rng = np.random.default_rng(2)
    for x in _random_states(net, 2):
        p = net.params()  # the scenario's numbers are parameters of the graph
        a = np.asarray(net.rhs(x, p)).ravel()
        b = np.asarray(f(x, p)).ravel()
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.max(np.abs(a)))
        v = rng.normal(size=x.size)
        dp = np.zeros(p.size)  # the direction: the states only
        da = np.asarray(fwd_vm(x, p, a, v, dp)).ravel()
        db = np.asarray(fwd_c(x, p, a, v, dp)).ravel()
        np.testing.assert_allclose(db, da, rtol=1e-10, atol=1e-12 * np.max(np.abs(da)))


@needs_cc
def test_compiled_cache_reused(net, compiled):
    _, info = compile_network_rhs(net)
    assert info.cached and info.compile_s == 0.0
    assert info.library == compiled[1].library


@needs_cc
def test_compiled_path_same_trajectory(scaled, net, compiled):
    # same right-hand side to round-off, same CVODES: the trajectories agree to far
    # below the integration error (~6e-3 m at 5 s against rtol 1e-10, docs/speed.md)
    a = simulate(net, 5.0)
    b = simulate(net, 5.0, settings=dataclasses.replace(scaled.solver, compile=True))
    assert a.ok and b.ok
    assert np.max(np.abs(a.eta - b.eta)) < 1e-6


def test_integrator_reused_between_calls(net):
    simulate(net, 2.0)
    r = simulate(net, 2.0)
    assert r.stats["create_s"] < 0.5  # cached integrator, no Jacobian rebuild


# ----------------------------------------------------------------------------- per-sample work


def _chunk_states(net, r, m=40, seed=3):
    """m states near a simulated one (weights and the rest perturbed), column-major."""
    rng = np.random.default_rng(seed)
    x = r.final_state
    X = x[:, None] + 0.05 * rng.normal(size=(x.size, m)) * (np.abs(x)[:, None] + 0.1)
    return np.asfortranarray(X)


@needs_cc
# the oracle's output map is a cold build (~9 s): slow (CI runs -m slow)
@pytest.mark.parametrize("mode", ["learning", "experience", pytest.param("oracle", marks=pytest.mark.slow)])
def test_compiled_output_map_equals_the_vm_one(scaled, mode):
    from formlearn_sym.solver.backend import rhs_backend

    net = build_network(scaled, mode)
    W = 0.1 * np.random.default_rng(4).normal(size=(5, scaled.lattice.size, 3)) \
        if mode == "experience" else None
    r = simulate(net, 1.0, weights=W)
    p = net.params(W)
    X = _chunk_states(net, r)
    b = rhs_backend(net, scaled.solver)
    vm = b.outputs(net, X.shape[1], compiled=False)(x=X, p=p)
    cc = b.outputs(net, X.shape[1], compiled=True)(x=X, p=p)
    assert cc is not vm
    for k in ("tau", "z1", "z2", "WS", "F", "eta_ref"):
        assert vm[k].shape == (3, 5 * X.shape[1])
        # the same graph evaluated in the same order, gcc -O2 without FMA contraction:
        # equal to the last bit in practice; 4 ulp of the block's scale is the margin for
        # a libm whose exp differs from the one CasADi's VM calls
        scale = np.max(np.abs(vm[k])) or 1.0
        np.testing.assert_allclose(cc[k], vm[k], rtol=0, atol=4 * np.finfo(float).eps * scale)
    # one sample through the plain Function gives the map's first block (hand-checkable route)
    one = net.outputs(x=X[:, 0], p=p)
    np.testing.assert_allclose(cc["tau"][:, :5], np.asarray(one["tau"]), rtol=0,
                               atol=4 * np.finfo(float).eps * np.max(np.abs(vm["tau"])))


def test_output_map_takes_p_once(scaled):
    from formlearn_sym.solver.backend import rhs_backend

    net = build_network(scaled, "experience")
    W = 0.1 * np.random.default_rng(5).normal(size=(5, scaled.lattice.size, 3))
    r = simulate(net, 0.5, weights=W)
    p = net.params(W)
    X = _chunk_states(net, r, m=6)
    om = rhs_backend(net, scaled.solver).outputs(net, 6, compiled=False)
    once = om(x=X, p=p)
    # the plain map with p repeated per sample (how simulate called it before) agrees bitwise
    tiled = net.outputs.map(6)(X, np.tile(p[:, None], (1, 6)))
    for j, k in enumerate(("tau", "z1", "z2", "WS", "F", "eta_ref")):
        np.testing.assert_array_equal(once[k], np.asarray(tiled[j]))
    with pytest.raises(ValueError, match="same for every sample"):
        om(x=X, p=np.tile(p[:, None], (1, 6)))


@pytest.mark.parametrize("mode", ["learning", "experience"])
@pytest.mark.parametrize("m", [1, 31, 32, 33, 70])
def test_blocked_output_map_equals_one_map(scaled, mode, m):
    # the samples go through maps of at most MAP_BLOCK columns: the same per-sample calls as
    # one map over all of them, so the same bits, for any split (block edges at 31/32/33)
    from formlearn_sym.solver.backend import MAP_BLOCK, OutputMap

    net = build_network(scaled, mode)
    W = 0.1 * np.random.default_rng(6).normal(size=(5, scaled.lattice.size, 3)) \
        if mode == "experience" else None
    r = simulate(net, 0.2, weights=W)
    p = net.params(W)
    X = _chunk_states(net, r, m=m)
    om = OutputMap(net.outputs, m)
    assert max(om.sizes) <= MAP_BLOCK and sum(om.sizes) == m
    got = om(x=X, p=p)
    ref = net.outputs.map(m)(X, np.tile(p[:, None], (1, m)) if p.size else np.zeros((0, m)))
    for j, k in enumerate(("tau", "z1", "z2", "WS", "F", "eta_ref")):
        np.testing.assert_array_equal(got[k], np.asarray(ref[j]))


@needs_cc
def test_simulate_records_the_same_outputs_compiled_or_not(scaled, net, monkeypatch):
    import formlearn_sym.solver.engine as sim

    a = simulate(net, 3.0)  # compiled RHS and output map (the shipped settings)
    monkeypatch.setattr(sim, "_compiled_outputs", lambda so: False)
    b = simulate(net, 3.0)  # the same integrator, the output map on the VM
    np.testing.assert_array_equal(a.eta, b.eta)
    for k in ("tau", "z1", "z2", "WS", "F", "eta_ref"):
        # same margin as test_compiled_output_map_equals_the_vm_one (4 ulp of the scale)
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=0,
                                   atol=4 * np.finfo(float).eps * np.max(np.abs(getattr(b, k))))
