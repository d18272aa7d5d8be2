"""Study: deterministic learning at sea (current, waves, navigation noise, thrust limits).

Regenerates the table and figure of ``docs/at_sea.md`` (section "Learning at sea")::

    python studies/at_sea.py                          # into runs/studies/at_sea/
    python studies/at_sea.py --out docs/figures       # the committed figure and data
    python studies/at_sea.py --plot-only --out DIR    # redraw DIR/at_sea.json
    python studies/at_sea.py --learn 1000 --reuse 260 # the preset's full phases

Every point is run for ``--seeds`` seeds (default 5). Seed k moves each agent's initial
position by a uniform draw from a 1 m disc and its heading by up to ±0.1 rad (the draw of
``formlearn sweep``'s ``[random]`` axis, ``perturb``), and seeds the wave phases and the
navigation noise with k: the spread over seeds is the run-to-run spread a single run
cannot show. For each seed the ``scaled`` preset learns for ``--learn`` seconds from that
initial state (law (17), averaging window (24) = the last two leader periods), then the
experience controller (27) runs with that W̄ for ``--reuse`` seconds from the same initial
state, in the same sea. Per run:

* tracking RMS of |η_xy − η_d,xy| (m) over the last two periods of each phase, mean over the
  five agents, and the ratio (27)/(16): above 1, reusing the knowledge tracks worse than
  learning did;
* per axis X, Y, N the relative approximation error RMS(F − W̄ᵀS(ν)) / RMS(F) along the
  last two periods of learning (F is what the loop faces: F_eff = F(η, ν_r) − M ν̇_c in a
  current; the true state ν, not the measured one), median over the agents;
* for the thrust limits, the most saturated axis over the last two periods of learning.

The table and the figure give the median over the seeds and its spread (smallest and
largest seed).

Sweeps: current speed (earth x, m/s), wave force amplitude (a sum of three sinusoids at
0.3, 0.7 and 1.3 rad/s, amplitude a on X and Y and a/10 N·m on N), noise σ
(σ_η = (σ, σ, σ/10) m, m, rad and σ_ν = (σ/2, σ/2, σ/20) at 10 Hz), and the scenario-wide
τ_max as a multiple of the orbit's need (from ``formlearn check``) with and without
anti-windup. Output in ``--out`` (default ``runs/studies/at_sea``): ``at_sea.json`` (saved
after every run; a second call with the same settings only runs what is missing) and
``at_sea_sweeps.png``. Every run takes the default path (``solver.method = "auto"``).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's formlearn_sym, not another installed one

from formlearn_sym.check.lower_layer import reference_thrust  # noqa: E402
from formlearn_sym.learning.phases import learn, reuse  # noqa: E402
from formlearn_sym.results.metrics import approximation_rel_rms, tracking_rms  # noqa: E402
from formlearn_sym.scenario import Scenario, load_preset, scenario_from_dict, scenario_to_dict  # noqa: E402
from formlearn_sym.sea.actuators import saturation_fraction  # noqa: E402
from formlearn_sym.sweep.points import perturb  # noqa: E402
from formlearn_sym.sweep.spec import RandomSpec  # noqa: E402

DEFAULT_OUT = ROOT / "runs" / "studies" / "at_sea"
#: seed k's perturbation of the initial state (the same draw as a sweep's [random] axis)
PERTURBATION = {"position_radius": 1.0, "heading": 0.1}

SWEEPS = {
    "current": ("current speed (m/s, earth x)", [0.0, 0.05, 0.1, 0.2],
                lambda v: {"current.velocity": [v, 0.0]} if v else {}),
    "waves": ("wave force amplitude a (N; N·m: a/10)", [0.0, 20.0, 50.0],
              lambda a: {"waves.amplitude": [[a, a, a / 10]] * 3,
                         "waves.frequency": [0.3, 0.7, 1.3]} if a else {}),
    "noise": ("navigation noise σ (m; ν: σ/2 m/s)", [0.0, 0.03, 0.1],
              lambda s: {"navigation.sigma_eta": [s, s, s / 10],
                         "navigation.sigma_nu": [s / 2, s / 2, s / 20]} if s else {}),
}
THRUST = [1.1]


def thrust_need(scenario: Scenario) -> np.ndarray:
    """The orbit's thrust need per axis: max over agents of max |τ_ref| (`formlearn check`)."""
    report = reference_thrust(scenario)
    return np.max([a.max_abs for a in report.agents], axis=0)


def seeded(base: Scenario, updates: dict, seed: int) -> Scenario:
    """``base`` with ``updates``, its initial state perturbed and its random draws seeded by ``seed``."""
    sc = base.with_updates(updates)
    data = scenario_to_dict(sc)
    perturb(data, RandomSpec(seeds=(seed,), **PERTURBATION), seed)
    if sc.waves.enabled:
        data["waves"]["seed"] = seed
    if sc.navigation.enabled:
        data["navigation"]["seed"] = seed
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenario_from_dict(data, source=f"{sc.name}, seed {seed}")


def _cpu() -> float:
    """CPU seconds of this process and of the compilers it waited for."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def run_point(sc: Scenario, t_learn: float, t_reuse: float) -> dict:
    """Learning then reuse in one sea; the figures of merit of the module docstring."""
    t0 = _cpu()
    lr = learn(sc, t_learn)
    out = {"learn_ok": lr.result.ok, "method": lr.result.stats["method"]}
    if not lr.result.ok:
        out["cpu_s"] = _cpu() - t0
        return out
    res = lr.result
    per = sc.phases.metric_periods
    out["track_learn"] = tracking_rms(res, per).tolist()
    out["approx_rel"] = approximation_rel_rms(res, lr.knowledge.W_bar, sc.lattice, per).tolist()
    lim = sc.thrust_limits()
    if np.isfinite(lim).any():
        out["saturated"] = saturation_fraction(res.tau[res.last_periods(per)], lim).tolist()
    ex = reuse(sc, lr.knowledge, t_reuse)
    out["reuse_ok"] = ex.ok
    if ex.ok:
        out["track_reuse"] = tracking_rms(ex, per).tolist()
    out["cpu_s"] = _cpu() - t0
    return out


def _figures(run: dict) -> dict:
    """One run's figures of merit (NaN where a phase did not finish)."""
    f = {"learn": np.mean(run["track_learn"]) if "track_learn" in run else np.nan,
         "reuse": np.mean(run["track_reuse"]) if "track_reuse" in run else np.nan}
    f["ratio"] = f["reuse"] / f["learn"]
    approx = np.median(np.array(run["approx_rel"]), axis=0) if "approx_rel" in run else [np.nan] * 3
    f.update({f"approx_{k}": float(a) for k, a in zip("XYN", approx)})
    f["saturated"] = float(np.max(run["saturated"])) if "saturated" in run else np.nan
    return f


def summary(runs: list[dict]) -> dict:
    """Per figure of merit: (median, smallest, largest) over the seeds' runs."""
    figs = [_figures(r) for r in runs]
    return {k: tuple(float(g(np.array([f[k] for f in figs]))) for g in (np.median, np.min, np.max))
            for k in figs[0]}


def _band(ax, xs, stats, style, label):
    med = [s[0] for s in stats]
    ax.plot(xs, med, style, label=label)
    ax.fill_between(xs, [s[1] for s in stats], [s[2] for s in stats], alpha=0.2,
                    color=ax.lines[-1].get_color(), lw=0)


def plot(results: dict, path: Path) -> None:
    """Medians over the seeds (lines) and their spread (bands: smallest to largest seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    n = results["settings"]["seeds"]
    for c, (name, (label, values, _)) in enumerate(SWEEPS.items()):
        values = [v for v in values if str(v) in results.get(name, {})]  # a partial sweep too
        stats = [summary(results[name][str(v)]) for v in values]
        ax = axes[0, c]
        _band(ax, values, [s["learn"] for s in stats], "o-", "learning (16)(17)")
        _band(ax, values, [s["reuse"] for s in stats], "s--", "experience (27)")
        ax.set_xlabel(label)
        ax.set_ylabel("tracking RMS |η_xy − η_d| (m)")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend()
        ax = axes[1, c]
        for k, axis in zip("XYN", ("X (surge)", "Y (sway)", "N (yaw)")):
            _band(ax, values, [s[f"approx_{k}"] for s in stats], "o-", axis)
        ax.set_xlabel(label)
        ax.set_ylabel("RMS(F − W̄ᵀS) / RMS(F) (–)")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.suptitle(f"scaled preset at sea, {results['settings']['learn_s']:g} s of learning: median "
                 f"over {n} seeds (line) and smallest to largest seed (band); approximation: "
                 f"median agent")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _cell(s: tuple, fmt: str = ".3f") -> str:
    return f"{s[0]:{fmt}} [{s[1]:{fmt}}–{s[2]:{fmt}}]"


def table(results: dict) -> str:
    """The docs' table: median [smallest–largest] over the seeds."""
    rows = [("still water, no noise", results["current"]["0.0"])]
    for name, fmt in (("current", "current {v:g} m/s (earth x)"), ("waves", "waves a = {v:g} N"),
                      ("noise", "noise σ = {v:g} m")):
        rows += [(fmt.format(v=float(v)), runs) for v, runs in results[name].items() if float(v)]
    rows += [(f"τ_max = {k.split('x')[0]} × need" + (", anti-windup" if k.endswith("_aw") else ""), runs)
             for k, runs in results.get("thrust", {}).items()]
    out = ["| sea / limits | learning (16)(17) (m) | experience (27) (m) | ratio (27)/(16) | "
           "approx X | approx Y | approx N | saturated (worst axis) |", "|---|---|---|---|---|---|---|---|"]
    for label, runs in rows:
        s = summary(runs)
        sat = _cell(tuple(100 * x for x in s["saturated"]), ".0f") + " %" if np.isfinite(s["saturated"][0]) else ""
        out.append(f"| {label} | {_cell(s['learn'])} | {_cell(s['reuse'])} | {_cell(s['ratio'], '.2f')} | "
                   f"{_cell(s['approx_X'])} | {_cell(s['approx_Y'])} | {_cell(s['approx_N'])} | {sat} |")
    return "\n".join(out)


def _points(base: Scenario, todo: list[str]):
    """(sweep, value key, updates) of every point to run; still water once, as current 0."""
    for name in SWEEPS:
        if name in todo:
            label, values, upd = SWEEPS[name]
            for v in values:
                yield name, str(v), upd(v)
    if "thrust" in todo:
        need = thrust_need(base)
        for f in THRUST:
            for aw in (False, True):
                yield "thrust", f"{f}x{'_aw' if aw else ''}", {
                    "actuators.tau_max": (f * need).tolist(), "actuators.anti_windup": aw}


def run_study(args) -> dict:
    out_json = args.out / "at_sea.json"
    settings = {"learn_s": args.learn, "reuse_s": args.reuse, "preset": "scaled", "seeds": args.seeds,
                "perturbation": PERTURBATION}
    results = json.loads(out_json.read_text()) if out_json.exists() else {}
    if results.get("settings") != settings:
        results = {}  # other settings: nothing can be kept
    results["settings"] = settings
    base = load_preset("scaled")
    still: dict[int, dict] = {}  # the still-water point is the same in every sweep: run it once
    for name, key, upd in _points(base, args.only or [*SWEEPS, "thrust"]):
        runs = results.setdefault(name, {}).setdefault(key, [])
        for seed in range(len(runs), args.seeds):
            if not upd and seed in still:
                r = still[seed]
            else:
                r = run_point(seeded(base, upd, seed), args.learn, args.reuse)
            runs.append(r)
            out_json.write_text(json.dumps(results, indent=1))
        if not upd:
            still.update(enumerate(runs))
        s = summary(runs)
        print(f"{name} {key}: learn {_cell(s['learn'])} m, reuse {_cell(s['reuse'])} m, ratio "
              f"{_cell(s['ratio'], '.2f')} ({len(runs)} seeds, {sum(r['cpu_s'] for r in runs):.0f} s CPU, "
              f"{sorted({r['method'] for r in runs})})", flush=True)
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT,
                    help="folder of at_sea.json and at_sea_sweeps.png (default runs/studies/at_sea)")
    ap.add_argument("--learn", type=float, default=400.0, help="learning phase (s)")
    ap.add_argument("--reuse", type=float, default=190.0, help="experience phase (s)")
    ap.add_argument("--seeds", type=int, default=5, help="seeds per point (default 5)")
    ap.add_argument("--only", choices=[*SWEEPS, "thrust"], nargs="*", default=None)
    ap.add_argument("--plot-only", action="store_true", help="redraw the figure from OUT/at_sea.json")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error("--seeds must be at least 1")
    args.out.mkdir(parents=True, exist_ok=True)
    results = (json.loads((args.out / "at_sea.json").read_text()) if args.plot_only
               else run_study(args))
    if all(name in results for name in SWEEPS):
        plot(results, args.out / "at_sea_sweeps.png")
        print(table(results))
        print(f"wrote {args.out / 'at_sea_sweeps.png'}")
    print(f"wrote {args.out / 'at_sea.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
