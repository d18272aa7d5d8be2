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

from formlearn_sym.compile import compile_network_rhs, compiler_available  # noqa: E402
from formlearn_sym.network import build_network  # noqa: E402
from formlearn_sym.simulate import simulate  # noqa: E402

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
        a = np.asarray(net.rhs(x, [])).ravel()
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
        a = np.asarray(net.rhs(x, [])).ravel()
        b = np.asarray(f(x, [])).ravel()
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.max(np.abs(a)))
        v = rng.normal(size=x.size)
        da = np.asarray(fwd_vm(x, [], a, v, [])).ravel()
        db = np.asarray(fwd_c(x, [], a, v, [])).ravel()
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
