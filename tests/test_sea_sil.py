"""SIL at sea: the clamped firmware steps, fed the held noisy navigation output, drive the
plants in the same current and waves as the CVODES network (issue 15).

The firmware reads η + n_η, ν + n_ν from the network's own noise realisation, held at
``navigation.rate_hz`` = 10 Hz (a new sample every 10 or 20 steps at h = 10 or 5 ms, so
the edges are firmware steps); the SIL plants integrate plant (1) in the current with the
wave force, the same seeded realisations as the network. The continuous reference is the
network integrated hold period by hold period. As in tests/test_export_sil.py the
difference is the sampled-data error, first order in h.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from formlearn_sym.export.build import build_shared
from formlearn_sym.export.codegen import generate
from formlearn_sym.learning.knowledge import load_knowledge
from formlearn_sym.export.sil import FirmwareLibrary, continuous_reference, on_orbit_initial, run_sil

from test_export_sil import TAU_MAX, WEIGHTS, _max_diff

T = 10.0
SEA = {"actuators.tau_max": TAU_MAX, "current.velocity": [0.1, -0.05],
       "current.sin_amplitude": [[0.05, 0.02]], "current.sin_period_s": [40.0],
       "waves.amplitude": [[5.0, 10.0, 1.0]], "waves.frequency": [0.8],
       "navigation.sigma_eta": [0.01, 0.01, 0.002], "navigation.sigma_nu": [0.005, 0.005, 0.001],
       "navigation.seed": 3}

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")


@pytest.fixture(scope="module")
def at_sea(scaled):
    return scaled.with_updates(SEA)


@pytest.fixture(scope="module")
def lib_sea(tmp_path_factory, at_sea):
    out = tmp_path_factory.mktemp("generated_sea")
    generate(at_sea, out, source={"preset": "scaled"})
    return FirmwareLibrary(build_shared(out, ["fl_firmware"]), "double")


@pytest.mark.slow  # two SIL runs and two noisy continuous references (1,000 hold edges): ~30-60 s
def test_sil_at_sea_tracks_continuous(scaled, at_sea, lib_sea):
    W_bar = load_knowledge(WEIGHTS, scaled)
    init = on_orbit_initial(at_sea, W_bar)
    ref = continuous_reference(at_sea, np.arange(0.0, T + 1e-9, 0.1), "learning", initial=init)
    r10 = run_sil(at_sea, lib_sea, 0.01, T, "learning", initial=init)
    lim = np.array(TAU_MAX)
    assert np.all(np.abs(r10.tau) <= lim + 1e-12)
    assert np.isclose(np.abs(r10.tau), lim, rtol=0, atol=1e-9)[:, :, 1].mean() > 0.1  # sway clamps
    d10 = _max_diff(r10, ref)
    d5 = _max_diff(run_sil(at_sea, lib_sea, 0.005, T, "learning", initial=init), ref)
    print(f"max |d eta| at sea: {d10:.3g} m at 10 ms, {d5:.3g} m at 5 ms")
    assert d5 < 0.65 * d10, (d10, d5)   # first order in h, as without the sea
    assert d10 < 0.01, d10
    # the noise matters: the same SIL without it ends elsewhere by more than the SIL error
    quiet = at_sea.with_updates({"navigation.sigma_eta": [0.0, 0.0, 0.0],
                                 "navigation.sigma_nu": [0.0, 0.0, 0.0]})
    ref_quiet = continuous_reference(quiet, np.arange(0.0, T + 1e-9, 0.1), "learning", initial=init)
    assert np.abs(ref_quiet["eta"] - ref["eta"]).max() > 3 * d10
