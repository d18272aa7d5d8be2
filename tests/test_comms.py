"""Tests of formlearn_sym.comms: link model, quantisation, topologies, events, stability map."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm

from formlearn_sym.comms import (DELIVERED, LOST, OUTAGE, BernoulliLoss, EventSchedule,
                                 GilbertElliottLoss, LinkModel, LinkOverride, LinkSettings,
                                 MessageRanges, Outage, OutageSettings, QuantSettings,
                                 ReceiverBuffers, SamplingSettings, TdmaSettings,
                                 TopologySchedule, bitrate_table, connectivity_report, decode,
                                 encode, error_bound, error_jacobian, largest_stable_delay,
                                 largest_stable_period, message_bytes, period_map, quantize,
                                 simulate_sampled_error, switching_map)
from formlearn_sym.comms.quantize import HEADER_BYTES, payload_bytes
from formlearn_sym.errors import ScenarioError
from formlearn_sym.upper.graph import Digraph

OMEGA = 0.1
A0 = np.block([[np.zeros((3, 3)), np.eye(3)], [-OMEGA ** 2 * np.eye(3), np.zeros((3, 3))]])
SCALED = Digraph(5, [(0, 1, 1), (1, 2, 1), (1, 3, 1), (3, 4, 1), (4, 5, 1), (2, 5, 1)])
RING = Digraph(5, [(0, 1, 1), (1, 2, 1), (2, 3, 1), (3, 4, 1), (4, 5, 1), (5, 1, 1)])
BETA1 = 5.0


@pytest.fixture(scope="module")
def jac_scaled():
    return error_jacobian(SCALED, A0, BETA1)


@pytest.fixture(scope="module")
def jac_ring():
    return error_jacobian(RING, A0, BETA1)


# ----------------------------------------------------------------------------- link model


def test_gilbert_elliott_formulas():
    ge = GilbertElliottLoss(p_gb=0.1, p_bg=0.4)
    assert ge.stationary_bad == pytest.approx(0.2)           # 0.1 / (0.1 + 0.4)
    assert ge.loss_rate == pytest.approx(0.2)                # Gilbert channel: π_B
    assert ge.mean_burst_length == pytest.approx(2.5)        # 1 / 0.4
    ge2 = GilbertElliottLoss(p_gb=0.1, p_bg=0.4, loss_good=0.01, loss_bad=0.9)
    assert ge2.loss_rate == pytest.approx(0.8 * 0.01 + 0.2 * 0.9)
    g3 = GilbertElliottLoss.from_rate_and_burst(0.2, 3.0)
    assert (g3.p_bg, g3.p_gb) == pytest.approx((1 / 3, 1 / 12))  # p_gb = p_bg·0.2/0.8


@pytest.mark.parametrize("model", [GilbertElliottLoss(p_gb=0.05, p_bg=0.25), BernoulliLoss(0.3)])
def test_loss_statistics_match_formulas(model):
    u = np.random.default_rng(7).random((200_000, 2))
    lost, _ = model.draw(u, 0)
    # 200k packets: the loss rate's standard error is below 0.002 even with bursts of 4
    assert lost.mean() == pytest.approx(model.loss_rate, abs=0.01)
    edges = np.diff(np.concatenate([[0], lost.astype(int), [0]]))
    bursts = np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]
    assert bursts.mean() == pytest.approx(model.mean_burst_length, rel=0.03)


def test_broadcast_times_periods_offsets_and_tdma():
    lm = LinkModel(periods=(1.0, 2.0, 1.0), offsets=(0.0, 0.5, 0.25))
    assert_allclose(lm.broadcast_times(2, 3, 0.0, 5.0), [0.5, 2.5, 4.5])
    assert_allclose(lm.broadcast_times(3, 3, 1.0, 3.0), [1.25, 2.25])
    assert len(lm.broadcast_times(0, 3, 0.0, 5.0)) == 0      # leader continuous by default
    td = LinkModel(tdma=TdmaSettings(slot=0.5))
    assert td.period(3, 5) == pytest.approx(2.5)             # frame = 5 slots
    assert_allclose(td.broadcast_times(3, 5, 0.0, 6.0), [1.0, 3.5])                 # [0, 6): 6.0 excluded
    td2 = LinkModel(tdma=TdmaSettings(slot=1.0, order=(3, 1, 2), offset=0.2))
    assert_allclose(td2.broadcast_times(1, 3, 0.0, 7.0), [1.2, 4.2])


def test_tdma_order_must_list_every_agent():
    with pytest.raises(ScenarioError) as e:
        LinkModel(tdma=TdmaSettings(slot=1.0, order=(1, 3))).period(1, 3)
    assert e.value.path == "comms.tdma.order" and "missing [2]" in str(e.value)


def test_ideal_model_has_no_events():
    ev = EventSchedule(LinkModel(), SCALED, 100.0).all()
    assert len(ev) == 0


def test_ideal_default_and_overrides():
    assert LinkModel().is_ideal(5)
    assert not LinkModel(periods=1.0).is_ideal(5)
    lm = LinkModel(periods=1.0, link=LinkSettings(delay=0.5),
                   overrides=(LinkOverride(1, 2, jitter=2.0, loss=BernoulliLoss(0.5)),))
    s = lm.link_settings(1, 2)
    assert (s.delay, s.jitter, s.loss.p) == (0.5, 2.0, 0.5)
    assert lm.link_settings(2, 5) == lm.link
    assert lm.max_delay() == pytest.approx(2.5)


@pytest.mark.parametrize("make, path", [
    (lambda: LinkSettings(delay=-1.0), "comms.delay"),
    (lambda: BernoulliLoss(1.5), "comms.loss.p"),
    (lambda: TdmaSettings(slot=0.0), "comms.tdma.slot"),
    (lambda: LinkModel(overrides=(LinkOverride(1, 2), LinkOverride(1, 2))), "comms.overrides[1]"),
    (lambda: LinkModel(periods=(1.0, -2.0)), "comms.periods[1]"),
    (lambda: QuantSettings(format="int8"), "comms.format"),
    (lambda: LinkModel(link=LinkSettings(delay=1.0)), "comms.periods"),
])
def test_bad_settings_name_the_field(make, path):
    with pytest.raises(ScenarioError) as e:
        make()
    assert e.value.path == path


# ----------------------------------------------------------------------------- quantisation


def test_message_sizes_and_bitrate_table():
    assert HEADER_BYTES == 8
    assert [payload_bytes(f) for f in ("float64", "float32", "int16")] == [384, 192, 96]
    assert [message_bytes(f) for f in ("float64", "float32", "int16")] == [392, 200, 104]
    tab = bitrate_table(5, periods=(1.0, 4.0))
    row = [r for r in tab.rows if r.format == "float32" and r.period == 1.0][0]
    assert (row.per_agent_bps, row.total_bps) == (1600.0, 8000.0)   # 200 B × 8 / 1 s, × 5
    row = [r for r in tab.rows if r.format == "int16" and r.period == 4.0][0]
    assert row.total_bps == pytest.approx(104 * 8 / 4 * 5)
    assert "| int16 | 104 | 4 | 208.0 | 1040.0 |" in tab.format_text()


def _msg():
    rng = np.random.default_rng(3)
    m = np.concatenate([rng.uniform(-900, 900, 3), rng.uniform(-90, 90, 3),
                        rng.uniform(-9, 9, 36), rng.uniform(-90, 90, 6)])
    return m


@pytest.mark.parametrize("fmt", ["float64", "float32", "int16"])
def test_encode_decode_within_bound(fmt):
    qs = QuantSettings(fmt)
    m = _msg()
    data = encode(m, sender=3, sequence=70000, stamp=12.3456, settings=qs)
    assert len(data) == message_bytes(fmt)
    p = decode(data, qs)
    assert (p.sender, p.sequence, p.format) == (3, 70000 - 65536, fmt)
    assert p.stamp == pytest.approx(12.346)                 # whole milliseconds
    err = np.abs(p.message - m)
    assert np.all(err <= error_bound(m, qs) * (1 + 1e-12))
    assert_allclose(p.message, quantize(m, qs)[0], rtol=0, atol=0)


def test_int16_hand_values_and_saturation():
    qs = QuantSettings("int16", MessageRanges(position=1000.0))
    m = np.zeros(48)
    m[0] = 0.5        # 0.5/1000·32767 = 16.38 → 16 → 16·1000/32767
    m[1] = 2000.0     # outside ±1000: clipped
    v, nsat = quantize(m, qs)
    assert v[0] == pytest.approx(16 * 1000 / 32767)
    assert v[1] == pytest.approx(1000.0) and nsat == 1
    assert error_bound(m, qs)[0] == pytest.approx(1000 / 65534)


# ----------------------------------------------------------------------------- topology


def _g(n, edges):
    return Digraph(n, [(j, i, 1.0) for j, i in edges])


def test_joint_connectivity_every_mode_disconnected():
    # mode A: 0→1, 2→3 (2 unreachable); mode B: 1→2 (the leader talks to nobody)
    top = TopologySchedule((0.0, 5.0), (_g(3, [(0, 1), (2, 3)]), _g(3, [(1, 2)])), cycle=10.0)
    rep = connectivity_report(top.modes(0.0, 40.0), window=10.0)
    assert not any(m.spanning_tree for m in rep.modes) and not rep.every_mode_connected
    assert rep.jointly_connected
    assert len(rep.windows) == 7                              # starts 0, 5, …, 30
    short = connectivity_report(top.modes(0.0, 40.0), window=4.0)
    assert not short.jointly_connected                        # one mode per window is not enough
    assert "no (e.g." in short.format_text()


def test_not_jointly_connected_names_the_agent():
    top = TopologySchedule((0.0, 5.0), (_g(3, [(0, 1)]), _g(3, [(1, 2)])), cycle=10.0)
    rep = connectivity_report(top.modes(0.0, 30.0), window=10.0)
    assert not rep.jointly_connected
    assert {w.unreachable for w in rep.windows} == {(3,)}


def test_topology_graph_at_cycles():
    a, b = _g(2, [(0, 1)]), _g(2, [(1, 2)])
    top = TopologySchedule((0.0, 3.0), (a, b), cycle=4.0)
    assert [top.graph_at(t) is a for t in (0.0, 2.9, 3.0, 4.0, 7.5)] == [True, True, False, True, False]
    with pytest.raises(ScenarioError):
        TopologySchedule((0.0, 3.0), (a, b), cycle=2.0)


# ----------------------------------------------------------------------------- events


LOSSY = LinkModel(periods=1.0, link=LinkSettings(delay=0.5, jitter=1.0,
                                                 loss=GilbertElliottLoss.from_rate_and_burst(0.2, 3.0)),
                  seed=11)


def _same(a, b):
    return all(np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)
               for f in ("send", "sender", "receiver", "deliver", "outcome"))


def test_events_seeded_sorted_and_chunk_independent():
    ev = EventSchedule(LOSSY, SCALED, 1000.0).all()
    assert _same(ev, EventSchedule(LOSSY, SCALED, 1000.0).all(length=7.3))
    other = EventSchedule(LinkModel(**{**LOSSY.__dict__, "seed": 12}), SCALED, 1000.0).all()
    assert not _same(ev, other)
    assert np.all(np.diff(ev.key) >= 0)
    # 5 agent-to-agent links × 1000 broadcasts, minus deliveries after 1000 s
    assert 4990 <= len(ev) <= 5000
    ok = ev.outcome == DELIVERED
    d = ev.deliver[ok] - ev.send[ok]
    assert d.min() >= 0.5 and d.max() <= 1.5 and np.all(np.isnan(ev.deliver[~ok]))
    assert (ev.outcome == LOST).mean() == pytest.approx(0.2, abs=0.04)  # 5000 packets, bursts of 3


def test_tdma_events_by_hand():
    lm = LinkModel(tdma=TdmaSettings(slot=0.5), link=LinkSettings(delay=0.3))
    ev = EventSchedule(lm, SCALED, 3.0).all()
    got = list(zip(ev.send, ev.sender, ev.receiver, ev.deliver))
    # agent k sends at 0.5(k-1) + 2.5 n; its receivers in the scaled digraph: 1→2,3; 2→5; 3→4; 4→5
    want = [(0.0, 1, 2, 0.3), (0.0, 1, 3, 0.3), (0.5, 2, 5, 0.8), (1.0, 3, 4, 1.3),
            (1.5, 4, 5, 1.8), (2.5, 1, 2, 2.8), (2.5, 1, 3, 2.8)]
    assert [(s, j, i) for s, j, i, _ in got] == [(s, j, i) for s, j, i, _ in want]
    assert_allclose([d for *_, d in got], [d for *_, d in want])


def test_outages_and_switching_in_events():
    out = OutageSettings(fixed=(Outage(1, 2, 10.0, 20.0),))
    lm = LinkModel(periods=1.0)
    ev = EventSchedule(lm, SCALED, 30.0, out).all()
    on12 = (ev.sender == 1) & (ev.receiver == 2)
    assert_allclose(ev.send[on12 & (ev.outcome == OUTAGE)], np.arange(10.0, 20.0))
    modes = EventSchedule(lm, SCALED, 30.0, out).effective_modes()
    assert [(m.start, m.end, m.graph.has_spanning_tree()) for m in modes] == \
        [(0.0, 10.0, True), (10.0, 20.0, False), (20.0, 30.0, True)]
    top = TopologySchedule((0.0, 5.0), (SCALED, _g(5, [(0, 1)])))
    ev2 = EventSchedule(lm, top, 10.0).all()
    assert set(ev2.sender[ev2.send >= 5.0]) == set()           # mode 2 has no agent links


def test_random_outages_are_seeded():
    o = OutageSettings(mean_up=50.0, mean_down=5.0)
    a = EventSchedule(LinkModel(periods=1.0, seed=4), SCALED, 2000.0, o).all()
    b = EventSchedule(LinkModel(periods=1.0, seed=4), SCALED, 2000.0, o).all(length=33.0)
    assert _same(a, b)
    # alternating renewal: down a fraction 5/55 of the time; 10 000 packets, ~36 outages per link
    assert (a.outcome == OUTAGE).mean() == pytest.approx(5 / 55, abs=0.04)


def test_receiver_buffers_latest_send_time_wins():
    m0 = {1: np.zeros(48)}
    buf = ReceiverBuffers(m0)
    new, old = np.full(48, 2.0), np.full(48, 1.0)
    assert buf.offer(2, 1, send_time=2.0, message=new)
    assert not buf.offer(2, 1, send_time=1.0, message=old)   # late and older: dropped
    assert buf.dropped == 1 and buf.held(2, 1)[0] == 2.0
    assert_allclose(buf.value(3, 1, 5.0), 0.0)              # receiver 3 still holds the boot message


def test_propagating_hold():
    m = np.zeros(48)
    m[:6] = [1.0, 2.0, 0.0, 0.3, 0.0, 0.0]
    m[6:42] = A0.ravel(order="F")
    m[42:] = A0 @ m[:6]
    buf = ReceiverBuffers({1: np.zeros(48)})
    buf.offer(2, 1, 3.0, m)
    v = buf.value(2, 1, 7.0, hold="propagate")
    assert_allclose(v[:6], expm(A0 * 4.0) @ m[:6], rtol=1e-12)
    assert_allclose(v[42:], A0 @ v[:6], rtol=1e-12, atol=1e-15)
    assert_allclose(buf.value(2, 1, 7.0), m)


# ----------------------------------------------------------------------------- stability map


def test_error_jacobian_is_the_closed_form(jac_scaled):
    adj = SCALED.adjacency[1:, 1:]
    D = np.diag(SCALED.adjacency[1:, :].sum(axis=1))
    I6 = np.eye(6)
    assert_allclose(jac_scaled.F, np.kron(np.eye(5), A0) - BETA1 * np.kron(D, I6), atol=1e-14)
    assert_allclose(jac_scaled.G, BETA1 * np.kron(adj, I6), atol=1e-14)
    assert_allclose(jac_scaled.F_own_held, np.kron(np.eye(5), A0), atol=1e-14)
    assert_allclose(jac_scaled.E, -BETA1 * np.kron(D, I6), atol=1e-14)
    # continuous limit: F + G is the χ̃ block of Theorem 1, I⊗A0 − β1 H⊗I6
    assert_allclose(jac_scaled.F + jac_scaled.G,
                    np.kron(np.eye(5), A0) - BETA1 * np.kron(SCALED.H, I6), atol=1e-14)


@pytest.mark.parametrize("T, m, hold", [(0.1, 0, "zoh"), (0.1, 1, "propagate"), (0.5, 1, "zoh"),
                                        (0.3, 0.5, "propagate")])
def test_acyclic_digraph_radius_by_hand(jac_scaled, T, m, hold):
    # the scaled digraph is acyclic: M is block triangular over the agents, each agent's own
    # block is exp((A0 − β1 deg_i) T) with |λ| = exp(−β1 deg_i T); the smallest degree is 1.
    # Repeated eigenvalues along the chain 1→3→4 form Jordan blocks: eig is accurate to ~1e-5.
    pm = period_map(jac_scaled, SamplingSettings(T, m * T, hold))
    assert pm.spectral_radius == pytest.approx(math.exp(-BETA1 * T), rel=1e-4)


@pytest.mark.parametrize("m", [0, 1])
def test_ring_long_period_radius_by_hand(jac_ring, m):
    # T = 30 s: exp(−β1 T) vanishes and with the propagating hold x_{n+1} = (D⁻¹A ⊗ e^{A0 mT}·…)
    # x_{n−m}; D⁻¹A of the 5-ring fed at agent 1 has ρ = (1/2)^{1/5}, and the delay spreads it
    # over 5(m+1) steps: ρ = 2^{−1/(5(m+1))}.
    pm = period_map(jac_ring, SamplingSettings(30.0, 30.0 * m, "propagate"))
    assert pm.spectral_radius == pytest.approx(2.0 ** (-1.0 / (5 * (m + 1))), rel=1e-9)


@pytest.mark.parametrize("hold", ["zoh", "propagate"])
def test_hybrid_map_stable_on_scaled(jac_scaled, hold):
    # the corners and middle of T in 0.1–30 s, m in 0–3 (each map is a dense eigenproblem)
    for T, m in ((0.1, 0), (0.1, 3), (3.0, 1), (30.0, 0), (30.0, 3)):
            assert period_map(jac_scaled, SamplingSettings(T, m * T, hold)).spectral_radius < 1


def test_fully_discrete_map_contrast(jac_scaled):
    rho = [period_map(jac_scaled, SamplingSettings(T, own="held")).spectral_radius
           for T in (0.1, 0.2, 0.3)]
    # ≈ max |1 − β1 T deg|: 0.5, 1 and 2 (agent 5 has degree 2), A0 adds O(ωT) on top
    assert_allclose(rho, [0.5, 1.0, 2.0], rtol=1e-3)
    assert rho[0] < 1 < rho[2]
    b = largest_stable_period(jac_scaled, SamplingSettings(1.0, own="held"))
    # β1 T deg = 2 at T = 0.2 s; the neutral leader mode moves the crossing just below
    assert not b.stable_throughout and 0.199 < b.value < 0.2 and b.bracket[1] - b.value < 1e-3


def test_boundaries_stable_throughout(jac_ring):
    b = largest_stable_period(jac_ring, SamplingSettings(1.0), search=(0.1, 30.0), n_grid=6)
    assert b.stable_throughout and b.value == 30.0 and b.radius_at_value < 1
    d = largest_stable_delay(jac_ring, SamplingSettings(2.0), search=(0.0, 4.0), n_grid=3)
    assert d.stable_throughout and d.search_range == (0.0, 4.0) and d.evaluations == 3


@pytest.mark.parametrize("graph, settings", [
    (RING, SamplingSettings(1.0, 1.0, "zoh")),
    (RING, SamplingSettings(1.0, 1.5, "propagate")),
    (SCALED, SamplingSettings(0.1, own="held")),
    (SCALED, SamplingSettings(0.3, own="held")),
])
def test_simulated_decay_matches_radius(graph, settings):
    jac = error_jacobian(graph, A0, BETA1)
    pm = period_map(jac, settings)
    x0 = np.random.default_rng(5).standard_normal(30)
    sim = simulate_sampled_error(graph, A0, BETA1, settings, x0, 60)
    assert sim.fitted_rate == pytest.approx(pm.spectral_radius, rel=0.2)
    # and period by period the map reproduces CVODES (rtol 1e-10) for 20 periods, started once
    # the history holds real samples (before, the receivers hold the boot message)
    L = pm.lags
    X = np.concatenate([sim.states[L - k] for k in range(L + 1)])
    for k in range(L + 1, L + 21):
        X = pm.matrix @ X
        assert_allclose(X[:30], sim.states[k], rtol=1e-6, atol=1e-7 * np.abs(sim.states[k]).max())


def test_switching_product_jointly_connected():
    a, b = _g(3, [(0, 1), (2, 3)]), _g(3, [(1, 2)])
    st = SamplingSettings(1.0)
    rep = switching_map((a, b), (0, 1), A0, BETA1, st)
    # an agent without neighbours keeps e^{A0 T}: neutral, ρ = 1 in each mode alone
    assert_allclose(rep.mode_radii, [1.0, 1.0], rtol=1e-9)
    assert rep.stable and rep.product_radius < 0.9
    assert rep.per_period_radius == pytest.approx(rep.product_radius ** 0.5)
    bad = switching_map((_g(3, [(0, 1)]), b), (0, 1), A0, BETA1, st)
    assert bad.product_radius == pytest.approx(1.0, rel=1e-9)   # agent 3 never hears anyone


def test_zero_order_hold_lags_the_leader_propagating_hold_does_not():
    # estimates start exact; the leader moves at |χ̇0| = 2 m/s on a 20 m circle. A held estimate
    # is up to T + d old; the continuous own prediction follows the sawtooth with time constant
    # 1/β1, so at a reception the position error per hop is about |χ̇0|·(T + d − 1/β1) = 1.6 m.
    chi0 = np.array([0.0, 20.0, 0.0, 2.0, 0.0, 0.05])
    x0 = np.tile(chi0, 5)
    zoh = simulate_sampled_error(SCALED, A0, BETA1, SamplingSettings(1.0), x0, 40, chi0=chi0)
    E = np.linalg.norm(zoh.states[20:].reshape(-1, 5, 6)[:, :, :2], axis=2)
    assert E[:, 0].max() < 1e-9                                  # agent 1 hears the leader itself
    assert E[:, 1].mean() == pytest.approx(2.0 * (1.0 - 1.0 / BETA1), rel=0.05)
    assert E[:, 3].mean() == pytest.approx(2 * E[:, 1].mean(), rel=0.05)  # two hops: 1→3→4
    prop = simulate_sampled_error(SCALED, A0, BETA1, SamplingSettings(1.0, 1.0, "propagate"), x0,
                                  40, chi0=chi0)
    assert np.abs(prop.states).max() < 1e-6                      # exact once Â = A0


def test_check_report():
    import json
    from formlearn_sym.comms import check_sampled_observer
    r = check_sampled_observer(SCALED, A0, BETA1, SamplingSettings(2.0, 2.0), beta2=5.0,
                               n_grid=(5, 3))
    assert r.ok and r.spectral_radius == pytest.approx(math.exp(-BETA1 * 2.0), rel=1e-3)
    assert r.estimator_radius == pytest.approx(math.exp(-5.0 * 2.0), rel=1e-3)  # β2 = 5, acyclic
    assert r.period_boundary.stable_throughout and r.delay_boundary.search_range == (0.0, 12.0)
    # own estimate held: agent 5 (degree 2) gives about |1 − β1·T·2| = 19
    assert r.fully_discrete_radius == pytest.approx(19.0, rel=1e-2)
    assert json.loads(json.dumps(r.to_dict()))["ok"] is True
    assert "[ok] sampled observer" in r.format_text()
    a, b = _g(3, [(0, 1), (2, 3)]), _g(3, [(1, 2)])
    sw = check_sampled_observer(a, A0, BETA1, SamplingSettings(1.0), modes=(a, b), sequence=(0, 1))
    assert sw.ok and not sw.spectral_radius < 1 and "switching: mode radii" in sw.format_text()


def test_radius_grid_for_figures(jac_scaled):
    from formlearn_sym.comms import radius_grid
    g = radius_grid(jac_scaled, [0.1, 0.2], [0.0, 1.0], own="held", delay_in_periods=True)
    assert g.radii.shape == (2, 2)
    assert g.radii[0, 0] == pytest.approx(0.5, rel=1e-3)      # as in the fully discrete test
    assert g.radii[1, 1] == period_map(jac_scaled, SamplingSettings(0.2, 0.2, own="held")).spectral_radius


@pytest.mark.parametrize("T, d, hold", [(1.0, 0.0, "zoh"), (1.0, 1.0, "zoh"), (2.0, 2.5, "propagate")])
def test_tdma_frame_map(jac_ring, jac_scaled, T, d, hold):
    from formlearn_sym.comms import tdma_frame_map
    same = {j: 0.0 for j in range(1, 6)}
    # all agents in the same slot: the common-period map in other coordinates
    assert tdma_frame_map(jac_ring, T, same, d, hold).spectral_radius == pytest.approx(
        period_map(jac_ring, SamplingSettings(T, d, hold)).spectral_radius, rel=1e-9)
    stag = {j: (j - 1) * T / 5 for j in range(1, 6)}
    # acyclic digraph: the own blocks exp((A0 − β1 deg_i) T) still set ρ (Jordan blocks: 1e-4)
    assert tdma_frame_map(jac_scaled, T, stag, d, hold).spectral_radius == pytest.approx(
        math.exp(-BETA1 * T), rel=1e-4)


def test_tdma_order_along_the_ring_helps(jac_ring):
    from formlearn_sym.comms import tdma_frame_map
    # sending in ring order, each agent forwards an estimate refreshed 0.2 s earlier: measured
    # 0.777 against 0.871 for simultaneous slots (T = 1 s, no delay)
    along = tdma_frame_map(jac_ring, 1.0, {j: (j - 1) / 5 for j in range(1, 6)}).spectral_radius
    assert along < 0.8 < period_map(jac_ring, SamplingSettings(1.0)).spectral_radius


def test_period_to_zero_recovers_theorem1_rate(jac_ring):
    # continuous decay rate of Theorem 1: β1 min Re λ(H) (Re λ(A0) = 0); the sampled map's rate
    # −ln ρ / T approaches it at first order in T, with or without a one-period delay
    cont = BETA1 * np.linalg.eigvals(RING.H).real.min()
    err = []
    for T in (1e-2, 1e-3):
        for d in (0.0, T):
            rate = -math.log(period_map(jac_ring, SamplingSettings(T, d)).spectral_radius) / T
            err.append(cont - rate)
    assert all(e > 0 for e in err)                              # sampling only slows it
    assert err[2] / cont < 3e-3 and err[3] / cont < 1e-2
    assert 8 < err[0] / err[2] < 12                             # first order in T


@pytest.mark.parametrize("seed", [0, 1])
def test_stepped_hold_matches_direct_exponential(seed):
    # a random (unconverged) Â and χ̂: stepping exp(Â h) for 500 steps of 10 ms vs
    # exp(Â·age) each time; ‖Â‖ ~ 0.3 keeps exp(Â·5 s) moderate, so rounding stays near
    # 500 · 1e-16 relative: 1e-12 relative to the largest entry
    from formlearn_sym.comms.schedule import ReceiverBuffers, SteppedHold

    rng = np.random.default_rng(seed)
    m = rng.normal(size=48)
    m[6:42] *= 0.3 / 6
    buf = ReceiverBuffers({1: m})
    sh = SteppedHold(buf, 0.01)
    for k in range(501):
        t = 0.003 + k * 0.01
        direct = buf.value(2, 1, t, "propagate")
        np.testing.assert_allclose(sh.value(2, 1, t), direct, rtol=0,
                                   atol=1e-12 * np.abs(direct).max())
        if k == 250:  # the same instant again, another receiver: no new exponential
            n = sh.exponentials
            sh.value(3, 1, t)
            assert sh.exponentials == n
    assert sh.exponentials == 2  # exp(Â·0.003) at the first use, then exp(Â h) once
    # a newer message restarts from the direct exponential
    buf.offer(2, 1, 4.0, m)
    sh.value(2, 1, 5.0)
    assert sh.exponentials == 3


def test_stepped_hold_follows_a_packet_that_replaces_the_boot_message_at_the_same_stamp():
    # a packet sent at t = 0 carries the boot message's stamp 0 but other content (formed
    # from quantised neighbours): once delivered, the stepped hold propagates the packet,
    # not the boot message it held before (the two differ by 0.05 here, far above rounding)
    from formlearn_sym.comms.schedule import ReceiverBuffers, SteppedHold

    rng = np.random.default_rng(3)
    boot = rng.normal(size=48)
    boot[6:42] *= 0.3 / 6
    packet = boot.copy()
    packet[42:48] += 0.05
    buf = ReceiverBuffers({1: boot})
    sh = SteppedHold(buf, 0.01)
    for k in range(60):
        t = k * 0.01
        if k == 25:
            assert buf.offer(2, 1, 0.0, packet)
        direct = buf.value(2, 1, t, "propagate")
        np.testing.assert_allclose(sh.value(2, 1, t), direct, rtol=0,
                                   atol=1e-12 * np.abs(direct).max())
