"""Simulation of an assembled network with CASADI's CVODES integrator.

The run is integrated in chunks (one ``casadi.integrator`` built once, reused for
every chunk since the network is autonomous), each returning the state on an output
grid. After every chunk the samples are reduced to the signals a user looks at
(:class:`SimulationResult`) and checked against the divergence envelope, so a run
that goes wrong stops cleanly and keeps everything computed before.

Weights are not stored at every sample (7,680 numbers each): the result keeps their
per-agent, per-output norms at every sample, their mean over every complete leader
period, and their mean over the averaging window of eq. (24), all computed exactly
for the piecewise-linear interpolant of the samples.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from .compile import compiler_available
from .io import atomic_savez
from .network import AGENT_BLOCK, Network, unpack_weights
from .newton import rhs_with_newton_jacobian

__all__ = ["SimulationResult", "simulate", "integrator_options", "SIGNALS"]

#: Per-agent 3-vector signals of a result, shape (n_samples, N, 3) each.
SIGNALS = ("eta", "nu", "tau", "z1", "z2", "WS", "F", "eta_ref")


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
        ``"ok"``, ``"diverged"`` (left the envelope / non-finite) or ``"failed"``
        (CVODES error).
    diagnosis : dict or None
        Where and when it went wrong (``time``, ``agent``, ``state``, ``value``,
        ``reason``, ``solver_stats``).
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


def integrator_options(settings, max_num_steps: int | None = None) -> dict[str, Any]:
    """CVODES options for :class:`~formlearn_sym.scenario.SolverSettings`.

    ``bdf``: BDF with Newton iteration and a sparse direct solve (CSparse LU) of the
    Newton matrix built from :func:`formlearn_sym.newton.newton_jacobian` (the right-hand
    sides that :func:`simulate` uses carry it as their Jacobian). ``adams``:
    Adams–Moulton with functional (fixed-point) iteration, no Jacobian at all.
    """
    opts: dict[str, Any] = {
        "abstol": settings.atol,
        "reltol": settings.rtol,
        "max_num_steps": int(max_num_steps or settings.max_num_steps),
        "disable_internal_warnings": True,
        # a diverging state makes the RHS return inf thousands of times: one line each
        # would bury the diagnosis, which simulate() reports instead
        "show_eval_warnings": False,
        # diverging runs shrink the step without bound; fail fast instead of spending
        # max_num_steps on it
        "min_step_size": settings.min_step,
    }
    if settings.method == "adams":
        opts.update({"linear_multistep_method": "adams", "nonlinear_solver_iteration": "functional"})
    elif settings.method == "bdf":
        # the Newton Jacobian is block diagonal after the weights (weights first, see
        # network.py): its LU has ~10 k nonzeros, a set-up costs ~0.4 ms (docs/speed.md)
        opts.update({"linear_multistep_method": "bdf", "nonlinear_solver_iteration": "newton",
                     "newton_scheme": "direct", "linear_solver": "csparse"})
    else:
        raise ValueError(f"solver.method must be 'adams' or 'bdf', got {settings.method!r}")
    return opts


class _Buffered:
    """Zero-copy numeric evaluation of a casadi.Function on numpy arrays.

    ``Function.__call__`` converts every argument and result to a DM element by element:
    for one 20 s chunk of the learning network (7,926 × 200 samples) that costs more
    than integrating it (docs/speed.md). ``Function.buffer`` reads and writes numpy
    memory directly. Arguments are taken column-major (CasADi's order); results are
    fresh arrays of the output shapes, so they can be kept.
    """

    def __init__(self, f: ca.Function):
        self.f = f
        self.buf, self._eval = f.buffer()
        self.shapes_in = [f.size_in(i) for i in range(f.n_in())]
        self.shapes_out = [f.size_out(i) for i in range(f.n_out())]
        self._cumulative: dict[str, float] = {}
        self._given: frozenset[str] | None = None

    def stats(self) -> dict[str, Any]:
        """Statistics of the last call ({} if CasADi has none).

        The buffer's memory keeps its timers and call counters (``t_wall_*``,
        ``t_proc_*``, ``n_call_*``) running across calls, while the solver counters
        (``nsteps``, …) are per call; the running ones are returned as differences.
        """
        try:
            st = dict(self.buf.stats())
        except RuntimeError:
            return {}
        for k, v in list(st.items()):
            if k.startswith(("t_wall_", "t_proc_", "n_call_")) and isinstance(v, (int, float)):
                st[k] = v - self._cumulative.get(k, 0)
                self._cumulative[k] = v
        return st

    def __call__(self, **kwargs: np.ndarray) -> dict[str, np.ndarray]:
        # the buffer keeps the pointers of earlier calls: an input given before must be
        # given again, or CasADi would read freed memory
        given = frozenset(kwargs)
        if self._given is not None and given != self._given:
            raise ValueError(f"{self.f.name()}: buffered calls must pass the same inputs "
                             f"every time ({sorted(self._given)}), got {sorted(given)}")
        self._given = given
        keep = []
        for name, val in kwargs.items():
            i = self.f.index_in(name)
            r, c = self.shapes_in[i]
            a = np.asarray(val, float).reshape(r, c, order="F")
            a = np.ascontiguousarray(a.T)  # row-major (c, r) is column-major (r, c)
            keep.append(a)
            self.buf.set_arg(i, memoryview(a))
        outs = {}
        for j, (r, c) in enumerate(self.shapes_out):
            o = np.empty((c, r))
            keep.append(o)
            self.buf.set_res(j, memoryview(o))
            outs[self.f.name_out(j)] = o
        self._eval()
        return {k: v.T for k, v in outs.items()}


class _Window:
    """Exact ∫ of the piecewise-linear interpolant of sampled vectors over [a, b]."""

    def __init__(self, a: float, b: float, size: int):
        self.a, self.b = a, b
        self.acc = np.zeros(size)

    def add(self, t: np.ndarray, first: np.ndarray, X: np.ndarray) -> None:
        """t (m+1,): sample times; ``first`` (size,): the sample at t[0] (the previous
        chunk's last); X (size, m): the samples at t[1:]."""
        t0, t1 = t[:-1], t[1:]
        lo = np.clip(t0, self.a, self.b)
        hi = np.clip(t1, self.a, self.b)
        length = hi - lo
        if not np.any(length > 0):
            return
        theta = ((lo + hi) / 2 - t0) / (t1 - t0)
        c = np.zeros(t.size)
        c[:-1] += length * (1 - theta)
        c[1:] += length * theta
        self.acc += first * c[0] + X @ c[1:]

    def mean(self) -> np.ndarray:
        return self.acc / (self.b - self.a)


def simulate(network: Network, duration: float, x0: np.ndarray | None = None,
             weights: np.ndarray | None = None, window: tuple[float, float] | None = None,
             progress: bool = False, rhs: ca.Function | None = None,
             settings=None) -> SimulationResult:
    """Integrate the network over [0, duration] with CVODES.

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
    progress : bool
        Show a progress bar (tqdm) over chunks.
    rhs : casadi.Function, optional
        A replacement right-hand side with the signature of ``network.rhs`` (e.g. a
        compiled one).
    settings : SolverSettings, optional
        Default: the scenario's.

    Returns
    -------
    SimulationResult
        With ``status`` "ok", or "diverged"/"failed" and the samples up to that point.
    """
    sc = network.scenario
    so = settings or sc.solver
    lay = network.layout
    N, nn = sc.n_agents, sc.lattice.size
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be positive and finite, got {duration}")
    p = network.params(weights)
    x_init = network.initial_state(weights if network.mode == "learning" else None) \
        if x0 is None else np.asarray(x0, float).copy()

    n_chunks = max(1, math.ceil(duration / so.chunk_s - 1e-9))
    chunk = duration / n_chunks
    n_out = max(1, round(chunk / so.output_dt))
    grid = chunk * np.arange(1, n_out + 1) / n_out

    t_create = time.perf_counter()
    compile_info = None
    # ---- hook (issue 17): solver.method = "lowrank" runs the low-rank DP5(4) loop of
    # formlearn_sym.lowrank instead of CVODES (without a C compiler: CVODES Adams on the
    # VM, with a warning). f, the VM right-hand side, serves only the failure diagnosis.
    if so.method == "lowrank":
        from .lowrank.hook import lowrank_hook

        so, integ_call, compile_info = lowrank_hook(network, grid, so)
        f = network.rhs
    if so.method != "lowrank":  # ---- end of hook; CVODES below
        if rhs is not None:
            f = rhs
        elif getattr(so, "compile", False) and not compiler_available():
            import warnings

            warnings.warn("solver.compile = true but no C compiler ($CC or gcc) was found; "
                          "using CasADi's virtual machine (there, solver.method = \"adams\" "
                          "is the faster method, docs/speed.md)", RuntimeWarning, stacklevel=2)
            f = rhs_with_newton_jacobian(network)
        elif getattr(so, "compile", False):
            # one compiled library for the whole composed graph, cached by the hash of its C
            from .compile import compile_network_rhs

            if "_compiled_rhs" not in network.__dict__:
                network.__dict__["_compiled_rhs"] = compile_network_rhs(network)
            f, compile_info = network.__dict__["_compiled_rhs"]
        else:
            f = rhs_with_newton_jacobian(network)
        # the network is autonomous, so one integrator serves every chunk and every later
        # call with the same right-hand side, grid and options
        opts = integrator_options(so)
        key = (id(f), tuple(np.round(grid, 12)), repr(sorted(opts.items())))
        cache = network.__dict__.setdefault("_integrators", {})
        integ = cache.get(key, (None, None, None))[1]
        if integ is None:
            xs = ca.MX.sym("x", lay.size)
            ps = ca.MX.sym("p", network.n_params)
            integ = ca.integrator("formation", "cvodes", {"x": xs, "p": ps, "ode": f(xs, ps)},
                                  0.0, grid, opts)
            cache.clear()  # keep one: an integrator holds work memory of the state size
            cache[key] = (f, integ, _Buffered(integ))  # f kept alive so id(f) stays unique
        integ_call = cache[key][2]
    outputs = _Buffered(network.outputs.map(n_out))
    create_s = time.perf_counter() - t_create

    T = sc.leader.period
    n_periods = int(math.floor(duration / T + 1e-9)) if lay.with_weights else 0
    period_bins = [_Window(k * T, (k + 1) * T, lay.n_weights) for k in range(n_periods)]
    win = _Window(*window, lay.n_weights) if (window is not None and lay.with_weights) else None

    half = (np.asarray(sc.lattice.upper) - np.asarray(sc.lattice.lower)) / 2
    centre = (np.asarray(sc.lattice.upper) + np.asarray(sc.lattice.lower)) / 2
    nu_limit = sc.envelope.nu_factor * half

    store: dict[str, list] = {k: [] for k in ("time", *SIGNALS, "chi_hat", "A_hat_error",
                                              "chi0", "weight_norms")}
    A0 = np.asarray(sc.leader.A0, float)

    def record(ts: np.ndarray, X: np.ndarray, outs: dict) -> None:
        # X is (n, m) column-major, so X.T is C-contiguous; the stored pieces are copies,
        # so a chunk's full state buffer (weights included) is freed after the chunk
        m = ts.size
        XT = X.T
        agents = XT[:, lay.n_weights: lay.leader.start].reshape(m, N, AGENT_BLOCK)
        store["time"].append(ts)
        store["eta"].append(agents[:, :, 0:3].copy())
        store["nu"].append(agents[:, :, 3:6].copy())
        store["chi_hat"].append(agents[:, :, 6:12].copy())
        dA = agents[:, :, 12:48] - A0.ravel(order="F")[None, None, :]  # vec column-major
        store["A_hat_error"].append(np.linalg.norm(dA, axis=2))
        store["chi0"].append(XT[:, lay.leader].copy())
        for name in ("tau", "z1", "z2", "WS", "F", "eta_ref"):
            # map concatenates the 3×N blocks of the samples horizontally
            v = np.asarray(outs[name]).reshape(3, N, m, order="F")
            store[name].append(v.transpose(2, 1, 0).copy())
        if lay.with_weights:
            Wn = XT[:, : lay.n_weights].reshape(m, N, 3, nn)
            store["weight_norms"].append(np.linalg.norm(Wn, axis=3))
        else:
            store["weight_norms"].append(np.zeros((m, N, 3)))

    def check(ts: np.ndarray, X: np.ndarray) -> dict | None:
        bad = ~np.isfinite(X) | (np.abs(X) > sc.envelope.max_abs)
        agents = X[lay.n_weights: lay.leader.start].reshape(N, AGENT_BLOCK, -1)
        nu_dev = np.abs(agents[:, 3:6, :] - centre[None, :, None]) > nu_limit[None, :, None]
        cols = np.where(bad.any(axis=0) | nu_dev.any(axis=(0, 1)))[0]
        if cols.size == 0:
            return None
        c = cols[0]
        if bad[:, c].any():
            k = int(np.where(bad[:, c])[0][0])
            reason = "non-finite state" if not np.isfinite(X[k, c]) else \
                f"|state| > envelope.max_abs = {sc.envelope.max_abs:g}"
        else:
            i, comp = map(int, np.argwhere(nu_dev[:, :, c])[0])
            k = lay.field(i + 1, "nu").start + comp
            reason = (f"|nu[{comp}] - {centre[comp]:g}| > envelope.nu_factor x lattice half-width "
                      f"= {nu_limit[comp]:g} (the RBF network cannot represent F out there)")
        agent, label = lay.describe(k)
        return {"time": float(ts[c]), "agent": agent, "state": label, "index": int(k),
                "value": float(X[k, c]), "reason": reason}

    # t = 0 sample
    x = x_init
    record(np.array([0.0]), x[:, None], network.outputs(x=x, p=p))
    diagnosis = check(np.array([0.0]), x[:, None])
    status = "ok" if diagnosis is None else "diverged"
    totals: dict[str, float] = {}
    t_prev, w_prev = 0.0, x[: lay.n_weights]

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=round(duration, 6), unit="s", desc=f"{sc.name}:{network.mode}",
                   leave=False, bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]")
    t_wall = time.perf_counter()
    # Ctrl-C stops the run cleanly at the end of the current chunk: status "interrupted",
    # every sample so far kept. (A KeyboardInterrupt raised inside CasADi would surface as
    # a CVODES failure or a SystemError.) A second Ctrl-C aborts at once.
    interrupted: list[bool] = []

    def on_sigint(signum, frame):
        if interrupted:
            raise KeyboardInterrupt
        interrupted.append(True)

    old_handler = None
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        old_handler = signal.signal(signal.SIGINT, on_sigint)
    k = 0
    try:
        while status == "ok" and k < n_chunks and not interrupted:
            t_start = k * chunk
            try:
                X = integ_call(x0=x, p=p)["xf"]
            except RuntimeError as exc:
                if interrupted:  # a second Ctrl-C inside the RHS: CasADi reports CV_RHSFUNC_FAIL
                    raise KeyboardInterrupt from None
                st = integ_call.stats()
                diagnosis = _diagnose_failure(network, f, x, p, t_start, chunk, so, st, str(exc), check)
                status = "failed" if diagnosis.get("state") is None else "diverged"
                # CasADi's stats of a failed call are often empty: add the settings and the
                # totals of the chunks that completed
                diagnosis.setdefault("solver_stats", {})
                diagnosis["solver_stats"].update({
                    "failed_chunk_s": [float(t_start), float(t_start + chunk)],
                    "max_num_steps": int(so.max_num_steps), "min_step": float(so.min_step),
                    "method": so.method, "completed_chunks": dict(totals)})
                break
            st = integ_call.stats()
            for key in ("nsteps", "nfevals", "nlinsetups", "netfails", "nncfails", "nniters"):
                totals[key] = totals.get(key, 0) + int(st.get(key, 0))
            totals["rhs_wall_s"] = totals.get("rhs_wall_s", 0.0) + float(st.get("t_wall_daeF", 0.0))
            ts = t_start + grid
            diag = check(ts, X)
            if diag is not None:
                cut = int(np.searchsorted(ts, diag["time"]))
                X, ts = X[:, :cut], ts[:cut]
                diagnosis, status = diag, "diverged"
                diagnosis["solver_stats"] = dict(totals)
            if ts.size:
                omap = outputs if ts.size == n_out else _Buffered(network.outputs.map(ts.size))
                outs = omap(x=X, p=np.tile(p[:, None], (1, ts.size)))
                record(ts, X, outs)
                if lay.with_weights:
                    tt = np.concatenate([[t_prev], ts])
                    Xw = X[: lay.n_weights]
                    for b in period_bins:
                        if b.b > t_prev and b.a < ts[-1]:
                            b.add(tt, w_prev, Xw)
                    if win is not None:
                        win.add(tt, w_prev, Xw)
                    w_prev = X[: lay.n_weights, -1].copy()
                t_prev = float(ts[-1])
                x = X[:, -1].copy()
            if bar is not None:
                bar.update(round(chunk, 6))
            k += 1
    except KeyboardInterrupt:
        interrupted.append(True)
        n = min(len(v) for v in store.values())  # drop a sample recorded half-way
        for v in store.values():
            del v[n:]
    finally:
        if old_handler is not None:
            signal.signal(signal.SIGINT, old_handler)
    if interrupted and status == "ok":
        status = "interrupted"
        diagnosis = {"time": float(t_prev), "agent": None, "state": None, "value": None,
                     "reason": "interrupted by the user (SIGINT)", "solver_stats": dict(totals)}
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t_wall

    cat = {key: np.concatenate(v, axis=0) for key, v in store.items()}
    done_periods = [b for b in period_bins if b.b <= t_prev + 1e-6]
    pmw = np.array([unpack_weights(b.mean(), N, nn) for b in done_periods]) if done_periods \
        else np.zeros((0, N, nn, 3))
    wmw = None
    if win is not None and status == "ok":
        wmw = unpack_weights(win.mean(), N, nn)
    if compile_info is not None:
        totals.update({"compile_s": compile_info.compile_s, "compile_cached": compile_info.cached})
    totals.update({"create_s": create_s, "wall_s": wall, "n_chunks": k,
                   "n_states": lay.size, "method": so.method, "rtol": so.rtol, "atol": so.atol})
    return SimulationResult(
        mode=network.mode,
        period=T,
        offsets=np.array([a.offset for a in sc.agents], float),
        time=cat["time"],
        eta=cat["eta"], nu=cat["nu"], tau=cat["tau"], z1=cat["z1"], z2=cat["z2"],
        WS=cat["WS"], F=cat["F"], eta_ref=cat["eta_ref"],
        chi_hat=cat["chi_hat"], A_hat_error=cat["A_hat_error"], chi0=cat["chi0"],
        weight_norms=cat["weight_norms"],
        period_mean_weights=pmw,
        window_mean_weights=wmw,
        window=tuple(window) if window is not None else None,
        final_state=x,
        status=status,
        diagnosis=diagnosis,
        stats=totals,
    )


_CVODES_FLAGS = {
    "CV_TOO_MUCH_WORK": "too many steps (solver.max_num_steps) in one chunk",
    "CV_ERR_FAILURE": "error test failed repeatedly or the step shrank to solver.min_step",
    "CV_CONV_FAILURE": "corrector convergence failed repeatedly",
    "CV_RHSFUNC_FAIL": "the right-hand side failed (non-finite values)",
    "CV_REPTD_RHSFUNC_ERR": "the right-hand side failed repeatedly (non-finite values)",
    "CV_TOO_MUCH_ACC": "the requested accuracy is out of reach",
}


def _cvodes_flag(message: str) -> str:
    import re

    m = re.search(r'returned "(\w+)"', message)
    if m is None:
        return message.strip().splitlines()[-1][:300]
    flag = m.group(1)
    return f"{flag} ({_CVODES_FLAGS.get(flag, 'see the CVODES documentation')})"


def _fastest_state(f, x, p, lay):
    """(index, agent, label, |dx/dt|) of the state whose derivative is largest at x."""
    rate = np.abs(np.asarray(f(x, p)).ravel())
    k = int(np.nanargmax(np.where(np.isfinite(rate), rate, np.inf)))
    agent, label = lay.describe(k)
    return k, agent, label, rate[k]


def _diagnose_failure(network, f, x, p, t_start, chunk, so, stats, message, check) -> dict:
    """Locate a CVODES failure: re-integrate the chunk in small pieces to the last good state."""
    lay = network.layout
    flag = _cvodes_flag(message)
    info = {"time": float(t_start + stats.get("tcur", 0.0)) if math.isfinite(stats.get("tcur", math.nan))
            else float(t_start), "agent": None, "state": None, "value": None,
            "reason": f"CVODES failed: {flag}",
            "solver_stats": {k: stats[k] for k in ("nsteps", "nfevals", "netfails", "nncfails")
                             if k in stats}}
    if flag.startswith(("CV_TOO_MUCH_WORK", "CV_TOO_MUCH_ACC")):
        # a solver limit, not a state leaving the envelope: status "failed", with a hint
        k, agent, label, rate = _fastest_state(f, x, p, lay)
        info["reason"] += (f"; the state is finite (fastest-changing: {label} of agent {agent}, "
                           f"|dx/dt| = {rate:.3g}); raise solver.max_num_steps "
                           f"(now {so.max_num_steps}) or loosen solver.rtol/atol")
        return info
    # fine pieces: find the first piece whose end is bad or which fails
    n = 50
    xs = ca.MX.sym("x", lay.size)
    ps = ca.MX.sym("p", network.n_params)
    h = chunk / n
    try:
        fine = ca.integrator("diagnose", "cvodes", {"x": xs, "p": ps, "ode": f(xs, ps)}, 0.0,
                             [h], integrator_options(so))
    except RuntimeError:
        return info
    xk = x
    for j in range(n):
        try:
            xn = np.asarray(fine(x0=xk, p=p)["xf"]).ravel()
        except RuntimeError:
            xn = None
        if xn is None or not np.all(np.isfinite(xn)):
            # the state that grows fastest over the last good piece is the culprit
            k, agent, label, rate = _fastest_state(f, xk, p, lay)
            info.update({"time": float(t_start + j * h), "agent": agent, "state": label,
                         "index": k, "value": float(xk[k]),
                         "reason": info["reason"] + f"; last finite state at t = {t_start + j * h:.6g} s, "
                         f"fastest-growing state {label} of agent {agent} (|dx/dt| = {rate:.3g})"})
            return info
        d = check(np.array([t_start + (j + 1) * h]), xn[:, None])
        if d is not None:
            d["reason"] += "; " + info["reason"]
            d["solver_stats"] = info["solver_stats"]
            return d
        xk = xn
    return info
