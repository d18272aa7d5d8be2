"""The engine's link events (:class:`~formlearn_sym.solver.link_events.LinkEvents`) and the
per-chunk bookkeeping around them.

The link events play the receivers' buffers through the delivery table once, when a run
starts, and a delivery then only copies the message it keeps. Here they are run against
the plain replay they replace (:class:`ReplayLinks`: every packet offered to
:class:`~formlearn_sym.comms.schedule.ReceiverBuffers` as it arrives, its value read from
them), on links that drop stale packets (jitter above the period), deliver between output
times (a tick), lose packets, switch off (outages), send in TDMA slots and sample the
leader: the same run to the bit. :class:`~formlearn_sym.solver.events.BatchGrids` is
checked against :func:`~formlearn_sym.solver.events.batch_grid`, the
:class:`~formlearn_sym.comms.quantize.Quantizer` against the int16 formula.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from formlearn_sym.comms.quantize import MessageRanges, QuantSettings, Quantizer, quantize
from formlearn_sym.comms.schedule import ReceiverBuffers
from formlearn_sym.network.assembly import build_network
from formlearn_sym.scenario import load_preset
from formlearn_sym.solver import engine
from formlearn_sym.solver.events import TOL, BatchGrids, batch_grid
from formlearn_sym.solver.link_events import LinkEvents

CONVERGED = {"leader.estimates0": "converged"}
LINKS = {
    # jitter above the period: packets overtake each other and the late ones are stale
    "stale_zoh": {"comms.periods": 0.3, "comms.delay": 0.1, "comms.jitter": 0.7,
                  "comms.tick": 0.05, "comms.loss": {"p": 0.3}, "comms.format": "int16"},
    "stale_propagate": {"comms.periods": 0.3, "comms.delay": 0.1, "comms.jitter": 0.7,
                        "comms.tick": 0.05, "comms.hold": "propagate", "comms.format": "int16",
                        "comms.outages": {"mean_up": 1.0, "mean_down": 0.3}},
    "tdma_leader": {"comms.tdma": {"slot": 0.07, "offset": 0.02}, "comms.delay": 0.15,
                    "comms.leader_period": 0.4, "comms.hold": "propagate",
                    "comms.format": "float32"},
}


class ReplayLinks(LinkEvents):
    """The link events as first written: each send's messages kept by (sender, send
    time); each delivery offered to the receivers' buffers as it arrives, and the value of
    every link whose buffer took one read from them."""

    def __init__(self, network, duration, x0):
        super().__init__(network, duration, x0)
        self.replay = ReceiverBuffers(self._boot)
        self.sent: dict[tuple[int, float], np.ndarray] = {}
        self.k = 0

    def record_sends(self, ts, X, p):
        s = self._all_sends
        for c, t in enumerate(ts):
            k = min(int(np.searchsorted(s, t - TOL)), s.size - 1)
            who = self._who[k] if abs(s[k] - t) <= TOL else ()
            if not who:
                continue
            senders = [j for j, _ in who]
            M = np.empty((48, len(who)))
            if senders[-1] > 0:
                M[:] = self._messages(X[:, c], p)[:, [max(j - 1, 0) for j in senders]]
            if senders[0] == 0:
                chi0 = X[self._leader, c]
                M[:, 0] = self._m0
                M[0:6, 0] = chi0
                M[42:48, 0] = self._A0 @ chi0
            q, clipped = quantize(M, self.setup.quant)
            self.stats.clipped += clipped
            for (j, tj), col in zip(who, q.T):
                self.sent[(j, tj)] = col
            self.stats.sends += len(who)

    def deliver(self, t, p, x):
        changed = set()
        while self.k < self.d_time.size and self.d_time[self.k] <= t + TOL:
            j, i, ts = int(self.d_sender[self.k]), int(self.d_recv[self.k]), float(self.d_send[self.k])
            m = self.sent.get((j, ts))
            if m is not None and self.replay.offer(i, j, ts, m):
                changed.add((j, i))
            self.stats.deliveries += 1
            self.k += 1
        p, x = p.copy(), x.copy()
        for k, (j, i) in enumerate(self._sampled_links):
            if (j, i) in changed:
                v = self.replay.value(i, j, t, self.setup.hold)
                p[self._held_start + 48 * k: self._held_start + 48 * (k + 1)] = v
                if self._hold_start is not None:
                    off = self._hold_start + 12 * k
                    x[off: off + 6], x[off + 6: off + 12] = v[0:6], v[42:48]
        return p, x

    def finish(self):
        self.stats.dropped_stale = self.replay.dropped
        return self.stats.to_dict()


def _run(name, links_class, monkeypatch):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = load_preset("scaled").with_updates({
            **CONVERGED, **LINKS[name], "navigation.rate_hz": 10.0,
            "navigation.sigma_eta": [0.01, 0.01, 0.002], "solver.method": "bdf",
            "solver.compile": False})
    monkeypatch.setattr(engine, "LinkEvents", links_class)
    W = 0.05 * np.random.default_rng(42).normal(size=(5, 512, 3))
    return engine.simulate(build_network(sc, "experience"), 3.0, weights=W)


@pytest.mark.parametrize("name", sorted(LINKS))
def test_planned_deliveries_equal_the_replay(name, monkeypatch):
    new = _run(name, LinkEvents, monkeypatch)
    old = _run(name, ReplayLinks, monkeypatch)
    assert new.ok and old.ok
    c_new, c_old = dict(new.stats["comms"]), dict(old.stats["comms"])
    for k in ("segment_cpu_s", "cpu_s_per_segment"):
        c_new.pop(k), c_old.pop(k)
    assert c_new == c_old
    assert c_new["deliveries"] > 10
    if name.startswith("stale"):
        assert c_new["dropped_stale"] > 0  # the case the plan must get right
    assert new.held is not None
    # the same packets kept, the same values, the same CVODES calls: the same bits
    for field in ("eta", "chi_hat", "held", "final_state"):
        np.testing.assert_array_equal(getattr(new, field), getattr(old, field), err_msg=field)


def _grid_case(seed: int):
    rng = np.random.default_rng(seed)
    outs = 20.0 + 0.1 * np.arange(1, 201)
    on = rng.choice(outs, size=rng.integers(0, 12), replace=False)
    off = 20.0 + 20.0 * rng.random(rng.integers(0, 6))
    sends = np.unique(np.r_[on, off])
    ends_on = rng.choice(outs[:-1], size=rng.integers(0, 10), replace=False)
    ends_off = 20.0 + 20.0 * rng.random(rng.integers(0, 6))
    bounds = np.unique(np.r_[ends_on, ends_off, outs[-1]])
    starts = np.r_[20.0, bounds[:-1]]
    return starts, bounds, outs, sends


@pytest.mark.parametrize("seed", range(12))
def test_batch_grids_equal_batch_grid(seed):
    starts, bounds, outs, sends = _grid_case(seed)
    grids = BatchGrids(starts, bounds, outs, sends)
    for n, (a, b) in enumerate(zip(starts, bounds)):
        got, want = grids(n), batch_grid(float(a), float(b), outs, sends)
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)  # a slice of the same arrays: exact


def _int16_formula(m, R):
    return np.clip(np.rint(m / R * 32767), -32767, 32767) * (R / 32767)


@pytest.mark.parametrize("shape", [(48,), (48, 1), (48, 7)])
@pytest.mark.parametrize("fmt", ["float64", "float32", "int16"])
def test_quantizer_is_the_wire_format(fmt, shape):
    rng = np.random.default_rng(7)
    ranges = MessageRanges(position=50.0, velocity=2.0, A_hat=1.0, chi_hat_dot=2.0)
    m = rng.normal(scale=3.0, size=shape)
    m.flat[:4] = [np.nan, np.inf, -np.inf, 0.5 / 32767]  # NaN, overflow, a tie at half a step
    q, clipped = Quantizer(QuantSettings(fmt, ranges))(m)
    R = ranges.vector().reshape((48,) + (1,) * (len(shape) - 1))
    if fmt == "int16":
        want, want_clipped = _int16_formula(m, R), int(np.count_nonzero(np.abs(m) > R))
        assert want_clipped > 0
    else:
        want = m.astype(np.float32).astype(float) if fmt == "float32" else m
        want_clipped = 0
    np.testing.assert_array_equal(q, want)  # the same operations in the same order: exact
    assert clipped == want_clipped
    np.testing.assert_array_equal(quantize(m, QuantSettings(fmt, ranges))[0], want)


def test_the_noise_table_drawn_at_once_is_the_grown_one():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = load_preset("scaled").with_updates({"navigation.rate_hz": 10.0,
                                                  "navigation.sigma_eta": [0.01, 0.01, 0.002]})
    t = np.linspace(0.0, 900.0, 4001)
    grown = build_network(sc, "experience").inputs
    for end in (50.0, 300.0, 900.0):  # doubles as it goes
        grown.noise_at([end])
    once = build_network(sc, "experience").inputs
    once.reserve(900.0, grow=1.0)
    assert once.reserve(0.0).time[-1] == pytest.approx(900.0)  # no second draw
    np.testing.assert_array_equal(once.noise_at(t), grown.noise_at(t))  # prefix-consistent
