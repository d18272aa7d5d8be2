"""AUV plant, eq. (1), and its unknown part F(Z) of eq. (14).

    η̇ = J(ψ) ν,     M ν̇ + C(ν) ν + D(ν) ν + g(η) + Δ(χ) = τ

with the 3-DOF (surge, sway, yaw) structure of CyberShip II; g = 0 (horizontal plane).
Only M and J are known to the controller.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..scenario.expr import parse_expression
from ..scenario import Agent, Hydrodynamics

__all__ = [
    "rotation",
    "rotation_derivative",
    "coriolis_matrix",
    "damping_matrix",
    "unmodelled_dynamics",
    "unknown_dynamics",
    "plant_function",
    "unknown_dynamics_function",
    "HydroSymbols",
]


def rotation(psi):
    """J(ψ) of eq. (1): body to global frame rotation about the vertical axis."""
    c, s = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def rotation_derivative(psi):
    """dJ/dψ (used by J̇ᵀ = r dJᵀ/dψ in eq. (13))."""
    c, s = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(ca.horzcat(-s, -c, 0), ca.horzcat(c, -s, 0), ca.horzcat(0, 0, 0))


def coriolis_matrix(h: Hydrodynamics, nu):
    """C(ν) of eq. (1), rigid-body plus added mass (paper's form)."""
    u, v, r = nu[0], nu[1], nu[2]
    M = h.mass_matrix()
    m11, m22, m23 = M[0, 0], M[1, 1], M[1, 2]
    c13 = -m22 * v - m23 * r
    c23 = m11 * u
    return ca.vertcat(
        ca.horzcat(0, 0, c13),
        ca.horzcat(0, 0, c23),
        ca.horzcat(-c13, -c23, 0),
    )


def damping_matrix(h: Hydrodynamics, nu):
    """D(ν) of eq. (1), linear plus quadratic (|·|) hydrodynamic damping."""
    u, v, r = nu[0], nu[1], nu[2]
    au, av, ar = ca.fabs(u), ca.fabs(v), ca.fabs(r)
    d11 = -(h.X_u + h.X_uu * au)
    d22 = -(h.Y_v + h.Y_vv * av + h.Y_rv * ar)
    d23 = -(h.Y_r + h.Y_vr * av + h.Y_rr * ar)
    d32 = -(h.N_v + h.N_vv * av + h.N_rv * ar)
    d33 = -(h.N_r + h.N_vr * av + h.N_rr * ar)
    return ca.vertcat(
        ca.horzcat(d11, 0, 0),
        ca.horzcat(0, d22, d23),
        ca.horzcat(0, d32, d33),
    )


def unmodelled_dynamics(agent: Agent, eta, nu):
    """Δ_i(χ_i) of eq. (1), parsed from the scenario's expression strings."""
    env = {"u": nu[0], "v": nu[1], "r": nu[2], "x": eta[0], "y": eta[1], "psi": eta[2]}
    return ca.vertcat(*[parse_expression(s, env) for s in agent.delta])


def unknown_dynamics(agent: Agent, eta, nu, hydro=None):
    """F_i = C_i(ν)ν + D_i(ν)ν + g_i + Δ_i(χ), eq. (14): what the RBF network learns.

    ``hydro`` replaces the agent's coefficients (a :class:`HydroSymbols`: inputs instead of
    numbers); Δ_i is always the agent's own.
    """
    h = agent.hydro if hydro is None else hydro
    return (ca.mtimes(coriolis_matrix(h, nu), nu) + ca.mtimes(damping_matrix(h, nu), nu)
            + unmodelled_dynamics(agent, eta, nu))


class HydroSymbols:
    """Symbolic stand-in for :class:`~formlearn_sym.scenario.Hydrodynamics`: the damping
    coefficients and M as inputs of a Function, so that one compiled kernel serves every
    value (the simulation's kernels; the firmware bakes the numbers in).

    Parameters
    ----------
    fields : sequence of str
        The damping coefficients carried, in order (``formlearn_sym.network.kernels.HYDRO_FIELDS``);
        every other coefficient of D(ν) is zero.
    """

    def __init__(self, fields):
        self.fields = tuple(fields)
        self.coefficients = ca.SX.sym("hydro", len(self.fields))
        self.M = ca.SX.sym("M", 3, 3)
        for k, f in enumerate(self.fields):
            setattr(self, f, self.coefficients[k])

    def mass_matrix(self):
        """M (an input)."""
        return self.M


def plant_function(agent: Agent, name: str | None = None, parametric: tuple | None = None
                   ) -> ca.Function:
    """The plant (1) of one AUV.

    Parameters
    ----------
    agent : Agent
    name : str, optional
        Default ``plant_<id>``.
    parametric : tuple of str, optional
        The damping coefficients to take as inputs (with M and M⁻¹) instead of the agent's
        numbers; the Δ expressions stay compiled in (they are the plant's structure).

    Returns
    -------
    casadi.Function
        ``plant_<id>(eta[3], nu[3], tau[3]) -> (eta_dot[3], nu_dot[3])``; parametric:
        ``plant_<id>(eta, nu, tau, hydro, M[3×3], Minv[3×3])``.
    """
    eta = ca.SX.sym("eta", 3)
    nu = ca.SX.sym("nu", 3)
    tau = ca.SX.sym("tau", 3)
    if parametric is None:
        Minv, ins, names, hs = ca.DM(np.linalg.inv(agent.hydro.mass_matrix())), [], [], None
    else:
        hs = HydroSymbols(parametric)
        Minv = ca.SX.sym("Minv", 3, 3)
        ins, names = [hs.coefficients, hs.M, Minv], ["hydro", "M", "Minv"]
    eta_dot = ca.mtimes(rotation(eta[2]), nu)
    nu_dot = ca.mtimes(Minv, tau - unknown_dynamics(agent, eta, nu, hs))
    return ca.Function(
        name or f"plant_{agent.id}", [eta, nu, tau, *ins], [eta_dot, nu_dot],
        ["eta", "nu", "tau", *names], ["eta_dot", "nu_dot"],
    )


def unknown_dynamics_function(agent: Agent, name: str | None = None,
                              parametric: tuple | None = None) -> ca.Function:
    """F_i(Z) of eq. (14) as a Function ``F_<id>(eta[3], nu[3]) -> (F[3])``; with
    ``parametric`` (as in :func:`plant_function`) ``F_<id>(eta, nu, hydro, M)``."""
    eta = ca.SX.sym("eta", 3)
    nu = ca.SX.sym("nu", 3)
    hs = None if parametric is None else HydroSymbols(parametric)
    ins, names = ([], []) if hs is None else ([hs.coefficients, hs.M], ["hydro", "M"])
    return ca.Function(
        name or f"F_{agent.id}", [eta, nu, *ins], [unknown_dynamics(agent, eta, nu, hs)],
        ["eta", "nu", *names], ["F"]
    )
