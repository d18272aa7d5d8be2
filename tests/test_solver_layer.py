"""The solver layer around simulate(): output grid, memory limits, recorder, integrator
registry, stop signals."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from timing import HANG_S, cpu_clock

from formlearn_sym.solver import integrators
from formlearn_sym.errors import ScenarioError
from formlearn_sym.network.layout import StateLayout
from formlearn_sym.network.assembly import build_network
from formlearn_sym.solver.recorder import Recorder
from formlearn_sym.solver.resources import (DEFAULT_MAX_MEMORY_GB, ChunkPlan, ResourceLimitError,
                                     estimate_resources)
from formlearn_sym.solver.engine import simulate

ROOT = Path(__file__).resolve().parents[1]


def _solver(scaled, **kw):
    return dataclasses.replace(scaled.solver, **kw)


def _times(plan):
    return np.concatenate([[0.0]] + [t0 + g for t0, _, g in plan.chunks()])


# ----------------------------------------------------------------------- output grid


def test_default_run_keeps_the_grid_of_equal_chunks(scaled):
    # 1000 s in 20 s chunks of 200 samples: exactly the times k·20 + 20·j/200
    plan = ChunkPlan.of(1000.0, _solver(scaled))
    assert (plan.n_chunks, plan.chunk, plan.grid.size, plan.last_grid) == (50, 20.0, 200, None)
    want = np.concatenate([[0.0]] + [k * 20.0 + 20.0 * np.arange(1, 201) / 200 for k in range(50)])
    np.testing.assert_array_equal(_times(plan), want)


@pytest.mark.parametrize("duration, chunks, n, last", [
    (50.0, [20.0, 20.0, 10.0], 501, 50.0),   # 50/3 s chunks would give 0.0998 s spacing
    (30.0, [15.0, 15.0], 301, 30.0),          # equal chunks hold 150 samples each: kept
    (5.05, [5.05], 52, 5.05),                 # the end is one more sample after 5.0
])
def test_samples_fall_on_multiples_of_output_dt(scaled, duration, chunks, n, last):
    plan = ChunkPlan.of(duration, _solver(scaled))
    assert [round(L, 12) for _, L, _ in plan.chunks()] == chunks
    t = _times(plan)
    assert t.size == plan.n_samples == n
    assert t[-1] == last
    on_grid = t[:-1] if duration == 5.05 else t
    # every sample is j·0.1 up to the round-off of adding chunk starts (1e-12 s)
    np.testing.assert_allclose(on_grid, 0.1 * np.arange(on_grid.size), rtol=0, atol=1e-12)


def test_simulated_samples_are_on_the_grid(scaled):
    # 5 s in 2 s chunks: the old equal split (3 × 1.667 s) put samples at 0.0999 s spacing
    net = build_network(scaled, "oracle")
    r = simulate(net, 5.0, settings=_solver(scaled, chunk_s=2.0, compile=False))
    assert r.ok and r.stats["n_chunks"] == 3
    np.testing.assert_allclose(r.time, 0.1 * np.arange(51), rtol=0, atol=1e-12)
    assert np.any(np.abs(r.time - 1.0) < 1e-12)


# ------------------------------------------------------------------- resource limits


def test_estimate_of_the_default_run(scaled):
    est = estimate_resources(scaled, 1000.0)
    N, nw, n = 5, 5 * 512 * 3, 5 * 512 * 3 + 5 * 48 + 6  # 7,926 states
    assert (est.n_states, est.samples_per_chunk, est.n_samples) == (n, 200, 10001)
    # per chunk: X and |X| (8 B each), the envelope mask (1 B), six 3×N outputs
    assert est.buffer_bytes == 200 * (8 * (2 * n + 18 * N) + n)
    # 10,001 samples × (time + χ0 + 34 floats per agent), kept twice while joined
    assert est.signal_bytes == 2 * 8 * 10001 * (7 + 34 * N)
    P = int(np.floor(1000.0 / scaled.leader.period + 1e-9))
    assert est.n_periods == P == 15
    assert est.period_bytes == 8 * nw * (2 * P + 3)
    assert est.total_gb < 0.1 < DEFAULT_MAX_MEMORY_GB


@pytest.mark.parametrize("change, path", [
    ({"output_dt": 1e-6, "min_step": 1e-12}, "solver.output_dt"),  # 2e7 samples per chunk
    ({}, "duration"),                                               # with duration 1e9 s
])
def test_runs_beyond_the_memory_limit_are_refused_at_once(scaled, change, path):
    net = build_network(scaled, "learning")
    duration = 1e9 if not change else 100.0
    clock = cpu_clock()
    with pytest.raises(ResourceLimitError) as exc:
        simulate(net, duration, settings=_solver(scaled, **change))
    # a hang guard, not a speed target: allocating 2e7 samples or building would take minutes
    assert clock.elapsed() < 60.0  # CPU seconds
    assert isinstance(exc.value, ScenarioError)  # exit code 2 like any bad input
    assert exc.value.path == path
    msg = str(exc.value)
    assert "GB" in msg and "limit of 8 GB" in msg and "max_memory_gb" in msg and "\n" not in msg


def test_memory_limit_is_overridable(scaled, monkeypatch):
    net = build_network(scaled, "oracle")
    so = _solver(scaled, compile=False)
    with pytest.raises(ResourceLimitError):
        simulate(net, 0.5, settings=so, max_memory_gb=1e-6)
    monkeypatch.setenv("FORMLEARN_MAX_MEMORY_GB", "1e-6")
    with pytest.raises(ResourceLimitError):
        simulate(net, 0.5, settings=so)
    assert simulate(net, 0.5, settings=so, max_memory_gb=1.0).ok  # the argument wins


# -------------------------------------------------------------------------- recorder


def _fake_network(period=1.0):
    lay = StateLayout(1, 2)
    sc = SimpleNamespace(n_agents=1, lattice=SimpleNamespace(size=2),
                         leader=SimpleNamespace(A0=np.eye(6), period=period))
    return SimpleNamespace(scenario=sc, layout=lay, links=None)  # ideal links


def test_period_means_are_streamed_and_exact():
    # weights w(t) = t·v are linear, so the mean over [k, k+1] is (k + 1/2)·v exactly
    net = _fake_network()
    lay = net.layout
    v = np.arange(1.0, lay.n_weights + 1)
    rec = Recorder(net, 10.0, window=(2.5, 7.5))
    outs = lambda m: {k: np.zeros((3, m)) for k in ("tau", "z1", "z2", "WS", "F", "eta_ref")}

    def states(ts):
        X = np.zeros((lay.size, ts.size), order="F")
        X[: lay.n_weights] = v[:, None] * ts[None, :]
        return X

    rec.record(np.array([0.0]), states(np.array([0.0])), outs(1))
    most_open = 0
    for k in range(7):  # chunks of 10/7 s: period ends fall inside chunks
        ts = 10.0 / 7 * (k + np.arange(1, 14) / 13)
        rec.record(ts, states(ts), outs(ts.size))
        most_open = max(most_open, len(rec._open))
    assert most_open <= 2  # a period's accumulator lives only while it is being sampled
    cat = rec.arrays(window_complete=True)
    pm = cat["period_mean_weights"]
    assert pm.shape == (10, 1, 2, 3)
    for k in range(10):
        np.testing.assert_allclose(pm[k, 0].T.ravel(), (k + 0.5) * v, rtol=1e-13)
    np.testing.assert_allclose(cat["window_mean_weights"][0].T.ravel(), 5.0 * v, rtol=1e-13)


# --------------------------------------------------------------- integrator registry


class _Euler:
    """A method obeying the registry contract: explicit Euler, 1 ms steps."""

    def __init__(self, network, backend, grid, settings):
        self.f, self.grid = backend.rhs, np.asarray(grid)
        self._stats = {}

    def __call__(self, *, x0, p):
        x, t, out, n = np.array(x0, float), 0.0, [], 0
        for tg in self.grid:
            while t < tg - 1e-12:
                h = min(1e-3, tg - t)
                x = x + h * np.asarray(self.f(x, p)).ravel()
                t, n = t + h, n + 1
            out.append(x.copy())
        self._stats = {"nsteps": n, "nfevals": n}
        return {"xf": np.asfortranarray(np.array(out).T)}

    def stats(self):
        return dict(self._stats)


def test_a_registered_method_plugs_in(scaled, monkeypatch):
    monkeypatch.setitem(integrators._REGISTRY, "euler_test", _Euler)
    assert "euler_test" in integrators.integrator_methods()
    net = build_network(scaled, "oracle")
    so = _solver(scaled, compile=False)
    e = simulate(net, 0.3, settings=dataclasses.replace(so, method="euler_test"))
    ref = simulate(net, 0.3, settings=so)
    assert e.ok and e.stats["nsteps"] == 300 and e.stats["nlinsetups"] == 0
    np.testing.assert_array_equal(e.time, ref.time)
    # Euler at 1 ms against BDF at rtol 1e-6 over 0.3 s: first order, error ~1e-3 m
    assert np.max(np.abs(e.eta - ref.eta)) < 1e-2


def test_an_unknown_method_names_the_registered_ones(scaled):
    net = build_network(scaled, "oracle")
    with pytest.raises(ValueError, match=r"'adams', 'bdf'"):
        simulate(net, 0.2, settings=_solver(scaled, compile=False, method="rk99"))


# ------------------------------------------------------------------------ signals


_CHILD = """
    import dataclasses, json, signal, sys
    import numpy as np
    from formlearn_sym.scenario import load_preset
    from formlearn_sym.network.assembly import build_network
    from formlearn_sym.solver.engine import simulate
    from formlearn_sym.solver.recorder import SIGNALS
    sc = load_preset("scaled")
    net = build_network(sc, "experience")
    so = dataclasses.replace(sc.solver, compile=False, method="adams", chunk_s=0.5)
    W = np.zeros((sc.n_agents, sc.lattice.size, 3))
    simulate(net, 0.1, weights=W, settings=so)  # builds the integrators: the run starts at once
    print("ready", flush=True)
    r = simulate(net, 4000.0, weights=W, settings=so)
    lengths = {len(getattr(r, k)) for k in ("time", *SIGNALS, "chi_hat", "chi0")}
    print(json.dumps({"status": r.status, "signal": r.diagnosis.get("signal"),
                      "reason": r.diagnosis["reason"], "t_end": float(r.time[-1]),
                      "lengths": sorted(lengths),
                      "restored": [signal.getsignal(s) in (signal.SIG_DFL, signal.default_int_handler)
                                   for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)]}))
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_every_stop_signal_keeps_the_samples(sig):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent(_CHILD)], cwd=str(ROOT),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(1.5)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=HANG_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr  # the run returned; the process was not killed
    out = json.loads(stdout)
    assert out["status"] == "interrupted"
    assert out["signal"] == int(sig)
    assert signal.Signals(sig).name in out["reason"]
    assert 0.0 < out["t_end"] < 4000.0
    assert len(out["lengths"]) == 1  # every signal has the same samples
    assert out["restored"] == [True, True, True]


def test_handlers_only_in_the_main_thread_and_restored(scaled):
    net = build_network(scaled, "oracle")
    so = _solver(scaled, compile=False)
    before = [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)]
    res = {}
    t = threading.Thread(target=lambda: res.setdefault("r", simulate(net, 0.2, settings=so)))
    t.start()
    t.join()
    assert res["r"].ok
    assert simulate(net, 0.2, settings=so).ok
    assert [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)] == before


def test_stop_signals_nest_and_restore():
    from formlearn_sym.interrupts import SignalInterrupt, StopSignals

    if signal.getsignal(signal.SIGTERM) != signal.SIG_DFL:
        pytest.skip("SIGTERM is not at its default disposition here")
    with StopSignals(defer=False) as outer:
        with StopSignals() as inner:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)  # the handler runs between bytecodes of the main thread
            assert inner.received == signal.SIGTERM and inner.name == "SIGTERM"
        assert signal.getsignal(signal.SIGTERM) == outer._handler
        with pytest.raises(SignalInterrupt) as exc:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
        assert exc.value.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


# ------------------------------------------------------------- route of the layers


def test_newton_differentiates_the_networks_blocks_without_rebuilding_them(scaled, monkeypatch):
    import casadi as ca

    from formlearn_sym import network as network_mod
    from formlearn_sym.solver.newton import NewtonJacobian

    net = build_network(scaled, "learning")

    def forbidden(*a, **k):
        raise AssertionError("the graph was built a second time")

    from formlearn_sym.solver import newton as newton_mod

    for mod in (network_mod, newton_mod):  # wherever a name for the graph builders exists
        monkeypatch.setattr(mod, "observer_graph", forbidden, raising=False)
        monkeypatch.setattr(mod, "lower_graph", forbidden, raising=False)
    nj = NewtonJacobian(net)
    x = net.initial_state()
    J = ca.DM(nj.function()(x, net.params()))
    assert J.sparsity() == nj.sparsity


def test_simulate_leaves_the_network_as_built(scaled):
    net = build_network(scaled, "oracle")
    before = dict(net.__dict__)
    assert simulate(net, 0.2, settings=_solver(scaled, compile=False)).ok
    assert net.__dict__.keys() == before.keys()  # no private solver keys written into it
    assert all(net.__dict__[k] is v for k, v in before.items())


def test_backends_die_with_their_network(scaled):
    import gc

    from formlearn_sym.solver import backend

    net = build_network(scaled, "oracle")
    simulate(net, 0.2, settings=_solver(scaled, compile=False))
    key = id(net)
    assert key in backend._BACKENDS
    del net
    gc.collect()
    assert key not in backend._BACKENDS  # the backend holds no reference to its network


def test_a_callers_interrupt_keeps_its_signal_number(scaled):
    # a caller (the CLI) whose SIGTERM handler raises its own KeyboardInterrupt subclass
    # carrying ``signum``: the run still ends "interrupted", naming SIGTERM
    class CallerInterrupt(KeyboardInterrupt):
        def __init__(self, signum):
            super().__init__(signum)
            self.signum = signum

    def raise_it(signum, frame):
        raise CallerInterrupt(signum)

    net = build_network(scaled, "oracle")
    so = _solver(scaled, compile=False, method="adams", chunk_s=0.5)
    simulate(net, 0.5, settings=so)  # integrators built: the run below starts at once
    old = signal.signal(signal.SIGTERM, raise_it)
    # 2 s: well after the (cached) integrators are found even on a loaded machine (a signal
    # during creation interrupts at once, by design), long before the ~17 s run ends
    timer = threading.Timer(2.0, os.kill, (os.getpid(), signal.SIGTERM))
    try:
        timer.start()
        r = simulate(net, 10000.0, settings=so)  # ~1.7 ms per simulated second: never ends first
    finally:
        timer.cancel()
        signal.signal(signal.SIGTERM, old)
    assert r.status == "interrupted"
    assert r.diagnosis["signal"] == signal.SIGTERM and "SIGTERM" in r.diagnosis["reason"]
    assert 0.0 < r.time[-1] < 10000.0 and r.eta.shape[0] == r.time.size == r.tau.shape[0]


@pytest.mark.parametrize("m", [1, 15, 16, 17, 200])  # around and across the 16-sample block
def test_blocked_weight_norms_equal_numpy_norm_bitwise(m):
    from formlearn_sym.solver.recorder import _weight_norms

    rng = np.random.default_rng(m)
    N, nn = 3, 64
    # rows of (N, 3, nn) weights; per-sample scales over 7 decades
    W = rng.normal(size=(m, N * 3 * nn)) * 10.0 ** rng.uniform(-5, 2, size=(m, 1))
    got = _weight_norms(W, N, nn)
    np.testing.assert_array_equal(got, np.linalg.norm(W.reshape(m, N, 3, nn), axis=3))
    # hand check of one entry: agent 1, output 2 of the first sample
    assert got[0, 1, 2] == pytest.approx(np.sqrt(np.sum(W[0, (3 + 2) * nn:(3 + 3) * nn] ** 2)),
                                         rel=1e-15)


def test_one_blas_thread_is_local_restored_and_keeps_the_bits():
    from formlearn_sym.solver.recorder import _blas_local_setters, one_blas_thread

    rng = np.random.default_rng(0)
    X = np.asfortranarray(rng.normal(size=(2000, 200)))
    c = rng.random(200)
    a = X[:1900] @ c
    setter = (_blas_local_setters() or [None])[0]  # NumPy's; SciPy's is set the same way
    before = None
    if setter is not None:
        before = setter(3)  # this thread's setting before (setting 3 meanwhile)
    with one_blas_thread():
        b = X[:1900] @ c
        if setter is not None:
            inside = setter(7)  # what the context set, for this thread
            setter(inside)
            assert inside == 1
    np.testing.assert_array_equal(a, b)  # OpenBLAS splits gemv by rows: the same sums
    if setter is not None:
        assert setter(before) == 3  # the context restored what it found


def test_lowrank_gets_the_plain_backend_without_a_newton_matrix(scaled):
    from formlearn_sym.solver.backend import rhs_backend

    net = build_network(scaled, "learning")
    b = rhs_backend(net, _solver(scaled, method="lowrank"))
    assert b.kind == "plain" and b.rhs is net.rhs
    assert "observer" not in vars(b.jacobian)  # the Newton pieces are not composed
    assert rhs_backend(net, _solver(scaled, method="lowrank", compile=False)) is b
    # the diagnosis evaluates it: x_dot at the initial state, hand-checkable on the leader
    x = net.initial_state()
    xd = np.asarray(b.rhs(x, net.params())).ravel()
    lay = net.layout
    np.testing.assert_allclose(xd[lay.leader], np.asarray(scaled.leader.A0, float) @ x[lay.leader],
                               rtol=1e-15, atol=1e-15)
