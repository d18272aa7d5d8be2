"""Issue 15 study: deterministic learning at sea (current, waves, navigation noise, thrust limits).

Regenerates the tables and figures of ``docs/at_sea.md`` (section "Learning at sea")::

    python studies/at_sea.py                 # the short sweep (~10-20 min CPU, loaded machine)
    python studies/at_sea.py --learn 1000 --reuse 260   # the preset's full phases (slow)

For each point the ``scaled`` preset learns for ``--learn`` seconds from its own initial
state (law (17), averaging window (24) = the last two leader periods), then the
experience controller (27) runs with that W̄ for ``--reuse`` seconds from the same initial
state, in the same sea (same seeds). Reported per point:

* tracking RMS of |η_xy − η_d,xy| (m) over the last two periods of each phase, mean over the
  five agents, and the ratio (27)/(16): above 1, reusing the knowledge tracks worse than
  learning did;
* per axis X, Y, N the relative approximation error RMS(F − W̄ᵀS(ν)) / RMS(F) along the
  last two periods of learning (F is what the loop faces: F_eff = F(η, ν_r) − M ν̇_c in a
  current; the true state ν, not the measured one), median over the agents;
* for the thrust limits, the tracking of the learning phase and the most saturated axis.

Sweeps: current speed (earth x, m/s), wave force amplitude (a sum of three sinusoids at
0.3, 0.7 and 1.3 rad/s, amplitude a on X and Y and a/10 N·m on N, seeded), noise σ
(σ_η = (σ, σ, σ/10) m, m, rad and σ_ν = (σ/2, σ/2, σ/20) at 10 Hz), and the scenario-wide
τ_max as a multiple of the orbit's need (from ``formlearn check``) with and without
anti-windup. Output: ``docs/figures/at_sea.json`` and ``docs/figures/at_sea_*.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's formlearn_sym, not another installed one

from formlearn_sym.check.lower_layer import reference_thrust  # noqa: E402
from formlearn_sym.learning import learn, reuse  # noqa: E402
from formlearn_sym.metrics import approximation_rel_rms, tracking_rms  # noqa: E402
from formlearn_sym.scenario import Scenario, load_preset  # noqa: E402
from formlearn_sym.sea.actuators import saturation_fraction  # noqa: E402

FIG = ROOT / "docs" / "figures"



def thrust_need(scenario: Scenario) -> np.ndarray:
    """The orbit's thrust need per axis: max over agents of max |τ_ref| (`formlearn check`)."""
    report = reference_thrust(scenario)
    return np.max([a.max_abs for a in report.agents], axis=0)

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


def run_point(sc: Scenario, t_learn: float, t_reuse: float) -> dict:
    """Learning then reuse in one sea; the figures of merit of the module docstring."""
    t0 = time.process_time()
    lr = learn(sc, t_learn)
    out = {"learn_ok": lr.result.ok}
    if not lr.result.ok:
        out["cpu_s"] = time.process_time() - t0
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
    out["cpu_s"] = time.process_time() - t0
    return out


def _summary(p: dict) -> dict:
    s = {"learn": np.mean(p["track_learn"]) if "track_learn" in p else np.nan,
         "reuse": np.mean(p["track_reuse"]) if "track_reuse" in p else np.nan}
    s["ratio"] = s["reuse"] / s["learn"]
    s["approx"] = np.median(np.array(p["approx_rel"]), axis=0) if "approx_rel" in p else [np.nan] * 3
    return s


def _plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    for c, (name, (label, values, _)) in enumerate(SWEEPS.items()):
        values = [v for v in values if str(v) in results.get(name, {})]  # a partial sweep too
        pts = [_summary(results[name][str(v)]) for v in values]
        ax = axes[0, c]
        ax.plot(values, [p["learn"] for p in pts], "o-", label="learning (16)(17)")
        ax.plot(values, [p["reuse"] for p in pts], "s--", label="experience (27)")
        ax.set_xlabel(label)
        ax.set_ylabel("tracking RMS |η_xy − η_d| (m)")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend()
        ax = axes[1, c]
        for k, axis in enumerate(("X (surge)", "Y (sway)", "N (yaw)")):
            ax.plot(values, [p["approx"][k] for p in pts], "o-", label=axis)
        ax.set_xlabel(label)
        ax.set_ylabel("RMS(F − W̄ᵀS) / RMS(F) (–)")
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.suptitle("scaled preset at sea: tracking and learned approximation (median agent)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--learn", type=float, default=400.0, help="learning phase (s)")
    ap.add_argument("--reuse", type=float, default=190.0, help="experience phase (s)")
    ap.add_argument("--only", choices=[*SWEEPS, "thrust"], nargs="*", default=None)
    ap.add_argument("--plot-only", action="store_true", help="redraw the figure from at_sea.json")
    args = ap.parse_args()
    if args.plot_only:
        _plot(json.loads((FIG / "at_sea.json").read_text()), FIG / "at_sea_sweeps.png")
        return
    base = load_preset("scaled")
    FIG.mkdir(parents=True, exist_ok=True)
    out_json = FIG / "at_sea.json"
    results = json.loads(out_json.read_text()) if out_json.exists() else {}
    todo = args.only or [*SWEEPS, "thrust"]
    same = results.get("settings") == {"learn_s": args.learn, "reuse_s": args.reuse, "preset": "scaled"}
    results["settings"] = {"learn_s": args.learn, "reuse_s": args.reuse, "preset": "scaled"}
    still = None  # the still-water point is the same in every sweep: run it once
    for name in SWEEPS:
        if name not in todo:
            continue
        label, values, upd = SWEEPS[name]
        results[name] = results.get(name, {}) if same else {}
        for v in values:
            if str(v) in results[name]:  # kept from an earlier run with the same settings
                r = results[name][str(v)]
            elif not upd(v) and still is not None:
                r = still
            else:
                r = run_point(base.with_updates(upd(v)), args.learn, args.reuse)
            if not upd(v):
                still = r
            results[name][str(v)] = r
            s = _summary(r)
            print(f"{name} {v:g}: learn {s['learn']:.3f} m, reuse {s['reuse']:.3f} m, ratio "
                  f"{s['ratio']:.2f}, approx X/Y/N {np.round(s['approx'], 3).tolist()} "
                  f"({r['cpu_s']:.0f} s CPU)", flush=True)
            out_json.write_text(json.dumps(results, indent=1))
    if "thrust" in todo:
        results["thrust"] = {}
        need = thrust_need(base)
        for f in THRUST:
            for aw in (False, True):
                upd = {"actuators.tau_max": (f * need).tolist(), "actuators.anti_windup": aw}
                r = run_point(base.with_updates(upd), args.learn, args.reuse)
                results["thrust"][f"{f}x{'_aw' if aw else ''}"] = r
                sat = np.max(r.get("saturated", [[np.nan]]))
                print(f"tau_max {f}x need, anti_windup {aw}: learn tracking per agent "
                      f"{np.round(r.get('track_learn', [np.nan]), 3).tolist()} m, worst saturated "
                      f"{sat:.0%} ({r['cpu_s']:.0f} s CPU)", flush=True)
                out_json.write_text(json.dumps(results, indent=1))
    if all(name in results for name in SWEEPS):
        _plot(results, FIG / "at_sea_sweeps.png")
        print(f"wrote {FIG / 'at_sea_sweeps.png'}")
    print(f"wrote {out_json}")


if __name__ == "__main__":
    main()
