"""Issue 18: the experience controller (27) within 1.25x of the adaptive one (16), every agent.

A full run of the `scaled_reuse` preset (marked slow)::

    python -m pytest -q -m slow tests/test_learning_target.py -s
"""

import dataclasses

import numpy as np
import pytest

from formlearn_sym.run.pipeline import run_pipeline
from formlearn_sym.scenario import load_preset

pytestmark = pytest.mark.slow


def test_scaled_reuse_experience_within_1_25_of_learning(tmp_path):
    """(27)/(16) tracking RMS over the last two periods ≤ 1.25 for every agent.

    Run with the lowrank integrator (about 6 s of learning instead of about a minute with
    BDF; docs/speed.md); docs/learning_study.md section G measured ratios 0.99-1.10 with
    lowrank (1.01-1.12 with BDF), and W̄ᵀS vs F 0.39-0.74 % per axis. The W̄ᵀS bound (1 %) and
    the absolute experience bound (10 mm, `scaled` reaches 16 mm on agent 3) keep the
    ratio from being met by a learning run that is merely as bad as the experience run.
    """
    sc = load_preset("scaled_reuse")
    sc = dataclasses.replace(sc, solver=dataclasses.replace(sc.solver, method="lowrank"))
    s = run_pipeline(sc, tmp_path, progress=False, figures=False, baseline=False,
                     log=lambda *a: None).summary
    assert s["status"] == "ok"
    approx = np.asarray(s["learning"]["approx_rel_rms"])
    ratio = np.asarray(s["experience"]["ratio_to_learning"])
    for i, (r, a) in enumerate(zip(ratio, approx), start=1):
        print(f"agent {i}: (27)/(16) {r:.3f}; W̄ᵀS vs F per axis (surge, sway, yaw) "
              + ", ".join(f"{100 * x:.2f} %" for x in a))
    assert approx.shape == (5, 3) and np.all(approx <= 0.01), approx
    assert ratio.shape == (5,) and np.all(ratio <= 1.25), ratio
    assert np.all(np.asarray(s["experience"]["tracking_rms"]) <= 0.010)
