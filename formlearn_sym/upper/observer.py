"""Distributed adaptive (DA) observer, eqs. (3)–(4), for one agent.

Each agent i keeps an estimate χ̂_0^i of the leader state and Â_0^i of the leader
matrix, driven only by what its neighbours broadcast (Remark 5). The broadcast of
node j is the **message**

    m_j = [ χ̂_0^j (6),  vec(Â_0^j) (36, column-major),  χ̂̇_0^j (6) ]   (48 numbers)

and for the leader m_0 = [χ0, vec(A0), A0 χ0]. It carries estimates only: no plant
state (η, ν, Ŵ) ever crosses the network. The last block, the sender's own observer
derivative, is what agent i needs for the exact second derivative η̂̈_0^i used by
α̇ in eq. (13).

Agent i sees its neighbours only through the weighted sum Σ_j a_ij m_j and its in-degree
Σ_j a_ij, so one Function serves every agent and every digraph.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = [
    "MESSAGE_SIZE",
    "message_layout",
    "leader_message",
    "leader_message_np",
    "observer_state_rhs",
    "observer_matrix_rhs",
    "observer_state_second_derivative",
    "observer_function",
]

#: Length of one broadcast message.
MESSAGE_SIZE = 48


def message_layout() -> dict[str, slice]:
    """Slices of the message vector: ``chi_hat``, ``A_hat`` (vec, column-major), ``chi_hat_dot``."""
    return {"chi_hat": slice(0, 6), "A_hat": slice(6, 42), "chi_hat_dot": slice(42, 48)}


def leader_message(A0, chi0):
    """The leader's broadcast m_0 = [χ0, vec(A0), A0 χ0] (works on numbers and CasADi symbols;
    A0 a 6×6 array or a CasADi 6×6 matrix, e.g. a parameter)."""
    if not isinstance(A0, (ca.MX, ca.SX)):
        A0 = ca.DM(np.asarray(A0, float))
    return ca.vertcat(chi0, ca.vec(A0), ca.mtimes(A0, chi0))


def leader_message_np(A0: np.ndarray, chi0: np.ndarray) -> np.ndarray:
    """:func:`leader_message` in NumPy: m_0 = [χ0, vec A0 (column-major), A0 χ0]."""
    A0 = np.asarray(A0, float)
    chi0 = np.asarray(chi0, float).ravel()
    return np.concatenate([chi0, A0.ravel(order="F"), A0 @ chi0])


def observer_state_rhs(chi_hat, A_hat, nbr_chi_sum, deg, beta1: float):
    """Eq. (3): χ̂̇_0^i = Â_0^i χ̂_0^i + β1 Σ_j a_ij (χ̂_0^j − χ̂_0^i).

    ``nbr_chi_sum`` is Σ_j a_ij χ̂_0^j and ``deg`` is Σ_j a_ij.
    """
    return ca.mtimes(A_hat, chi_hat) + beta1 * (nbr_chi_sum - deg * chi_hat)


def observer_matrix_rhs(A_hat, nbr_A_sum, deg, beta2: float):
    """Eq. (4): Â̇_0^i = β2 Σ_j a_ij (Â_0^j − Â_0^i); ``nbr_A_sum`` = Σ_j a_ij Â_0^j (6×6)."""
    return beta2 * (nbr_A_sum - deg * A_hat)


def observer_state_second_derivative(chi_hat, A_hat, chi_hat_dot, A_hat_dot, nbr_chi_dot_sum,
                                     deg, beta1: float):
    """Time derivative of the right-hand side of eq. (3).

    χ̂̈_0^i = Â̇ χ̂ + Â χ̂̇ + β1 (Σ_j a_ij χ̂̇_0^j − deg · χ̂̇_0^i); its first three entries
    are the η̂̈_0^i that α̇ of eq. (13) needs.
    """
    return (ca.mtimes(A_hat_dot, chi_hat) + ca.mtimes(A_hat, chi_hat_dot)
            + beta1 * (nbr_chi_dot_sum - deg * chi_hat_dot))


def observer_function(beta1: float | None, beta2: float | None, name: str = "observer") -> ca.Function:
    """The DA observer (3)(4) of one agent as a CasADi Function.

    Parameters
    ----------
    beta1, beta2 : float or None
        Observer gains of eqs. (3) and (4), compiled in; both None: they are the last two
        inputs ``beta1``, ``beta2`` (one kernel for every value: the simulation's).
    name : str
        Function name.

    Returns
    -------
    casadi.Function
        Inputs ``chi_hat`` (6), ``A_hat`` (6×6), ``nbr_sum`` (48) = Σ_j a_ij m_j,
        ``deg`` (1) = Σ_j a_ij. Outputs ``chi_hat_dot`` (6), ``A_hat_dot`` (6×6),
        ``chi_hat_ddot`` (6) and ``msg`` (48), this agent's broadcast. ``chi_hat_dot``,
        ``A_hat_dot`` and ``msg`` do not depend on the last 6 entries of ``nbr_sum``
        (the neighbours' derivatives), so messages can be formed before they are summed.
    """
    chi_hat = ca.SX.sym("chi_hat", 6)
    A_hat = ca.SX.sym("A_hat", 6, 6)
    nbr = ca.SX.sym("nbr_sum", MESSAGE_SIZE)
    deg = ca.SX.sym("deg")
    gains, gain_names = [], []
    if beta1 is None and beta2 is None:
        beta1, beta2 = ca.SX.sym("beta1"), ca.SX.sym("beta2")
        gains, gain_names = [beta1, beta2], ["beta1", "beta2"]
    lay = message_layout()
    chi_dot = observer_state_rhs(chi_hat, A_hat, nbr[lay["chi_hat"]], deg, beta1)
    A_dot = observer_matrix_rhs(A_hat, ca.reshape(nbr[lay["A_hat"]], 6, 6), deg, beta2)
    chi_ddot = observer_state_second_derivative(
        chi_hat, A_hat, chi_dot, A_dot, nbr[lay["chi_hat_dot"]], deg, beta1
    )
    msg = ca.vertcat(chi_hat, ca.vec(A_hat), chi_dot)
    return ca.Function(
        name,
        [chi_hat, A_hat, nbr, deg, *gains],
        [chi_dot, A_dot, chi_ddot, msg],
        ["chi_hat", "A_hat", "nbr_sum", "deg", *gain_names],
        ["chi_hat_dot", "A_hat_dot", "chi_hat_ddot", "msg"],
    )
