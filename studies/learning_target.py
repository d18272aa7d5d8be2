"""Study: what it takes for the experience controller (27) to track within 1.25x of (16).

Regenerates the table and figure of ``docs/learning_study.md`` section G::

    python studies/learning_target.py                       # the grid, into runs/studies/learning_target/
    python studies/learning_target.py --out docs/figures    # the committed figure and data
    python studies/learning_target.py --plot-only --out DIR # plot DIR/learning_target.json again

Each grid point is one ``formlearn run --no-figures --method lowrank`` of the ``scaled``
preset with ``[gains]`` Gamma/sigma and ``[phases]`` learning_s/window_periods overridden,
run one at a time (a point costs 5-15 s). The figure of merit is the summary's
``experience.ratio_to_learning``: (27)/(16) tracking RMS over the last two periods, per agent.
Records go to ``OUT/learning_target.json``, the figure to ``OUT/learning_target.png``
(``--out``, default ``runs/studies/learning_target``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "runs" / "studies" / "learning_target"
TARGET = 1.25

#: (Gamma, sigma, learning_s, window_periods); everything else is the `scaled` preset
GRID: list[tuple[float, float, float, float]] = (
    [(g, 1e-6, L, 2.0) for g in (15.0, 20.0, 30.0)
     for L in (1000.0, 1500.0, 2000.0, 3000.0, 4000.0)]
    + [(10.0, 1e-6, 2000.0, 2.0)]
    + [(g, 1e-6, L, 2.0) for g in (50.0, 80.0) for L in (1000.0, 2000.0, 4000.0)]
    + [(g, 1e-7, L, 2.0) for g in (15.0, 30.0) for L in (2000.0, 4000.0)]
    + [(15.0, 1e-6, 2000.0, w) for w in (4.0, 8.0)]
    + [(30.0, 1e-6, 2000.0, w) for w in (4.0, 8.0)] + [(30.0, 1e-6, 4000.0, 4.0)]
)
#: points run again with the default integrator (BDF): the winner, its neighbour and `scaled`
CONFIRM: list[tuple[float, float, float, float]] = [
    (15.0, 1e-6, 2000.0, 2.0), (15.0, 1e-6, 1500.0, 2.0), (30.0, 1e-6, 1000.0, 2.0)]


def scenario_text(gamma: float, sigma: float, learning_s: float, window: float) -> str:
    """A scenario file: the `scaled` preset with the learning parameters replaced."""
    return f"""preset = "scaled"
[gains]
beta1 = 5.0
beta2 = 5.0
K1 = 0.5
K2 = 50.0
Gamma = {gamma!r}
sigma = {sigma!r}
[phases]
learning_s = {learning_s!r}
window_periods = {window!r}
experience_s = 260.0
metric_periods = 2.0
"""


def run_point(point: tuple[float, float, float, float], work: Path, method: str) -> dict:
    """Run one grid point with ``formlearn run`` and return its record."""
    gamma, sigma, learning_s, window = point
    tag = f"G{gamma:g}_s{sigma:g}_L{learning_s:g}_w{window:g}_{method}"
    scn = work / f"{tag}.toml"
    scn.write_text(scenario_text(*point))
    out = work / tag
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "formlearn_sym.cli.main", "run", "--scenario", str(scn),
                           "--method", method, "--no-figures", "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT)
    rec = {"Gamma": gamma, "sigma": sigma, "learning_s": learning_s, "window_periods": window,
           "method": method, "exit_code": proc.returncode,
           "run_wall_s": time.perf_counter() - t0}
    if proc.returncode != 0:
        rec["error"] = proc.stderr.strip().splitlines()[-1:]
        return rec
    s = json.loads((out / "summary.json").read_text())
    rec.update(ratio=s["experience"]["ratio_to_learning"],
               learning_rms_m=s["learning"]["tracking_rms"],
               experience_rms_m=s["experience"]["tracking_rms"],
               approx_rel_rms=s["learning"]["approx_rel_rms"],
               weight_drift=s["learning"]["weight_drift"],
               learning_wall_s=s["learning"]["solver"]["wall_s"])
    return rec


def plot(records: list[dict], path: Path) -> None:
    """Ratio per agent against learning time, one panel per Gamma (sigma 1e-6, window 2).

    Lines: the lowrank grid; crosses: the same points with BDF.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gammas = sorted({r["Gamma"] for r in records if "ratio" in r})
    ncol = 3
    nrow = -(-len(gammas) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol, 3.0 * nrow + 0.4), sharex=True,
                             sharey=True, squeeze=False)
    for ax in axes.flat[len(gammas):]:
        ax.set_visible(False)
    for ax, g in zip(axes.flat, gammas):
        base = [r for r in records if "ratio" in r and r["Gamma"] == g
                and r["sigma"] == 1e-6 and r["window_periods"] == 2.0]
        pts = sorted((r for r in base if r["method"] != "bdf"), key=lambda r: r["learning_s"])
        bdf = [r for r in base if r["method"] == "bdf"]
        for i in range(len(pts[0]["ratio"]) if pts else 0):
            line, = ax.plot([r["learning_s"] for r in pts], [r["ratio"][i] for r in pts], "o-",
                            ms=3, label=f"agent {i + 1}")
            ax.plot([r["learning_s"] for r in bdf], [r["ratio"][i] for r in bdf], "x",
                    color=line.get_color(), ms=7, label="BDF" if i == 0 and bdf else None)
        ax.axhline(TARGET, color="k", ls="--", lw=0.8)
        ax.set_title(f"Γ = {g:g}, σ = 1e-6")
        ax.set_xlabel("learning time (s)")
        ax.tick_params(labelbottom=True)  # sharex hides the upper row's ticks
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("(27)/(16) tracking RMS ratio (-)")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("Experience vs learning tracking, last 2 periods (dashed: 1.25 target)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT,
                    help="folder of learning_target.json and .png (default runs/studies/learning_target)")
    ap.add_argument("--plot-only", action="store_true", help="plot the stored JSON again")
    ap.add_argument("--method", default="lowrank",
                    help="integrator for GRID (default lowrank; CONFIRM always uses bdf)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    json_path, png_path = args.out / "learning_target.json", args.out / "learning_target.png"
    if args.plot_only:
        records = json.loads(json_path.read_text())
    else:
        records = []
        with tempfile.TemporaryDirectory(prefix="learning_target_") as tmp:
            for point, method in [(p, args.method) for p in GRID] + [(p, "bdf") for p in CONFIRM]:
                rec = run_point(point, Path(tmp), method)
                records.append(rec)
                print(json.dumps({k: rec.get(k) for k in ("Gamma", "sigma", "learning_s",
                                                          "window_periods", "ratio")}),
                      flush=True)
        json_path.write_text(json.dumps(records, indent=1))
    plot(records, png_path)
    print(f"wrote {png_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
