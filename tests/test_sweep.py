"""Sweeps: spec parsing, point expansion, serial vs Dask identity, faults, resume.

Points are tiny (4×4×4 lattice, 32 s learning with a half-period window, 10 s
experience: under a second of CPU each) so the file stays well under a minute of CPU.
Dask tests skip when ``distributed`` is not installed.
"""

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from timing import HANG_S, cpu_clock

from formlearn_sym.errors import ExitCode, ScenarioError
from formlearn_sym.sweep import (COMPLETE, DEFAULT_MAX_POINTS, add_sweep_arguments, expand_points,
                                 is_timing_column, load_sweep_spec, read_table, run_sweep,
                                 sweep_command, sweep_spec_from_dict)

ROOT = Path(__file__).resolve().parents[1]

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


def sweep_args(*argv):
    p = argparse.ArgumentParser()
    add_sweep_arguments(p)
    return p.parse_args([str(a) for a in argv])


def write_spec(path, **extra):
    """A spec file for the command line (TOML written from a dict of plain values)."""
    def value(v):
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float) and math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    d = spec_dict(**extra)
    lines = [f'name = {value(d["name"])}', "[base]", f'preset = {value(d["base"]["preset"])}',
             "[base.set]"] + [f'"{k}" = {value(v)}' for k, v in d["base"]["set"].items()]
    for section in ("run", "random"):
        if section in d:
            lines += [f"[{section}]"] + [f"{k} = {value(v)}" for k, v in d[section].items()]
    for section in ("grid", "graphs"):
        for t in d.get(section, []):
            lines += [f"[[{section}]]"] + [f"{k} = {value(v)}" for k, v in t.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def signal_when_running(out, signum, delay=1.0, timeout=HANG_S):
    """A thread that sends ``signum`` to this process ``delay`` s after a point of the sweep
    in ``out`` has started (its summary.json, in the run's staging folder, says "running")."""
    def watch():
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for f in Path(out).glob("points/*/.formlearn-staging-*/summary.json"):
                try:
                    if json.loads(f.read_text())["status"] == "running":
                        time.sleep(delay)
                        os.kill(os.getpid(), signum)
                        return
                except (OSError, ValueError, KeyError):
                    pass
            time.sleep(0.02)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


# learning only, long enough for a signal sent 1 s after the point started to land inside
# the simulation: 2000 s take about 4 s of CPU with the preset's lowrank method (400 s, the
# earlier figure, ended within that second once the loop got faster)
LONG_LEARN_S = 2000.0
LONG_LEARN = spec_dict(run={"steps": "learn", "duration": LONG_LEARN_S})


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

    @pytest.mark.parametrize("name, n", [("sweep_gamma.toml", 32), ("sweep_at_sea.toml", 9),
                                         ("sweep_comms.toml", 12)])
    def test_example_spec_loads(self, name, n):
        here = os.path.dirname(__file__)
        spec = load_sweep_spec(os.path.join(here, "..", "examples", name))
        pts = expand_points(spec)
        # every point is a valid scenario (its paths exist and its values pass the rules)
        assert spec.n_points == len(pts) == n
        assert all(p.scenario is not None for p in pts), [p.error for p in pts if p.error]

    @pytest.mark.parametrize("extra, where, count", [
        ({"grid": [{"path": "gains.Gamma", "linspace": [1.0, 2.0, 10**8]}]}, "grid[0].linspace[2]",
         "100,000,000"),
        ({"grid": [{"path": "gains.Gamma", "geomspace": [1.0, 2.0, 10**6]}]}, "grid[0].geomspace[2]",
         "1,000,000"),
        ({"random": {"samples": 10**6}}, "random.samples", "1,000,000"),
        ({"grid": [{"path": "gains.Gamma", "linspace": [1.0, 2.0, 200]},
                   {"path": "gains.sigma", "linspace": [1e-4, 1e-3, 200]}],
          "random": {"samples": 30}}, "", "1,200,000"),
    ])
    def test_too_many_points_refused_before_expansion(self, extra, where, count):
        clock = cpu_clock()
        with pytest.raises(ScenarioError) as exc:
            sweep_spec_from_dict(spec_dict(**extra))
        # counted from the axis lengths: no array of n values, no point built
        assert clock.elapsed() < 60.0  # hang guard: expanding 1e8 points takes far longer
        assert exc.value.path == where
        assert count in str(exc.value) and f"{DEFAULT_MAX_POINTS:,}" in str(exc.value)
        assert "--max-points" in str(exc.value)

    def test_max_points_override(self):
        d = spec_dict(grid=[{"path": "gains.Gamma", "linspace": [1.0, 2.0, DEFAULT_MAX_POINTS + 1]}])
        with pytest.raises(ScenarioError):
            sweep_spec_from_dict(d)
        spec = sweep_spec_from_dict(d, max_points=DEFAULT_MAX_POINTS + 1)
        assert spec.n_points == DEFAULT_MAX_POINTS + 1

    def test_too_many_points_cli_exit_2(self, tmp_path, capsys):
        spec = write_spec(tmp_path / "big.toml",
                          grid=[{"path": "gains.Gamma", "linspace": [1.0, 2.0, 10**8]}])
        clock = cpu_clock()
        assert sweep_command(sweep_args(spec, "--dry-run")) == ExitCode.BAD_INPUT
        assert clock.elapsed() < 60.0  # hang guard, as above
        err = capsys.readouterr().err
        assert "100,000,000 points" in err and "--max-points" in err and err.count("\n") == 1
        small = write_spec(tmp_path / "small.toml",
                           grid=[{"path": "gains.Gamma", "values": [1.0, 2.0, 3.0]}])
        assert sweep_command(sweep_args(small, "--dry-run", "--max-points", 2)) == ExitCode.BAD_INPUT
        assert sweep_command(sweep_args(small, "--dry-run", "--max-points", 3)) == ExitCode.OK
        assert sweep_command(sweep_args(small, "--dry-run", "--max-points", 0)) == ExitCode.BAD_INPUT

    @pytest.mark.parametrize("edges, where", [
        ([1, 2], "graphs[0].edges[0]"),
        ([[0, 1], "x"], "graphs[0].edges[1]"),
        ([[0, 1, 2, 3]], "graphs[0].edges[0]"),
        ([], "graphs[0].edges"),
        ("0-1", "graphs[0].edges"),
    ])
    def test_graph_edges_shape(self, edges, where, tmp_path, capsys):
        with pytest.raises(ScenarioError) as exc:
            sweep_spec_from_dict(spec_dict(graphs=[{"name": "g", "edges": edges}]))
        assert exc.value.path == where
        if edges == [1, 2]:  # and the command says so in one line, exit 2
            spec = write_spec(tmp_path / "g.toml", graphs=[{"name": "g", "edges": edges}])
            assert sweep_command(sweep_args(spec, "--dry-run")) == ExitCode.BAD_INPUT
            err = capsys.readouterr().err
            assert where in err and "Traceback" not in err and err.count("\n") == 1

    @pytest.mark.parametrize("name", ["status", "learning_s", "index", "worker", "point_wall_s",
                                      "learning.tracking_rms.max", "experience_zero", "wall_s"])
    def test_axis_names_that_are_table_columns(self, name):
        with pytest.raises(ScenarioError) as exc:
            sweep_spec_from_dict(spec_dict(grid=[{"path": "gains.Gamma", "values": [1.0, 2.0],
                                                  "name": name}]))
        assert exc.value.path == "grid[0].name" and "column" in exc.value.rule

    @pytest.mark.parametrize("run, where", [
        ({"duration": math.inf}, "run.duration"),
        ({"duration": math.nan}, "run.duration"),
        ({"experience_duration": math.inf}, "run.experience_duration"),
        ({"duration": -1.0}, "run.duration"),
        ({"duration": True}, "run.duration"),
    ])
    def test_run_durations_finite_positive(self, run, where):
        with pytest.raises(ScenarioError) as exc:
            sweep_spec_from_dict(spec_dict(run=run))
        assert exc.value.path == where

    def test_run_duration_inf_in_toml(self, tmp_path, capsys):
        spec = write_spec(tmp_path / "inf.toml", run={"duration": math.inf})
        assert sweep_command(sweep_args(spec, "--dry-run")) == ExitCode.BAD_INPUT
        assert "run.duration: must be finite" in capsys.readouterr().err

    def test_spec_file_not_regular(self, tmp_path, capsys):
        assert sweep_command(sweep_args(tmp_path, "--dry-run")) == ExitCode.BAD_INPUT
        assert "cannot read sweep spec" in capsys.readouterr().err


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

    @pytest.mark.parametrize("damage", ["point_list", "point_garbage", "point_other_key",
                                        "summary_truncated", "summary_changed"])
    def test_damaged_files_redo_the_point(self, tmp_path, capsys, damage):
        spec = sweep_spec_from_dict(spec_dict(run={"steps": "learn"}))
        first = run_sweep(spec, tmp_path, serial=True, progress=True, plots=False,
                          log=lambda *a: None)
        # not a terminal (pytest captures stderr): no progress bar, no carriage returns
        assert "\r" not in capsys.readouterr().err
        key = first.rows[0]["key"]
        pdir = tmp_path / "points" / key
        if damage == "point_list":
            (pdir / "point.json").write_text("[]")
        elif damage == "point_garbage":
            (pdir / "point.json").write_text('{"status": "ok", ')
        elif damage == "point_other_key":
            rec = json.loads((pdir / "point.json").read_text())
            (pdir / "point.json").write_text(json.dumps({**rec, "key": "0" * 16}))
        elif damage == "summary_truncated":
            text = (pdir / "summary.json").read_text()
            (pdir / "summary.json").write_text(text[: len(text) // 2])
        else:
            summ = json.loads((pdir / "summary.json").read_text())
            summ["learning"]["tracking_rms"][0] *= 0.5
            (pdir / "summary.json").write_text(json.dumps(summ))
        lines = []
        again = run_sweep(spec, tmp_path, serial=True, progress=False, plots=False, log=lines.append)
        assert again.n_run == 1 and again.counts == {"ok": 1}
        warned = [m for m in lines if "warning" in m]
        assert len(warned) == 1 and "runs again" in warned[0] and "\n" not in warned[0]
        assert figures(again.rows) == figures(first.rows)
        third = run_sweep(spec, tmp_path, serial=True, progress=False, plots=False,
                          log=lambda *a: None)
        assert third.n_run == 0


class TestDryRun:
    def test_estimate_by_hand(self):
        from formlearn_sym.sweep import estimate as est

        spec = sweep_spec_from_dict(spec_dict())
        (p,) = expand_points(spec)
        # 5 agents x 4^3 neurons on lowrank, still water: "all" simulates 32 s of learning and
        # 10 s of (27) with W_bar and with W_bar = 0; two networks compile on a cold cache
        per = {k: a + b * 5 * 64 for k, (a, b) in est.SIM_COST.items()}
        run_s = est.SETUP_S + 32 * per["learning"] + 10 * per["experience"] + 10 * per["baseline"]
        compile_s = est.COMPILE_S["lowrank"]["learning"] + est.COMPILE_S["lowrank"]["experience"]
        lo, hi = est.point_seconds(p.scenario, spec.run)
        assert lo == pytest.approx(run_s, rel=1e-12)  # the same sums in another order
        assert hi == pytest.approx(run_s + compile_s, rel=1e-12)
        learn = sweep_spec_from_dict(spec_dict(run={"steps": "learn", "duration": 100.0}))
        lo, hi = est.point_seconds(expand_points(learn)[0].scenario, learn.run)
        assert lo == pytest.approx(est.SETUP_S + 100 * per["learning"], rel=1e-12)
        assert hi == pytest.approx(lo + est.COMPILE_S["lowrank"]["learning"], rel=1e-12)

    @pytest.mark.parametrize("comms, hold, rate", [
        ({}, None, 0.0),
        ({"periods": 2.0, "hold": "propagate"}, "propagate", 0.5),  # every agent at once
        ({"periods": [1.0, 0, 0, 0, 0]}, "zoh", 1.0),                # zoh is the default hold
        ({"leader_period": 0.5, "hold": "zoh"}, "zoh", 2.0),
        # TDMA: five slots of 0.4 s, each agent every 2 s at its own offset
        ({"periods": 0.0, "tdma": {"slot": 0.4}, "hold": "propagate"}, "propagate", 2.5),
    ])
    def test_estimate_charges_sampled_links_per_restart(self, comms, hold, rate):
        from formlearn_sym.scenario import scenario_from_dict
        from formlearn_sym.sweep import estimate as est

        spec = sweep_spec_from_dict(spec_dict(run={"steps": "learn", "duration": 100.0}))
        still = expand_points(spec)[0].scenario
        sc = dict(still, comms=comms)
        assert est.restart_rate(scenario_from_dict(sc)) == pytest.approx(rate, rel=1e-12)
        f = 1.0 if hold is None else max(1.0, est.OPTION_FACTOR[hold][0]
                                         + est.OPTION_FACTOR[f"{hold}_per_hz"][0] * rate)
        lo, _ = est.point_seconds(sc, spec.run)
        lo0, _ = est.point_seconds(still, spec.run)
        assert lo - est.SETUP_S == pytest.approx((lo0 - est.SETUP_S) * f, rel=1e-12)

    def test_estimate_compiles_once_per_structure(self):
        from formlearn_sym.sweep import estimate as est

        # Gamma is a number: one structure; the hold is structure: two
        numbers = sweep_spec_from_dict(spec_dict(grid=[{"path": "gains.Gamma", "values": [5.0, 10.0, 20.0]}]))
        holds = sweep_spec_from_dict(spec_dict(
            base=dict(BASE, set=dict(BASE["set"], **{"comms.periods": 1.0})),
            grid=[{"path": "comms.hold", "values": ["zoh", "propagate"]},
                  {"path": "gains.Gamma", "values": [5.0, 10.0]}]))
        one_compile = est.COMPILE_S["lowrank"]["learning"] + est.COMPILE_S["lowrank"]["experience"]
        for spec, n in ((numbers, 1), (holds, 2)):
            e = est.estimate_sweep([p.scenario for p in expand_points(spec)], spec.run, 1, cluster=False)
            assert e.n_structures == n and e.n_points == len(expand_points(spec))
            assert e.high_s - e.low_s == pytest.approx(n * one_compile, rel=1e-12)
            assert f"the {n} structure" in e.describe()

    def test_estimate_charges_the_sea_and_cvodes(self):
        from formlearn_sym.sweep import estimate as est

        spec = sweep_spec_from_dict(spec_dict(run={"steps": "learn", "duration": 100.0}))
        still = expand_points(spec)[0].scenario
        base = est.point_seconds(still, spec.run)[0] - est.SETUP_S
        sea = dict(still, navigation={"rate_hz": 5.0, "sigma_eta": [0.01, 0.01, 0.001]},
                   waves={"frequency": [0.5], "amplitude": [[10.0, 10.0, 1.0]]})
        f = est.OPTION_FACTOR
        # the options' extra costs add up; one that measured cheaper alone adds nothing
        extra = [f["waves"][0], f["navigation"][0] + 5.0 * f["navigation_per_hz"][0]]
        want = base * (1.0 + sum(max(0.0, x - 1.0) for x in extra))
        assert est.point_seconds(sea, spec.run)[0] - est.SETUP_S == pytest.approx(want, rel=1e-12)
        limited = dict(still, actuators={"tau_max": [40.0, 250.0, 40.0],
                                         "rate_max": [200.0, 800.0, 200.0], "anti_windup": True})
        assert est.point_seconds(limited, spec.run)[0] - est.SETUP_S == pytest.approx(
            base * max(1.0, f["rate"][0]), rel=1e-12)
        bdf = dict(still, solver=dict(still["solver"], method="bdf"))
        assert (est.point_seconds(bdf, spec.run)[0] - est.SETUP_S
                == pytest.approx(base * est.METHOD_FACTOR["bdf"][0], rel=1e-12))

    def test_progress_lines_when_not_a_terminal(self, tmp_path):
        spec = sweep_spec_from_dict(spec_dict(run={"steps": "learn"},
                                              grid=[{"path": "gains.Gamma", "values": [5.0, 10.0]}]))
        lines = []
        run_sweep(spec, tmp_path, serial=True, progress=True, plots=False, log=lines.append)
        done = [m for m in lines if m.startswith("[sweep] ") and "/2 point " in m]
        assert len(done) == 2 and done[0].startswith("[sweep] 1/2 point 0 {\"gains.Gamma\": 5.0}: ok, ")
        assert all("CPU " in m and "estimated " in m for m in done)
        quiet = []
        run_sweep(spec, tmp_path / "q", serial=True, progress=False, plots=False, log=quiet.append)
        assert not [m for m in quiet if "/2 point " in m]  # --no-progress: no per-point lines

    def test_dry_run_lists_points_and_estimate(self, tmp_path, capsys):
        spec = write_spec(tmp_path / "s.toml", grid=[{"path": "gains.Gamma", "values": [1.0, 2.0]}])
        assert sweep_command(sweep_args(spec, "--dry-run", "--workers", 2)) == ExitCode.OK
        out = capsys.readouterr().out.splitlines()
        assert out[0] == "t: 2 points over gains.Gamma"
        assert len(out) == 4 and out[-1].startswith("estimated time: about ")
        assert "on 2 workers for 2 points" in out[-1] and "docs/sweep.md" in out[-1]

    def test_dry_run_into_a_closed_pipe(self, tmp_path):
        # long lines, so that the output overflows the pipe after the reader has left
        spec = write_spec(tmp_path / "s.toml", grid=[
            {"path": "gains.Gamma", "linspace": [1.0, 2.0, 400], "name": "G" * 300}])
        proc = subprocess.Popen([sys.executable, "-m", "formlearn_sym.cli", "sweep", str(spec),
                                 "--dry-run"], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert proc.stdout.readline().startswith(b"t: 400 points")  # what `| head -1` reads
        proc.stdout.close()
        err = proc.stderr.read().decode()
        assert proc.wait(HANG_S) == ExitCode.OK
        assert "Traceback" not in err and "BrokenPipe" not in err


class TestSignals:
    @pytest.mark.parametrize("signum, code", [(signal.SIGINT, ExitCode.INTERRUPTED),
                                              (signal.SIGTERM, 128 + signal.SIGTERM),
                                              (signal.SIGHUP, 128 + signal.SIGHUP)])
    def test_signal_during_a_learn_point(self, tmp_path, capsys, signum, code):
        spec = write_spec(tmp_path / "s.toml", **LONG_LEARN)
        out = tmp_path / "out"
        watcher = signal_when_running(out, signum)
        assert sweep_command(sweep_args(spec, "--serial", "--out", out, "--no-plots")) == code
        watcher.join()
        assert "resume" in capsys.readouterr().err
        (row,) = read_table(out / "sweep.csv")
        assert row["status"] == "interrupted"
        rec = json.loads((out / "points" / row["key"] / "point.json").read_text())
        assert rec["status"] == "interrupted"
        summary = json.loads((out / "points" / row["key"] / "summary.json").read_text())
        assert summary["status"] == "interrupted"
        # the signal handlers are Python's again
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        if signum == signal.SIGINT:  # resuming runs the point again, to its end
            assert sweep_command(sweep_args(spec, "--serial", "--out", out, "--no-plots")) == 0
            (row,) = read_table(out / "sweep.csv")
            assert row["status"] == "ok" and row["learning.duration_s"] == pytest.approx(LONG_LEARN_S)


def synthetic_rows():
    """Rows as a Gamma (geomspace 2..50) x graph x seed sweep would give, ok except one."""
    rows = []
    for g in [2.0, 5.848035476425731, 17.09975946676697, 50.0]:
        for graph in ("tree", "chain"):
            for seed in range(4):
                rows.append({"status": "ok", "Gamma": g, "graph": graph, "seed": seed,
                             "learning.tracking_rms.max": 0.1 / g + 0.01 * seed,
                             "experience.tracking_rms.max": 0.2 / g,
                             "experience.ratio_to_learning.max": 1.5 + 0.1 * seed,
                             "learning.approx_rel_rms.max": 0.9999995 - 1e-7 * seed})
    rows[-1]["status"] = "diverged"
    return rows


class TestPlots:
    @staticmethod
    def tick_labels(ax):
        return [t for t in ax.get_xticklabels() if t.get_visible() and t.get_text()]

    def assert_no_overlap(self, fig):
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        for ax in fig.axes:
            if not ax.axison:
                continue
            boxes = [t.get_window_extent(renderer) for t in self.tick_labels(ax)]
            boxes += [t.get_window_extent(renderer) for t in ax.get_xticklabels(minor=True)
                      if t.get_visible() and t.get_text()]
            for i, a in enumerate(boxes):
                for b in boxes[i + 1:]:
                    assert not a.overlaps(b), (ax.get_title(), a, b)

    def test_log_axis_ticks_are_the_values(self):
        import matplotlib.pyplot as plt

        from formlearn_sym.sweep.plots import sweep_figure

        fig = sweep_figure(synthetic_rows(), "Gamma")
        try:
            self.assert_no_overlap(fig)
            ax = fig.axes[0]
            assert ax.get_xscale() == "log"
            assert [t.get_text() for t in self.tick_labels(ax)] == ["2", "5.85", "17.1", "50"]
            assert not [t for t in ax.get_xticklabels(minor=True) if t.get_text()]
            assert ax.get_xlabel() == "Gamma (Γ, eq. 17)" and "RMS error (m)" == ax.get_ylabel()
            assert "(1 not ok)" in ax.get_title()
            # values near 1 (approx_rel_rms): no "1e-7+9.99999e-1" offset text over the title
            assert all(a.yaxis.get_offset_text().get_text() == "" for a in fig.axes)
        finally:
            plt.close(fig)

    @pytest.mark.parametrize("axis, labels, xlabel", [
        ("seed", ["0", "1", "2", "3"], "seed (Monte Carlo draw)"),
        ("graph", ["tree", "chain"], "digraph"),
    ])
    def test_seeds_and_graphs_are_categories(self, axis, labels, xlabel):
        import matplotlib.pyplot as plt

        from formlearn_sym.sweep.plots import sweep_figure

        fig = sweep_figure(synthetic_rows(), axis)
        try:
            self.assert_no_overlap(fig)
            for ax in fig.axes[:3]:
                assert [t.get_text() for t in self.tick_labels(ax)] == labels
                assert list(ax.get_xticks()) == list(range(len(labels)))
                assert ax.get_xlabel() == xlabel
        finally:
            plt.close(fig)

    def test_axis_labels_name_units(self):
        from formlearn_sym.sweep.plots import axis_label

        assert axis_label("gains.Gamma") == "gains.Gamma (Γ, eq. 17)"
        assert axis_label("phases.learning_s") == "phases.learning_s (s)"
        assert axis_label("agents.*.hydro.m") == "agents.*.hydro.m (kg)"


try:
    import distributed  # noqa: F401

    HAVE_DASK = True
except ImportError:  # pragma: no cover
    HAVE_DASK = False


@pytest.mark.skipif(not HAVE_DASK, reason="formlearn sweep on Dask needs distributed (extra 'sweep')")
class TestDask:
    @pytest.mark.slow  # a local Dask cluster per test: 30-100 s each
    def test_two_workers_match_serial(self, tmp_path, recwarn):
        spec = sweep_spec_from_dict(GAMMA_SEEDS)
        ser = run_sweep(spec, tmp_path / "serial", serial=True, progress=False, plots=False,
                        log=lambda *a: None)
        # port 8787 taken (as by another Dask): the sweep's cluster must not reach for it
        port = socket.socket()
        with port:
            try:
                port.bind(("127.0.0.1", 8787))
                port.listen()
            except OSError:
                pass  # someone else holds it already: the same test
            par = run_sweep(spec, tmp_path / "dask", workers=2, progress=False, plots=False,
                            log=lambda *a: None)
        assert not [w for w in recwarn if "8787" in str(w.message)]
        assert par.n_run == 4 and par.counts == {"ok": 4}
        # (which worker ran which point is up to the scheduler: under load one worker
        # may take all four, so the worker count is not asserted)
        assert all(r["worker"] for r in par.rows)
        a, b = read_table(ser.table), read_table(par.table)
        assert [r["Gamma"] for r in a] == [5.0, 5.0, 20.0, 20.0]
        # every point is the same deterministic computation: exact equality
        assert figures(a) == figures(b)
        assert len(figures(a)[0]) > 100

    @pytest.mark.slow  # the serial test covers the same records; this one starts a cluster (~8 s)
    def test_failures_and_resume_on_dask(self, tmp_path):
        res = run_sweep(sweep_spec_from_dict(FAULTY), tmp_path, workers=2, progress=False,
                        plots=False, log=lambda *a: None)
        assert [r["status"] for r in res.rows] == ["ok", "diverged", "invalid", "invalid"]
        assert all(r["status"] in COMPLETE for r in res.rows)
        again = run_sweep(sweep_spec_from_dict(FAULTY), tmp_path, workers=2, progress=False,
                          plots=False, log=lambda *a: None)
        assert again.n_run == 0
        assert read_table(again.table) == read_table(res.table)

    @pytest.mark.slow  # a local Dask cluster per test: 30-100 s each
    def test_killed_worker_is_retried(self, tmp_path):
        from distributed import Client, LocalCluster

        spec = sweep_spec_from_dict(GAMMA_SEEDS)
        from formlearn_sym.sweep.runner import LOCAL_CLUSTER_OPTIONS

        with LocalCluster(n_workers=2, **LOCAL_CLUSTER_OPTIONS) as cluster, Client(cluster) as client:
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

    @pytest.mark.slow  # a local Dask cluster per test: 30-100 s each
    def test_sigterm_on_dask_interrupts_and_resumes(self, tmp_path):
        from formlearn_sym.sweep import SweepInterrupted

        spec = sweep_spec_from_dict({**LONG_LEARN,
                                     "grid": [{"path": "gains.Gamma", "values": [5.0, 20.0]}]})
        watcher = signal_when_running(tmp_path, signal.SIGTERM)
        with pytest.raises(SweepInterrupted) as exc:
            run_sweep(spec, tmp_path, workers=2, progress=False, plots=False, log=lambda *a: None)
        watcher.join()
        assert exc.value.signum == signal.SIGTERM and exc.value.exit_code == 143
        rows = read_table(tmp_path / "sweep.csv")
        assert "interrupted" in [r["status"] for r in rows]
        assert {r["status"] for r in rows} <= {"interrupted", "pending", "ok"}
        again = run_sweep(spec, tmp_path, workers=2, progress=False, plots=False, log=lambda *a: None)
        assert again.counts == {"ok": 2}
        assert again.n_run == sum(r["status"] != "ok" for r in rows)


@pytest.mark.parametrize("steps", [("reuse",), ("learn", "baseline"), ("baseline", "reuse", "learn"), ()])
def test_pipeline_steps_are_a_prefix(scaled, tmp_path, steps):
    from formlearn_sym.run.pipeline import run_pipeline

    with pytest.raises(ValueError, match="prefix"):
        run_pipeline(scaled, tmp_path, steps=steps)
    assert not any(tmp_path.iterdir())  # refused before anything is written


def test_method_option_sets_every_point(tmp_path, capsys):
    """``--method`` overrides solver.method of every point (and so its key)."""
    spec = write_spec(tmp_path / "s.toml", **LONG_LEARN)
    assert sweep_command(sweep_args(spec, "--dry-run")) == 0
    plain = capsys.readouterr().out
    assert sweep_command(sweep_args(spec, "--dry-run", "--method", "adams")) == 0
    adams = capsys.readouterr().out
    def key(text):  # the key ends the one point line
        return text.splitlines()[1].split()[-1]

    assert len(key(plain)) == 16 and key(plain) != key(adams)
