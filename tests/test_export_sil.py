"""Software-in-the-loop: the compiled firmware steps of the five agents drive the
CasADi/CVODES plants, coupled only by their broadcast messages.

Comparisons with the continuous closed loop (network ODE, CVODES at rtol 1e-10) start
from a state on the converged formation (:func:`on_orbit_initial`): from the scenario's
own initial state the first second is a violent transient (zero observers, |z1| ≈ 18 m,
yaw rates of tens of rad/s in the continuous run) that a 100 Hz loop cannot follow
sample for sample, so there the two runs are compared by their tracking afterwards.
Short horizons (10 s) keep the file fast; the sampled-data difference is O(h)
(measured max |Δη| over 10 s, scaled preset, placeholder W̄: learning 1.4e-2 m at
h = 10 ms and 7.8e-3 m at 5 ms; experience 7.9e-2 and 3.8e-2 m, agent 4 largest, the
others 0.6–2 mm; see docs/export.md).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from formlearn_sym.export.build import build_shared
from formlearn_sym.export.codegen import generate
from formlearn_sym.learning.knowledge import load_knowledge
from formlearn_sym.export.sil import (
    FirmwareLibrary,
    continuous_reference,
    on_orbit_initial,
    run_sil,
)

REPO = Path(__file__).resolve().parents[1]
WEIGHTS = REPO / "generated" / "weights.npz"
T = 10.0

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")


@pytest.fixture(scope="module")
def W_bar(scaled):
    return load_knowledge(WEIGHTS, scaled)


@pytest.fixture(scope="module")
def gen_dir(tmp_path_factory, scaled):
    """A fresh generation for the current preset with the committed weights."""
    out = tmp_path_factory.mktemp("generated")
    generate(scaled, out, weights=WEIGHTS, source={"preset": "scaled"})
    return out


@pytest.fixture(scope="module")
def lib(gen_dir):
    return FirmwareLibrary(build_shared(gen_dir, ["fl_firmware"]), "double")


@pytest.fixture(scope="module")
def lib32(gen_dir):
    return FirmwareLibrary(build_shared(gen_dir, ["fl_firmware_f32"]), "single")


def _max_diff(sil, ref, dt=0.1):
    stride = int(round(dt / sil.h))
    return float(np.abs(sil.eta[::stride] - ref["eta"]).max())


# the experience case (~11 s) is slow: CI runs -m slow
@pytest.mark.parametrize("mode", ["learning", pytest.param("experience", marks=pytest.mark.slow)])
def test_sil_tracks_continuous_and_converges_in_h(scaled, W_bar, lib, mode):
    init = on_orbit_initial(scaled, W_bar if mode == "learning" else None)
    ref = continuous_reference(scaled, np.arange(0.0, T + 1e-9, 0.1), mode, W_bar=W_bar,
                               initial=init)
    d10 = _max_diff(run_sil(scaled, lib, 0.01, T, mode, initial=init), ref)
    d5 = _max_diff(run_sil(scaled, lib, 0.005, T, mode, initial=init), ref)
    # first order: halving h halves the difference (measured ratios 0.49 / 0.47)
    assert d5 < 0.65 * d10, (d10, d5)
    # at 10 ms the formation follows the continuous run to millimetres on a 20 m orbit
    # (measured with the committed weights 0.96 mm learning, 2.8 mm experience; ~10x margin)
    assert d10 < (0.01 if mode == "learning" else 0.03), d10


def test_messages_are_the_only_coupling(scaled, lib):
    """Perturb one agent: exactly the agents the perturbation reaches through messages change.

    Digraph 0→1, 1→2, 1→3, 3→4, 4→5, 2→5. Each agent has its own firmware state, plant
    and integrator. A different *observer* state of agent 3 travels in its messages to
    4 and 5 (and nobody else); a different *pose* of agent 3 changes agent 3 alone, and
    no message at all: no plant state crosses the network (Remark 5).
    """
    base = run_sil(scaled, lib, 0.01, 2.0)
    eta3 = np.asarray(scaled.agents[2].eta0) + np.array([0.3, -0.2, 0.05])
    chi3 = np.array([0.5, -0.5, 0.1, 0.0, 0.2, 0.0])
    for initial, changed, msgs_changed in (({3: {"chi_hat": chi3}}, {3, 4, 5}, {3, 4, 5}),
                                          ({3: {"eta": eta3}}, {3}, set())):
        pert = run_sil(scaled, lib, 0.01, 2.0, initial=initial)
        for n, a in enumerate(scaled.agents):
            assert np.array_equal(pert.eta[:, n], base.eta[:, n]) == (a.id not in changed), a.id
            assert np.array_equal(pert.messages[:, n], base.messages[:, n]) == \
                (a.id not in msgs_changed), a.id


def test_sil_from_scenario_start_converges(scaled, lib):
    """Through the real start-up transient at 100 Hz the formation still forms
    (measured max |z1_xy| over 28-30 s: 0.10 m; the continuous run is alike)."""
    r = run_sil(scaled, lib, 0.01, 30.0)
    assert np.all(np.isfinite(r.eta))
    last = np.linalg.norm(r.z1[-200:, :, :2], axis=2)  # the last 2 s
    assert last.max() < 0.5, last.max(axis=0)


def test_single_precision_against_double(scaled, W_bar, lib, lib32):
    """The float firmware in the same loop: η within 1e-3 m of the double one (measured
    1.5e-5 m over 20 s); the plant stays double, measurements are rounded to float."""
    init = on_orbit_initial(scaled, W_bar)
    r64 = run_sil(scaled, lib, 0.01, T, "learning", initial=init)
    r32 = run_sil(scaled, lib32, 0.01, T, "learning", initial=init)
    assert np.abs(r32.eta - r64.eta).max() < 1e-3


#: Thrust limits below the orbit's need in sway and yaw (the reference needs up to
#: 135-163 N and 15-21 N m, check's reference thrust), so the clamp acts on the orbit.
TAU_MAX = [20.0, 100.0, 12.0]


@pytest.fixture(scope="module")
def saturated(scaled):
    return scaled.with_updates({"actuators.tau_max": TAU_MAX})


@pytest.fixture(scope="module")
def lib_saturated(tmp_path_factory, saturated):
    out = tmp_path_factory.mktemp("generated_saturated")
    generate(saturated, out, source={"preset": "scaled"})
    text = (out / "fl_firmware.c").read_text()
    assert "fmin(" in text and "fmax(" in text  # the clamp is in the C step
    return FirmwareLibrary(build_shared(out, ["fl_firmware"]), "double")


@pytest.mark.slow  # two SIL resolutions (~30 s); CI runs -m slow
def test_sil_with_thrust_limits_tracks_continuous(saturated, W_bar, lib_saturated):
    """The clamped firmware step against the clamped CVODES network: the same tolerance
    logic as the unsaturated SIL (first order in h, millimetres at 10 ms). Measured: sway
    clamped 35-52 % and yaw 22-35 % of the samples; max |Δη| 2.9 mm at 10 ms, 1.4 mm at
    5 ms (ratio 0.49)."""
    init = on_orbit_initial(saturated, W_bar)
    ref = continuous_reference(saturated, np.arange(0.0, T + 1e-9, 0.1), "learning",
                               initial=init)
    r10 = run_sil(saturated, lib_saturated, 0.01, T, "learning", initial=init)
    lim = np.array(TAU_MAX)
    assert np.all(np.abs(r10.tau) <= lim + 1e-12)
    at_limit = np.isclose(np.abs(r10.tau), lim, rtol=0, atol=1e-9)
    assert at_limit[:, :, 1].mean() > 0.1  # sway is clamped during a good part of the run
    d10 = _max_diff(r10, ref)
    d5 = _max_diff(run_sil(saturated, lib_saturated, 0.005, T, "learning", initial=init), ref)
    assert d5 < 0.65 * d10, (d10, d5)
    assert d10 < 0.01, d10
