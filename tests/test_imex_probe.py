"""The IMEX probe (benchmarks/imex_probe.py): its tableau, its split and its convergence."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import imex_probe as probe  # noqa: E402


@pytest.mark.parametrize("group", ["row_sums", "b_order4", "bhat_order3"])
def test_ark_order_conditions(group):
    # the coefficients are rationals close to irrational values (Kennedy & Carpenter give
    # them to ~1e-20): in double precision the residuals are a few ulp of O(1) sums
    np.testing.assert_array_less(probe.order_residuals()[group], 1e-14)


def test_embedded_is_a_lower_order_method():
    # b̂ must violate some 4th-order condition, or the error estimate would vanish at
    # 4th order; the published pair misses it by O(1e-3)
    assert probe.order_residuals()["bhat_not_order4"] > 1e-4


def test_tableau_structure():
    t = probe.ARK436
    assert np.all(np.triu(t.AE) == 0)                      # explicit part explicit
    assert np.all(np.triu(t.AI, 1) == 0)                   # diagonally implicit
    np.testing.assert_array_equal(np.diag(t.AI)[1:], 0.25)  # ESDIRK, γ = 1/4
    assert t.AI[0, 0] == 0
    np.testing.assert_array_equal(t.AI[5], t.b)             # stiffly accurate


@pytest.fixture(scope="module")
def setup():
    net = probe._build()
    return net, probe.Physics(net)


def test_split_equals_network_rhs(setup):
    net, phys = setup
    # the split (weights by law (17) in NumPy, the rest by lr_rest given ŴᵀS) is the same
    # arithmetic as Network.rhs up to the order of the ŴᵀS sums: round-off only
    assert probe.check_split(phys, net) < 1e-13


@pytest.mark.slow  # 7 s idle, 35 s loaded: a Python stage loop over the stiff start
def test_prototype_converges_to_tight_cvodes(setup):
    net, phys = setup
    horizon = 0.3  # the stiff start: the hardest part for the error control
    ts, ref, x_ref = probe.tight_run(net, horizon)
    idx = probe.eta_rest_index(net)
    nw = net.layout.n_weights
    errs, werrs = {}, {}
    for rtol, atol in ((1e-6, 1e-8), (1e-8, 1e-10)):
        ark = probe.ArkImex(phys, rtol=rtol, atol=atol)
        x_end, rec = ark.run(net.initial_state(), horizon, record_until=horizon)
        eta = probe.hermite(rec, ts, idx).reshape(ts.size, net.scenario.n_agents, 3)
        errs[rtol] = float(np.max(np.abs(eta - ref)))
        werrs[rtol] = float(np.max(np.abs(x_end[:nw] - x_ref[:nw])) / np.max(np.abs(x_ref[:nw])))
        assert ark.st.steps > 0 and ark.st.newton_iters >= 5 * ark.st.steps
    # measured (0–0.3 s): η 2.8e-4 m at rtol 1e-6 (lowrank DP5 7.8e-5 m), 6.3e-6 m at
    # rtol 1e-8, a ratio of 44 (0–1 s: 2.5e-3 and 6.1e-5 m); the weights at 0.3 s
    # 9.9e-6 and 4.1e-7 of max |Ŵ| (2.57). This checks the implicit stage solve, the split
    # and the step control; the tableau itself is the order-condition tests' job (a 1e-2
    # change of aᴱ_41, aᴱ_42 moves these errors by < 2 %: over 0.3 s the explicit
    # coefficients act through ŴᵀS only at second order). Bounds: ≈ 3× margin.
    assert errs[1e-6] < 1e-3
    assert errs[1e-8] < 2e-5
    assert errs[1e-6] / errs[1e-8] > 15
    assert werrs[1e-6] < 3e-5
    assert werrs[1e-8] < 1.5e-6
