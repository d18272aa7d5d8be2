"""Divergence is diagnosed, nothing computed is lost, outputs are atomic (issue 6).

* ``formlearn run --preset paper`` — the real case: from zero weights the literal
  Section VII setup leaves the lattice within the first second. It must exit 3, stopped
  there, with the diagnosis (time, agent, state) on stderr and in ``summary.json``
  (``"status": "diverged"``), and the partial ``results.npz`` on disk.
* The envelope (``envelope.max_abs``, ``envelope.nu_factor``) and CVODES failures
  (non-finite right-hand side, too many steps) are reported the same way.
* Files are written atomically; Ctrl-C during a run leaves complete, loadable files
  and a ``summary.json`` marked ``"interrupted"``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from timing import HANG_S

from formlearn_sym.io import atomic_savez, atomic_write_bytes, atomic_write_json
from formlearn_sym.network.assembly import build_network
from formlearn_sym.scenario import load_preset
from formlearn_sym.solver.engine import simulate

CLI = [sys.executable, "-m", "formlearn_sym.cli"]


def _load_all(npz: Path) -> dict:
    """Every array of an npz (fails on a truncated or corrupt file)."""
    with np.load(npz, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _child_env():
    env = dict(os.environ)
    env.setdefault("MPLBACKEND", "Agg")
    return env


# ----------------------------------------------------------------------------- the paper preset


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper") / "run"
    r = subprocess.run([*CLI, "run", "--preset", "paper", "--out", str(out), "--no-figures", "--no-progress"],
                       capture_output=True, text=True, timeout=HANG_S, env=_child_env())
    return r, out


def test_paper_exits_3_early(paper_run):
    r, out = paper_run
    assert r.returncode == 3, r.stderr
    # stopped at the divergence, long before the 1000 s phase ends (the subprocess timeout is the
    # hang guard; wall time under load is not asserted)
    s = json.loads((out / "summary.json").read_text())
    assert s["learning"]["duration_s"] < 100.0, s["learning"]
    assert "Traceback" not in r.stderr
    assert "DIVERGED" in r.stderr and "partial results written" in r.stderr


def test_paper_summary_has_the_diagnosis(paper_run):
    r, out = paper_run
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "diverged"
    assert s["learning"]["status"] == "diverged"
    d = s["diagnosis"]
    assert 0.0 <= d["time"] <= 100.0
    assert d["agent"] in range(1, 6)
    assert isinstance(d["state"], str) and d["state"]
    assert isinstance(d["value"], float) and math.isfinite(d["value"])
    assert isinstance(d["reason"], str) and d["reason"]
    assert isinstance(d["solver_stats"], dict) and d["solver_stats"]
    # the one-line report names time, agent and state too
    assert f"in agent {d['agent']}" in r.stderr and d["state"] in r.stderr and "t = " in r.stderr
    if "CVODES failed" in d["reason"]:
        assert d["solver_stats"].get("nsteps", 0) > 0


def test_paper_partial_results_on_disk(paper_run):
    _, out = paper_run
    z = _load_all(out / "results.npz")
    assert str(z["learning/status"]) == "diverged"
    t = z["learning/time"]
    d = json.loads((out / "summary.json").read_text())["diagnosis"]
    assert t.ndim == 1 and t.size >= 1 and t[-1] <= d["time"] + 1e-9
    assert z["learning/eta"].shape == (t.size, 5, 3)
    assert z["learning/nu"].shape == (t.size, 5, 3)
    assert np.all(np.isfinite(z["learning/eta"]))
    assert not (out / "weights.npz").exists()  # no knowledge from a diverged run
    json.loads((out / "scenario.json").read_text())
    assert not list(out.glob(".*.tmp"))


# ----------------------------------------------------------------------------- envelope, CVODES


@pytest.fixture(scope="module")
def scaled():
    return load_preset("scaled")


def test_envelope_max_abs(scaled):
    sc = scaled.with_updates({"envelope.max_abs": 10.0})
    res = simulate(build_network(sc, "experience"), 2.0, weights=np.zeros((5, sc.lattice.size, 3)))
    assert res.status == "diverged" and not res.ok
    d = res.diagnosis
    assert d["time"] == 0.0 and d["agent"] == 1 and d["state"] == "eta[1] (y)" and d["value"] == 18.0
    assert "envelope.max_abs = 10" in d["reason"]
    assert res.time.size == 1  # only the samples before the divergence


@pytest.mark.slow  # a CVODES failure located by bisection (~13 s); CI runs -m slow
def test_non_finite_rhs_reported_with_solver_stats(scaled):
    W = np.full((5, scaled.lattice.size, 3), 1e300)  # τ overflows at once
    sc = scaled.with_updates({"solver.method": "bdf"})  # CVODES' own failure flag is the subject
    res = simulate(build_network(sc, "experience"), 1.0, weights=W)
    assert res.status in ("diverged", "failed")
    d = res.diagnosis
    assert "CVODES failed" in d["reason"] and "RHSFUNC" in d["reason"]
    assert d["agent"] in range(1, 6) and d["state"]
    assert isinstance(d["solver_stats"], dict)


@pytest.mark.slow  # CVODES driven to its step limit (~12 s); CI runs -m slow
def test_too_many_steps_is_a_solver_failure(scaled):
    """A step limit that is too small is not a divergence of the formation: status 'failed'."""
    sc = scaled.with_updates({"solver.max_num_steps": 3, "solver.method": "bdf"})  # CVODES' flag
    res = simulate(build_network(sc, "experience"), 2.0, weights=np.zeros((5, sc.lattice.size, 3)))
    assert res.status == "failed"
    d = res.diagnosis
    assert "CV_TOO_MUCH_WORK" in d["reason"] and "max_num_steps" in d["reason"]
    assert math.isfinite(d["time"])
    assert isinstance(d["solver_stats"], dict) and d["solver_stats"]


# ----------------------------------------------------------------------------- atomic outputs


def test_interrupted_write_keeps_the_previous_file(tmp_path, monkeypatch):
    target = tmp_path / "results.npz"
    atomic_savez(target, {"a": np.arange(3)})
    before = target.read_bytes()

    def boom(fd):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(KeyboardInterrupt):
        atomic_savez(target, {"a": np.arange(10**5)})
    with pytest.raises(KeyboardInterrupt):
        atomic_write_json(tmp_path / "summary.json", {"status": "ok"})
    monkeypatch.undo()
    assert target.read_bytes() == before
    assert _load_all(target)["a"].tolist() == [0, 1, 2]
    assert not (tmp_path / "summary.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.npz"]  # no temp files left


def test_atomic_write_replaces_whole_file(tmp_path):
    p = atomic_write_bytes(tmp_path / "x.bin", b"1" * 1000)
    atomic_write_bytes(p, b"2")
    assert p.read_bytes() == b"2"


# ----------------------------------------------------------------------------- Ctrl-C


def test_ctrl_c_leaves_complete_files(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    # a previous complete run in the same folder
    atomic_savez(out / "results.npz", {"learning/time": np.arange(5.0)})
    atomic_write_json(out / "summary.json", {"status": "ok", "scenario": "previous"})

    proc = subprocess.Popen(
        # bdf: the learning phase must still be running 3 s after it started (lowrank, the
        # preset's auto, finishes 200 s in about that time)
        [*CLI, "run", "--duration", "200", "--method", "bdf", "--no-figures", "--no-progress",
         "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_child_env(),
        # a shell that started pytest in the background may have ignored SIGINT
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        line = proc.stdout.readline()  # "[formlearn] scaled: learning phase ..."
        assert "learning phase" in line, line
        time.sleep(3.0)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=HANG_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert "interrupted" in stderr
    for npz in out.rglob("*.npz"):
        _load_all(npz)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted", summary.get("status")
    assert summary.get("scenario") == "scaled"
    assert "reason" in summary["diagnosis"]
    # results.npz, if the interrupted phase had samples, is this run's (marked), never stale
    if (out / "results.npz").exists():
        z = _load_all(out / "results.npz")
        assert str(z["learning/status"]) == "interrupted"
        assert 0.0 <= z["learning/time"][-1] < 200.0
    assert not (out / "weights.npz").exists()
    assert not list(out.glob(".*.tmp"))


# ----------------------------------------------------------------------------- envelope fast path


def _inside_samples(net, m=30, seed=0):
    rng = np.random.default_rng(seed)
    x = net.initial_state()
    return np.asfortranarray(x[:, None] + 0.01 * rng.normal(size=(x.size, m)))


@pytest.mark.parametrize("mode", ["learning", "experience"])
@pytest.mark.parametrize("value, where, reason", [
    (np.nan, "weight", "non-finite state"), (np.inf, "eta", "non-finite state"),
    (-np.inf, "leader", "non-finite state"), (2e6, "weight", "envelope.max_abs"),
    (-2e6, "eta", "envelope.max_abs"), (None, "nu", "nu_factor")])
def test_envelope_fast_check_finds_the_same_first_sample(scaled, mode, value, where, reason):
    from formlearn_sym.solver.envelope import EnvelopeCheck

    net = build_network(scaled, mode)
    check, lay = EnvelopeCheck(net), net.layout
    X = _inside_samples(net)
    ts = 0.1 * np.arange(1, X.shape[1] + 1)
    assert check(ts, X) is None and check._first_outside(ts, X) is None
    if where == "weight" and not lay.with_weights:
        where = "eta"
    k = {"weight": 17, "eta": lay.field(3, "eta").start + 1, "leader": lay.leader.start + 2,
         "nu": lay.field(2, "nu").start}[where]
    if value is None:  # ν_x of agent 2 beyond nu_factor lattice half-widths of the centre
        value = check.centre[0] + 1.01 * check.nu_limit[0]
    X[k, 11] = value
    X[k, 20] = value  # a later sample outside too: the first one is reported
    d = check(ts, X)
    np.testing.assert_equal(d, check._first_outside(ts, X))  # the full scan (NaN == NaN here)
    assert d["time"] == ts[11] and d["index"] == k and reason in d["reason"]


@pytest.mark.parametrize("compress, method", [(False, 0), (True, 8)])  # ZIP_STORED, ZIP_DEFLATED
def test_atomic_savez_stores_or_deflates(tmp_path, compress, method):
    import zipfile

    a = {"learning/time": np.linspace(0.0, 1.0, 11), "learning/status": np.array("ok")}
    path = atomic_savez(tmp_path / "r.npz", a, compress=compress)
    with zipfile.ZipFile(path) as z:
        assert {i.compress_type for i in z.infolist()} == {method}
    got = np.load(path)
    np.testing.assert_array_equal(got["learning/time"], a["learning/time"])
    assert str(got["learning/status"]) == "ok"
