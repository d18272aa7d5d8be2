"""Study: how much of the scheme survives acoustic links, and how many bits per second it needs.

Regenerates the tables and figure of ``docs/comms.md`` ("The study")::

    python studies/comms.py                       # 19 learning runs of 300 s, into runs/studies/comms/
    python studies/comms.py --out docs/figures    # the committed figure and data
    python studies/comms.py --resume --out DIR    # only the runs missing from DIR/comms_study.json
    python studies/comms.py --plot-only --out DIR # plot DIR/comms_study.json again

A cheap version: learning runs of 300 s (not the preset's 1000 s), oracle-free (the full
learning network (3)(4)(16)(17)), the ``scaled`` preset with a ``[comms]`` section, every run
starting from converged estimates (χ̂_i = χ0(0), Â_i = A0: from the preset's zero estimates a
sampled link makes each delivery a 20 m jump of the reference and the 0.5 s and 1 s runs
diverge within 2 s; docs/comms.md). Per run, over the last leader period (62.8 s):

* tracking error: RMS of the position error |(x, y) − (x_d, y_d)| over agents, m;
* observer error: RMS of |χ̂ position − χ0 position| over agents, m;
* learning error: RMS(ŴᵀS − F) / RMS(F) over agents and axes (1 = learned nothing).

Axes: the broadcast period (zero-order and propagating hold, no delay), the delay and the
independent loss rate (period 1 s with the propagating hold, 0.5 s with the zero-order hold). The
check's spectral radius (``formlearn check``'s sampled-observer map, hybrid and, for
contrast, fully discrete) is drawn over the same period axis. Records go to
``OUT/comms_study.json``, the figure to ``OUT/comms_study.png`` (``--out``, default
``runs/studies/comms``). Every run takes the default path (``solver.method = "auto"``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's formlearn_sym

from formlearn_sym.check.comms import check_comms  # noqa: E402
from formlearn_sym.comms.quantize import FORMATS, message_bytes  # noqa: E402
from formlearn_sym.network.assembly import build_network  # noqa: E402
from formlearn_sym.scenario import load_preset  # noqa: E402
from formlearn_sym.solver.engine import simulate  # noqa: E402

DEFAULT_OUT = ROOT / "runs" / "studies" / "comms"
DURATION = 300.0
#: tracking RMS within this factor of the continuous run counts as acceptable
ACCEPTABLE = 1.25

#: (label, axis, value, [comms] updates)
RUNS: list[tuple[str, str, float, dict]] = (
    [("continuous", "none", 0.0, {})]
    + [(f"zoh T={T:g}", "period_zoh", T, {"comms.periods": T}) for T in (0.25, 0.5, 1.0, 2.0)]
    + [(f"propagate T={T:g}", "period_propagate", T,
        {"comms.periods": T, "comms.hold": "propagate"}) for T in (1.0, 2.0, 4.0, 8.0)]
    + [(f"propagate T=1 d={d:g}", "delay", d,
        {"comms.periods": 1.0, "comms.hold": "propagate", "comms.delay": d}) for d in (1.0, 2.0, 4.0)]
    + [(f"propagate T=1 loss={p:g}", "loss", p,
        {"comms.periods": 1.0, "comms.hold": "propagate", "comms.seed": 1,
         "comms.loss": {"model": "bernoulli", "p": p}}) for p in (0.2, 0.5, 0.8)]
    + [(f"zoh T=0.5 d={d:g}", "delay_zoh", d, {"comms.periods": 0.5, "comms.delay": d})
       for d in (0.5, 1.0)]
    + [(f"zoh T=0.5 loss={p:g}", "loss_zoh", p,
        {"comms.periods": 0.5, "comms.seed": 1, "comms.loss": {"model": "bernoulli", "p": p}})
       for p in (0.3, 0.6)]
)


def run_one(label: str, axis: str, value: float, upd: dict) -> dict:
    """One learning run and its three figures of merit."""
    # converged estimates (leader.estimates0): the same x(0) the recorded runs used
    sc = load_preset("scaled").with_updates({"leader.estimates0": "converged", **upd})
    net = build_network(sc, "learning")
    c = time.process_time()
    r = simulate(net, DURATION)
    rec = {"label": label, "axis": axis, "value": value, "status": r.status,
           "cpu_s": time.process_time() - c, "method": r.stats["method"],
           "comms": r.stats.get("comms")}
    if r.ok:
        m = r.last_periods(1)
        e = r.tracking_error()[m][..., 0:2]
        o = (r.chi_hat - r.chi0[:, None, :])[m][..., 0:2]
        rec.update(tracking_rms_m=float(np.sqrt(np.mean(np.sum(e ** 2, axis=-1)))),
                   observer_rms_m=float(np.sqrt(np.mean(np.sum(o ** 2, axis=-1)))),
                   learning_error=float(np.sqrt(np.mean((r.WS[m] - r.F[m]) ** 2))
                                        / np.sqrt(np.mean(r.F[m] ** 2))))
    else:
        rec["diagnosis"] = {k: r.diagnosis.get(k) for k in ("time", "reason")} if r.diagnosis else None
    print(json.dumps(rec), flush=True)
    return rec


def radii() -> dict:
    """The check's spectral radius over the period axis (hybrid both holds, fully discrete)."""
    periods = np.geomspace(0.05, 10.0, 40)
    out = {"period": periods.tolist(), "hybrid_zoh": [], "hybrid_propagate": [], "fully_discrete": []}
    base = load_preset("scaled")
    for T in periods:
        for hold in ("zoh", "propagate"):
            c = check_comms(base.with_updates({"comms.periods": float(T), "comms.hold": hold}))
            out[f"hybrid_{hold}"].append(c.sampled["spectral_radius"])
            if hold == "zoh":
                out["fully_discrete"].append(c.sampled["fully_discrete_radius"])
    c = check_comms(base.with_updates({"comms.periods": 1.0}))
    out["fully_discrete_boundary_s"] = c.sampled["period_boundary"]["value"]
    return out


def bitrate_rows(records: list[dict]) -> list[dict]:
    """Bit rate per format at the largest acceptable period of each hold (5 agents broadcasting)."""
    cont = next(r for r in records if r["axis"] == "none")["tracking_rms_m"]
    rows = []
    for axis in ("period_zoh", "period_propagate"):
        ok = [r["value"] for r in records if r["axis"] == axis and r["status"] == "ok"
              and r["tracking_rms_m"] <= ACCEPTABLE * max(cont, 0.01)]
        T = max(ok) if ok else None
        for fmt in FORMATS:
            b = message_bytes(fmt)
            rows.append({"hold": axis.split("_")[1], "period_s": T, "format": fmt, "bytes": b,
                         "bit_s_per_agent": None if T is None else 8 * b / T,
                         "bit_s_all_5": None if T is None else 5 * 8 * b / T})
    return rows


def plot(data: dict, png_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    recs = data["runs"]
    cont = next(r for r in recs if r["axis"] == "none")
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))

    def series(axis):
        rs = sorted((r for r in recs if r["axis"] == axis), key=lambda r: r["value"])
        return rs

    def draw(a, axis, xlab, key, style, name):
        rs = series(axis)
        # the zero-delay / zero-loss point of the same hold and period
        base = {"delay_zoh": ("period_zoh", 0.5), "loss_zoh": ("period_zoh", 0.5),
                "loss": ("period_propagate", 1.0)}.get(axis)
        if base is not None:
            rs = [dict(r, value=0.0) for r in recs
                  if r["axis"] == base[0] and r["value"] == base[1]] + rs
        xs = [r["value"] for r in rs if r["status"] == "ok"]
        ys = [r[key] for r in rs if r["status"] == "ok"]
        if xs:
            a.plot(xs, ys, style, label=name)
        bad = [r["value"] for r in rs if r["status"] != "ok"]
        for b in bad:
            a.axvline(b, color="r", ls=":", lw=1)
        a.set_xlabel(xlab)

    a = ax[0, 0]
    for axis, hold in (("period_zoh", "zero-order hold"), ("period_propagate", "propagating hold")):
        draw(a, axis, "broadcast period T (s)", "tracking_rms_m", "o-", f"tracking, {hold}")
        draw(a, axis, "broadcast period T (s)", "observer_rms_m", "s--", f"observer, {hold}")
    a.axhline(cont["tracking_rms_m"], color="k", lw=0.8, label="tracking, continuous")
    a.set_xscale("log")
    a.set_yscale("log")
    a.set_ylim(1e-2, 3e3)  # room above the data for the legend
    a.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    a.set_xticks([0.25, 0.5, 1, 2, 4, 8], ["0.25", "0.5", "1", "2", "4", "8"])
    a.text(0.3, 0.02, "observer error, propagating hold: < 1e-14 m (below the axis)", fontsize=7)
    a.set_ylabel("RMS position error, last period (m)")
    a.set_title("(a) vs broadcast period (red dotted: run diverged)")
    a.legend(fontsize=7)

    a = ax[0, 1]
    xl = "packet delay d (s)"
    draw(a, "delay", xl, "tracking_rms_m", "o-", "tracking, propagating hold, T = 1 s")
    draw(a, "delay_zoh", xl, "tracking_rms_m", "o-", "tracking, zero-order hold, T = 0.5 s")
    draw(a, "delay_zoh", xl, "observer_rms_m", "s--", "observer, zero-order hold, T = 0.5 s")
    a.axhline(cont["tracking_rms_m"], color="k", lw=0.8, label="tracking, continuous")
    a.set_yscale("log")
    a.set_ylabel("RMS position error, last period (m)")
    a.set_title("(b) vs delay")
    a.legend(fontsize=7)

    a = ax[1, 0]
    xl = "packet loss rate p (-)"
    draw(a, "loss", xl, "tracking_rms_m", "o-", "tracking (m), propagating hold, T = 1 s")
    draw(a, "loss", xl, "learning_error", "^-", "learning error (-), propagating hold, T = 1 s")
    draw(a, "loss_zoh", xl, "tracking_rms_m", "o--", "tracking (m), zero-order hold, T = 0.5 s")
    draw(a, "loss_zoh", xl, "learning_error", "^--", "learning error (-), zero-order hold, T = 0.5 s")
    a.axhline(cont["learning_error"], color="k", lw=0.8, label="learning error, continuous")
    a.set_yscale("log")
    a.set_ylim(0.05, 3e3)
    a.set_ylabel("tracking RMS (m); learning error RMS(W^T S - F)/RMS(F) (-)")
    a.set_title("(c) vs loss rate")
    a.legend(fontsize=7)

    a = ax[1, 1]
    rd = data["radii"]
    a.plot(rd["period"], rd["hybrid_zoh"], "-", label="hybrid observer (simulated scheme), zoh")
    a.plot(rd["period"], rd["hybrid_propagate"], "--", label="hybrid observer, propagating hold")
    a.plot(rd["period"], rd["fully_discrete"], ":", label="fully discrete (own estimate held too)")
    a.axhline(1.0, color="r", lw=1, label="stability boundary rho = 1")
    for axis, mk in (("period_zoh", "o"), ("period_propagate", "s")):
        for r in series(axis):
            a.plot(r["value"], 1.0, mk, color="g" if r["status"] == "ok" else "r", ms=6,
                   mfc="none")
    a.set_xscale("log")
    a.set_yscale("log")
    a.set_ylim(1e-12, 1e3)
    a.set_xlabel("broadcast period T (s)")
    a.set_ylabel("spectral radius of the period map (-)")
    a.plot([], [], "o", color="g", mfc="none", label="simulated T (zoh o, propagate s), ok")
    a.set_title("(d) formlearn check: spectral radius vs period")
    a.legend(fontsize=7)
    fig.suptitle(f"scaled preset, learning runs of {DURATION:g} s from converged estimates")
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    print(f"wrote {png_path}")


def table(data: dict) -> str:
    L = ["| run | status | tracking RMS (m) | observer RMS (m) | learning error | CPU (s) |",
         "|---|---|---:|---:|---:|---:|"]
    for r in data["runs"]:
        if r["status"] == "ok":
            L.append(f"| {r['label']} | ok | {r['tracking_rms_m']:.4g} | {r['observer_rms_m']:.3g} | "
                     f"{r['learning_error']:.3g} | {r['cpu_s']:.1f} |")
        else:
            d = r.get("diagnosis") or {}
            L.append(f"| {r['label']} | {r['status']} at t = {d.get('time', float('nan')):.3g} s | | | | "
                     f"{r['cpu_s']:.1f} |")
    L += ["", "| hold | largest acceptable T (s) | format | bytes/packet | bit/s per agent | bit/s, 5 agents |",
          "|---|---:|---|---:|---:|---:|"]
    for b in data["bitrates"]:
        T = "none" if b["period_s"] is None else f"{b['period_s']:g}"
        per = "" if b["bit_s_per_agent"] is None else f"{b['bit_s_per_agent']:.1f}"
        al = "" if b["bit_s_all_5"] is None else f"{b['bit_s_all_5']:.1f}"
        L.append(f"| {b['hold']} | {T} | {b['format']} | {b['bytes']} | {per} | {al} |")
    return "\n".join(L)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help="folder of comms_study.json and comms_study.png (default runs/studies/comms)")
    p.add_argument("--plot-only", action="store_true")
    p.add_argument("--resume", action="store_true")
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    json_path = a.out / "comms_study.json"
    if not a.plot_only:
        done, old = {}, {}
        if a.resume and json_path.is_file():
            old = json.loads(json_path.read_text(encoding="utf-8"))
            done = {r["label"]: r for r in old["runs"]}
        data = {"duration_s": DURATION, "runs": [], "radii": old.get("radii")}
        for r in RUNS:  # saved after every run: an interrupted study resumes where it stopped
            data["runs"].append(done[r[0]] if r[0] in done else run_one(*r))
            if data["radii"] is not None:
                data["bitrates"] = bitrate_rows(data["runs"])
                json_path.write_text(json.dumps(data, indent=1), encoding="utf-8")
        data["radii"] = data["radii"] or radii()
        data["bitrates"] = bitrate_rows(data["runs"])
        json_path.write_text(json.dumps(data, indent=1), encoding="utf-8")
    data = json.loads(json_path.read_text(encoding="utf-8"))
    plot(data, a.out / "comms_study.png")
    print(table(data))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
