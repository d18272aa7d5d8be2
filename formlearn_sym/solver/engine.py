"""The simulation engine: one event-driven loop for every scenario and every integrator.

The route of a run: the network (:mod:`formlearn_sym.network`, the model) → a
right-hand-side backend (:mod:`~formlearn_sym.solver.backend`) → a segment stepper
(:mod:`~formlearn_sym.solver.steppers`: low-rank DP5 in C, CVODES BDF or Adams) → the
recorder (:mod:`~formlearn_sym.solver.recorder`).

A run is a sequence of **chunks** of the output grid (``solver.chunk_s``: after each one the
samples are checked against the divergence envelope, recorded, the progress shown and a
stop signal honoured), and each chunk a sequence of **segments** between the restarts its
event sources merge (:mod:`~formlearn_sym.solver.events`): navigation updates, current
samples and topology switches (:class:`~formlearn_sym.network.inputs.HeldInputs`), message
deliveries (:class:`~formlearn_sym.solver.link_events.LinkEvents`). Every segment integrates the
one network right-hand side with the segment's held inputs in p and time from its start; its
grid holds the output times, the send times and its end. A run that goes wrong stops
cleanly and keeps everything computed before (:mod:`~formlearn_sym.solver.envelope`), and so
does a run ended by a signal (:mod:`formlearn_sym.interrupts`).
"""

from __future__ import annotations

import dataclasses
import math
import signal
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..interrupts import SignalInterrupt, StopSignals
from ..network.assembly import Network
from .backend import rhs_backend
from .choice import AUTO, resolve_settings
from .envelope import EnvelopeCheck, diagnose_failure
from .event_estimate import check_events, estimate_events
from .events import TOL, BatchGrids, merge_times
from .link_events import LinkEvents
from .recorder import Recorder, one_blas_thread
from .resources import ChunkPlan, check_resources, estimate_resources
from .result import SimulationResult
from .steppers import make_stepper

__all__ = ["simulate", "check_phase_limits"]

_COUNTERS = ("nsteps", "nfevals", "nlinsetups", "netfails", "nncfails", "nniters")


@dataclass
class _Run:
    """The state of one simulation between segments."""

    network: Network
    backend: object
    stepper: object
    settings: object
    plan: ChunkPlan
    recorder: Recorder
    check: EnvelopeCheck
    links: LinkEvents | None
    p: np.ndarray
    x: np.ndarray
    status: str = "ok"
    diagnosis: dict | None = None
    totals: dict = field(default_factory=dict)
    n_done: int = 0
    segments: int = 0
    segment_cpu_s: float = 0.0


def simulate(network: Network, duration: float, x0: np.ndarray | None = None,
             weights: np.ndarray | None = None, window: tuple[float, float] | None = None,
             progress: bool | str = False, rhs=None, settings=None,
             max_memory_gb: float | None = None) -> SimulationResult:
    """Integrate the network over [0, duration].

    Parameters
    ----------
    network : Network
        From :func:`~formlearn_sym.network.assembly.build_network`.
    duration : float
        Simulated seconds.
    x0 : array, optional
        Initial state (default :meth:`Network.initial_state`).
    weights : (N, N_n, 3) array, optional
        W̄ for the experience network (27); initial Ŵ for the learning network.
    window : (t_a, t_b), optional
        Averaging window of eq. (24); the mean of Ŵ over it is returned.
    progress : bool or str
        Show a progress bar (tqdm) over chunks; a string is its label (default
        ``"<scenario>:<mode>"``).
    rhs : casadi.Function, optional
        A replacement right-hand side with the signature of ``network.rhs`` (e.g. a
        compiled one); CVODES integrates it.
    settings : SolverSettings, optional
        Default: the scenario's.
    max_memory_gb : float, optional
        Refuse runs whose memory estimate (:func:`~formlearn_sym.solver.resources.
        estimate_resources`) is above this; default ``$FORMLEARN_MAX_MEMORY_GB`` or
        :data:`~formlearn_sym.solver.resources.DEFAULT_MAX_MEMORY_GB` (8 GB).

    Returns
    -------
    SimulationResult
        With ``status`` "ok", or "diverged"/"failed"/"interrupted" and the samples up
        to that point; ``stats["comms"]`` counts the link events of a non-ideal
        ``[comms]``.

    Raises
    ------
    ResourceLimitError
        The run would need more memory than the limit (before anything is allocated).
    EventLimitError
        The run would have more events (hold edges, broadcasts, topology switches, outage
        transitions) than :data:`~formlearn_sym.solver.event_estimate.MAX_EVENTS_PER_PHASE`.
    """
    requested = (settings or network.scenario.solver).method
    so, plan = _checked_settings(network, duration, settings, rhs, max_memory_gb)
    x = network.initial_state(weights if network.mode == "learning" else None) \
        if x0 is None else _full_state(network, x0)
    p = network.params(weights, x)
    if so.method == "lowrank" and rhs is None:
        so = _lowrank_settings(so)
    # a stop signal while the stepper is built (compiling can take seconds) interrupts at
    # once; once chunks run, the first one stops the run at the end of its segment
    with StopSignals(defer=False) as stop:
        t_create = time.perf_counter()
        if so.method == "lowrank" and rhs is None:
            so = _lowrank_built(network, so, requested)
        # lowrank compiles its own kernels: the VM right-hand side serves the diagnosis only
        backend = rhs_backend(network, dataclasses.replace(so, compile=False)
                              if so.method == "lowrank" else so, rhs)
        stepper = make_stepper(network, backend, so)
        links, p, x = _events(network, duration, p, x)
        backend.outputs(network, plan.max_samples_per_chunk, compiled=_compiled_outputs(so))
        create_s = time.perf_counter() - t_create
        run = _Run(network, backend, stepper, so, plan, Recorder(network, duration, window),
                   EnvelopeCheck(network), links, p, x)
        _record(run, np.array([0.0]), x[:, None], p[:, None], first=True)
        stop.defer = True
        t_wall = time.perf_counter()
        with one_blas_thread():  # small matrices only: BLAS threads would spin, not help
            _integrate(run, stop, progress)
        wall = time.perf_counter() - t_wall
    return _result(run, window, _totals(run, backend, so, requested, create_s, wall))


def _events(network: Network, duration: float, p: np.ndarray, x: np.ndarray):
    """The run's held inputs drawn for its length, and its link events (None with ideal
    links) with the boot exchange in (p, x) and the sends of t = 0 formed."""
    if network.param_layout.has("nav"):
        network.inputs.reserve(duration, grow=1.0)
    if network.links is None:
        return None, p, x
    links = LinkEvents(network, duration, x)
    p, x = links.initial(p, x)
    links.record_sends(np.array([0.0]), x[:, None], p)
    return links, p, x


def _checked_settings(network: Network, duration: float, settings, rhs, max_memory_gb):
    """The run's solver settings and chunk plan, after its duration, event count and memory
    were checked (nothing is built or allocated before)."""
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be positive and finite, got {duration}")
    so = check_phase_limits(network.scenario, duration, network.mode, settings, rhs, max_memory_gb)
    return so, ChunkPlan.of(duration, so)


def check_phase_limits(scenario, duration: float, mode: str, settings=None, rhs=None,
                       max_memory_gb: float | None = None):
    """The resolved solver settings of a ``mode`` phase of ``duration`` s, after its event
    count and its memory were checked against their limits (EventLimitError,
    ResourceLimitError); nothing is built. :func:`simulate` calls it, and the run pipeline
    before it stages anything, so that both refuse the same runs."""
    so = resolve_settings(scenario, settings, rhs)
    # counted before anything is built: a hostile rate or period refuses in microseconds
    check_events(estimate_events(scenario, duration, mode=mode, method=so.method),
                 phase=f"{mode} phase")
    check_resources(estimate_resources(scenario, duration, so, mode), max_memory_gb)
    return so


def _full_state(network: Network, x0) -> np.ndarray:
    """``x0`` as a state of ``network``; one without the propagating hold's states (a state of
    the network with ideal links) gets them appended (the boot exchange sets them)."""
    x = np.asarray(x0, float).ravel().copy()
    lay = network.layout
    if x.size == lay.base_size and lay.n_hold:
        x = np.concatenate([x, np.zeros(lay.n_hold)])
    if x.size != lay.size:
        raise ValueError(f"x0 has {x.size} values, the network {lay.size} states")
    return x


def _totals(run: _Run, backend, so, requested: str, create_s: float, wall: float) -> dict:
    """The run's statistics: the solver's counters, the times, the method, the events."""
    totals = run.totals
    if backend.compile_info is not None and so.method != "lowrank":
        totals.update({"compile_s": backend.compile_info.compile_s,
                       "compile_cached": backend.compile_info.cached})
    totals.update({"create_s": create_s, "wall_s": wall, "n_chunks": run.n_done,
                   "n_segments": run.segments, "n_states": run.network.layout.size,
                   "method": so.method, "rtol": so.rtol, "atol": so.atol})
    if run.links is not None:
        st = run.links.stats
        st.segments, st.segment_cpu_s = run.segments, run.segment_cpu_s
        st.integrators_built = int(getattr(run.stepper, "built", 0))
        totals["comms"] = run.links.finish()
        totals["backend"] = backend.kind
    if requested == AUTO:
        totals["method_requested"] = AUTO
    return totals


def _lowrank_settings(so):
    """``so`` itself, or CVODES Adams on the VM (with a warning) where no C compiler exists."""
    from .compile import compiler_available

    if compiler_available():
        return so
    warnings.warn("solver.method = \"lowrank\" needs a C compiler ($CC or gcc), none found; "
                  "using CVODES Adams on CasADi's virtual machine", RuntimeWarning, stacklevel=3)
    return dataclasses.replace(so, method="adams", compile=False)


def _lowrank_built(network: Network, so, requested: str):
    """``so`` if the low-rank libraries build (or load) for ``network``; else, with one
    warning, CVODES: ``bdf`` (as ``solver.compile`` says) when the method was ``auto``,
    Adams on the virtual machine for an explicit ``lowrank`` (as without a compiler)."""
    from .lowrank.build import build_lowrank

    try:
        build_lowrank(network)  # kept per network: the steppers reuse it
        return so
    except (RuntimeError, OSError) as exc:  # CompileError is a RuntimeError
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        if requested == AUTO:
            warnings.warn(f"solver.method = \"auto\": the lowrank libraries did not build "
                          f"({first}); using CVODES BDF", RuntimeWarning, stacklevel=3)
            return dataclasses.replace(so, method="bdf")
        warnings.warn(f"solver.method = \"lowrank\": its libraries did not build ({first}); "
                      "using CVODES Adams on CasADi's virtual machine", RuntimeWarning, stacklevel=3)
        return dataclasses.replace(so, method="adams", compile=False)


def _compiled_outputs(so) -> bool | None:
    """Whether the output map runs compiled: for ``lowrank`` (compiled by construction),
    else when the right-hand side is (None: the backend's kind decides, so a failed or
    impossible compilation is not tried again); equal to the VM's to round-off."""
    return True if so.method == "lowrank" else None


def _integrate(run: _Run, stop: StopSignals, progress: bool | str) -> None:
    """Integrate chunk after chunk until the end, a divergence, a failure or a signal."""
    sc = run.network.scenario
    bar = None
    if progress:
        from tqdm.auto import tqdm

        label = progress if isinstance(progress, str) else f"{sc.name}:{run.network.mode}"
        bar = tqdm(total=round(run.plan.duration, 6), unit="s", desc=label,
                   leave=False, bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]")
    signum = None
    try:
        for t_start, length, grid in run.plan.chunks():
            if run.status != "ok" or stop.received is not None:
                break
            _chunk(run, stop, t_start, length, grid)
            if bar is not None:
                bar.update(round(length, 6))
    except KeyboardInterrupt as exc:  # a second signal, or one a caller's handler raised
        # any KeyboardInterrupt that names its signal (SignalInterrupt, or a caller's own
        # class with a ``signum``) keeps it; a bare one is Ctrl-C
        signum = int(getattr(exc, "signum", signal.SIGINT))
        run.recorder.trim()
    finally:
        if bar is not None:
            bar.close()
    signum = signum or stop.received
    if signum is not None and run.status == "ok":
        name = signal.Signals(signum).name
        run.status = "interrupted"
        run.diagnosis = {"time": float(run.recorder.t_last), "agent": None, "state": None,
                         "value": None, "signal": int(signum),
                         "reason": "interrupted by the user (SIGINT)" if name == "SIGINT"
                         else f"interrupted by {name}", "solver_stats": dict(run.totals)}


@dataclass
class _Batch:
    """Consecutive segments up to the next delivery (or the chunk's end): one stepper call.

    Attributes
    ----------
    a, b : float
        Start and end (s).
    ends : (k,) array
        Where each segment ends (absolute, the last one ``b``).
    P : (n_params, k) array
        Each segment's parameters.
    p_after : (n_params,) array
        The parameters from ``b`` on, before the deliveries at ``b`` (the link events
        write those into this array: it becomes the run's p).
    pts : (m,) array
        The grid: output and send times in (a, b], and b.
    is_out, is_send : (m,) bool arrays
    continued : bool
        The batch starts at a delivery, not at the chunk's start.
    """

    a: float
    b: float
    ends: np.ndarray
    P: np.ndarray
    p_after: np.ndarray
    pts: np.ndarray
    is_out: np.ndarray
    is_send: np.ndarray
    continued: bool

    def segment_of(self, ts: np.ndarray, right: bool) -> np.ndarray:
        """The segment each time belongs to; at a segment's end the next one if ``right``
        (an output sees the held inputs that start there), else its own (a send reads the
        state before the changes at its instant)."""
        side = "right" if right else "left"
        return np.searchsorted(self.ends, ts + (TOL if right else -TOL), side=side)


def _batches(run: _Run, t_start: float, t_end: float, outs: np.ndarray):
    """The batches of a chunk (:class:`_Batch`): split at the deliveries, whose content the
    run only knows when it reaches them; the other restarts are segments inside a batch."""
    net, links = run.network, run.links
    cuts = net.inputs.changes(t_start, t_end)
    cuts = cuts[cuts < t_end - TOL]
    sends, dels = np.zeros(0), np.zeros(0)
    if links is not None:
        sends = links.samples(t_start, t_end)
        dels = links.restarts(t_start, t_end)
    bounds = merge_times(dels[dels < t_end - TOL], [t_end])
    # each batch's segment ends: its cuts in (a, b) and b; the held inputs of every end of
    # the chunk in one vectorised lookup
    starts = np.r_[t_start, bounds[:-1]]
    lo = np.searchsorted(cuts, starts + TOL, "right")
    hi = np.searchsorted(cuts, bounds - TOL, "left")
    ends = [np.append(cuts[i:j], b) for i, j, b in zip(lo, hi, bounds)]
    offsets = np.cumsum([0] + [e.size for e in ends])
    held = net.inputs.values(np.concatenate(ends))
    grids = BatchGrids(starts, bounds, outs, sends)
    for n, (a, b) in enumerate(zip(starts.tolist(), bounds.tolist())):
        e, k0, k1 = ends[n], offsets[n], offsets[n + 1]
        # column 0 the parameters at a (after its deliveries), column k + 1 those from the
        # k-th end on: every held block is set at every end
        P = np.empty((run.p.size, e.size + 1), order="F")  # the stepper takes it as it is
        P[:] = run.p[:, None]
        for where, v in held:
            P[where, 1:] = v[k0:k1].T
        pts, is_out, is_send = grids(n)
        yield _Batch(a, b, e - a, P[:, :-1], P[:, -1].copy(), pts, is_out, is_send, n > 0)


def _chunk(run: _Run, stop: StopSignals, t_start: float, length: float, grid: np.ndarray) -> None:
    """One chunk: its batches integrated, counted, checked against the envelope, recorded."""
    totals = run.totals
    samples = _ChunkSamples(run, grid.size)
    c0 = time.process_time()
    for bt in _batches(run, t_start, t_start + length, t_start + grid):
        if stop.received is not None:
            break
        try:
            # a batch at a delivery continues the integration; a chunk starts afresh
            X = run.stepper.integrate(run.x, bt.P, bt.ends, bt.pts - bt.a, continued=bt.continued,
                                      out=samples.target(bt))
        except RuntimeError as exc:
            # a second signal inside the RHS, or a KeyboardInterrupt from a handler this run
            # could not take over: CasADi reports CV_RHSFUNC_FAIL
            if stop.received is not None or "KeyboardInterrupt" in str(exc):
                raise SignalInterrupt(stop.received or signal.SIGINT) from None
            samples.flush()
            if run.status == "ok":
                _failed(run, run.stepper.stats(), str(exc), bt.a, bt.b - bt.a, bt.P[:, 0])
            return
        run.segments += bt.ends.size
        st = run.stepper.stats()
        for key in _COUNTERS:
            totals[key] = totals.get(key, 0) + int(st.get(key, 0))
        totals["rhs_wall_s"] = totals.get("rhs_wall_s", 0.0) + float(st.get("t_wall_daeF", 0.0))
        if run.links is not None and bt.is_send.any():
            ts = bt.pts[bt.is_send]
            for k, c in zip(bt.segment_of(ts - bt.a, right=False), np.where(bt.is_send)[0]):
                run.links.record_sends(bt.pts[c: c + 1], X[:, c: c + 1], bt.P[:, k])
        run.x = np.asarray(X[:, -1], float).copy()
        run.p = bt.p_after
        if run.links is not None:
            run.p, run.x = run.links.deliver(bt.b, run.p, run.x)
        samples.take(bt, X, run.p)
    run.n_done += 1
    run.segment_cpu_s += time.process_time() - c0
    samples.flush()


class _ChunkSamples:
    """The output samples of one chunk, in one column-major block the steppers write into.

    A batch whose points are all output times (but perhaps its end, a delivery) is
    integrated straight into the block's next columns; only one whose sends fall between
    output times is copied. The block goes to :func:`_record` without another copy.
    """

    def __init__(self, run: _Run, n_out: int):
        self.run = run
        # one column more: a batch's end that is not an output is written, then overwritten
        self.X = np.empty((run.network.layout.size, n_out + 1), order="F")
        self.P = np.empty((run.network.n_params, n_out), order="F") \
            if run.network.p_per_sample else None
        self.times: list[np.ndarray] = []
        self.j = 0
        self._view = None

    def target(self, bt: _Batch) -> np.ndarray | None:
        """The columns ``bt`` is integrated into, or None (it returns its own)."""
        m = bt.pts.size
        self._view = self.X[:, self.j: self.j + m] if bt.is_out[: m - 1].all() else None
        return self._view

    def take(self, bt: _Batch, X: np.ndarray, p_after: np.ndarray) -> None:
        """Keep the output samples of ``bt`` (X: its states at ``bt.pts``); ``p_after`` the
        parameters from its end on (after the deliveries there)."""
        if not bt.is_out.any():
            return
        ts = bt.pts[bt.is_out]
        j, k = self.j, ts.size
        if X is not self._view:
            self.X[:, j: j + k] = X[:, bt.is_out]
        if self.P is not None:
            # right-continuous held inputs: an output at a segment's end sees the new ones
            seg = bt.segment_of(ts - bt.a, right=True)  # ascending: the batch's last
            cut = int(np.searchsorted(seg, bt.ends.size))  # samples may be past its end
            self.P[:, j: j + cut] = bt.P[:, seg[:cut]]
            self.P[:, j + cut: j + k] = p_after[:, None]
        self.times.append(ts)
        self.j = j + k

    def flush(self) -> None:
        """Record the samples kept so far (once)."""
        if not self.j:
            return
        j, self.j = self.j, 0
        ts = np.concatenate(self.times)
        self.times = []
        _record(self.run, ts, self.X[:, :j], None if self.P is None else self.P[:, :j])


def _record(run: _Run, ts: np.ndarray, X: np.ndarray, P: np.ndarray | None,
            first: bool = False) -> None:
    """Check the envelope on the samples (n_x, m) at times ``ts`` and record them; ``P`` the
    parameters per sample (None: ``run.p`` for all). The ``first`` sample (t = 0) is kept
    even outside the envelope: the result starts at the initial state."""
    net, so = run.network, run.settings
    diag = run.check(ts, X)
    if diag is not None:
        cut = max(int(np.searchsorted(ts, diag["time"])), int(first))
        X, ts = X[:, :cut], ts[:cut]
        P = None if P is None else P[:, :cut]
        run.diagnosis, run.status = diag, "diverged"
        diag["solver_stats"] = dict(run.totals)
        if ts.size:  # the point to continue from: the last sample inside the envelope
            run.x = np.asarray(X[:, -1], float).copy()
    if not ts.size:
        return
    kw = {}
    if net.p_per_sample:
        P = np.array(P if P is not None else np.repeat(run.p[:, None], ts.size, axis=1))
        if net.has_block("t0"):  # each output at its own time: t0 = t, local time 0
            P[net.p_slice("t0"), :] = ts[None, :]
        p = P
    else:
        p = run.p
    if net.time_input:
        kw["t"] = np.zeros((1, ts.size))
    outs = run.backend.outputs(net, ts.size, compiled=_compiled_outputs(so))(x=X, p=p, **kw)
    run.recorder.record(ts, X, outs, p)


def _failed(run: _Run, stats: dict, message: str, t_start: float, length: float,
            p: np.ndarray) -> None:
    """Record an integrator failure, located by :func:`~formlearn_sym.solver.envelope.diagnose_failure`."""
    so = run.settings
    d = diagnose_failure(run.network, run.backend, run.stepper, run.x, p, t_start, length,
                         so, stats, message, run.check)
    run.status = "failed" if d.get("state") is None else "diverged"
    # the stats of a failed call are often empty: add the settings and the totals of the
    # segments that completed
    d.setdefault("solver_stats", {})
    d["solver_stats"].update({
        "failed_chunk_s": [float(t_start), float(t_start + length)],
        "max_num_steps": int(so.max_num_steps), "min_step": float(so.min_step),
        "method": so.method, "completed_chunks": dict(run.totals)})
    run.diagnosis = d


def _result(run: _Run, window, totals: dict) -> SimulationResult:
    """The :class:`SimulationResult` of a finished run."""
    net = run.network
    cat = run.recorder.arrays(window_complete=(run.status == "ok"))
    return SimulationResult(
        mode=net.mode,
        period=net.scenario.leader.period,
        offsets=np.array([a.offset for a in net.scenario.agents], float),
        time=cat["time"],
        eta=cat["eta"], nu=cat["nu"], tau=cat["tau"], z1=cat["z1"], z2=cat["z2"],
        WS=cat["WS"], F=cat["F"], eta_ref=cat["eta_ref"],
        chi_hat=cat["chi_hat"], A_hat_error=cat["A_hat_error"], chi0=cat["chi0"],
        weight_norms=cat["weight_norms"],
        period_mean_weights=cat["period_mean_weights"],
        window_mean_weights=cat["window_mean_weights"],
        window=tuple(window) if window is not None else None,
        final_state=run.x,
        status=run.status,
        diagnosis=run.diagnosis,
        stats=totals,
        held=cat.get("held"),
    )
