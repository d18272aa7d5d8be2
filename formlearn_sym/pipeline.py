"""The main job: learn → store → reuse, with every output a user looks at.

``run_pipeline`` runs the learning phase (3)(4)(16)(17), averages and stores the
weights (24), runs the experience controller (27) with them and, as the baseline the
paper's Figs. 9–10 compare against, with W̄ = 0; then it writes ``summary.json``,
``results.npz``, ``weights.npz`` and ``figures/*.png`` into the output folder.

Files are written atomically and as soon as they exist: if the learning phase
diverges, the partial ``results.npz`` and a ``summary.json`` with
``"status": "diverged"`` and the diagnosis are on disk before the error is raised.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .errors import DivergenceError
from .io import atomic_savez, atomic_write_json, atomic_write_text
from .learning import Knowledge, learn, reuse
from .metrics import (approximation_rel_rms, compute_cost, phase_summary, summary_legend,
                      weight_drift)
from .scenario import Scenario, scenario_to_dict
from .simulate import SimulationResult

__all__ = ["RunOutput", "run_pipeline", "phase_summary", "format_summary"]


@dataclass
class RunOutput:
    """What :func:`run_pipeline` produced.

    Attributes
    ----------
    summary : dict
        The content of ``summary.json``.
    learning, experience, experience_zero : SimulationResult or None
        The phases (``None`` for phases that did not run).
    knowledge : Knowledge or None
    out_dir : Path
    files : list of Path
    """

    summary: dict
    learning: SimulationResult | None
    experience: SimulationResult | None
    experience_zero: SimulationResult | None
    knowledge: Knowledge | None
    out_dir: Path
    files: list[Path] = field(default_factory=list)


def _write_results(path: Path, phases: dict[str, SimulationResult]) -> None:
    arrays: dict[str, np.ndarray] = {}
    for name, res in phases.items():
        for k, v in res.arrays().items():
            arrays[f"{name}/{k}"] = v
        arrays[f"{name}/status"] = np.array(res.status)
    atomic_savez(path, arrays)


def run_pipeline(scenario: Scenario, out_dir: str | Path, duration: float | None = None,
                 experience_duration: float | None = None, progress: bool = True,
                 figures: bool = True, baseline: bool = True, log=print) -> RunOutput:
    """Learn, store and reuse; write all outputs into ``out_dir``.

    Parameters
    ----------
    scenario : Scenario
    out_dir : path
        Created if needed.
    duration : float, optional
        Learning-phase length (default ``phases.learning_s``).
    experience_duration : float, optional
        Experience-phase length (default ``phases.experience_s``).
    progress : bool
        Progress bars.
    figures : bool
        Write ``figures/*.png``.
    baseline : bool
        Also run (27) with W̄ = 0.
    log : callable
        Where progress lines go.

    Returns
    -------
    RunOutput

    Raises
    ------
    DivergenceError
        If the learning or experience phase diverges; the partial files are written first.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = scenario
    periods = sc.phases.metric_periods
    t_learn = float(duration if duration is not None else sc.phases.learning_s)
    t_exp = float(experience_duration if experience_duration is not None else sc.phases.experience_s)
    summary: dict[str, Any] = {
        "scenario": sc.name,
        "scenario_hash": sc.structure_hash(),
        "casadi_version": ca.__version__,
        "n_agents": sc.n_agents,
        "n_neurons": sc.lattice.size,
        "leader_period_s": sc.leader.period,
        "learning_s": t_learn,
        "experience_s": t_exp,
        "status": "running",
    }
    files: list[Path] = []
    # the folder now belongs to this run: no stale results of a previous one next to the
    # new scenario.json; summary.json says "running" until the run ends
    for stale in ("results.npz", "weights.npz"):
        (out / stale).unlink(missing_ok=True)
    atomic_write_text(out / "scenario.json", __import__("json").dumps(scenario_to_dict(sc), indent=2))
    atomic_write_json(out / "summary.json", summary)
    phases: dict[str, SimulationResult] = {}
    try:
        return _run(sc, out, t_learn, t_exp, periods, progress, figures, baseline, log, summary,
                    files, phases)
    except (KeyboardInterrupt, SystemError) as exc:
        if isinstance(exc, SystemError) and not isinstance(exc.__cause__ or exc.__context__, KeyboardInterrupt):
            raise  # a real SystemError; a Ctrl-C inside CasADi's SWIG layer surfaces as this one
        # Ctrl-C: the phases that exist (the interrupted one up to its last sample) and a
        # summary marked "interrupted"; then the interrupt goes on to the caller
        summary["status"] = "interrupted"
        last = next((r for r in reversed(list(phases.values())) if r.status == "interrupted"), None)
        summary["diagnosis"] = (last.diagnosis if last is not None and last.diagnosis else
                                {"reason": "interrupted by the user (SIGINT)"})
        if phases:
            _write_results(out / "results.npz", phases)
        atomic_write_json(out / "summary.json", summary)
        raise KeyboardInterrupt from None


def _interrupted(name: str, res: SimulationResult, summary: dict, phases: dict, periods: float) -> None:
    if res.status == "interrupted":
        phases[name] = res
        summary[name] = phase_summary(res, periods)
        raise KeyboardInterrupt


def _run(sc, out, t_learn, t_exp, periods, progress, figures, baseline, log, summary, files,
         phases) -> RunOutput:

    log(f"[formlearn] {sc.name}: learning phase (16)(17), {t_learn:g} s simulated")
    t0 = time.perf_counter()
    run = learn(sc, t_learn, progress=progress)
    lres = run.result
    _interrupted("learning", lres, summary, phases, periods)
    summary["learning"] = phase_summary(lres, periods)
    summary["learning"]["wall_s"] = time.perf_counter() - t0
    phases["learning"] = lres
    if not lres.ok:
        summary["status"] = lres.status
        summary["diagnosis"] = lres.diagnosis
        _write_results(out / "results.npz", phases)
        atomic_write_json(out / "summary.json", summary)
        files += [out / "results.npz", out / "summary.json"]
        raise DivergenceError(_divergence_message(sc, "learning", lres), lres.diagnosis or {})

    know = run.knowledge
    assert know is not None
    know.save(out / "weights.npz")
    files.append(out / "weights.npz")
    summary["learning"]["weight_drift"] = weight_drift(lres).tolist()
    summary["learning"]["approx_rel_rms"] = approximation_rel_rms(
        lres, know.W_bar, sc.lattice, periods).tolist()
    summary["learning"]["window"] = list(know.window)
    summary["learning"]["W_bar_norm"] = np.linalg.norm(know.W_bar, axis=1).tolist()
    _write_results(out / "results.npz", phases)
    atomic_write_json(out / "summary.json", summary)

    log(f"[formlearn] {sc.name}: experience phase (27) with W_bar, {t_exp:g} s simulated")
    t0 = time.perf_counter()
    eres = reuse(sc, know, t_exp, progress=progress)
    _interrupted("experience", eres, summary, phases, periods)
    summary["experience"] = phase_summary(eres, periods)
    summary["experience"]["wall_s"] = time.perf_counter() - t0
    phases["experience"] = eres
    zres = None
    if baseline and eres.ok:
        log(f"[formlearn] {sc.name}: baseline (27) with W_bar = 0, {t_exp:g} s simulated")
        t0 = time.perf_counter()
        zres = reuse(sc, np.zeros_like(know.W_bar), t_exp, progress=progress)
        _interrupted("experience_zero", zres, summary, phases, periods)
        summary["experience_zero"] = phase_summary(zres, periods)
        summary["experience_zero"]["wall_s"] = time.perf_counter() - t0
        phases["experience_zero"] = zres
    if eres.ok and lres.ok:
        lr, er = np.asarray(summary["learning"]["tracking_rms"]), np.asarray(summary["experience"]["tracking_rms"])
        summary["experience"]["ratio_to_learning"] = (er / lr).tolist()
    summary["status"] = "ok" if eres.ok else eres.status
    if not eres.ok:
        summary["diagnosis"] = eres.diagnosis
    _write_results(out / "results.npz", phases)
    files.append(out / "results.npz")
    summary.update(summary_legend(sc))
    summary["compute_cost"] = compute_cost(sc, know.W_bar)
    summary["wall_s"] = {k: summary[k]["wall_s"] for k in ("learning", "experience", "experience_zero")
                         if k in summary}
    if figures:
        from .plots import write_figures

        files += write_figures(out / "figures", sc, lres, eres, zres, know, summary=summary)
    atomic_write_json(out / "summary.json", summary)
    files.append(out / "summary.json")
    from .report import write_run_report

    files.append(write_run_report(out, summary, scenario=sc))
    if not eres.ok:
        raise DivergenceError(_divergence_message(sc, "experience", eres), eres.diagnosis or {})
    return RunOutput(summary, lres, eres, zres, know, out, files)


def _divergence_message(sc: Scenario, phase: str, res: SimulationResult) -> str:
    d = res.diagnosis or {}
    where = ""
    if d.get("state") is not None:
        who = f"agent {d['agent']}" if d.get("agent") is not None else "the leader"
        where = f" in {who}, state {d.get('state')} = {d.get('value')}"
    return (f"{sc.name}: the {phase} phase {res.status} at t = {d.get('time', float('nan')):.6g} s"
            f"{where}: {d.get('reason')}")


def format_summary(summary: dict) -> str:
    """A few readable lines of a ``summary.json``."""
    def fmt(v):
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]" if v is not None else "-"
    lines = [f"scenario {summary['scenario']}: status {summary['status']}"]
    for ph in ("learning", "experience", "experience_zero"):
        if ph in summary:
            s = summary[ph]
            lines.append(f"  {ph:16s} tracking RMS (m) {fmt(s.get('tracking_rms'))}  "
                         f"wall {s['wall_s']:.1f} s")
    if "learning" in summary and "approx_rel_rms" in summary["learning"]:
        a = np.asarray(summary["learning"]["approx_rel_rms"])
        lines.append(f"  W_bar^T S vs F relative RMS per axis: min {np.nanmin(a):.3g}, max {np.nanmax(a):.3g}")
        lines.append(f"  weight drift per period {fmt(summary['learning']['weight_drift'])}")
    return "\n".join(lines)
