"""Issue 29 study: wave filtering, so that W̄ learns F and not the waves (docs/at_sea.md).

Measures the ``[wave_filter]`` variants on the ``scaled_reuse`` preset (Γ = 15, its own
2000 s of learning, averaging (24) over the last two periods, then (27) for 260 s from the
same initial state in the same sea)::

    python studies/wave_filter.py OUT           # the grid (65 runs, ~20 min on one core)
    python studies/wave_filter.py OUT --resume  # carry on after an interruption
    python studies/wave_filter.py OUT --plot-only --overwrite   # redraw OUT/wave_filter.png

It writes ``OUT/wave_filter.json`` (every point's numbers, written after each point) and
``OUT/wave_filter.png``; it refuses to replace either unless ``--resume`` or
``--overwrite`` is given. The sea is that of the docs' "Learning at sea": three sinusoids
at 0.3, 0.7 and 1.3 rad/s, amplitude a on X and Y and a/10 on N, seeded phases.

* **grid**: variant (none, harmonic, training, measurement; the option's defaults otherwise)
  × a ∈ {0, 10, 20, 50} N × seeds 0, 1, 2 (a = 0 is one deterministic run). The filter's
  frequencies are given explicitly (0.3, 0.7, 1.3 rad/s), so still water runs it too.
* **gain**: the harmonic variant's g at a = 20 N (0.1, 0.3, 1, 3 1/s), and its leakage λ
  (0.01, 0.03 1/s at the default g).
* **incommensurate**: none and harmonic at a = 20 N with the frequencies × 1.1 (0.33, 0.77,
  1.43 rad/s), which are not harmonics of the leader's 0.1 rad/s.
* **long reuse**: the harmonic variant at a = 0 and 20 N with a 1000 s experience phase
  (the ratio over its last two periods: the filter's start-up transient is over).

Per point: W̄ᵀS vs F, RMS(F − W̄ᵀS)/RMS(F) per agent and axis along the last two periods
of learning (true ν; F the plant's own dynamics, without τ_w); tracking RMS of |η_xy −
η_d,xy| over the last two periods of each phase per agent and their ratio (27)/(16); the
share of F and of the error at the filter frequencies (the part no single-orbit data can
attribute to F or to the waves when the waves are harmonics of the orbit).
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

from formlearn_sym.learning.phases import learn, reuse  # noqa: E402
from formlearn_sym.results.metrics import (approximation_rel_rms, rbf_basis_numpy,  # noqa: E402
                                           tracking_rms)
from formlearn_sym.scenario import Scenario, load_preset  # noqa: E402

PRESET = "scaled_reuse"
FREQS = (0.3, 0.7, 1.3)
VARIANTS = ("none", "harmonic", "training", "measurement")
AMPLITUDES = (0.0, 10.0, 20.0, 50.0)
SEEDS = (0, 1, 2)
GAINS = (0.1, 0.3, 1.0, 3.0)
LEAKAGES = (0.01, 0.03)
OFF_HARMONIC = tuple(round(1.1 * w, 6) for w in FREQS)
LONG_REUSE_S = 1000.0
LONG_AMPLITUDES = (0.0, 20.0)
TARGET_APPROX, TARGET_RATIO = 0.10, 1.25
AXES = ("X (surge)", "Y (sway)", "N (yaw)")
COLORS = {"none": "k", "harmonic": "C0", "training": "C1", "measurement": "C3"}
JSON_NAME, PNG_NAME = "wave_filter.json", "wave_filter.png"


def updates(variant: str, a: float, seed: int, freqs=FREQS, gain: float | None = None,
            leakage: float | None = None) -> dict:
    """The scenario updates of one point."""
    u = {}
    if a:
        u.update({"waves.amplitude": [[a, a, a / 10]] * len(freqs), "waves.frequency": list(freqs),
                  "waves.seed": seed})
    if variant != "none":
        u.update({"wave_filter.enabled": True, "wave_filter.variant": variant,
                  "wave_filter.frequency": list(freqs)})
        if gain is not None:
            u["wave_filter.gain"] = gain
        if leakage is not None:
            u["wave_filter.leakage"] = leakage
    return u


def _share(t: np.ndarray, y: np.ndarray, freqs) -> np.ndarray:
    """Per column of y (n, 3): the fraction of its mean square at the frequencies ``freqs``
    (the sinusoids' Fourier coefficients over the window)."""
    ms = np.mean(y ** 2, axis=0)
    at = sum(np.abs(2 * np.mean(y * np.exp(-1j * w * t)[:, None], axis=0)) ** 2 / 2 for w in freqs)
    return at / np.where(ms > 0, ms, np.nan)


def run_point(sc: Scenario, freqs) -> dict:
    """Learning, (24), reuse: the figures of merit of the module docstring."""
    t0 = time.process_time()
    lr = learn(sc)
    res, out = lr.result, {"learn_ok": bool(lr.result.ok), "learn_status": lr.result.status}
    per = sc.phases.metric_periods
    if res.ok:
        W = lr.knowledge.W_bar
        m = res.last_periods(per)
        t, nu, F = res.time[m], res.nu[m], res.F[m]
        err = np.stack([F[:, i] - rbf_basis_numpy(sc.lattice, nu[:, i]) @ W[i]
                        for i in range(sc.n_agents)], axis=1)
        out.update(track_learn=tracking_rms(res, per).tolist(),
                   approx=approximation_rel_rms(res, W, sc.lattice, per).tolist(),
                   F_share=[_share(t, F[:, i], freqs).tolist() for i in range(sc.n_agents)],
                   err_share=[_share(t, err[:, i], freqs).tolist() for i in range(sc.n_agents)])
        ex = reuse(sc, lr.knowledge)
        out.update(reuse_ok=bool(ex.ok), reuse_status=ex.status)
        if ex.ok:
            out["track_reuse"] = tracking_rms(ex, per).tolist()
            out["ratio"] = (np.asarray(out["track_reuse"]) / np.asarray(out["track_learn"])).tolist()
    out["cpu_s"] = time.process_time() - t0
    return out


def points() -> list[tuple[str, dict]]:
    """(key, spec) of every point, in run order."""
    out = []
    for v in VARIANTS:
        for a in AMPLITUDES:
            for s in (SEEDS if a else SEEDS[:1]):
                out.append((f"grid/{v}/{a:g}/{s}", {"variant": v, "a": a, "seed": s}))
    for g in GAINS:
        for s in SEEDS:
            out.append((f"gain/{g:g}/{s}", {"variant": "harmonic", "a": 20.0, "seed": s, "gain": g}))
    for lam in LEAKAGES:
        for s in SEEDS:
            out.append((f"leak/{lam:g}/{s}", {"variant": "harmonic", "a": 20.0, "seed": s, "leakage": lam}))
    for v in ("none", "harmonic"):
        for s in SEEDS:
            out.append((f"off/{v}/{s}", {"variant": v, "a": 20.0, "seed": s, "freqs": OFF_HARMONIC}))
    for a in LONG_AMPLITUDES:
        for s in (SEEDS if a else SEEDS[:1]):
            out.append((f"long/{a:g}/{s}", {"variant": "harmonic", "a": a, "seed": s,
                                            "experience_s": LONG_REUSE_S}))
    return out


def _same_as(spec: dict, results: dict) -> str | None:
    """A grid point with the same settings (the gain grid's default g is the grid's harmonic)."""
    from formlearn_sym.scenario.sea import WaveFilter

    if spec.get("gain") == WaveFilter().gain and "freqs" not in spec:
        key = f"grid/harmonic/{spec['a']:g}/{spec['seed']}"
        return key if key in results else None
    return None


def run(out_dir: Path, results: dict) -> dict:
    base = load_preset(PRESET)
    for key, spec in points():
        if key in results:
            continue
        same = _same_as(spec, results)
        if same is not None:
            results[key] = results[same]
            continue
        freqs = spec.get("freqs", FREQS)
        u = updates(spec["variant"], spec["a"], spec["seed"], freqs, spec.get("gain"), spec.get("leakage"))
        if "experience_s" in spec:
            u["phases.experience_s"] = spec["experience_s"]
        sc = base.with_updates(u)
        r = run_point(sc, freqs)
        results[key] = {**spec, **r}
        ap = np.max(r["approx"], axis=0) if "approx" in r else [np.nan] * 3
        ratio = np.max(r["ratio"]) if "ratio" in r else np.nan
        print(f"{key}: W^T S vs F worst agent X/Y/N {np.round(ap, 3).tolist()}, (27)/(16) worst "
              f"{ratio:.3f}, learn {r['learn_status']} ({r['cpu_s']:.0f} s CPU)", flush=True)
        _write_json(out_dir / JSON_NAME, results)
    return results


def _write_json(path: Path, results: dict) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(results, indent=1))
    tmp.replace(path)


# ----------------------------------------------------------------------------- summary


def stats(results: dict, keys: list[str]) -> dict:
    """Worst agent per axis (approx) and over agents (ratio), then median, min and max over
    the points ``keys`` (seeds); NaN for a point that diverged."""
    rows = [results[k] for k in keys if k in results]
    ap = np.array([np.max(r["approx"], axis=0) if "approx" in r else [np.nan] * 3 for r in rows])
    ra = np.array([np.max(r["ratio"]) if "ratio" in r else np.nan for r in rows])
    tl = np.array([np.mean(r["track_learn"]) if "track_learn" in r else np.nan for r in rows])
    tr = np.array([np.mean(r["track_reuse"]) if "track_reuse" in r else np.nan for r in rows])
    diverged = sum(not (r["learn_ok"] and r.get("reuse_ok", False)) for r in rows)

    def mmm(x):
        """[median, min, max] of the finite entries (per column of a 2-D x); NaN if none."""
        if x.ndim == 2:
            return [mmm(x[:, k]) for k in range(x.shape[1])]
        ok = x[np.isfinite(x)]
        return [float(np.median(ok)), float(ok.min()), float(ok.max())] if ok.size else [np.nan] * 3

    return {"n": len(rows), "diverged": diverged, "approx": mmm(ap), "ratio": mmm(ra),
            "track_learn": mmm(tl), "track_reuse": mmm(tr)}


def grid_keys(variant: str, a: float) -> list[str]:
    return [f"grid/{variant}/{a:g}/{s}" for s in (SEEDS if a else SEEDS[:1])]


def _cell(m, pct=False) -> str:
    """median (min–max) in a table cell."""
    f = (lambda x: f"{100 * x:.1f}") if pct else (lambda x: f"{x:.3g}")
    if not np.isfinite(m[0]):
        return "diverged"
    return f"{f(m[0])} ({f(m[1])}–{f(m[2])})" if m[1] != m[2] else f(m[0])


def _row(s: dict) -> str:
    return (" | ".join(_cell(m, True) for m in s["approx"])
            + f" | {_cell(s['ratio'])} | {_cell(s['track_learn'])} | {_cell(s['track_reuse'])} |")


def extra_table(results: dict) -> str:
    """The harmonic variant's gain and leakage at a = 20 N, the ×1.1 sea, the long reuse."""
    lines = ["| case | W̄ᵀS vs F X (%) | Y (%) | N (%) | (27)/(16) | learning (m) | experience (m) |",
             "|---|---|---|---|---|---|---|"]
    from formlearn_sym.scenario.sea import WaveFilter

    g0 = WaveFilter().gain
    cases = ([(f"g = {g:g} 1/s" + (" (default)" if g == g0 else ""), [f"gain/{g:g}/{s}" for s in SEEDS])
              for g in GAINS]
             + [(f"λ = {x:g} 1/s", [f"leak/{x:g}/{s}" for s in SEEDS]) for x in LEAKAGES]
             + [(f"×1.1 sea, {v}", [f"off/{v}/{s}" for s in SEEDS]) for v in ("none", "harmonic")]
             + [(f"harmonic, a = {a:g} N, (27) for {LONG_REUSE_S:g} s", [f"long/{a:g}/{s}" for s in SEEDS])
                for a in LONG_AMPLITUDES])
    for name, keys in cases:
        s = stats(results, keys)
        if s["n"]:
            lines.append(f"| {name} | " + _row(s))
    return "\n".join(lines)


def table(results: dict) -> str:
    """The markdown table of docs/at_sea.md: median (min–max over seeds) of the worst agent."""
    cell = _cell

    lines = ["| variant | a (N) | W̄ᵀS vs F X (%) | Y (%) | N (%) | (27)/(16) | learning (m) | experience (m) |",
             "|---|---|---|---|---|---|---|---|"]
    for v in VARIANTS:
        for a in AMPLITUDES:
            s = stats(results, grid_keys(v, a))
            if not s["n"]:
                continue
            div = f" ({s['diverged']} of {s['n']} diverged)" if s["diverged"] else ""
            lines.append(f"| {v} | {a:g}{div} | " + " | ".join(cell(m, True) for m in s["approx"])
                         + f" | {cell(s['ratio'])} | {cell(s['track_learn'])} | {cell(s['track_reuse'])} |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- figure


def _errbar(ax, x, stat, **kw):
    """Median with min–max bars of the rows [median, min, max] of ``stat`` at ``x``."""
    st = np.asarray(stat, float)
    ok = np.isfinite(st[:, 0])
    x = np.asarray(x, float)
    ax.errorbar(x[ok], st[ok, 0], yerr=[st[ok, 0] - st[ok, 1], st[ok, 2] - st[ok, 0]], capsize=3, **kw)


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(14, 8.5), constrained_layout=True)
    amps = np.array(AMPLITUDES)
    for v in VARIANTS:
        st = [stats(results, grid_keys(v, a)) for a in AMPLITUDES]
        if not any(s["n"] for s in st):
            continue
        dx = 0.6 * (VARIANTS.index(v) - 1.5)  # side by side: the seeds' spread stays visible
        for k in range(3):
            _errbar(axes[0, k], amps + dx, [s["approx"][k] if s["n"] else [np.nan] * 3 for s in st],
                    color=COLORS[v], marker="o", label=v)
            for a, s in zip(amps, st):  # a seed that diverged: a cross (at the top if all did)
                if s["n"] and s["diverged"]:
                    y = s["approx"][k][0] if np.isfinite(s["approx"][k][0]) else 20.0
                    axes[0, k].plot([a + dx], [y], "x", color=COLORS[v], ms=12, mew=2)
        _errbar(axes[1, 0], amps + dx, [s["ratio"] if s["n"] else [np.nan] * 3 for s in st],
                color=COLORS[v], marker="o", label=v)
        _errbar(axes[1, 1], amps + dx, [s["track_learn"] if s["n"] else [np.nan] * 3 for s in st],
                color=COLORS[v], marker="o", label=f"{v}, learning (16)(17)")
        _errbar(axes[1, 1], amps + dx, [s["track_reuse"] if s["n"] else [np.nan] * 3 for s in st],
                color=COLORS[v], marker="s", ls="--", mfc="none", label=f"{v}, experience (27)")
    floor = _floor(results)
    for k in range(3):
        ax = axes[0, k]
        ax.axhline(TARGET_APPROX, color="0.5", ls=":", label="target 10 %")
        if floor is not None:
            ax.axhspan(floor[0][k], floor[1][k], color="C0", alpha=0.12,
                       label="F's own share at 0.3, 0.7, 1.3 rad/s (agents' range)")
        ax.set(yscale="log", ylim=(1e-3, 40), xlabel="wave amplitude a (N on X, Y; a/10 N·m on N)",
               ylabel=f"RMS(F − W̄ᵀS)/RMS(F), {AXES[k]} (–)",
               title=f"W̄ᵀS vs F, {AXES[k]}, worst agent")
    axes[0, 0].plot([], [], "x", color="0.3", ms=9, mew=2, label="a seed diverged")
    axes[1, 0].axhline(TARGET_RATIO, color="0.5", ls=":", label="target 1.25")
    axes[1, 0].set(yscale="log", xlabel="wave amplitude a (N)", ylabel="(27)/(16) tracking RMS (–)",
                   title="experience over learning: worst agent")
    axes[1, 1].set(yscale="log", xlabel="wave amplitude a (N)",
                   ylabel="tracking RMS |η_xy − η_d,xy| (m), mean of the agents",
                   title="tracking, last two periods of each phase")
    _gain_panel(axes[1, 2], results)
    for ax in axes.flat:
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    axes[1, 1].legend(fontsize=7, ncol=2)
    fig.suptitle(f"{PRESET} (Γ = 15, 2000 s learning) in waves at 0.3, 0.7, 1.3 rad/s: "
                 "median over 3 seeds, bars min–max")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _floor(results: dict):
    """(min, max) over the agents, per axis, of F's relative RMS at the filter frequencies
    along the still-water orbit: what W̄ lacks if the filter takes all of that content."""
    r = results.get("grid/none/0/0")
    if not r or "F_share" not in r:
        return None
    rel = np.sqrt(np.asarray(r["F_share"], float))
    return rel.min(axis=0), rel.max(axis=0)


def _gain_panel(ax, results: dict) -> None:
    """The harmonic variant's gain g at a = 20 N, and the incommensurate sea."""
    g = np.array(GAINS)
    st = [stats(results, [f"gain/{x:g}/{s}" for s in SEEDS]) for x in GAINS]
    if not any(s["n"] for s in st):
        return
    for k, c in enumerate(("C4", "C5", "C6")):
        _errbar(ax, g, [s["approx"][k] for s in st], color=c, marker="o", label=f"W̄ᵀS vs F, {AXES[k]}")
    _errbar(ax, g, [s["ratio"] for s in st], color="k", marker="s", label="(27)/(16)")
    off = stats(results, [f"off/harmonic/{s}" for s in SEEDS])
    if off["n"]:
        from formlearn_sym.scenario.sea import WaveFilter

        g0 = WaveFilter().gain
        for k, c in enumerate(("C4", "C5", "C6")):
            _errbar(ax, [g0 * 1.15], [off["approx"][k]], color=c, marker="*", ms=11)
        _errbar(ax, [g0 * 1.15], [off["ratio"]], color="k", marker="*", ms=11,
                label="stars: waves at 1.1× (0.33, 0.77, 1.43 rad/s)")
    ax.axhline(TARGET_APPROX, color="0.5", ls=":")
    ax.axhline(TARGET_RATIO, color="0.5", ls=":")
    ax.set(xscale="log", yscale="log", xlabel="resonator gain g (1/s)",
           ylabel="worst agent: RMS(F − W̄ᵀS)/RMS(F) (–), (27)/(16) (–)",
           title="harmonic variant at a = 20 N: gain")
    ax.legend(fontsize=7)


# ----------------------------------------------------------------------------- command


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="output folder (created if missing)")
    ap.add_argument("--resume", action="store_true", help="continue the grid of OUT/wave_filter.json")
    ap.add_argument("--overwrite", action="store_true", help="replace OUT's files of an earlier run")
    ap.add_argument("--plot-only", action="store_true", help="redraw the figure from OUT/wave_filter.json")
    args = ap.parse_args(argv)
    out = args.out
    js, png = out / JSON_NAME, out / PNG_NAME
    if out.exists() and not out.is_dir():
        print(f"error: {out} is not a folder", file=sys.stderr)
        return 2
    mine = [png] if args.plot_only else [js, png]
    taken = [p for p in mine if p.exists() and not (args.overwrite or (args.resume and p in (js, png)))]
    if taken:
        print(f"error: {', '.join(map(str, taken))} exists: give --resume or --overwrite, or another "
              "folder", file=sys.stderr)
        return 2
    results = {}
    if args.plot_only or args.resume:
        try:
            results = json.loads(js.read_text())
        except (OSError, ValueError) as exc:
            print(f"error: cannot read {js}: {exc}", file=sys.stderr)
            return 2
    if not args.plot_only:
        out.mkdir(parents=True, exist_ok=True)
        results = run(out, results)
    plot(results, png)
    print(table(results))
    print(extra_table(results))
    print(f"wrote {png}" + ("" if args.plot_only else f" and {js}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
