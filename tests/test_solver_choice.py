"""``solver.method = "auto"`` (formlearn_sym.solver.choice): lowrank wherever a compiler exists.

The shipped ``scaled*`` presets use it; a user who adds a sea option or a non-ideal
``[comms]`` to them stays on the fast path (one engine carries every option), and every run
records the method it actually used.
"""

import math
import warnings

import numpy as np
import pytest

from formlearn_sym.solver import compile as flc
from formlearn_sym.network.assembly import build_network
from formlearn_sym.scenario import load_preset
from formlearn_sym.solver.engine import simulate
from formlearn_sym.solver.choice import resolve_method, resolve_settings

needs_cc = pytest.mark.skipif(not flc.compiler_available(), reason="no C compiler")

#: Options that once took lowrank off the fast path (CVODES only until one engine carried them).
OPTIONS = [
    ({"current.velocity": [0.1, 0.0]}, "[current]"),
    ({"waves.amplitude": [[1.0, 1.0, 0.5]], "waves.frequency": [0.8]}, "[waves]"),
    ({"navigation.sigma_eta": [0.01, 0.01, 0.0]}, "[navigation]"),
    ({"actuators.rate_max": [50.0, 50.0, 20.0]}, "actuators.rate_max"),
    ({"actuators.tau_max": [40.0, 40.0, 10.0], "actuators.anti_windup": True},
     "actuators.anti_windup"),
    ({"comms.periods": 1.0}, "non-ideal [comms]"),
]


@pytest.fixture(scope="module")
def scaled_auto():
    return load_preset("scaled")


@pytest.mark.parametrize("preset, method", [("scaled", "auto"), ("scaled_reuse", "auto"),
                                            ("scaled_original", "auto"), ("paper", "bdf")])
def test_shipped_presets(preset, method):
    # paper diverges at t = 0.011 s: it keeps the CVODES diagnosis it was measured with
    assert load_preset(preset).solver.method == method


@needs_cc
def test_auto_is_lowrank_on_the_plain_preset(scaled_auto):
    assert resolve_method(scaled_auto) == "lowrank"
    assert resolve_settings(scaled_auto).method == "lowrank"


@needs_cc
@pytest.mark.parametrize("updates, words", OPTIONS)
def test_auto_is_lowrank_with_every_option(scaled_auto, updates, words):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # e.g. the lattice-orbit warning of a current
        sc = scaled_auto.with_updates(updates)
    assert resolve_method(sc) == "lowrank", words
    so = resolve_settings(sc)
    assert so.method == "lowrank" and (so.rtol, so.atol) == (sc.solver.rtol, sc.solver.atol)


@pytest.mark.parametrize("updates, words", OPTIONS[:1] + OPTIONS[-1:])
def test_explicit_lowrank_takes_every_option(scaled_auto, updates, words):
    sc = scaled_auto.with_updates({**updates, "solver.method": "lowrank"})  # no refusal
    assert sc.solver.method == "lowrank", words


@pytest.mark.parametrize("updates, used", [({}, "adams"),  # the VM's faster method
                                           ({"current.velocity": [0.1, 0.0]}, "bdf")])
def test_auto_without_a_compiler(scaled_auto, monkeypatch, updates, used):
    monkeypatch.setattr(flc, "compiler_available", lambda cc=None: False)
    assert resolve_method(scaled_auto.with_updates(updates)) == used


def test_auto_with_a_replacement_rhs_is_bdf(scaled_auto):
    assert resolve_method(scaled_auto, rhs=object()) == "bdf"


@pytest.mark.parametrize("method", ["bdf", "adams", "lowrank"])
def test_named_methods_stand_for_themselves(scaled_auto, method):
    so = scaled_auto.with_updates({"solver.method": method}).solver
    assert resolve_method(scaled_auto, so) == method
    assert resolve_settings(scaled_auto, so) is so


@needs_cc
@pytest.mark.parametrize("updates, used", [({}, "lowrank"),
                                           ({"current.velocity": [0.1, 0.0]}, "lowrank"),
                                           ({"comms.periods": 1.0, "leader.estimates0": "converged"},
                                            "lowrank")])
def test_simulate_records_the_method_used(scaled_auto, updates, used):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = scaled_auto.with_updates(updates)
    res = simulate(build_network(sc, "learning"), 0.5)
    assert res.ok
    assert res.stats["method"] == used and res.stats["method_requested"] == "auto"
    assert math.isfinite(res.eta[-1].sum())


@needs_cc
def test_auto_run_is_the_lowrank_run(scaled_auto):
    """auto on the preset is the lowrank method, not an approximation of it: same bits."""
    net = build_network(scaled_auto, "learning")
    a = simulate(net, 0.5)
    b = simulate(net, 0.5, settings=resolve_settings(scaled_auto).__class__(
        **{**scaled_auto.solver.__dict__, "method": "lowrank"}))
    np.testing.assert_array_equal(a.final_state, b.final_state)
    assert "method_requested" not in b.stats


@pytest.mark.parametrize("stats, shown", [({"method": "lowrank", "method_requested": "auto"},
                                           ["lowrank", "auto"]),
                                          ({"method": "bdf"}, ["bdf"])])
def test_report_names_the_method_used(stats, shown):
    import re

    from formlearn_sym.results.report import render_run_report

    phase = {"status": "ok", "duration_s": 10.0, "wall_s": 1.0, "tracking_rms": [0.01],
             "solver": stats}
    html = render_run_report({"scenario": "s", "status": "ok", "agents": [1], "axes": ["u", "v", "r"],
                              "learning": phase, "wall_s": {"learning": 1.0}}, [], None)
    for word in shown:
        assert re.search(rf"<td>{word}</td>", html), word


@pytest.mark.parametrize("method, used, compiled_warning", [("auto", "bdf", True),
                                                            ("lowrank", "adams", False)])
def test_a_failing_compiler_falls_back_to_cvodes(scaled_auto, monkeypatch, tmp_path, method, used,
                                                 compiled_warning):
    """A compiler on the PATH that fails (here `false`) must not stop a run: auto takes BDF
    (whose own compilation then fails too and runs on the VM), lowrank Adams on the VM."""
    monkeypatch.setenv("FORMLEARN_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")
    sc = scaled_auto.with_updates({"solver.method": method})
    with pytest.warns(RuntimeWarning, match="did not build") as rec:
        res = simulate(build_network(sc, "oracle"), 0.2)
    assert res.ok and res.stats["method"] == used
    assert any("compiling the network failed" in str(w.message) for w in rec) == compiled_warning


def test_a_hand_made_integrator_resolves_auto(scaled_auto):
    """The low-level path (a backend's integrator with the scenario's settings) resolves
    ``auto`` as simulate() does: here lowrank in a current, the same steps as an explicit one."""
    from formlearn_sym.solver.backend import rhs_backend

    sc = scaled_auto.with_updates({"current.velocity": [0.1, 0.0], "solver.compile": False})
    net = build_network(sc)
    grid = np.array([0.05])
    x0, p = net.initial_state(), net.params()
    runs = []
    for method in ("auto", "lowrank"):
        so = sc.with_updates({"solver.method": method}).solver
        integ = rhs_backend(net, so).integrator(net, grid, so)
        runs.append((np.asarray(integ(x0=x0, p=p)["xf"]), integ.stats()["nsteps"]))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])  # the same method: the same bits
    assert runs[0][1] == runs[1][1] > 0
