"""The compile cache (formlearn_sym.solver.compile): location, verification, repair, cleaning.

A corrupted library must never be loaded (a truncated one kills the process with
SIGBUS), so the corruption cases run in a child process: a crash there fails the test
instead of ending the test session.
"""

import json
import os
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import casadi as ca
import pytest

from timing import HANG_S

from formlearn_sym.solver import compile as flc
from formlearn_sym.solver.compile import (CacheWarning, cache_dir, cache_info, clear_cache,
                                   compile_functions, compiler_available)

needs_cc = pytest.mark.skipif(not compiler_available(), reason="no C compiler")
ROOT = Path(__file__).resolve().parents[1]


def _square(name="sq", k=2.0):
    x = ca.SX.sym("x")
    return ca.Function(name, [x], [k * x * x], ["x"], ["y"])


def _child(code: str, cache: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, FORMLEARN_CACHE=str(cache), PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, env=env, timeout=HANG_S, cwd=str(ROOT))


_LOAD = """
    import json, warnings
    import casadi as ca
    from formlearn_sym.solver.compile import compile_functions
    x = ca.SX.sym("x")
    f = ca.Function("sq", [x], [2.0 * x * x], ["x"], ["y"])
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        loaded, info = compile_functions([f], "sq", with_forward=False)
    print(json.dumps({"y": float(loaded["sq"](3.0)), "cached": info.cached,
                      "warnings": [str(m.message) for m in w]}))
"""


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A cache folder with the library of ``sq`` and, as a decoy, that of ``cube``."""
    if not compiler_available():
        pytest.skip("no C compiler")
    root = tmp_path_factory.mktemp("cache")
    _, a = compile_functions([_square()], "sq", directory=root, with_forward=False)
    x = ca.SX.sym("x")
    _, b = compile_functions([ca.Function("sq", [x], [x ** 3], ["x"], ["y"])], "cube",
                             directory=root, with_forward=False)
    return root, a.library, b.library


@needs_cc
@pytest.mark.parametrize("damage", ["truncated", "empty", "garbage", "swapped", "swapped_pair",
                                    "no_checksum"])
def test_a_bad_cached_library_is_rebuilt(built, tmp_path, damage):
    src_root, lib_a, lib_b = built
    root = tmp_path / "cache"
    shutil.copytree(src_root, root)
    lib = root / lib_a.name
    side = root / (lib_a.name + ".sha256")
    data = lib.read_bytes()
    if damage == "truncated":
        lib.write_bytes(data[: len(data) // 2])
    elif damage == "empty":
        lib.write_bytes(b"")
    elif damage == "garbage":
        lib.write_bytes(os.urandom(len(data)))
    elif damage == "swapped":  # another valid library under this name
        lib.write_bytes(lib_b.read_bytes())
    elif damage == "swapped_pair":  # another library together with its own checksum file
        lib.write_bytes(lib_b.read_bytes())
        side.write_bytes((src_root / (lib_b.name + ".sha256")).read_bytes())
    else:
        side.unlink()
    r = _child(_LOAD, root)
    assert r.returncode == 0, r.stderr  # never a crash (SIGBUS: -7) nor a traceback
    assert "Traceback" not in r.stderr
    out = json.loads(r.stdout)
    assert out["y"] == 18.0  # 2 * 3², the function of this entry, not the decoy x³
    assert not out["cached"]
    assert len(out["warnings"]) == 1 and "rebuilding" in out["warnings"][0]
    assert "\n" not in out["warnings"][0]  # one line
    # repaired: the next load is silent and cached
    again = json.loads(_child(_LOAD, root).stdout)
    assert again == {"y": 18.0, "cached": True, "warnings": []}


@needs_cc
def test_an_intact_cached_library_is_reused_silently(built, tmp_path):
    root = tmp_path / "cache"
    shutil.copytree(built[0], root)
    out = json.loads(_child(_LOAD, root).stdout)
    assert out == {"y": 18.0, "cached": True, "warnings": []}


@needs_cc
@pytest.mark.parametrize("how", ["under_a_file", "read_only"])
def test_an_unwritable_cache_falls_back_to_a_temporary_one(tmp_path, monkeypatch, how):
    if how == "read_only":
        if os.geteuid() == 0:
            pytest.skip("root writes into read-only folders")
        root = tmp_path / "ro"
        root.mkdir()
        root.chmod(0o555)
    else:
        (tmp_path / "file").write_text("not a folder")
        root = tmp_path / "file" / "cache"
    monkeypatch.setattr(flc, "_fallback_root", None)
    with pytest.warns(CacheWarning, match="not writable") as rec:
        loaded, info = compile_functions([_square()], "sq", directory=root, with_forward=False)
    assert len(rec) == 1
    assert float(loaded["sq"](3.0)) == 18.0
    assert info.library.parent == flc._fallback_root
    assert not str(info.library).startswith(str(root))
    shutil.rmtree(flc._fallback_root)


@needs_cc
def test_a_long_name_gives_a_short_file_name(tmp_path):
    # 240 characters: "<name>_<hash>.so" would exceed the 255-byte limit of a file name
    loaded, info = compile_functions([_square()], "n" * 240, directory=tmp_path,
                                     with_forward=False)
    assert float(loaded["sq"](1.5)) == 4.5
    assert len(info.library.name) == flc.NAME_PREFIX_CHARS + len("_") + 20 + len(".so")


def test_cache_dir_order(monkeypatch, tmp_path):
    monkeypatch.delenv("FORMLEARN_CACHE", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    assert cache_dir() == Path.home() / ".cache" / "formlearn_sym"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "formlearn_sym"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/xdg")  # not absolute: ignored (XDG spec)
    assert cache_dir() == Path.home() / ".cache" / "formlearn_sym"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("FORMLEARN_CACHE", str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"


@needs_cc
def test_cache_info_and_clear_touch_only_our_files(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv("FORMLEARN_CACHE", str(root))
    _, info = compile_functions([_square()], "sq", with_forward=False)
    _, info2 = compile_functions([_square("sq", 3.0)], "sq", with_forward=False)
    (root / "export").mkdir()
    exported = root / "export" / "libfl_blocks_0123456789abcdef.so"
    exported.write_bytes(b"x" * 10)
    from formlearn_sym.solver.compile import install_library

    install_library(exported, exported)  # as the export build installs it: with its checksum
    outside = tmp_path / "precious_0123456789abcdef0123.so"
    outside.write_bytes(b"keep")
    # named like a library of the cache, but without the checksum the cache writes beside
    # each: not the cache's, left alone
    foreign = {"notes.txt": b"mine", "helper.so": b"mine",
               "sq_0123456789abcdef0123.so.bak": b"mine", "export/README": b"mine",
               "mine_0123456789abcdef0123.so": b"mine"}
    for name, data in foreign.items():
        (root / name).write_bytes(data)
    (root / "link_0123456789abcdef0123.so").symlink_to(outside)
    (root / "sub").mkdir()
    ours = [info.library, info2.library, exported]
    index = sorted((root / "index").glob("*.idx"))  # one fast-key entry per library built
    assert len(index) == 2
    (root / "index" / "notes.txt").write_bytes(b"mine")
    expected_bytes = sum(p.stat().st_size for p in ours) + sum(
        Path(str(p) + ".sha256").stat().st_size for p in ours) + sum(
        p.stat().st_size for p in index)

    ci = cache_info()
    assert (ci.path, ci.n_libraries, ci.total_bytes) == (root, 3, expected_bytes)
    removed = clear_cache()
    assert (removed.n_libraries, removed.total_bytes) == (3, expected_bytes)
    left = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
    assert left == sorted([*foreign, "export", "index", "index/notes.txt",
                           "link_0123456789abcdef0123.so", "sub"])
    assert outside.read_bytes() == b"keep"
    assert cache_info().n_libraries == 0


def test_clear_cache_of_a_missing_folder_is_empty(tmp_path):
    info = clear_cache(tmp_path / "nothing")
    assert (info.n_libraries, info.total_bytes) == (0, 0)


def test_no_compiler_warns_once_and_suggests_adams_only_when_not_set(scaled, monkeypatch):
    import dataclasses

    import numpy as np

    from formlearn_sym.solver import backend
    from formlearn_sym.network.assembly import build_network
    from formlearn_sym.solver.engine import simulate

    monkeypatch.setenv("CC", "/nonexistent/cc")
    W = np.zeros((scaled.n_agents, scaled.lattice.size, 3))
    for method, hint in (("bdf", True), ("adams", False)):
        monkeypatch.setattr(backend, "_warned_no_compiler", False)
        so = dataclasses.replace(scaled.solver, compile=True, method=method)
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            # two networks and two call sites, as the pipeline's phases
            r1 = simulate(build_network(scaled, "experience"), 0.2, weights=W, settings=so)
            r2 = simulate(build_network(scaled, "oracle"), 0.2, settings=so)
        msgs = [str(w.message) for w in rec if "no C compiler" in str(w.message)]
        assert r1.ok and r2.ok
        assert len(msgs) == 1, msgs
        assert ('method = "adams"' in msgs[0]) is hint


def test_a_failing_compiler_falls_back_to_the_vm(scaled, monkeypatch, tmp_path):
    import dataclasses

    from formlearn_sym.network.assembly import build_network
    from formlearn_sym.solver.engine import simulate

    monkeypatch.setenv("FORMLEARN_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # found on the PATH, fails on every input
    net = build_network(scaled, "oracle")
    so = dataclasses.replace(scaled.solver, compile=True, method="bdf")  # the CVODES backend
    with pytest.warns(RuntimeWarning, match="compiling the network failed") as rec:
        r = simulate(net, 0.2, settings=so)
        simulate(net, 0.2, settings=so)
    assert r.ok and "compile_s" not in r.stats  # the VM ran it
    assert len([w for w in rec if "compiling" in str(w.message)]) == 1  # not retried


@needs_cc
@pytest.mark.slow  # a cold build of every library (~10 s); CI runs -m slow
def test_a_240_character_scenario_name_compiles(scaled, monkeypatch, tmp_path):
    import dataclasses

    from formlearn_sym.network.assembly import build_network
    from formlearn_sym.solver.engine import simulate

    monkeypatch.setenv("FORMLEARN_CACHE", str(tmp_path))
    # two agents: the names are what is tested, and their C compiles in a fraction of the
    # time of five
    sc = dataclasses.replace(scaled, name="n" * 240, agents=scaled.agents[:2],
                             edges=((0, 1, 1.0), (1, 2, 1.0)))
    r = simulate(build_network(sc, "oracle"), 0.2,
                 settings=dataclasses.replace(sc.solver, compile=True, method="bdf"))
    assert r.ok and r.stats["compile_cached"] is False
    # the right-hand side's library and the output map's: both names bounded
    # (named by the structure they hold, not the scenario: at most the prefix and the hash)
    assert max(len(p.name) for p in tmp_path.glob("*.so")) <= flc.NAME_PREFIX_CHARS + 24


_EXPORT_UNIT = "int fl_answer(void) { return 42; }\n"


@needs_cc
@pytest.mark.parametrize("damage", ["truncated", "no_checksum", "garbage"])
def test_a_bad_export_library_is_rebuilt(tmp_path, monkeypatch, damage):
    """export.build's own cache (SIL and test libraries) is verified like the network's."""
    import ctypes

    from formlearn_sym.export.build import build_shared

    monkeypatch.setenv("FORMLEARN_CACHE", str(tmp_path / "cache"))
    gen = tmp_path / "gen"
    gen.mkdir()
    (gen / "fl_unit.c").write_text(_EXPORT_UNIT)
    lib = build_shared(gen, ["fl_unit"])
    side = Path(str(lib) + ".sha256")
    assert side.read_text().split() == [flc._sha256(lib), lib.name]
    if damage == "truncated":
        lib.write_bytes(lib.read_bytes()[:100])
    elif damage == "no_checksum":
        side.unlink()
    else:
        lib.write_bytes(b"\0" * 4096)
    with pytest.warns(CacheWarning, match="failed its checksum"):
        again = build_shared(gen, ["fl_unit"])
    assert again == lib and flc.verified_library(lib)
    assert ctypes.CDLL(str(again)).fl_answer() == 42
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an intact entry is reused without a word
        assert build_shared(gen, ["fl_unit"]) == lib
    assert cache_info().n_libraries == 1


@needs_cc
@pytest.mark.parametrize("source, ok", [("int f(void) { return 7; }\n", True),
                                        ("int f(void) { return 7 }\n", False)])
def test_build_c_source_caches_or_names_the_compiler_error(tmp_path, source, ok):
    # the hand-written C of lowrank/ and fused/ goes through this: a build is cached and
    # checksummed like the generated libraries; a compiler error is a CompileError with gcc's
    # message, which the callers turn into their fallback
    src = tmp_path / "hand.c"
    src.write_text(source)
    flags = ("-O2", "-fPIC", "-shared")
    if not ok:
        with pytest.raises(flc.CompileError, match=r"failed on hand\.c(.|\n)*error"):
            flc.build_c_source(src, "hand", flags, tmp_path / "cache")
        return
    first = flc.build_c_source(src, "hand", flags, tmp_path / "cache")
    again = flc.build_c_source(src, "hand", flags, tmp_path / "cache")
    assert not first.cached and again.cached and again.library == first.library
    assert flc.verified_library(first.library)
    import ctypes

    assert ctypes.CDLL(str(first.library)).f() == 7
