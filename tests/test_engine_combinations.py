"""One engine: every option composes, on the low-rank loop and on CVODES, and agrees.

The options: thrust limits, rate limits with anti-windup, an ocean current (constant,
Gauss–Markov and a sinusoid), waves (a JONSWAP sea of 16 components), navigation noise at
10 Hz, a non-ideal link with a zero-order hold (1 s broadcasts, 0.5 s delay, 20 % loss,
int16), one with the propagating hold, a sampled leader, a switching topology. Every pair
(the two holds exclude each other) and all of them at once run on ``lowrank`` and on
``bdf``; the two integrators must agree within the bound :func:`agreement_bound` derives
from their tolerances.

**The bound.** Each integrator keeps its local error per step below its tolerance in the
weighted norm |e_k| ≤ atol + rtol |x_k|. Over a run of n steps the global error is at most
the sum of the local errors, each propagated to the end by the closed loop's growth over
the remaining time, ≤ e^{λT} with λ = 1 1/s (above the fastest growth of the lower layer on
the reference orbit, +0.2 1/s on ``scaled``; the observers decay at β1 = 5 1/s). So

    |η_lowrank − η_bdf| ≤ (n_lowrank + n_bdf) e^{λT} (atol + rtol max|η|),

with n the accepted steps each integrator reports. At rtol = 1e-9 over 2 s this is about
5e-5 m; the measured disagreement is ~1e-6 m. An option composed wrongly in one integrator
(a missing time input, a held input read at the wrong edge, a delivery applied late) moves
the trajectory by millimetres to metres within the first second: far outside the bound.

A single option on reproduces the engine of the project before the options composed (its
CVODES path of that option) bit for bit; see ``test_one_option_equals_the_single_option_path``.
"""

from __future__ import annotations

import itertools
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from formlearn_sym.network.assembly import build_network
from formlearn_sym.scenario import load_preset
from formlearn_sym.solver.compile import compiler_available

needs_cc = pytest.mark.skipif(not compiler_available(), reason="no C compiler")

CONVERGED = {"leader.estimates0": "converged"}
#: The options, as scenario updates (the link options start from converged estimates: from
#: zero, the first delivery is a jump of the held estimate by |χ0(0)|, docs/comms.md).
OPTIONS = {
    "thrust": {"actuators.tau_max": [20.0, 60.0, 8.0]},
    "rate_aw": {"actuators.tau_max": [20.0, 60.0, 8.0], "actuators.rate_max": [40.0, 80.0, 10.0],
                "actuators.anti_windup": True},
    "current": {"current.velocity": [0.1, 0.05], "current.gm_sigma": [0.02, 0.02],
                "current.gm_correlation_s": 20.0, "current.sin_amplitude": [[0.03, 0.01]],
                "current.sin_period_s": [40.0]},
    "waves": {"waves.spectrum": "jonswap", "waves.Hs": 0.5, "waves.Tp": 6.0,
              "waves.gain": [20.0, 20.0, 2.0], "waves.n_components": 16},
    "nav": {"navigation.rate_hz": 10.0, "navigation.sigma_eta": [0.01, 0.01, 0.002],
            "navigation.sigma_nu": [0.005, 0.005, 0.001]},
    "zoh": {**CONVERGED, "comms.periods": 0.5, "comms.delay": 0.25, "comms.loss": {"p": 0.2},
            "comms.format": "int16"},
    "propagate": {**CONVERGED, "comms.periods": 0.5, "comms.delay": 0.2, "comms.hold": "propagate"},
    "leader": {**CONVERGED, "comms.leader_period": 0.4},
    "switching": {"comms.topology": [
        {"start": 0.0, "edges": [[0, 1], [1, 2], [1, 3], [3, 4], [4, 5], [2, 5]]},
        {"start": 0.7, "edges": [[0, 1], [1, 2], [1, 3], [3, 4], [2, 5]]}],
        "comms.topology_cycle": 1.4},
}
#: Pairs that cannot both be on (a link has one hold).
EXCLUSIVE = {frozenset(("zoh", "propagate"))}
PAIRS = [p for p in itertools.combinations(OPTIONS, 2) if frozenset(p) not in EXCLUSIVE]
ALL = tuple(k for k in OPTIONS if k != "zoh")
#: the run: short (the bound grows with e^{λT}), tight (the bound is proportional to rtol)
T, RTOL, ATOL, GROWTH = 2.0, 1e-9, 1e-11, 1.0
W_BAR = 0.05 * np.random.default_rng(42).normal(size=(5, 512, 3))


def scenario(names, method: str, **solver):
    upd = {}
    for n in names:
        upd.update(OPTIONS[n])
    so = {"solver.method": method, "solver.compile": False, "solver.rtol": RTOL,
          "solver.atol": ATOL, **{f"solver.{k}": v for k, v in solver.items()}}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # e.g. the lattice-orbit warning of a current
        return load_preset("scaled").with_updates({**upd, **so})


def agreement_bound(a, b) -> float:
    """The module docstring's bound on |η_a − η_b| (m) for the runs a and b."""
    n = a.stats["nsteps"] + b.stats["nsteps"]
    scale = float(np.abs(np.concatenate([a.eta, b.eta])).max())
    return n * math.exp(GROWTH * T) * (ATOL + RTOL * scale)


def both(names, mode: str = "experience"):
    runs = {}
    for method in ("lowrank", "bdf"):
        net = build_network(scenario(names, method), mode)
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # no fallback off the fast path
            runs[method] = _run(net, mode)
    return runs["lowrank"], runs["bdf"]


def _run(net, mode):
    from formlearn_sym.solver.engine import simulate

    r = simulate(net, T, weights=W_BAR if mode == "experience" else None)
    assert r.ok, r.diagnosis
    return r


def check_agreement(names, mode="experience"):
    lr, bdf = both(names, mode)
    assert lr.stats["method"] == "lowrank" and bdf.stats["method"] == "bdf"
    np.testing.assert_array_equal(lr.time, bdf.time)  # one output grid
    d = float(np.abs(lr.eta - bdf.eta).max())
    bound = agreement_bound(lr, bdf)
    assert d <= bound, f"{names}: max |eta_lowrank - eta_bdf| = {d:.3g} m > bound {bound:.3g} m"
    # the observers are smooth and exactly integrated by both: the same bound holds on χ̂
    assert float(np.abs(lr.chi_hat - bdf.chi_hat).max()) <= bound
    return d, bound


@needs_cc
@pytest.mark.slow  # the 7,926-state learning network on CVODES at rtol 1e-9 (~1.5 min)
def test_all_options_at_once_agree_in_learning_mode():
    d, bound = check_agreement(ALL, mode="learning")
    assert d > 0  # two integrators, not one path twice


@needs_cc
@pytest.mark.slow  # the learning-mode case runs by default; this one is ~12 s (CI runs -m slow)
def test_all_options_at_once_agree_in_experience_mode():
    check_agreement(ALL)


@needs_cc
@pytest.mark.parametrize("pair", [("nav", "zoh"), ("current", "rate_aw")], ids="+".join)
def test_a_pair_agrees(pair):
    check_agreement(pair)


@needs_cc
@pytest.mark.slow  # 35 structures, each compiled once for the low-rank loop (~15 min)
@pytest.mark.parametrize("pair", PAIRS, ids="+".join)
def test_every_pair_agrees(pair):
    check_agreement(pair)


# ----------------------------------------------------------------------------- one option

REFERENCE = Path(__file__).parent / "data" / "single_options.npz"
REF_OPTIONS = {
    # what the engine of the project before the options composed ran for each option
    # (tests/data/make_single_options.py: CVODES BDF on the virtual machine, 3 s); the
    # waves entry is this tree's since the wave sum took its quadrature form (the script
    # says by how much the old form's run differs)
    "ideal": {}, "thrust": OPTIONS["thrust"], "rate_aw": OPTIONS["rate_aw"],
    "waves": OPTIONS["waves"], "nav": OPTIONS["nav"],
    "zoh": {**CONVERGED, "comms.periods": 1.0, "comms.delay": 0.5, "comms.loss": {"p": 0.2},
            "comms.format": "int16"},
    "propagate": {**CONVERGED, "comms.periods": 1.0, "comms.delay": 0.3, "comms.hold": "propagate"},
    "leader": {**CONVERGED, "comms.periods": 1.0, "comms.leader_period": 0.5},
}


@pytest.mark.parametrize("name", sorted(REF_OPTIONS))
def test_one_option_equals_the_single_option_path(name):
    from formlearn_sym.solver.engine import simulate

    ref = np.load(REFERENCE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = load_preset("scaled").with_updates({**REF_OPTIONS[name], "solver.method": "bdf",
                                                 "solver.compile": False})
    r = simulate(build_network(sc, "experience"), 3.0, weights=W_BAR)
    # the same graph, the same segments, the same CVODES calls: the same bits
    np.testing.assert_array_equal(r.eta, ref[f"{name}/eta"])
    np.testing.assert_array_equal(r.chi_hat, ref[f"{name}/chi_hat"])
    np.testing.assert_array_equal(r.final_state[: ref[f"{name}/final"].size], ref[f"{name}/final"])
