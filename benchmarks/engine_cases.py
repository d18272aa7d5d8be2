"""The one engine's speed targets, measured in fresh processes (``bench_speed.py --engine``).

Three measurements, each in its own child process so that no case runs in the state the
others left behind (CPU = the child's user + system time, imports included):

1. **All options at once vs still water.** 1000 s of the learning phase on the default path
   (``solver.method = "auto"``: lowrank) for ``scaled`` and for
   ``examples/at_sea_acoustic.toml`` (thrust and rate limits with anti-windup, a current,
   16-component JONSWAP waves, 10 Hz navigation noise, a 1 s, 0.5 s-delay, 20 %-loss int16
   link with the propagating hold and a sampled leader), warm libraries; medians (and the
   fastest) of at least 5 interleaved repeats; the ratio of their CPU times.
2. **Numbers are parameters.** The at-sea scenario, then the same with only numbers changed
   (the current's velocity 0.10 → 0.15 m/s, K1, a wave height, the link's loss): the
   libraries in the compile cache are counted before and after the second run.
3. **A new structure's first run.** An empty compile cache, the at-sea scenario with 12 wave
   components (a structure no run built before), ``formlearn run --no-figures
   --duration 130 --experience-duration 70``: CPU including gcc.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
AT_SEA = ROOT / "examples" / "at_sea_acoustic.toml"

_LEARN = """
import json, sys, time, warnings
warnings.simplefilter("ignore")
sys.path.insert(0, {root!r})
from formlearn_sym.network.assembly import build_network
from formlearn_sym.scenario import load_preset, load_scenario
from formlearn_sym.solver.engine import simulate
sc = load_preset("scaled") if {path!r} == "" else load_scenario({path!r})
net = build_network(sc, "learning")
simulate(net, 1.0)  # build or load the libraries first: the timed run is warm
c0, w0 = time.process_time(), time.perf_counter()
r = simulate(net, {horizon})
print(json.dumps({{"cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - w0,
                  "status": r.status, "method": r.stats["method"], "steps": r.stats["nsteps"],
                  "rejected": r.stats["netfails"], "stages": r.stats["nfevals"],
                  "segments": r.stats["n_segments"]}}))
"""


def _child(code: str, env: dict | None = None) -> dict:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, **(env or {})}, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def all_options_vs_still_water(horizon: float = 1000.0, repeats: int = 5) -> dict:
    """Case 1 of the module docstring."""
    runs = {"ideal": [], "at_sea_acoustic": []}
    for _ in range(repeats):  # interleaved: a change of load hits both alike
        for name, path in (("ideal", ""), ("at_sea_acoustic", str(AT_SEA))):
            runs[name].append(_child(_LEARN.format(root=str(ROOT), path=path, horizon=horizon)))
    med = {k: statistics.median(r["cpu_s"] for r in v) for k, v in runs.items()}
    # the shared machine only ever adds time: the fastest repeat of each is the least
    # disturbed one (timeit's rule), reported beside the medians
    best = {k: min(r["cpu_s"] for r in v) for k, v in runs.items()}
    return {"horizon_s": horizon, "runs": runs, "cpu_s": med, "cpu_s_min": best,
            "ratio": med["at_sea_acoustic"] / med["ideal"],
            "ratio_min": best["at_sea_acoustic"] / best["ideal"],
            "spread_s": {k: [min(r["cpu_s"] for r in v), max(r["cpu_s"] for r in v)]
                         for k, v in runs.items()},
            "methods": {k: v[0]["method"] for k, v in runs.items()},
            # what the machine does not move: the integrator's work (stage evaluations)
            "stages": {k: v[0]["stages"] for k, v in runs.items()},
            "stage_ratio": runs["at_sea_acoustic"][0]["stages"] / runs["ideal"][0]["stages"]}


def _libraries(cache: Path) -> set[str]:
    return {p.name for p in cache.rglob("*.so")}


def numbers_build_nothing() -> dict:
    """Case 2 of the module docstring."""
    with tempfile.TemporaryDirectory(prefix="bench-numbers-") as tmp:
        cache, changed = Path(tmp) / "cache", Path(tmp) / "changed.toml"
        base = AT_SEA.read_text()
        changed.write_text(base.replace("velocity = [0.1, 0.05]", "velocity = [0.15, 0.05]")
                           .replace("Hs = 0.5", "Hs = 0.7").replace("p = 0.2", "p = 0.3")
                           + "\n[gains]\nK1 = 0.6\n")
        env = {"FORMLEARN_CACHE": str(cache)}
        first = _child(_LEARN.format(root=str(ROOT), path=str(AT_SEA), horizon=5.0), env)
        before = _libraries(cache)
        second = _child(_LEARN.format(root=str(ROOT), path=str(changed), horizon=5.0), env)
        after = _libraries(cache)
    return {"libraries_first": len(before), "new_libraries": sorted(after - before),
            "runs": [first, second]}


def new_structure_first_run() -> dict:
    """Case 3 of the module docstring."""
    with tempfile.TemporaryDirectory(prefix="bench-first-") as tmp:
        scen = Path(tmp) / "new.toml"
        scen.write_text(AT_SEA.read_text().replace("n_components = 16", "n_components = 12"))
        cmd = [sys.executable, "-m", "formlearn_sym.cli", "run", "--scenario", str(scen),
               "--no-figures", "--no-progress", "--duration", "130", "--experience-duration", "70",
               "--out", str(Path(tmp) / "run")]
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True,
                       env={**os.environ, "FORMLEARN_CACHE": str(Path(tmp) / "cache")})
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"cpu_s": r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime, "wall_s": wall}


def run_all(repeats: int = 3, horizon: float = 1000.0, log=print) -> dict:
    """Every case; one line each through ``log``."""
    out = {"load_start": os.getloadavg()}
    # at least 5 repeats: single runs of the every-option case spread by a fifth here
    n = max(repeats, 5)
    out["all_options"] = a = all_options_vs_still_water(horizon, n)
    sp = a["spread_s"]
    log(f"(g) {horizon:g} s of learning on the default path: still water {a['cpu_s']['ideal']:.2f} s "
        f"CPU, every option at once {a['cpu_s']['at_sea_acoustic']:.2f} s CPU: "
        f"{a['ratio']:.2f}x ({a['methods']['at_sea_acoustic']}; medians of {n}); fastest "
        f"{a['cpu_s_min']['ideal']:.2f} / {a['cpu_s_min']['at_sea_acoustic']:.2f} s: "
        f"{a['ratio_min']:.2f}x; ranges {sp['ideal'][0]:.2f}-{sp['ideal'][1]:.2f} / "
        f"{sp['at_sea_acoustic'][0]:.2f}-{sp['at_sea_acoustic'][1]:.2f} s; stage evaluations "
        f"{a['stages']['ideal']:,} / {a['stages']['at_sea_acoustic']:,} ({a['stage_ratio']:.2f}x)")
    out["numbers"] = n = numbers_build_nothing()
    log(f"(h) a scenario that differs only in numbers: {len(n['new_libraries'])} new libraries "
        f"(the first built {n['libraries_first']})")
    out["first_run"] = f = new_structure_first_run()
    log(f"(i) a new structure's first formlearn run (130 s + 70 s + 70 s, empty cache, gcc "
        f"included): {f['cpu_s']:.1f} s CPU, {f['wall_s']:.1f} s wall")
    out["load_end"] = os.getloadavg()
    return out
