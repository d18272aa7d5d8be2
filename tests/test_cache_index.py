"""The compile cache's index (formlearn_sym.solver.compile: fast keys without generating C) and the
cached operation counts of compute_cost.

A warm run finds its libraries by the fast key (serialized Functions + package source +
CasADi version + compiler flags) without running CasADi's CodeGenerator; every change of
what determines the C must miss, and a damaged entry must never be trusted.
"""

import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from formlearn_sym.solver import compile as flc
from formlearn_sym.solver.compile import (compile_functions, compiler_available, fast_key, index_get,
                                   index_put)

needs_cc = pytest.mark.skipif(not compiler_available(), reason="no C compiler")


def _square(name="sq", k=2.0):
    x = ca.SX.sym("x")
    return ca.Function(name, [x], [k * x * x], ["x"], ["y"])


class _NoCodegen:
    """Stands in for casadi.CodeGenerator: generating C is an error in a hit."""

    def __init__(self, *a, **k):
        raise AssertionError("C was generated although the index holds the library")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv("FORMLEARN_CACHE", str(root))
    return root


@needs_cc
def test_warm_compile_generates_no_c(cache, monkeypatch):
    _, cold = compile_functions([_square()], "sq", with_forward=False)
    assert not cold.cached
    monkeypatch.setattr(flc.ca, "CodeGenerator", _NoCodegen)
    f, warm = compile_functions([_square()], "sq", with_forward=False)
    assert warm.cached and warm.library == cold.library
    assert warm.source_bytes == cold.source_bytes
    assert float(f["sq"](3.0)) == 18.0  # 2 * 3**2: the library itself, loaded


@needs_cc
@pytest.mark.parametrize("change", ["constant", "flags", "package", "casadi"])
def test_any_change_of_what_determines_the_c_misses(cache, monkeypatch, change):
    _, cold = compile_functions([_square()], "sq", with_forward=False)
    key0 = fast_key([_square()], "lib", "sq", "gcc", *flc.DEFAULT_FLAGS)
    k, flags = 2.0, flc.DEFAULT_FLAGS
    if change == "constant":
        k = 2.0 + 1e-15  # one ulp-scale change of a constant is another library
    elif change == "flags":
        flags = (*flc.DEFAULT_FLAGS, "-DFL_TEST_FLAG")
    elif change == "package":
        monkeypatch.setattr(flc, "_package_digest", "0" * 64)
    else:
        monkeypatch.setattr(flc.ca, "__version__", "0.0.0-test")
    calls = []
    real = flc.ca.CodeGenerator

    def counting(*a, **kw):
        calls.append(1)
        return real(*a, **kw)

    monkeypatch.setattr(flc.ca, "CodeGenerator", counting)
    f, info = compile_functions([_square(k=k)], "sq", flags=flags, with_forward=False)
    assert calls, "a changed input must not be served from the index"
    assert fast_key([_square(k=k)], "lib", "sq", "gcc", *flags) != key0
    if change in ("constant", "flags"):
        assert info.library != cold.library
    np.testing.assert_allclose(float(f["sq"](3.0)), 9.0 * k, rtol=0)  # exactly k * 3**2


@needs_cc
@pytest.mark.parametrize("damage", ["edited_entry", "truncated_entry", "library_replaced",
                                    "library_removed"])
def test_a_damaged_entry_is_a_miss(cache, monkeypatch, damage):
    _, cold = compile_functions([_square()], "sq", with_forward=False)
    entry, = (cache / "index").glob("lib_*.idx")
    if damage == "edited_entry":
        head, text = entry.read_text().split("\n", 1)
        entry.write_text(head + "\n" + text.replace("sq_", "sx_"))
    elif damage == "truncated_entry":
        entry.write_bytes(entry.read_bytes()[:30])
    elif damage == "library_replaced":
        # a new file under the name (rename): the loaded library's pages stay mapped, so
        # this process does not take the SIGBUS an in-place overwrite would cause
        tmp = cold.library.with_name("garbage.tmp")
        tmp.write_bytes(b"garbage")
        tmp.replace(cold.library)
    else:
        cold.library.unlink()
    calls = []
    real = flc.ca.CodeGenerator

    def counting(*a, **kw):
        calls.append(1)
        return real(*a, **kw)

    monkeypatch.setattr(flc.ca, "CodeGenerator", counting)
    with pytest.warns(flc.CacheWarning) if damage == "library_replaced" else _nothing():
        f, info = compile_functions([_square()], "sq", with_forward=False)
    assert calls
    assert float(f["sq"](3.0)) == 18.0
    assert flc.verified_library(info.library)


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


@pytest.mark.parametrize("text", ["", "a b c", "ünïcode\nsecond line"])
def test_index_round_trip_and_checksum(cache, text):
    key = "ab" * 20
    assert index_get("cost", key) is None
    index_put("cost", key, text)
    assert index_get("cost", key) == text
    assert index_get("lib", key) is None  # the kind is part of the entry's identity
    f = cache / "index" / f"cost_{key}.idx"
    raw = f.read_bytes()
    f.write_bytes(raw + b"x")
    assert index_get("cost", key) is None


def test_fast_key_is_the_same_in_a_fresh_process():
    code = ("import casadi as ca; from formlearn_sym.solver.compile import fast_key;"
            "x = ca.SX.sym('x'); f = ca.Function('sq', [x], [2.0 * x * x], ['x'], ['y']);"
            "print(fast_key([f], 'lib', 'sq'))")
    out = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip() for _ in range(2)]
    assert out[0] == out[1] == fast_key([_square()], "lib", "sq")


@pytest.fixture(scope="module")
def scaled():
    from formlearn_sym.scenario import load_preset

    return load_preset("scaled")


@pytest.mark.parametrize("change", ["W_bar_ulp", "scenario", "package"])
def test_compute_cost_cached_exactly_and_keyed_completely(cache, scaled, monkeypatch, change):
    from formlearn_sym.export import cost as metrics

    rng = np.random.default_rng(3)
    W = rng.normal(size=(scaled.n_agents, scaled.lattice.size, 3))
    W[:, ::2] = 0.0
    fresh = metrics.compute_cost(scaled, W, cache=False)
    first = metrics.compute_cost(scaled, W)  # computes and stores
    assert first == fresh
    calls = []
    real = metrics._compute_cost

    def counting(*a):
        calls.append(1)
        return real(*a)

    monkeypatch.setattr(metrics, "_compute_cost", counting)
    assert metrics.compute_cost(scaled, W) == fresh  # the same numbers, from the index
    assert not calls
    sc, W2 = scaled, W.copy()
    if change == "W_bar_ulp":
        W2[0, 0, 0] = np.nextafter(0.0, 1.0)  # one bit of W̄: a new key
    elif change == "scenario":
        sc = scaled.with_updates({"gains.sigma": scaled.gains.sigma * 2})
    else:
        monkeypatch.setattr(flc, "_package_digest", "1" * 64)
    again = metrics.compute_cost(sc, W2)
    assert calls == [1]
    if change == "W_bar_ulp":  # the kernels' C multiplies by every weight, zero or not
        assert again["experience_step"]["flops"] == fresh["experience_step"]["flops"]


@pytest.mark.slow  # one cold gcc build of the oracle network's right-hand side: ~60 s loaded
@needs_cc
def test_network_rhs_found_without_deriving_the_newton_matrix(cache, scaled, monkeypatch):
    """compile_network_rhs's own key: a warm call generates no C and builds no Jacobian;
    another graph of the same scenario (alpha_dot by AD) is another key."""
    from formlearn_sym.solver.compiled_rhs import compile_network_rhs
    from formlearn_sym.network.assembly import build_network
    from formlearn_sym.solver.newton import NewtonJacobian

    sc = scaled.with_updates({"rbf.nodes": [2, 2, 2]})  # a small library: gcc in seconds
    net = build_network(sc, "oracle")
    f0, cold = compile_network_rhs(net)
    assert not cold.cached
    monkeypatch.setattr(flc.ca, "CodeGenerator", _NoCodegen)
    monkeypatch.setattr(NewtonJacobian, "external",
                        lambda self: pytest.fail("the Newton matrix was derived on a hit"))
    f1, warm = compile_network_rhs(build_network(sc, "oracle"))
    assert warm.cached and warm.library == cold.library
    x = net.initial_state() + 0.01 * np.random.default_rng(0).normal(size=net.layout.size)
    p = net.params()
    np.testing.assert_array_equal(np.asarray(f1(x, p)), np.asarray(f0(x, p)))  # one library
    with pytest.raises(pytest.fail.Exception, match="Newton matrix was derived"):  # a miss
        compile_network_rhs(build_network(sc, "oracle", alpha_dot="ad"))
