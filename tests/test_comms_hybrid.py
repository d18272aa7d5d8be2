"""The [comms] scenario section and the sampled-link simulation (issue 16): the engine with held
messages.

Runs use the oracle network (no weight states) on CasADi's virtual machine and a few
seconds of simulated time, starting from converged estimates (χ̂_i = χ0(0), Â_i = A0: the
zero start of the presets makes every delivery of a 20 m jump of the reference a violent
transient, see docs/comms.md).
"""

import casadi as ca
import numpy as np
import pytest

from formlearn_sym.errors import ScenarioError
from formlearn_sym.network.assembly import build_network
from formlearn_sym.solver.newton import NewtonJacobian
from formlearn_sym.scenario import scenario_to_dict
from formlearn_sym.solver.engine import simulate

HASHES = {"scaled": "e1cf6bc283963564", "paper": "6b5abbca389f68e1",
          "scaled_original": "07f4073134e15da2"}


def _vm(sc, **upd):
    return sc.with_updates({"solver.compile": False, **upd})


CONVERGED = {"leader.estimates0": "converged"}


# ----------------------------------------------------------------------------- scenario


@pytest.mark.parametrize("name", sorted(HASHES))
def test_preset_hashes_unchanged(name):
    from formlearn_sym.scenario import load_preset

    assert load_preset(name).structure_hash() == HASHES[name]


def test_comms_section_round_trips(scaled):
    upd = {"comms.periods": [1.0, 1.0, 2.0, 2.0, 2.0], "comms.delay": 0.5,
           "comms.loss": {"model": "gilbert_elliott", "p_gb": 0.1, "p_bg": 0.5},
           "comms.overrides": [{"sender": 1, "receiver": 2, "loss_p": 0.2}],
           "comms.topology": [{"start": 0.0, "edges": [[0, 1], [1, 2]]},
                              {"start": 5.0, "edges": [[0, 1], [1, 3], [3, 4], [4, 5], [2, 5]]}],
           "comms.topology_cycle": 10.0}
    sc = scaled.with_updates(upd)
    d = scenario_to_dict(sc)
    assert d["comms"]["periods"] == [1.0, 1.0, 2.0, 2.0, 2.0]
    assert d["comms"]["topology"][1]["edges"][1] == [1, 3]
    assert sc.structure_hash() != scaled.structure_hash()
    from formlearn_sym.comms.setup import comms_setup

    s = comms_setup(sc)
    assert s.link_model.period(3, 5) == 2.0 and s.link_model.link.delay == 0.5
    assert s.link_model.link_settings(1, 2).loss.loss_rate == 0.2
    assert s.topology.cycle == 10.0 and len(s.topology.graphs) == 2
    assert not s.ideal


@pytest.mark.parametrize("upd, path, words", [
    ({"comms.periods": [1.0, 2.0]}, "comms.periods", "one per agent"),
    ({"comms.periods": -1.0}, "comms.periods", ">= 0"),
    ({"comms.delay": 1.0}, "comms.periods", "broadcast period > 0"),
    ({"comms.format": "int16"}, "comms.format", "broadcast period > 0"),
    ({"comms.periods": 1.0, "comms.loss": {"p": 1.5}}, "comms.loss.p", "probability"),
    ({"comms.periods": 1.0, "comms.hold": "foh"}, "comms.hold", "one of"),
    ({"comms.periods": 1.0, "comms.tdma": {"slot": 0.2, "order": [1, 2]}}, "comms.tdma.order",
     "every agent"),
    ({"comms.periods": 1.0, "comms.topology": [{"start": 0.0, "edges": [[0, 2]]}]},
     "comms.topology[0].edges[0]", "not an edge of [graph]"),
    ({"comms.periods": 1.0, "comms.topology": [{"start": 1.0, "edges": [[0, 1]]}]},
     "comms.topology", "begin at 0"),
    ({"comms.periods": 1.0, "comms.outages": {"mean_up": 10.0}}, "comms.outages.mean_down", "> 0"),
    ({"comms.peroids": 1.0}, "comms.peroids", "unknown key"),
])
def test_bad_comms_names_the_field(scaled, upd, path, words):
    with pytest.raises(ScenarioError) as exc:
        scaled.with_updates(upd)
    assert exc.value.path == path
    assert words in str(exc.value)


@pytest.mark.parametrize("upd", [
    {"solver.method": "lowrank"},
    {"current.velocity": [0.1, 0.0]},
    {"navigation.sigma_eta": [0.01, 0.01, 0.0]},
    {"actuators.tau_max": [50.0, 50.0, 50.0], "actuators.anti_windup": True},
])
def test_a_link_composes_with_every_option(scaled, upd):
    # one engine: a non-ideal [comms] takes the sea's options and the low-rank integrator
    sc = scaled.with_updates({"comms.periods": 1.0, **upd})
    assert not sc.comms.periods == 0


# ----------------------------------------------------------------------------- hybrid runs


@pytest.fixture(scope="module")
def oracle(scaled):
    # the estimates start converged (leader.estimates0); x0 is passed on to the sampled runs
    net = build_network(_vm(scaled, **CONVERGED), "oracle")
    return net, net.initial_state()


def test_ideal_comms_takes_todays_path_bit_for_bit(scaled):
    # an explicit but ideal [comms] (seed, hold, window set; nothing sampled) must not change
    # a single number: simulate() takes the continuous path
    a = _vm(scaled)
    b = _vm(scaled, **{"comms.seed": 7, "comms.hold": "propagate", "comms.window": 30.0})
    ra = simulate(build_network(a, "oracle"), 2.0)
    rb = simulate(build_network(b, "oracle"), 2.0)
    assert "comms" not in rb.stats
    for k in ("eta", "nu", "tau", "chi_hat"):
        np.testing.assert_array_equal(getattr(ra, k), getattr(rb, k))


def test_link_machinery_without_sampling_matches_continuous(scaled, oracle):
    # a topology schedule of two modes that both are [graph] takes the link graph (a_ij as
    # parameters, a restart at the switch) with nothing sampled: the same ODE as the
    # continuous graph, so the two agree to the solver tolerance (rtol 1e-6; 1e-4 relative on
    # the poses leaves a margin for the different step sequences)
    net, x0 = oracle
    edges = [list(e[:2]) for e in scaled.edges]
    sc = _vm(scaled, **CONVERGED, **{"comms.topology": [{"start": 0.0, "edges": edges},
                                                        {"start": 1.5, "edges": edges}]})
    linked = build_network(sc, "oracle")
    assert linked.links is not None and not linked.links.sampled
    rc = simulate(net, 3.0, x0=x0)
    rh = simulate(linked, 3.0, x0=x0)
    np.testing.assert_array_equal(rc.time, rh.time)
    np.testing.assert_allclose(rh.eta, rc.eta, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(rh.chi_hat, rc.chi_hat, rtol=1e-5, atol=1e-5)


def _error_vs_continuous(scaled, x0, ref, period, hold="zoh", T=3.0):
    sc = _vm(scaled, **{"comms.periods": period, "comms.hold": hold})
    r = simulate(build_network(sc, "oracle"), T, x0=x0)
    assert r.ok
    np.testing.assert_array_equal(r.time, ref.time)  # the regular output grid
    return float(np.abs(r.chi_hat - ref.chi_hat)[:, :, 0:3].max())


def test_zero_delay_period_to_zero_converges_to_continuous(scaled, oracle):
    net, x0 = oracle
    ref = simulate(net, 3.0, x0=x0)
    periods = (0.4, 0.2, 0.1, 0.05)
    errs = [_error_vs_continuous(scaled, x0, ref, T) for T in periods]
    # zero-order hold: each held estimate lags the leader by about |χ̇0|·T (2 m/s), so the
    # error is first order in T: halving T halves it (ratio 2 within 25 %)
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert errs[0] > 0.1, errs
    np.testing.assert_allclose(ratios, 2.0, rtol=0.25)
    assert errs[-1] < 0.1 * errs[0]


def test_propagating_hold_is_exact_once_estimates_converged(scaled, oracle):
    # with Â = A0 the propagated message is exp(A0·age) χ̂ = the sender's χ̂ now: the
    # sampled run equals the continuous one to the solver tolerance even at 1 s messages
    net, x0 = oracle
    ref = simulate(net, 3.0, x0=x0)
    assert _error_vs_continuous(scaled, x0, ref, 1.0, hold="propagate") < 1e-4


def _lossy(scaled, seed):
    return _vm(scaled, **{"comms.periods": 0.3, "comms.jitter": 0.2, "comms.delay": 0.1,
                          "comms.tick": 0.05, "comms.seed": seed,
                          "comms.loss": {"model": "bernoulli", "p": 0.3}})


def test_loss_and_delay_are_seeded_and_reproducible(scaled, oracle):
    _, x0 = oracle
    runs = [simulate(build_network(_lossy(scaled, s), "oracle"), 2.5, x0=x0) for s in (1, 1, 2)]
    a, b, c = runs
    assert a.stats["comms"]["lost"] > 0 and a.stats["comms"]["deliveries"] > 0
    np.testing.assert_array_equal(a.chi_hat, b.chi_hat)
    np.testing.assert_array_equal(a.eta, b.eta)
    assert a.stats["comms"] == {**b.stats["comms"], "segment_cpu_s": a.stats["comms"]["segment_cpu_s"],
                                "cpu_s_per_segment": a.stats["comms"]["cpu_s_per_segment"]}
    assert a.stats["comms"]["lost"] != c.stats["comms"]["lost"] or \
        np.abs(a.chi_hat - c.chi_hat).max() > 1e-6


# ----------------------------------------------------------------------------- Newton Jacobian


@pytest.mark.parametrize("hold", ["zoh", "propagate"])
def test_link_newton_jacobian_is_exact_in_oracle_mode(scaled, hold):
    # oracle mode has no weights, so nothing is dropped: the Newton matrix must be the AD
    # Jacobian of the sampled-link right-hand side (1e-9 relative: both are exact, the
    # difference is round-off of different evaluation orders)
    sc = _vm(scaled, **{"comms.periods": 1.0, "comms.hold": hold})
    hn = build_network(sc, "oracle")
    nj = NewtonJacobian(hn)
    rng = np.random.default_rng(0)
    x = rng.normal(size=hn.layout.size) * 0.3
    p = hn.params()
    held = hn.p_slice("held")
    p[held] = rng.normal(size=held.stop - held.start) * 0.3
    xs, ps = ca.MX.sym("x", hn.layout.size), ca.MX.sym("p", hn.n_params)
    J_ad = np.asarray(ca.Function("j", [xs, ps], [ca.jacobian(hn.rhs(xs, ps), xs)])(x, p))
    J_nj = np.asarray(ca.Function("n", [xs, ps], [ca.densify(nj(xs, ps))])(x, p))
    np.testing.assert_allclose(J_nj, J_ad, rtol=1e-9, atol=1e-9 * np.abs(J_ad).max())
    # the sampled link 1 -> 2: agent 2's χ̂̇ does not depend on agent 1's χ̂ between events;
    # the continuous leader link 0 -> 1 still couples χ0 into agent 1
    lay = hn.layout
    assert np.all(J_ad[lay.field(2, "chi_hat"), lay.field(1, "chi_hat")] == 0)
    assert np.any(J_ad[lay.field(1, "chi_hat"), lay.leader] != 0)
