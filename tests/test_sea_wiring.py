"""Current, waves and navigation noise wired into the network (issue 15).

Each option is checked against hand-computed values at a point: the plant in a current
is the plant (1) evaluated at ν_r = ν − Jᵀ(ψ)[v_c; 0] plus ν̇_c = r (dJ/dψ)ᵀ[v_c; 0]; the
waves add M⁻¹ Σ a cos(ω t_abs + φ) to ν̇ with t_abs = t0 + t; the controller reads
η + n_η, ν + n_ν while the plant integrates the true state; the noise has the stated
statistics and is reproducible from its seed. The Newton Jacobian stays exact on the
non-weight block (as tests/test_newton.py checks for the default network).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from formlearn_sym.solver.backend import rhs_backend
from formlearn_sym.lower.rbf import rbf_function
from formlearn_sym.lower.plant import plant_function, unknown_dynamics_function
from formlearn_sym.network.assembly import build_network
from formlearn_sym.solver.newton import newton_jacobian_function
from formlearn_sym.sea.waves import wave_train
from formlearn_sym.solver.engine import simulate

V_C = (0.3, -0.2)
WAVES = {"waves.amplitude": [[20.0, 30.0, 5.0], [4.0, 0.0, 1.0]], "waves.frequency": [0.7, 1.9]}
NOISE = {"navigation.sigma_eta": [0.05, 0.04, 0.01], "navigation.sigma_nu": [0.02, 0.03, 0.004],
         "navigation.bias_nu": [0.01, 0.0, 0.0], "navigation.seed": 7}


def _flat(v) -> np.ndarray:
    return np.asarray(v, float).ravel()


def _J(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _dJ(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])


def _lower_point(net, seed=3):
    """A random point of the lower block's inputs (lower 6×N, refs 9×N, W)."""
    rng = np.random.default_rng(seed)
    N, nn = net.scenario.n_agents, net.scenario.lattice.size
    L = np.vstack([rng.normal(0, 2, (2, N)), rng.uniform(-1, 1, (1, N)),
                   rng.normal(0, 0.3, (3, N))])
    R = rng.normal(0, 1, (9, N))
    W = rng.normal(0, 0.05, (nn, 3 * N))
    return L, R, W


def _lower(net, L, R, W, noise=None, **extra):
    # the block reads the scenario's numbers from pn (p without W̄), the held noise too
    pn = net.params()[net.param_layout.n_weights:]
    if noise is not None:
        pn[net.param_layout.rest.slice("nav")] = np.asarray(noise, float).ravel(order="F")
    out = net.lower(lower=L, refs=R, W=W, pn=pn, **extra)
    return {k: np.asarray(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def current_net(scaled):
    return build_network(scaled.with_updates({"current.velocity": list(V_C)}), "learning")


def test_plant_with_current_is_the_plant_at_nu_r(scaled, current_net):
    net = current_net
    L, R, W = _lower_point(net)
    out = _lower(net, L, R, W, t=12.5)
    v = np.array([V_C[0], V_C[1], 0.0])
    for k, a in enumerate(scaled.agents):
        eta, nu, tau = L[0:3, k], L[3:6, k], out["tau"][:, k]
        psi, r = eta[2], nu[2]
        nu_r = nu - _J(psi).T @ v                       # body-frame velocity through the water
        _, nu_r_dot = plant_function(a)(eta, nu_r, tau)
        nu_c_dot = r * _dJ(psi).T @ v                   # constant current: only through ψ
        # the same Functions on both sides, composed differently: round-off
        assert_allclose(out["lower_dot"][3:6, k], _flat(nu_r_dot) + nu_c_dot, rtol=1e-12, atol=1e-12)
        assert_allclose(out["lower_dot"][0:3, k], _J(psi) @ nu, rtol=1e-13, atol=1e-14)  # absolute ν
        M = a.hydro.mass_matrix()
        F_eff = _flat(unknown_dynamics_function(a)(eta, nu_r)) - M @ nu_c_dot
        assert_allclose(out["F"][:, k], F_eff, rtol=1e-12, atol=1e-12)


def test_current_off_is_the_paper_plant(scaled):
    """A zero current is no current: no section written, the same hash and graph size."""
    off = scaled.with_updates({"current.velocity": [0.0, 0.0]})
    assert off.structure_hash() == scaled.structure_hash()
    net = build_network(off)
    # no time input, no current numbers: the parameters of the still-water graph
    assert not net.time_input and net.p_blocks == build_network(scaled).p_blocks


@pytest.fixture(scope="module")
def wave_nets(scaled):
    return build_network(scaled.with_updates(WAVES), "learning"), build_network(scaled, "learning")


def test_waves_add_the_force_at_absolute_time(scaled, wave_nets):
    net, still = wave_nets
    K = len(WAVES["waves.frequency"])  # amplitudes, ω and phases of K components are numbers of p
    assert net.time_input and net.p_blocks == build_network(scaled).p_blocks + (("waves", 7 * K), ("t0", 1))
    x = net.initial_state() + 0.05 * np.random.default_rng(1).normal(size=net.layout.size)
    t0, t = 3.0, 0.5
    p = net.params_at(net.params(), t0)
    xd = _flat(net.rhs(x, p, t))
    xd_still = _flat(still.rhs(x, still.params()))
    tr = wave_train(net.scenario.waves)
    A = np.array(WAVES["waves.amplitude"]).T            # 3×K
    w = np.array(WAVES["waves.frequency"])
    tau_w = np.sum(A * np.cos(w[None, :] * (t0 + t) + tr.phase), axis=1)  # hand formula
    for a in scaled.agents:
        sl = net.layout.field(a.id, "nu")
        dnu = np.linalg.solve(a.hydro.mass_matrix(), tau_w)
        # ν̇ differs only by M⁻¹τ_w (the controller does not see the waves)
        assert_allclose(xd[sl] - xd_still[sl], dnu, rtol=1e-9, atol=1e-9 * np.abs(xd[sl]).max())
    # t_abs = t0 + t: the split between chunk start and integrator time does not matter
    assert_allclose(_flat(net.rhs(x, net.params_at(p, t0 + t), 0.0)), xd, rtol=1e-13, atol=1e-10)
    assert_allclose(_flat(net.rhs(x, net.params_at(p, 0.0), t0 + t)), xd, rtol=1e-13, atol=1e-10)


def test_seeded_wave_phases_change_the_force(scaled):
    a = wave_train(scaled.with_updates({**WAVES, "waves.seed": 1}).waves)
    b = wave_train(scaled.with_updates({**WAVES, "waves.seed": 1}).waves)
    c = wave_train(scaled.with_updates({**WAVES, "waves.seed": 2}).waves)
    assert_array_equal(a.phase, b.phase)
    assert not np.allclose(a.phase, c.phase)


# ----------------------------------------------------------------------------- Newton

@pytest.fixture(scope="module", params=["learning", "experience"])
def sea_net(request, scaled):
    sc = scaled.with_updates({"current.velocity": list(V_C), "current.sin_amplitude": [[0.1, 0.05]],
                              "current.sin_period_s": [60.0], "current.gm_sigma": [0.05, 0.05],
                              "current.gm_correlation_s": 100.0, **WAVES, **NOISE})
    return build_network(sc, request.param)


@pytest.mark.parametrize("seed", [1, 2])
def test_newton_jacobian_is_exact_at_sea(sea_net, seed):
    net = sea_net
    rng = np.random.default_rng(seed)
    x = net.initial_state() + 0.2 * rng.normal(size=net.layout.size)
    p = net.params_at(np.r_[0.5 * rng.normal(size=net.n_params - 31), np.zeros(31)]
                      if net.mode == "experience" else net.params(), 37.3)
    t = 0.123
    lay = net.layout
    nw, n = lay.n_weights, lay.size
    xa, xw = ca.MX.sym("xa", n - nw), ca.MX.sym("xw", nw)
    ps, ts = ca.MX.sym("p", net.n_params), ca.MX.sym("t")
    ref = ca.Function("ref", [xa, xw, ps, ts],
                      [ca.jacobian(net.rhs(ca.vertcat(xw, xa), ps, ts)[nw:], xa)])
    ref = np.asarray(ref(x[nw:], x[:nw], p, t).full())
    J = ca.DM(newton_jacobian_function(net)(x, p, t))
    # AD of the same graph on both sides (the current's ∂ν_r/∂ψ and ν̇_c terms included)
    assert_allclose(J[nw:, nw:].full(), ref, rtol=0, atol=1e-10 * np.abs(ref).max())


# ----------------------------------------------------------------------------- navigation

@pytest.fixture(scope="module")
def noisy_net(scaled):
    return build_network(scaled.with_updates(NOISE), "learning")


def test_controller_reads_the_measurement_plant_the_truth(scaled, noisy_net):
    net = noisy_net
    clean = build_network(scaled, "learning")
    L, R, W = _lower_point(net)
    n = np.random.default_rng(5).normal(0, 0.05, (6, scaled.n_agents))
    noisy = _lower(net, L, R, W, noise=n)
    seen = _lower(clean, L + n, R, W)        # the noise-free loop at the measured state
    for key in ("tau", "z1", "z2", "S"):     # (16), (9)(10) and the regressor read η + n_η, ν + n_ν
        assert_allclose(noisy[key], seen[key], rtol=1e-13, atol=1e-13)
    for k, a in enumerate(scaled.agents):    # the plant integrates the true state
        ed, nd = plant_function(a)(L[0:3, k], L[3:6, k], noisy["tau"][:, k])
        assert_allclose(noisy["lower_dot"][:, k], np.r_[_flat(ed), _flat(nd)], rtol=1e-13, atol=1e-13)
        assert_allclose(noisy["F"][:, k], _flat(unknown_dynamics_function(a)(L[0:3, k], L[3:6, k])),
                        rtol=1e-13, atol=1e-13)


def test_noise_statistics_hold_and_seed(scaled, noisy_net):
    net = noisy_net
    nav = net.scenario.navigation
    fs, n = nav.rate_hz, 40000
    t = np.arange(n) / fs
    vals = net.noise_at(t).reshape(n, scaled.n_agents, 6)
    sigma, bias = nav.sigma, nav.bias
    # hand-computed: agent i's stream default_rng([seed, i]), white N(0, 1) · σ + b
    for k, a in enumerate(scaled.agents):
        w = np.random.default_rng([nav.seed, a.id]).standard_normal((n, 6))
        assert_allclose(vals[:, k, :], w * sigma + bias, rtol=1e-15, atol=1e-15)
    # statistics: mean within 5 standard errors σ/√(nN), std within 2 % (its relative
    # standard error is 1/√(2nN) = 0.16 %)
    flat = vals.reshape(-1, 6)
    assert np.all(np.abs(flat.mean(axis=0) - bias) < 5 * sigma / np.sqrt(flat.shape[0]))
    assert_allclose(flat.std(axis=0), sigma, rtol=0.02)
    # held: constant on [t_k, t_k+1), sample k at t_k itself
    assert_array_equal(net.noise_at(t[:50] + 0.7 / fs), net.noise_at(t[:50]))
    assert not np.array_equal(net.noise_at(t[1:51]), net.noise_at(t[:50]))
    # the seed reproduces; another seed differs
    again = build_network(scaled.with_updates(NOISE), "learning")
    assert_array_equal(again.noise_at(t[:500]), net.noise_at(t[:500]))
    other = build_network(scaled.with_updates({**NOISE, "navigation.seed": 8}), "learning")
    assert not np.allclose(other.noise_at(t[:500]), net.noise_at(t[:500]))


SETTINGS = {"solver.compile": False, "solver.chunk_s": 1.0}


def test_zero_sigma_run_is_the_default_run(scaled):
    sc = scaled.with_updates(SETTINGS)
    quiet = sc.with_updates({"navigation.rate_hz": 20.0, "navigation.sigma_eta": [0.0, 0.0, 0.0]})
    a = simulate(build_network(sc), 1.0)
    b = simulate(build_network(quiet), 1.0)
    assert a.ok and b.ok
    assert_array_equal(a.final_state, b.final_state)
    assert_array_equal(a.tau, b.tau)


@pytest.mark.slow  # 1,000 hold edges (~20 s); CI runs -m slow
def test_noisy_run_stops_at_every_hold_edge(scaled):
    """The run equals integrating hold period by period with the held noise in p, and the
    recorded η is the true state (the measured one differs by the noise)."""
    # on CVODES BDF, which the per-period integrator below also is (auto would pick lowrank)
    sc = scaled.with_updates({**SETTINGS, **NOISE, "solver.output_dt": 0.2, "solver.method": "bdf"})
    net = build_network(sc)
    res = simulate(net, 1.0)
    assert res.ok
    integ = rhs_backend(net, sc.solver).integrator(net, np.array([0.1]), sc.solver)
    x = net.initial_state()
    for k in range(10):   # one CVODES call per hold period, the noise of [0.1 k, 0.1 (k+1)) in p
        x = np.asarray(integ(x0=x, p=net.params_at(net.params(), 0.1 * k))["xf"]).ravel()
        if k % 2 == 1:    # the recorded η is the true state: bit for bit the same calls
            assert_array_equal(res.eta[(k + 1) // 2].ravel(),
                               np.concatenate([x[net.layout.field(a.id, "eta")] for a in sc.agents]))
    assert_allclose(res.time, 0.2 * np.arange(6), rtol=0, atol=1e-12)  # t_start + grid (round-off)
    again = simulate(build_network(sc), 1.0)
    assert_array_equal(again.final_state, res.final_state)   # seeded: bit for bit


# ----------------------------------------------------------------------------- rate limits, anti-windup

TAU_MAX = [20.0, 150.0, 25.0]
RATE = {"actuators.tau_max": TAU_MAX, "actuators.rate_max": [200.0, 1000.0, 100.0],
        "actuators.time_constant_s": 0.2}


def _with_extra(L, extra_rows, seed=9):
    rng = np.random.default_rng(seed)
    return np.vstack([L, rng.normal(0, 10, (extra_rows, L.shape[1]))])


def test_rate_limited_thrusters(scaled):
    net = build_network(scaled.with_updates(RATE), "learning")
    clamp = build_network(scaled.with_updates({"actuators.tau_max": TAU_MAX}), "learning")
    assert net.layout.extra_fields == (("tau_act", 3),)
    assert net.layout.size == clamp.layout.size + 3 * scaled.n_agents
    L, R, W = _lower_point(net)
    La = _with_extra(L, 3)
    out = _lower(net, La, R, W)
    sat = _lower(clamp, L, R, W)["tau"]          # sat(τ_cmd) of the same controller
    tau_act = La[6:9, :]
    rho = np.array(RATE["actuators.rate_max"])[:, None]
    expected = np.clip((sat - tau_act) / 0.2, -rho, rho)    # τ̇_act by hand
    assert_allclose(out["lower_dot"][6:9, :], expected, rtol=1e-13, atol=1e-12)
    assert np.any(np.abs(expected) == rho)                  # some axis is rate-limited here
    assert_allclose(out["tau"], tau_act, rtol=0, atol=0)    # the plant receives τ_act
    for k, a in enumerate(scaled.agents):
        _, nd = plant_function(a)(L[0:3, k], L[3:6, k], tau_act[:, k])
        assert_allclose(out["lower_dot"][3:6, k], _flat(nd), rtol=1e-13, atol=1e-12)


def test_anti_windup_system_and_training_error(scaled):
    aw = {"actuators.tau_max": TAU_MAX, "actuators.anti_windup": True}
    net = build_network(scaled.with_updates(aw), "learning")
    free = build_network(scaled, "learning")
    assert net.layout.extra_fields == (("xi1", 3), ("xi2", 3))
    L, R, W = _lower_point(net)
    La = _with_extra(L, 6)
    out = _lower(net, La, R, W)
    ref = _lower(free, L, R, W)                  # τ_cmd and z2 of the unlimited controller
    tau_cmd, z2 = ref["tau"], ref["z2"]
    dtau = np.clip(tau_cmd, -np.array(TAU_MAX)[:, None], np.array(TAU_MAX)[:, None]) - tau_cmd
    assert np.any(dtau != 0)
    g = scaled.gains
    for k, a in enumerate(scaled.agents):
        xi1, xi2, psi = La[6:9, k], La[9:12, k], L[2, k]
        M = a.hydro.mass_matrix()
        xi1_dot = -np.asarray(g.K1) @ xi1 + _J(psi) @ xi2
        xi2_dot = np.linalg.solve(M, -_J(psi).T @ xi1 - np.asarray(g.K2) @ xi2 + dtau[:, k])
        assert_allclose(out["lower_dot"][6:9, k], xi1_dot, rtol=1e-12, atol=1e-10)
        assert_allclose(out["lower_dot"][9:12, k], xi2_dot, rtol=1e-12, atol=1e-10)
        assert_allclose(out["z2_train"][:, k], z2[:, k] - xi2, rtol=1e-13, atol=1e-13)
        assert_allclose(out["z2"][:, k], z2[:, k], rtol=1e-13, atol=1e-13)  # recorded z2 unchanged
    # (17) trains on z2 − ξ2: Ŵ̇_i = −Γ (S_i (z2 − ξ2)ᵀ + σ Ŵ_i), by hand on agent 1
    x = net.initial_state()
    lay = net.layout
    x[: lay.n_weights] = np.random.default_rng(2).normal(0, 0.05, lay.n_weights)
    x[lay.extra(1, "xi2")] = [0.3, -0.2, 0.05]
    xd = _flat(net.rhs(x, net.params()))
    outs = net.outputs(x=x, p=net.params())
    S1 = _flat(rbf_function(scaled.lattice)(x[lay.field(1, "nu")]))
    W1 = x[lay.weights(1)].reshape(scaled.lattice.size, 3, order="F")
    zbar = np.asarray(outs["z2"])[:, 0] - np.array([0.3, -0.2, 0.05])  # agent 1, measured z2 − ξ2
    expected = -g.Gamma * (np.outer(S1, zbar) + g.sigma * W1)
    assert_allclose(xd[lay.weights(1)], expected.ravel(order="F"), rtol=1e-10, atol=1e-12)


def test_default_layout_has_no_extra_states(scaled):
    net = build_network(scaled)
    assert net.layout.extra_fields == () and net.layout.agents_stop == net.layout.leader.start


@pytest.mark.parametrize("seed", [1])
def test_newton_jacobian_is_exact_with_actuator_states(scaled, seed):
    net = build_network(scaled.with_updates({**RATE, "actuators.anti_windup": True}), "learning")
    x = net.initial_state() + 0.2 * np.random.default_rng(seed).normal(size=net.layout.size)
    p = net.params()
    lay = net.layout
    nw, n = lay.n_weights, lay.size
    xa, xw = ca.MX.sym("xa", n - nw), ca.MX.sym("xw", nw)
    ref = ca.Function("ref", [xa, xw], [ca.jacobian(net.rhs(ca.vertcat(xw, xa), p)[nw:], xa)])
    ref = np.asarray(ref(x[nw:], x[:nw]).full())
    J = ca.DM(newton_jacobian_function(net)(x, p))
    # AD of the same graph (τ_act's −1/T_a or 0, ξ's linear block, ∂ξ̇2/∂(η, ν) through Δτ)
    assert_allclose(J[nw:, nw:].full(), ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    assert J[nw:, nw:].nnz() == newton_jacobian_function(net).sparsity_out(0).nnz() - nw


def test_short_runs_with_every_option(scaled):
    """Every option together integrates (BDF on the VM) and keeps the applied force in its limits."""
    sc = scaled.with_updates({**SETTINGS, **RATE, "actuators.anti_windup": True, **WAVES, **NOISE,
                              "current.velocity": list(V_C)})
    res = simulate(build_network(sc), 1.0)
    assert res.ok, res.diagnosis
    assert np.all(np.abs(res.tau) <= np.array(TAU_MAX) + 1e-9)
