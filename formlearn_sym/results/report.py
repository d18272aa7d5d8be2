"""Self-contained HTML reports of a run and of a sweep (jinja2; figures embedded as base64 PNG).

``write_run_report(out_dir, summary)`` writes ``out_dir/report.html``: status, the check
of the scenario (every condition's verdict and rule), the summary per phase and per agent
with units, the sea and the link the run went through (when it did), the compute cost,
solver statistics and wall times, every ``figures/*.png`` and the scenario. ``write_sweep_report(sweep_dir)`` writes
``sweep_dir/report.html`` from ``sweep.csv`` and ``plots/*.png``. Both files open in any
browser without the run folder next to them (no external file, script or style sheet).
"""

from __future__ import annotations

import base64
import csv
import json
import math
import re
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from ..io import atomic_write_text
from .metrics import AXES, FIGURES_OF_MERIT

__all__ = ["RUN_REPORT", "SWEEP_REPORT", "FIGURE_CAPTIONS", "SOLVER_ROWS", "render_run_report",
           "write_run_report", "render_sweep_report", "write_sweep_report"]

#: File name of a run's and a sweep's report.
RUN_REPORT = "report.html"
SWEEP_REPORT = "report.html"

#: Captions by figure-file prefix.
FIGURE_CAPTIONS: dict[str, str] = {
    "fig4": "Observer (3)(4): every AUV's estimate of the leader's state and matrix over the "
            "first 20 s (ideal links: exponential convergence, Theorem 1; over a sampled link "
            "the title says what bounds the error).",
    "fig5": "Position tracking with the learning controller (16)(17): transient, last leader "
            "period, and the tracking error over the whole phase.",
    "fig6": "Formation in the plane: transient, last leader period, and the final formation "
            "with each offset and error.",
    "fig7": "Weight convergence (17) of one AUV; the averaging window of (24) shaded.",
    "fig8": "Learned dynamics: F, ŴᵀS and W̄ᵀS along the last leader period, with the errors "
            "F − W̄ᵀS and F − ŴᵀS.",
    "fig9": "Tracking error of (16) vs (27) and (27) with W̄ = 0: from the same initial "
            "conditions, and over the last two periods that summary.json compares.",
    "fig10": "Control input of (16) vs (27), the mechanical energy of every agent and the "
             "compute cost of one control step.",
    "fig11": "The sea of the learning phase: the current over the whole phase, the wave force "
             "and the navigation noise over their first seconds, as the run used them (the "
             "scenario's seeded realisation).",
    "fig12": "The acoustic link of the learning phase: packets delivered and lost, their "
             "delays, the loss fraction over time and the error of the estimates each "
             "receiver holds, against the sender's own.",
}

_PHASES = (("learning", "learning (16)+(17), Ŵ adapting from 0"),
           ("experience", "experience (27), constant W̄"),
           ("experience_zero", "(27) with W̄ = 0 (no knowledge)"))
_AXIS_UNITS = ("N", "N", "N·m")
#: The solver statistics the report shows: key, what it counts, and whether only CVODES
#: (bdf, adams) has it (the explicit low-rank method has no Newton iteration and no
#: right-hand-side timer: a 0 there would read as a measurement).
SOLVER_ROWS: tuple[tuple[str, str, bool], ...] = (
    ("method", "integration method used", False),
    ("method_requested", "as the scenario asked (auto: lowrank where a C compiler exists)", False),
    ("rtol", "relative tolerance", False),
    ("atol", "absolute tolerance", False),
    ("n_states", "states of the network ODE", False),
    ("n_chunks", "output chunks (after each: envelope check, progress, stop signal)", False),
    ("n_segments", "segments between restarts (held inputs changing: navigation, deliveries)", False),
    ("nsteps", "integrator steps", False),
    ("nfevals", "right-hand-side evaluations", False),
    ("netfails", "steps rejected by the error test", False),
    ("nlinsetups", "Newton matrix set-ups", True),
    ("nniters", "Newton iterations", True),
    ("nncfails", "Newton convergence failures", True),
    ("compile_s", "compiling the right-hand side [s] (0: loaded from the cache)", True),
    ("compile_cached", "right-hand side loaded from the compile cache", True),
    ("rhs_wall_s", "inside the right-hand side [s]", True),
    ("create_s", "building the integrator: compiling or loading its libraries [s]", False),
    ("wall_s", "integrating, the solver alone [s]", False),
)
_CVODES = ("bdf", "adams")


# ----------------------------------------------------------------------------- filters

def _missing(v: Any) -> bool:
    import jinja2

    return v is None or isinstance(v, jinja2.Undefined) or (isinstance(v, str) and v == "")


def _num(v: Any, digits: int = 4) -> str:
    if _missing(v):
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int,)) and not isinstance(v, bool):
        return str(v)
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not math.isfinite(x):
        return "–"
    if x == 0:
        return "0"
    if 1e-3 <= abs(x) < 10 ** digits:
        return f"{x:.{digits}g}"
    if 10 ** digits <= abs(x) < 1e9:
        return f"{x:.0f}"
    return f"{x:.{max(1, digits - 1)}e}"


def _pct(v: Any) -> str:
    return "–" if _missing(v) else _num(100 * float(v), 3)


def _kilo(v: Any) -> str:
    return "–" if _missing(v) else _num(float(v) / 1e3, 4)


def _at(v: Any, i: int) -> Any:
    if _missing(v):
        return None
    try:
        return v[i]
    except (TypeError, IndexError, KeyError):
        return None


def _agg(fn):
    def f(v):
        if _missing(v):
            return None
        vals = [float(x) for x in v if isinstance(x, (int, float)) and not isinstance(x, bool)]
        return fn(vals) if vals else None
    return f


def _env():
    import jinja2

    env = jinja2.Environment(loader=jinja2.PackageLoader("formlearn_sym", "templates"),
                             autoescape=jinja2.select_autoescape(["html", "j2"]),
                             undefined=jinja2.ChainableUndefined, trim_blocks=True,
                             lstrip_blocks=True)
    env.filters.update(num=_num, pct=_pct, kilo=_kilo, at=_at, maxof=_agg(max), minof=_agg(min),
                       sumof=_agg(sum))
    return env


# ----------------------------------------------------------------------------- run

def _fig_key(p: Path):
    m = re.match(r"fig(\d+)", p.stem)
    return (int(m.group(1)) if m else 10**6, p.name)


def _embed(paths: Iterable[Path], captions: Mapping[str, str]) -> list[dict[str, str]]:
    out = []
    for p in paths:
        cap = next((c for k, c in captions.items() if p.stem == k or p.stem.startswith(k + "_")), "")
        out.append({"name": p.name, "stem": p.stem, "caption": cap,
                    "data": base64.b64encode(p.read_bytes()).decode("ascii")})
    return out


def _scenario_rows(sc: Mapping[str, Any]) -> list[tuple[str, str]]:
    rows = [("name", sc.get("name", "")), ("description", sc.get("description", ""))]
    for sec in ("gains", "rbf", "phases", "solver", "envelope"):
        for k, v in (sc.get(sec) or {}).items():
            rows.append((f"{sec}.{k}", json.dumps(v)))
    g = (sc.get("graph") or {}).get("edges")
    if g is not None:
        rows.append(("graph.edges [from, to, weight]", json.dumps(g)))
    for a in sc.get("agents") or []:
        rows.append((f"agents[{a.get('id')}]", json.dumps({k: v for k, v in a.items()
                                                             if k not in ("hydro", "id")})))
    return rows


def _solver_rows(phases: list[dict]) -> list[dict]:
    """The rows of the solver table: a statistic a phase's method does not have reads
    "n/a (method)"; a row no phase has is left out."""
    rows = []
    for key, what, cvodes_only in SOLVER_ROWS:
        cells, any_value = [], False
        for p in phases:
            st = p["d"].get("solver") or {}
            method = st.get("method")
            if cvodes_only and method is not None and method not in _CVODES:
                cells.append(f"n/a ({method})")
            elif st.get(key) is None:
                cells.append(None)
            else:
                cells.append(st[key])
                any_value = True
        if any_value:
            rows.append({"key": key, "what": what, "cells": cells})
    return rows


def _check_view(check: Mapping[str, Any] | None) -> dict | None:
    """What the report shows of the run's check (``check.json``)."""
    if not check:
        return None
    verdicts = [{**v, "title": " ".join(str(v.get("title", "")).split())}
                for v in check.get("verdicts") or [] if isinstance(v, Mapping)]
    return {"ok": bool(check.get("ok")), "verdicts": verdicts,
            "failures": list(check.get("failures") or []),
            "warnings": list(check.get("warnings") or []),
            "elapsed_s": check.get("elapsed_s")}


#: Figures with a section of their own in the report (not in the figure list).
_SECTION_FIGURES = ("fig11", "fig12")


def render_run_report(summary: Mapping[str, Any], figures: Sequence[Path] = (),
                      scenario: Mapping[str, Any] | None = None, folder: str | None = None,
                      check: Mapping[str, Any] | None = None) -> str:
    """The HTML text of a run report (see :func:`write_run_report`)."""
    s = dict(summary)
    n = int(s.get("n_agents") or len((s.get("learning") or {}).get("tracking_rms") or []))
    phases = [{"name": k, "controller": c, "d": s[k], "learning": k == "learning"}
              for k, c in _PHASES if isinstance(s.get(k), Mapping)]
    periods = ((scenario or {}).get("phases") or {}).get("metric_periods")
    ew = next((p["d"].get("effort_window_s") for p in phases if p["d"].get("effort_window_s")), None)
    if periods is None and s.get("leader_period_s") and ew:
        # the window starts at the first sample inside it: round the sampling off
        periods = round((ew[1] - ew[0]) / float(s["leader_period_s"]), 2)
    figs = _embed(figures, FIGURE_CAPTIONS)
    own = {f["stem"].split("_")[0]: f for f in figs if f["stem"].split("_")[0] in _SECTION_FIGURES}
    wall_s = s.get("wall_s") or {}
    return _env().get_template("run_report.html.j2").render(
        s=s, phases=phases, agents=s.get("agents") or list(range(1, n + 1)),
        axes=s.get("axes") or list(AXES), axis_units=_AXIS_UNITS,
        periods=periods, solver_rows=_solver_rows(phases),
        wall=[(k, wall_s[k]) for k, _ in _PHASES if k in wall_s],
        figures=[f for f in figs if f["stem"].split("_")[0] not in _SECTION_FIGURES],
        sea=s.get("sea"), link=s.get("link"), sea_figure=own.get("fig11"),
        link_figure=own.get("fig12"), check=_check_view(check),
        scenario=scenario, scenario_rows=_scenario_rows(scenario) if scenario else [],
        scenario_json=json.dumps(scenario, indent=1) if scenario else "", folder=folder)


def write_run_report(out_dir: str | Path, summary: Mapping[str, Any] | None = None,
                     scenario: Any = None, figures: Sequence[Path] | None = None,
                     folder: str | Path | None = None,
                     check: Mapping[str, Any] | None = None) -> Path:
    """Write ``out_dir/report.html`` atomically; returns its path.

    Parameters
    ----------
    out_dir : path
        The run folder (``formlearn run --out``).
    summary : mapping, optional
        The ``summary.json`` content; default: read ``out_dir/summary.json``.
    scenario : Scenario or mapping, optional
        Default: ``out_dir/scenario.json``.
    figures : sequence of Path, optional
        PNGs to embed; default ``out_dir/figures/*.png`` in figure order.
    folder : path, optional
        The folder the report names (default ``out_dir``; a run writes its report while
        staging and names the folder it moves into).
    check : mapping, optional
        The check of the run's scenario (``formlearn check --json``'s data); default
        ``out_dir/check.json`` when it exists.
    """
    from ..scenario import Scenario, scenario_to_dict

    out = Path(out_dir)
    if summary is None:
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    if isinstance(scenario, Scenario):
        scenario = scenario_to_dict(scenario)
    elif scenario is None and (out / "scenario.json").is_file():
        scenario = json.loads((out / "scenario.json").read_text(encoding="utf-8"))
    if check is None and (out / "check.json").is_file():
        try:
            check = json.loads((out / "check.json").read_text(encoding="utf-8"))
        except ValueError:
            check = None  # a damaged file from elsewhere: the report says the check is missing
    if figures is None:
        figures = sorted((out / "figures").glob("*.png"), key=_fig_key)
    html = render_run_report(summary, figures, scenario, folder=str(folder or out), check=check)
    return atomic_write_text(out / RUN_REPORT, html)


# ----------------------------------------------------------------------------- sweep

def _read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="", encoding="utf-8") as fh:
        r = csv.DictReader(fh)
        return list(r.fieldnames or []), list(r)


def render_sweep_report(columns: Sequence[str], rows: Sequence[Mapping[str, str]],
                        plots: Sequence[Path] = (), title: str = "sweep",
                        merit: Sequence[str] | None = None) -> str:
    """The HTML text of a sweep report (see :func:`write_sweep_report`)."""
    # the table's own layout: index, key, the varied values, status, ...
    axes = list(columns[columns.index("key") + 1: columns.index("status")]) \
        if "key" in columns and "status" in columns else []
    if merit is None:

        merit = [c for c, _ in FIGURES_OF_MERIT]
    merit = [c for c in merit if c in columns]
    counts: dict[str, int] = {}
    for r in rows:
        counts[r.get("status", "")] = counts.get(r.get("status", ""), 0) + 1
    shown = [c for c in ("index", *axes, "status", *merit, "point_wall_s", "message") if c in columns]
    return _env().get_template("sweep_report.html.j2").render(
        title=title, rows=rows, shown=shown, axes=axes, merit=merit, counts=counts,
        plots=_embed(plots, {}), n=len(rows))


def write_sweep_report(sweep_dir: str | Path) -> Path:
    """Write ``sweep_dir/report.html`` from ``sweep.csv`` and ``plots/*.png``; returns its path.

    Raises
    ------
    FileNotFoundError
        If ``sweep_dir/sweep.csv`` does not exist.
    """
    d = Path(sweep_dir)
    table = d / "sweep.csv"
    if not table.is_file():
        raise FileNotFoundError(f"{table}: no sweep table (run formlearn sweep first)")
    columns, rows = _read_csv(table)
    plots = sorted((d / "plots").glob("*.png"))
    html = render_sweep_report(columns, rows, plots, title=str(d))
    return atomic_write_text(d / SWEEP_REPORT, html)
