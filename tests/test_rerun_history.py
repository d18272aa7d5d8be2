"""Re-runs into a folder that holds a complete run: the last complete run is never lost.

Issue 24: two failed re-runs in a row deleted the only complete run (the second failure,
finding a failed run in the folder, dropped ``previous/``), and a refusal after staging
(exit 2) moved the complete run away and left ``summary.json`` saying ``"running"``. Every
test starts from one short complete run (adams on the virtual machine: a few seconds) and
re-runs into a copy of it.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from timing import HANG_S

from formlearn_sym.errors import ExitCode
from formlearn_sym.outdir import commit_run_set, new_staging_dir

REPO = Path(__file__).resolve().parents[1]
GOOD = """preset = "scaled"
[solver]
method = "adams"
compile = false
[phases]
window_periods = 0.01
"""
# diverges at t = 0 (every state is beyond the envelope): exit 3 in about a second
BAD = GOOD + "[envelope]\nmax_abs = 1e-3\n"
SHORT = ["--duration", "2", "--experience-duration", "2", "--no-figures", "--no-progress"]


def _cli(*argv, cwd, env=None, timeout=HANG_S, **kw):
    return subprocess.run([sys.executable, "-m", "formlearn_sym.cli", *argv], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})}, **kw)


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _tree(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (lock and owner notes aside) with its SHA-256."""
    return {str(p.relative_to(folder)): _sha(p) for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.startswith(".formlearn")}


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    """One complete short run and the scenario files."""
    d = tmp_path_factory.mktemp("rerun")
    (d / "good.toml").write_text(GOOD)
    (d / "bad.toml").write_text(BAD)
    r = _cli("run", "--scenario", "good.toml", "--out", "R", *SHORT, cwd=d)
    assert r.returncode == 0, r.stderr
    assert json.loads((d / "R" / "summary.json").read_text())["status"] == "ok"
    return d


def _copy(good_run: Path, dst: Path) -> Path:
    for name in ("good.toml", "bad.toml"):
        shutil.copy(good_run / name, dst / name)
    shutil.copytree(good_run / "R", dst / "R", ignore=shutil.ignore_patterns(".formlearn*"))
    return dst / "R"


def _shim(folder: Path) -> dict:
    """PYTHONPATH with a sitecustomize that makes the learning phase raise a bug."""
    shim = folder / "shim"
    shim.mkdir(exist_ok=True)
    (shim / "sitecustomize.py").write_text(
        "import formlearn_sym.run.pipeline as p\n"
        "def boom(*a, **k):\n    raise ZeroDivisionError('simulated bug')\n"
        "p.learn = boom\n")
    return {"PYTHONPATH": f"{shim}{os.pathsep}{REPO}"}


def _failed_rerun(kind: str, folder: Path) -> None:
    """One re-run into ``folder/R`` that fails in the way ``kind`` says."""
    if kind == "diverged":
        r = _cli("run", "--scenario", "bad.toml", "--out", "R", *SHORT, cwd=folder)
        assert r.returncode == ExitCode.DIVERGED, r.stderr
    elif kind == "internal":
        r = _cli("run", "--scenario", "good.toml", "--out", "R", *SHORT, cwd=folder,
                 env=_shim(folder))
        assert r.returncode == ExitCode.BUG, r.stderr
        Path(r.stderr.rsplit("traceback in ", 1)[1].strip()).unlink(missing_ok=True)
    else:  # SIGTERM while the run is staged (before or during its learning phase)
        p = subprocess.Popen([sys.executable, "-m", "formlearn_sym.cli", "run", "--scenario",
                              "good.toml", "--out", "R", "--duration", "2000", *SHORT[2:]],
                             cwd=folder, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        t0 = time.monotonic()
        while not any((s / "summary.json").exists() for s in (folder / "R").glob(".formlearn-staging-*")):
            assert time.monotonic() - t0 < HANG_S and p.poll() is None, "the run never staged"
            time.sleep(0.05)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=HANG_S)
        assert p.returncode == 128 + signal.SIGTERM, err
    assert json.loads((folder / "R" / "summary.json").read_text())["status"] != "ok"


# one kind in the default run; the other two are 12-23 s of re-runs each (CI runs -m slow)
@pytest.mark.parametrize("kind", [pytest.param("diverged", marks=pytest.mark.slow), "internal",
                                  pytest.param("signal", marks=pytest.mark.slow)])
def test_the_last_complete_run_survives_three_failed_reruns(good_run, tmp_path, kind):
    out = _copy(good_run, tmp_path)
    good = {name: _sha(out / name) for name in ("weights.npz", "results.npz", "summary.json")}
    for k in range(3):
        _failed_rerun(kind, tmp_path)
        kept = {name: _sha(out / "previous" / name) for name in good}
        assert kept == good, f"after failed re-run {k + 1} of 3 ({kind})"
        assert json.loads((out / "previous" / "summary.json").read_text())["status"] == "ok"
    assert not list(out.glob(".formlearn-staging-*"))
    # a complete run again replaces it all: the new run is the last complete one
    r = _cli("run", "--scenario", "good.toml", "--out", "R", *SHORT, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert not (out / "previous").exists()


def _limit_address_space(gb: float):
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (int(gb * 2**30), int(gb * 2**30)))
    return limit


@pytest.mark.parametrize("case", ["memory_error_in_the_run", "waves_n_components_1e9"])
def test_a_refusal_exit_2_changes_nothing(good_run, tmp_path, case):
    """Exit 2 leaves the folder as it was: a refusal happens before staging, and an out-of-
    memory error with nothing computed yet removes its staging folder."""
    out = _copy(good_run, tmp_path)
    before = _tree(out)
    if case == "memory_error_in_the_run":
        shim = tmp_path / "shim"
        shim.mkdir()
        (shim / "sitecustomize.py").write_text(
            "import formlearn_sym.run.pipeline as p\n"
            "def oom(*a, **k):\n    raise MemoryError\n"
            "p.learn = oom\n")
        r = _cli("run", "--scenario", "good.toml", "--out", "R", *SHORT, cwd=tmp_path,
                 env={"PYTHONPATH": f"{shim}{os.pathsep}{REPO}"})
        assert "output_dt" not in r.stderr  # the message blames no field it cannot know
    else:
        (tmp_path / "waves.toml").write_text(GOOD + '[waves]\nspectrum = "jonswap"\nHs = 1.0\n'
                                             'Tp = 10.0\ngain = [1.0, 1.0, 0.1]\n'
                                             'n_components = 1000000000\n')
        # the address-space limit of the report: the old code reached it building the sum
        r = _cli("run", "--scenario", "waves.toml", "--out", "R", *SHORT, cwd=tmp_path,
                 preexec_fn=_limit_address_space(6.0))
        assert "waves.n_components" in r.stderr, r.stderr
    assert r.returncode == ExitCode.BAD_INPUT, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert _tree(out) == before
    assert not list(out.glob(".formlearn-*"))  # no staging folder, no journal left


NAMES = ("summary.json", "weights.npz", "figures")


def _fake(folder: Path, status: str, tag: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "summary.json").write_text(json.dumps({"status": status, "tag": tag}))
    (folder / "weights.npz").write_text(tag)


@pytest.mark.parametrize("mode, previous_after", [("move", "old"), ("keep", "older"),
                                                  ("drop", None)])
def test_commit_modes_of_previous(tmp_path, mode, previous_after):
    out = tmp_path / "run"
    _fake(out, "ok", "old")
    _fake(out / "previous", "ok", "older")
    stage = new_staging_dir(out)
    _fake(stage, "diverged", "new")
    commit_run_set(out, stage, NAMES, previous=mode)
    assert json.loads((out / "summary.json").read_text())["tag"] == "new"
    if previous_after is None:
        assert not (out / "previous").exists()
    else:
        assert (out / "previous" / "weights.npz").read_text() == previous_after
    assert not list(out.glob(".formlearn-*"))
