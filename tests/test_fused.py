"""The fused right-hand side (formlearn_sym.solver.fused, ``solver.rhs = "fused"``).

* equality with ``network.rhs`` at random states, in every network mode;
* CVODES (bdf, adams) on it against the compiled graph over 2 s of learning;
* the field ``solver.rhs``: its validation, its default (hashes of the presets unchanged),
  and the fallbacks where it cannot apply.
"""

from __future__ import annotations

import copy
import dataclasses
import warnings

import numpy as np
import pytest

from formlearn_sym.solver import backend as backend_mod
from formlearn_sym.solver.compile import CompileError, compiler_available
from formlearn_sym.errors import ScenarioError
from formlearn_sym.network.assembly import build_network
from formlearn_sym.network.layout import pack_weights
from formlearn_sym.scenario import (ScenarioWarning, _preset_dict, load_preset, scenario_from_dict,
                                    scenario_to_dict)

needs_cc = pytest.mark.skipif(not compiler_available(), reason="needs a C compiler")
EPS = np.finfo(float).eps


@pytest.fixture(scope="module")
def networks(scaled):
    return {m: build_network(scaled, m) for m in ("learning", "experience", "oracle")}


def _random_state(net, rng):
    """A state with ν inside the lattice box (where the Gaussians are not all ~0) and
    weights of order one, so ŴᵀS is a sum of many significant products."""
    sc, lay = net.scenario, net.layout
    x = net.initial_state() + 0.3 * rng.normal(size=lay.size)
    lo, hi = np.asarray(sc.lattice.lower, float), np.asarray(sc.lattice.upper, float)
    for i in range(1, sc.n_agents + 1):
        x[lay.field(i, "nu")] = rng.uniform(lo, hi)
    if lay.n_weights:
        x[: lay.n_weights] = rng.normal(size=lay.n_weights)
    return x


def _params(net, rng):
    """p: the scenario's numbers, with random W̄ in experience mode."""
    if net.mode != "experience":
        return net.params()
    sc = net.scenario
    return net.params(rng.normal(size=(sc.n_agents, sc.lattice.size, 3)))


@needs_cc
# the experience and oracle kernels are a cold build each (~12 s): slow (CI runs -m slow)
@pytest.mark.parametrize("mode", ["learning", pytest.param("experience", marks=pytest.mark.slow),
                                  pytest.param("oracle", marks=pytest.mark.slow)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rhs_equals_network_rhs(networks, mode, seed):
    from formlearn_sym.solver.fused import build_fused_rhs

    net = networks[mode]
    f, _ = build_fused_rhs(net)
    rng = np.random.default_rng(seed)
    x, p = _random_state(net, rng), _params(net, rng)
    a = np.asarray(net.rhs(x, p)).ravel()
    b = np.asarray(f(x, p)).ravel()
    nw = net.layout.n_weights
    blocks = ([slice(0, nw)] if nw else []) + [slice(nw, net.layout.size)]
    # Everything but ŴᵀS is the graph's arithmetic in the graph's order (the same CasADi
    # kernels; S = e1(e2 e3) and (−Γ)(S z2 + σŴ) as the graph forms them, FMA contraction
    # off), so the only difference is the summation order of the 512 products of ŴᵀS
    # (8 lanes of 64, then the lanes): its error is ≲ √64·eps of Σ|Ŵ_j S_j|, of the order of
    # |ŴᵀS| here, and enters the derivative through the controller with gains of order one
    # relative to the block's largest entry (the oracle network, with no weights, still
    # differs by an ulp here and there: the VM's and gcc's evaluation of the same kernel).
    # Measured ≤ 1.3 eps; 16 eps leaves room for
    # another compiler's vector width, while an indexing or formula slip is ≥ 1e-3.
    for s in blocks:
        scale = np.max(np.abs(a[s]))
        assert scale > 0
        np.testing.assert_allclose(b[s], a[s], rtol=0, atol=16 * EPS * scale)


@needs_cc
def test_weights_do_matter(networks):
    """The comparison above can fail: the fused ŴᵀS reads the weights (a wrong weight
    changes the derivative far beyond the tolerance)."""
    from formlearn_sym.solver.fused import build_fused_rhs

    net = networks["learning"]
    f, _ = build_fused_rhs(net)
    rng = np.random.default_rng(5)
    x = _random_state(net, rng)
    y = x.copy()
    y[: net.layout.n_weights] *= 1.001
    nw = net.layout.n_weights
    p = net.params()
    d = np.asarray(f(x, p)).ravel()[nw:] - np.asarray(f(y, p)).ravel()[nw:]
    assert np.max(np.abs(d)) > 1e6 * EPS * np.max(np.abs(np.asarray(f(x, p)).ravel()[nw:]))


@needs_cc
def test_jacobian_is_the_newton_matrix(networks):
    """casadi.external picks up jac_fused_rhs: the block Newton matrix of the compiled graph."""
    from formlearn_sym.solver.fused import build_fused_rhs
    from formlearn_sym.solver.newton import NewtonJacobian

    net = networks["learning"]
    f, _ = build_fused_rhs(net)
    x = _random_state(net, np.random.default_rng(3))
    nj = NewtonJacobian(net)
    p = net.params()
    J = f.jacobian()(x, p, f(x, p))[0]
    ref = nj.function()(x, p)
    assert J.sparsity() == nj.sparsity
    # the same graph compiled in another file: the same bits
    np.testing.assert_array_equal(np.array(J.nonzeros()), np.array(ca_project(ref, J).nonzeros()))


def ca_project(M, like):
    import casadi as ca

    return ca.project(ca.DM(M), like.sparsity())


@needs_cc
@pytest.mark.parametrize("method", ["bdf", "adams"])
def test_cvodes_on_fused_matches_graph(scaled, networks, method):
    from formlearn_sym.solver.engine import simulate

    net = networks["learning"]
    res, kinds = {}, {}
    for rhs in ("graph", "fused"):
        so = dataclasses.replace(scaled.solver, method=method, compile=True, rhs=rhs)
        kinds[rhs] = backend_mod.rhs_backend(net, so).kind
        res[rhs] = simulate(net, 2.0, settings=so)
    assert kinds == {"graph": "compiled", "fused": "fused"}
    g, f = res["graph"], res["fused"]
    assert g.status == f.status == "ok"
    # The right-hand sides differ by ≤ a few ulp (test above), but the start amplifies
    # that (below), so an error test or a functional iteration near its threshold may
    # decide the other way: measured bdf identical counters, adams 1,017 vs 1,019 steps,
    # 45 vs 47 error-test failures, 1,669 vs 1,645 evaluations (1.5 %). 5 % + 3 flags a
    # kernel that changes how CVODES works (a wrong Jacobian: many more iterations).
    for k in ("nsteps", "nfevals", "netfails", "nncfails", "nniters"):
        assert abs(g.stats[k] - f.stats[k]) <= 0.05 * g.stats[k] + 3, k
    # The violent start of `scaled` (|r| to 33 rad/s at 0.2 s) amplifies round-off by
    # ~1e4 per 0.2 s: measured max |Δη| after 2 s 2.3e-7 m (bdf, from 7e-13 at 0.2 s),
    # 9.6e-7 m (adams); the compiled graph and the VM agree to the bit. The
    # bound is the integrator's own error budget at that scale, rtol·max|η| ≈ 2.7e-5 m:
    # the fused kernel must not change a trajectory by more than the tolerance does.
    bound = scaled.solver.rtol * np.max(np.abs(g.eta))
    assert np.max(np.abs(g.eta - f.eta)) <= bound


# ----------------------------------------------------------------------------- the field


def _scenario(edits: dict):
    data = copy.deepcopy(_preset_dict("scaled"))
    for path, value in edits.items():
        section, key = path.split(".") if "." in path else (path, None)
        if key is None:
            data[section] = value
        else:
            data.setdefault(section, {})[key] = value
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        return scenario_from_dict(data)


@pytest.mark.parametrize("edits, fragment", [
    ({"solver.rhs": "fast"}, "must be one of 'graph', 'fused', got 'fast'"),
    ({"solver.rhs": 3}, "string"),
    ({"solver.rhs": "fused", "solver.method": "lowrank"}, '"lowrank" runs its own loop'),
    ({"solver.rhs": "fused", "solver.method": "bdf", "solver.compile": False},
     "needs solver.compile = true"),
])
def test_field_validation(edits, fragment):
    with pytest.raises(ScenarioError) as ei:
        _scenario(edits)
    assert ei.value.path == "solver.rhs"
    assert fragment in str(ei.value)


@pytest.mark.parametrize("method", ["bdf", "adams", "auto"])
def test_field_accepted(method):
    sc = _scenario({"solver.rhs": "fused", "solver.method": method})
    assert sc.solver.rhs == "fused"
    assert scenario_to_dict(sc)["solver"]["rhs"] == "fused"


@pytest.mark.parametrize("preset, digest", [("scaled", "e1cf6bc283963564"),
                                            ("paper", "6b5abbca389f68e1")])
def test_default_leaves_presets_unchanged(preset, digest):
    sc = load_preset(preset)
    assert sc.solver.rhs == "graph"
    assert "rhs" not in scenario_to_dict(sc)["solver"]  # omit_default
    assert sc.structure_hash() == digest
    fused = dataclasses.replace(sc, solver=dataclasses.replace(sc.solver, rhs="fused"))
    assert fused.structure_hash() != digest


# ----------------------------------------------------------------------------- fallbacks


@needs_cc
# one structure in the default run; each other is a cold build and a run (~15 s; CI runs -m slow)
@pytest.mark.parametrize("edits", [
    pytest.param({"current": {"velocity": [0.1, 0.0]}}, marks=pytest.mark.slow, id="time-dependent"),
    pytest.param({"actuators": {"rate_max": [50.0, 50.0, 10.0]}}, id="extra per-agent states"),
    pytest.param({"solver": {"method": "adams"}, "comms": {"periods": 0.5, "hold": "propagate"},
                  "navigation": {"sigma_nu": [0.01, 0.01, 0.001]}}, marks=pytest.mark.slow,
                 id="held inputs and messages"),
])
def test_carries_every_option(edits):
    """One engine: the fused kernel takes the time, the held inputs, the extra states and
    the held messages from the same kernels as the low-rank loop; the same derivative as
    the graph (the tolerance of test_rhs_equals_network_rhs)."""
    from formlearn_sym.solver.fused import build_fused_rhs, fused_refusal

    edits = {**edits, "solver": {**edits.get("solver", {}), "rhs": "fused", "compile": True}}
    net = build_network(_scenario(edits), "learning")
    assert fused_refusal(net) is None
    f, _ = build_fused_rhs(net)
    rng = np.random.default_rng(4)
    x, p = _random_state(net, rng), net.params_at(net.params(), 2.5)
    t = [0.3] if net.time_input else []
    a, b = np.asarray(net.rhs(x, p, *t)).ravel(), np.asarray(f(x, p, *t)).ravel()
    nw = net.layout.n_weights
    for s in (slice(0, nw), slice(nw, net.layout.size)):
        np.testing.assert_allclose(b[s], a[s], rtol=0, atol=16 * EPS * np.max(np.abs(a[s])))


@needs_cc
def test_build_failure_falls_back_to_graph(scaled, monkeypatch):
    """A library that does not build: one warning, then the compiled graph."""
    import formlearn_sym.solver.fused as fused_pkg

    def broken(*a, **k):
        raise CompileError("gcc failed on fl_fused.c")

    monkeypatch.setattr(fused_pkg, "build_fused_rhs", broken)
    net = build_network(scaled, "learning")
    so = dataclasses.replace(scaled.solver, method="bdf", compile=True, rhs="fused")
    with pytest.warns(RuntimeWarning, match='solver.rhs = "fused": gcc failed'):
        b = backend_mod.rhs_backend(net, so)
    assert b.kind == "compiled"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert backend_mod.rhs_backend(net, so) is b  # kept: no second warning


def test_lowrank_and_vm_ignore_it(scaled, networks):
    """``rhs`` only changes bdf/adams with compile = true (graph-kind backends otherwise)."""
    net = networks["learning"]
    vm = dataclasses.replace(scaled.solver, method="bdf", compile=False, rhs="fused")
    assert backend_mod.rhs_backend(net, vm).kind == "vm"
    lr = dataclasses.replace(scaled.solver, method="lowrank", rhs="fused")
    assert backend_mod.rhs_backend(net, lr).kind == "plain"


@needs_cc
@pytest.mark.slow  # a cold build of the experience kernel and a CVODES run (~12 s); CI runs -m slow
def test_cvodes_on_fused_experience_within_the_integrators_error(scaled, networks):
    """Experience network (W̄ in p) on bdf: the fused run differs from the graph's by less
    than the graph's own error against a tight run (rtol 1e-10)."""
    from formlearn_sym.solver.engine import simulate

    net = networks["experience"]
    sc = net.scenario
    W = 0.1 * np.random.default_rng(0).normal(size=(sc.n_agents, sc.lattice.size, 3))
    runs = {}
    for rhs in ("graph", "fused"):
        so = dataclasses.replace(scaled.solver, method="bdf", compile=True, rhs=rhs)
        runs[rhs] = simulate(net, 2.0, settings=so, weights=W)
    tight = dataclasses.replace(scaled.solver, method="adams", compile=True, rtol=1e-10, atol=1e-12)
    ref = simulate(net, 2.0, settings=tight, weights=W)
    assert runs["graph"].status == runs["fused"].status == "ok"
    # random weights make the loop rough: the two runs' error tests decide differently in
    # a few steps, so they differ at the integrator's error level, not at round-off
    # (measured 9.6e-4 m against the graph's own error of 2.0e-3 m)
    own = np.max(np.abs(runs["graph"].eta - ref.eta))
    assert np.max(np.abs(runs["graph"].eta - runs["fused"].eta)) <= own
