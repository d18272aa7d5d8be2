"""The main job end to end on a short duration, and the example scripts."""

import json
import os
import subprocess
import sys
from html import escape
from pathlib import Path

import numpy as np
import pytest

from timing import HANG_S

from formlearn_sym.cli.main import main

ROOT = Path(__file__).resolve().parents[1]


def test_run_end_to_end(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", "--duration", "130", "--experience-duration", "70", "--out", str(out),
               "--no-progress"])
    assert rc == 0
    for name in ("summary.json", "results.npz", "weights.npz", "scenario.json", "check.json",
                 "report.html"):
        assert (out / name).is_file(), name
    figs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert len(figs) == 7, figs
    # every report has the check of the scenario, each condition with its rule
    check = json.loads((out / "check.json").read_text())
    assert check["ok"] and len(check["verdicts"]) == 6
    html = (out / "report.html").read_text()
    assert 'id="verdicts"' in html
    assert all(escape(v["rule"], quote=False) in html for v in check["verdicts"])
    # the count printed is the files written (6 + the figures), and no lock file is left
    text = capsys.readouterr().out
    assert "tracking RMS" in text and f"wrote {6 + len(figs)} files" in text
    assert not (out / ".formlearn.lock").exists()
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok"
    L, E, Z = s["learning"], s["experience"], s["experience_zero"]
    for key in ("tracking_rms", "observer_error_final", "weight_drift", "approx_rel_rms", "wall_s"):
        assert key in L, key
    assert np.asarray(L["approx_rel_rms"]).shape == (5, 3)
    assert len(L["tracking_rms"]) == 5 and len(E["tracking_rms"]) == 5
    # Theorem 1: the observers have converged; learned knowledge beats none
    assert max(L["observer_error_final"]) < 1e-8
    assert np.all(np.asarray(E["tracking_rms"]) < np.asarray(Z["tracking_rms"]))
    assert set(s["wall_s"]) == {"learning", "experience", "experience_zero"}
    with np.load(out / "results.npz") as z:
        assert z["learning/eta"].shape[1:] == (5, 3)
        assert z["experience/time"][-1] == pytest.approx(70.0)



def test_run_rejects_short_duration(tmp_path, capsys):
    assert main(["run", "--duration", "10", "--out", str(tmp_path)]) == 2
    assert "averaging window" in capsys.readouterr().err


def test_presets_command(capsys):
    assert main(["presets"]) == 0
    out = capsys.readouterr().out
    assert "scaled" in out and "paper" in out


@pytest.mark.parametrize("script,args", [
    ("one_agent_blocks.py", []),
    ("custom_scenario.py", []),
    # the full default pipeline (~70 s): with the slow tests, which CI runs too
    pytest.param("reproduce_default.py", ["{tmp}/ex"], marks=pytest.mark.slow),
])
def test_examples_run(tmp_path, script, args):
    env = dict(os.environ, FORMLEARN_QUICK="1", MPLBACKEND="Agg")
    cmd = [sys.executable, str(ROOT / "examples" / script), *[a.format(tmp=tmp_path) for a in args]]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=HANG_S)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip()
    # the output stands on its own: no pointer into the source it was printed from
    assert "see the comment" not in proc.stdout


# ----------------------------------------------------------------------------- what a newcomer sees

def test_help_names_every_preset_and_no_markup(capsys):
    from formlearn_sym.scenario import PRESETS

    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = capsys.readouterr().out
    assert all(name in text for name in PRESETS) and "--method" in text
    with pytest.raises(SystemExit):
        main(["--help"])
    top = capsys.readouterr().out
    assert "``" not in top and "exit codes" in top.lower()


def test_version(capsys):
    from formlearn_sym import __version__

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"formlearn_sym {__version__}"


def test_presets_columns_align(capsys):
    assert main(["presets"]) == 0
    lines = capsys.readouterr().out.splitlines()
    starts = {len(line) - len(line.split(None, 1)[1]) for line in lines}
    assert len(lines) >= 3 and len(starts) == 1  # every description starts in one column


def test_cache_info_and_clear_use_the_cache_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("FORMLEARN_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    (tmp_path / "xdg" / "formlearn_sym").mkdir(parents=True)
    (tmp_path / "xdg" / "formlearn_sym" / "mine.txt").write_text("not ours")
    assert main(["cache", "info"]) == 0
    assert str(tmp_path / "xdg" / "formlearn_sym") in capsys.readouterr().out
    assert main(["cache", "clear"]) == 0
    assert "removed 0 libraries" in capsys.readouterr().out
    assert (tmp_path / "xdg" / "formlearn_sym" / "mine.txt").read_text() == "not ours"


@pytest.mark.slow  # three phases of a full run (~40 s); CI runs -m slow
def test_progress_labels_the_baseline(tmp_path, monkeypatch):
    """The W_bar = 0 phase's bar says so (it was labelled like the experience phase)."""
    import formlearn_sym.solver.engine as sim

    labels = []
    real = sim._integrate

    def spy(run, stop, progress):
        labels.append(progress)
        return real(run, stop, False)

    monkeypatch.setattr(sim, "_integrate", spy)
    from formlearn_sym.run.pipeline import run_pipeline
    from formlearn_sym.scenario import load_preset

    run_pipeline(load_preset("scaled"), tmp_path / "r", duration=130, experience_duration=2,
                 progress=True, figures=False, log=lambda *a: None)
    assert labels[0] is True and labels[1] is True and labels[2] == "scaled:baseline W_bar=0"
