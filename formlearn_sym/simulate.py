"""Simulation of an assembled network: the composition of the solver layer.

The route of a run: the network (:mod:`formlearn_sym.network`, the model) → a
right-hand-side backend (:mod:`formlearn_sym.backend`: virtual machine or compiled, with
its Newton Jacobian) → an integrator (:mod:`formlearn_sym.integrators`, chosen by
``solver.method``) → the recorder (:mod:`formlearn_sym.recorder`). :func:`simulate`
plans the output grid and checks the memory it needs (:mod:`formlearn_sym.resources`),
then integrates chunk by chunk: after every chunk the samples are recorded and checked
against the divergence envelope (:mod:`formlearn_sym.envelope`), so a run that goes
wrong stops cleanly and keeps everything computed before; so does a run ended by a
signal (:mod:`formlearn_sym.interrupts`).
"""

from __future__ import annotations

import dataclasses
import math
import signal
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .backend import rhs_backend
from .envelope import EnvelopeCheck, diagnose_failure
from .integrators import integrator_options
from .interrupts import SignalInterrupt, StopSignals
from .io import atomic_savez
from .network import Network
from .recorder import SIGNALS, Recorder
from .recorder import Window as _Window  # noqa: F401  (kept for callers)
from .resources import ChunkPlan, check_resources, estimate_resources
from .solver_choice import AUTO, resolve_settings

__all__ = ["SimulationResult", "simulate", "integrator_options", "SIGNALS", "estimate_resources"]

_COUNTERS = ("nsteps", "nfevals", "nlinsetups", "netfails", "nncfails", "nniters")


@dataclass
class SimulationResult:
    """Sampled signals of one simulated phase.

    Attributes
    ----------
    mode : str
        Network mode (``learning``, ``experience``, ``oracle``).
    time : (n,) array
    eta, nu, tau, z1, z2, WS, F, eta_ref : (n, N, 3) arrays
        Pose, velocity, control input (16)/(27), tracking error (9), z2 (10), network
        output ŴᵀS (or W̄ᵀS; F itself in oracle mode), true F (14), observer
        reference η̂_0^i.
    chi_hat : (n, N, 6) array
        Observer estimates χ̂_0^i.
    A_hat_error : (n, N) array
        ‖Â_0^i − A0‖_F.
    chi0 : (n, 6) array
        Leader state.
    weight_norms : (n, N, 3) array
        ‖Ŵ_k,i‖ per agent and output (learning mode; zeros otherwise).
    period_mean_weights : (P, N, N_n, 3) array
        Mean of Ŵ over each complete leader period [pT, (p+1)T] (learning mode).
    window_mean_weights : (N, N_n, 3) array or None
        Mean of Ŵ over the averaging window of eq. (24), if one was requested.
    window : (float, float) or None
        [t_a, t_b] of that window.
    final_state : (n_x,) array
        State at the last sample (the point to continue from).
    status : str
        ``"ok"``, ``"diverged"`` (left the envelope / non-finite), ``"failed"``
        (integrator error) or ``"interrupted"`` (ended by SIGINT, SIGTERM or SIGHUP).
    diagnosis : dict or None
        Where and when it went wrong (``time``, ``agent``, ``state``, ``value``,
        ``reason``, ``solver_stats``); an interrupted run also has ``signal``, the
        signal's number (exit with 128 + it).
    stats : dict
        Solver statistics summed over chunks, ``create_s`` and ``wall_s``.
    """

    mode: str
    period: float
    offsets: np.ndarray
    time: np.ndarray
    eta: np.ndarray
    nu: np.ndarray
    tau: np.ndarray
    z1: np.ndarray
    z2: np.ndarray
    WS: np.ndarray
    F: np.ndarray
    eta_ref: np.ndarray
    chi_hat: np.ndarray
    A_hat_error: np.ndarray
    chi0: np.ndarray
    weight_norms: np.ndarray
    period_mean_weights: np.ndarray
    window_mean_weights: np.ndarray | None
    window: tuple[float, float] | None
    final_state: np.ndarray
    status: str = "ok"
    diagnosis: dict | None = None
    stats: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True if the run reached its end without diverging."""
        return self.status == "ok"

    @property
    def n_agents(self) -> int:
        return self.eta.shape[1]

    def eta_desired(self) -> np.ndarray:
        """True desired pose η_d,i = η_0 + d_i, shape (n, N, 3)."""
        return self.chi0[:, None, 0:3] + self.offsets[None, :, :]

    def tracking_error(self) -> np.ndarray:
        """η_i − η_d,i against the *true* leader, shape (n, N, 3)."""
        return self.eta - self.eta_desired()

    def observer_error(self) -> np.ndarray:
        """‖χ̂_0^i − χ0‖, shape (n, N)."""
        return np.linalg.norm(self.chi_hat - self.chi0[:, None, :], axis=2)

    def last_periods(self, periods: float) -> np.ndarray:
        """Boolean mask of the samples in the last ``periods`` leader periods."""
        t_end = self.time[-1]
        return self.time >= t_end - periods * self.period - 1e-9

    def arrays(self) -> dict[str, np.ndarray]:
        """All array fields by name (what :meth:`save` writes)."""
        out = {k: getattr(self, k) for k in
               ("time", *SIGNALS, "chi_hat", "A_hat_error", "chi0", "weight_norms",
                "period_mean_weights", "final_state", "offsets")}
        if self.window_mean_weights is not None:
            out["window_mean_weights"] = self.window_mean_weights
        return out

    def save(self, path, prefix: str = "") -> None:
        """Write the arrays to ``path`` (npz, atomically), names prefixed by ``prefix``."""
        atomic_savez(path, {prefix + k: v for k, v in self.arrays().items()})


@dataclass
class _Run:
    """The state of one simulation between chunks."""

    network: Network
    backend: object
    settings: object
    plan: ChunkPlan
    recorder: Recorder
    check: EnvelopeCheck
    p: np.ndarray
    x: np.ndarray
    status: str = "ok"
    diagnosis: dict | None = None
    totals: dict = field(default_factory=dict)
    n_done: int = 0


def simulate(network: Network, duration: float, x0: np.ndarray | None = None,
             weights: np.ndarray | None = None, window: tuple[float, float] | None = None,
             progress: bool | str = False, rhs=None, settings=None,
             max_memory_gb: float | None = None) -> SimulationResult:
    """Integrate the network over [0, duration].

    Parameters
    ----------
    network : Network
        From :func:`~formlearn_sym.network.build_network`.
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
        compiled one).
    settings : SolverSettings, optional
        Default: the scenario's.
    max_memory_gb : float, optional
        Refuse runs whose memory estimate (:func:`~formlearn_sym.resources.
        estimate_resources`) is above this; default ``$FORMLEARN_MAX_MEMORY_GB`` or
        :data:`~formlearn_sym.resources.DEFAULT_MAX_MEMORY_GB` (8 GB).

    Returns
    -------
    SimulationResult
        With ``status`` "ok", or "diverged"/"failed"/"interrupted" and the samples up
        to that point.

    Raises
    ------
    ResourceLimitError
        The run would need more memory than the limit (before anything is allocated).
    """
    sc = network.scenario
    requested = (settings or sc.solver).method
    # solver.method = "auto": lowrank where it applies, else bdf (formlearn_sym.solver_choice)
    so = resolve_settings(sc, settings, rhs)
    if _comms_active(sc):  # sampled/delayed/lossy links: the event loop of hybrid.py
        from .hybrid import simulate_hybrid

        res = simulate_hybrid(network, duration, x0, weights, window, progress, rhs,
                              so if requested == AUTO else settings, max_memory_gb)
        if requested == AUTO:
            res.stats["method_requested"] = AUTO
        return res
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be positive and finite, got {duration}")
    plan = ChunkPlan.of(duration, so)
    check_resources(estimate_resources(sc, duration, so, network.mode), max_memory_gb)
    p = network.params(weights)
    x = network.initial_state(weights if network.mode == "learning" else None) \
        if x0 is None else np.asarray(x0, float).copy()
    # a stop signal while the backend is built (compiling can take seconds) interrupts
    # at once; once chunks run, the first one stops the run at the end of its chunk
    if so.method == "lowrank" and rhs is None:
        so = _lowrank_settings(so)
    with StopSignals(defer=False) as stop:
        t_create = time.perf_counter()
        if so.method == "lowrank" and rhs is None:
            so = _lowrank_built(network, so, requested)
        # lowrank compiles its own kernels: the VM right-hand side serves the diagnosis only
        backend = rhs_backend(network, dataclasses.replace(so, compile=False)
                              if so.method == "lowrank" else so, rhs)
        for _, _, grid in plan.chunks():  # built once per distinct grid, then cached
            if network.hold_period is None:  # held noise integrates hold period by period
                backend.integrator(network, grid, so)
            backend.outputs(network, grid.size, compiled=_compiled_outputs(so))
        create_s = time.perf_counter() - t_create
        run = _Run(network, backend, so, plan, Recorder(network, duration, window),
                   EnvelopeCheck(network), p, x)
        run.recorder.record(np.array([0.0]), x[:, None], _outputs_at(network, x, p, 0.0))
        run.diagnosis = run.check(np.array([0.0]), x[:, None])
        run.status = "ok" if run.diagnosis is None else "diverged"
        stop.defer = True
        t_wall = time.perf_counter()
        _integrate(run, stop, progress)
        wall = time.perf_counter() - t_wall
    totals = run.totals
    if backend.compile_info is not None:
        totals.update({"compile_s": backend.compile_info.compile_s,
                       "compile_cached": backend.compile_info.cached})
    totals.update({"create_s": create_s, "wall_s": wall, "n_chunks": run.n_done,
                   "n_states": network.layout.size, "method": so.method, "rtol": so.rtol,
                   "atol": so.atol})
    if requested == AUTO:
        totals["method_requested"] = AUTO
    return _result(run, window)


def _comms_active(scenario) -> bool:
    """A non-ideal ``[comms]`` section (:func:`formlearn_sym.comms.setup.comms_active`)."""
    from .comms.setup import comms_active

    return comms_active(scenario)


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
        build_lowrank(network)  # kept per network: the integrators reuse it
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


def _outputs_at(net: Network, x: np.ndarray, p: np.ndarray, t: float) -> dict:
    """``network.outputs`` at one state ``x`` at absolute time ``t``."""
    if net.n_params:
        p = net.params_at(p, t)
    return net.outputs(x=x, p=p, t=0.0) if net.time_input else net.outputs(x=x, p=p)


def _pieces(net: Network, t_start: float, grid: np.ndarray) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """The integrations of one chunk: ``(start, local grid, output mask)``.

    One piece (the chunk's own grid) unless the network holds a sampled input: then the
    chunk is cut at every hold edge k/f_s so that CVODES never steps over one (the
    edges are where the held values in p change; docs/at_sea.md measures why), and each
    piece's grid is its output times and its end; the mask says which columns are outputs.
    """
    hp = net.hold_period
    if hp is None:
        return [(t_start, grid, np.ones(grid.size, bool))]
    t_end = t_start + grid[-1]
    k0, k1 = np.floor(t_start / hp + 1e-9) + 1, np.ceil(t_end / hp - 1e-9)
    edges = hp * np.arange(k0, k1)
    outs = t_start + grid
    stops = np.union1d(np.round(outs, 9), np.round(edges, 9))
    pieces, a = [], t_start
    for b in stops:
        if b <= a + 1e-9:
            continue
        pieces.append((a, np.array([b - a]), np.array([np.any(np.abs(outs - b) < 1e-9)])))
        a = b
    return pieces


def _chunk(run: _Run, stop: StopSignals, t_start: float, length: float, grid: np.ndarray) -> None:
    """One chunk: integrate, count, check the envelope, record."""
    net, so, totals = run.network, run.settings, run.totals
    cols = []
    x = run.x
    for a, g, mask in _pieces(net, t_start, grid):
        integ = run.backend.integrator(net, g, so)
        p = net.params_at(run.p, a) if net.n_params else run.p
        try:
            Xa = integ(x0=x, p=p)["xf"]
        except RuntimeError as exc:
            # a second signal inside the RHS, or a KeyboardInterrupt from a handler this run
            # could not take over: CasADi reports CV_RHSFUNC_FAIL
            if stop.received is not None or "KeyboardInterrupt" in str(exc):
                raise SignalInterrupt(stop.received or signal.SIGINT) from None
            if cols:  # keep what the pieces before reached
                _record(run, np.asfortranarray(np.concatenate([c for c, _ in cols], axis=1)),
                        np.concatenate([tt for _, tt in cols]))
                if run.status != "ok":
                    return
            run.x = np.asarray(x, float).copy()
            _failed(run, integ.stats(), str(exc), a, t_start + length - a, p)
            return
        st = integ.stats()
        for key in _COUNTERS:
            totals[key] = totals.get(key, 0) + int(st.get(key, 0))
        totals["rhs_wall_s"] = totals.get("rhs_wall_s", 0.0) + float(st.get("t_wall_daeF", 0.0))
        x = Xa[:, -1]
        if mask.all():
            cols.append((Xa, a + g))
        elif mask.any():
            cols.append((Xa[:, mask], a + g[mask]))
    run.n_done += 1
    X = cols[0][0] if len(cols) == 1 else np.asfortranarray(np.concatenate([c for c, _ in cols], axis=1))
    _record(run, X, t_start + grid)


def _record(run: _Run, X: np.ndarray, ts: np.ndarray) -> None:
    """Check the envelope on the samples (n_x, m) at times ``ts`` and record them."""
    net, so, totals = run.network, run.settings, run.totals
    diag = run.check(ts, X)
    if diag is not None:
        cut = int(np.searchsorted(ts, diag["time"]))
        X, ts = X[:, :cut], ts[:cut]
        run.diagnosis, run.status = diag, "diverged"
        diag["solver_stats"] = dict(totals)
    if ts.size:
        P = net.params_at(run.p, ts) if net.p_per_sample else run.p
        kw = {"t": np.zeros((1, ts.size))} if net.time_input else {}
        outs = run.backend.outputs(net, ts.size, compiled=_compiled_outputs(so))(x=X, p=P, **kw)
        run.recorder.record(ts, X, outs)
        run.x = X[:, -1].copy()


def _failed(run: _Run, stats: dict, message: str, t_start: float, length: float,
            p: np.ndarray | None = None) -> None:
    """Record an integrator failure, located by :func:`~formlearn_sym.envelope.diagnose_failure`."""
    so = run.settings
    d = diagnose_failure(run.network, run.backend, run.x, run.p if p is None else p, t_start,
                         length, so, stats, message, run.check)
    run.status = "failed" if d.get("state") is None else "diverged"
    # the stats of a failed call are often empty: add the settings and the totals of the
    # chunks that completed
    d.setdefault("solver_stats", {})
    d["solver_stats"].update({
        "failed_chunk_s": [float(t_start), float(t_start + length)],
        "max_num_steps": int(so.max_num_steps), "min_step": float(so.min_step),
        "method": so.method, "completed_chunks": dict(run.totals)})
    run.diagnosis = d


def _result(run: _Run, window) -> SimulationResult:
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
        stats=run.totals,
    )
