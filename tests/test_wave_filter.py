"""``[wave_filter]`` (issue 29): the kernels against hand-computed responses, the wiring into
the network, the Newton Jacobian, the integrators, ``formlearn check``'s part.

Kernels: the resonator driven by a sinusoid at its own frequency grows like t/2 (the closed
form of ċ = iωc + sin ωt) and with leakage settles on the forced response; in a loop
m ż = −k z − τ̂_w + a cos(ωt + φ) it cancels the disturbance (the internal-model
property). The notch's steady-state gain is ζ_z/ζ at ω and |ω² − w² + 2iζ_zωw| /
|ω² − w² + 2iζωw| elsewhere, in its input- and derivative-driven forms. Network: each
variant changes the lower block exactly as its formulas say at a random point, and with
the filter off (any other field set) the network is the paper's.
"""

from __future__ import annotations

import math
import warnings

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from formlearn_sym.check.wave_filter import (WaveFilterCheckReport, check_wave_filter,
                                             wave_filter_block_function)
from formlearn_sym.errors import ScenarioError
from formlearn_sym.lower.rbf import rbf_function
from formlearn_sym.network.assembly import build_network
from formlearn_sym.network.kernels import kernel_functions
from formlearn_sym.network.lower import lower_function
from formlearn_sym.scenario import scenario_to_dict
from formlearn_sym.scenario.sea import WaveFilter, Waves
from formlearn_sym.sea import wave_filter as wf
from formlearn_sym.solver.compile import compiler_available
from formlearn_sym.solver.engine import simulate
from formlearn_sym.solver.newton import newton_jacobian_function

FREQS = [0.3, 0.7, 1.3]
WAVES = {"waves.amplitude": [[20.0, 20.0, 2.0]] * 3, "waves.frequency": FREQS}


def _on(variant: str, **fields) -> dict:
    return {"wave_filter.enabled": True, "wave_filter.variant": variant,
            "wave_filter.frequency": FREQS, **{f"wave_filter.{k}": v for k, v in fields.items()}}


def _integrate(rhs, x0, T: float, n: int = 1) -> np.ndarray:
    """x(T) of ẋ = rhs(x, t) by CVODES at rtol 1e-12 (the state carries t as its last entry);
    ``n`` > 1 returns the n samples of the last ``T/10`` instead."""
    x = ca.MX.sym("x", len(x0) + 1)
    dae = {"x": x, "ode": ca.vertcat(rhs(x[:-1], x[-1]), 1.0)}
    grid = np.linspace(0.9 * T, T, n) if n > 1 else np.array([T])
    F = ca.integrator("f", "cvodes", dae, 0.0, grid, {"abstol": 1e-13, "reltol": 1e-12,
                                                      "max_num_steps": 10 ** 6})
    return np.asarray(F(x0=np.r_[x0, 0.0])["xf"])[:-1]


def _amplitude(t: np.ndarray, y: np.ndarray, w: float) -> float:
    """|Fourier coefficient| of y at w over whole periods of t (an exact sinusoid: its amplitude)."""
    return float(abs(2 * np.mean(y * np.exp(-1j * w * t))))


# ----------------------------------------------------------------------------- kernels

def test_resonator_driven_at_its_frequency_grows_like_the_closed_form():
    """c = q + ip obeys ċ = iωc + u; for u = b sin ωt from rest
    c(t) = b e^{iωt} [(1 − cos 2ωt)/(4ω) − i t/2 + i sin(2ωt)/(4ω)] (hand integration)."""
    w, b = 0.7, np.array([1.0, -2.0, 0.5])
    f = wf.harmonic_rate_function(1)
    x = _integrate(lambda q, t: f(b * ca.sin(w * t), q, w, 0.0), np.zeros(6), 23.0).ravel()
    t = 23.0
    c = np.exp(1j * w * t) * ((1 - np.cos(2 * w * t)) / (4 * w) - 1j * t / 2
                              + 1j * np.sin(2 * w * t) / (4 * w))
    # CVODES at rtol 1e-12 over ~30 oscillations: a global error of ~1e-10 relative (measured
    # 7e-11); 1e-9 relative leaves room, a wrong sign or frequency is off by O(1)
    assert_allclose(x[0:3], b * c.real, rtol=1e-9, atol=1e-9)
    assert_allclose(x[3:6], b * c.imag, rtol=1e-9, atol=1e-9)


def test_resonator_with_leakage_settles_on_the_forced_response():
    """ċ = (iω − λ)c + sin ωt: c → (1/2i)[e^{iωt}/λ − e^{−iωt}/(λ − 2iω)] once e^{−λt} ≪ 1."""
    w, lam, t = 1.3, 0.5, 70.0  # e^{-35}: the transient is below round-off
    f = wf.harmonic_rate_function(1)
    x = _integrate(lambda q, tt: f(ca.sin(w * tt) * ca.DM.ones(3), q, w, lam), np.zeros(6), t).ravel()
    c = (np.exp(1j * w * t) / lam - np.exp(-1j * w * t) / (lam - 2j * w)) / 2j
    # CVODES at rtol 1e-12 over 70 s of |c| ≈ 1/λ = 2: a global error of ~1e-10
    assert_allclose(x[0:3], c.real, rtol=0, atol=1e-9)
    assert_allclose(x[3:6], c.imag, rtol=0, atol=1e-9)


def test_resonator_output_is_g_K2_times_the_sum_of_q():
    rng = np.random.default_rng(1)
    q = rng.normal(size=12)
    K2 = np.array([[50.0, 1.0, 0.0], [1.0, 40.0, 2.0], [0.0, 2.0, 30.0]])
    out = np.asarray(wf.harmonic_output_function(2)(q, K2, 0.3)).ravel()
    # the same products and sums in CasADi's order: a few ulp
    assert_allclose(out, 0.3 * K2 @ (q[0:3] + q[6:9]), rtol=1e-15)


@pytest.mark.parametrize("omega,phase", [(0.3, 0.4), (1.3, -2.0)])
def test_resonator_in_a_loop_cancels_the_sinusoid(omega, phase):
    """m ż = −k z − g k q + a cos(ωt + φ), the resonator on z: z → 0 and τ̂_w = g k q → the
    disturbance (internal model). The slowest closed-loop root of
    s³ + (k/m)s² + (ω² + g k/m)s + (k/m)ω² (hand: Routh, stable for g > 0) sets the decay."""
    m, k, g, a = 25.8, 50.0, 0.3, 20.0
    rate = -max(np.roots([1.0, k / m, omega ** 2 + g * k / m, k / m * omega ** 2]).real)
    T = 40.0 / rate  # e^{-40}: every transient gone
    f = wf.harmonic_rate_function(1)

    def rhs(x, t):
        z, q = x[0], x[1:7]
        tau_hat = g * k * q[0]
        return ca.vertcat((-k * z - tau_hat + a * ca.cos(omega * t + phase)) / m,
                          f(ca.repmat(z, 3, 1), q, omega, 0.0))

    X = _integrate(rhs, np.zeros(7), T, n=400)
    tt = np.linspace(0.9 * T, T, 400)
    assert np.max(np.abs(X[0])) < 1e-8 * a / k
    # the transients are e^-40 ≈ 4e-18 of a; what is left is CVODES' global error at rtol
    # 1e-12 over ~40/rate s of the stiff loop, amplified by g k: measured below 1e-8 a
    assert_allclose(g * k * X[1], a * np.cos(omega * tt + phase), rtol=0, atol=1e-7 * a)


@pytest.mark.parametrize("lam", [0.0, 0.3])
def test_resonator_step_is_exact_for_a_held_error(lam):
    """One sample period with z2 held: the continuous resonators integrated by CVODES, and
    by hand at λ = 0: q⁺ = cos(ωh) q − sin(ωh) p + sin(ωh)/ω z2, p⁺ = sin(ωh) q + cos(ωh) p
    + (1 − cos ωh)/ω z2."""
    rng = np.random.default_rng(2)
    q, z2, om, h = rng.normal(size=12), rng.normal(size=3), np.array([0.3, 1.3]), 0.7
    got = np.asarray(wf.harmonic_step_function(2)(q, z2, om, lam, h)).ravel()
    rate = wf.harmonic_rate_function(2)
    ref = _integrate(lambda x, t: rate(z2, x, om, lam), q, h).ravel()
    assert_allclose(got, ref, rtol=0, atol=1e-10)  # CVODES at rtol 1e-12: a few 1e-11 globally
    if lam == 0:
        for j, w in enumerate(om):
            qj, pj = q[6 * j: 6 * j + 3], q[6 * j + 3: 6 * j + 6]
            c, s = math.cos(w * h), math.sin(w * h)
            # the same closed form in another order of operations: a few ulp of O(1) values
            assert_allclose(got[6 * j: 6 * j + 3], c * qj - s * pj + s / w * z2, rtol=1e-14, atol=1e-15)
            assert_allclose(got[6 * j + 3: 6 * j + 6], s * qj + c * pj + (1 - c) / w * z2, rtol=1e-14,
                            atol=1e-15)


def _notch_gain(omega, zeta, zeta_z, w) -> float:
    return abs(omega ** 2 - w ** 2 + 2j * zeta_z * omega * w) / abs(omega ** 2 - w ** 2 + 2j * zeta * omega * w)


@pytest.mark.parametrize("depth", [0.0, 0.1])
@pytest.mark.parametrize("ratio", [1.0, 1 / 3, 3.0])
def test_notch_gain_at_its_frequency_and_away(depth, ratio):
    """Steady-state amplitude of the input-driven notch for u = sin(wt): ζ_z/ζ at w = ω, the
    hand formula elsewhere (ω = 1, ζ = 0.5: at ω/3, 0.8889/0.9493 = 0.9363 without depth)."""
    omega, zeta, w = 1.0, 0.5, ratio
    f = wf.notch_function(1, 1)
    P = 2 * math.pi / w
    T = 10 * math.ceil(8.0 / P) * P  # ≥ 80 s (transient e^{-ζωT} ≤ e^{-40}); last tenth whole periods
    n = 2001
    X = _integrate(lambda x, t: f(ca.sin(w * t), x, omega, zeta, depth)[1], np.zeros(2), T, n)
    tt = np.linspace(0.9 * T, T, n)
    y = np.sin(w * tt) - 2 * (zeta - depth) * omega * X[1]
    expected = _notch_gain(omega, zeta, depth, w)
    if ratio == 1 / 3 and depth == 0:
        assert expected == pytest.approx(0.93633, abs=1e-5)  # the docstring's hand value
    assert _amplitude(tt[:-1], y[:-1], w) == pytest.approx(expected, abs=2e-6)
    assert abs(wf.notch_response([omega], zeta, depth, [w])[0]) == pytest.approx(expected, rel=1e-12)


def test_derivative_driven_notch_has_the_same_response_and_no_start_transient():
    """The measurement form (driven by u̇): the same gains as the input-driven notch on a
    cascade of two, and y(0) = u(0) from rest (a deviation present at t = 0 passes)."""
    om, zeta, depth = np.array([0.5, 1.5]), 0.3, 0.0
    out, rate = wf.notch_output_function(2, 1), wf.notch_rate_function(2, 1)
    assert float(out(2.5, np.zeros(4), om, zeta, depth)) == 2.5
    for w in (0.5, 1.0, 1.5):
        T = 2 * math.pi / w * 60
        n = 3001
        X = _integrate(lambda x, t: rate(w * ca.cos(w * t), x, om, zeta, depth), np.zeros(4), T, n)
        tt = np.linspace(0.9 * T, T, n)
        y = np.array([float(out(math.sin(w * s), X[:, i], om, zeta, depth)) for i, s in enumerate(tt)])
        expected = _notch_gain(0.5, zeta, depth, w) * _notch_gain(1.5, zeta, depth, w)
        assert _amplitude(tt[:-1], y[:-1], w) == pytest.approx(expected, abs=2e-6)


def test_reference_frame_by_hand():
    rng = np.random.default_rng(4)
    r, rd, rdd, d = (rng.normal(size=3) for _ in range(4))
    eta_d, eta_d_dot, nu_d, nu_d_dot = (np.asarray(v).ravel() for v in
                                        wf.reference_frame_function()(r, rd, rdd, d))
    psi = r[2] + d[2]
    J = lambda p: np.array([[np.cos(p), -np.sin(p), 0], [np.sin(p), np.cos(p), 0], [0, 0, 1.0]])  # noqa: E731
    # the same sums and the rotation's products: ulp-level
    assert_allclose(eta_d, r + d, rtol=1e-15)
    assert_allclose(eta_d_dot, rd, rtol=1e-15)
    assert_allclose(nu_d, J(psi).T @ rd, rtol=1e-14)
    # ν̇_d against a central difference along r(t) = r + rd t + rdd t²/2 (error O(h²) ≈ 1e-10)
    h = 1e-5
    nd = lambda t: J(psi + rd[2] * t + rdd[2] * t * t / 2).T @ (rd + rdd * t)  # noqa: E731
    assert_allclose(nu_d_dot, (nd(h) - nd(-h)) / (2 * h), rtol=0, atol=1e-8)


# ----------------------------------------------------------------------------- scenario

def test_filter_is_off_by_default_and_not_written(scaled):
    assert not scaled.wave_filtered and scaled.wave_filter == WaveFilter()
    assert "wave_filter" not in scenario_to_dict(scaled)
    assert build_network(scaled).layout.extra_fields == ()


def test_frequencies_from_the_waves_or_given():
    sines = Waves(amplitude=((1.0, 0, 0), (0.0, 0.0, 0.0), (2.0, 0, 0), (1.0, 1, 0)),
                  frequency=(1.3, 0.5, 0.3, 1.3))
    assert WaveFilter(enabled=True).frequencies(sines) == (0.3, 1.3)  # distinct, sorted, a ≠ 0
    spec = Waves(spectrum="jonswap", Hs=1.0, Tp=8.0, gain=(1.0, 1.0, 0.1))
    assert WaveFilter(enabled=True).frequencies(spec) == (2 * math.pi / 8.0,)
    assert WaveFilter(enabled=True, frequency=(0.2,)).frequencies(sines) == (0.2,)
    assert WaveFilter(enabled=True).frequencies(Waves()) == ()


@pytest.mark.parametrize("update,path", [
    ({"wave_filter.enabled": True}, "wave_filter.frequency"),
    ({"wave_filter.depth": 0.2}, "wave_filter.depth"),
    ({"wave_filter.frequency": [0.3, 0.3]}, "wave_filter.frequency"),
    ({"wave_filter.variant": "kalman"}, "wave_filter.variant"),
    ({"wave_filter.gain": 0.0}, "wave_filter.gain"),
])
def test_bad_filter_settings_name_the_field(scaled, update, path):
    with pytest.raises(ScenarioError) as err:
        scaled.with_updates(update)
    assert err.value.path == path


# ----------------------------------------------------------------------------- network

def _filtered(scaled, variant):
    return scaled.with_updates({**WAVES, **_on(variant, damping=0.3, depth=0.05, gain=0.7,
                                               leakage=0.02)})


@pytest.fixture(scope="module", params=["harmonic", "training", "measurement"])
def nets(request, scaled):
    sc = _filtered(scaled, request.param)
    return request.param, sc, build_network(sc, "learning"), build_network(sc.with_updates(
        {"wave_filter.enabled": False}), "learning")


def _point(sc, n_f, seed=3):
    rng = np.random.default_rng(seed)
    N, nn = sc.n_agents, sc.lattice.size
    L = np.vstack([rng.normal(0, 2, (2, N)), rng.uniform(-1, 1, (1, N)), rng.normal(0, 0.3, (3, N)),
                   rng.normal(0, 0.5, (n_f, N))])
    return L, rng.normal(0, 1, (9, N)), rng.normal(0, 0.05, (nn, 3 * N)), rng.normal(0, 5, (3, N))


def _given_ws(sc, net):
    """The lower block with ŴᵀS an input (what the low-rank loop calls)."""
    return lower_function(sc, kernel_functions(sc), net.param_layout, None, given_ws=True)


def test_layout_and_parameters(nets):
    variant, sc, net, plain = nets
    per = {"harmonic": 6, "training": 6, "measurement": 12}[variant]
    assert net.layout.extra_fields == (("wave_filter", per * 3),)
    assert net.layout.size == plain.layout.size + per * 3 * sc.n_agents
    p = net.params()
    assert_array_equal(p[net.p_slice("wave_filter")], FREQS + [0.3, 0.05, 0.7, 0.02])
    assert np.all(net.initial_state()[net.layout.agents_stop: net.layout.leader.start] == 0)


def test_each_variant_changes_the_lower_block_by_its_formula(nets):
    variant, sc, net, plain = nets
    N = sc.n_agents
    n_f = dict(net.layout.extra_fields)["wave_filter"]
    L, R, _, WS = _point(sc, n_f)
    pn = net.params()[net.param_layout.n_weights:]
    pn0 = plain.params()[plain.param_layout.n_weights:]
    out = {k: np.asarray(v) for k, v in _given_ws(sc, net)(lower=L, refs=R, WS_in=WS, pn=pn).items()}
    f0 = _given_ws(plain.scenario, plain)
    ref = {k: np.asarray(v) for k, v in f0(lower=L[0:6], refs=R, WS_in=WS, pn=pn0).items()}
    x, (zeta, depth, g, lam) = L[6:], (0.3, 0.05, 0.7, 0.02)
    # each comparison is one formula evaluated by hand and by the graph in another order of
    # its O(1–100) terms: rounding of a few ulp of the largest (1e-13..1e-10 as they grow
    # with K2 and M^-1); a wrong term or sign is off by O(1)
    if variant == "harmonic":  # τ − g K2 Σq; q̇ = −λq − ωp + z2, ṗ = ωq − λp
        K2 = np.asarray(sc.gains.K2)
        for k, a in enumerate(sc.agents):
            q = x[:, k].reshape(3, 6)
            dtau = -g * K2 @ q[:, 0:3].sum(axis=0)
            assert_allclose(out["tau"][:, k], ref["tau"][:, k] + dtau, rtol=1e-12, atol=1e-10)
            assert_allclose(out["lower_dot"][3:6, k] - ref["lower_dot"][3:6, k],
                            np.linalg.solve(a.hydro.mass_matrix(), dtau), rtol=1e-10, atol=1e-10)
            z2 = out["z2"][:, k]
            for j, w in enumerate(FREQS):
                assert_allclose(out["lower_dot"][6 + 6 * j: 9 + 6 * j, k],
                                -lam * q[j, 0:3] - w * q[j, 3:6] + z2, rtol=1e-13, atol=1e-13)
                assert_allclose(out["lower_dot"][9 + 6 * j: 12 + 6 * j, k],
                                w * q[j, 0:3] - lam * q[j, 3:6], rtol=1e-13, atol=1e-13)
    elif variant == "training":  # (16) unchanged; (17) trains on the notched z2
        assert_allclose(out["tau"], ref["tau"], rtol=0, atol=0)
        v = ref["z2"].copy()
        for j, w in enumerate(FREQS):
            x1, x2 = x[6 * j: 6 * j + 3], x[6 * j + 3: 6 * j + 6]
            assert_allclose(out["lower_dot"][6 + 6 * j: 12 + 6 * j],
                            np.vstack([x2, -w * w * x1 - 2 * zeta * w * x2 + v]), rtol=1e-12, atol=1e-12)
            v = v - 2 * (zeta - depth) * w * x2
        assert_allclose(out["z2_train"], v, rtol=1e-13, atol=1e-13)
    else:  # (16) reads η_d + y_η, ν_d + y_ν
        fr = wf.reference_frame_function()
        off = np.array([a.offset for a in sc.agents], float).T
        etas, nus = np.zeros((3, N)), np.zeros((3, N))
        for k in range(N):
            eta_d, _, nu_d, _ = (np.asarray(v).ravel() for v in fr(R[0:3, k], R[3:6, k], R[6:9, k], off[:, k]))
            y = np.r_[L[0:3, k] - eta_d, L[3:6, k] - nu_d]
            for j, w in enumerate(FREQS):
                y = y - 2 * (zeta - depth) * w * x[12 * j: 12 * j + 6, k]
            etas[:, k], nus[:, k] = eta_d + y[0:3], nu_d + y[3:6]
        # the plain controller at the filtered measurement, the same ŴᵀS
        alt = {k: np.asarray(v) for k, v in f0(lower=np.vstack([etas, nus]), refs=R, WS_in=WS, pn=pn0).items()}
        # τ is K2-scaled (|τ| up to 250 N here): atol 1e-9 is 4e-12 of it
        assert_allclose(out["tau"], alt["tau"], rtol=1e-12, atol=1e-9)
        assert_allclose(out["z2_train"], alt["z2"], rtol=1e-12, atol=1e-12)


def test_training_variant_trains_the_weights_on_the_notched_error(scaled):
    sc = _filtered(scaled, "training")
    net = build_network(sc, "learning")
    lay = net.layout
    x = net.initial_state() + 0.1 * np.random.default_rng(5).normal(size=lay.size)
    p = net.params()
    xd = np.asarray(net.rhs(x, p, 0.0)).ravel()
    outs = net.outputs(x=x, p=p, t=0.0)
    z2 = np.asarray(outs["z2"])[:, 0]
    xf = x[lay.extra(1)]
    v = z2.copy()
    for j, w in enumerate(FREQS):
        v = v - 2 * (0.3 - 0.05) * w * xf[6 * j + 3: 6 * j + 6]
    S1 = np.asarray(rbf_function(sc.lattice)(x[lay.field(1, "nu")])).ravel()
    W1 = x[lay.weights(1)].reshape(sc.lattice.size, 3, order="F")
    g = sc.gains
    expected = -g.Gamma * (np.outer(S1, v) + g.sigma * W1)
    # law (17) by hand with the network's own S: the same products (measured equal to the
    # bit); rtol 1e-10 of |Ŵ̇| ≈ 1e-5 would still catch a wrong term or sign
    assert_allclose(xd[lay.weights(1)], expected.ravel(order="F"), rtol=1e-10, atol=1e-12)


def test_filter_off_is_the_paper_network(scaled):
    """Off, with every other field set: the same layout, p and right-hand side bit for bit."""
    off = scaled.with_updates({"wave_filter.variant": "training", "wave_filter.gain": 2.0,
                               "wave_filter.frequency": [0.5]})
    a, b = build_network(scaled), build_network(off)
    assert a.layout == b.layout and a.param_layout == b.param_layout
    x = a.initial_state() + 0.1 * np.random.default_rng(0).normal(size=a.layout.size)
    assert_array_equal(np.asarray(a.rhs(x, a.params())), np.asarray(b.rhs(x, b.params())))


@pytest.mark.parametrize("variant,mode", [
    ("harmonic", "experience"), ("training", "experience"),
    ("measurement", "experience"),  # AD of the whole learning rhs on the VM takes 15-20 s:
    pytest.param("harmonic", "learning", marks=pytest.mark.slow),
    pytest.param("training", "learning", marks=pytest.mark.slow),
    pytest.param("measurement", "learning", marks=pytest.mark.slow)])
def test_newton_jacobian_is_exact_with_the_filter(scaled, variant, mode):
    net = build_network(_filtered(scaled, variant), mode)
    rng = np.random.default_rng(7)
    x = net.initial_state() + 0.2 * rng.normal(size=net.layout.size)
    p = net.params(0.05 * rng.normal(size=(5, 512, 3)) if mode == "experience" else None)
    p = net.params_at(p, 12.5)
    t = 0.31
    lay = net.layout
    nw, n = lay.n_weights, lay.size
    xa, xw = ca.MX.sym("xa", n - nw), ca.MX.sym("xw", nw)
    ps, ts = ca.MX.sym("p", net.n_params), ca.MX.sym("t")
    ref = ca.Function("ref", [xa, xw, ps, ts], [ca.jacobian(net.rhs(ca.vertcat(xw, xa), ps, ts)[nw:], xa)])
    ref = np.asarray(ref(x[nw:], x[:nw], p, t).full())
    J = ca.DM(newton_jacobian_function(net)(x, p, t)).full()
    # AD of the same graph on both sides: the filter's block and its coupling to (η, ν)
    assert_allclose(J[nw:, nw:], ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    e = lay.extra(1)
    assert np.any(J[e, e] != 0)  # the filter's own block is in the Newton matrix


# ----------------------------------------------------------------------------- integrators

T_AGREE, RTOL, ATOL = 2.0, 1e-9, 1e-11


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
# every variant slow: two integrations at rtol 1e-9, bdf on the VM (~35 s); CI runs -m slow
@pytest.mark.parametrize("variant", [
    pytest.param("harmonic", marks=pytest.mark.slow), pytest.param("training", marks=pytest.mark.slow),
    pytest.param("measurement", marks=pytest.mark.slow)])
def test_lowrank_and_bdf_agree_with_the_filter(scaled, variant):
    """The bound of tests/test_engine_combinations.py: (n_lowrank + n_bdf) e^{T} (atol +
    rtol max|η|); a filter wired into one integrator only moves η by millimetres."""
    runs = {}
    for method in ("lowrank", "bdf"):
        sc = scaled.with_updates({**WAVES, **_on(variant, gain=3.0, damping=0.5),
                                  "solver.method": method, "solver.compile": False,
                                  "solver.rtol": RTOL, "solver.atol": ATOL})
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # no fallback off the fast path
            runs[method] = simulate(build_network(sc, "learning"), T_AGREE)
        assert runs[method].ok and runs[method].stats["method"] == method
    a, b = runs["lowrank"], runs["bdf"]
    bound = (a.stats["nsteps"] + b.stats["nsteps"]) * math.exp(T_AGREE) * (
        ATOL + RTOL * float(np.abs(np.concatenate([a.eta, b.eta])).max()))
    assert float(np.abs(a.eta - b.eta).max()) <= bound


# ----------------------------------------------------------------------------- check

def test_check_eigenvalues_at_rest_are_the_hand_built_linear_loop(scaled):
    """At a reference at rest (ψ = 0, ν = 0, no waves) with ŴᵀS = F the closed loop is the
    linear error system ż1 = −K1 z1 + z2, M ż2 = −z1 − K2 z2 − g K2 Σ q_j with the
    resonators q̇_j = −ω_j p_j + z2, ṗ_j = ω_j q_j (the state map (η, ν) → (z1, z2) is a
    diffeomorphism with identity derivative there, so the eigenvalues are the same)."""
    sc = scaled.with_updates(_on("harmonic"))
    N = sc.n_agents
    f = wave_filter_block_function(sc)
    off = np.array([a.offset for a in sc.agents], float).T
    J = np.asarray(f(off, np.zeros((3, N)), np.zeros((3, N)), np.zeros((3, N)), np.zeros((3, N)),
                     np.zeros((18, N)))[0])
    K1, K2, g = np.asarray(sc.gains.K1), np.asarray(sc.gains.K2), 0.3
    for k, a in enumerate(sc.agents):
        Mi = np.linalg.inv(a.hydro.mass_matrix())
        A = np.zeros((24, 24))
        A[0:3, 0:3], A[0:3, 3:6] = -K1, np.eye(3)
        A[3:6, 0:3], A[3:6, 3:6] = -Mi, -Mi @ K2
        for j, w in enumerate(FREQS):
            q, pj = 6 + 6 * j, 9 + 6 * j
            A[3:6, q:q + 3] = -g * Mi @ K2
            A[q:q + 3, 3:6], A[q:q + 3, pj:pj + 3], A[pj:pj + 3, q:q + 3] = np.eye(3), -w * np.eye(3), w * np.eye(3)
        got = np.sort_complex(np.linalg.eigvals(J[:, 24 * k: 24 * (k + 1)]))
        # eigenvalues of two equal 24×24 matrices (|λ| ≲ 20 1/s) by LAPACK: measured 4e-14
        # apart; sort_complex pairs them, a wrong entry moves one by O(0.1)
        assert_allclose(got, np.sort_complex(np.linalg.eigvals(A)), rtol=0, atol=1e-9)


def test_check_reports_the_filter_part(scaled):
    from formlearn_sym.check import run_check

    assert check_wave_filter(scaled) is None
    assert type(run_check(scaled)).__name__ == "CheckReport"
    good = run_check(scaled.with_updates(_on("harmonic")))
    assert isinstance(good, WaveFilterCheckReport) and good.wave_filter.ok
    assert -1.0 < good.wave_filter.max_real < 0
    assert "[PASS] Wave filter   harmonic at 0.3, 0.7, 1.3 rad/s" in good.format_text()
    assert good.to_dict()["wave_filter"]["variant"] == "harmonic"
    bad = run_check(scaled.with_updates(_on("measurement")))
    assert not bad.ok and [f.condition for f in bad.failures] == ["wave_filter.stability"]
    assert "the filter is the cause" in bad.failures[0].message
    text = bad.format_text()
    assert text.index("[FAIL] Wave filter") < text.index("Failed conditions:")
