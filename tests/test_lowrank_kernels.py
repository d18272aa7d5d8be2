"""The CasADi kernels of the low-rank integrator (formlearn_sym.solver.lowrank.kernels).

``lr_axes`` computes the Gaussian axis factors by a two-exponential recurrence on the
uniform lattice and falls back to the direct formula (the network's own
``rbf_axis_factors``) far from it; ``lr_rest`` is compiled from its SX expansion. The
references are the direct formula and the MX graph, both on CasADi's virtual machine.
"""

import dataclasses

import numpy as np
import pytest

from formlearn_sym.solver.lowrank.kernels import (RECURRENCE_MAX_D, _uses_recurrence, axes_function,
                                           lowrank_kernels, rest_function)
from formlearn_sym.network.layout import AGENT_BLOCK
from formlearn_sym.network.assembly import build_network
from formlearn_sym.scenario import load_preset

EPS = np.finfo(float).eps


@pytest.fixture(scope="module", params=["scaled", "paper", "scaled_original"])
def net(request):
    return build_network(load_preset(request.param), "learning")


def _rest_state(net, nu):
    """The non-weight state of ``net`` with agent a's ν = nu[a]."""
    xr = net.initial_state()[net.layout.n_weights:].copy()
    for a, v in enumerate(nu):
        xr[a * AGENT_BLOCK + 3: a * AGENT_BLOCK + 6] = v
    return xr


def _pn(net):
    """The kernels' parameters (the scenario's numbers; the network has no W̄ block here)."""
    return net.params()[net.param_layout.n_weights:]


def _box_samples(lat, n_agents, spread, rng):
    """ν of every agent uniform in the lattice box widened by ``spread`` about its centre."""
    lo, hi = np.asarray(lat.lower), np.asarray(lat.upper)
    return (lo + hi) / 2 + spread * (hi - lo) / 2 * rng.uniform(-1, 1, (n_agents, 3))


def test_axes_recurrence_matches_direct_formula(net):
    lat = net.scenario.lattice
    assert all(_uses_recurrence(lat))  # the shipped lattices all take the recurrence
    f_rec, f_dir = axes_function(net), axes_function(net, recurrence=False)
    rng = np.random.default_rng(0)
    worst_abs = worst_rel = 0.0
    for spread in (0.5, 1.0, 1.5):
        for _ in range(40):
            xr = _rest_state(net, _box_samples(lat, net.scenario.n_agents, spread, rng))
            a, b = np.asarray(f_rec(xr, _pn(net))), np.asarray(f_dir(xr, _pn(net)))
            worst_abs = max(worst_abs, float(np.max(np.abs(a - b))))
            big = b > 1e-3
            worst_rel = max(worst_rel, float(np.max(np.abs(a - b)[big] / b[big])))
    # The recurrence carries the rounding of its exponentials' arguments from the middle
    # node over j ≤ 4 steps: ≲ (d_m² + j(2δ|d_m| + δ²) + j²/2 + 2j) ulp, ≤ ~100 ulp for
    # |d_m| ≤ 5.3 (1.5× the box, δ ≤ 1); measured ≤ 17 ulp of 1 (factors are ≤ 1). The
    # direct formula is itself only ~1 ulp accurate. Far inside the integration tolerance
    # (rtol 1e-6) and the 1e-12 of test_lowrank.py's full-vector DP5 comparison.
    assert worst_abs <= 100 * EPS
    assert worst_rel <= 1e-12


def test_axes_far_from_lattice_take_the_direct_formula(net):
    """Where the recurrence could underflow (or a ν is not finite) the Switch evaluates the
    direct formula: the same bits as the network's own factors, for every agent."""
    lat = net.scenario.lattice
    f_rec, f_dir = axes_function(net), axes_function(net, recurrence=False)
    N = net.scenario.n_agents
    rng = np.random.default_rng(1)
    nu = _box_samples(lat, N, 1.0, rng)
    width = np.asarray(lat.widths)
    far = nu.copy()
    # one agent 27 widths beyond the last node of every axis: exp(−27²) ≈ 4e-317 there
    far[N - 1] = np.asarray(lat.upper) + (RECURRENCE_MAX_D + 2) * width
    for case in (far, np.where(np.arange(N)[:, None] == 0, np.nan, nu)):
        xr = _rest_state(net, case)
        np.testing.assert_array_equal(np.asarray(f_rec(xr, _pn(net))), np.asarray(f_dir(xr, _pn(net))))
    # the far agent's factors are tiny but not all zero: the recurrence from the middle
    # node would have underflowed to 0 before reaching the nearest nodes
    xr = _rest_state(net, far)
    assert np.max(np.asarray(f_dir(xr, _pn(net)))[:, N - 1]) > 0


def test_wide_spacing_axis_uses_the_direct_formula():
    sc = load_preset("scaled")
    lat = dataclasses.replace(sc.lattice, widths=(sc.lattice.widths[0], 0.1,
                                                  sc.lattice.widths[2]))
    assert _uses_recurrence(lat) == [True, False, True]  # spacing 0.857 = 8.6 widths
    net = build_network(dataclasses.replace(sc, lattice=lat), "learning")
    xr = _rest_state(net, _box_samples(lat, sc.n_agents, 1.0, np.random.default_rng(2)))
    pn = _pn(net)
    a, b = np.asarray(axes_function(net)(xr, pn)), np.asarray(axes_function(net, recurrence=False)(xr, pn))
    n1 = lat.nodes[0]
    np.testing.assert_array_equal(a[n1: n1 + lat.nodes[1]], b[n1: n1 + lat.nodes[1]])
    np.testing.assert_allclose(a, b, rtol=0, atol=100 * EPS)  # as above


def test_compiled_rest_is_the_expanded_graph(net):
    """lr_rest is generated from its SX expansion: the same operations as the MX graph."""
    axes, rest = lowrank_kernels(net)
    assert rest.is_a("SXFunction") and axes.name() == "lr_axes" and rest.name() == "lr_rest"
    mx = rest_function(net)
    rng = np.random.default_rng(3)
    N = net.scenario.n_agents
    for _ in range(5):
        xr = _rest_state(net, _box_samples(net.scenario.lattice, N, 1.2, rng))
        xr = xr + 0.05 * rng.normal(size=xr.size)
        WS = rng.normal(size=(3, N))
        for u, v in zip(rest(xr, WS, 0.0, _pn(net)), mx(xr, WS, 0.0, _pn(net))):
            u, v = np.asarray(u), np.asarray(v)
            # measured equal to the last bit; 4 ulp of the output's scale is the margin for
            # a CasADi version that orders an expanded product differently
            np.testing.assert_allclose(u, v, rtol=0, atol=4 * EPS * np.max(np.abs(v)))
