"""Theorem 2: gain conditions, and the nominal tracking-error dynamics (18) with W̃ = 0.

Our copy of Theorem 2 lost the bars over λ. Its proof splits K2 = K1 + K22 with K22 ≻ 0, so
K2 − K1 ≻ 0 is the condition checked; the printed λ(K2) > 2 λ(K1), read as
λ_min(K2) > 2 λ_max(K1), is reported with its margin as a warning (the paper's own simulation
gains K1 = 30 I, K2 = 50 I violate it). See docs/check.md.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..linalg import is_spd, sym_eig
from ..lower.plant import rotation
from ..scenario import Scenario
from .eigen import scale
from .inputs import DEFAULT_TOL
from .report import AgentGainReport, Finding, Theorem2Report
from .text import fmt_c, fmt_reals

__all__ = ["DEFAULT_HEADINGS", "tracking_error_function", "tracking_error_jacobian_function",
           "check_theorem2"]

#: Reference headings ψ_d sampled for the nominal tracking-error Jacobian of Theorem 2.
DEFAULT_HEADINGS = 16


def tracking_error_function(name: str = "tracking_error_dynamics") -> ca.Function:
    """Nominal tracking-error dynamics (18) with W̃ = 0 and ε = 0.

        ż1 = −K1 z1 + J(ψ) z2,    ż2 = M⁻¹(−Jᵀ(ψ) z1 − K2 z2),    ψ = ψ_d + z1[2]

    Returns
    -------
    casadi.Function
        Inputs ``z1`` (3), ``z2`` (3), ``psi_d`` (reference heading), ``M``, ``K1``, ``K2``
        (3×3); outputs ``z1_dot``, ``z2_dot``.
    """
    z1 = ca.SX.sym("z1", 3)
    z2 = ca.SX.sym("z2", 3)
    psi_d = ca.SX.sym("psi_d")
    M = ca.SX.sym("M", 3, 3)
    K1 = ca.SX.sym("K1", 3, 3)
    K2 = ca.SX.sym("K2", 3, 3)
    J = rotation(psi_d + z1[2])
    z1_dot = -ca.mtimes(K1, z1) + ca.mtimes(J, z2)
    z2_dot = ca.solve(M, -ca.mtimes(J.T, z1) - ca.mtimes(K2, z2))
    return ca.Function(name, [z1, z2, psi_d, M, K1, K2], [z1_dot, z2_dot],
                       ["z1", "z2", "psi_d", "M", "K1", "K2"], ["z1_dot", "z2_dot"])


def tracking_error_jacobian_function(name: str = "tracking_error_jacobian") -> ca.Function:
    """``casadi.jacobian`` of :func:`tracking_error_function` in z = [z1; z2] at z = 0.

    Returns
    -------
    casadi.Function
        Inputs ``psi_d``, ``M``, ``K1``, ``K2``; output ``J`` (6×6).
    """
    f = tracking_error_function()
    z1, z2, psi_d, M, K1, K2 = f.sx_in()
    z = ca.vertcat(z1, z2)
    J = ca.jacobian(ca.vertcat(*f(z1, z2, psi_d, M, K1, K2)), z)
    J0 = ca.substitute(J, z, ca.SX.zeros(6))
    return ca.Function(name, [psi_d, M, K1, K2], [J0], ["psi_d", "M", "K1", "K2"], ["J"])


def _gain_findings(g, t1, t2, lam21: np.ndarray, stated: float) -> tuple[list, list]:
    fails, warns = [], []
    for key, t in (("K1", t1), ("K2", t2)):
        if not t.ok:
            Kk = np.asarray(getattr(g, key), float)
            if not np.all(np.isfinite(Kk)):
                what = "not finite"
            elif not t.symmetric:
                what = f"not symmetric (max |K - K^T| = {t.asymmetry:.3g})"
            else:
                what = "not positive definite"
            fails.append(Finding(
                f"theorem2.{key}",
                f"gains.{key} is {what}; eigenvalues of its symmetric part "
                f"{fmt_reals(t.eigenvalues)}; Theorem 2 needs {key} symmetric positive definite"))
    if not lam21.min() > 0:
        fails.append(Finding(
            "theorem2.K2_minus_K1",
            f"K2 - K1 is not positive definite (lambda_min = {lam21.min():.6g}): the proofs of "
            "Theorems 2 and 5 split K2 = K1 + K22 with K22 positive definite"))
    if not stated > 0:
        lam1, lam2 = t1.eigenvalues, t2.eigenvalues
        warns.append(Finding(
            "theorem2.printed_condition",
            f"the condition as printed, lambda(K2) > 2 lambda(K1) read as lambda_min(K2) > "
            f"2 lambda_max(K1), fails: {lam2.min():.6g} <= 2 x {lam1.max():.6g} = "
            f"{2 * lam1.max():.6g} (margin {stated:.6g}). The proof only uses K2 - K1 > 0 "
            f"(lambda_min = {lam21.min():.6g}); the paper's own simulation gains "
            "(K1 = 30 I, K2 = 50 I) violate the printed condition too"))
    for key in ("sigma", "Gamma"):
        val = float(getattr(g, key))
        if not (math.isfinite(val) and val > 0):
            fails.append(Finding(f"theorem2.{key}",
                                 f"gains.{key} = {val:g}: Theorem 2 needs {key} > 0"))
    return fails, warns


def _nominal_slowest(jac: ca.Function, psis: np.ndarray, M, K1, K2) -> tuple[float, complex, float]:
    """(max Re λ, the eigenvalue, its scale) of the nominal Jacobian over the headings."""
    if not (np.all(np.isfinite(K1)) and np.all(np.isfinite(K2)) and np.all(np.isfinite(M))
            and abs(np.linalg.det(M)) > 0):
        return math.inf, complex(math.inf), 1.0
    n = psis.size
    Js = np.asarray(jac(psi_d=psis[None, :], M=np.tile(M, n), K1=np.tile(K1, n),
                        K2=np.tile(K2, n))["J"])
    best, slowest, s = -math.inf, 0j, 1.0
    for h in range(n):
        Jh = Js[:, 6 * h:6 * h + 6]
        ev = np.linalg.eigvals(Jh)
        i = int(np.argmax(ev.real))
        if ev[i].real > best:
            best, slowest, s = float(ev[i].real), complex(ev[i]), scale(Jh)
    return best, slowest, s


def check_theorem2(scenario: Scenario, tol: float = DEFAULT_TOL,
                   headings: int = DEFAULT_HEADINGS) -> Theorem2Report:
    """Theorem 2 gain conditions and the nominal tracking-error Jacobian.

    Conditions (failures): K1, K2, every M_i symmetric positive definite; σ > 0, Γ > 0;
    K2 − K1 positive definite (the proof's K2 = K1 + K22, K22 ≻ 0); the Jacobian of (18)
    with W̃ = 0 Hurwitz at ``headings`` reference headings in [0, 2π).
    Warning: the printed λ(K2) > 2 λ(K1), read as λ_min(K2) > 2 λ_max(K1).

    Parameters
    ----------
    scenario : Scenario
    tol : float
        Relative tolerance of the Hurwitz test.
    headings : int
        Number of sampled reference headings.

    Returns
    -------
    Theorem2Report
    """
    g = scenario.gains
    K1, K2 = np.asarray(g.K1, float), np.asarray(g.K2, float)
    t1, t2 = is_spd(K1), is_spd(K2)
    lam1, lam2 = t1.eigenvalues, t2.eigenvalues
    lam21 = sym_eig(K2 - K1)[0] if np.all(np.isfinite(K2 - K1)) else np.full(3, np.nan)
    stated = float(lam2.min() - 2.0 * lam1.max())
    fails, warns = _gain_findings(g, t1, t2, lam21, stated)
    jac = tracking_error_jacobian_function().map(headings)
    psis = np.linspace(0.0, 2.0 * np.pi, headings, endpoint=False)
    agents, unstable = [], []
    for a in scenario.agents:
        M = a.hydro.mass_matrix()
        tM = is_spd(M)
        rho = (float(min(2 * lam1.min(), 2 * lam1.min() / tM.eigenvalues.max()))
               if (t1.ok and tM.ok) else None)
        if not tM.ok:
            fails.append(Finding(
                f"theorem2.M[{a.id}]",
                f"agent {a.id}: mass matrix M is not symmetric positive definite "
                f"(eigenvalues {fmt_reals(tM.eigenvalues)})"))
        best, slowest, s = _nominal_slowest(jac, psis, M, K1, K2)
        if not best < -tol * s:
            unstable.append(f"agent {a.id} {fmt_c(slowest)}")
        agents.append(AgentGainReport(
            id=a.id, M_eigenvalues=tuple(float(x) for x in tM.eigenvalues), M_spd=tM.ok, rho=rho,
            nominal_max_real=best, nominal_slowest=slowest))
    if unstable:
        fails.append(Finding(
            "theorem2.nominal",
            "the nominal tracking-error dynamics (18) (W~ = 0) are not Hurwitz at z = 0; "
            f"largest-real-part eigenvalue over {headings} headings: " + ", ".join(unstable)))
    return Theorem2Report(
        K1_eigenvalues=tuple(float(x) for x in lam1), K2_eigenvalues=tuple(float(x) for x in lam2),
        K1_spd=t1.ok, K2_spd=t2.ok, K2_minus_K1_min_eig=float(lam21.min()), stated_margin=stated,
        sigma=float(g.sigma), Gamma=float(g.Gamma), headings=headings, agents=tuple(agents),
        failures=tuple(fails), warnings=tuple(warns),
    )
