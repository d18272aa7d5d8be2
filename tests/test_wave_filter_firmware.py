"""The firmware step carries the harmonic ``[wave_filter]`` (issue 29): τ − g K2 Σ q_j, and the
resonators' exact update for the held training error; other variants are refused."""

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from formlearn_sym.errors import ScenarioError
from formlearn_sym.export.firmware import firmware_step_function, n_slots
from formlearn_sym.lower.rbf import rbf_function
from formlearn_sym.sea.wave_filter import harmonic_step_function

FREQS = [0.3, 0.7, 1.3]


def _filtered(scaled, **extra):
    return scaled.with_updates({"wave_filter.enabled": True, "wave_filter.frequency": FREQS,
                                "wave_filter.gain": 0.7, "wave_filter.leakage": 0.02, **extra})


def _inputs(sc, rng):
    K = n_slots(sc)
    return {"h": 0.01, "nbr_msgs": rng.normal(0, 1, (48, K)), "nbr_weights": np.ones(K),
            "eta": rng.normal(0, 1, 3), "nu": rng.normal(0, 0.5, 3), "chi_hat": rng.normal(0, 1, 6),
            "A_hat": rng.normal(0, 1, (6, 6))}


@pytest.mark.parametrize("mode", ["learning", "experience"])
def test_step_subtracts_the_estimate_and_updates_the_resonators(scaled, mode):
    sc = _filtered(scaled)
    rng = np.random.default_rng(3)
    nn = sc.lattice.size
    W_bar = rng.normal(0, 0.05, (nn, 3))
    f = firmware_step_function(sc, 2, mode, W_bar=W_bar)
    plain = firmware_step_function(scaled, 2, mode, W_bar=W_bar)
    assert f.name_in()[-1] == "wave_filter" and f.name_out()[-1] == "wave_filter_next"
    assert f.name_in()[:-1] == plain.name_in() and f.name_out()[:-1] == plain.name_out()
    ins = _inputs(sc, rng)
    if mode == "learning":
        ins["W"] = np.zeros((nn, 3))  # then W_next = -((1 - phi)/sigma) S z2^T: z2 from it
    q = rng.normal(0, 0.5, 18)
    out = {k: np.asarray(v) for k, v in f(**ins, wave_filter=q).items()}
    ref = {k: np.asarray(v) for k, v in plain(**ins).items()}
    K2 = np.asarray(sc.gains.K2)
    tau_hat = 0.7 * K2 @ (q[0:3] + q[6:9] + q[12:15])
    assert_allclose(out["tau"].ravel(), ref["tau"].ravel() - tau_hat, rtol=1e-12, atol=1e-10)
    assert_allclose(out["chi_hat_next"], ref["chi_hat_next"], rtol=0, atol=0)  # the observer untouched
    if mode == "learning":
        g = sc.gains
        c = -np.expm1(-g.Gamma * g.sigma * 0.01) / g.sigma
        S = np.asarray(rbf_function(sc.lattice)(ins["nu"])).ravel()
        z2 = -(out["W_next"].T @ S) / (c * S @ S)   # the z2 (17) trained on, from Ŵ⁺ by hand
        expected = np.asarray(harmonic_step_function(3)(q, z2, FREQS, 0.02, 0.01)).ravel()
        assert_allclose(out["wave_filter_next"].ravel(), expected, rtol=1e-10, atol=1e-12)
    # a zero state is the paper's step: the filter only acts through its states
    zero = {k: np.asarray(v) for k, v in f(**ins, wave_filter=np.zeros(18)).items()}
    assert_allclose(zero["tau"], ref["tau"], rtol=0, atol=1e-12)


def test_experience_step_updates_the_resonators_as_the_learning_step(scaled):
    """z2 does not depend on the weights: both steps drive the resonators alike."""
    sc = _filtered(scaled)
    rng = np.random.default_rng(8)
    W = rng.normal(0, 0.05, (sc.lattice.size, 3))
    ins = {**_inputs(sc, rng), "wave_filter": rng.normal(0, 0.5, 18)}
    learn = firmware_step_function(sc, 3, "learning")(**ins, W=W)
    exp = firmware_step_function(sc, 3, "experience", W_bar=W)(**ins)
    assert_allclose(np.asarray(exp["wave_filter_next"]), np.asarray(learn["wave_filter_next"]),
                    rtol=0, atol=0)
    assert_allclose(np.asarray(exp["tau"]), np.asarray(learn["tau"]), rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("variant", ["measurement", "training"])
def test_simulation_only_variants_are_refused(scaled, variant):
    with pytest.raises(ScenarioError) as err:
        firmware_step_function(_filtered(scaled, **{"wave_filter.variant": variant}), 1)
    assert err.value.path == "wave_filter.variant" and "harmonic variant only" in str(err.value)


def test_filter_off_leaves_the_step_as_it_was(scaled):
    off = scaled.with_updates({"wave_filter.frequency": FREQS, "wave_filter.gain": 2.0})
    a, b = firmware_step_function(scaled, 1), firmware_step_function(off, 1)
    assert a.name_in() == b.name_in() and a.name_out() == b.name_out()
    assert a.serialize() == b.serialize()
