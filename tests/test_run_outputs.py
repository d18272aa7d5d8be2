"""What a run says and leaves (issue 27, items 5, 10, 13): the builds it compiles with their
size and estimate, a heading in degrees warned about, no lock file left behind, a sweep's
folder refused."""

from __future__ import annotations

import json
import warnings

import pytest

from formlearn_sym.errors import OutputError
from formlearn_sym.outdir import OutputLock
from formlearn_sym.run.pipeline import run_pipeline


def test_every_compiler_run_is_announced_with_size_estimate_and_time(tmp_path, monkeypatch, capsys):
    # a real gcc build into an empty cache: one line before (size, estimate), one after
    from formlearn_sym.cli.notices import compile_notices, estimate_seconds
    from formlearn_sym.solver.compile import build_c_source

    monkeypatch.setenv("FORMLEARN_CACHE", str(tmp_path / "cache"))
    src = tmp_path / "k.c"
    src.write_text("double k(double x) { return 2.0 * x; }\n" * 1 + "/*" + "x" * 20_000 + "*/\n")
    with compile_notices("formlearn run"):
        build_c_source(src, "demo_kernel", ("-O2", "-fPIC", "-shared"), None)
        build_c_source(src, "demo_kernel", ("-O2", "-fPIC", "-shared"), None)  # cached: silent
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2, lines
    n = src.stat().st_size
    assert lines[0] == (f"formlearn run: note: compiling demo_kernel ({n / 1e3:.0f} kB of C; about "
                        f"{estimate_seconds(n):.0f} s here, once: later runs load it from the cache)")
    assert lines[1].startswith("formlearn run: note: compiled demo_kernel in ")


def test_without_the_notices_a_build_prints_nothing(tmp_path, monkeypatch, capsys):
    from formlearn_sym.solver.compile import build_c_source

    monkeypatch.setenv("FORMLEARN_CACHE", str(tmp_path / "cache"))
    src = tmp_path / "k.c"
    src.write_text("double k(double x) { return x; }\n")
    build_c_source(src, "quiet_kernel", ("-O2", "-fPIC", "-shared"), None)
    captured = capsys.readouterr()
    assert captured.err == "" and captured.out == ""  # a library user's program stays quiet


def test_the_estimate_follows_the_last_build(tmp_path, monkeypatch):
    from formlearn_sym.cli import notices

    monkeypatch.setenv("FORMLEARN_CACHE", str(tmp_path / "cache"))
    assert notices.estimate_seconds(300_000) == pytest.approx(300_000 / notices.DEFAULT_RATE)
    notices._keep_rate(100_000, 10.0)  # a slow machine: 10 kB/s
    assert notices.estimate_seconds(300_000) == pytest.approx(30.0)


def test_the_lock_file_is_gone_when_the_command_ends(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    with OutputLock(out, "formlearn run"):
        assert (out / ".formlearn.lock").exists()
        with pytest.raises(OutputError, match="in use by pid"):
            with OutputLock(out, "formlearn run"):
                pass
    assert sorted(p.name for p in out.iterdir()) == []
    with OutputLock(out, "formlearn run"):  # and the folder can be taken again
        pass
    assert not (out / ".formlearn.lock").exists()


def test_a_lock_file_removed_under_a_waiting_process_is_not_shared(tmp_path, monkeypatch):
    # B opens the lock file, A removes it and releases, B's flock then lands on the removed
    # file: B must see that and lock the new one (else B and a third process C would both
    # own the folder)
    import os

    out = tmp_path / "o"
    out.mkdir()
    a = OutputLock(out)
    a.__enter__()
    b = OutputLock(out)
    real_open = os.open
    state = {"done": False}

    def open_then_lose_the_race(path, flags, mode=0o777):
        fd = real_open(path, flags, mode)
        if not state["done"]:
            state["done"] = True
            a.__exit__(None, None, None)  # A finishes between B's open and B's flock
        return fd

    monkeypatch.setattr(os, "open", open_then_lose_the_race)
    b.__enter__()
    monkeypatch.setattr(os, "open", real_open)
    assert os.fstat(b._fd).st_ino == os.stat(out / ".formlearn.lock").st_ino
    with pytest.raises(OutputError):
        OutputLock(out).__enter__()
    b.__exit__(None, None, None)


def test_a_run_refuses_a_sweep_s_folder(tmp_path, scaled):
    (tmp_path / "sweep.csv").write_text("index,key,status\n")
    (tmp_path / "report.html").write_text("the sweep's report")
    with pytest.raises(OutputError, match=r"holds a sweep \(sweep\.csv\)"):
        run_pipeline(scaled, tmp_path, duration=130.0, progress=False, log=lambda *a: None)
    assert (tmp_path / "report.html").read_text() == "the sweep's report"


def test_a_heading_in_degrees_is_warned_before_the_run(scaled, tmp_path):
    import dataclasses

    from formlearn_sym.scenario import ScenarioWarning

    a = scaled.agents[0]
    sc = dataclasses.replace(scaled, agents=(dataclasses.replace(a, eta0=(a.eta0[0], a.eta0[1], 90.0)),
                                             *scaled.agents[1:]))
    (tmp_path / "sweep.csv").write_text("")  # stop right after the warning: nothing runs
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        with pytest.raises(OutputError):
            run_pipeline(sc, tmp_path, progress=False, log=lambda *a: None)
    msgs = [str(x.message) for x in w if issubclass(x.category, ScenarioWarning)]
    assert msgs == ["agents[0].eta0[2] = 90 rad is 14.3 turns: headings are in radians; if 90 "
                    "was meant in degrees, write 1.5708"]
    assert json.dumps(msgs)  # one line each
