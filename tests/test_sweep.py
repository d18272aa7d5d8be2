"""Sweeps: spec parsing, point expansion, serial vs Dask identity, faults, resume.

Points are tiny (4×4×4 lattice, 32 s learning with a half-period window, 10 s
experience: under a second of CPU each) so the file stays well under a minute of CPU.
Dask tests skip when ``distributed`` is not installed.
"""

import argparse
import json
import os
import signal
import threading
import time

import pytest

from formlearn_sym.errors import ScenarioError
from formlearn_sym.sweep import (COMPLETE, add_sweep_arguments, expand_points, is_timing_column,
                                 load_sweep_spec, read_table, run_sweep, sweep_command,
                                 sweep_spec_from_dict)

BASE = {
    "preset": "scaled",
    "set": {
        "phases.window_periods": 0.5,
        "phases.learning_s": 32.0,
        "phases.experience_s": 10.0,
        "rbf.nodes": [4, 4, 4],
    },
}


def spec_dict(**extra):
    d = {"name": "t", "base": json.loads(json.dumps(BASE))}
    d.update(extra)
    return d


GAMMA_SEEDS = spec_dict(
    grid=[{"path": "gains.Gamma", "values": [5.0, 20.0], "name": "Gamma"}],
    random={"seeds": [0, 1], "position_radius": 1.0, "hydro_percent": 5.0},
)

# (Gamma = -1: the loader rejects it) x (max_abs = 1: diverges at t = 0)
FAULTY = spec_dict(
    grid=[{"path": "gains.Gamma", "values": [10.0, -1.0]},
          {"path": "envelope.max_abs", "values": [1e6, 1.0]}],
)


def figures(rows):
    """The table without the columns that measure time."""
    return [{k: v for k, v in r.items() if not is_timing_column(k)} for r in rows]


class TestSpec:
    def test_product_and_axes(self):
        spec = sweep_spec_from_dict(spec_dict(
            grid=[{"path": "gains.Gamma", "values": [1.0, 2.0, 3.0]},
                  {"path": "rbf.nodes", "values": [[3, 3, 3], [4, 4, 4]]}],
            graphs=[{"name": "tree", "edges": [[0, 1], [1, 2], [1, 3], [3, 4], [4, 5], [2, 5]]},
                    {"name": "chain", "edges": [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]]}],
            random={"samples": 2, "heading": 0.1},
        ))
        assert spec.axes == ["gains.Gamma", "rbf.nodes", "graph", "seed"]
        pts = expand_points(spec)
        assert len(pts) == spec.n_points == 24
        assert len({p.key for p in pts}) == 24
        p = pts[-1]
        assert p.values == {"gains.Gamma": 3.0, "rbf.nodes": [4, 4, 4], "graph": "chain", "seed": 1}
        assert p.scenario["gains"]["Gamma"] == 3.0
        assert p.scenario["graph"]["edges"][-1][:2] == [4, 5]

    def test_linspace_wildcard_and_tied_paths(self):
        spec = sweep_spec_from_dict(spec_dict(grid=[
            {"path": "agents.*.hydro.m", "linspace": [20.0, 30.0, 3], "name": "m"},
            {"path": ["rbf.widths.0", "rbf.widths.1"], "geomspace": [1.0, 4.0, 2], "name": "w"},
        ]))
        pts = expand_points(spec)
        assert [p.values["m"] for p in pts[::2]] == [20.0, 25.0, 30.0]
        assert all(a["hydro"]["m"] == 30.0 for a in pts[-1].scenario["agents"])
        assert pts[-1].scenario["rbf"]["widths"][:2] == [4.0, 4.0]

    def test_seeds_are_reproducible_and_bounded(self):
        d = spec_dict(random={"seeds": [3, 7], "position_radius": 0.5, "hydro_percent": 10.0})
        a, b = expand_points(sweep_spec_from_dict(d)), expand_points(sweep_spec_from_dict(d))
        assert [p.key for p in a] == [p.key for p in b]
        assert a[0].key != a[1].key
        base = sweep_spec_from_dict(spec_dict()).base
        for p in a:
            for a0, a1 in zip(base["agents"], p.scenario["agents"]):
                dx, dy = a1["eta0"][0] - a0["eta0"][0], a1["eta0"][1] - a0["eta0"][1]
                assert dx * dx + dy * dy <= 0.25 + 1e-12
                for k, v in a0["hydro"].items():
                    assert abs(a1["hydro"][k] - v) <= 0.1 * abs(v) + 1e-15

    def test_same_seed_same_draw_across_other_axes(self):
        spec = sweep_spec_from_dict(spec_dict(
            grid=[{"path": "gains.Gamma", "values": [5.0, 20.0]}],
            random={"seeds": [0], "position_radius": 1.0}))
        p0, p1 = expand_points(spec)
        assert p0.scenario["agents"] == p1.scenario["agents"]

    @pytest.mark.parametrize("bad, where", [
        ({"grid": [{"path": "gains.Gama", "values": [1.0]}]}, "grid[0].path"),
        ({"grid": [{"path": "gains.Gamma"}]}, "grid[0]"),
        ({"grid": [{"path": "gains.Gamma", "values": [1.0], "step": 2}]}, "grid[0].step"),
        ({"random": {"seeds": [0, 0]}}, "random.seeds"),
        ({"random": {"samples": 2, "hydro_fields": ["X_uuu"]}}, "random.hydro_fields"),
        ({"run": {"steps": "reuse"}}, "run.steps"),
        ({"grids": []}, "grids"),
    ])
    def test_errors_name_the_spec_path(self, bad, where):
        with pytest.raises(ScenarioError) as exc:
            sweep_spec_from_dict(spec_dict(**bad))
        assert exc.value.path == where

    def test_bad_base(self):
        with pytest.raises(ScenarioError, match="base.preset"):
            sweep_spec_from_dict({"base": {"preset": "scaledd"}})
        with pytest.raises(ScenarioError, match="base.set"):
            sweep_spec_from_dict({"base": {"preset": "scaled", "set": {"gains.Gamma": -1.0}}})

    def test_invalid_points_are_kept(self):
        pts = expand_points(sweep_spec_from_dict(FAULTY))
        assert [p.scenario is None for p in pts] == [False, False, True, True]
        assert "gains.Gamma" in pts[2].error

    def test_example_spec_loads(self):
        here = os.path.dirname(__file__)
        spec = load_sweep_spec(os.path.join(here, "..", "examples", "sweep_gamma.toml"))
        assert spec.n_points == len(expand_points(spec)) > 1


class TestSerial:
    def test_faults_recorded_and_resume(self, tmp_path):
        res = run_sweep(sweep_spec_from_dict(FAULTY), tmp_path, serial=True, progress=False,
                        log=lambda *a: None)
        st = [r["status"] for r in res.rows]
        assert st == ["ok", "diverged", "invalid", "invalid"]
        assert "envelope.max_abs" in res.rows[1]["diagnosis"]
        assert res.rows[0]["experience.tracking_rms.max"] > 0
        assert (tmp_path / "points" / res.rows[0]["key"] / "weights.npz").exists()
        assert (tmp_path / "plots" / "gains.Gamma.png").exists()
        again = run_sweep(sweep_spec_from_dict(FAULTY), tmp_path, serial=True, progress=False,
                          log=lambda *a: None)
        assert again.n_run == 0 and again.rows == res.rows

    def test_learn_only(self, tmp_path):
        res = run_sweep(sweep_spec_from_dict(spec_dict(run={"steps": "learn"})), tmp_path,
                        serial=True, progress=False, plots=False, log=lambda *a: None)
        (row,) = res.rows
        assert row["status"] == "ok" and row["learning.tracking_rms.max"] > 0
        assert "experience.tracking_rms.0" not in row

    def test_cli(self, tmp_path, capsys):
        spec = tmp_path / "s.toml"
        spec.write_text('[base]\npreset = "scaled"\n[[grid]]\npath = "gains.Gamma"\n'
                        'values = [1.0, -2.0]\n')
        p = argparse.ArgumentParser()
        add_sweep_arguments(p)
        assert sweep_command(p.parse_args([str(spec), "--dry-run"])) == 0
        assert "invalid: gains.Gamma" in capsys.readouterr().out
        spec.write_text('[base]\npreset = "scaled"\n[[grid]]\npath = "gains.Gama"\nvalues = [1]\n')
        assert sweep_command(p.parse_args([str(spec), "--serial"])) == 2
        assert "did you mean 'Gamma'" in capsys.readouterr().err


try:
    import distributed  # noqa: F401

    HAVE_DASK = True
except ImportError:  # pragma: no cover
    HAVE_DASK = False


@pytest.mark.skipif(not HAVE_DASK, reason="formlearn sweep on Dask needs distributed (extra 'sweep')")
class TestDask:
    def test_two_workers_match_serial(self, tmp_path):
        spec = sweep_spec_from_dict(GAMMA_SEEDS)
        ser = run_sweep(spec, tmp_path / "serial", serial=True, progress=False, plots=False,
                        log=lambda *a: None)
        par = run_sweep(spec, tmp_path / "dask", workers=2, progress=False, plots=False,
                        log=lambda *a: None)
        assert par.n_run == 4 and par.counts == {"ok": 4}
        # (which worker ran which point is up to the scheduler: under load one worker
        # may take all four, so the worker count is not asserted)
        assert all(r["worker"] for r in par.rows)
        a, b = read_table(ser.table), read_table(par.table)
        assert [r["Gamma"] for r in a] == [5.0, 5.0, 20.0, 20.0]
        # every point is the same deterministic computation: exact equality
        assert figures(a) == figures(b)
        assert len(figures(a)[0]) > 100

    def test_failures_and_resume_on_dask(self, tmp_path):
        res = run_sweep(sweep_spec_from_dict(FAULTY), tmp_path, workers=2, progress=False,
                        plots=False, log=lambda *a: None)
        assert [r["status"] for r in res.rows] == ["ok", "diverged", "invalid", "invalid"]
        assert all(r["status"] in COMPLETE for r in res.rows)
        again = run_sweep(sweep_spec_from_dict(FAULTY), tmp_path, workers=2, progress=False,
                          plots=False, log=lambda *a: None)
        assert again.n_run == 0
        assert read_table(again.table) == read_table(res.table)

    def test_killed_worker_is_retried(self, tmp_path):
        from distributed import Client, LocalCluster

        spec = sweep_spec_from_dict(GAMMA_SEEDS)
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            client.wait_for_workers(2)
            pids = client.run(os.getpid)
            box = {}
            t = threading.Thread(target=lambda: box.setdefault("res", run_sweep(
                spec, tmp_path, client=client, progress=False, plots=False, log=lambda *a: None)))
            t.start()
            killed = None
            deadline = time.monotonic() + 60
            while killed is None and time.monotonic() < deadline and t.is_alive():
                busy = [w for w, keys in client.processing().items() if keys and w in pids]
                if busy:
                    killed = pids[busy[0]]
                    os.kill(killed, signal.SIGKILL)
                time.sleep(0.05)
            t.join(120)
        assert killed is not None
        res = box["res"]
        assert res.counts == {"ok": 4}
        assert all(not r["worker"].endswith(f":{killed}") for r in res.rows)
