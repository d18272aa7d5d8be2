"""Virtual leader χ̇0 = A0 χ0, eq. (2)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..linalg import expm

__all__ = ["leader_function", "leader_state"]


def leader_function(A0: np.ndarray) -> ca.Function:
    """The leader's dynamics (2) as a CasADi Function.

    Parameters
    ----------
    A0 : (6, 6) array
        Leader system matrix.

    Returns
    -------
    casadi.Function
        ``leader(chi0[6]) -> (chi0_dot[6])``.
    """
    chi0 = ca.SX.sym("chi0", 6)
    return ca.Function(
        "leader", [chi0], [ca.mtimes(ca.DM(np.asarray(A0, float)), chi0)], ["chi0"], ["chi0_dot"]
    )


def leader_state(A0: np.ndarray, chi0_0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Exact leader trajectory χ0(t) = exp(A0 t) χ0(0), eq. (2); shape (len(t), 6)."""
    A0 = np.asarray(A0, float)
    x0 = np.asarray(chi0_0, float)
    return np.array([expm(A0 * float(tk)) @ x0 for tk in np.atleast_1d(t)])
