"""The issue-29 study (studies/wave_filter.py): its summaries, its refusals, a tiny run."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from formlearn_sym.scenario import load_preset

_spec = importlib.util.spec_from_file_location(
    "wave_filter_study", Path(__file__).resolve().parents[1] / "studies" / "wave_filter.py")
wfs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(wfs)


def test_share_of_the_filter_frequencies():
    """sin(0.3t) + 0.5 sin(0.2t) over whole periods of both: 0.5 of 0.625 of the mean square
    is at 0.3 rad/s (hand: amplitudes² / 2)."""
    t = np.linspace(0, 20 * np.pi / 0.1, 20001)[:-1]  # 10 periods of 0.1 rad/s: whole for both
    y = np.stack([np.sin(0.3 * t) + 0.5 * np.sin(0.2 * t), np.cos(0.7 * t), np.zeros_like(t)], axis=1)
    s = wfs._share(t, y, (0.3, 0.7))
    assert s[0] == pytest.approx(0.8, abs=1e-9)
    assert s[1] == pytest.approx(1.0, abs=1e-9)
    assert np.isnan(s[2])


def _point(approx_x, ratio, ok=True):
    p = {"learn_ok": ok, "reuse_ok": ok}
    if ok:
        p.update(approx=[[approx_x, 0.01, 0.02], [approx_x / 2, 0.03, 0.01]], ratio=[ratio, 1.0],
                 track_learn=[0.01, 0.03], track_reuse=[0.02, 0.03])
    return p


def test_stats_take_the_worst_agent_then_the_seeds():
    res = {"a": _point(0.2, 1.1), "b": _point(0.4, 1.5), "c": _point(0.3, 0.9), "d": _point(0, 0, ok=False)}
    s = wfs.stats(res, ["a", "b", "c", "d"])
    assert s["n"] == 4 and s["diverged"] == 1
    assert s["approx"][0] == pytest.approx([0.3, 0.2, 0.4])       # X: worst agent is agent 1
    assert s["approx"][1] == pytest.approx([0.03, 0.03, 0.03])     # Y: agent 2
    assert s["ratio"] == pytest.approx([1.1, 1.0, 1.5])            # max over agents, then seeds
    assert s["track_learn"] == pytest.approx([0.02, 0.02, 0.02])


def test_table_marks_diverged_points():
    res = {f"grid/measurement/20/{k}": _point(0, 0, ok=False) for k in wfs.SEEDS}
    res["grid/none/0/0"] = _point(0.005, 1.02)
    text = wfs.table(res)
    assert "| none | 0 | 0.5 | 3.0 | 2.0 | 1.02 |" in text
    assert "| measurement | 20 (3 of 3 diverged) | diverged | diverged | diverged | diverged |" in text


def test_points_reuse_the_grid_for_the_default_gain():
    keys = [k for k, _ in wfs.points()]
    assert len(keys) == len(set(keys))
    assert len([k for k in keys if k.startswith("grid/")]) == len(wfs.VARIANTS) * (1 + 3 * len(wfs.SEEDS))
    res = {"grid/harmonic/20/1": {"x": 1}}
    assert wfs._same_as({"variant": "harmonic", "a": 20.0, "seed": 1, "gain": 0.3}, res) == "grid/harmonic/20/1"
    assert wfs._same_as({"variant": "harmonic", "a": 20.0, "seed": 1, "gain": 1.0}, res) is None


def test_refuses_to_replace_earlier_outputs(tmp_path, capsys):
    (tmp_path / "wave_filter.json").write_text("{}")
    assert wfs.main([str(tmp_path)]) == 2
    assert "exists: give --resume or --overwrite" in capsys.readouterr().err
    assert (tmp_path / "wave_filter.json").read_text() == "{}"
    (tmp_path / "wave_filter.png").write_bytes(b"old")
    assert wfs.main([str(tmp_path), "--plot-only"]) == 2
    assert (tmp_path / "wave_filter.png").read_bytes() == b"old"
    f = tmp_path / "file"
    f.write_text("")
    assert wfs.main([str(f)]) == 2
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "wave_filter.json").write_text("{not json")
    assert wfs.main([str(tmp_path / "bad"), "--resume"]) == 2
    assert "cannot read" in capsys.readouterr().err


@pytest.mark.slow
def test_a_tiny_grid_writes_its_json_and_figure(tmp_path, monkeypatch):
    """Two variants, one amplitude, one seed, 130 s phases: every point recorded, the figure drawn;
    the long reuse has its own experience phase, the same learning."""
    short = load_preset("scaled_reuse").with_updates({"phases.learning_s": 130.0,
                                                      "phases.experience_s": 130.0})
    monkeypatch.setattr(wfs, "load_preset", lambda name: short)
    for name, value in (("VARIANTS", ("none", "harmonic")), ("AMPLITUDES", (20.0,)), ("SEEDS", (0,)),
                        ("GAINS", (0.3,)), ("LEAKAGES", (0.01,)), ("LONG_AMPLITUDES", (20.0,)),
                        ("LONG_REUSE_S", 140.0)):
        monkeypatch.setattr(wfs, name, value)
    assert wfs.main([str(tmp_path / "out")]) == 0
    res = json.loads((tmp_path / "out" / "wave_filter.json").read_text())
    assert set(res) == {"grid/none/20/0", "grid/harmonic/20/0", "gain/0.3/0", "leak/0.01/0", "off/none/0",
                        "off/harmonic/0", "long/20/0"}
    assert res["gain/0.3/0"] == res["grid/harmonic/20/0"]
    assert np.asarray(res["grid/harmonic/20/0"]["approx"]).shape == (5, 3)
    assert res["long/20/0"]["track_learn"] == res["grid/harmonic/20/0"]["track_learn"]
    assert res["long/20/0"]["track_reuse"] != res["grid/harmonic/20/0"]["track_reuse"]
    assert (tmp_path / "out" / "wave_filter.png").stat().st_size > 10_000
