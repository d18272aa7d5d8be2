"""Bounded work and memory: the events of a run counted before it starts, every number that
scales a run bounded, no traceback from absurd magnitudes (issue 24, items 5-8, 10-12).

Each 2 s run of the report ran for minutes or exhausted memory (``navigation.rate_hz =
1e5``, ``comms.tdma.slot = 1e-9``, ``comms.outages`` at 1e-9 s, ``waves.n_components =
1e9``, ``comms.periods = 1e-9``), ``formlearn check`` hung on the outages, ``waves.Hs =
1e308`` and ``comms.periods = 1e308`` ended in tracebacks (exit 4), and the memory message
blamed ``solver.output_dt`` whatever the cause.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formlearn_sym.comms.link import LinkModel
from formlearn_sym.comms.schedule import EventSchedule
from formlearn_sym.comms.setup import comms_setup
from formlearn_sym.comms.topology import Mode, connectivity_report, union_graph
from formlearn_sym.errors import ExitCode, ScenarioError
from formlearn_sym.solver.resources import ResourceLimitError, check_resources, estimate_resources
from formlearn_sym.upper.graph import Digraph
from timing import HANG_S, cpu_clock, deadline

# what issue 24 added is imported where it is used, so that each test fails on the code
# before it for its own reason (a hang, a traceback, a wrong answer), not at collection

REPO = Path(__file__).resolve().parents[1]
BASE = """preset = "scaled"
[solver]
method = "adams"
compile = false
[phases]
window_periods = 0.01
"""
SHORT = ["--duration", "2", "--experience-duration", "2", "--no-figures", "--no-progress"]


def _cli(*argv, cwd, env=None, cpu_s=60):
    """``formlearn *argv`` in a child process; it must answer within ``cpu_s`` CPU seconds
    (a refusal takes well under one; the wall clock only guards against a hang)."""
    clock = cpu_clock()
    try:
        r = subprocess.run([sys.executable, "-m", "formlearn_sym.cli", *argv], cwd=cwd,
                           capture_output=True, text=True, timeout=HANG_S,
                           env={**os.environ, **(env or {})})
    except subprocess.TimeoutExpired:
        pytest.fail(f"formlearn {' '.join(argv[:1])} did not answer within {HANG_S:.0f} s")
    cpu = clock.elapsed()
    assert cpu < cpu_s, f"formlearn {' '.join(argv[:1])} took {cpu:.1f} CPU s (limit {cpu_s} s)"
    return r


# ----------------------------------------------------------------------------- the counts


@pytest.mark.parametrize("t0, t1, first, period", [
    (0.0, 2.0, 0.0, 0.1), (0.0, 2.0, 0.05, 0.1), (0.0, 1.0, 0.0, 0.3), (0.5, 7.3, 0.2, 0.7),
    (0.0, 2.0, 3.0, 1.0), (0.0, 10.0, 0.0, 1.0 / 3.0), (0.0, 1000.0, 0.0, 0.001)])
def test_count_in_matches_the_broadcast_times(t0, t1, first, period):
    from formlearn_sym.solver.event_estimate import count_in

    lm = LinkModel(periods=period, offsets=first)
    assert count_in(t0, t1, first, period) == lm.broadcast_times(1, 1, t0, t1).size


def test_count_in_is_inf_not_an_error_for_absurd_ratios():
    from formlearn_sym.solver.event_estimate import count_in

    assert count_in(0.0, 1e308, 0.0, 1e-300) == math.inf
    assert count_in(0.0, 2.0, 0.0, 5e-324) == math.inf
    assert count_in(0.0, 2.0, 1e308, 1.0) == 0.0


@pytest.mark.parametrize("comms", [
    {"periods": 0.5},
    {"periods": [0.5, 0.7, 1.0, 1.3, 2.0], "offsets": [0.0, 0.1, 0.2, 0.3, 0.4]},
    {"periods": 1.0, "leader_period": 0.25},
    {"tdma": {"slot": 0.2, "order": [0, 1, 2, 3, 4, 5]}, "leader_period": 1.0},
    {"tdma": {"slot": 0.1, "offset": 0.05}},
])
def test_the_estimate_equals_the_schedule(scaled, comms):
    from formlearn_sym.solver.event_estimate import estimate_events

    sc = scaled.with_updates({f"comms.{k}": v for k, v in comms.items()})
    T = 13.0
    est = estimate_events(sc, T)
    setup = comms_setup(sc)
    lm, N = setup.link_model, sc.n_agents
    sends = sum(lm.broadcast_times(j, N, 0.0, T).size for j in lm.senders(N))
    events = EventSchedule(lm, setup.topology, T, setup.outages).all()
    assert est.sends == sends
    assert est.packets == len(events)  # constant topology, no delay: every packet listed
    assert est.switches == est.hold_edges == est.outage_transitions == 0


def test_switches_and_outages_are_counted(scaled):
    from formlearn_sym.solver.event_estimate import estimate_events

    sc = scaled.with_updates({
        "comms.periods": 1.0, "comms.topology_cycle": 20.0,
        "comms.topology": [{"start": 0.0, "edges": [[0, 1], [1, 2], [1, 3]]},
                           {"start": 10.0, "edges": [[0, 1], [3, 4], [4, 5], [2, 5]]}],
        "comms.outages": {"mean_up": 2.0, "mean_down": 1.0}})
    T = 3000.0
    est = estimate_events(sc, T)
    setup = comms_setup(sc)
    assert est.switches == len(setup.topology.modes(0.0, T)) - 1 == 299
    sched = EventSchedule(setup.link_model, setup.topology, T, setup.outages)
    sched.effective_modes()
    # realised transitions of the random outages against the expectation 2T/(up+down)+1
    # per link: a renewal count, its relative spread about 1/sqrt(2000) = 2 %
    streams = [s for s in _streams(sched, T)]
    realised = sum(2 * len(s.down) for s in streams)
    assert abs(realised - est.outage_transitions) < 0.1 * est.outage_transitions


def _streams(sched, T):
    from formlearn_sym.comms.schedule import _LinkStream

    for j, i in sched.links:
        s = _LinkStream(sched.model.seed, j, i)
        sched._advance_outages(s, T)
        yield s


def test_navigation_hold_edges_are_the_edges_of_the_run(scaled):
    from formlearn_sym.network.assembly import build_network
    from formlearn_sym.solver.event_estimate import estimate_events

    sc = scaled.with_updates({"navigation.rate_hz": 50.0, "navigation.sigma_eta": [0.01, 0.01, 0.0],
                              "solver.method": "adams", "solver.compile": False})
    net = build_network(sc, "experience")
    T = 7.3
    # the engine ends a segment at every change of a held input: the edges k/50 in (0, T)
    edges = net.inputs.changes(0.0, T)
    edges = edges[edges < T]
    assert estimate_events(sc, T).hold_edges == 364 == edges.size
    # the edges are k/50 to round-off of the sum k * (1/50)
    np.testing.assert_allclose(edges, np.arange(1, 365) / 50.0, rtol=0, atol=1e-12)


def test_the_estimate_costs_nothing_whatever_the_counts(scaled):
    from formlearn_sym.solver.event_estimate import estimate_events

    sc = scaled.with_updates({"comms.periods": 0.001, "comms.outages.mean_up": 0.001,
                              "comms.outages.mean_down": 0.001})
    clock = cpu_clock()
    est = estimate_events(sc, 1e12)
    # enumerating 1e15 events would never finish: the guard only catches that, not slowness
    assert clock.elapsed() < 60.0 and est.total > 1e15


# ----------------------------------------------------------------------------- refusals


def test_a_phase_beyond_the_event_limit_is_refused_naming_field_and_count(scaled):
    from formlearn_sym.solver.event_estimate import (MAX_EVENTS_PER_PHASE, EventLimitError, check_events,
                                      estimate_events)

    sc = scaled.with_updates({"navigation.rate_hz": 1000.0, "navigation.sigma_eta": [0.01, 0.01, 0.0]})
    check_events(estimate_events(sc, 1000.0))  # 1e6 edges: within the limit
    with pytest.raises(EventLimitError) as exc:
        check_events(estimate_events(sc, 3000.0), phase="learning phase")
    assert isinstance(exc.value, ScenarioError) and exc.value.path == "navigation.rate_hz"
    msg = str(exc.value)
    assert "3e+06 hold edges" in msg and f"{MAX_EVENTS_PER_PHASE:,}" in msg and "learning phase" in msg


def _scenario(tmp_path: Path, extra: str, name: str = "s.toml") -> str:
    (tmp_path / name).write_text(BASE + extra)
    return name


ISSUE_CASES = {
    "navigation-rate-1e5": ("[navigation]\nrate_hz = 1e5\nsigma_eta = [0.01, 0.01, 0]\n",
                            "navigation.rate_hz"),
    "tdma-slot-1e-9": ("[comms.tdma]\nslot = 1e-9\n", "comms.tdma.slot"),
    "outages-1e-9": ("[comms]\nperiods = 1.0\n[comms.outages]\nmean_up = 1e-9\nmean_down = 1e-9\n",
                     "comms.outages.mean_up"),
    "periods-1e-9": ("[comms]\nperiods = 1e-9\n", "comms.periods"),
    "leader-period-1e-9": ("[comms]\nperiods = 1.0\nleader_period = 1e-9\n", "comms.leader_period"),
    "topology-cycle-1e-9": ("[comms]\nperiods = 1.0\ntopology_cycle = 1e-9\n[[comms.topology]]\n"
                            "start = 0\nedges = [[0, 1], [1, 2], [1, 3], [3, 4], [2, 5]]\n",
                            "comms.topology_cycle"),
    "tick-1e-320": ("[comms]\nperiods = 1.0\njitter = 0.1\ntick = 1e-320\n", "comms.tick"),
    "waves-n-components-1e9": ('[waves]\nspectrum = "jonswap"\nHs = 1.0\nTp = 10.0\n'
                               'gain = [1.0, 1.0, 0.1]\nn_components = 1000000000\n',
                               "waves.n_components"),
    "waves-amplitudes-20000": ("[waves]\namplitude = [" + ", ".join(["[1.0, 1.0, 0.1]"] * 20000)
                               + "]\nfrequency = [" + ", ".join(["0.5"] * 20000) + "]\n",
                               "waves.amplitude"),
    "current-samples-1e-3": ("[current]\ngm_sigma = [0.1, 0.1]\ngm_sample_s = 1e-3\n",
                             "current.gm_sample_s"),
}


@pytest.mark.parametrize("command", ["run", "check"])
@pytest.mark.parametrize("case", list(ISSUE_CASES), ids=list(ISSUE_CASES))
def test_unbounded_inputs_are_refused_in_seconds(tmp_path, case, command):
    extra, field = ISSUE_CASES[case]
    name = _scenario(tmp_path, extra)
    argv = ["run", "--scenario", name, "--out", "R", *SHORT] if command == "run" else \
        ["check", "--scenario", name]
    r = _cli(*argv, cwd=tmp_path, cpu_s=90)
    assert r.returncode == ExitCode.BAD_INPUT, r.stderr
    assert field in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert "output_dt" not in r.stderr, r.stderr  # the field that is the cause is named
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "R").exists()


@pytest.mark.parametrize("extra, argv, field, count", [
    ("[navigation]\nrate_hz = 1000\nsigma_eta = [0.01, 0.01, 0]\n",
     ["--duration", "3000", "--experience-duration", "2"], "navigation.rate_hz", "3e+06 hold edges"),
    ("[comms]\nperiods = 0.001\n", [], "comms.periods", "5e+06 broadcasts"),
    ("[comms]\nperiods = 0.1\njitter = 0.05\n", ["--duration", "50", "--experience-duration", "2"],
     "comms.tick", "segment integrators built"),
])
def test_runs_beyond_the_event_limits_are_refused_before_anything_is_written(tmp_path, extra, argv,
                                                                            field, count):
    name = _scenario(tmp_path, extra)
    (tmp_path / "R").mkdir()
    (tmp_path / "R" / "notes.txt").write_text("mine")
    # without --duration the scenario's own 1000 s learning phase
    r = _cli("run", "--scenario", name, "--out", "R", "--no-figures", "--no-progress",
             *argv, cwd=tmp_path, cpu_s=90)
    assert r.returncode == ExitCode.BAD_INPUT, r.stderr
    assert r.stderr.startswith(f"formlearn run: error: invalid scenario: {field}: "), r.stderr
    assert count in r.stderr, r.stderr
    assert sorted(p.name for p in (tmp_path / "R").iterdir()) == ["notes.txt"]


def test_check_of_outages_at_the_smallest_mean_time_is_bounded(tmp_path):
    """1000 s at mean_up = mean_down = 1 ms: 10^7 outage modes; the check covers the first
    ones and says so, in seconds (the code before issue 24 never finished)."""
    name = _scenario(tmp_path, "[comms]\nperiods = 1.0\n[comms.outages]\nmean_up = 0.001\n"
                               "mean_down = 0.001\n")
    r = _cli("check", "--scenario", name, "--json", cwd=tmp_path, cpu_s=120)
    assert r.returncode in (ExitCode.OK, ExitCode.FAILS), r.stderr
    rep = json.loads(r.stdout)
    assert any("joint connectivity is checked over the first" in c for c in rep["comms"]["caveats"])
    assert rep["comms"]["connectivity"]["n_modes"] <= 25_000


# each case is a full check of the thrust at sea (7-12 s): slow (CI runs -m slow)
@pytest.mark.parametrize("sea", [
    pytest.param('[current]\nsin_amplitude = [[0.1, 0.1]]\nsin_period_s = [1e-300]\n',
                 marks=pytest.mark.slow, id="current-period-1e-300"),
    pytest.param('[waves]\nspectrum = "jonswap"\nHs = 1.0\nTp = 10.0\ngain = [1.0, 1.0, 0.1]\n'
                 'omega_range = [1e-300, 1e308]\n', marks=pytest.mark.slow, id="waves-band-1e308"),
])
def test_the_thrust_check_at_sea_is_bounded(tmp_path, sea):
    """The thrust at sea is sampled 16 times per period of the fastest component: bounded
    (the first part of the phase, its span in the note), not 10^304 samples or a traceback."""
    from formlearn_sym.check.lower_layer import MAX_SEA_SAMPLES

    name = _scenario(tmp_path, sea)
    r = _cli("check", "--scenario", name, "--json", cwd=tmp_path, cpu_s=180)
    assert r.returncode in (ExitCode.OK, ExitCode.FAILS), r.stderr
    notes = [w for w in json.loads(r.stdout)["warnings"] if w["condition"] == "thrust.sea"]
    assert notes and f"at {MAX_SEA_SAMPLES} samples" in notes[0]["message"]


def test_check_with_a_delay_of_many_periods_is_refused(scaled):
    from formlearn_sym.check.run import run_check

    sc = scaled.with_updates({"comms.periods": 0.001, "comms.delay": 1000.0})
    with deadline(30), pytest.raises(ScenarioError) as exc:
        run_check(sc)
    assert exc.value.path == "comms.delay" and "1e+06 broadcast periods" in exc.value.rule


# ----------------------------------------------------------------------------- no tracebacks


@pytest.mark.parametrize("waves, field", [
    ("Hs = 1e308\nTp = 10.0\ngain = [1.0, 1.0, 0.1]", "waves.Hs"),
    ("Hs = 1.0\nTp = 1e-300\ngain = [1.0, 1.0, 0.1]", "waves.Tp"),
    ("Hs = 1e150\nTp = 10.0\ngain = [1e300, 1.0, 0.1]", "waves.gain"),
])
@pytest.mark.parametrize("command", ["run", "check"])
def test_absurd_sea_states_exit_2_naming_the_field(tmp_path, waves, field, command):
    name = _scenario(tmp_path, f'[waves]\nspectrum = "pierson-moskowitz"\n{waves}\n')
    argv = ["run", "--scenario", name, "--out", "R", *SHORT] if command == "run" else \
        ["check", "--scenario", name]
    r = _cli(*argv, cwd=tmp_path)
    assert r.returncode == ExitCode.BAD_INPUT, r.stderr
    assert field in r.stderr and "internal error" not in r.stderr, r.stderr


def test_check_with_a_period_of_1e308_is_a_clean_failure(tmp_path):
    name = _scenario(tmp_path, "[comms]\nperiods = 1e308\n")
    r = _cli("check", "--scenario", name, "--json", cwd=tmp_path, cpu_s=120)
    assert r.returncode == ExitCode.FAILS, r.stderr
    assert "internal error" not in r.stderr and "Traceback" not in r.stderr
    rep = json.loads(r.stdout)
    assert [f["condition"] for f in rep["failures"]] == ["comms.sampled_observer"]
    assert rep["comms"]["sampled"]["spectral_radius"] is None  # inf, written as null


def test_a_correlation_time_far_beyond_the_sample_spacing_is_a_constant(scaled):
    """exp(−Δt/T_c) rounds to 1: the noise is its first sample held (was a ValueError)."""
    from formlearn_sym.scenario.sea import NavigationNoise
    from formlearn_sym.sea.navigation import noise_table

    nav = NavigationNoise(sigma_eta=(0.1, 0.1, 0.0), bandwidth_hz=1e-300)
    tab = noise_table(nav, [1, 2], 2.0)
    np.testing.assert_array_equal(tab.values, np.broadcast_to(tab.values[:1], tab.values.shape))
    assert np.all(np.isfinite(tab.values)) and np.any(tab.values)


# ----------------------------------------------------------------------------- memory


@pytest.mark.parametrize("value", ["nan", "-1", "0", "8GB", "inf", "1e999", "  "])
def test_the_memory_limit_variable_is_checked(tmp_path, value):
    name = _scenario(tmp_path, "")
    r = _cli("run", "--scenario", name, "--out", "R", *SHORT, cwd=tmp_path,
                env={"FORMLEARN_MAX_MEMORY_GB": value})
    if not value.strip():  # unset in effect: the default limit
        assert r.returncode == 0, r.stderr
        return
    assert r.returncode == ExitCode.BAD_INPUT, r.stderr
    assert r.stderr.startswith("formlearn run: error: $FORMLEARN_MAX_MEMORY_GB: "), r.stderr
    assert "output_dt" not in r.stderr and "invalid scenario" not in r.stderr
    assert not (tmp_path / "R").exists()


def test_memory_limit_argument_is_checked(monkeypatch):
    from formlearn_sym.errors import SettingError
    from formlearn_sym.solver.resources import memory_limit_gb

    monkeypatch.delenv("FORMLEARN_MAX_MEMORY_GB", raising=False)
    assert memory_limit_gb() == 8.0 and memory_limit_gb(2.5) == 2.5
    for bad in (float("nan"), -1.0, 0.0, float("inf"), "x", True):
        with pytest.raises(SettingError, match="max_memory_gb: the memory limit must be"):
            memory_limit_gb(bad)


@pytest.mark.parametrize("change, duration, field", [
    ({"navigation.rate_hz": 1000.0, "navigation.sigma_eta": [0.01, 0.01, 0.0]}, 2e5,
     "navigation.rate_hz"),
    ({"comms.periods": 0.001}, 2e5, "comms.periods"),
    # the segment integrators are CVODES': the low-rank integrator builds none
    ({"comms.periods": 1.0, "comms.jitter": 0.5, "solver.method": "bdf"}, 400.0, "comms.tick"),
    ({"solver.output_dt": 1e-6, "solver.min_step": 1e-12}, 100.0, "solver.output_dt"),
    ({}, 1e9, "duration"),
])
def test_the_memory_message_names_the_cause(scaled, change, duration, field):
    sc = scaled.with_updates(change)
    est = estimate_resources(sc, duration, sc.solver, "learning")
    with pytest.raises(ResourceLimitError) as exc:
        check_resources(est, max_memory_gb=1.0)
    assert exc.value.path == field, str(exc.value)
    msg = str(exc.value)
    if not field.startswith("solver") and field != "duration":
        assert "output_dt" not in msg.split("the largest part is")[1], msg


def test_an_out_of_memory_error_does_not_blame_output_dt(tmp_path):
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "sitecustomize.py").write_text(
        "import formlearn_sym.run.pipeline as p\n"
        "def oom(*a, **k):\n    raise MemoryError\n"
        "p.run_pipeline = oom\n")
    name = _scenario(tmp_path, "")
    r = _cli("run", "--scenario", name, "--out", "R", *SHORT, cwd=tmp_path,
                env={"PYTHONPATH": f"{shim}{os.pathsep}{REPO}"})
    assert r.returncode == ExitCode.BAD_INPUT
    assert "out of memory" in r.stderr and "output_dt" not in r.stderr
    assert "FORMLEARN_MAX_MEMORY_GB" in r.stderr


# ----------------------------------------------------------------------------- topology


def test_a_schedule_never_jointly_connected_is_refused_at_load(tmp_path, scaled):
    bad = {"comms.topology": [{"start": 0.0, "edges": [[1, 2], [1, 3]]}]}
    with pytest.raises(ScenarioError) as exc:
        scaled.with_updates(bad)
    assert exc.value.path == "comms.topology" and "never jointly connected" in exc.value.rule
    assert "[1, 2, 3, 4, 5]" in exc.value.rule
    # disconnected in every mode but connected in their union: the check's question, not the loader's
    scaled.with_updates({"comms.periods": 1.0, "comms.topology_cycle": 20.0, "comms.topology": [
        {"start": 0.0, "edges": [[0, 1], [1, 2], [1, 3]]},
        {"start": 10.0, "edges": [[0, 1], [3, 4], [4, 5], [2, 5]]}]})
    name = _scenario(tmp_path, "[[comms.topology]]\nstart = 0\nedges = [[1, 2], [1, 3]]\n")
    r = _cli("run", "--scenario", name, "--out", "R", *SHORT, cwd=tmp_path)
    assert r.returncode == ExitCode.BAD_INPUT and "comms.topology" in r.stderr, r.stderr
    assert not (tmp_path / "R").exists()


def _brute_connectivity(modes, window):
    """The joint-connectivity windows of connectivity_report, by scanning every mode."""
    t_end = modes[-1].end
    starts = [m.start for m in modes if m.start + window <= t_end + 1e-9] or [modes[0].start]
    out = []
    for s in starts:
        e = min(s + window, t_end)
        g = union_graph(m.graph for m in modes if m.end > s and m.start < e)
        out.append((s, e, g.has_spanning_tree(), tuple(g.unreachable())))
    return out


@pytest.mark.parametrize("seed", range(5))
def test_sliding_connectivity_equals_the_scan_of_every_mode(seed):
    rng = np.random.default_rng(seed)
    links = [(0, 1), (0, 2), (1, 2), (2, 3), (1, 3), (3, 4), (2, 4)]
    cuts = np.cumsum(rng.exponential(1.0, 300))
    modes = [Mode(float(a), float(b), Digraph(4, [(j, i, 1.0) for j, i in links if rng.random() < 0.4]))
             for a, b in zip(np.r_[0.0, cuts[:-1]], cuts)]
    for window in (0.5, 3.0, 20.0, 1e4):
        rep = connectivity_report(modes, window)
        assert [(w.start, w.end, w.spanning_tree, w.unreachable) for w in rep.windows] == \
            _brute_connectivity(modes, window)


def test_effective_modes_equal_the_scan_of_every_outage(scaled):
    sc = scaled.with_updates({"comms.periods": 1.0, "comms.outages.mean_up": 3.0,
                              "comms.outages.mean_down": 1.0})
    setup = comms_setup(sc)
    sched = EventSchedule(setup.link_model, setup.topology, 400.0, setup.outages)
    got = sched.effective_modes()
    down = {(j, i): s.down for (j, i), s in zip(sched.links, _streams(sched, 400.0))}
    for m in got:
        want = {(j, i) for j, i, _ in setup.topology.graph_at(m.start).edges
                if not any(a <= m.start < b for a, b in down.get((j, i), ()))}
        assert {(j, i) for j, i, _ in m.graph.edges} == want
    # and the run's own test of a link being down agrees with the intervals it draws
    from formlearn_sym.comms.schedule import _LinkStream

    ts = np.linspace(0.0, 399.0, 4001)
    for j, i in sched.links:
        stream = _LinkStream(sched.model.seed, j, i)
        got = sched._is_down(stream, j, i, ts)
        want = np.zeros(ts.size, bool)
        for a, b in stream.down:
            want |= (ts >= a) & (ts < b)
        assert want.any() and not want.all()
        np.testing.assert_array_equal(got, want)


# ----------------------------------------------------------------------------- signals


def test_a_signal_inside_casadi_wrappers_is_sent_again_not_lost(monkeypatch):
    """A stop signal handled while CasADi's Python wrappers run (CasADi calls back into them
    and clears what they raise) is delivered again shortly, to end the command outside."""
    import casadi

    import formlearn_sym.interrupts as it

    sent = []
    monkeypatch.setattr(it, "_resend", lambda signum: sent.append(signum))

    class Frame:
        f_globals = vars(casadi.casadi)

    stop = it.StopSignals(defer=False)
    stop._handler(signal.SIGTERM, Frame())  # no exception: it would be swallowed
    assert sent == [signal.SIGTERM] and stop.received == signal.SIGTERM
    with pytest.raises(it.SignalInterrupt):
        stop._handler(signal.SIGTERM, sys._getframe())  # outside CasADi: raised at once
    deferred = it.StopSignals(defer=True)
    deferred._handler(signal.SIGTERM, Frame())  # inside a simulation: only recorded
    assert deferred.received == signal.SIGTERM and sent == [signal.SIGTERM]
