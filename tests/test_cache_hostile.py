"""The compile cache as hostile ground: links out of it, index entries naming other
libraries, a ``cache clear`` while a run compiles (issue 24, items 3, 9 and 13).

``formlearn cache clear`` followed a sub-folder that was a symbolic link and deleted the
files it pointed at; an index entry (its checksum is recomputable) naming another cached
library was trusted and loaded, integrating another function or ending on an undefined
symbol; a library removed between its build and its loading made ``auto`` fall back to BDF
saying the libraries "did not build".
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from timing import HANG_S

from formlearn_sym.solver import compile as flc
from formlearn_sym.solver.compile import (CacheWarning, cache_info, clear_cache, compile_functions,
                                   compiler_available, index_put, install_library)

needs_cc = pytest.mark.skipif(not compiler_available(), reason="no C compiler")
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv("FORMLEARN_CACHE", str(root))
    return root


def _square(name="sq", k=2.0):
    x = ca.SX.sym("x")
    return ca.Function(name, [x], [k * x * x], ["x"], ["y"])


def _lookalike(folder: Path, name: str) -> Path:
    """A file named like a library of the cache, with the checksum the cache writes beside it."""
    folder.mkdir(parents=True, exist_ok=True)
    lib = folder / name
    lib.write_bytes(b"precious")
    install_library(lib, lib)
    return lib


@pytest.mark.parametrize("sub", ["export", "index"])
def test_cache_clear_never_follows_a_link_out_of_the_cache(cache, tmp_path, sub):
    victim = tmp_path / "victim"
    names = {"export": "libmine_0123456789abcdef.so",
             "index": "lib_" + "0" * 40 + ".idx"}
    if sub == "export":
        precious = [_lookalike(victim, names[sub])]
        precious.append(precious[0].with_name(precious[0].name + ".sha256"))
    else:
        victim.mkdir()
        precious = [victim / names[sub]]
        precious[0].write_text("0" * 64 + "\nsomething\n")
    cache.mkdir()
    (cache / sub).symlink_to(victim)
    before = {p: p.read_bytes() for p in precious}
    assert cache_info().n_libraries == 0
    # as a user runs it: FORMLEARN_CACHE=$PWD/cc formlearn cache clear
    r = subprocess.run([sys.executable, "-m", "formlearn_sym.cli", "cache", "clear"], cwd=REPO,
                       capture_output=True, text=True, timeout=HANG_S)
    assert r.returncode == 0, r.stderr
    assert {p: p.read_bytes() for p in precious if p.exists()} == before
    assert (cache / sub).is_symlink()


def test_cache_clear_removes_only_what_the_cache_wrote(cache, tmp_path):
    cache.mkdir()
    # named like a library but without the checksum file the cache writes beside each
    (cache / "mine_0123456789abcdef0123.so").write_bytes(b"mine")
    # a checksum file that does not name its library, and an index lookalike without one
    (cache / "two_0123456789abcdef0123.so").write_bytes(b"mine")
    (cache / "two_0123456789abcdef0123.so.sha256").write_text("abc  other.so\n")
    (cache / "index").mkdir()
    (cache / "index" / ("lib_" + "1" * 40 + ".idx")).write_text("not an entry\n")
    ours = _lookalike(cache, "ours_0123456789abcdef0123.so")
    outside = tmp_path / "outside.so"
    outside.write_bytes(b"keep")
    (cache / "link_0123456789abcdef0123.so").symlink_to(outside)
    gone = clear_cache()
    assert gone.n_libraries == 1 and not ours.exists()
    left = sorted(str(p.relative_to(cache)) for p in cache.rglob("*"))
    assert left == ["index", "index/lib_" + "1" * 40 + ".idx", "link_0123456789abcdef0123.so",
                    "mine_0123456789abcdef0123.so", "two_0123456789abcdef0123.so",
                    "two_0123456789abcdef0123.so.sha256"]
    assert outside.read_bytes() == b"keep"


def test_the_index_is_never_written_through_a_link(cache, tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    cache.mkdir()
    (cache / "index").symlink_to(victim)
    index_put("lib", "a" * 40, "x 1")
    assert list(victim.iterdir()) == []


def _repoint(cache: Path, key_of: Path, to: Path) -> None:
    """Rewrite the index entry naming ``key_of`` to name ``to``, with a valid checksum."""
    for idx in (cache / "index").glob("lib_*.idx"):
        head, _, text = idx.read_text().partition("\n")
        if text.split()[0] == key_of.name:
            key = idx.name[len("lib_"):-len(".idx")]
            index_put("lib", key, f"{to.name} {text.split()[1]}")
            return
    raise AssertionError(f"no index entry names {key_of.name}")


@needs_cc
def test_an_index_entry_naming_another_library_is_not_trusted(cache):
    _, two = compile_functions([_square(k=2.0)], "sq", with_forward=False)
    _, three = compile_functions([_square(k=3.0)], "sq", with_forward=False)
    assert two.library != three.library
    _repoint(cache, two.library, three.library)  # checksum valid, library another one's
    with pytest.warns(CacheWarning, match="does not hold its functions"):
        f, info = compile_functions([_square(k=2.0)], "sq", with_forward=False)
    assert float(f["sq"](3.0)) == 18.0  # 2 x 3^2, not the other library's 27
    assert info.library == two.library
    # and the entry is repaired: the next run trusts it again, silently
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)
        f, info = compile_functions([_square(k=2.0)], "sq", with_forward=False)
    assert info.cached and float(f["sq"](3.0)) == 18.0


# ------------------------------------------------------------------- the lowrank libraries


@pytest.fixture(scope="module")
def small():
    """``scaled`` on a 4×4×4 lattice: its lowrank libraries build in a few seconds."""
    from formlearn_sym.scenario import load_preset

    return load_preset("scaled").with_updates({"rbf.nodes": [4, 4, 4],
                                               "rbf.widths": [1.5, 1.5, 0.05]})


@needs_cc
def test_a_lowrank_index_entry_naming_another_library_is_rebuilt(cache, small):
    from formlearn_sym.solver.lowrank.build import build_lowrank
    from formlearn_sym.network.assembly import build_network

    first = build_lowrank(build_network(small, "learning"))
    loop = Path(first.loop._name)
    # the kernels' entry now names the loop's library (valid checksum, no lr_axes in it)
    _repoint(cache, first.info.library, loop)
    with pytest.warns(CacheWarning, match="does not hold its functions"):
        again = build_lowrank(build_network(small, "learning"))
    assert again.address("lr_axes") and again.address("lr_rest")
    assert Path(again.kernels._name) == first.info.library


@needs_cc
def test_a_cache_clear_between_build_and_load_rebuilds_the_lowrank_libraries(cache, small,
                                                                             monkeypatch):
    import formlearn_sym.solver.lowrank.build as lb
    from formlearn_sym.network.assembly import build_network
    from formlearn_sym.solver.engine import _lowrank_built

    real, calls = lb._load_library, []

    def cleared_first(*args):
        calls.append(1)
        if len(calls) == 1:
            clear_cache()  # `formlearn cache clear` in another shell, at the worst moment
        return real(*args)

    monkeypatch.setattr(lb, "_load_library", cleared_first)
    net = build_network(small, "learning")
    so = small.solver
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        got = _lowrank_built(net, so, "auto")
    msgs = [str(w.message) for w in rec]
    assert got is so, msgs  # the lowrank settings as given, not the BDF fallback
    assert not any("did not build" in m for m in msgs), msgs
    assert any("removed from the compile cache" in m for m in msgs), msgs
    assert lb.built_libraries(net)  # built, loaded and kept


@needs_cc
def test_library_holds_compares_values_not_only_names(cache):
    _, two = compile_functions([_square(k=2.0)], "sq", with_forward=False)
    assert flc.library_holds(two.library, [_square(k=2.0)])
    assert not flc.library_holds(two.library, [_square(k=2.0 + 1e-3)])
    assert not flc.library_holds(two.library, [_square("other")])
    assert not flc.library_holds(two.library, symbols=("jac_sq",))
    x = ca.SX.sym("x", 2)
    assert not flc.library_holds(two.library, [ca.Function("sq", [x], [x])])  # sparsity
    assert not flc.library_holds(Path(os.devnull), [_square()])
    np.testing.assert_equal(flc.library_holds(two.library, same_as={"sq": _square(k=2.0)}), True)
