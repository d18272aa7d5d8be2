"""Windup of the adaptation law (17) under thrust limits, and the anti-windup remedy, measured.

One agent of a scenario learns while tracking the leader's exact orbit directly
(:func:`~formlearn_sym.sea.leader_orbit.leader_orbit`; no observer, so the experiment
isolates the lower layer): plant (1), controller (16) with its RBF regressor, law (17),
the delivered force clamped to τ_max (:func:`~formlearn_sym.sea.actuators.saturation_function`)
and, optionally, the auxiliary system of :func:`~formlearn_sym.sea.actuators.anti_windup_function`
feeding z̄2 = z2 − ξ2 to (17). It starts from the agent's initial condition with Ŵ = 0.

State: [η (3), ν (3), vec Ŵ (3 N_n), ξ1 (3), ξ2 (3)] (ξ stays 0 without anti-windup).
CVODES Adams with functional iteration (no Jacobian of the 1,542 states is formed).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..lower.adaptation import adaptation_law
from ..lower.controller import controller_function
from ..lower.plant import plant_function
from ..scenario import Scenario
from .actuators import anti_windup_function, saturation_fraction, saturation_function
from .leader_orbit import leader_orbit

__all__ = ["WindupResult", "windup_run"]


@dataclass(frozen=True)
class WindupResult:
    """One run of :func:`windup_run`.

    Attributes
    ----------
    tau_max : (3,) array
        Limits (N, N, N·m).
    anti_windup : bool
    time : (n,) array
        Output times (s).
    z1_xy : (n,) array
        |(z1_x, z1_y)|, the planar tracking error on the true state (m).
    weight_norm : (n,) array
        ‖Ŵ‖_F.
    saturated : (3,) array
        Fraction of the output samples with the delivered τ at its limit, per axis.
    wall_s : float
    """

    tau_max: np.ndarray
    anti_windup: bool
    time: np.ndarray
    z1_xy: np.ndarray
    weight_norm: np.ndarray
    saturated: np.ndarray
    wall_s: float

    def rms_last(self, seconds: float) -> float:
        """RMS of |z1_xy| over the last ``seconds`` (m)."""
        sel = self.time > self.time[-1] - seconds
        return float(np.sqrt(np.mean(self.z1_xy[sel] ** 2)))


def windup_run(scenario: Scenario, agent_id: int, tau_max, anti_windup: bool,
               duration: float = 300.0, output_dt: float = 1.0, rtol: float = 1e-6,
               atol: float = 1e-8) -> WindupResult:
    """Learn on one agent with thrust limits, with or without the anti-windup system.

    Parameters
    ----------
    scenario : Scenario
        Gains, lattice and leader; the agent's hydrodynamics and initial condition.
    agent_id : int
    tau_max : (3,) float
        Limits (N, N, N·m); ``inf`` (or a huge value) for none.
    anti_windup : bool
        Train (17) on z2 − ξ2 (True) or on z2 (the paper's law).
    duration, output_dt : float
        Span and output spacing (s).
    rtol, atol : float
        CVODES tolerances.

    Returns
    -------
    WindupResult
    """
    a = next(x for x in scenario.agents if x.id == agent_id)
    g, lat = scenario.gains, scenario.lattice
    nn = lat.size
    M, K1, K2 = (ca.DM(np.asarray(m, float)) for m in (a.hydro.mass_matrix(), g.K1, g.K2))
    lim = np.asarray(tau_max, float)
    ctrl = controller_function(lat, constants={"M": a.hydro.mass_matrix(), "K1": g.K1,
                                               "K2": g.K2, "offset": a.offset})
    plant, sat, aw = plant_function(a), saturation_function(), anti_windup_function()

    t = ca.MX.sym("t")
    ref, ref_dot, ref_ddot = leader_orbit(scenario, t)
    x = ca.MX.sym("x", 12 + 3 * nn)
    eta, nu = x[0:3], x[3:6]
    W = ca.reshape(x[6:6 + 3 * nn], nn, 3)
    xi1, xi2 = x[6 + 3 * nn:9 + 3 * nn], x[9 + 3 * nn:12 + 3 * nn]
    o = ctrl(eta=eta, nu=nu, eta_ref=ref, eta_ref_dot=ref_dot, eta_ref_ddot=ref_ddot, W=W)
    tau, dtau = sat(o["tau"], ca.DM(lim))
    eta_dot, nu_dot = plant(eta, nu, tau)
    xi1_dot, xi2_dot, z2_bar = aw(eta[2], xi1, xi2, dtau, o["z2"], M, K1, K2)
    if not anti_windup:
        xi1_dot, xi2_dot, z2_bar = ca.MX.zeros(3), ca.MX.zeros(3), o["z2"]
    W_dot = adaptation_law(o["S"], z2_bar, W, g.Gamma, g.sigma)
    ode = ca.vertcat(eta_dot, nu_dot, ca.vec(W_dot), xi1_dot, xi2_dot)

    n = max(1, int(round(duration / output_dt)))
    grid = output_dt * np.arange(1, n + 1)
    opts = {"linear_multistep_method": "adams", "nonlinear_solver_iteration": "functional",
            "abstol": atol, "reltol": rtol, "max_num_steps": 10**6,
            "disable_internal_warnings": True}
    integ = ca.integrator("windup", "cvodes", {"x": x, "t": t, "ode": ode}, 0.0, grid, opts)
    x0 = np.zeros(x.shape[0])
    x0[0:3], x0[3:6] = a.eta0, a.nu0
    t0 = time.perf_counter()
    X = np.array(integ(x0=x0)["xf"])
    wall = time.perf_counter() - t0
    out = ca.Function("windup_outputs", [x, t], [o["z1"], tau, ca.norm_fro(W)],
                      ["x", "t"], ["z1", "tau", "W_norm"]).map(n)
    z1, taus, wn = out(X, grid)
    z1 = np.array(z1)
    taus = np.array(taus).T.reshape(n, 1, 3)
    return WindupResult(lim, bool(anti_windup), grid, np.hypot(z1[0], z1[1]),
                        np.array(wn).ravel(), saturation_fraction(taus, lim)[0], wall)


def main() -> None:
    """Print the table of docs/at_sea.md (``python -m formlearn_sym.sea.windup``)."""
    from ..scenario import load_preset

    sc = load_preset("scaled")
    print("| τ_max (N, N, N·m) | law (17) trained on | RMS |z1| last 20 s (m) | max ‖Ŵ‖ | "
          "saturated (X, Y, N) |\n|---|---|---|---|---|")
    for lim in ((np.inf,) * 3, (100.0, 100.0, 20.0), (30.0, 30.0, 5.0)):
        for aw in ((False,) if np.isinf(lim[0]) else (False, True)):
            r = windup_run(sc, 2, lim, aw)
            sat = ", ".join(f"{100 * s:.0f} %" for s in r.saturated)
            print(f"| {', '.join(f'{v:g}' for v in lim)} | {'z2 − ξ2' if aw else 'z2'} | "
                  f"{r.rms_last(20):.3f} | {r.weight_norm.max():.4g} | {sat} |")


if __name__ == "__main__":
    main()
