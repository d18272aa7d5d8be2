"""The virtual leader's exact orbit as CasADi expressions of time (for one-agent experiments).

χ0(t) = exp(A0 t) χ0(0) of eq. (2), written through the eigen-decomposition of A0 as a
real sum of exp(Re λ t)·cos/sin(Im λ t) terms, with η̇0 and η̈0 from A0 χ0 and A0² χ0.
Used where one agent tracks the leader directly, without the observer (3)(4), so that an
experiment isolates the lower layer.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..scenario import Scenario

__all__ = ["leader_orbit"]


def leader_orbit(scenario: Scenario, t) -> tuple:
    """(η0(t), η̇0(t), η̈0(t)) of the scenario's leader, each a 3-vector expression in ``t``.

    Parameters
    ----------
    scenario : Scenario
    t : casadi MX or SX scalar
        Time (s).

    Returns
    -------
    tuple of three (3) expressions
        Position/heading (m, m, rad), its first (m/s, rad/s) and second derivative.
    """
    A0 = np.asarray(scenario.leader.A0, float)
    chi0 = np.asarray(scenario.leader.chi0, float)
    lam, V = np.linalg.eig(A0)
    c = np.linalg.solve(V, chi0)
    rows = []
    for k in range(6):
        expr = 0
        for j in range(6):
            coef = V[k, j] * c[j]
            decay = ca.exp(lam[j].real * t)
            expr = expr + coef.real * decay * ca.cos(lam[j].imag * t) \
                - coef.imag * decay * ca.sin(lam[j].imag * t)
        rows.append(expr)
    chi_t = ca.vertcat(*rows)
    return (chi_t[0:3], ca.mtimes(ca.DM(A0), chi_t)[0:3],
            ca.mtimes(ca.DM(A0 @ A0), chi_t)[0:3])
