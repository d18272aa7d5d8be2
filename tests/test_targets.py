"""The figures the issues name, measured by full-length runs (marked slow; CI runs them).

    python -m pytest -q -m slow
"""

import numpy as np
import pytest

from formlearn_sym.run.pipeline import run_pipeline
from formlearn_sym.scenario import load_preset

pytestmark = pytest.mark.slow


def test_scaled_learning_is_worth_reusing(tmp_path):
    """Issue 7 on the shipped `scaled`: W̄ᵀS within 5 % of F and (27) within 2× of (16).

    Measured (docs/learning_study.md, section F): 0.40–1.56 % and ratios 1.11–1.98.
    """
    s = run_pipeline(load_preset("scaled"), tmp_path, progress=False, figures=False,
                     log=lambda *a: None).summary
    assert s["status"] == "ok"
    approx = np.asarray(s["learning"]["approx_rel_rms"])
    assert approx.shape == (5, 3) and np.all(approx <= 0.05), approx
    ratio = np.asarray(s["experience"]["tracking_rms"]) / np.asarray(s["learning"]["tracking_rms"])
    assert np.all(ratio <= 2.0), ratio
    assert np.all(np.asarray(s["experience_zero"]["tracking_rms"]) > 2.0)


def test_scaled_original_matches_independent_implementation(tmp_path):
    """Issue 2: `scaled_original` (presets.md) against the independent implementation.

    Its figures (CVODES rtol 1e-8): tracking 0.017–0.024 m, W̄ᵀS vs F 6–20 %, drift
    7–14 %, experience 0.25–0.42 m, W̄ = 0 2.9–3.3 m. Ours at rtol 1e-6 measured
    0.0170–0.0238, 5.5–20 %, 7.7–13.9 %, 0.205–0.429 m, 2.91–3.32 m; the bounds are the
    independent ranges widened by ~25 % (the closed loop amplifies solver differences).
    """
    s = run_pipeline(load_preset("scaled_original"), tmp_path, progress=False, figures=False,
                     baseline=True, log=lambda *a: None).summary
    L, E, Z = s["learning"], s["experience"], s["experience_zero"]
    assert 0.013 <= min(L["tracking_rms"]) and max(L["tracking_rms"]) <= 0.030
    a = np.asarray(L["approx_rel_rms"])
    assert 0.04 <= a.min() and a.max() <= 0.25
    assert 0.05 <= min(L["weight_drift"]) and max(L["weight_drift"]) <= 0.18
    assert 0.15 <= min(E["tracking_rms"]) and max(E["tracking_rms"]) <= 0.53
    assert 2.3 <= min(Z["tracking_rms"]) and max(Z["tracking_rms"]) <= 4.1
