"""The sea and the link of a run, recomputed after it (issue 27, item 7): the same seeded
values the run used, the held estimates the engine recorded, and the report that shows them."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from formlearn_sym.network.assembly import build_network
from formlearn_sym.results.environment import NOISE_UNITS, link_signals, sea_signals
from formlearn_sym.solver.engine import simulate

SEA = {"current.velocity": [0.1, 0.05], "current.gm_sigma": [0.02, 0.02],
       "current.sin_amplitude": [[0.03, 0.01]], "current.sin_period_s": [120.0],
       "waves.frequency": [0.3, 0.7], "waves.amplitude": [[20.0, 10.0, 2.0], [5.0, 5.0, 0.5]],
       "navigation.rate_hz": 10.0, "navigation.sigma_eta": [0.01, 0.01, 0.002],
       "navigation.sigma_nu": [0.005, 0.005, 0.001]}


@pytest.fixture(scope="module")
def at_sea(scaled):
    sc = scaled.with_updates(SEA)
    return sc, build_network(sc, "learning")


def test_the_current_is_the_run_s_realisation(at_sea):
    # the network's parametric kernel with its held Gauss-Markov piece (what the run
    # integrated) against the realisation's own spline: the pieces equal it to round-off
    from formlearn_sym.network.kernels import current_horizon
    from formlearn_sym.sea.current import current_signal

    sc, net = at_sea
    t = np.linspace(0.0, 700.0, 1401)
    sea = sea_signals(net, t)
    ref = current_signal(sc.current, current_horizon(sc)).function()
    want = np.asarray(ref.map(t.size)(t[None, :])[0]).T
    np.testing.assert_allclose(sea.current, want, rtol=0, atol=1e-12)  # m/s; 3e-17 measured
    assert 0.05 < np.linalg.norm(sea.current, axis=1).mean() < 0.2


def test_the_wave_force_is_what_the_network_was_given(at_sea):
    from formlearn_sym.network.params import number_values

    sc, net = at_sea
    t = np.linspace(0.0, 60.0, 601)
    sea = sea_signals(net, t)
    v = number_values(sc)["waves"]
    K = v.size // 7
    a_cos, om, a_sin = v[:3 * K].reshape(3, K, order="F"), v[3 * K:4 * K], v[4 * K:].reshape(3, K, order="F")
    f = net.kernels["wave_force"]  # the kernel the network evaluates, with its numbers
    want = np.array([np.asarray(f(x, a_cos, om, a_sin)).ravel() for x in t])
    np.testing.assert_allclose(sea.wave_force, want, rtol=0, atol=1e-12)  # N; the same sums
    # over many periods the RMS is the amplitudes' sqrt(sum a^2 / 2) (sinusoids, distinct w)
    long = sea_signals(net, np.linspace(0.0, 2000.0, 40001)).summary()["wave_force"]["rms"]
    np.testing.assert_allclose(long, np.sqrt([(400 + 25) / 2, (100 + 25) / 2, (4 + 0.25) / 2]),
                               rtol=0.02)  # finite window: a few per cent


def test_the_navigation_noise_is_the_seeded_table(at_sea):
    from formlearn_sym.sea.navigation import noise_table

    sc, net = at_sea
    t = np.linspace(0.0, 30.0, 301)
    sea = sea_signals(net, t)
    tab = noise_table(sc.navigation, [a.id for a in sc.agents], 100.0)
    np.testing.assert_array_equal(sea.noise, tab.at(t))
    s = sea.summary()["noise"]
    assert s["units"] == [u for _, u in NOISE_UNITS]
    np.testing.assert_allclose(s["rms"], [0.01, 0.01, 0.002, 0.005, 0.005, 0.001], rtol=0.25)


def test_still_water_has_no_sea(scaled):
    assert sea_signals(build_network(scaled, "learning"), np.linspace(0, 1, 3)) is None


def _link_run(scaled, hold):
    sc = scaled.with_updates({"comms.periods": 1.0, "comms.delay": 0.0, "comms.hold": hold,
                              "comms.loss": {"model": "bernoulli", "p": 0.2},
                              "leader.estimates0": "converged",
                              "solver.method": "adams", "solver.compile": False})
    net = build_network(sc, "oracle")
    return net, simulate(net, 6.0)


@pytest.mark.parametrize("hold", ["zoh", "propagate"])
def test_held_estimates_are_recorded_and_their_error_is_the_link_s(scaled, hold):
    net, res = _link_run(scaled, hold)
    assert res.ok and res.held is not None
    assert res.held.shape == (res.time.size, len(net.links.sampled), 6)
    link = link_signals(net, res)
    s = link.summary()
    # the same seeded events the run applied
    assert s["delivered"] == res.stats["comms"]["deliveries"]
    assert s["lost"] == res.stats["comms"]["lost"] and s["lost"] > 0
    err = link.held_error
    on = np.isclose(np.mod(res.time, 1.0), 0.0) & (res.time > 0)
    received = np.zeros_like(err, dtype=bool)  # delivered at that instant (delay 0)
    for k, (j, i) in enumerate(link.links):
        d = link.deliver[(link.sender == j) & (link.receiver == i) & (link.outcome == 0)]
        received[:, k] = np.isin(np.round(res.time, 9), np.round(d, 9))
    # right-continuous: at a delivery the receiver holds the sender's estimate of that
    # instant (float64 messages, no delay): the error is round-off
    assert received[on].any() and np.abs(err[received]).max() < 1e-9
    if hold == "zoh":
        # between deliveries the held estimate falls behind the moving leader (|v| = 2 m/s)
        assert err[~on].max() > 0.5
    else:
        # propagated with the (converged) A_hat from its stamp: it keeps up
        assert err.max() < 1e-4


def test_ideal_links_have_no_link(scaled):
    res = simulate(build_network(scaled.with_updates({"solver.method": "adams",
                                                      "solver.compile": False}), "oracle"), 0.5)
    assert res.held is None and "held" not in res.arrays()


def _summary_with(sea=None, link=None):
    s = {"scenario": "s", "status": "ok", "n_agents": 1, "learning": {"status": "ok",
         "duration_s": 10.0, "wall_s": 1.0, "solver": {"method": "lowrank", "nsteps": 10,
                                                      "nniters": 0, "wall_s": 0.5}}}
    if sea:
        s["sea"] = sea
    if link:
        s["link"] = link
    return s


def test_report_shows_the_sea_the_link_and_the_check():
    from formlearn_sym.results.report import render_run_report

    sea = {"phase": "learning", "duration_s": 10.0,
           "current": {"mean_m_s": [0.1, 0.05], "speed_mean_m_s": 0.11, "speed_max_m_s": 0.14},
           "wave_force": {"rms": [14.6, 7.9, 1.46], "max_abs": [25, 15, 2.5], "units": ["N", "N", "N m"]},
           "noise": {"channels": ["x", "y", "psi", "u", "v", "r"], "units": ["m", "m", "rad", "m/s", "m/s", "rad/s"],
                     "rms": [0.01] * 6, "max_abs": [0.03] * 6}}
    link = {"phase": "learning", "hold": "propagate", "packets": 780, "delivered": 644, "lost": 136,
            "outage": 0, "loss_fraction": 0.174, "delay_mean_s": 0.5, "delay_max_s": 0.5,
            "spectral_radius": 0.006738,
            "links": [{"sender": 0, "receiver": 1, "sent": 130, "delivered": 116, "lost": 14,
                       "outage": 0, "held_error_rms_m": 0.0128, "held_error_max_m": 0.0208}]}
    check = {"ok": False, "verdicts": [
        {"part": "thrust", "title": "Thrust        tau_ref", "kind": "necessary", "verdict": "INFO",
         "rule": "cannot fail here: no thrust limit is set", "result": "largest need 5"}],
        "failures": [{"condition": "lower_layer.local_stability", "message": "grows"}],
        "warnings": [], "elapsed_s": 0.8}
    html = render_run_report(_summary_with(sea, link), check=check)
    text = re.sub(r"<[^>]+>", " ", html)
    assert 'id="sea"' in html and 'id="link"' in html and 'id="verdicts"' in html
    for want in ("current v c (earth frame)", "m/s", "wave force τ w", "N m", "rad/s",
                 "780 packets sent", "644 delivered", "136 lost", "17.4 %", "0.006738",
                 "below 1: the sampled observer is stable", "0 → 1", "0.0128",
                 "Thrust tau_ref", "cannot fail here", "lower_layer.local_stability"):
        assert want in " ".join(text.split()), want
    # the solver table: no CVODES-only zero for the low-rank method, each statistic explained
    assert ">nsteps<" in html and "integrator steps" in html and ">nniters<" not in html
    mixed = _summary_with()
    mixed["experience"] = dict(mixed["learning"], solver={"method": "bdf", "nniters": 7})
    html = render_run_report(mixed)
    assert ">nniters<" in html and "n/a (lowrank)" in html and "Newton iterations" in html
    # an ideal run in still water has neither section
    plain = render_run_report(_summary_with(), check=check)
    assert 'id="sea"' not in plain and 'id="link"' not in plain and 'id="verdicts"' in plain


@pytest.mark.slow  # learns 70 s at sea over a link, with figures (~1 min with its compile)
def test_a_run_at_sea_over_a_link_reports_both(tmp_path, scaled):
    from formlearn_sym.run.pipeline import run_files, run_pipeline

    sc = scaled.with_updates({**SEA, "comms.periods": 1.0, "comms.delay": 0.5,
                              "comms.hold": "propagate", "leader.estimates0": "converged",
                              "phases.window_periods": 1.0})
    out = tmp_path / "run"
    res = run_pipeline(sc, out, duration=70.0, experience_duration=5.0, progress=False,
                       log=lambda *a: None)
    s = json.loads((out / "summary.json").read_text())
    assert s["sea"]["wave_force"]["units"] == ["N", "N", "N m"] and s["link"]["delivered"] > 0
    assert 0 < s["link"]["spectral_radius"] < 1
    names = {p.name for p in (out / "figures").glob("*.png")}
    assert {"fig11_sea.png", "fig12_link.png"} <= names
    html = (out / "report.html").read_text()
    assert 'id="fig11_sea"' in html and 'id="fig12_link"' in html and 'id="verdicts"' in html
    check = json.loads((out / "check.json").read_text())
    assert [v["part"] for v in check["verdicts"]][-1] == "comms"
    assert res.files == run_files(out) and len(res.files) == 5 + len(names) + 1
