"""Fault injection on the outputs: hostile folders, manifests, signals, kill -9, a second run.

Every test here reproduces a defect of the earlier code (files deleted outside the output
folder, C injected through a path, a re-run destroying good knowledge, SIGTERM losing a
run, two runs mixing their files) and checks that the folder is either the previous
complete run or the new one, never a mix, and that the user sees one line, not a traceback.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from timing import HANG_S, cpu_clock

from formlearn_sym.errors import ExitCode, KnowledgeError, OutputError
from formlearn_sym.export import codegen as cg
from formlearn_sym.learning.phases import Knowledge, plant_hash
from formlearn_sym.outdir import commit_run_set, member, new_staging_dir, resume_commit
from formlearn_sym.scenario import load_preset

REPO = Path(__file__).resolve().parents[1]
# a short but complete run: learning just longer than the averaging window (2 periods)
SHORT = ["--duration", "130", "--experience-duration", "2", "--no-figures", "--no-progress"]


def _cli(*argv: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "formlearn_sym.cli", *argv], cwd=kw.pop("cwd", REPO),
                          capture_output=True, text=True, timeout=kw.pop("timeout", HANG_S), **kw)


def _start(*argv: str, cwd=REPO) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "formlearn_sym.cli", *argv], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _wait_for(pred, timeout=HANG_S) -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError("condition not reached")
        time.sleep(0.05)


def _staging(out: Path) -> list[Path]:
    return list(out.glob(".formlearn-staging-*"))


@contextlib.contextmanager
def _tmpfs(path: Path, size: str):
    """A small tmpfs at ``path`` (root only); skips the test where mounting is impossible."""
    path.mkdir()
    if os.geteuid() != 0:
        pytest.skip("needs root to mount a tmpfs")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True)
    if r.returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


# ----------------------------------------------------------------------------- codegen

@pytest.fixture(scope="module")
def scaled():
    return load_preset("scaled")


@pytest.mark.parametrize("bad_name", ["../victim.txt", "{victim}", "sub/../../victim.txt", ".."])
def test_codegen_old_manifest_cannot_delete_outside(tmp_path, scaled, bad_name):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "gen"
    out.mkdir()
    name = bad_name.format(victim=victim)
    (out / "manifest.json").write_text(json.dumps({"files": {name: "x"}}))
    cg.generate(scaled, out)
    assert victim.read_text() == "precious"
    assert (out / "fl_blocks.c").is_file()


def test_codegen_removes_only_its_own_stale_files(tmp_path, scaled):
    out = tmp_path / "gen"
    cg.generate(scaled, out)
    (out / "old_unit.c").write_text("/* from an older generation */")
    (out / "notes.txt").write_text("mine")
    m = json.loads((out / "manifest.json").read_text())
    m["files"]["old_unit.c"] = "x"
    m["files"]["notes.txt"] = "x"  # not a generated suffix: kept
    (out / "manifest.json").write_text(json.dumps(m))
    cg.generate(scaled, out)
    assert not (out / "old_unit.c").exists()
    assert (out / "notes.txt").read_text() == "mine"


def test_codegen_corrupt_old_manifest_is_replaced(tmp_path, scaled):
    out = tmp_path / "gen"
    out.mkdir()
    (out / "manifest.json").write_text("{not json")
    with pytest.warns(RuntimeWarning, match="unreadable"):
        cg.generate(scaled, out)
    assert json.loads((out / "manifest.json").read_text())["format"] == cg.MANIFEST_FORMAT


@pytest.mark.parametrize("path", ["/tmp/a*/b.toml", "x.toml\n#include <evil.h>\n/*",
                                  "caf\u00e9*/ int evil;"])
def test_codegen_header_escapes_user_text(tmp_path, scaled, path):
    cg.generate(scaled, tmp_path / "gen", source={"file": path})
    head = (tmp_path / "gen" / "formlearn_fw.h").read_text()
    first, rest = head.split("*/", 1)  # the opening comment block and the code after it
    assert "evil" not in rest and first.count("/*") == 1 and head.isascii()
    assert not any(line.lstrip().startswith("#include <evil") for line in head.splitlines())


def test_c_comment_safe():
    # hand-checked: every closer/opener broken, control and non-ASCII characters replaced
    assert cg.c_comment_safe("a*/b/*c\nd\u00e9") == "a*_/b/_*c?d?"
    assert cg.c_comment_safe("*/*/") == "*_/_*_/"  # the "/*" the first fix exposes is broken too
    assert len(cg.c_comment_safe("x" * 500)) == 200


def test_codegen_disk_full_leaves_folder_unchanged(tmp_path, scaled):
    with _tmpfs(tmp_path / "small", "2m") as small:
        out = small / "gen"
        cg.generate(scaled, out)
        before = {p.name: _sha(p) for p in out.iterdir() if p.is_file()}
        st = os.statvfs(small)  # leave 200 kB: less than one generation (about 1 MB)
        (small / "filler").write_bytes(b"\0" * (st.f_bavail * st.f_frsize - 200_000))
        with pytest.raises(OutputError, match="space"):
            cg.generate(scaled, out, source={"preset": "scaled", "note": "second"})
        after = {p.name: _sha(p) for p in out.iterdir() if p.is_file()}
        assert after == before and not _staging(out)


def test_codegen_cli_refusals(tmp_path, capsys):
    import argparse

    def run(*argv):
        ap = argparse.ArgumentParser()
        cg.add_codegen_arguments(ap)
        return cg.codegen_command(ap.parse_args(list(argv)))

    (tmp_path / "afile").write_text("x")
    assert run("--out", str(tmp_path / "afile")) == ExitCode.BAD_INPUT
    assert "not a folder" in capsys.readouterr().err
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("x")
    assert run("--out", str(foreign)) == ExitCode.BAD_INPUT
    assert "foreign folder" in capsys.readouterr().err
    assert (foreign / "thesis.tex").read_text() == "x" and len(list(foreign.iterdir())) == 1
    # the committed generated/ is under git: refused without --force
    assert run("--out", str(REPO / "generated")) == ExitCode.BAD_INPUT
    assert "version control" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # --out is required
        run("--preset", "scaled")


def test_codegen_cli_without_weights_does_not_announce_27(tmp_path, capsys):
    import argparse

    ap = argparse.ArgumentParser()
    cg.add_codegen_arguments(ap)
    assert cg.codegen_command(ap.parse_args(["--out", str(tmp_path / "g")])) == 0
    out = capsys.readouterr().out
    assert "constant-weight controller (27) per agent" not in out
    assert "(27) not emitted" in out


# ----------------------------------------------------------------------------- knowledge

def _write_npz(path: Path, **arrays):
    np.savez(path, **arrays)


def _lattice_fields(sc):
    lat = sc.lattice
    return dict(lattice_lower=np.array(lat.lower), lattice_upper=np.array(lat.upper),
                lattice_nodes=np.array(lat.nodes), lattice_widths=np.array(lat.widths))


@pytest.mark.parametrize("W, match", [
    ("a string", "real numbers"),
    (0.0, "shape"),
    (np.zeros((5, 512, 3), complex), "real numbers"),
    (np.zeros((5, 512, 3), bool), "real numbers"),
])
def test_knowledge_malformed_W_bar(tmp_path, scaled, W, match):
    _write_npz(tmp_path / "w.npz", W_bar=np.asarray(W), **_lattice_fields(scaled))
    with pytest.raises(KnowledgeError, match=match):
        Knowledge.load(tmp_path / "w.npz", scaled)


def test_knowledge_lattice_nodes_must_be_integers(tmp_path, scaled):
    f = _lattice_fields(scaled)
    f["lattice_nodes"] = np.array([8.9, 8, 8])
    _write_npz(tmp_path / "w.npz", W_bar=np.zeros((5, 512, 3)), **f)
    with pytest.raises(KnowledgeError, match="integers"):
        Knowledge.load(tmp_path / "w.npz", scaled)


def test_knowledge_decompression_bomb_is_refused_unread(tmp_path, scaled):
    # 400 MB of zeros compress to < 1 MB; the member's declared size is checked first
    import zipfile

    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        with zf.open("W_bar.npy", "w", force_zip64=True) as fh:
            np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False,
                                                      "shape": (5, 512, 3 * 6400)})
            chunk = b"\0" * 2**20
            for _ in range(400):
                fh.write(chunk)
        for k, v in _lattice_fields(scaled).items():
            with zf.open(f"{k}.npy", "w") as fh:
                np.lib.format.write_array(fh, v)
    assert path.stat().st_size < 5 * 2**20
    with pytest.raises(KnowledgeError, match="uncompressed"):
        Knowledge.load(path, scaled)
    with pytest.raises(KnowledgeError, match="uncompressed"):
        Knowledge.load(path)  # without a scenario the general cap applies


def test_knowledge_from_other_plants_is_refused_unless_accepted(tmp_path, scaled):
    import dataclasses

    other = dataclasses.replace(scaled, agents=tuple(
        dataclasses.replace(a, delta=("0", "0", "0")) for a in scaled.agents))
    assert plant_hash(other) != plant_hash(scaled)
    k = Knowledge(np.zeros((5, 512, 3)), other.lattice, (0.0, 1.0), other.name,
                  other.structure_hash(), plant_hash(other))
    k.save(tmp_path / "w.npz")
    with pytest.raises(KnowledgeError, match=f"plant hash {plant_hash(other)}.*{plant_hash(scaled)}"):
        Knowledge.load(tmp_path / "w.npz", scaled)
    with pytest.warns(RuntimeWarning, match="used anyway"):
        Knowledge.load(tmp_path / "w.npz", scaled, accept_foreign=True)
    # another solver or gains is not another plant
    same_plant = dataclasses.replace(scaled, solver=dataclasses.replace(scaled.solver, method="adams"))
    assert plant_hash(same_plant) == plant_hash(scaled)


def test_knowledge_save_is_deterministic_and_round_trips(tmp_path, scaled):
    W = np.random.default_rng(1).normal(size=(5, 512, 3))
    k = Knowledge(W, scaled.lattice, (1.0, 2.0), "s", "h", plant_hash(scaled), "test")
    k.save(tmp_path / "a.npz")
    k.save(tmp_path / "b.npz")
    assert _sha(tmp_path / "a.npz") == _sha(tmp_path / "b.npz")
    back = Knowledge.load(tmp_path / "a.npz", scaled)
    np.testing.assert_array_equal(back.W_bar, W)  # stored as float64: exact
    assert (back.window, back.plant_hash, back.source) == ((1.0, 2.0), plant_hash(scaled), "test")


# ----------------------------------------------------------------------------- file modes

def test_outputs_follow_the_umask(tmp_path):
    from formlearn_sym.io import atomic_write_text

    old = os.umask(0o022)
    try:
        p = atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert (p.stat().st_mode & 0o777) == 0o644


# ----------------------------------------------------------------------------- run folders

def _fake_run(folder: Path, status: str, tag: str, figures: bool = True) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "summary.json").write_text(json.dumps({"status": status, "tag": tag}))
    (folder / "weights.npz").write_text(tag)
    if figures:
        (folder / "figures").mkdir(exist_ok=True)
        (folder / "figures" / "fig4.png").write_text(tag)


NAMES = ("summary.json", "results.npz", "weights.npz", "scenario.json", "figures", "report.html")


@pytest.mark.parametrize("old, new, kept_previous", [("ok", "ok", False), ("ok", "diverged", True),
                                                      ("diverged", "interrupted", False)])
def test_commit_keeps_the_last_good_run(tmp_path, old, new, kept_previous):
    out = tmp_path / "run"
    _fake_run(out, old, "old")
    (out / "my_notes.txt").write_text("mine")
    stage = new_staging_dir(out)
    _fake_run(stage, new, "new", figures=False)
    commit_run_set(out, stage, NAMES, keep_previous=(old == "ok" and new != "ok"))
    assert json.loads((out / "summary.json").read_text())["tag"] == "new"
    assert (out / "weights.npz").read_text() == "new"
    assert not (out / "figures").exists()  # the new run made none: no stale figures
    assert (out / "my_notes.txt").read_text() == "mine"
    assert (out / "previous").exists() == kept_previous
    if kept_previous:
        assert (out / "previous" / "weights.npz").read_text() == "old"
        assert (out / "previous" / "figures" / "fig4.png").read_text() == "old"
    assert not _staging(out)


def test_commit_interrupted_half_way_is_finished_by_the_next_owner(tmp_path, monkeypatch):
    out = tmp_path / "run"
    _fake_run(out, "ok", "old")
    stage = new_staging_dir(out)
    _fake_run(stage, "diverged", "new")
    import formlearn_sym.outdir as od

    real, calls = os.replace, []

    def dying_replace(a, b):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # killed between two moves
        return real(a, b)

    monkeypatch.setattr(od.os, "replace", dying_replace)
    with pytest.raises(KeyboardInterrupt):
        commit_run_set(out, stage, NAMES, keep_previous=True)
    monkeypatch.setattr(od.os, "replace", real)
    resume_commit(out)
    assert json.loads((out / "summary.json").read_text())["tag"] == "new"
    assert (out / "previous" / "weights.npz").read_text() == "old"
    assert (out / "figures" / "fig4.png").read_text() == "new"
    assert not (out / ".formlearn-commit.json").exists() and not _staging(out)


@pytest.mark.parametrize("name, ok", [("summary.json", True), ("../x", False), ("/etc/passwd", False),
                                      (".hidden", False), ("a/b", False), ("", False)])
def test_member_stays_inside(tmp_path, name, ok):
    assert (member(tmp_path, name) is not None) == ok


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    """One complete short run (compiles once; later runs use the cache)."""
    out = tmp_path_factory.mktemp("good") / "run"
    r = _cli("run", "--out", str(out), *SHORT)
    assert r.returncode == 0, r.stderr
    return out


def _copy_run(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".formlearn*"))
    return dst


# SIGTERM in the default run; SIGHUP and SIGINT take the same path (8-12 s each; CI runs -m slow)
@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGHUP, marks=pytest.mark.slow),
                                 pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_signal_during_rerun_keeps_partial_and_previous(tmp_path, good_run, sig):
    out = _copy_run(good_run, tmp_path / "run")
    good_w = _sha(out / "weights.npz")
    p = _start("run", "--out", str(out), "--duration", "6000", "--no-figures", "--no-progress")
    _wait_for(lambda: any((s / "summary.json").exists() for s in _staging(out)))
    # inside the learning phase's integration: building the networks and finding the cached
    # libraries takes 1-4 s on a loaded machine and a signal then ends the run before any
    # sample exists; the 6000 s phase itself lasts 12-30 s with the preset's lowrank method
    # (2000 s, the earlier figure, could end within the 6 s)
    time.sleep(6.0)
    p.send_signal(sig)
    _, err = p.communicate(timeout=HANG_S)
    assert p.returncode == 128 + sig, err
    assert "Traceback" not in err and f"interrupted by {signal.Signals(sig).name}" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["diagnosis"]["signal"] == sig
    with np.load(out / "results.npz") as z:
        assert z["learning/time"].size > 0
    assert _sha(out / "previous" / "weights.npz") == good_w  # the good knowledge survives
    assert not _staging(out)


def test_kill_9_during_rerun_leaves_previous_run_intact(tmp_path, good_run):
    out = _copy_run(good_run, tmp_path / "run")
    before = {p.name: _sha(p) for p in out.iterdir() if p.is_file()}
    p = _start("run", "--out", str(out), "--duration", "2000", "--no-figures", "--no-progress")
    _wait_for(lambda: any((s / "summary.json").exists() for s in _staging(out)))
    time.sleep(1.0)
    p.kill()
    p.communicate(timeout=HANG_S)
    after = {p.name: _sha(p) for p in out.iterdir() if p.is_file() and not p.name.startswith(".")}
    assert after == {k: v for k, v in before.items() if not k.startswith(".")}
    # the next run cleans up after the killed one and completes
    r = _cli("run", "--out", str(out), *SHORT)
    assert r.returncode == 0, r.stderr
    assert not _staging(out)


@pytest.mark.slow  # a 2000 s run held busy (~13 s); CI runs -m slow
def test_second_run_into_a_busy_folder_is_refused(tmp_path):
    out = tmp_path / "run"
    # the first run must outlive the second one's start-up (imports, 1-2 s loaded): 2000 s of
    # learning take about 4 s; SHORT's 130 s could end first
    p = _start("run", "--out", str(out), "--duration", "2000", *SHORT[2:])
    try:
        _wait_for(lambda: (out / ".formlearn.owner").exists())
        r = _cli("run", "--out", str(out), *SHORT)
        assert r.returncode == ExitCode.BAD_INPUT
        assert f"in use by pid {p.pid}" in r.stderr and "Traceback" not in r.stderr
    finally:
        _, err = p.communicate(timeout=HANG_S)
    assert p.returncode == 0, err
    assert json.loads((out / "summary.json").read_text())["status"] == "ok"


def test_rerun_without_figures_leaves_no_stale_figures(tmp_path, good_run):
    out = _copy_run(good_run, tmp_path / "run")
    (out / "figures").mkdir(exist_ok=True)
    (out / "figures" / "fig4_observer.png").write_bytes(b"old")
    r = _cli("run", "--out", str(out), *SHORT)
    assert r.returncode == 0, r.stderr
    assert not (out / "figures").exists()


@pytest.mark.parametrize("kind", ["file", "readonly"])
def test_unusable_out_is_one_line_exit_2(tmp_path, kind):
    if kind == "file":
        out = tmp_path / "afile"
        out.write_text("x")
        ctx = contextlib.nullcontext()
    else:
        ctx = _tmpfs(tmp_path / "ro", "1m")
    with ctx:
        if kind == "readonly":
            subprocess.run(["mount", "-o", "remount,ro", str(tmp_path / "ro")], check=True)
            out = tmp_path / "ro"
        r = _cli("run", "--out", str(out), *SHORT)
    assert r.returncode == ExitCode.BAD_INPUT
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_disk_full_during_run_leaves_folder_as_it_was(tmp_path, good_run):
    with _tmpfs(tmp_path / "small", "1m") as small:
        out = small / "run"
        out.mkdir()
        (out / "summary.json").write_text(json.dumps({"status": "ok", "tag": "old"}))
        r = _cli("run", "--out", str(out), *SHORT)
        assert r.returncode == ExitCode.BAD_INPUT, r.stderr
        assert "Traceback" not in r.stderr and "space" in r.stderr
        assert json.loads((out / "summary.json").read_text())["tag"] == "old"
        assert not _staging(out)


def test_internal_error_is_one_line_exit_4_with_a_log(tmp_path):
    # a bug (simulated by a broken plot module on the path) must not print a traceback
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "sitecustomize.py").write_text(
        "import formlearn_sym.run.pipeline as p\n"
        "def boom(*a, **k):\n    raise ZeroDivisionError('simulated bug')\n"
        "p.run_pipeline = boom\n")
    env = dict(os.environ, PYTHONPATH=f"{shim}{os.pathsep}{REPO}")
    r = _cli("run", "--out", str(tmp_path / "run"), *SHORT, env=env)
    assert r.returncode == ExitCode.BUG
    assert "Traceback" not in r.stderr and "internal error" in r.stderr
    log = r.stderr.rsplit("traceback in ", 1)[1].strip()
    assert "ZeroDivisionError: simulated bug" in Path(log).read_text()
    Path(log).unlink()


@pytest.mark.parametrize("argv", [["--duration", "1e9"], ["--duration", "200", "--max-memory-gb", "0.001"]])
def test_run_over_the_memory_limit_is_refused_before_anything_is_written(tmp_path, argv):
    out = tmp_path / "run"
    clock = cpu_clock()
    r = _cli("run", "--out", str(out), "--no-figures", *argv)
    assert r.returncode == ExitCode.BAD_INPUT and "GB" in r.stderr and "Traceback" not in r.stderr
    assert clock.elapsed() < 60 and not out.exists()  # CPU: refused before simulating


def test_max_memory_gb_holds_for_its_own_run_only(tmp_path, monkeypatch, capsys):
    """--max-memory-gb is an argument of the run, not a change of the process' environment:
    a second run in the same process (a notebook, a test) has the default limit again."""
    from formlearn_sym.cli.main import main
    from formlearn_sym.errors import ScenarioError
    from formlearn_sym.run.pipeline import run_pipeline

    monkeypatch.delenv("FORMLEARN_MAX_MEMORY_GB", raising=False)
    small = ["run", "--no-figures", "--no-progress", "--duration", "200"]
    assert main([*small, "--out", str(tmp_path / "a"), "--max-memory-gb", "0.001"]) == ExitCode.BAD_INPUT
    assert "GB" in capsys.readouterr().err and not (tmp_path / "a").exists()
    assert "FORMLEARN_MAX_MEMORY_GB" not in os.environ
    with pytest.raises(ScenarioError, match="GB"):
        run_pipeline(load_preset("scaled"), tmp_path / "b", duration=200, max_memory_gb=0.001,
                     progress=False, log=lambda *a: None)
    assert not (tmp_path / "b").exists()


def test_file_error_after_results_keeps_them(tmp_path, monkeypatch):
    """A file error late in a run (here: writing the figures) keeps what was computed."""
    import formlearn_sym.results.plots as plots
    from formlearn_sym.run.pipeline import run_pipeline

    def no_space(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(plots, "write_figures", no_space)
    out = tmp_path / "run"
    with pytest.raises(OutputError, match="status"):
        run_pipeline(load_preset("scaled"), out, duration=130, experience_duration=2,
                     progress=False, log=lambda *a: None)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "No space" in s["diagnosis"]["reason"]
    assert (out / "weights.npz").is_file() and (out / "results.npz").is_file()
    assert not _staging(out)
