"""The SIL with every option at once against the engine: the at-sea acoustic scenario.

The scenario is examples/at_sea_acoustic.toml (thrust and rate limits with anti-windup, a
constant + Gauss–Markov + tidal current, a 16-component JONSWAP sea, 10 Hz navigation noise,
1 s int16 broadcasts of every agent *and of the leader* over a 0.5 s, 20 %-lossy link with
the propagating hold) with its clamps lowered below what the orbit needs (the example's are
above it, so on the converged orbit they never act), a switching topology and random link
outages on top: every option the engine composes. 4 s from the converged formation, the
compiled firmware (ctypes) against the engine's continuous run (:func:`continuous_reference`,
rtol 1e-10) with the same seeded sea, noise and link events.

**Agreement.** The SIL is a sampled-data implementation: its difference from the continuous
run is first order in h (a delivery is seen up to h late, the firmware holds τ and
extrapolates its neighbours over a step). Measured max |Δη| 20.3 mm at h = 10 ms, 10.8 mm at
5 ms (ratio 0.53); the first-order extrapolation 2 η_5ms − η_10ms is within 2.1 mm of the
engine (the O(h²) rest and the odd int16 quantum that flips between the two runs).

**Every option is simulated, and visibly.** Each option, turned off, moves the trajectory by
more than the agreement tolerates: a SIL that ignored it would converge to the run without
it and fail the check (the comment above the effect tests). The sea and the link options are
the SIL's own (plants, navigation output, bus): the same firmware without the option runs
and ends 0.011 m (navigation noise) to 2.7 m (the propagating hold) from the SIL with it.
The clamps and the anti-windup are compiled into the firmware itself; for them the engine
without the option ends 0.12 to 0.21 m from the engine with it.
"""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from formlearn_sym.export.build import build_shared
from formlearn_sym.export.codegen import generate
from formlearn_sym.learning.knowledge import load_knowledge
from formlearn_sym.export.sil import (FirmwareLibrary, continuous_reference, on_orbit_initial,
                                      run_sil_comms)
from formlearn_sym.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
WEIGHTS = REPO / "generated" / "weights.npz"
T = 4.0
GRID = np.arange(0.0, T + 1e-9, 0.1)
#: On top of examples/at_sea_acoustic.toml: clamps that act on the orbit (sway and yaw below
#: the orbit's need, rates below what the noise and the waves ask), a topology that drops
#: 4 -> 5 from 1.2 s to 2.4 s, and random outages of every link. (With rate limits twice
#: these the sampled loop is not yet in its first-order regime at 10 and 5 ms: from 2.7 s on
#: agent 3's surge command falls faster than its thrusters follow and both SIL runs end
#: 0.17 m from the continuous one; 10 mm at 2.5 ms, 2.3 mm at 1 ms: docs/at_sea.md.)
EVERY = {
    "actuators.tau_max": [20.0, 100.0, 12.0],
    "actuators.rate_max": [40.0, 150.0, 15.0],
    "comms.topology": [{"start": 0.0, "edges": [[0, 1], [1, 2], [1, 3], [3, 4], [4, 5], [2, 5]]},
                       {"start": 1.2, "edges": [[0, 1], [1, 2], [1, 3], [3, 4], [2, 5]]}],
    "comms.topology_cycle": 2.4,
    "comms.outages.mean_up": 4.0,
    "comms.outages.mean_down": 1.0,
}
#: Bound on the extrapolated SIL's difference from the engine (m, rad); measured 2.1e-3.
B_EX = 4e-3
#: The options the SIL itself carries (plants, navigation output, bus), each turned off.
SIL_OPTIONS = {
    "current": {"current.velocity": [0.0, 0.0], "current.gm_sigma": [0.0, 0.0],
                "current.sin_amplitude": [[0.0, 0.0]]},
    "waves": {"waves.gain": [0.0, 0.0, 0.0]},
    "navigation": {"navigation.sigma_eta": [0.0, 0.0, 0.0], "navigation.sigma_nu": [0.0, 0.0, 0.0]},
    "delay": {"comms.delay": 0.0},
    "loss": {"comms.loss": {"p": 0.0}},
    "int16": {"comms.format": "float64"},
    "propagating_hold": {"comms.hold": "zoh"},
    "sampled_leader": {"comms.leader_period": 0.0},
    "switching_topology": {"comms.topology": [], "comms.topology_cycle": 0.0},
    "outages": {"comms.outages.mean_up": 0.0, "comms.outages.mean_down": 0.0},
}
#: The options compiled into the firmware, each turned off in the engine (the limits by
#: numbers, so the engine's library is the same).
FIRMWARE_OPTIONS = {
    "thrust_limits": {"actuators.tau_max": [1e6, 1e6, 1e6]},
    "rate_limits": {"actuators.rate_max": [1e9, 1e9, 1e9]},
    "anti_windup": {"actuators.anti_windup": False},
}

pytestmark = [pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available"),
              pytest.mark.slow]  # 4 s of the 7,926-state network and SIL runs: ~2-4 min


def _load(updates: dict):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the current's lattice-orbit warning
        base = load_scenario(REPO / "examples" / "at_sea_acoustic.toml")
        return base.with_updates({**EVERY, **updates})


def _diff(a, b) -> float:
    """max |Δη| of two trajectories on the 0.1 s grid (SIL results or arrays)."""
    pick = (lambda r: r.eta[::int(round(0.1 / r.h))] if hasattr(r, "eta") else r)
    return float(np.abs(pick(a) - pick(b)).max())


@pytest.fixture(scope="module")
def every():
    return _load({})


@pytest.fixture(scope="module")
def initial(every):
    return on_orbit_initial(every, load_knowledge(WEIGHTS, every))


@pytest.fixture(scope="module")
def lib(tmp_path_factory, every):
    out = tmp_path_factory.mktemp("generated_every")
    generate(every, out, source={"file": "examples/at_sea_acoustic.toml"})
    return FirmwareLibrary(build_shared(out, ["fl_firmware"]), "double")


@pytest.fixture(scope="module")
def runs(every, lib, initial):
    """The engine's run and the SIL at 10 and 5 ms; ``d_ex``: max |Δη| of the first-order
    extrapolation 2 η_5ms − η_10ms from the engine."""
    ref = continuous_reference(every, GRID, "learning", initial=initial)
    r10 = run_sil_comms(every, lib, 0.01, T, "learning", initial=initial)
    r5 = run_sil_comms(every, lib, 0.005, T, "learning", initial=initial)
    d_ex = _diff(2.0 * r5.eta[::20] - r10.eta[::10], ref["eta"])
    return {"ref": ref, "r10": r10, "r5": r5, "d_ex": d_ex}


def test_every_option_at_once_tracks_the_engine(every, runs):
    ref, r10, r5, d_ex = runs["ref"], runs["r10"], runs["r5"], runs["d_ex"]
    d10, d5 = _diff(r10, ref["eta"]), _diff(r5, ref["eta"])
    print(f"every option: max |d eta| {d10:.3g} at 10 ms, {d5:.3g} at 5 ms, "
          f"extrapolated {d_ex:.3g}")
    assert d5 < 0.65 * d10, (d10, d5)  # first order (measured ratio 0.53)
    assert d10 < 0.04, d10              # measured 0.020
    assert d_ex < B_EX, d_ex            # measured 0.0021
    # the options act: the clamps bind, the commands outrun the thrusters' rate
    lim = np.array(every.thrust_limits())
    assert np.all(np.abs(r10.tau) <= lim[None] + 1e-9)
    assert (np.abs(r10.tau) >= lim[None] - 1e-9).mean() > 0.02
    rate = np.abs(np.diff(r10.tau, axis=0)) / r10.h
    assert (rate > np.array(every.actuators.rate_max)).mean() > 0.05
    # the same link events as the engine's run: 1 s broadcasts of 5 agents and the leader,
    # some lost, some in an outage
    eng = ref["result"].stats["comms"]
    for key in ("deliveries", "lost", "outage", "dropped_stale"):
        assert r10.info[key] == r5.info[key] == eng[key], key
    assert r10.info["packets_sent"] == eng["sends"] == 6 * 4
    assert eng["lost"] > 0 and eng["outage"] > 0
    assert r10.info["bytes_sent"] == 24 * 104 and r10.info["format"] == "int16"


# A SIL that ignored an option would run the scenario without it: its extrapolation would
# land within about d_ex of the engine *without* the option, so at least effect − d_ex from
# the engine with it; the agreement (d_ex < B_EX) then fails whenever effect > B_EX + d_ex.


@pytest.mark.parametrize("option", list(SIL_OPTIONS))
def test_each_sil_option_moves_the_run_beyond_the_error(option, lib, initial, runs):
    without = run_sil_comms(_load(SIL_OPTIONS[option]), lib, 0.01, T, "learning", initial=initial)
    effect = _diff(without, runs["r10"])
    print(f"{option}: the SIL without it ends {effect:.3g} away")
    # measured 0.011 (navigation) to 2.7 (propagating hold) against 0.0061
    assert effect > B_EX + runs["d_ex"], effect


@pytest.mark.parametrize("option", list(FIRMWARE_OPTIONS))
def test_each_firmware_option_moves_the_engine_beyond_the_error(option, initial, runs):
    without = continuous_reference(_load(FIRMWARE_OPTIONS[option]), GRID, "learning",
                                   initial=initial)
    effect = _diff(without["eta"], runs["ref"]["eta"])
    print(f"{option}: the engine without it ends {effect:.3g} away")
    # measured 0.12 (thrust limits) to 0.21 (anti-windup) against 0.0061
    assert effect > B_EX + runs["d_ex"], effect
