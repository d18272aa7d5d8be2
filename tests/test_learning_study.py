"""Fast checks of the issue-7 study's offline analysis (studies/learning_study.py)."""
import importlib.util
from pathlib import Path

import numpy as np

from formlearn_sym.scenario import load_preset

_spec = importlib.util.spec_from_file_location(
    "learning_study", Path(__file__).resolve().parents[1] / "studies" / "learning_study.py")
ls = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ls)


def test_orbit_and_ls_limit():
    sc = load_preset("scaled_original")  # the study compares against the original widths
    T = sc.leader.period
    nu, _ = ls.orbit_nu(sc, np.arange(400) * T / 400)
    assert np.allclose(np.hypot(nu[:, 0], nu[:, 1]), 2.0, atol=1e-6)
    F = ls.true_F(sc, nu)
    r = ls.pe_analysis(sc.lattice, nu, F, 0.5, 50.0)
    assert r["ls_rel_max"] < 2e-3            # the lattice can represent F on the orbit
    assert r["ridge_rel_max"][1e-4] > r["ls_rel_max"]
    narrow = ls.lattice_with_ratio(sc.lattice, (8, 8, 8), 1.0)
    rn = ls.pe_analysis(narrow, nu, F, 0.5, 50.0)
    assert rn["lam_1pct"] > 10 * r["lam_1pct"]   # narrower Gaussians: better conditioned
