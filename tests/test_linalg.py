"""formlearn_sym.linalg: the NumPy-only matrix exponential of the scenario rules."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm as scipy_expm

from formlearn_sym.linalg import expm, expm_taylor
from formlearn_sym.scenario import load_preset


def _rotation_generator(omega: float) -> np.ndarray:
    return np.array([[0.0, -omega], [omega, 0.0]])


@pytest.mark.parametrize("scale", [0.0, 1e-3, 0.3, 1.0, 7.0, 60.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_expm_taylor_matches_scipy(scale, seed):
    A = np.random.default_rng(seed).normal(size=(6, 6)) * scale
    ref = scipy_expm(A)
    # the s squarings amplify the polynomial's round-off by about 2^s·‖A‖ ulp; 1e-11 of the
    # result's scale holds up to ‖A‖ ≈ 100 (measured: ≤ 4e-13 here)
    assert_allclose(expm_taylor(A), ref, rtol=0, atol=1e-11 * max(1.0, np.abs(ref).max()))


@pytest.mark.parametrize("omega,t", [(0.1, 1.0), (1.0, np.pi / 2), (2.0, 10.0)])
def test_expm_taylor_by_hand(omega, t):
    # e^{[[0,-ω],[ω,0]] t} is the rotation by ωt: written out, not computed by another expm
    c, s = np.cos(omega * t), np.sin(omega * t)
    assert_allclose(expm_taylor(_rotation_generator(omega) * t), [[c, -s], [s, c]],
                    rtol=0, atol=1e-13)  # a handful of ulp after ≤ 5 squarings


def test_expm_taylor_on_the_leader_step():
    # the one exponential the rules take: A0 times a 200th of the period
    A0 = np.asarray(load_preset("scaled").leader.A0, float)
    assert_allclose(expm_taylor(A0 * 0.05), expm(A0 * 0.05), rtol=0, atol=1e-14)


@pytest.mark.parametrize("bad", [np.ones((2, 3)), np.array([[np.inf]]), np.array([[np.nan, 0], [0, 1]])])
def test_expm_taylor_refuses_bad_input(bad):
    with pytest.raises(ValueError, match="expm_taylor"):
        expm_taylor(bad)


def test_package_import_leaves_scipy_out():
    # SciPy's linalg costs ~0.4 s to import; the CLI and a scenario load must not pull it in
    import subprocess
    import sys

    code = ("import sys, formlearn_sym, formlearn_sym.cli.main, formlearn_sym.export, formlearn_sym.check;"
            "from formlearn_sym.scenario import load_preset; load_preset('scaled');"
            "print(sorted(m for m in sys.modules if m.startswith('scipy')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
