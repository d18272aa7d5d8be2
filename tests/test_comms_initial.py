"""Initial observer estimates, ``leader.estimates0`` (issue 16): zero (the paper, default) or
converged (χ̂_i(0) = χ0(0), Â_i(0) = A0), and the check's warning for sampled links from zero."""

from __future__ import annotations

import numpy as np
import pytest

from formlearn_sym.check.comms import check_comms
from formlearn_sym.errors import ScenarioError
from formlearn_sym.network.assembly import build_network, converge_estimates
from formlearn_sym.solver.engine import simulate

CONVERGED = {"leader.estimates0": "converged"}


def _vm(sc, **upd):
    return sc.with_updates({"solver.compile": False, **upd})


def test_default_is_zero_and_the_hash_is_unchanged(scaled):
    assert scaled.leader.estimates0 == "zero"
    # omit_default: stating the default does not change the hash; "converged" does
    assert scaled.with_updates({"leader.estimates0": "zero"}).structure_hash() == scaled.structure_hash()
    assert scaled.with_updates(CONVERGED).structure_hash() != scaled.structure_hash()


@pytest.mark.parametrize("mode", ["oracle", "learning"])
def test_converged_initial_state_by_hand(scaled, mode):
    zero = build_network(_vm(scaled), mode)
    conv = build_network(_vm(scaled, **CONVERGED), mode)
    x0, x1 = zero.initial_state(), conv.initial_state()
    lay = conv.layout
    # scaled: χ0(0) = (0, 20 m, 0, 2 m/s, 0, 0.05 rad/s), A0 the 0.1 rad/s oscillator; Â is
    # stored column-major: vec A0 entry (row 3, column 0) = A0[3][0] at index 3
    chi0 = np.asarray(scaled.leader.chi0, float)
    A0 = np.asarray(scaled.leader.A0, float)
    for i in range(1, scaled.n_agents + 1):
        np.testing.assert_array_equal(x0[lay.field(i, "chi_hat")], np.zeros(6))
        np.testing.assert_array_equal(x0[lay.field(i, "A_hat")], np.zeros(36))
        np.testing.assert_array_equal(x1[lay.field(i, "chi_hat")], chi0)
        a = x1[lay.field(i, "A_hat")]
        for r in range(6):
            for c in range(6):
                assert a[6 * c + r] == A0[r, c]
    # everything else (poses, velocities, leader, weights) is the default initial state
    mask = np.ones(lay.size, bool)
    for i in range(1, scaled.n_agents + 1):
        mask[lay.field(i, "chi_hat")] = mask[lay.field(i, "A_hat")] = False
    np.testing.assert_array_equal(x1[mask], x0[mask])
    np.testing.assert_array_equal(converge_estimates(zero), x1)


def test_bad_value_names_the_field(scaled):
    with pytest.raises(ScenarioError) as exc:
        scaled.with_updates({"leader.estimates0": "exact"})
    assert exc.value.path == "leader.estimates0"


def test_sampled_links_from_zero_estimates_jump_and_converged_do_not(scaled):
    # oracle, 1 s messages, zero-order hold, 3 s: from zero estimates the first deliveries
    # jump the reference by ~20 m (measured max tracking error 86 m), from converged ones
    # the error stays at the initial formation offset (measured 5.5 m)
    sc = _vm(scaled, **{"comms.periods": 1.0})
    runs = [simulate(build_network(s, "oracle"), 3.0) for s in (sc, sc.with_updates(CONVERGED))]
    err = [float(np.abs(r.tracking_error()[..., 0:2]).max()) for r in runs]
    assert all(r.ok for r in runs)
    assert err[0] > 5 * err[1], err


@pytest.mark.parametrize("periods,agent,jump", [
    (1.0, 5, 5.0 * 2 * 20.0),                      # agent 5 hears sampled agents 2 and 4
    ((1.0, 0.0, 0.0, 0.0, 0.0), 2, 5.0 * 1 * 20.0),  # only agent 1 samples: agents 2, 3 hear it
])
def test_check_warns_of_the_zero_start_jump(scaled, periods, agent, jump):
    # hand-computed: β1 = 5, |χ0(0) position| = |(0, 20 m)| = 20 m, in-weights 1 per link
    sc = scaled.with_updates({"comms.periods": periods})
    w = [f for f in check_comms(sc).warnings if f.condition == "comms.zero_estimates"]
    assert len(w) == 1
    assert f"agent {agent}'s" in w[0].message and f"= {jump:.3g} m/s" in w[0].message
    assert "leader.estimates0" in w[0].message
    conv = check_comms(sc.with_updates(CONVERGED))
    assert not any(f.condition == "comms.zero_estimates" for f in conv.warnings)


def test_sil_boots_the_firmware_with_the_scenario_estimates(scaled):
    # build_fleet (run_sil, run_sil_comms): the firmware agents' internal χ̂, Â follow
    # leader.estimates0 when no per-agent initial state is given
    from formlearn_sym.export.sil import build_fleet

    class _Lib:  # the firmware functions are not called while the fleet is assembled
        precision, real = "double", np.float64

        def function(self, name):
            return None

    for est, chi, A in (("zero", np.zeros(6), np.zeros((6, 6))),
                        ("converged", np.asarray(scaled.leader.chi0, float),
                         np.asarray(scaled.leader.A0, float))):
        fleet = build_fleet(scaled.with_updates({"leader.estimates0": est}), _Lib(), "learning",
                            None, 0.01, 1e-8, 1e-10)
        for ag in fleet.agents:
            np.testing.assert_array_equal(ag.chi_hat, chi)
            np.testing.assert_array_equal(ag.A_hat, A)
