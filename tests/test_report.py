"""HTML run and sweep reports: content, self-containment, and a real headless browser."""

import base64
import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from timing import HANG_S

from formlearn_sym.results.report import render_run_report, write_run_report, write_sweep_report


def _png(path, color="tab:blue"):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot([0, 1], [0, 1], color=color)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=60)
    plt.close(fig)
    return path


def _summary():
    phase = {"status": "ok", "duration_s": 130.0, "wall_s": 2.5,
             "tracking_rms": [0.0123, 0.0456], "tracking_max_last": [0.03, 0.09],
             "observer_error_final": [1e-15, 2e-15],
             "tau_rms": [[1.5, 20.25, 3.125], [1.75, 21.0, 3.5]],
             "energy_J": [1234.5, 2345.5], "energy_J_phase": [5000.0, 6000.0],
             "effort_window_s": [4.3, 130.0],
             "solver": {"method": "bdf", "nsteps": 4321, "rtol": 1e-6}}
    learning = dict(phase, weight_drift=[0.0029, 0.0042], approx_rel_rms=[[0.0156, 0.0048, 0.0062],
                                                                           [0.0134, 0.0055, 0.0063]],
                    W_bar_norm=[[16.2, 266.8, 35.5], [14.4, 258.3, 35.4]], window=[4.3, 130.0],
                    weight_drift_windows_s=[[0.0, 62.8], [62.8, 125.7]])
    exp = dict(phase, tracking_rms=[0.0151, 0.0502], ratio_to_learning=[1.2276, 1.1009])
    return {"scenario": "twoboats", "scenario_hash": "abc123", "casadi_version": "3.8.2",
            "n_agents": 2, "n_neurons": 512, "leader_period_s": 62.83, "learning_s": 130.0,
            "experience_s": 70.0, "status": "ok", "agents": [7, 9], "axes": ["u", "v", "r"],
            "learning": learning, "experience": exp,
            "compute_cost": {"learning_step": {"flops": [10176, 10178], "transcendental": [36, 36]},
                             "experience_step": {"flops": [5560, 5562], "transcendental": [34, 34]},
                             "ratio": [0.5464, 0.5465], "counts": "SX operations"},
            "wall_s": {"learning": 2.5, "experience": 1.25}}


def test_run_report_content(tmp_path):
    fig = _png(tmp_path / "figures" / "fig4_observer.png")
    html = render_run_report(_summary(), [fig], {"name": "twoboats", "phases": {"metric_periods": 2.0},
                                                 "gains": {"Gamma": 30.0}})
    # per-agent rows name the agent ids, values and units
    assert re.search(r"<td>7</td><td>0\.0123</td>", html)
    assert re.search(r"<td>9</td><td>0\.0456</td>", html)
    for unit in ("[m]", "[N]", "[N·m]", "[J]", "[%]"):
        assert unit in html, unit
    assert "1.56" in html  # approx_rel_rms 0.0156 as 1.56 %
    assert "<td>1.23</td>" in html  # the ratio to learning, 3 digits
    assert "10176" in html and "5560" in html  # compute cost per agent
    assert "4321" in html  # solver statistics
    assert "learning 2.5, experience 1.25 (total 3.75 s)" in html  # wall times in phase order
    assert 'id="status">ok<' in html
    assert "[0, 62.8] and [62.8, 125.7]" in html  # the drift windows, stated
    assert "gains.Gamma" in html  # the scenario
    # self-contained: the figure is inline, nothing is fetched from elsewhere
    data = base64.b64encode(fig.read_bytes()).decode()
    assert f"data:image/png;base64,{data}" in html
    assert not re.search(r'(src|href)="(?!data:|#)', html)
    assert "<script" not in html and "<link" not in html


def test_diverged_summary_renders_the_diagnosis():
    s = {"scenario": "paper", "status": "diverged", "n_agents": 2,
         "diagnosis": {"time": 0.011, "agent": 2, "state": "nu[0]", "reason": "non-finite state"},
         "learning": {"status": "diverged", "duration_s": 0.011, "wall_s": 0.2, "tracking_rms": None,
                      "observer_error_final": [0.1, 0.2], "solver": {}}}
    html = render_run_report(s)
    assert "Diagnosis" in html and "non-finite state" in html and 'id="status">diverged<' in html
    assert "No figures" in html


def test_write_run_report_reads_the_folder_atomically(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps(_summary()))
    (tmp_path / "scenario.json").write_text(json.dumps({"name": "twoboats"}))
    for n in ("fig10_control_comparison_auv3.png", "fig4_observer.png", "fig9_tracking_comparison.png"):
        _png(tmp_path / "figures" / n)
    path = write_run_report(tmp_path)
    assert path == tmp_path / "report.html"
    html = path.read_text(encoding="utf-8")
    # figures in the paper's order (4, 9, 10), not the file system's (10, 4, 9)
    order = [html.index(f'id="{s}"') for s in ("fig4_observer", "fig9_tracking_comparison",
                                                "fig10_control_comparison_auv3")]
    assert order == sorted(order)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figures", "report.html", "scenario.json",
                                                          "summary.json"]  # no temp file left


def _sweep_folder(tmp_path):
    cols = ["index", "key", "gains.Gamma", "status", "message", "point_wall_s",
            "learning.tracking_rms.max", "experience.tracking_rms.max"]
    rows = [[0, "aa", 10.0, "ok", "", 12.5, 0.021, 0.033],
            [1, "bb", 30.0, "diverged", "the learning phase diverged", 3.0, "", ""]]
    lines = [",".join(cols)] + [",".join(str(v) for v in r) for r in rows]
    (tmp_path / "sweep.csv").write_text("\n".join(lines) + "\n")
    _png(tmp_path / "plots" / "gains.Gamma.png")
    return tmp_path


def test_sweep_report(tmp_path):
    path = write_sweep_report(_sweep_folder(tmp_path))
    html = path.read_text(encoding="utf-8")
    assert "2 points: 1 ok, 1 diverged" in html
    assert "<code>gains.Gamma</code>" in html  # the varied axis, found from the table layout
    assert "0.021" in html and "the learning phase diverged" in html
    assert html.count("data:image/png;base64,") == 1


def test_sweep_report_needs_a_table(tmp_path):
    with pytest.raises(FileNotFoundError, match="sweep.csv"):
        write_sweep_report(tmp_path)


@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium not installed")
def test_report_in_a_headless_browser(tmp_path):
    import matplotlib.image as mpimg

    (tmp_path / "summary.json").write_text(json.dumps(_summary()))
    _png(tmp_path / "figures" / "fig4_observer.png", color="red")
    path = write_run_report(tmp_path)
    shot = tmp_path / "shot.png"
    base = ["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
            f"--user-data-dir={tmp_path / 'profile'}"]
    proc = subprocess.run(base + [f"--screenshot={shot}", "--window-size=1200,2400", path.as_uri()],
                          capture_output=True, text=True, timeout=HANG_S)
    assert shot.is_file(), proc.stderr[-2000:]
    img = mpimg.imread(shot)
    assert img.shape[0] == 2400 and img.shape[1] == 1200
    # the page is drawn: the status badge's green (#2a7d2e) and the figure's red line are there
    rgb = (img[..., :3] * 255).round().astype(int)
    assert np.any(np.all(np.abs(rgb - [42, 125, 46]) <= 3, axis=-1))
    assert np.any((rgb[..., 0] > 200) & (rgb[..., 1] < 60) & (rgb[..., 2] < 60))
    dom = subprocess.run(base + ["--dump-dom", path.as_uri()], capture_output=True, text=True,
                         timeout=HANG_S).stdout
    assert "twoboats" in dom and "<table" in dom and 'naturalWidth' not in dom


@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium not installed")
def test_embedded_figure_decodes_in_the_browser(tmp_path):
    # the browser really decodes the base64 image: its natural size is the PNG's (180 × 120)
    (tmp_path / "summary.json").write_text(json.dumps(_summary()))
    _png(tmp_path / "figures" / "fig4_observer.png")
    html = write_run_report(tmp_path).read_text(encoding="utf-8")
    probe = html.replace("</body>", "<script>document.title = [...document.images]"
                         ".map(i => i.naturalWidth + 'x' + i.naturalHeight).join(',');</script></body>")
    (tmp_path / "probe.html").write_text(probe, encoding="utf-8")
    dom = subprocess.run(["chromium", "--headless", "--no-sandbox", "--disable-gpu",
                          f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom",
                          (tmp_path / "probe.html").as_uri()],
                         capture_output=True, text=True, timeout=HANG_S).stdout
    assert "<title>180x120</title>" in dom


@pytest.mark.slow  # a full pipeline run (~40 s); CI runs -m slow
def test_pipeline_writes_report_and_summary_fields(tmp_path, scaled):
    from formlearn_sym.run.pipeline import run_pipeline

    out = run_pipeline(scaled, tmp_path / "run", duration=130, experience_duration=70,
                       progress=False, log=lambda *a: None)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["agents"] == [1, 2, 3, 4, 5] and s["axes"] == ["u", "v", "r"]
    assert s["units"]["energy_J"] == "J" and s["units"]["tracking_rms"] == "m"
    for ph in ("learning", "experience", "experience_zero"):
        assert np.asarray(s[ph]["tau_rms"]).shape == (5, 3)
        assert len(s[ph]["energy_J"]) == 5 and min(s[ph]["energy_J"]) > 0
    T = scaled.leader.period
    np.testing.assert_allclose(s["learning"]["weight_drift_windows_s"], [[0, T], [T, 2 * T]],
                               rtol=1e-15)  # the two complete periods of a 130 s run
    cc = s["compute_cost"]
    assert all(e < l for e, l in zip(cc["experience_step"]["flops"], cc["learning_step"]["flops"]))
    report = tmp_path / "run" / "report.html"
    assert report in out.files
    html = report.read_text(encoding="utf-8")
    assert html.count("data:image/png;base64,") == 7
