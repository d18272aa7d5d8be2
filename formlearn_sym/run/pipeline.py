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
import re
import shutil
import signal
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import casadi as ca
import numpy as np

from ..errors import DivergenceError, Interrupted, OutputError, ScenarioError
from ..io import atomic_savez, atomic_write_json, atomic_write_text
from ..learning.phases import Knowledge, learn, reuse
from ..export.cost import compute_cost
from ..results.metrics import approximation_rel_rms, phase_summary, summary_legend, weight_drift
from ..network.assembly import Network, build_network
from ..outdir import (OutputLock, commit_run_set, new_staging_dir, prepare_output_dir,
                      remove_stale_staging, resume_commit)
from ..solver.recorder import one_blas_thread
from ..scenario import Scenario, scenario_to_dict
from ..interrupts import signal_name, signal_of, signals_held
from ..solver.result import SimulationResult

__all__ = ["STEPS", "RunOutput", "run_pipeline", "run_files", "phase_summary", "format_summary",
           "RUN_FILES"]

#: What a run writes into its folder; only these names are replaced (or moved to
#: ``previous/``) by the next run, anything else in the folder is left alone.
RUN_FILES = ("summary.json", "results.npz", "weights.npz", "scenario.json", "check.json",
             "figures", "report.html")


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
                 networks: Mapping[str, Network] | None = None,
                 max_memory_gb: float | None = None) -> RunOutput:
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
        ``"reuse"`` no figures and no report are written.
    networks : mapping, optional
        Prebuilt networks by mode (``"learning"``, ``"experience"``) to run the phases on
        instead of building them; the experience network serves (27) and its baseline.
    max_memory_gb : float, optional
        The memory limit of every phase (default ``$FORMLEARN_MAX_MEMORY_GB``, else 8 GB;
        :mod:`formlearn_sym.solver.resources`).

    Returns
    -------
    RunOutput
        ``files``: every file of the run's set (:data:`RUN_FILES`) now in the folder.

    Raises
    ------
    DivergenceError
        If the learning or experience phase diverges; the partial files (and the report,
        with the check of the scenario) are written first.
    OutputError
        If ``out_dir`` cannot be used (a file, read-only, full, in use by another run, or a
        sweep's folder, whose report a run would replace).

    Notes
    -----
    Every limit (memory, :mod:`formlearn_sym.solver.resources`; events, :mod:`formlearn_sym.solver.event_estimate`)
    is checked for every phase before the folder is touched: a refusal (``ScenarioError``,
    exit 2) changes nothing. The run writes into a staging folder inside ``out_dir`` and
    moves its files (:data:`RUN_FILES`) in when it ends, however it ends: killed outright,
    it leaves the previous run untouched; diverged, failed or interrupted, its partial files
    replace the previous ones, and the last complete run is kept in ``out_dir/previous/``
    through any number of failed runs after it. A second run into the same folder meanwhile
    is refused.
    """
    steps = _select_steps(steps, baseline)
    _check_memory(scenario, duration, experience_duration, steps, max_memory_gb)
    _warn_headings(scenario)
    out = prepare_output_dir(out_dir)
    _refuse_sweep_folder(out)
    with OutputLock(out, "formlearn run"):
        resume_commit(out)
        remove_stale_staging(out)
        stage = new_staging_dir(out)
        result = _in_stage(out, stage, lambda st: _staged(
            scenario, st, duration, experience_duration, progress, figures, steps,
            networks or {}, log, max_memory_gb))
    result.out_dir = out
    result.files = run_files(out)
    return result


def run_files(out: Path) -> list[Path]:
    """The files of the run's set (:data:`RUN_FILES`) in ``out``, a folder's files one by one."""
    files: list[Path] = []
    for name in RUN_FILES:
        p = out / name
        if p.is_dir():
            files += sorted(q for q in p.iterdir() if q.is_file())
        elif p.is_file():
            files.append(p)
    return files


def _keep_what_was_computed(out: Path, stage: Path, exc: OSError) -> None:
    """A file error while staging: keep the results if there are any, then raise OutputError."""
    why = exc.strerror or str(exc)
    if isinstance(exc, OutputError) or not (stage / "results.npz").is_file():
        # nothing computed could be kept (full disk, quota): the folder as it was
        shutil.rmtree(stage, ignore_errors=True)
        if isinstance(exc, OutputError):
            raise exc
        raise OutputError(f"cannot write the run into {out}: {why}; the folder is "
                          f"as it was") from None
    _mark_failed(stage, why)  # results exist: keep them, say the run did not finish
    _commit(out, stage)
    raise OutputError(f"the run could not write all its files ({why}); what it "
                      f"computed is in {out} with \"status\": \"failed\"") from None


def _refuse_sweep_folder(out: Path) -> None:
    """A sweep's folder is the sweep's: a run there would replace its report.html."""
    if (out / "sweep.csv").is_file():
        raise OutputError(f"{out} holds a sweep (sweep.csv): a run would replace its "
                          f"report.html; choose another --out (a point's own folder is "
                          f"{out}/points/<key>/)")


def _warn_headings(sc: Scenario) -> None:
    """A heading given in degrees is a yaw error of turns: say so before anything runs."""
    from ..check.inputs import heading_findings
    from ..scenario import ScenarioWarning

    for f in heading_findings(sc):
        warnings.warn(f.message, ScenarioWarning, stacklevel=3)


def _in_stage(out: Path, stage: Path, run) -> "RunOutput":
    """``run(stage)``, then the staged files moved into ``out`` however it ends (a refusal
    before anything was computed leaves ``out`` as it was)."""
    try:
        result = run(stage)
    except OSError as exc:
        _keep_what_was_computed(out, stage, exc)
    except (ScenarioError, MemoryError) as exc:
        # refused input (every limit is checked before staging) or out of memory:
        # with nothing computed the folder stays as it was, as exit 2 promises
        if not (stage / "results.npz").is_file():
            shutil.rmtree(stage, ignore_errors=True)
            raise
        _mark_failed(stage, "out of memory" if isinstance(exc, MemoryError) else str(exc),
                     prefix="stopped: ")
        _commit(out, stage)  # what was computed is kept, marked "failed"
        raise
    except BaseException:
        _commit(out, stage)
        raise
    _commit(out, stage)
    return result


def _mark_failed(stage: Path, why: str, prefix: str = "could not write the outputs: ") -> None:
    """Best effort: the staged summary says the run stopped (on a file error by default)."""
    try:
        summary = json.loads((stage / "summary.json").read_text())
        summary["status"] = "failed"
        summary["diagnosis"] = {"reason": f"{prefix}{why}"}
        atomic_write_json(stage / "summary.json", summary)
    except (OSError, ValueError, TypeError, AttributeError):
        pass


def _check_memory(sc: Scenario, duration, experience_duration, steps,
                  max_memory_gb: float | None = None) -> None:
    """Refuse (ScenarioError) before anything is written when a phase would exceed the memory
    limit (:mod:`formlearn_sym.solver.resources`) or the event limit (:mod:`formlearn_sym.solver.event_estimate`)."""
    from ..solver.engine import check_phase_limits
    from ..solver.resources import memory_limit_gb

    if max_memory_gb is None:
        memory_limit_gb()  # a malformed $FORMLEARN_MAX_MEMORY_GB is refused whatever the run
    phases = [("learning", float(duration if duration is not None else sc.phases.learning_s))]
    if "reuse" in steps:
        phases.append(("experience", float(experience_duration if experience_duration is not None
                                           else sc.phases.experience_s)))
    for mode, t in phases:
        check_phase_limits(sc, t, mode, max_memory_gb=max_memory_gb)


#: Largest ``summary.json`` whose status is read when deciding what to keep (a summary is
#: kilobytes; a hostile one, a link to /dev/zero say, is not read past this).
_MAX_SUMMARY_BYTES = 64 * 2**20


def _status_of(path: Path) -> str | None:
    """The ``"status"`` of the summary at ``path`` (a plain file only), or None."""
    import stat

    try:
        st = path.lstat()
        if not stat.S_ISREG(st.st_mode) or st.st_size > _MAX_SUMMARY_BYTES:
            return None
        status = json.loads(path.read_text()).get("status")
    except (OSError, ValueError, AttributeError):
        return None
    return status if isinstance(status, str) else None


def _commit(out: Path, stage: Path) -> None:
    """Move the staged run into ``out``; the last complete run survives any failed ones.

    A complete new run replaces everything (``previous/`` too); a failed or interrupted
    one moves a complete run in ``out`` to ``previous/``, and when ``out`` holds a failed
    run already, leaves ``previous/`` (the last complete run, if any) as it is.
    """
    with signals_held():  # a stop signal meanwhile acts once the files are in
        if _status_of(stage / "summary.json") == "ok":
            mode = "drop"
        elif _status_of(out / "summary.json") == "ok":
            mode = "move"
        else:
            mode = "keep"
        try:
            commit_run_set(out, stage, RUN_FILES, previous=mode)
        except OSError as exc:
            raise OutputError(f"cannot move the results into {out}: {exc.strerror or exc} "
                              f"(they are in {stage})") from None


@dataclass
class _Ctx:
    """What the phases of one staged run share."""

    sc: Scenario
    out: Path
    t_learn: float
    t_exp: float
    progress: bool
    figures: bool
    steps: tuple
    nets: dict
    log: Any
    summary: dict
    files: list = field(default_factory=list)
    phases: dict = field(default_factory=dict)
    max_memory_gb: float | None = None

    @property
    def periods(self) -> float:
        return self.sc.phases.metric_periods

    @property
    def lim(self) -> np.ndarray | None:
        """The scenario's thrust limits (N, 3) when any is finite (summaries add the saturated
        fraction), else None."""
        return self.sc.thrust_limits() if self.sc.thrust_limited else None


def _first_summary(sc: Scenario, t_learn: float, t_exp: float, steps) -> dict[str, Any]:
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
    return summary


def _staged(scenario: Scenario, out: Path, duration, experience_duration, progress, figures,
            steps, nets, log, max_memory_gb=None) -> RunOutput:
    sc = scenario
    t_learn = float(duration if duration is not None else sc.phases.learning_s)
    t_exp = float(experience_duration if experience_duration is not None else sc.phases.experience_s)
    ctx = _Ctx(sc, out, t_learn, t_exp, progress, figures, tuple(steps), dict(nets), log,
               _first_summary(sc, t_learn, t_exp, steps), max_memory_gb=max_memory_gb)
    atomic_write_text(out / "scenario.json", json.dumps(scenario_to_dict(sc), indent=2))
    atomic_write_json(out / "summary.json", ctx.summary)
    try:
        # the run's matrix products are small (the metrics' 10,001 × 512 · 512 × 3): woken for
        # them, OpenBLAS' pool spins beside the single-threaded integrator for seconds of CPU
        with one_blas_thread():
            return _run(ctx)
    except (KeyboardInterrupt, SystemError) as exc:
        if isinstance(exc, SystemError) and not isinstance(exc.__cause__ or exc.__context__, KeyboardInterrupt):
            raise  # a real SystemError; a Ctrl-C inside CasADi's SWIG layer surfaces as this one
        # a signal: the phases that exist (the interrupted one up to its last sample) and a
        # summary marked "interrupted"; then the interrupt goes on to the caller
        signum = signal_of(exc if isinstance(exc, KeyboardInterrupt) else exc.__cause__ or exc.__context__)
        summary, phases = ctx.summary, ctx.phases
        summary["status"] = "interrupted"
        last = next((r for r in reversed(list(phases.values())) if r.status == "interrupted"), None)
        summary["diagnosis"] = dict(last.diagnosis) if last is not None and last.diagnosis else {}
        summary["diagnosis"].update({"signal": signum,
                                     "reason": f"interrupted by {signal_name(signum)}"})
        if phases:
            _write_results(out / "results.npz", phases)
        atomic_write_json(out / "summary.json", summary)
        raise Interrupted(signum) from None


def _interrupted(ctx: _Ctx, name: str, res: SimulationResult) -> None:
    if res.status == "interrupted":
        ctx.phases[name] = res
        ctx.summary[name] = phase_summary(res, ctx.periods, ctx.lim)
        raise Interrupted(int((res.diagnosis or {}).get("signal", signal.SIGINT)))


def _phase(ctx: _Ctx, name: str, res: SimulationResult, t0: float) -> None:
    """Record a finished phase (or raise for an interrupted one)."""
    _interrupted(ctx, name, res)
    ctx.summary[name] = phase_summary(res, ctx.periods, ctx.lim)
    ctx.summary[name]["wall_s"] = time.perf_counter() - t0
    ctx.phases[name] = res


def _run(ctx: _Ctx) -> RunOutput:
    """The phases of :data:`STEPS` ctx.steps asks for, the files, the report."""
    lres, know = _learning(ctx)
    if "reuse" not in ctx.steps:
        ctx.summary["status"] = "ok"
        ctx.summary["wall_s"] = {"learning": ctx.summary["learning"]["wall_s"]}
        atomic_write_json(ctx.out / "summary.json", ctx.summary)
        return RunOutput(ctx.summary, lres, None, None, know, ctx.out)
    atomic_write_json(ctx.out / "summary.json", ctx.summary)
    eres, zres = _experience(ctx, know)
    summary = ctx.summary
    if eres.ok:
        lr, er = np.asarray(summary["learning"]["tracking_rms"]), np.asarray(summary["experience"]["tracking_rms"])
        summary["experience"]["ratio_to_learning"] = (er / lr).tolist()
    summary["status"] = "ok" if eres.ok else eres.status
    if not eres.ok:
        summary["diagnosis"] = eres.diagnosis
    _write_results(ctx.out / "results.npz", ctx.phases)
    summary["compute_cost"] = compute_cost(ctx.sc, know.W_bar)
    summary["wall_s"] = {k: summary[k]["wall_s"] for k in ("learning", "experience", "experience_zero")
                         if k in summary}
    _report(ctx, lres, eres, zres, know)
    if not eres.ok:
        raise DivergenceError(_divergence_message(ctx, "experience", eres), eres.diagnosis or {})
    return RunOutput(summary, lres, eres, zres, know, ctx.out)


def _learning(ctx: _Ctx) -> tuple[SimulationResult, Knowledge]:
    """The learning phase (16)(17) and the stored knowledge (24); a divergence is written
    (results, summary, the report with the check) and raised."""
    sc, out, summary = ctx.sc, ctx.out, ctx.summary
    ctx.log(f"[formlearn] {sc.name}: learning phase (16)(17), {ctx.t_learn:g} s simulated")
    t0 = time.perf_counter()
    if "learning" not in ctx.nets:  # built here so that the experience network shares its kernels
        ctx.nets["learning"] = build_network(sc, "learning")
    run = learn(sc, ctx.t_learn, progress=ctx.progress, network=ctx.nets["learning"],
                max_memory_gb=ctx.max_memory_gb)
    lres = run.result
    _phase(ctx, "learning", lres, t0)
    if not lres.ok:
        summary["status"] = lres.status
        summary["diagnosis"] = lres.diagnosis
        _write_results(out / "results.npz", ctx.phases)
        atomic_write_json(out / "summary.json", summary)
        if "reuse" in ctx.steps:  # a full run reports, with the check that explains it
            _report(ctx, lres, None, None, None)
        raise DivergenceError(_divergence_message(ctx, "learning", lres), lres.diagnosis or {})
    know = run.knowledge
    assert know is not None
    know.save(out / "weights.npz")
    periods = ctx.periods
    summary["learning"]["weight_drift"] = weight_drift(lres).tolist()
    summary["learning"]["approx_rel_rms"] = approximation_rel_rms(
        lres, know.W_bar, sc.lattice, periods).tolist()
    summary["learning"]["window"] = list(know.window)
    summary["learning"]["W_bar_norm"] = np.linalg.norm(know.W_bar, axis=1).tolist()
    _write_results(out / "results.npz", ctx.phases)
    return lres, know


def _experience(ctx: _Ctx, know: Knowledge) -> tuple[SimulationResult, SimulationResult | None]:
    """(27) with W̄ and, as the baseline, with W̄ = 0 (when asked and (27) did not diverge)."""
    sc = ctx.sc
    ctx.log(f"[formlearn] {sc.name}: experience phase (27) with W_bar, {ctx.t_exp:g} s simulated")
    t0 = time.perf_counter()
    if "experience" not in ctx.nets:  # one network for (27) and the W_bar = 0 baseline: its
        # integrators and output maps are built once; the SX kernels are the learning one's
        ctx.nets["experience"] = build_network(sc, "experience", kernels=ctx.nets["learning"].kernels)
    eres = reuse(sc, know, ctx.t_exp, progress=ctx.progress, network=ctx.nets["experience"],
                 max_memory_gb=ctx.max_memory_gb)
    _phase(ctx, "experience", eres, t0)
    zres = None
    if "baseline" in ctx.steps and eres.ok:
        ctx.log(f"[formlearn] {sc.name}: baseline (27) with W_bar = 0, {ctx.t_exp:g} s simulated")
        t0 = time.perf_counter()
        zres = reuse(sc, np.zeros_like(know.W_bar), ctx.t_exp,
                     progress=f"{sc.name}:baseline W_bar=0" if ctx.progress else False,
                     network=ctx.nets["experience"], max_memory_gb=ctx.max_memory_gb)
        _phase(ctx, "experience_zero", zres, t0)
    return eres, zres


def _report(ctx: _Ctx, lres, eres, zres, know) -> None:
    """The check, the sea and the link, the figures, summary.json and report.html."""
    from ..results.report import write_run_report
    from .conditions import run_conditions

    out, summary = ctx.out, ctx.summary
    net = ctx.nets.get("learning")
    check = run_conditions(ctx.sc, kernels=net.kernels if net is not None else None)
    atomic_write_json(out / "check.json", check)
    sea, link = _environment(ctx, lres, check)
    if ctx.figures and lres.ok:  # a phase cut short at 0.01 s has no transient to draw
        from ..results.plots import write_figures

        write_figures(out / "figures", ctx.sc, lres, eres, zres, know, summary=summary,
                      sea=sea, link=link, radius=_radius(check))
    atomic_write_json(out / "summary.json", summary)
    write_run_report(out, summary, scenario=ctx.sc, folder=out.parent, check=check)


def _radius(check: dict) -> float | None:
    return ((check.get("comms") or {}).get("sampled") or {}).get("spectral_radius")


def _environment(ctx: _Ctx, lres: SimulationResult, check: dict):
    """The sea and the link of the learning phase (signals; their statistics into summary)."""
    from ..results.environment import link_signals, sea_signals

    net = ctx.nets.get("learning")
    if net is None or not lres.time.size:
        return None, None
    sea, link = sea_signals(net, lres.time), link_signals(net, lres)
    if sea is not None:
        ctx.summary["sea"] = {"phase": "learning", **sea.summary()}
    if link is not None:
        ctx.summary["link"] = {"phase": "learning", **link.summary(),
                               "spectral_radius": _radius(check)}
    return sea, link


def _divergence_message(ctx: _Ctx, phase: str, res: SimulationResult) -> str:
    """Where and when it went wrong, and what helps (not the integrator's own words)."""
    from .conditions import zero_estimates_hint

    sc = ctx.sc
    d = res.diagnosis or {}
    where = ""
    if d.get("state") is not None:
        who = f"agent {d['agent']}" if d.get("agent") is not None else "the leader"
        v = d.get("value")
        where = f" in {who}, state {d.get('state')} = " + (f"{v:.6g}" if isinstance(v, float) else str(v))
    msg = (f"{sc.name}: the {phase} phase {res.status} at t = {d.get('time', float('nan')):.6g} s"
           f"{where}: {_plain_reason(d.get('reason'))}")
    hint = zero_estimates_hint(sc)
    if hint is not None:
        return msg + f". What helps: {hint} in [leader] (the scenario has sampled links)"
    check = _read_json(ctx.out / "check.json")
    failed = [f["condition"] for f in (check or {}).get("failures", [])]
    if failed:
        return msg + (f". The check of the scenario fails {', '.join(failed)} (report.html, "
                      f"or formlearn check, says why)")
    return msg + ". formlearn check on the scenario shows which conditions it meets"


_INTEGRATOR = re.compile(r"(?:lowrank|CVODES|bdf|adams|fused)\b[^;]* failed\b")


def _plain_reason(reason) -> str:
    """The diagnosis in words: the integrator's own message (a flag, a step size) stays in
    summary.json; what the state did and what to change stay here."""
    parts = [x.strip() for x in str(reason).split("; ") if x.strip()]
    keep = [x for x in parts if not _INTEGRATOR.match(x)]
    text = "; ".join(keep) or "the integrator stopped"
    if len(keep) < len(parts):
        text += " (the integrator could not follow it; its own message is in summary.json)"
    return text


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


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
