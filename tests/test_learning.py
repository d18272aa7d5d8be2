"""Learning (24), knowledge files, experience (27), and a short run against stored values."""

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from formlearn_sym.errors import KnowledgeError
from formlearn_sym.learning.phases import Knowledge, averaging_window, learn, reuse
from formlearn_sym.results.metrics import weight_drift
from formlearn_sym.scenario import Lattice
from formlearn_sym.solver.recorder import Window as _Window

DATA = Path(__file__).parent / "data"
sys.path.insert(0, str(DATA))


def test_window_integral_is_exact_for_piecewise_linear():
    t = np.linspace(0, 10, 41)
    X = np.vstack([2 * t + 1, t**0 * 3.0])  # linear and constant signals
    w = _Window(2.3, 7.9, 2)
    # feed in two chunks that share their boundary sample, as simulate() does
    w.add(t[:20], X[:, 0], X[:, 1:20])
    w.add(t[19:], X[:, 19], X[:, 20:])
    # mean of 2t+1 over [2.3, 7.9] is 2*5.1+1; exact for the linear interpolant
    assert_allclose(w.mean(), [2 * 5.1 + 1, 3.0], rtol=1e-14)


def test_averaging_window_is_last_periods(scaled):
    ta, tb = averaging_window(scaled)
    assert tb == scaled.phases.learning_s
    assert_allclose(tb - ta, 2 * scaled.leader.period)


def _knowledge(sc, W=None):
    W = np.random.default_rng(1).normal(size=(sc.n_agents, sc.lattice.size, 3)) if W is None else W
    return Knowledge(W, sc.lattice, (1.0, 2.0), sc.name, sc.structure_hash())


def test_knowledge_round_trip(tmp_path, scaled):
    k = _knowledge(scaled)
    k.save(tmp_path / "w.npz")
    back = Knowledge.load(tmp_path / "w.npz", scaled)
    assert_allclose(back.W_bar, k.W_bar, rtol=0)
    assert back.lattice == scaled.lattice and back.window == (1.0, 2.0)


@pytest.mark.parametrize("field,value,fragment", [
    ("nodes", (7, 8, 8), "lattice nodes"),
    ("widths", (1.8, 1.8, 0.07), "lattice widths"),
    ("upper", (3.0, 3.0, 0.2), "lattice upper"),
])
def test_knowledge_with_other_lattice_is_refused(tmp_path, scaled, field, value, fragment):
    lat = dataclasses.replace(scaled.lattice, **{field: value})
    W = np.zeros((scaled.n_agents, lat.size, 3))
    Knowledge(W, lat, (0.0, 1.0)).save(tmp_path / "w.npz")
    with pytest.raises(KnowledgeError, match=fragment):
        Knowledge.load(tmp_path / "w.npz", scaled)


def test_knowledge_with_other_agent_count_is_refused(tmp_path, scaled):
    Knowledge(np.zeros((4, 512, 3)), scaled.lattice, (0.0, 1.0)).save(tmp_path / "w.npz")
    with pytest.raises(KnowledgeError, match="4 agents"):
        Knowledge.load(tmp_path / "w.npz", scaled)


def test_not_a_knowledge_file(tmp_path, scaled):
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(KnowledgeError, match="not a knowledge file"):
        Knowledge.load(tmp_path / "x.npz", scaled)
    (tmp_path / "y.npz").write_text("garbage")
    with pytest.raises(KnowledgeError, match="cannot read"):
        Knowledge.load(tmp_path / "y.npz", scaled)


def test_short_run_matches_stored_reference():
    """20 s of the scaled preset against values stored by tests/data/make_reference.py.

    The reference was integrated at rtol 1e-10; this run uses rtol 1e-8. Measured
    differences at 1e-8: η 1.7e-4 m, ν 1.8e-4 m/s, ‖Ŵ‖ 3.6e-3 (of norms ~10–70) at
    1–20 s. The bounds are about 5× those. (At the preset's rtol 1e-6 the closed loop's violent first second grows
    differences to 0.1 m by 20 s, so trajectories are compared at 1e-8.)
    """
    from make_reference import reference

    ref = json.loads((DATA / "reference_scaled.json").read_text())
    got = reference(rtol=1e-8, atol=1e-10)
    assert got["times"] == ref["times"]
    assert_allclose(got["eta"], ref["eta"], rtol=0, atol=1e-3)
    assert_allclose(got["nu"], ref["nu"], rtol=0, atol=1e-3)
    assert_allclose(got["weight_norms"], ref["weight_norms"], rtol=0, atol=2e-2)


def test_learn_then_reuse_beats_no_knowledge(scaled):
    """A short learning phase already carries knowledge that (27) can use."""
    sc = scaled.with_updates({"phases.window_periods": 0.5})
    run = learn(sc, duration=90.0)
    assert run.result.ok and run.knowledge is not None
    assert run.result.period_mean_weights.shape == (1, 5, 512, 3)
    assert np.isnan(weight_drift(run.result)).all()  # only one complete period
    with_k = reuse(sc, run.knowledge, duration=60.0)
    without = reuse(sc, np.zeros_like(run.knowledge.W_bar), duration=60.0)
    e_k = np.linalg.norm(with_k.tracking_error()[-100:, :, :2], axis=2).mean()
    e_0 = np.linalg.norm(without.tracking_error()[-100:, :, :2], axis=2).mean()
    assert e_k < 0.5 * e_0, (e_k, e_0)


def test_reuse_refuses_mismatched_knowledge(scaled):
    lat = Lattice(nodes=(4, 4, 4))
    k = Knowledge(np.zeros((5, 64, 3)), lat, (0, 1))
    with pytest.raises(KnowledgeError):
        reuse(scaled, k, duration=1.0)
