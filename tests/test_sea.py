"""The at-sea building blocks (issue 15) against hand-computed values.

Hand values use tests/handcalc.py (the paper's plant typed again in NumPy) or are written
out in the test; tolerances are round-off (1e-12 relative) unless a comment says why.
"""

import math

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

import handcalc as hc
from formlearn_sym.errors import ScenarioError
from formlearn_sym.lower.plant import plant_function
from formlearn_sym.sea import (
    SMOOTH_MAX_ERROR,
    TOML_FIELDS,
    Actuators,
    Current,
    NavigationNoise,
    SeaSettings,
    Waves,
    WaveTrain,
    actuator_function,
    anti_windup_function,
    current_body_rate,
    current_signal,
    noise_table,
    pierson_moskowitz_variance,
    plant_with_current_function,
    sampled_signal_function,
    saturation_fraction,
    saturation_function,
    wave_force,
    wave_force_function,
    wave_quadratures,
    wave_train,
)
from formlearn_sym.sea.edges import measure_edges, measure_edges_agent

RT = 1e-12  # round-off: every block below is a handful of flops


def _np(x):
    return np.asarray(x, float).ravel()


# ----------------------------------------------------------------------------- actuators

class TestSaturation:
    LIM = np.array([10.0, 10.0, np.inf])

    @pytest.mark.parametrize("tau, expect", [
        ([5.0, -50.0, 0.3], [5.0, -10.0, 0.3]),
        ([10.0, -10.0, -1e9], [10.0, -10.0, -1e9]),   # at the limit: exactly the limit
        ([10.5, 10.0 + 1e-15, 7.0], [10.0, 10.0, 7.0]),
    ])
    def test_clamp(self, tau, expect):
        out = saturation_function()(tau_cmd=tau, tau_max=self.LIM)
        assert_array_equal(_np(out["tau"]), expect)
        assert_array_equal(_np(out["delta_tau"]), np.array(expect) - np.array(tau))

    def test_clamp_derivative_is_zero_or_one(self):
        f = saturation_function()
        x = ca.MX.sym("x", 3)
        J = ca.Function("J", [x], [ca.jacobian(f(x, self.LIM)[0], x)])
        assert_array_equal(np.diag(np.array(J([5.0, -50.0, 0.3]))), [1.0, 0.0, 1.0])

    def test_clamp_generates_fmin_fmax(self):
        cg = ca.CodeGenerator("sat")
        cg.add(saturation_function())
        src = cg.dump()
        assert "fmin(x, y)" in src and "fmax(x, y)" in src

    def test_smooth_values_slope_and_error(self):
        f = saturation_function(smooth=True)
        tau_max = np.array([10.0, 4.0, np.inf])
        out = _np(f(tau_cmd=[10.0, -1.0, 123.0], tau_max=tau_max)["tau"])
        assert_allclose(out, [10 * math.tanh(1.0), -4 * math.tanh(0.25), 123.0], rtol=RT)
        x = ca.MX.sym("x", 3)
        J = ca.Function("J", [x], [ca.jacobian(f(x, tau_max)[0], x)])
        assert_allclose(np.array(J(np.zeros(3))), np.eye(3), rtol=RT)
        # the largest deviation from the clamp is at |tau| = tau_max: 1 - tanh 1
        grid = np.linspace(-30, 30, 6001)
        dev = [abs(float(f(t, 10.0 * np.ones(3))[0][0]) - float(np.clip(t, -10, 10))) for t in grid]
        assert_allclose(max(dev) / 10.0, SMOOTH_MAX_ERROR, rtol=1e-12)
        assert abs(grid[int(np.argmax(dev))]) == 10.0
        assert_allclose(SMOOTH_MAX_ERROR, 0.2384058440442351, rtol=RT)

    def test_actuator_rate_by_hand(self):
        act = actuator_function()
        out = act(tau_cmd=[100.0, -3.0, 0.2], tau_act=[0.0, 0.0, 0.5],
                  tau_max=[50.0, np.inf, 1.0], rate_max=[200.0, np.inf, 1.0], T_a=0.1)
        # axis 1: target 50, (50 - 0)/0.1 = 500 -> rate limit 200; axis 2: -3/0.1 = -30;
        # axis 3: (0.2 - 0.5)/0.1 = -3 -> -1
        assert_allclose(_np(out["tau_act_dot"]), [200.0, -30.0, -1.0], rtol=RT)
        assert_allclose(_np(out["delta_tau"]), [-100.0, 3.0, 0.3], rtol=RT)
        # smooth target: axis 1 aims at 50 tanh(2) = 48.2, still rate-limited; axis 3 at tanh(0.2)
        out = actuator_function(smooth=True)(tau_cmd=[100.0, -3.0, 0.2], tau_act=[0.0, 0.0, 0.5],
                                             tau_max=[50.0, np.inf, 1.0],
                                             rate_max=[200.0, np.inf, 10.0], T_a=0.1)
        assert_allclose(_np(out["tau_act_dot"]), [200.0, -30.0, (math.tanh(0.2) - 0.5) / 0.1],
                        rtol=RT)

    def test_anti_windup_cancels_delta_tau(self, scaled):
        rng = np.random.default_rng(3)
        M = hc.mass(scaled.agents[0].hydro)
        K1, K2 = np.diag([0.5, 0.6, 0.7]), np.diag([50.0, 40.0, 30.0])
        psi = 0.7
        z1, z2, xi1, xi2, dtau, WtS = rng.standard_normal((6, 3))
        aw = anti_windup_function()(psi=psi, xi1=xi1, xi2=xi2, delta_tau=dtau, z2=z2, M=M,
                                    K1=K1, K2=K2)
        J = hc.J(psi)
        assert_allclose(_np(aw["xi1_dot"]), -K1 @ xi1 + J @ xi2, rtol=RT)
        assert_allclose(_np(aw["xi2_dot"]), np.linalg.solve(M, -J.T @ xi1 - K2 @ xi2 + dtau),
                        rtol=1e-12)
        assert_allclose(_np(aw["z2_bar"]), z2 - xi2, rtol=RT)
        # saturated error dynamics minus the auxiliary system = the unsaturated ones in z - xi
        z2_dot_sat = np.linalg.solve(M, -J.T @ z1 - K2 @ z2 + WtS + dtau)
        zb1, zb2 = z1 - xi1, z2 - xi2
        assert_allclose(z2_dot_sat - _np(aw["xi2_dot"]), np.linalg.solve(M, -J.T @ zb1 - K2 @ zb2 + WtS),
                        rtol=1e-10, atol=1e-12)

    def test_saturation_fraction(self):
        tau = np.zeros((4, 2, 3))
        tau[:, 0, 0] = [10.0, -10.0, 9.0, 10.0 - 1e-10]   # 3 of 4 at the limit (1e-10 < tol)
        tau[:2, 1, 2] = [-2.0, 2.0]
        frac = saturation_fraction(tau, np.array([[10.0, 10.0, 10.0], [10.0, 10.0, 2.0]]))
        assert_array_equal(frac, [[0.75, 0, 0], [0, 0, 0.5]])
        assert_array_equal(saturation_fraction(tau, [np.inf] * 3), np.zeros((2, 3)))
        with pytest.raises(ValueError, match="n_samples, N, 3"):
            saturation_fraction(np.zeros((4, 3)), [1.0] * 3)


def test_anti_windup_keeps_the_weights_bounded(scaled):
    # agent 2 of scaled with tau_max = (30 N, 30 N, 5 N·m), 40 s: sway and yaw saturate
    # most of the time; measured max ||W|| 8.7e3 with the paper's law, 58 with z2 - xi2
    # (318 over 300 s without limits), so a factor 10 is far inside the effect
    from formlearn_sym.sea.windup import windup_run

    plain = windup_run(scaled, 2, (30.0, 30.0, 5.0), False, duration=40.0)
    aw = windup_run(scaled, 2, (30.0, 30.0, 5.0), True, duration=40.0)
    assert plain.saturated[1] > 0.5 and aw.saturated[1] > 0.5
    assert aw.weight_norm.max() < 0.1 * plain.weight_norm.max()


# ----------------------------------------------------------------------------- current

@pytest.fixture(scope="module")
def agents(scaled):
    return scaled.agents


POINTS = [
    (np.array([1.0, 2.0, 0.3]), np.array([1.0, 0.1, 0.05]), np.array([1.0, 2.0, 3.0])),
    (np.array([-3.0, 20.0, -2.1]), np.array([-0.4, 0.7, -0.08]), np.array([-5.0, 0.5, -0.2])),
]


class TestCurrent:
    @pytest.mark.parametrize("k", range(len(POINTS)))
    def test_equals_plant_at_relative_velocity(self, agents, k):
        eta, nu, tau = POINTS[k]
        v_c, v_c_dot = np.array([0.3, -0.2]), np.array([1e-3, 2e-3])
        for a in agents:
            out = plant_with_current_function(a)(eta=eta, nu=nu, tau=tau, v_c=v_c, v_c_dot=v_c_dot)
            J, dJ = hc.J(eta[2]), hc.dJ(eta[2])
            vc3, vcd3 = np.r_[v_c, 0.0], np.r_[v_c_dot, 0.0]
            nu_r = nu - J.T @ vc3
            nu_c_dot = nu[2] * dJ.T @ vc3 + J.T @ vcd3
            _, nu_r_dot = hc.plant(a, eta, nu_r, tau)
            assert_allclose(_np(out["nu_r"]), nu_r, rtol=RT)
            assert_allclose(_np(out["nu_dot"]) - nu_c_dot, nu_r_dot, rtol=1e-10, atol=1e-12)
            assert_allclose(_np(out["eta_dot"]), J @ nu, rtol=RT)    # absolute kinematics
            M = hc.mass(a.hydro)
            assert_allclose(_np(out["F_eff"]), hc.F(a, nu_r) - M @ nu_c_dot, rtol=1e-10, atol=1e-12)

    def test_jacobian_is_the_plant_jacobian_at_relative_velocity(self, agents):
        # what the Newton block needs: d nu_dot/d nu = (d plant/d nu)(nu_r) + e_r-column of
        # d nu_c_dot/d r = (dJ/dpsi)^T [v_c; 0]
        a = agents[3]
        eta, nu, tau = POINTS[1]
        v_c = np.array([0.4, 0.1])
        e, n = ca.SX.sym("e", 3), ca.SX.sym("n", 3)
        pc = plant_with_current_function(a)(e, n, tau, v_c, np.zeros(2))[1]
        Jc = np.array(ca.Function("Jc", [e, n], [ca.jacobian(pc, n)])(eta, nu))
        nu_r = nu - hc.J(eta[2]).T @ np.r_[v_c, 0]
        Jp = np.array(ca.Function("Jp", [e, n], [ca.jacobian(plant_function(a)(e, n, tau)[1], n)])(
            eta, nu_r))
        Jp[:, 2] += hc.dJ(eta[2]).T @ np.r_[v_c, 0]
        assert_allclose(Jc, Jp, rtol=1e-12, atol=1e-14)

    def test_zero_current_is_the_plant_exactly(self, agents):
        for a in agents:
            p, pc = plant_function(a), plant_with_current_function(a)
            for eta, nu, tau in POINTS:
                ref = p(eta=eta, nu=nu, tau=tau)
                out = pc(eta=eta, nu=nu, tau=tau, v_c=np.zeros(2), v_c_dot=np.zeros(2))
                assert_array_equal(_np(out["eta_dot"]), _np(ref["eta_dot"]))
                assert_array_equal(_np(out["nu_dot"]), _np(ref["nu_dot"]))

    def test_drifting_with_the_water(self, agents):
        # agent 1 has no Delta: at rest relative to the water (nu_r = 0), with tau = 0 and
        # r = 0 it keeps its velocity and moves with the current
        a = next(x for x in agents if x.id == 1)
        psi, v_c = 0.4, np.array([0.5, -0.25])
        nu = hc.J(psi).T @ np.r_[v_c, 0.0]
        out = plant_with_current_function(a)(eta=[0, 0, psi], nu=nu, tau=np.zeros(3), v_c=v_c,
                                             v_c_dot=np.zeros(2))
        assert_allclose(_np(out["nu_dot"]), 0.0, atol=1e-15)
        assert_allclose(_np(out["eta_dot"]), [0.5, -0.25, 0.0], rtol=RT, atol=1e-16)

    def test_rigid_body_terms_on_relative_velocity(self, agents):
        # the module's derivation: M_RB nu_c_dot + C_RB(nu) nu - C_RB(nu_r) nu_r = 0 for a
        # constant current, with C_RB in the paper's (linear-velocity) form
        h = agents[0].hydro
        m, xg, Iz = h.m, h.x_g, h.I_z
        M_RB = np.array([[m, 0, 0], [0, m, m * xg], [0, m * xg, Iz]])

        def C_RB(n):
            u, v, r = n
            return np.array([[0, 0, -m * (xg * r + v)], [0, 0, m * u], [m * (xg * r + v), -m * u, 0]])

        eta, nu, _ = POINTS[1]
        v_c = np.array([0.3, 0.9])
        nu_r = nu - hc.J(eta[2]).T @ np.r_[v_c, 0]
        nu_c_dot = _np(current_body_rate(eta[2], nu[2], ca.DM(v_c), ca.DM.zeros(2)))
        assert_allclose(M_RB @ nu_c_dot + C_RB(nu) @ nu - C_RB(nu_r) @ nu_r, 0.0, atol=1e-13)

    def test_signal_seeded_spline_and_derivative(self):
        s = Current(velocity=(0.2, -0.1), gm_sigma=(0.05, 0.02), gm_correlation_s=100.0,
                    sin_amplitude=((0.1, 0.0), (0.0, 0.03)), sin_period_s=(50.0, 200.0), seed=4)
        a, b = current_signal(s, 300.0), current_signal(s, 300.0)
        assert_array_equal(a.gm_values, b.gm_values)
        assert_array_equal(a.sin_phase, b.sin_phase)
        other = current_signal(Current(gm_sigma=(0.05, 0.02), gm_correlation_s=100.0, seed=5), 300.0)
        assert not np.allclose(a.gm_values, other.gm_values)
        f = a.function()
        # the spline passes through the samples (the sinusoids exact on top)
        for k in (0, 7, len(a.gm_time) - 1):
            t = a.gm_time[k]
            assert_allclose(_np(f(t)[0]), a.sample(t)[0], rtol=1e-12, atol=1e-12)
        # v_c_dot is the derivative of v_c (central difference, error O(h^2 v''') ~ 1e-10)
        t, h = 123.4, 1e-3
        fd = (_np(f(t + h)[0]) - _np(f(t - h)[0])) / (2 * h)
        assert_allclose(_np(f(t)[1]), fd, rtol=1e-6, atol=1e-9)

    def test_gauss_markov_statistics(self):
        # 20 000 samples, phi = exp(-1/20): n_eff = n (1 - phi)/(1 + phi) ~ 500 per axis;
        # std of the sample mean sigma/sqrt(n_eff), of the sample variance ~ sigma^2
        # sqrt(2/n_eff); 5 standard errors
        s = Current(gm_sigma=(0.1, 0.04), gm_correlation_s=20.0, gm_sample_s=1.0, seed=11)
        x = current_signal(s, 20000.0).gm_values
        phi = math.exp(-1 / 20)
        n_eff = x.shape[0] * (1 - phi) / (1 + phi)
        sig = np.array(s.gm_sigma)
        assert np.all(np.abs(x.mean(axis=0)) < 5 * sig / math.sqrt(n_eff))
        assert_allclose(x.var(axis=0), sig**2, rtol=5 * math.sqrt(2 / n_eff))
        r1 = [np.corrcoef(x[:-1, k], x[1:, k])[0, 1] for k in range(2)]
        assert_allclose(r1, phi, atol=5 * (1 - phi**2) / math.sqrt(x.shape[0]))


def test_gauss_markov_recursion_by_hand():
    from formlearn_sym.sea import gauss_markov_sequence, stream

    x = gauss_markov_sequence(stream(1, 2), 50, [1.0, 2.0], 0.9)
    w = stream(1, 2).standard_normal((50, 2))
    y = [w[0]]
    for k in range(1, 50):
        y.append(0.9 * y[-1] + math.sqrt(1 - 0.81) * w[k])
    assert_allclose(x, np.array(y) * [1.0, 2.0], rtol=1e-13, atol=1e-15)
    white = gauss_markov_sequence(stream(1, 2), 50, 3.0, 0.0)   # phi = 0: white samples
    assert_array_equal(white, 3.0 * stream(1, 2).standard_normal((50, 1)))


# ----------------------------------------------------------------------------- waves

class TestWaves:
    def test_sum_by_hand(self):
        g = wave_force_function(2)  # the quadrature form: coefficients a cos φ, a sin φ

        def f(t, A, w, ph):
            a_cos, a_sin = wave_quadratures(A, ph)
            return g(t, a_cos, w, a_sin)

        A = np.array([[1.0, 0.5], [2.0, 0.0], [3.0, 1.0]])
        w = np.array([1.0, 2.0])
        ph = np.zeros((3, 2))
        # t = 0: a1 + a2; t = pi/2 (quarter period of component 1): 0 + a2 cos(pi) = -a2
        assert_allclose(_np(f(0.0, A, w, ph)), [1.5, 2.0, 4.0], rtol=RT)
        assert_allclose(_np(f(math.pi / 2, A, w, ph)), [-0.5, 0.0, -1.0], rtol=RT, atol=1e-15)
        ph[:, 1] = math.pi / 2   # sin-phase second component: -a2 sin(2t)
        # atol: cos(π/2) = 6e-17 in double, times a2 ≤ 1
        assert_allclose(_np(f(math.pi / 4, A, w, ph)), A[:, 0] * math.cos(math.pi / 4) - A[:, 1],
                        rtol=RT, atol=1e-15)
        train = WaveTrain(A, w, ph)
        assert_allclose(train.force(0.3)[0], _np(f(0.3, A, w, ph)), rtol=RT)
        assert_allclose(_np(train.function()(0.3)), _np(f(0.3, A, w, ph)), rtol=RT)

    @pytest.mark.parametrize("t", [0.0, 1.7, 250.0, 1999.9])
    def test_quadrature_form_is_the_sum_of_cosines(self, t):
        rng = np.random.default_rng(3)
        A, w, ph = rng.uniform(0, 20, (3, 16)), rng.uniform(0.3, 3.0, 16), rng.uniform(0, 2 * np.pi, (3, 16))
        a_cos, a_sin = wave_quadratures(A, ph)
        got = _np(wave_force_function(16)(t, a_cos, w, a_sin))
        # angle addition vs cos(ωt + φ): the rounding of ωt + φ (≤ 2000·3 rad: ~1e-12 rad)
        # and of the products, times Σ|a| ≈ 500 N
        assert_allclose(got, wave_force(t, A, w, ph), rtol=0, atol=1e-9)

    def test_pierson_moskowitz_variance(self):
        # midpoint rule: error O(dw^2) — measured 3.5e-7 at K = 64, 8.4e-8 at K = 128
        Hs, Tp = 2.0, 8.0
        wp = 2 * math.pi / Tp
        exact = pierson_moskowitz_variance(0.5 * wp, 5 * wp, Hs, Tp)
        assert_allclose(exact, Hs**2 / 16 * (math.exp(-1.25 / 625) - math.exp(-20.0)), rtol=RT)
        errs = []
        for K in (64, 128):
            t = wave_train(Waves(spectrum="pierson-moskowitz", Hs=Hs, Tp=Tp, gain=(3.0, 2.0, 1.0),
                                 n_components=K))
            errs.append(abs(0.5 * np.sum(t.elevation_amplitude**2) / exact - 1))
            assert_allclose(t.variance(), np.array([9.0, 4.0, 1.0]) * 0.5 * np.sum(
                t.elevation_amplitude**2), rtol=RT)
        assert errs[0] < 1e-5
        assert 3.0 < errs[0] / errs[1] < 5.0   # second order: halving dw divides it by ~4

    def test_jonswap_variance(self):
        # 1 - 0.287 ln(gamma) normalises the variance to about Hs^2/16 (measured 0.1 %)
        t = wave_train(Waves(spectrum="jonswap", Hs=2.0, Tp=8.0, gain=(1, 1, 1), n_components=128))
        assert_allclose(0.5 * np.sum(t.elevation_amplitude**2), 0.25, rtol=1e-2)

    def test_seeded_phases(self):
        kw = dict(amplitude=((1.0, 2.0, 3.0), (0.5, 0.5, 0.5)), frequency=(0.5, 1.1))
        a, b = wave_train(Waves(**kw, seed=2)), wave_train(Waves(**kw, seed=2))
        assert_array_equal(a.phase, b.phase)
        assert a.phase.shape == (3, 2) and np.all((a.phase >= 0) & (a.phase < 2 * math.pi))
        assert not np.allclose(a.phase, wave_train(Waves(**kw, seed=3)).phase)
        s = wave_train(Waves(spectrum="pierson-moskowitz", Hs=1.0, Tp=6.0, gain=(1, 1, 1)))
        assert_array_equal(s.phase[0], s.phase[2])   # one wave train drives every axis


# ----------------------------------------------------------------------------- navigation

SIG = (0.1, 0.2, 0.01, 0.05, 0.02, 0.001)
BIAS = (1.0, 0.0, -0.02, 0.0, 0.1, 0.0)


def _nav(**kw):
    base = dict(sigma_eta=SIG[:3], sigma_nu=SIG[3:], bias_eta=BIAS[:3], bias_nu=BIAS[3:])
    base.update(kw)
    return NavigationNoise(**base)


class TestNavigation:
    def test_white_statistics(self):
        # n = 20 001 independent samples per channel and agent: the sample mean has std
        # sigma/sqrt(n), the sample variance sigma^2 sqrt(2/n); allow 5 of them
        tab = noise_table(_nav(), [1, 2], 2000.0)
        n = tab.time.size
        assert n == 20001
        x = tab.values
        sig, bias = np.array(SIG), np.array(BIAS)
        assert np.all(np.abs(x.mean(axis=0) - bias) < 5 * sig / math.sqrt(n))
        assert_allclose(x.var(axis=0), np.broadcast_to(sig**2, (2, 6)), rtol=5 * math.sqrt(2 / n))

    def test_band_limited_statistics(self):
        # first-order low-pass at 0.5 Hz sampled at 10 Hz: phi = exp(-2 pi 0.05)
        tab = noise_table(_nav(bandwidth_hz=0.5, bias_eta=(0, 0, 0), bias_nu=(0, 0, 0)), [1], 2000.0)
        x = tab.values[:, 0, :]
        phi = math.exp(-2 * math.pi * 0.5 / 10)
        n = x.shape[0]
        n_eff = n * (1 - phi) / (1 + phi)
        assert_allclose(x.var(axis=0), np.array(SIG) ** 2, rtol=5 * math.sqrt(2 / n_eff))
        r1 = np.array([np.corrcoef(x[:-1, k], x[1:, k])[0, 1] for k in range(6)])
        assert_allclose(r1, phi, atol=5 * (1 - phi**2) / math.sqrt(n))

    def test_seed_reproducible_and_per_agent(self):
        a = noise_table(_nav(seed=7), [1, 2], 10.0)
        b = noise_table(_nav(seed=7), [1, 2], 10.0)
        assert_array_equal(a.values, b.values)
        c = noise_table(_nav(seed=7), [1, 2, 3, 4, 5], 10.0)
        assert_array_equal(c.values[:, :2], a.values)   # adding agents leaves agents 1, 2 alone
        assert not np.allclose(noise_table(_nav(seed=8), [1, 2], 10.0).values, a.values)

    def test_hold_edges(self):
        tab = noise_table(_nav(rate_hz=10.0), [1, 2], 2.0)
        f = tab.function()
        v = tab.values
        for k in (0, 1, 3, 7, 19):
            tk = k * 0.1   # 0.30000000000000004 etc.: the guard must still pick sample k
            assert_array_equal(np.array(f(tk)), v[k].T)
            assert_array_equal(np.array(f(tk + 0.05)), v[k].T)
            if k:
                assert_array_equal(np.array(f(tk - 1e-6)), v[k - 1].T)
        assert_array_equal(np.array(f(2.0)), v[20].T)
        assert_array_equal(np.array(f(5.0)), v[20].T)    # clamped beyond the table
        assert_array_equal(tab.at([0.3, 0.35])[1], v[3])
        long = noise_table(_nav(rate_hz=50.0), [1], 1300.0)
        g = long.function()
        for k in (12345, 64999, 65000):   # t = k / 50 far from 0: round-off in t f_s
            assert_array_equal(np.array(g(k / 50.0)).ravel(), long.values[k, 0])
            assert_array_equal(np.array(g(k / 50.0 - 1e-7)).ravel(), long.values[k - 1, 0])

    def test_linear_and_table_as_input(self):
        tab = noise_table(_nav(interpolation="linear"), [1], 1.0)
        f = tab.function()
        assert_allclose(np.array(f(0.25)).ravel(), 0.5 * (tab.values[2, 0] + tab.values[3, 0]),
                        rtol=1e-12, atol=1e-15)
        g = sampled_signal_function(tab.time, None, 10.0, "hold", shape=(6, 1))
        assert_array_equal(np.array(g(0.37, tab.values.reshape(tab.time.size, -1).ravel())).ravel(),
                           tab.values[3, 0])


class TestEdges:
    def test_stopping_at_edges_is_exact(self):
        # stopping at every edge integrates the held signal exactly up to CVODES' tolerance
        # (rtol 1e-6): measured 2.9e-5 of the response's RMS over 200 restarts
        m = measure_edges(a=1.0, duration=5.0, strategies=("hold_stop", "hold_through"))
        assert m.row("hold_stop").ok and m.row("hold_stop").rel_error < 1e-3
        assert m.row("hold_through").netfails > m.row("hold_stop").netfails
        assert "| hold_stop |" in m.table()

    def test_agent_loop_measurement_runs(self, scaled):
        # 2 s of one agent's loop; measured over 20 s: hold_stop 5.1e-4 of the noise response
        m = measure_edges_agent(scaled, duration=2.0, strategies=("hold_stop", "hold_through"))
        assert all(r.ok for r in m.rows)
        assert m.row("hold_stop").rel_error < 1e-2
        assert m.a > 1.0   # the loop's stiffest rate (18.7 1/s on scaled)


# ----------------------------------------------------------------------------- settings

class TestSettings:
    def test_defaults_are_off(self):
        s = SeaSettings()
        assert not s.enabled
        assert not any(getattr(s, k).enabled for k in ("actuators", "current", "waves", "navigation"))
        assert_array_equal(Actuators().limits(), [np.inf] * 3)
        assert_array_equal(Actuators().rate_limits(), [np.inf] * 3)

    def test_actuators_are_the_scenario_section(self, scaled):
        """One declaration: the building blocks' settings are the scenario's sections."""
        from formlearn_sym.scenario import ActuatorSettings
        from formlearn_sym.scenario.sea import Current as ScCurrent

        assert Actuators is ActuatorSettings and Current is ScCurrent
        sc = scaled.with_updates({"actuators.tau_max": [10.0, 10.0, 2.0],
                                  "agents.1.tau_max": [5.0, 5.0, float("inf")]})
        assert_array_equal(sc.thrust_limits()[0], [10.0, 10.0, 2.0])
        assert_array_equal(sc.thrust_limits()[1], [5.0, 5.0, np.inf])

    @pytest.mark.parametrize("make, path", [
        (lambda: Actuators(tau_max=(1.0, -1.0, 1.0)), "actuators.tau_max[1]"),
        (lambda: Actuators(tau_max=(1.0, 1.0)), "actuators.tau_max"),
        (lambda: Actuators(rate_max=(1, 1, 1), time_constant_s=0.0), "actuators.time_constant_s"),
        (lambda: Current(gm_sigma=(-0.1, 0.0)), "current.gm_sigma[0]"),
        (lambda: Current(sin_amplitude=((0.1, 0.1),)), "current.sin_period_s"),
        (lambda: Waves(spectrum="bretschneider", Hs=1, Tp=8), "waves.spectrum"),
        (lambda: Waves(spectrum="jonswap", Tp=8), "waves.Hs"),
        (lambda: Waves(amplitude=((1, 1, 1),)), "waves.frequency"),
        (lambda: Waves(omega_range=(2.0, 1.0)), "waves.omega_range"),
        (lambda: NavigationNoise(bandwidth_hz=6.0), "navigation.bandwidth_hz"),
        (lambda: NavigationNoise(interpolation="cubic"), "navigation.interpolation"),
        (lambda: NavigationNoise(seed=-1), "navigation.seed"),
    ])
    def test_rules_name_the_path(self, make, path):
        with pytest.raises(ScenarioError) as err:
            make()
        assert err.value.path == path

    @pytest.mark.parametrize("updates, path", [
        ({"actuators.smooth": True}, "actuators.smooth"),
        ({"actuators.anti_windup": True}, "actuators.anti_windup"),
    ])
    def test_cross_field_rules_need_the_scenario(self, scaled, updates, path):
        """smooth and anti_windup need a limit, which may be an agent's own: a scenario rule."""
        with pytest.raises(ScenarioError) as err:
            scaled.with_updates(updates)
        assert err.value.path == path
        ok = scaled.with_updates({**updates, "agents.0.tau_max": [10.0, 10.0, 1.0]})
        assert ok.thrust_limited

    def test_toml_table_covers_every_field(self):
        import dataclasses

        from formlearn_sym.sea import WaveFilter

        for section, cls in (("actuators", Actuators), ("current", Current), ("waves", Waves),
                             ("navigation", NavigationNoise), ("wave_filter", WaveFilter)):
            listed = {row[0] for row in TOML_FIELDS[section]}
            names = {f.name for f in dataclasses.fields(cls)}
            assert listed == names, section
        assert [r[0] for r in TOML_FIELDS["agents"]] == ["tau_max"]

