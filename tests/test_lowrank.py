"""The low-rank DP5(4) integrator (method ``lowrank``) against full-vector DP5 and CVODES.

The references are independent of the C loop: the Dormand–Prince tableau, error weights
and dense-output matrix are SciPy's (``RK45``), the right-hand side is the network's own
``Network.rhs`` on the full state, and the trajectories come from CVODES.
"""

import dataclasses

import numpy as np
import pytest
from scipy.integrate._ivp.rk import RK45

from formlearn_sym.solver.compile import compiler_available
from formlearn_sym.solver.lowrank import (LowRankIntegrator, LowRankSettings, build_lowrank,
                                   lowrank_integrator)
from formlearn_sym.solver.lowrank.build import built_libraries
from formlearn_sym.network.assembly import build_network
from formlearn_sym.scenario import scenario_from_dict
from formlearn_sym.solver.engine import simulate

pytestmark = pytest.mark.skipif(not compiler_available(), reason="no C compiler")


@pytest.fixture(scope="module")
def nets(scaled):
    return {m: build_network(scaled, m) for m in ("learning", "experience")}


def _random_weights(sc, seed=0, scale=0.5):
    rng = np.random.default_rng(seed)
    return scale * rng.normal(size=(sc.n_agents, sc.lattice.size, 3))


def _full_rhs(net, p):
    return lambda x: np.asarray(net.rhs(x, p)).ravel()


def _dp5_stages(f, x0, h, f0=None):
    """The seven stage derivatives of one full-vector DP5 step (SciPy's tableau)."""
    K = [f(x0) if f0 is None else f0]
    for i in range(1, 6):
        K.append(f(x0 + h * sum(RK45.A[i][j] * K[j] for j in range(i))))
    y1 = x0 + h * np.array(K).T @ RK45.B
    K.append(f(y1))
    return np.array(K), y1


def _err_norm(K, x0, y1, h, rtol, atol):
    """Hairer's / SciPy's error norm over every state."""
    e = h * K.T @ RK45.E
    return float(np.sqrt(np.mean((e / (atol + rtol * np.maximum(abs(x0), abs(y1)))) ** 2)))


@pytest.mark.parametrize("mode", ["learning", "experience"])
def test_stage_form_equals_full_vector_dp5_step(scaled, nets, mode):
    net = nets[mode]
    W = _random_weights(scaled)
    x0 = net.initial_state(W if mode == "learning" else None)
    p = net.params(W)
    s = LowRankSettings()
    integ = LowRankIntegrator(net, build_lowrank(net), np.array([1.0]), s)
    h = 2e-3
    x1, err = integ.step(x0, h, p=p)
    K, y1 = _dp5_stages(_full_rhs(net, p), x0, h)
    # the same arithmetic up to summation order: round-off of the increments only
    inc = np.max(np.abs(y1 - x0))
    np.testing.assert_allclose(x1, y1, rtol=0, atol=1e-12 * inc)
    nw = net.layout.n_weights
    if nw:
        # weights separately: the low-rank form reaches them through S_l·S_s products
        dw = np.max(np.abs(y1[:nw] - x0[:nw]))
        np.testing.assert_allclose(x1[:nw], y1[:nw], rtol=0, atol=1e-12 * dw)
    # the error estimate is the full-vector one (all states, weights included)
    ref_err = _err_norm(K, x0, y1, h, s.rtol, s.atol)
    assert err == pytest.approx(ref_err, rel=1e-10)
    # DP5's continuous extension (SciPy's P matrix)
    Q = K.T @ RK45.P
    for theta in (0.25, 0.6, 0.9):
        ref = x0 + h * Q @ np.cumprod([theta] * 4)
        np.testing.assert_allclose(integ.dense(h, theta), ref, rtol=0, atol=1e-12 * inc)


def _reference_dp5(f, x0, t_end, rtol, atol):
    """Full-vector DP5 with the loop's starting step and PI controller (Hairer's dopri5)."""
    rms = lambda v: float(np.sqrt(np.mean(v * v)))  # noqa: E731
    f0 = f(x0)
    sc = atol + rtol * np.abs(x0)
    d0, d1 = rms(x0 / sc), rms(f0 / sc)
    h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
    h0 = min(h0, t_end)
    d2 = rms((f(x0 + h0 * f0) - f0) / sc) / h0
    dm = max(d1, d2)
    h1 = max(1e-6, h0 * 1e-3) if dm <= 1e-15 else (0.01 / dm) ** 0.2
    h = min(100 * h0, h1, t_end)
    t, x, facold, reject = 0.0, x0, 1e-4, False
    nsteps = netfails = 0
    errs = []
    while t < t_end:
        last = h >= (t_end - t) * (1 - 1e-12)
        if last:
            h = t_end - t
        K, y1 = _dp5_stages(f, x, h, f0)
        err = _err_norm(K, x, y1, h, rtol, atol)
        fac11 = err ** (0.2 - 0.04 * 0.75)
        fac = max(0.1, min(5.0, fac11 / facold ** 0.04 / 0.9))
        hnew = h / fac
        if err > 1.0:
            netfails += 1
            h = h / min(5.0, fac11 / 0.9)
            reject = True
            continue
        facold = max(err, 1e-4)
        if reject:
            hnew = min(hnew, h)
        reject = False
        errs.append(err)
        nsteps += 1
        t = t_end if last else t + h
        x, f0, h = y1, K[6], hnew
    return x, nsteps, netfails, errs


def test_step_controller_equals_full_vector_reference(scaled, nets):
    """Starting step, accepted/rejected decisions and step sizes: the same as a Python
    full-vector DP5 with the same controller, over the stiff start of the transient."""
    net = nets["learning"]
    x0 = net.initial_state(_random_weights(scaled, seed=3, scale=0.2))
    s = LowRankSettings(rtol=1e-6, atol=1e-8)
    t_end = 0.15
    integ = LowRankIntegrator(net, build_lowrank(net), np.array([t_end]), s)
    X = integ(x0=x0)["xf"]
    st = integ.stats()
    x_ref, nsteps, netfails, errs = _reference_dp5(_full_rhs(net, net.params()), x0, t_end, s.rtol, s.atol)
    assert netfails > 0  # the test must exercise rejections
    assert (st["nsteps"], st["netfails"]) == (nsteps, netfails)
    assert st["err_last"] == pytest.approx(errs[-1], rel=1e-6)
    assert all(e <= 1.0 for e in errs)
    # accepted steps have error ≤ 1 (in units of the tolerance): the two runs agree far
    # inside it, to the round-off the closed loop amplifies over ~100 steps
    np.testing.assert_allclose(X[:, -1], x_ref, rtol=0, atol=1e-9 * np.max(np.abs(x_ref)))


@pytest.fixture(scope="module")
def tight_cvodes(scaled, nets):
    # CVODES Adams at rtol 1e-10 (compiled RHS), the reference of docs/speed.md
    so = dataclasses.replace(scaled.solver, method="adams", rtol=1e-10, atol=1e-12)
    return simulate(nets["learning"], 5.0, settings=so)


def test_trajectory_matches_tight_cvodes(scaled, nets, tight_cvodes):
    net = nets["learning"]
    tight = simulate(net, 5.0, settings=dataclasses.replace(
        scaled.solver, method="lowrank", rtol=1e-10, atol=1e-12))
    assert tight.ok and tight.stats["method"] == "lowrank"
    np.testing.assert_array_equal(tight.time, tight_cvodes.time)
    # two tight runs of different methods: both errors ~1e-7 m at 5 s (docs/speed.md)
    assert np.max(np.abs(tight.eta - tight_cvodes.eta)) < 1e-5
    # the network output (weights through ŴᵀS) along with it; |ŴᵀS| reaches ~50 here
    np.testing.assert_allclose(tight.WS, tight_cvodes.WS, rtol=0,
                               atol=1e-5 * np.max(np.abs(tight_cvodes.WS)))
    dflt = simulate(net, 5.0, settings=dataclasses.replace(scaled.solver, method="lowrank"))
    bdf = simulate(net, 5.0, settings=scaled.solver)
    err_lr = np.max(np.abs(dflt.eta - tight_cvodes.eta))
    err_bdf = np.max(np.abs(bdf.eta - tight_cvodes.eta))
    # at the shipped rtol 1e-6 the transient error is mm-level (bdf: 1.5e-2 m over 20 s)
    assert err_lr < 1e-2 and err_bdf < 5e-2
    assert dflt.stats["nsteps"] > 0 and dflt.stats["nfevals"] >= 6 * dflt.stats["nsteps"]


def test_experience_phase_matches_tight_cvodes(scaled, nets):
    net = nets["experience"]
    W = _random_weights(scaled, seed=1)
    so = scaled.solver
    ref = simulate(net, 5.0, weights=W, settings=dataclasses.replace(
        so, method="adams", rtol=1e-10, atol=1e-12))
    lr = simulate(net, 5.0, weights=W, settings=dataclasses.replace(
        so, method="lowrank", rtol=1e-10, atol=1e-12))
    assert lr.ok
    assert np.max(np.abs(lr.eta - ref.eta)) < 1e-6  # measured 1.3e-8 over 10 s


def test_failures_raise_clear_errors(paper):
    net = build_network(paper, "learning")  # diverges at t ≈ 0.011 s from zero weights
    lib = build_lowrank(net)
    grid = np.array([0.1, 0.2])
    cases = [(LowRankSettings(), "below solver.min_step"),
             (LowRankSettings(max_num_steps=20), "solver.max_num_steps = 20")]
    for s, text in cases:
        integ = LowRankIntegrator(net, lib, grid, s)
        with pytest.raises(RuntimeError, match=text):
            integ(x0=net.initial_state())
        assert 0 < integ.stats()["tcur"] < 0.02
    integ = LowRankIntegrator(net, lib, grid, LowRankSettings())
    x = net.initial_state()
    x[net.layout.field(1, "nu").start] = np.nan
    with pytest.raises(RuntimeError, match="not finite"):
        integ(x0=x)
    with pytest.raises(ValueError, match="x0 has"):
        integ(x0=x[:-1])


def test_dense_output_grid_and_chunks(scaled, nets):
    """Grid points come from DP5's continuous extension (the last one from the step end):
    a call over ten outputs agrees with one-output calls, whose step sequences differ, to
    the tolerance."""
    net = nets["learning"]
    x0 = net.initial_state()
    s = LowRankSettings(rtol=1e-9, atol=1e-11)
    lib = build_lowrank(net)
    grid = 0.05 * np.arange(1, 11)
    X = LowRankIntegrator(net, lib, grid, s)(x0=x0)["xf"]
    assert X.shape == (net.layout.size, 10) and X.flags.f_contiguous
    for k in (2, 6, 9):
        Xk = LowRankIntegrator(net, lib, np.array([grid[k]]), s)(x0=x0)["xf"][:, 0]
        np.testing.assert_allclose(X[:, k], Xk, rtol=0, atol=1e-6 * np.max(np.abs(Xk)))


def test_generic_flags_agree_with_native(scaled, nets):
    net = nets["learning"]
    x0 = net.initial_state(_random_weights(scaled))
    s = LowRankSettings(fixed_step=2e-3)
    grid = np.array([0.02])
    a = LowRankIntegrator(net, build_lowrank(net, native=True), grid, s)(x0=x0)["xf"]
    b = LowRankIntegrator(net, build_lowrank(net, native=False), grid, s)(x0=x0)["xf"]
    # FMA contraction at -march=native: round-off differences only
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.max(np.abs(a)))
    libs = built_libraries(net)
    assert len({str(lib.info.library) for lib in libs.values()}) == 2  # flags in the key


def test_integrator_reused_and_stats(scaled, nets):
    import dataclasses

    from formlearn_sym.solver.backend import rhs_backend

    net = nets["learning"]
    so = dataclasses.replace(scaled.solver, method="lowrank", compile=False)
    backend = rhs_backend(net, so)
    a = backend.integrator(net, np.array([0.5, 1.0]), so)
    b = backend.integrator(net, np.array([0.5, 1.0]), so)
    assert a is b and type(a).__name__ == "LowRankIntegrator"  # through the registry
    a(x0=net.initial_state())
    st = a.stats()
    assert set(st) >= {"nsteps", "nfevals", "netfails"} and st["tcur"] == pytest.approx(1.0)


def test_pickled_integrator_keeps_working(scaled):
    """Sweep workers may receive pickled integrators: the C context is rebuilt from the
    cached library, not copied as process memory."""
    import pickle

    net = build_network(scaled, "learning")
    integ = lowrank_integrator(net, np.array([0.2]), scaled.solver)
    X = integ(x0=net.initial_state())["xf"]
    integ2 = pickle.loads(pickle.dumps(integ))
    assert integ2 is not integ
    np.testing.assert_array_equal(integ2(x0=net.initial_state())["xf"], X)  # same C, same bits


def test_scenario_accepts_method(scaled):
    from formlearn_sym.scenario import scenario_to_dict

    d = scenario_to_dict(scaled)
    d["solver"]["method"] = "lowrank"
    assert scenario_from_dict(d).solver.method == "lowrank"


def test_without_compiler_falls_back_to_cvodes_vm(scaled, nets, monkeypatch):
    import formlearn_sym.solver.compile as compile_mod

    monkeypatch.setattr(compile_mod, "compiler_available", lambda cc=None: False)
    so = dataclasses.replace(scaled.solver, method="lowrank")
    with pytest.warns(RuntimeWarning, match="needs a C compiler"):
        r = simulate(nets["learning"], 0.5, settings=so)
    assert r.ok and r.stats["method"] == "adams"


@pytest.mark.slow
def test_long_run_statistics_match_cvodes(scaled, nets):
    """Beyond ~20 s the closed loop amplifies round-off (docs/speed.md): compare the
    tracking RMS of the last leader period, not trajectories."""
    net = nets["learning"]
    so = dataclasses.replace(scaled.solver, rtol=1e-8, atol=1e-10)
    a = simulate(net, 100.0, settings=so)
    b = simulate(net, 100.0, settings=dataclasses.replace(so, method="lowrank"))
    assert a.ok and b.ok

    def rms(r):
        e = r.tracking_error()[r.last_periods(1)][:, :, 0:2]
        return np.sqrt(np.mean(np.sum(e * e, axis=2), axis=0))

    np.testing.assert_allclose(rms(b), rms(a), rtol=1e-2)


def test_divergence_is_diagnosed(paper):
    net = build_network(paper, "learning")  # leaves every envelope at t ≈ 0.011 s
    r = simulate(net, 1.0, settings=dataclasses.replace(paper.solver, method="lowrank"))
    assert r.status == "diverged" and r.diagnosis["time"] < 0.02


def _segment_inputs(net, n_seg=3):
    """Three segments with different Γ columns, a grid with points inside them."""
    P = np.asfortranarray(np.repeat(net.params()[:, None], n_seg, axis=1))
    ends = np.array([0.04, 0.1, 0.15])[:n_seg]
    grid = np.array([0.02, 0.04, 0.07, 0.1, 0.12, 0.15])
    grid = grid[grid <= ends[-1] + 1e-12]
    return P, ends, grid


@pytest.mark.parametrize("n_seg", [1, 3])
def test_run_segments_is_run_into_the_given_block(scaled, nets, n_seg):
    """The engine's path: the same C call as run (the same bits), written into ``out``."""
    net = nets["learning"]
    x0 = net.initial_state(_random_weights(scaled))
    P, ends, grid = _segment_inputs(net, n_seg)
    integ = LowRankIntegrator(net, build_lowrank(net), None, scaled.solver)
    ref = integ.run(x0, P if n_seg > 1 else P[:, 0], grid, ends=ends if n_seg > 1 else None)
    block = np.full((net.layout.size, grid.size + 2), np.nan, order="F")
    out = block[:, 1:1 + grid.size]
    got = integ.run_segments(x0, P, ends, grid, out=out)
    assert got is out
    np.testing.assert_array_equal(out, ref)
    assert np.isnan(block[:, 0]).all() and np.isnan(block[:, -1]).all()  # only its columns


@pytest.mark.parametrize("bad", ["decreasing_grid", "ends_short_of_grid", "c_order_p"])
def test_run_segments_refuses_what_run_refuses(scaled, nets, bad):
    net = nets["learning"]
    x0 = net.initial_state()
    P, ends, grid = _segment_inputs(net)
    integ = LowRankIntegrator(net, build_lowrank(net), None, scaled.solver)
    if bad == "decreasing_grid":
        grid = grid[::-1].copy()
    elif bad == "ends_short_of_grid":
        ends = ends * 0.5
    else:  # not the engine's layout: run() takes it (and copies it) with the same result
        np.testing.assert_array_equal(integ.run_segments(x0, np.ascontiguousarray(P), ends, grid),
                                      integ.run(x0, P, grid, ends=ends))
        return
    with pytest.raises(ValueError, match="grid|ends"):
        integ.run_segments(x0, P, ends, grid)


def test_out_block_must_fit(scaled, nets):
    net = nets["learning"]
    integ = LowRankIntegrator(net, build_lowrank(net), None, scaled.solver)
    grid = np.array([0.01, 0.02])
    for out in (np.empty((net.layout.size, 3), order="F"), np.empty((net.layout.size, 2))):
        with pytest.raises(ValueError, match="out must be"):
            integ.run(net.initial_state(), None, grid, out=out)
