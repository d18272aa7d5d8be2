"""What CVODES needs from a sampled signal: stop at the hold edges, or integrate a smooth one.

A sample-and-hold signal jumps at every sample time t_k. A multistep method that does not
know where the jumps are treats each as a sudden change of the solution's derivatives:
it rejects steps until the step is small enough to pass the jump within the tolerance,
and then restarts with a low order — or, with a step longer than the sample period, it
samples the signal at a few points and steps over edges without noticing. This module
measures the options on a problem with an exact answer, the first-order system

    ẋ = −a x + c + σ n(t),      x(0) = 0,

driven by seeded white samples n_k ~ N(0, 1) at f_s (the navigation noise's structure)
on top of a constant forcing c (a large smooth state, against which the tolerance is
measured, carrying a small noise response). With u_k = c + σ n_k the exact solution at
the sample times is the recursion x_{k+1} = φ x_k + (1 − φ) u_k / a (hold),
φ = e^{−a/f_s}, or x_{k+1} = φ x_k + [(1 − φ) u_k + s_k (h − (1 − φ)/a)]/a with
s_k = (u_{k+1} − u_k) f_s (linear interpolation, h = 1/f_s). Strategies:

``hold_stop``
    The held value is a parameter and the integration stops at every edge: one
    integrator over [0, h] called once per sample (the run's chunk boundaries placed at
    the sample times). Exact signal; every interval starts CVODES afresh.
``hold_through``
    One integration over the whole span with the held table inside the right-hand side
    (zero-order lookup); CVODES is not told where the edges are.
``hold_u``
    CasADi's piecewise-constant integrator input ``u`` on the sample grid.
``linear_through``
    The samples interpolated linearly (a continuous signal, kinks at t_k), one
    integration over the whole span.

:func:`measure_edges` returns, per strategy, the largest error at the sample times against
the exact recursion relative to the RMS of the noise response (the exact solution minus
its noise-free part c (1 − e^{−at})/a), CVODES' step count, right-hand
side evaluations, error-test failures and wall time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..lower.controller import controller_core_function
from ..lower.plant import plant_function
from ..scenario import Scenario, load_preset
from .gauss_markov import stream
from .leader_orbit import leader_orbit
from .navigation import noise_table, sampled_signal_function
from .settings import NavigationNoise

__all__ = ["STRATEGIES", "EdgeRow", "EdgeMeasurement", "measure_edges", "measure_edges_agent"]

#: The strategies of the module docstring, in report order.
STRATEGIES = ("hold_stop", "hold_through", "hold_u", "linear_through")


@dataclass(frozen=True)
class EdgeRow:
    """One strategy's result.

    Attributes
    ----------
    strategy : str
    ok : bool
        False when CVODES failed (``message`` says how).
    rel_error : float
        max_k |x(t_k) − x_exact(t_k)| / RMS(x_exact) (nan if failed).
    nsteps, nfevals, netfails : int
        CVODES steps, right-hand side evaluations and error-test failures, summed over calls.
    wall_s : float
        Wall time of the integration calls (s).
    message : str
    """

    strategy: str
    ok: bool
    rel_error: float
    nsteps: int
    nfevals: int
    netfails: int
    wall_s: float
    message: str = ""


@dataclass(frozen=True)
class EdgeMeasurement:
    """The measurement of :func:`measure_edges` and its settings."""

    a: float
    forcing: float
    sigma: float
    rate_hz: float
    duration: float
    rtol: float
    atol: float
    method: str
    rows: tuple[EdgeRow, ...]

    def row(self, strategy: str) -> EdgeRow:
        """The row of ``strategy``."""
        for r in self.rows:
            if r.strategy == strategy:
                return r
        raise KeyError(strategy)

    def table(self) -> str:
        """A Markdown table of the rows."""
        what = (f"one agent's loop, |λ|max = {self.a:.3g} 1/s" if math.isnan(self.forcing)
                else f"a = {self.a:g} 1/s, c = {self.forcing:g}, σ = {self.sigma:g}")
        head = (f"{what}, f_s = {self.rate_hz:g} Hz, {self.duration:g} s, "
                f"{self.method}, rtol {self.rtol:g}, atol {self.atol:g}\n\n"
                "| strategy | rel. error | steps | RHS evals | error-test fails | wall (ms) |\n"
                "|---|---|---|---|---|---|\n")
        lines = []
        for r in self.rows:
            err = f"{r.rel_error:.1e}" if r.ok else f"failed ({r.message})"
            lines.append(f"| {r.strategy} | {err} | {r.nsteps} | {r.nfevals} | {r.netfails} | "
                         f"{1e3 * r.wall_s:.0f} |")
        return head + "\n".join(lines) + "\n"


def _options(rtol, atol, method):
    opts = {"abstol": atol, "reltol": rtol, "max_num_steps": 200000,
            "disable_internal_warnings": True, "show_eval_warnings": False}
    if method == "bdf":
        opts.update({"linear_multistep_method": "bdf", "nonlinear_solver_iteration": "newton"})
    else:
        opts.update({"linear_multistep_method": "adams",
                     "nonlinear_solver_iteration": "functional"})
    return opts


def _stats(integ) -> tuple[int, int, int]:
    st = integ.stats()
    return int(st.get("nsteps", 0)), int(st.get("nfevals", 0)), int(st.get("netfails", 0))


def _exact_recursions(w: np.ndarray, a: float, h: float, n: int):
    """x(t_k) of the module docstring's problem, exactly: held samples and linear interpolation."""
    phi = np.exp(-a * h)
    exact_hold = np.zeros(n + 1)
    exact_lin = np.zeros(n + 1)
    for k in range(n):
        exact_hold[k + 1] = phi * exact_hold[k] + (1 - phi) / a * w[k]
        s = (w[k + 1] - w[k]) / h
        exact_lin[k + 1] = phi * exact_lin[k] + ((1 - phi) * w[k] + s * (h - (1 - phi) / a)) / a
    return exact_hold, exact_lin


def _edge_integrator(strat: str, x, a: float, h: float, times: np.ndarray, w: np.ndarray,
                     rate_hz: float, opts: dict):
    """The CVODES integrator of one strategy for ẋ = −a x + signal."""
    grid = times[1:]
    if strat == "hold_stop":
        p = ca.MX.sym("p")
        return ca.integrator("edge_stop", "cvodes", {"x": x, "p": p, "ode": -a * x + p},
                             0.0, [h], opts)
    if strat == "hold_u":
        u = ca.MX.sym("u")
        return ca.integrator("edge_u", "cvodes", {"x": x, "u": u, "ode": -a * x + u},
                             0.0, grid, opts)
    interp = "hold" if strat == "hold_through" else "linear"
    sig = sampled_signal_function(times, w[:, None], rate_hz, interp)
    t = ca.MX.sym("t")
    return ca.integrator("edge_through", "cvodes",
                         {"x": x, "t": t, "ode": -a * x + sig(t)}, 0.0, grid, opts)


def _edge_solve(strat: str, integ, w: np.ndarray, n: int):
    """x(t_1..t_n) and the CVODES counters (steps, RHS evaluations, error-test failures)."""
    if strat == "hold_stop":
        xs, tot = [0.0], np.zeros(3, int)
        for k in range(n):
            xs.append(float(integ(x0=xs[-1], p=w[k])["xf"]))
            tot += _stats(integ)
        return np.array(xs[1:]), tot
    if strat == "hold_u":
        return np.array(integ(x0=0.0, u=w[None, :n])["xf"]).ravel(), _stats(integ)
    return np.array(integ(x0=0.0)["xf"]).ravel(), _stats(integ)


def measure_edges(a: float = 1.0, rate_hz: float = 10.0, duration: float = 20.0, seed: int = 0,
                  rtol: float = 1e-6, atol: float = 1e-8, method: str = "bdf",
                  forcing: float = 0.0, sigma: float = 1.0,
                  strategies=STRATEGIES) -> EdgeMeasurement:
    """Run the strategies of the module docstring on ẋ = −a x + n(t).

    Parameters
    ----------
    a : float
        Decay rate (1/s): 1 is slower than the sampling, 50 is the stiffness of the
        lower layer's K2 loop.
    rate_hz : float
        Sample rate f_s (Hz).
    duration : float
        Span (s); duration·f_s edges.
    seed : int
        Seed of the samples (unit-variance white).
    forcing, sigma : float
        c and σ of the problem: c ≫ σ makes the noise response small against the state
        that sets CVODES' tolerance.
    rtol, atol : float
        CVODES tolerances (the project's defaults).
    method : {"bdf", "adams"}
    strategies : sequence of str

    Returns
    -------
    EdgeMeasurement
    """
    h = 1.0 / rate_hz
    n = int(round(duration * rate_hz))
    w = forcing + sigma * stream(seed, 0).standard_normal(n + 1)
    times = h * np.arange(n + 1)
    exact_hold, exact_lin = _exact_recursions(w, a, h, n)
    opts = _options(rtol, atol, method)
    x = ca.MX.sym("x")
    rows = []
    for strat in strategies:
        exact = exact_lin if strat == "linear_through" else exact_hold
        smooth = forcing / a * (1 - np.exp(-a * times[1:]))
        scale = float(np.sqrt(np.mean((exact[1:] - smooth) ** 2)))
        t0 = time.perf_counter()
        try:
            integ = _edge_integrator(strat, x, a, h, times, w, rate_hz, opts)
            got, (ns, nf, ne) = _edge_solve(strat, integ, w, n)
        except RuntimeError as exc:
            msg = "CV_ERR_FAILURE" if "CV_ERR_FAILURE" in str(exc) else str(exc).splitlines()[-1][:60]
            rows.append(EdgeRow(strat, False, float("nan"), *_stats(integ),
                                time.perf_counter() - t0, msg))
            continue
        wall = time.perf_counter() - t0
        err = float(np.max(np.abs(got - exact[1:])) / scale)
        rows.append(EdgeRow(strat, True, err, int(ns), int(nf), int(ne), wall))
    return EdgeMeasurement(a, forcing, sigma, rate_hz, duration, rtol, atol, method, tuple(rows))


class _AgentLoop:
    """One agent's closed lower layer (plant (1) + controller (16), ŴᵀS = 0) on the exact
    leader orbit, its measurements disturbed by a sampled noise signal."""

    def __init__(self, scenario: Scenario, agent_id: int, noise: NavigationNoise,
                 duration: float, method: str):
        agent = next(a for a in scenario.agents if a.id == agent_id)
        g = scenario.gains
        A0 = np.asarray(scenario.leader.A0, float)
        chi0 = np.asarray(scenario.leader.chi0, float)
        self.plant = plant_function(agent)
        self.ctrl = controller_core_function(constants={
            "M": agent.hydro.mass_matrix(), "K1": g.K1, "K2": g.K2, "offset": agent.offset,
            "WS": np.zeros(3)})
        self.tab = tab = noise_table(noise, [agent_id], duration)
        self.rate_hz = noise.rate_hz
        self.h = 1.0 / noise.rate_hz
        self.n = tab.time.size - 1
        self.grid = tab.time[1:]
        self.method = method
        self.t = ca.MX.sym("t")
        self.ref = leader_orbit(scenario, self.t)
        self.x = ca.MX.sym("x", 6)
        self.nz = ca.MX.sym("noise", 6)
        x0 = np.r_[chi0[0:3] + np.asarray(agent.offset), chi0[3:6]]
        # x0 starts on the reference: eta = eta_0 + d, nu = alpha(0) = J^T eta_0_dot
        psi0 = x0[2]
        Jt = np.array([[np.cos(psi0), np.sin(psi0), 0], [-np.sin(psi0), np.cos(psi0), 0], [0, 0, 1]])
        x0[3:6] = Jt @ (A0 @ chi0)[0:3]
        self.x0 = x0

    def ode(self, noise_expr):
        """(η̇, ν̇) with the controller reading η + n_η, ν + n_ν."""
        ref, ref_dot, ref_ddot = self.ref
        eta, nu = self.x[0:3], self.x[3:6]
        meas = noise_expr
        tau = self.ctrl(eta=eta + meas[0:3], nu=nu + meas[3:6], eta_ref=ref, eta_ref_dot=ref_dot,
                        eta_ref_ddot=ref_ddot)["tau"]
        ed, nd = self.plant(eta, nu, tau)
        return ca.vertcat(ed, nd)

    def run(self, strategy: str, rt: float, at: float, values: np.ndarray):
        """States at the sample times 1..n and the CVODES counters of one strategy."""
        x, t, nz, tab = self.x, self.t, self.nz, self.tab
        opts = _options(rt, at, self.method)
        total = np.zeros(3, int)
        if strategy == "hold_stop":
            tl = ca.MX.sym("tl")
            t0p = ca.MX.sym("t0")
            f = ca.Function("f", [x, t, nz], [self.ode(nz)])
            integ = ca.integrator("agent_stop", "cvodes",
                                  {"x": x, "t": tl, "p": ca.vertcat(t0p, nz),
                                   "ode": f(x, t0p + tl, nz)}, 0.0, [self.h], opts)
            xs = [self.x0]
            for k in range(self.n):
                xs.append(np.array(integ(x0=xs[-1], p=np.r_[tab.time[k], values[k]])["xf"]).ravel())
                total += _stats(integ)
            return np.array(xs[1:]), total
        interp = "hold" if strategy == "hold_through" else "linear"
        sig = sampled_signal_function(tab.time, values, self.rate_hz, interp)
        integ = ca.integrator("agent_through", "cvodes", {"x": x, "t": t, "ode": self.ode(sig(t))},
                              0.0, self.grid, opts)
        X = np.array(integ(x0=self.x0)["xf"]).T
        return X, np.array(_stats(integ))

    def stiffness(self) -> float:
        """|λ|max of the noise-free loop's Jacobian at t = 0 and x0 (1/s)."""
        jac = ca.Function("loop_jacobian", [self.x, self.t],
                          [ca.jacobian(self.ode(ca.DM.zeros(6)), self.x)])
        return float(np.max(np.abs(np.linalg.eigvals(np.array(jac(self.x0, 0.0))))))


def measure_edges_agent(scenario: Scenario, agent_id: int = 2,
                        noise: NavigationNoise | None = None, duration: float = 20.0,
                        rtol: float = 1e-6, atol: float = 1e-8, method: str = "bdf",
                        strategies=("hold_stop", "hold_through", "linear_through")
                        ) -> EdgeMeasurement:
    """The same comparison on one agent's closed lower layer (plant (1) + controller (16)).

    The agent tracks the leader's exact orbit (η_0(t) = first three entries of
    exp(A0 t) χ0, its derivatives from A0; no observer), with ŴᵀS = 0, starting on the
    reference; its controller reads η + n_η, ν + n_ν from :func:`noise_table`. There is
    no closed form, so the reference solution is ``hold_stop`` at rtol 1e-11, atol 1e-12,
    and the error is taken relative to the RMS of the noise response (that reference
    minus the noise-free run at the same tight tolerance), over all 6 states.

    Parameters
    ----------
    scenario : Scenario
    agent_id : int
    noise : NavigationNoise, optional
        Default: σ_η = (0.05 m, 0.05 m, 0.005 rad), σ_ν = (0.02 m/s, 0.02 m/s,
        0.002 rad/s), white, held at 10 Hz.
    duration, rtol, atol, method, strategies
        As :func:`measure_edges` (``hold_u`` is not offered).

    Returns
    -------
    EdgeMeasurement
        ``a`` is the stiffest closed-loop rate |λ|max of the noise-free loop at t = 0
        (1/s); ``forcing`` and ``sigma`` are nan.
    """
    noise = noise or NavigationNoise(sigma_eta=(0.05, 0.05, 0.005), sigma_nu=(0.02, 0.02, 0.002))
    loop = _AgentLoop(scenario, agent_id, noise, duration, method)
    run = loop.run
    vals = loop.tab.values[:, 0, :]
    exact, _ = run("hold_stop", 1e-11, 1e-12, vals)
    quiet, _ = run("hold_stop", 1e-11, 1e-12, np.zeros_like(vals))
    exact_lin = run("linear_through", 1e-11, 1e-12, vals)[0] if "linear_through" in strategies else None
    scale = float(np.sqrt(np.mean((exact - quiet) ** 2)))
    rows = []
    for strat in strategies:
        t0 = time.perf_counter()
        try:
            X, (ns, nf, ne) = run(strat, rtol, atol, vals)
        except RuntimeError as exc:
            rows.append(EdgeRow(strat, False, float("nan"), 0, 0, 0, time.perf_counter() - t0,
                                str(exc).splitlines()[-1][:60]))
            continue
        wall = time.perf_counter() - t0
        ref_sol = exact_lin if strat == "linear_through" else exact
        rows.append(EdgeRow(strat, True, float(np.max(np.abs(X - ref_sol)) / scale), int(ns),
                            int(nf), int(ne), wall))
    return EdgeMeasurement(loop.stiffness(), float("nan"), float("nan"), noise.rate_hz, duration,
                           rtol, atol, method, tuple(rows))


def main() -> None:
    """Print the measurement tables of docs/at_sea.md (``python -m formlearn_sym.sea.edges``)."""
    for a in (1.0, 50.0):
        for c, s in ((0.0, 1.0), (a, 1e-3)):
            print(measure_edges(a=a, forcing=c, sigma=s).table())
    sc = load_preset("scaled")
    print(measure_edges_agent(sc).table())
    print(measure_edges_agent(sc, rtol=1e-8, atol=1e-10).table())
    small = NavigationNoise(sigma_eta=(5e-4, 5e-4, 5e-5), sigma_nu=(2e-4, 2e-4, 2e-5))
    print(measure_edges_agent(sc, noise=small).table())


if __name__ == "__main__":
    main()
