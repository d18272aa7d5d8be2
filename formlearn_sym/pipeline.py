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

import json
import shutil
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import casadi as ca
import numpy as np

from .errors import DivergenceError, Interrupted, OutputError, ScenarioError
from .io import atomic_savez, atomic_write_json, atomic_write_text
from .learning import Knowledge, learn, reuse
from .metrics import (approximation_rel_rms, compute_cost, phase_summary, summary_legend,
                      weight_drift)
from .network import Network, build_network
from .outdir import (OutputLock, commit_run_set, new_staging_dir, prepare_output_dir,
                     remove_stale_staging, resume_commit)
from .recorder import one_blas_thread
from .scenario import Scenario, scenario_to_dict
from .interrupts import signal_name, signal_of
from .simulate import SimulationResult

__all__ = ["STEPS", "RunOutput", "run_pipeline", "phase_summary", "format_summary", "RUN_FILES"]

#: What a run writes into its folder; only these names are replaced (or moved to
#: ``previous/``) by the next run, anything else in the folder is left alone.
RUN_FILES = ("summary.json", "results.npz", "weights.npz", "scenario.json", "figures",
             "report.html")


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


#: The phases :func:`run_pipeline` can run, in this order: learning (16)(17) with the
#: averaging (24), the experience controller (27) with W̄, the baseline (27) with W̄ = 0.
STEPS: tuple[str, ...] = ("learn", "reuse", "baseline")


def _select_steps(steps: Sequence[str] | None, baseline: bool) -> tuple[str, ...]:
    """The phases to run: ``steps`` (a prefix of :data:`STEPS`) or, without it, ``baseline``'s."""
    chosen = tuple(steps) if steps is not None else STEPS[:3 if baseline else 2]
    if chosen not in (STEPS[:1], STEPS[:2], STEPS):
        raise ValueError(f"steps must be a prefix of {STEPS}, got {chosen}")
    return chosen


def run_pipeline(scenario: Scenario, out_dir: str | Path, duration: float | None = None,
                 experience_duration: float | None = None, progress: bool = True,
                 figures: bool = True, baseline: bool = True, log=print,
                 steps: Sequence[str] | None = None,
                 networks: Mapping[str, Network] | None = None) -> RunOutput:
    """Learn, store and reuse; write all outputs into ``out_dir``.

    Parameters
    ----------
    scenario : Scenario
    out_dir : path
        Created if needed; owned by this run while it runs.
    duration : float, optional
        Learning-phase length (default ``phases.learning_s``).
    experience_duration : float, optional
        Experience-phase length (default ``phases.experience_s``).
    progress : bool
        Progress bars.
    figures : bool
        Write ``figures/*.png``.
    baseline : bool
        Also run (27) with W̄ = 0 (when ``steps`` is not given).
    log : callable
        Where progress lines go.
    steps : sequence of str, optional
        The phases to run, a prefix of :data:`STEPS`: ``("learn",)``, ``("learn", "reuse")``
        or all three (the default, or the first two when ``baseline`` is false). Without
        ``"reuse"`` no figures are written.
    networks : mapping, optional
        Prebuilt networks by mode (``"learning"``, ``"experience"``) to run the phases on
        instead of building them; the experience network serves (27) and its baseline.

    Returns
    -------
    RunOutput

    Raises
    ------
    DivergenceError
        If the learning or experience phase diverges; the partial files are written first.
    OutputError
        If ``out_dir`` cannot be used (a file, read-only, full, or in use by another run).

    Notes
    -----
    The run writes into a staging folder inside ``out_dir`` and moves its files
    (:data:`RUN_FILES`) in when it ends, however it ends: killed outright, it leaves the
    previous run untouched; diverged or interrupted, its partial files replace the
    previous ones, and the previous run, if it was complete, is kept in
    ``out_dir/previous/``. A second run into the same folder meanwhile is refused.
    """
    steps = _select_steps(steps, baseline)
    _check_memory(scenario, duration, experience_duration, steps)
    out = prepare_output_dir(out_dir)
    with OutputLock(out, "formlearn run"):
        resume_commit(out)
        remove_stale_staging(out)
        stage = new_staging_dir(out)
        try:
            result = _staged(scenario, stage, duration, experience_duration, progress, figures,
                             steps, networks or {}, log)
        except OSError as exc:
            why = exc.strerror or str(exc)
            if isinstance(exc, OutputError) or not (stage / "results.npz").is_file():
                # nothing computed could be kept (full disk, quota): the folder as it was
                shutil.rmtree(stage, ignore_errors=True)
                if isinstance(exc, OutputError):
                    raise
                raise OutputError(f"cannot write the run into {out}: {why}; the folder is "
                                  f"as it was") from None
            _mark_failed(stage, why)  # results exist: keep them, say the run did not finish
            _commit(out, stage)
            raise OutputError(f"the run could not write all its files ({why}); what it "
                              f"computed is in {out} with \"status\": \"failed\"") from None
        except ScenarioError:
            shutil.rmtree(stage, ignore_errors=True)  # refused input: nothing was computed
            raise
        except BaseException:
            _commit(out, stage)
            raise
        _commit(out, stage)
    result.out_dir = out
    result.files = [out / p.relative_to(stage) for p in result.files]
    return result


def _mark_failed(stage: Path, why: str) -> None:
    """Best effort: the staged summary says the run stopped on a file error."""
    try:
        summary = json.loads((stage / "summary.json").read_text())
        summary["status"] = "failed"
        summary["diagnosis"] = {"reason": f"could not write the outputs: {why}"}
        atomic_write_json(stage / "summary.json", summary)
    except (OSError, ValueError, TypeError, AttributeError):
        pass


def _check_memory(sc: Scenario, duration, experience_duration, steps) -> None:
    """Refuse (ScenarioError) before anything is written when a phase would exceed the limit."""
    from .resources import check_resources, estimate_resources

    t_learn = float(duration if duration is not None else sc.phases.learning_s)
    check_resources(estimate_resources(sc, t_learn, sc.solver, "learning"))
    if "reuse" in steps:
        t_exp = float(experience_duration if experience_duration is not None
                      else sc.phases.experience_s)
        check_resources(estimate_resources(sc, t_exp, sc.solver, "experience"))


def _commit(out: Path, stage: Path) -> None:
    """Move the staged run into ``out``; keep the last good run in ``out/previous/`` on failure."""
    try:
        new_ok = json.loads((stage / "summary.json").read_text()).get("status") == "ok"
    except (OSError, ValueError, AttributeError):
        new_ok = False
    try:
        old_ok = json.loads((out / "summary.json").read_text()).get("status") == "ok"
    except (OSError, ValueError, AttributeError):
        old_ok = False
    try:
        commit_run_set(out, stage, RUN_FILES, keep_previous=old_ok and not new_ok)
    except OSError as exc:
        raise OutputError(f"cannot move the results into {out}: {exc.strerror or exc} "
                          f"(they are in {stage})") from None


def _staged(scenario: Scenario, out: Path, duration, experience_duration, progress, figures,
            steps, nets, log) -> RunOutput:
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
        **summary_legend(sc),  # agent ids, axis names, units: in partial summaries too
    }
    if "reuse" not in steps:
        del summary["experience_s"]
    files: list[Path] = []
    atomic_write_text(out / "scenario.json", json.dumps(scenario_to_dict(sc), indent=2))
    atomic_write_json(out / "summary.json", summary)
    phases: dict[str, SimulationResult] = {}
    try:
        # the run's matrix products are small (the metrics' 10,001 × 512 · 512 × 3): woken for
        # them, OpenBLAS' pool spins beside the single-threaded integrator for seconds of CPU
        with one_blas_thread():
            return _run(sc, out, t_learn, t_exp, periods, progress, figures, steps, dict(nets),
                        log, summary, files, phases)
    except (KeyboardInterrupt, SystemError) as exc:
        if isinstance(exc, SystemError) and not isinstance(exc.__cause__ or exc.__context__, KeyboardInterrupt):
            raise  # a real SystemError; a Ctrl-C inside CasADi's SWIG layer surfaces as this one
        # a signal: the phases that exist (the interrupted one up to its last sample) and a
        # summary marked "interrupted"; then the interrupt goes on to the caller
        signum = signal_of(exc if isinstance(exc, KeyboardInterrupt) else exc.__cause__ or exc.__context__)
        summary["status"] = "interrupted"
        last = next((r for r in reversed(list(phases.values())) if r.status == "interrupted"), None)
        summary["diagnosis"] = dict(last.diagnosis) if last is not None and last.diagnosis else {}
        summary["diagnosis"].update({"signal": signum,
                                     "reason": f"interrupted by {signal_name(signum)}"})
        if phases:
            _write_results(out / "results.npz", phases)
        atomic_write_json(out / "summary.json", summary)
        raise Interrupted(signum) from None


def _limits(sc) -> np.ndarray | None:
    """The scenario's thrust limits (N, 3) when any is finite (summaries add the saturated
    fraction), else None."""
    return sc.thrust_limits() if sc.thrust_limited else None


def _interrupted(name: str, res: SimulationResult, summary: dict, phases: dict, periods: float,
                 tau_max: np.ndarray | None = None) -> None:
    if res.status == "interrupted":
        phases[name] = res
        summary[name] = phase_summary(res, periods, tau_max)
        raise Interrupted(int((res.diagnosis or {}).get("signal", signal.SIGINT)))


def _run(sc, out, t_learn, t_exp, periods, progress, figures, steps, nets, log, summary, files,
         phases) -> RunOutput:

    log(f"[formlearn] {sc.name}: learning phase (16)(17), {t_learn:g} s simulated")
    lim = _limits(sc)
    t0 = time.perf_counter()
    if "learning" not in nets:  # built here so that the experience network shares its kernels
        nets["learning"] = build_network(sc, "learning")
    run = learn(sc, t_learn, progress=progress, network=nets["learning"])
    lres = run.result
    _interrupted("learning", lres, summary, phases, periods, lim)
    summary["learning"] = phase_summary(lres, periods, lim)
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
    if "reuse" not in steps:
        summary["status"] = "ok"
        summary["wall_s"] = {"learning": summary["learning"]["wall_s"]}
        atomic_write_json(out / "summary.json", summary)
        return RunOutput(summary, lres, None, None, know, out,
                         files + [out / "results.npz", out / "summary.json"])
    atomic_write_json(out / "summary.json", summary)

    log(f"[formlearn] {sc.name}: experience phase (27) with W_bar, {t_exp:g} s simulated")
    t0 = time.perf_counter()
    if "experience" not in nets:  # one network for (27) and the W_bar = 0 baseline: its
        # integrators and output maps are built once; the SX kernels are the learning one's
        nets["experience"] = build_network(sc, "experience", kernels=nets["learning"].kernels)
    eres = reuse(sc, know, t_exp, progress=progress, network=nets.get("experience"))
    _interrupted("experience", eres, summary, phases, periods, lim)
    summary["experience"] = phase_summary(eres, periods, lim)
    summary["experience"]["wall_s"] = time.perf_counter() - t0
    phases["experience"] = eres
    zres = None
    if "baseline" in steps and eres.ok:
        log(f"[formlearn] {sc.name}: baseline (27) with W_bar = 0, {t_exp:g} s simulated")
        t0 = time.perf_counter()
        zres = reuse(sc, np.zeros_like(know.W_bar), t_exp,
                     progress=f"{sc.name}:baseline W_bar=0" if progress else False,
                     network=nets.get("experience"))
        _interrupted("experience_zero", zres, summary, phases, periods, lim)
        summary["experience_zero"] = phase_summary(zres, periods, lim)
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
    summary["compute_cost"] = compute_cost(sc, know.W_bar)
    summary["wall_s"] = {k: summary[k]["wall_s"] for k in ("learning", "experience", "experience_zero")
                         if k in summary}
    if figures:
        from .plots import write_figures

        files += write_figures(out / "figures", sc, lres, eres, zres, know, summary=summary)
    atomic_write_json(out / "summary.json", summary)
    files.append(out / "summary.json")
    from .report import write_run_report

    files.append(write_run_report(out, summary, scenario=sc, folder=out.parent))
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
            if "saturated_fraction" in s:  # thrust limits only: the worst axis per agent
                worst = np.asarray(s["saturated_fraction"]).max(axis=1)
                lines.append(f"  {'':16s} saturated (fraction, worst axis) {fmt(worst)}")
    if "learning" in summary and "approx_rel_rms" in summary["learning"]:
        a = np.asarray(summary["learning"]["approx_rel_rms"])
        lines.append(f"  W_bar^T S vs F relative RMS per axis: min {np.nanmin(a):.3g}, max {np.nanmax(a):.3g}")
        lines.append(f"  weight drift per period {fmt(summary['learning']['weight_drift'])}")
    return "\n".join(lines)
