"""Speed benchmark: NumPy/SciPy baseline vs the toolkit's simulation paths, side by side.

One run, same scenario and horizon for every path:

(a) ``numpy``     the NumPy right-hand side (benchmarks/numpy_baseline.py) with SciPy
                  ``solve_ivp`` RK45, checked first against ``Network.rhs`` at random states;
(b) ``bdf``       CVODES BDF with the block Newton Jacobian of formlearn_sym.solver.newton,
                  right-hand side and Jacobian compiled to C, cached: the reference of the
                  ratio columns (the shipped presets' method before ``auto``);
    ``default``   :func:`formlearn_sym.solver.engine.simulate` with the scenario's own solver
                  settings (``scaled*`` presets: ``auto``, i.e. lowrank with a compiler);
(c) ``adams``     Adams with functional iteration (no Jacobian), compiled;
    ``bdf_vm``    BDF on CasADi's virtual machine (no C compiler);
    ``adams_vm``  Adams on the virtual machine;
    ``bdf_fused`` ``bdf`` on the fused right-hand side (``solver.rhs = "fused"``,
                  formlearn_sym.solver.fused: hand-written weight passes, same Newton Jacobian);
    ``lowrank``   Dormand–Prince 5(4) with the weights in low-rank stage form, the loop in C
                  (formlearn_sym.solver.lowrank); its "loop s" column is the time inside the C loop,
                  the rest of its wall time is simulate()'s own per-sample work.

Accuracy: every path is also run over the first ``--acc-s`` seconds (≤ 20 s, where
trajectories still agree: beyond it the closed loop amplifies round-off, docs/speed.md) and
compared with a tight-tolerance run (CVODES Adams, rtol 1e-10, atol 1e-12, compiled) — max
|η − η_tight| over all agents and samples.

``--experience S`` also times the experience network (27) over S seconds, W̄ the final
weights of the learning run of the first path.

``--fresh`` times every path in its own fresh child process (spawned; the CPU column is
then that process's ``time.process_time``), so no path runs in the memory, allocator and
thread-pool state the paths before it left behind.

Usage::

    python benchmarks/bench_speed.py            # 300 s, 3 repeats (medians)
    python benchmarks/bench_speed.py --horizon 1000 --paths bdf,lowrank --fresh
    python benchmarks/bench_speed.py --quick    # 20 s, 1 repeat, CI (< 2 min)
    python benchmarks/bench_speed.py --json     # one JSON object on stdout
    python benchmarks/bench_speed.py --paths default,lowrank --full-run   # + formlearn run
    python benchmarks/bench_speed.py --engine   # + the one engine's targets (engine_cases.py)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

warnings.filterwarnings("ignore", category=FutureWarning)
sys.path.insert(0, str(Path(__file__).resolve().parent))
# this checkout's formlearn_sym, not whichever one is installed (a script's sys.path[0] is
# its own folder, so without this an editable install elsewhere would be timed)
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))

from numpy_baseline import NumpyNetwork, solve_ivp_baseline  # noqa: E402

from formlearn_sym.network.assembly import build_network  # noqa: E402
from formlearn_sym.scenario import load_preset  # noqa: E402
from formlearn_sym.solver.engine import simulate  # noqa: E402

PATHS = {
    "bdf": {"method": "bdf", "compile": True},
    "default": {},
    "adams": {"method": "adams", "compile": True},
    "bdf_vm": {"method": "bdf", "compile": False},
    "adams_vm": {"method": "adams", "compile": False},
    "lowrank": {"method": "lowrank"},
    "bdf_fused": {"method": "bdf", "compile": True, "rhs": "fused"},
}


def _loop_seconds(net=None) -> float:
    """Seconds spent inside the low-rank C loop so far (0 for CVODES paths)."""
    from formlearn_sym.solver.lowrank.integrator import loop_seconds

    return loop_seconds()


def rhs_agreement(scenario, net, n_states: int = 5, seed: int = 0) -> float:
    """Max over random states and state blocks of ‖f_np − f_casadi‖∞ / ‖f_casadi‖∞."""
    nb = NumpyNetwork(scenario)
    rng = np.random.default_rng(seed)
    lay = net.layout
    x0 = net.initial_state()
    blocks = [slice(0, lay.n_weights), slice(lay.n_weights, lay.leader.start), lay.leader]
    worst = 0.0
    for _ in range(n_states):
        x = x0 + rng.normal(size=x0.size) * 0.3
        a = np.asarray(net.rhs(x, net.params())).ravel()
        b = nb.rhs(0.0, x)
        for s in blocks:
            worst = max(worst, float(np.max(np.abs(a[s] - b[s])) / np.max(np.abs(a[s]))))
    return worst


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def _last_rms(res, periods: float) -> list[float]:
    """Tracking RMS per agent over the last ``periods`` leader periods (the summary's figure)."""
    e = res.tracking_error()[res.last_periods(periods)]
    return np.sqrt(np.mean(np.sum(e ** 2, axis=2), axis=0)).tolist()


def full_run(preset: str, method: str, repeats: int) -> dict:
    """``formlearn run --preset P --no-figures`` as a user runs it (a child process), warm.

    One untimed run first (it builds and caches every library), then ``repeats`` timed
    runs; medians of the wall time and of the child's CPU time (user + system, from
    ``resource.getrusage(RUSAGE_CHILDREN)``), imports included. The command runs from
    this repository's root with ``python -m``, so it times this checkout's code.
    """
    import resource
    import subprocess
    import tempfile

    root = Path(__file__).resolve().parents[1]
    walls, cpus = [], []
    with tempfile.TemporaryDirectory(prefix="bench-run-") as tmp:
        cmd = [sys.executable, "-m", "formlearn_sym.cli", "run", "--preset", preset,
               "--no-figures", "--no-progress", "--out", str(Path(tmp) / "run")]
        if method != "default":  # default: the preset's own solver.method (auto on scaled*)
            cmd += ["--method", method]
        for k in range(repeats + 1):
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            subprocess.run(cmd, cwd=root, check=True, capture_output=True)
            w = time.perf_counter() - t0
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            if k:
                walls.append(w)
                cpus.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
        sm = json.loads((Path(tmp) / "run" / "summary.json").read_text())
    return {"wall_s": statistics.median(walls), "cpu_s": statistics.median(cpus),
            "walls_s": walls, "cpus_s": cpus, "load_after": os.getloadavg(),
            "method_used": sm["learning"].get("solver", {}).get("method"),
            "phase_wall_s": sm["wall_s"],
            "learning_rms_m": sm["learning"]["tracking_rms"],
            "experience_rms_m": sm["experience"]["tracking_rms"],
            "baseline_rms_m": sm["experience_zero"]["tracking_rms"]}


def _run_path_child(preset, mode, horizon, overrides, repeats, weights):
    """:func:`run_path` in a fresh process (``--fresh``); the result without the arrays
    a parent cannot use."""
    sc = load_preset(preset)
    net = build_network(sc, mode)
    r = run_path(sc, net, horizon, overrides, repeats, weights=weights)
    r["eta"] = r["result"].eta if mode == "learning" else None
    r.pop("result")
    r["load_after"] = os.getloadavg()
    return r


def run_path_fresh(preset, mode, horizon, overrides, repeats, weights=None):
    """:func:`run_path` in its own spawned process (no state left by earlier paths)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as ex:
        return ex.submit(_run_path_child, preset, mode, horizon, overrides, repeats,
                         weights).result()


def run_path(sc, net, horizon, overrides, repeats, weights=None):
    so = dataclasses.replace(sc.solver, **overrides)
    walls, cpus, loops, res = [], [], [], None
    first = None
    for k in range(repeats + 1):
        # the first call includes integrator creation (and compilation on a cold cache)
        loop0 = _loop_seconds(net)
        t0, c0 = time.perf_counter(), time.process_time()
        res = simulate(net, horizon, settings=so, weights=weights)
        w, c = time.perf_counter() - t0, time.process_time() - c0
        if k == 0:
            first = w
        else:
            walls.append(w)
            cpus.append(c)
            loops.append(_loop_seconds(net) - loop0)
    st = res.stats
    return {
        "wall_s": statistics.median(walls),
        "walls_s": walls,
        "cpu_s": statistics.median(cpus),
        "loop_s": statistics.median(loops) if any(loops) else None,
        "first_run_s": first,
        "steps": int(st.get("nsteps", 0)),
        "rhs_evals": int(st.get("nfevals", 0)),
        "rhs_us": 1e6 * st.get("rhs_wall_s", 0.0) / max(1, st.get("nfevals", 1)),
        "create_s": st.get("create_s"),
        "status": res.status,
        "tracking_rms_last_m": _last_rms(res, sc.phases.metric_periods),
        "final_state": res.final_state,
        "result": res,
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="scaled")
    ap.add_argument("--horizon", type=float, default=None, help="simulated seconds (300; quick 20)")
    ap.add_argument("--repeats", type=int, default=None, help="timed repeats per path (3; quick 1)")
    ap.add_argument("--paths", default=None, help="comma list of " + ",".join(PATHS))
    ap.add_argument("--acc-s", type=float, default=None, help="accuracy horizon (20; quick 5)")
    ap.add_argument("--experience", type=float, default=None,
                    help="also time the experience network over this many seconds")
    ap.add_argument("--no-numpy", action="store_true", help="skip the NumPy baseline run")
    ap.add_argument("--full-run", action="store_true",
                    help="also time the whole `formlearn run --no-figures` (warm) per method")
    ap.add_argument("--fresh", action="store_true",
                    help="time every path in its own fresh child process")
    ap.add_argument("--quick", action="store_true", help="CI mode: 20 s, 1 repeat, 5 s accuracy")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--engine", action="store_true",
                    help="also every option at once vs still water, numbers-only changes and a "
                         "new structure's first run (benchmarks/engine_cases.py)")
    a = ap.parse_args(argv)
    horizon = a.horizon or (20.0 if a.quick else 300.0)
    repeats = a.repeats or (1 if a.quick else 3)
    acc_s = min(a.acc_s or (5.0 if a.quick else 20.0), horizon)
    paths = (a.paths or ("bdf,adams,lowrank" if a.quick else ",".join(PATHS))).split(",")
    for name in paths:
        if name not in PATHS:
            ap.error(f"--paths: unknown path {name!r} (one of {', '.join(PATHS)})")
    log = (lambda *m: print(*m, file=sys.stderr, flush=True)) if a.json else \
        (lambda *m: print(*m, flush=True))

    sc = load_preset(a.preset)
    net = build_network(sc, "learning")
    x0 = net.initial_state()
    out: dict = {"preset": a.preset, "horizon_s": horizon, "repeats": repeats,
                 "n_states": net.layout.size, "machine": machine(),
                 "rtol": sc.solver.rtol, "atol": sc.solver.atol,
                 "code": str(Path(sys.modules["formlearn_sym"].__file__).parent),
                 "load_start": os.getloadavg()}
    log(f"timing {out['code']} (load average {out['load_start'][0]:.2f}, "
        f"{out['load_start'][1]:.2f}, {out['load_start'][2]:.2f})")

    rel = rhs_agreement(sc, net)
    out["rhs_rel_diff_numpy_vs_casadi"] = rel
    log(f"RHS NumPy vs CasADi at random states: {rel:.2e} relative (blockwise max)")

    nb = NumpyNetwork(sc)
    t0 = time.perf_counter()
    for _ in range(200):
        nb.rhs(0.0, x0)
    out["numpy_rhs_us"] = (time.perf_counter() - t0) / 200 * 1e6
    if a.no_numpy:
        xf_np, st_np = None, {"wall_s": float("nan"), "nfev": 0}
    else:
        c0 = time.process_time()
        xf_np, st_np = solve_ivp_baseline(sc, x0, horizon, rtol=sc.solver.rtol,
                                          atol=sc.solver.atol)
        st_np["cpu_s"] = time.process_time() - c0
    out["numpy_wall_s"] = st_np["wall_s"]
    out["numpy_cpu_s"] = st_np.get("cpu_s", float("nan"))
    out["numpy_rhs_evals"] = st_np["nfev"]
    run_np = "skipped (--no-numpy)" if a.no_numpy else \
        f"{st_np['wall_s']:.2f} s, {st_np['nfev']} evals"
    log(f"(a) numpy RK45: {run_np}, {out['numpy_rhs_us']:.0f} µs/eval")

    lay = net.layout
    eta_idx = np.concatenate([np.arange(lay.field(i, "eta").start, lay.field(i, "eta").stop)
                              for i in range(1, sc.n_agents + 1)])
    results = {}
    for name in paths:
        load0 = os.getloadavg()
        r = run_path_fresh(a.preset, "learning", horizon, PATHS[name], repeats) if a.fresh \
            else run_path(sc, net, horizon, PATHS[name], repeats)
        r["load_before"] = load0
        results[name] = r
        loop = "" if r["loop_s"] is None else f" (C loop {r['loop_s']:.2f} s)"
        log(f"({'b' if name == 'default' else 'c'}) {name}: {r['wall_s']:.2f} s median{loop} "
            f"(first {r['first_run_s']:.2f} s), {r['steps']} steps, {r['rhs_evals']} evals, "
            f"{r['rhs_us']:.0f} µs/eval, status {r['status']}")

    # accuracy against a tight run over the first acc_s seconds
    tight = dataclasses.replace(sc.solver, method="adams", compile=True, rtol=1e-10, atol=1e-12)
    ref = simulate(net, acc_s, settings=tight)
    for name in paths:
        so = dataclasses.replace(sc.solver, **PATHS[name])
        r = simulate(net, acc_s, settings=so)
        results[name]["eta_err_vs_tight_m"] = float(np.max(np.abs(r.eta - ref.eta)))
    out["acc_horizon_s"] = acc_s

    base = results.get("bdf", results.get("default"))
    out["reference_path"] = "bdf" if "bdf" in results else "default"
    out["paths"] = {}
    for name, r in results.items():
        d = {k: v for k, v in r.items() if k not in ("final_state", "result", "eta")}
        d["ratio_vs_numpy"] = out["numpy_wall_s"] / r["wall_s"]
        d["cpu_ratio_vs_numpy"] = out["numpy_cpu_s"] / r["cpu_s"]
        if base is not None:
            d["cpu_ratio_vs_default"] = base["cpu_s"] / r["cpu_s"]
            d["rms_rel_diff_vs_default"] = float(np.max(np.abs(
                np.asarray(r["tracking_rms_last_m"]) / np.asarray(base["tracking_rms_last_m"]) - 1)))
        d["eta_final_diff_vs_numpy_m"] = float("nan") if xf_np is None else float(np.max(
            np.abs(r["final_state"][eta_idx] - xf_np[eta_idx])))
        if base is not None:
            d["eta_final_diff_vs_default_m"] = float(np.max(np.abs(
                r["final_state"][eta_idx] - base["final_state"][eta_idx])))
        out["paths"][name] = d
    if base is not None:
        out.update({"default_wall_s": base["wall_s"], "default_first_run_s": base["first_run_s"],
                    "rhs_us": base["rhs_us"], "ratio_vs_numpy": out["numpy_wall_s"] / base["wall_s"],
                    "default_steps": base["steps"]})
    fastest = min(out["paths"], key=lambda k: out["paths"][k]["wall_s"])
    out["fastest_path"] = fastest

    if a.experience:
        first = results[paths[0]]
        W = first["final_state"][: lay.n_weights].reshape(sc.n_agents, 3, -1).transpose(0, 2, 1)
        enet = build_network(sc, "experience")
        out["experience"] = {"horizon_s": a.experience, "paths": {}}
        for name in paths:
            r = run_path(sc, enet, a.experience, PATHS[name], repeats, weights=W)
            out["experience"]["paths"][name] = {k: v for k, v in r.items()
                                                if k not in ("final_state", "result")}
            log(f"(e) experience {name}: {r['wall_s']:.3f} s median, {r['steps']} steps")

    if a.full_run:
        out["full_run"] = {}
        for name in paths:
            if name not in ("default", "bdf", "adams", "lowrank"):
                continue  # the run pipeline takes the scenario's solver: compiled methods only
            out["full_run"][name] = fr = full_run(a.preset, name, repeats)
            log(f"(f) formlearn run --no-figures, {name}: {fr['wall_s']:.2f} s wall, "
                f"{fr['cpu_s']:.2f} s CPU (child process, imports included; medians, warm)")

    if a.engine:
        from engine_cases import run_all

        out["engine"] = run_all(repeats, 1000.0 if not a.quick else 100.0, log)

    if a.json:
        print(json.dumps(out, indent=1, default=float))
    else:
        print(f"\n{a.preset}, {horizon:g} s simulated, {out['n_states']} states, "
              f"medians of {repeats}; {out['machine']}")
        hdr = (f"{'path':<13}{'wall s':>8}{'CPU s':>8}{'loop s':>8}{'first s':>9}{'steps':>8}"
               f"{'evals':>8}{'µs/RHS':>8}{'×np CPU':>8}{'×' + out['reference_path'] + ' CPU':>10}{'Δη end vs np':>14}"
               f"{'Δη vs tight':>13}{'ΔRMS vs ' + out['reference_path']:>14}{'load':>6}")
        print(hdr)
        print(f"{'numpy RK45':<13}{out['numpy_wall_s']:>8.2f}{out['numpy_cpu_s']:>8.2f}{'':>8}"
              f"{'':>9}{'':>8}{out['numpy_rhs_evals']:>8}{out['numpy_rhs_us']:>8.0f}{1.0:>8.2f}")
        for name, d in out["paths"].items():
            loop = "" if d["loop_s"] is None else f"{d['loop_s']:.2f}"
            rhs_us = f"{d['rhs_us']:.0f}" if d["rhs_us"] else ""  # CVODES' RHS timer only
            vs_default = d.get("cpu_ratio_vs_default", float("nan"))
            print(f"{name:<13}{d['wall_s']:>8.2f}{d['cpu_s']:>8.2f}{loop:>8}{d['first_run_s']:>9.2f}"
                  f"{d['steps']:>8}{d['rhs_evals']:>8}{rhs_us:>8}"
                  f"{d['cpu_ratio_vs_numpy']:>8.2f}{vs_default:>10.2f}"
                  f"{d['eta_final_diff_vs_numpy_m']:>14.2e}{d['eta_err_vs_tight_m']:>13.2e}"
                  f"{d.get('rms_rel_diff_vs_default', float('nan')):>14.2e}{d['load_before'][0]:>6.1f}")
        if "experience" in out:
            print(f"experience network, {out['experience']['horizon_s']:g} s:")
            for name, d in out["experience"]["paths"].items():
                print(f"{name:<13}{d['wall_s']:>8.3f}{'':>8}{d['first_run_s']:>9.3f}{d['steps']:>8}"
                      f"{d['rhs_evals']:>8}")
        if out.get("full_run"):
            print("formlearn run --no-figures (learning + experience + W̄ = 0), a child process "
                  "with its imports, warm, medians:")
            for name, fr in out["full_run"].items():
                print(f"{name:<13}{fr['wall_s']:>8.2f} s wall {fr['cpu_s']:>8.2f} s CPU "
                      f"({fr['method_used']}, load {fr['load_after'][0]:.1f})   learning RMS "
                      + " ".join(f"{v:.4g}" for v in fr["learning_rms_m"]) + "   (27) RMS "
                      + " ".join(f"{v:.4g}" for v in fr["experience_rms_m"]))
        print(f"(Δη vs tight: max |η − η(rtol 1e-10)| over the first {acc_s:g} s; "
              f"Δη end: at {horizon:g} s, where the closed loop amplifies round-off; "
              f"ΔRMS vs dflt: max relative difference of the last-{sc.phases.metric_periods:g}-period "
              f"tracking RMS per agent; CPU: time.process_time, all threads of "
              f"{'each path' + chr(39) + 's fresh child process' if a.fresh else 'this process'}; "
              f"ratios against {out['reference_path']}; load: 1-min load average before the path)")
    return out


if __name__ == "__main__":
    main()
