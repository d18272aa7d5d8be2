"""Measure the constants of the sweep's cost model (formlearn_sym/sweep/estimate.py).

Every case runs in its own child process (CPU = user + system time of the child and of the
gcc it waits for, so the numbers hold on a loaded machine) and reports, for the learning
network (16)(17) and the experience network (27) separately:

* ``build_s``: building the network's graph (Python and CasADi);
* ``first_s``: its first 1 s simulation, which compiles the libraries (an empty compile
  cache: ``cold``) or loads them (the cache of an earlier child: ``warm``);
* ``per_s``: CPU per simulated second of a warm run of the sweep's length (``--learn`` s of
  learning with the averaging window, ``--reuse`` s of (27) with the learned W̄, and the
  same with W̄ = 0, as a ``learn+reuse`` or ``all`` point runs them);
* ``steps`` and ``segments`` of those runs.

Cases: still water on three lattices (the model's cost per agent·neuron), then one option
at a time on ``scaled`` (a current, its Gauss–Markov and tidal parts, waves with 3 and 16
components, navigation noise at 2 and 10 Hz, thrust limits, rate limits with anti-windup,
a sampled link with each hold at three broadcast periods), then every option at once
(``examples/at_sea_acoustic.toml``) to check that the factors multiply, and still water on
CVODES BDF (compiled and on CasADi's virtual machine) and Adams. The last lines fit
the constants and print them as the module's Python::

    python benchmarks/sweep_costs.py                 # every case (about 10 min CPU)
    python benchmarks/sweep_costs.py --only ideal_8 comms_zoh_2 --json
    python benchmarks/sweep_costs.py --save a.json; ... --save b.json; ... --save c.json
    python benchmarks/sweep_costs.py --merge a.json b.json c.json   # fit the medians

The full pipeline's own work (metrics, files) is measured too: one ``formlearn``-style
point (:func:`formlearn_sym.sweep.runner.run_point`) warm, less its phases.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
AT_SEA = ROOT / "examples" / "at_sea_acoustic.toml"
_COMMS = {"leader.estimates0": "converged", "comms.delay": 0.5, "comms.seed": 1}

#: name -> (updates on the scaled preset, or a scenario file)
CASES: dict[str, dict | Path] = {
    "ideal_8": {},
    "ideal_6": {"rbf.nodes": [6, 6, 6], "rbf.widths": [1.2, 1.2, 0.04]},
    "ideal_4": {"rbf.nodes": [4, 4, 4], "rbf.widths": [2.0, 2.0, 0.0667]},
    "current": {"current.velocity": [0.1, 0.0]},
    "current_gm_tide": {"current.velocity": [0.1, 0.05], "current.gm_sigma": [0.02, 0.02],
                        "current.sin_amplitude": [[0.03, 0.01]], "current.sin_period_s": [120.0]},
    "waves_3": {"waves.frequency": [0.3, 0.7, 1.3], "waves.amplitude": [[20.0, 20.0, 2.0]] * 3,
                "waves.seed": 1},
    "waves_16": {"waves.spectrum": "jonswap", "waves.Hs": 0.5, "waves.Tp": 6.0,
                 "waves.gain": [20.0, 20.0, 2.0], "waves.n_components": 16},
    "nav_2": {"navigation.rate_hz": 2.0, "navigation.sigma_eta": [0.01, 0.01, 0.002],
              "navigation.sigma_nu": [0.005, 0.005, 0.001]},
    "nav_10": {"navigation.rate_hz": 10.0, "navigation.sigma_eta": [0.01, 0.01, 0.002],
               "navigation.sigma_nu": [0.005, 0.005, 0.001]},
    "thrust": {"actuators.tau_max": [40.0, 250.0, 40.0]},
    "rate_aw": {"actuators.tau_max": [40.0, 250.0, 40.0], "actuators.rate_max": [200.0, 800.0, 200.0],
                "actuators.anti_windup": True},
    # (the zero-order hold at 0.5 s with the 0.5 s delay diverges: the study of docs/comms.md)
    **{f"comms_{hold}_{T:g}": {**_COMMS, "comms.periods": T, "comms.hold": hold}
       for hold, periods in (("zoh", (1.0, 2.0, 8.0)), ("propagate", (0.5, 2.0, 8.0)))
       for T in periods},
    "all_options": AT_SEA,
    # the other integrators of the same engine, still water
    "bdf": {"solver.method": "bdf"},
    "adams": {"solver.method": "adams"},
    "bdf_vm": {"solver.method": "bdf", "solver.compile": False},
    "adams_vm": {"solver.method": "adams", "solver.compile": False},
}

_CHILD = r"""
import json, resource, sys, warnings
warnings.simplefilter("ignore")
sys.path.insert(0, {root!r})
import numpy as np
from formlearn_sym.learning.phases import learn, reuse
from formlearn_sym.network.assembly import build_network
from formlearn_sym.scenario import load_preset, load_scenario
from formlearn_sym.solver.engine import simulate

def cpu():
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

spec = {spec!r}
sc = load_scenario(spec) if isinstance(spec, str) else load_preset("scaled").with_updates(spec)
out = {{"n_agents": sc.n_agents, "n_neurons": sc.lattice.size}}
def timed(f):
    c = cpu(); r = f(); return r, cpu() - c
net_l, out["learning_build_s"] = timed(lambda: build_network(sc, "learning"))
r, out["learning_first_s"] = timed(lambda: simulate(net_l, 1.0))
out["method"] = r.stats["method"]
lr, c = timed(lambda: learn(sc, {learn}, network=net_l))
if not lr.result.ok:
    raise SystemExit(f"the learning run ended {{lr.result.status}}")
out["learning_per_s"] = c / {learn}
out["learning_steps"], out["learning_segments"] = lr.result.stats["nsteps"], lr.result.stats["n_segments"]
net_e, out["experience_build_s"] = timed(lambda: build_network(sc, "experience", kernels=net_l.kernels))
W = lr.knowledge.W_bar
_, out["experience_first_s"] = timed(lambda: simulate(net_e, 1.0, weights=W))
e, c = timed(lambda: reuse(sc, lr.knowledge, {reuse}, network=net_e))
out["experience_per_s"] = c / {reuse}
out["experience_steps"] = e.stats["nsteps"]
z, c = timed(lambda: reuse(sc, np.zeros_like(W), {reuse}, network=net_e))
out["baseline_per_s"] = c / {reuse}
print(json.dumps(out))
"""

_POINT = r"""
import json, resource, sys, tempfile, warnings, dataclasses
warnings.simplefilter("ignore")
sys.path.insert(0, {root!r})
from formlearn_sym.scenario import load_preset, scenario_to_dict
from formlearn_sym.sweep.runner import run_point
from formlearn_sym.sweep.spec import RunOptions

def cpu():
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

sc = scenario_to_dict(load_preset("scaled"))
run = RunOptions(duration={learn}, experience_duration={reuse}, steps="all", figures=False)
with tempfile.TemporaryDirectory() as tmp:
    c = cpu()
    rec = run_point({{"key": "k", "scenario": sc, "run": dataclasses.asdict(run), "out_dir": tmp}})
    print(json.dumps({{"point_s": cpu() - c, "status": rec["status"]}}))
"""


def _child(code: str, cache: Path) -> dict:
    env = {**os.environ, "FORMLEARN_CACHE": str(cache), "MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)
    if p.returncode:
        raise RuntimeError(p.stderr[-2000:])
    return json.loads(p.stdout.strip().splitlines()[-1])


def measure(name: str, learn: float, reuse: float, tmp: Path) -> dict:
    """One case, cold (its own empty cache) then warm (that cache)."""
    spec = CASES[name]
    spec = str(spec) if isinstance(spec, Path) else spec
    code = _CHILD.format(root=str(ROOT), spec=spec, learn=learn, reuse=reuse)
    cache = tmp / name
    cold = _child(code, cache)
    warm = _child(code, cache)
    return {"cold": cold, "warm": warm}


def pipeline_overhead(learn: float, reuse: float, ideal: dict, tmp: Path) -> float:
    """CPU of one warm ``all`` point of ``scaled`` less its three phases (files, metrics)."""
    code = _POINT.format(root=str(ROOT), learn=learn, reuse=reuse)
    _child(code, tmp / "ideal_8")  # the cache of case ideal_8: warm
    point = _child(code, tmp / "ideal_8")["point_s"]
    w = ideal["warm"]
    phases = (w["learning_build_s"] + w["learning_first_s"] + w["learning_per_s"] * learn
              + w["experience_build_s"] + w["experience_first_s"]
              + (w["experience_per_s"] + w["baseline_per_s"]) * reuse)
    return point - phases


def _ratios(res: dict, case: str) -> tuple[float, float]:
    """(learning, experience) CPU per simulated second of ``case`` over still water's; the
    experience figure is that of (27) and its W̄ = 0 baseline together."""
    w, b = res[case]["warm"], res["ideal_8"]["warm"]
    return (w["learning_per_s"] / b["learning_per_s"],
            (w["experience_per_s"] + w["baseline_per_s"]) / (b["experience_per_s"] + b["baseline_per_s"]))


def _line(xs: list[float], ratios: list[float]) -> tuple[float, float]:
    """(c, k) of ratio = c + k x, least squares."""
    A = np.vstack([np.ones(len(xs)), np.asarray(xs, float)]).T
    c, k = np.linalg.lstsq(A, np.asarray(ratios, float), rcond=None)[0]
    return float(c), float(k)


def fit(res: dict) -> dict:
    """The constants of formlearn_sym/sweep/estimate.py from the measured cases."""
    have = [k for k in res if k in CASES]
    ideal = [res[k]["warm"] for k in ("ideal_4", "ideal_6", "ideal_8") if k in res]
    nn = np.array([r["n_agents"] * r["n_neurons"] for r in ideal], float)
    A = np.vstack([np.ones_like(nn), nn]).T
    out: dict = {"SIM_COST": {}}
    for net in ("learning", "experience", "baseline"):
        y = np.array([r[f"{net}_per_s"] for r in ideal])
        out["SIM_COST"][net] = tuple(float(c) for c in np.linalg.lstsq(A, y, rcond=None)[0])
    out["METHOD_FACTOR"] = {m: _ratios(res, m) for m in ("bdf", "adams", "bdf_vm", "adams_vm")
                           if m in have}
    f: dict = {}
    for name, case in (("current", "current"), ("current_gm", "current_gm_tide"), ("thrust", "thrust"),
                       ("rate", "rate_aw")):
        if case in have:
            f[name] = _ratios(res, case)
    waves = [_ratios(res, c) for c in ("waves_3", "waves_16") if c in have]
    if waves:  # the cost follows what the waves do to the steps, not their number: one factor
        f["waves"] = tuple(float(np.mean([w[i] for w in waves])) for i in (0, 1))
    nav = [(x, f"nav_{x}") for x in (2, 10) if f"nav_{x}" in have]
    if len(nav) == 2:
        lines = [_line([x for x, _ in nav], [_ratios(res, c)[i] for _, c in nav]) for i in (0, 1)]
        f["navigation"] = (lines[0][0], lines[1][0])
        f["navigation_per_hz"] = (lines[0][1], lines[1][1])
    for hold in ("zoh", "propagate"):
        cases = [(1.0 / float(k.rsplit("_", 1)[1]), k) for k in have if k.startswith(f"comms_{hold}_")]
        if len(cases) >= 2:
            lines = [_line([r for r, _ in cases], [_ratios(res, c)[i] for _, c in cases]) for i in (0, 1)]
            f[hold] = (lines[0][0], lines[1][0])
            f[f"{hold}_per_hz"] = (lines[0][1], lines[1][1])
    out["OPTION_FACTOR"] = f
    lowrank = [res[c] for c in have if res[c]["warm"]["method"] == "lowrank"]
    out["COMPILE_S"] = {"lowrank": {k: float(np.median([r["cold"][f"{k}_first_s"] - r["warm"][f"{k}_first_s"]
                                                       for r in lowrank])) for k in ("learning", "experience")}}
    for m in ("bdf", "adams"):
        if m in have:
            out["COMPILE_S"][m] = {k: res[m]["cold"][f"{k}_first_s"] - res[m]["warm"][f"{k}_first_s"]
                                   for k in ("learning", "experience")}
    w = res["ideal_8"]["warm"]
    out["SETUP_S"] = {"networks": w["learning_build_s"] + w["learning_first_s"] + w["experience_build_s"]
                      + w["experience_first_s"], "pipeline": res.get("pipeline_overhead_s")}
    if "all_options" in have:  # the product of the single factors against the measured one
        out["all_options_measured"] = _ratios(res, "all_options")
    return out


def _saved(path: Path) -> dict:
    """A ``--save`` file's results (ValueError naming the file if it is not one)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable --save file ({exc})") from None


def median_of(runs: list[dict]) -> dict:
    """Case by case, the medians of several saved runs (``--save`` files of the same
    ``--learn`` and ``--reuse``): every number of a case's cold and warm results, and the
    pipeline's own work. On a shared host one run's cases move by a fifth; the medians of
    three hold the factors to a few per cent."""
    spans = {(r.get("learn_s"), r.get("reuse_s")) if isinstance(r, dict) else None for r in runs}
    if None in spans or (None, None) in spans:
        raise ValueError("a file is not a --save file (no learn_s, reuse_s)")
    if len(spans) != 1:
        raise ValueError("the files were measured with different --learn or --reuse")
    out: dict = {k: runs[0][k] for k in ("learn_s", "reuse_s")}
    for name in CASES:
        have = [r[name] for r in runs if name in r]
        if not have:
            continue
        out[name] = {kind: {f: (float(np.median([h[kind][f] for h in have]))
                                if isinstance(v, (int, float)) else v)
                            for f, v in have[0][kind].items()} for kind in ("cold", "warm")}
        out[name]["runs"] = len(have)
    own = [r["pipeline_overhead_s"] for r in runs if "pipeline_overhead_s" in r]
    if own:
        out["pipeline_overhead_s"] = float(np.median(own))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--learn", type=float, default=300.0, help="learning phase (s)")
    ap.add_argument("--reuse", type=float, default=130.0, help="experience phase (s)")
    ap.add_argument("--only", nargs="*", choices=list(CASES), default=None)
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    ap.add_argument("--save", type=Path, default=None,
                    help="keep every case's result in this JSON file as it is measured; the "
                         "cases it holds (same --learn and --reuse) are not measured again")
    ap.add_argument("--merge", nargs="+", type=Path, default=None, metavar="FILE",
                    help="measure nothing: fit the case-by-case medians of these --save files")
    a = ap.parse_args(argv)
    if a.merge:
        try:
            res = median_of([_saved(f) for f in a.merge])
        except ValueError as exc:
            print(f"sweep_costs.py --merge: {exc}", file=sys.stderr)
            return 2
        if "ideal_8" not in res:
            print("sweep_costs.py --merge: no file holds case ideal_8 (every factor is relative "
                  "to it)", file=sys.stderr)
            return 2
        res["fit"] = fit(res)
        print(json.dumps(res if a.json else res["fit"], indent=1))
        return 0
    names = a.only or list(CASES)
    res: dict = {"load_start": os.getloadavg(), "learn_s": a.learn, "reuse_s": a.reuse}
    if a.save is not None and a.save.exists():
        old = json.loads(a.save.read_text())
        if (old.get("learn_s"), old.get("reuse_s")) == (a.learn, a.reuse):
            res.update({k: v for k, v in old.items() if k in CASES})
    with tempfile.TemporaryDirectory(prefix="sweep-costs-") as tmp:
        for name in names:
            if name in res and name != "ideal_8":  # ideal_8's cache serves the pipeline case
                continue
            try:
                r = res[name] = measure(name, a.learn, a.reuse, Path(tmp))
            except RuntimeError as exc:
                print(f"{name}: not measured: {str(exc).strip().splitlines()[-1]}", file=sys.stderr)
                continue
            if a.save is not None:
                a.save.write_text(json.dumps(res, indent=1))
            w, c = r["warm"], r["cold"]
            if not a.json:
                print(f"{name:22s} {w['method']:8s} learning {w['learning_per_s'] * 1e3:6.2f} ms/s "
                      f"({w['learning_steps']} steps, {w['learning_segments']} segments), "
                      f"experience {w['experience_per_s'] * 1e3:6.2f} ms/s, baseline "
                      f"{w['baseline_per_s'] * 1e3:6.2f} ms/s; build {w['learning_build_s']:.2f} + "
                      f"{w['experience_build_s']:.2f} s; first run cold {c['learning_first_s']:.1f} + "
                      f"{c['experience_first_s']:.1f} s, warm {w['learning_first_s']:.2f} + "
                      f"{w['experience_first_s']:.2f} s", flush=True)
        if "ideal_8" in res:
            res["pipeline_overhead_s"] = pipeline_overhead(a.learn, a.reuse, res["ideal_8"], Path(tmp))
    res["load_end"] = os.getloadavg()
    if "ideal_8" in res:
        res["fit"] = fit(res)
    if a.save is not None:  # with the pipeline's own work, which --merge takes too
        a.save.write_text(json.dumps(res, indent=1))
    if a.json:
        print(json.dumps(res, indent=1))
    else:
        print(f"pipeline's own work per point: {res.get('pipeline_overhead_s', float('nan')):.2f} s CPU")
        print(json.dumps(res.get("fit"), indent=1))
        print(f"load average {res['load_start']} -> {res['load_end']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
