"""Decentralized deterministic learning (DDL) controller, eqs. (9), (10), (13), (16), (27).

Backstepping on the agent's own measurements (η, ν) and its observer's reference
η̂_d = η̂_0 + d with its first two derivatives:

    z1 = η − η̂_d                                   (9)
    α  = Jᵀ(ψ)(−K1 z1 + η̂̇_0),   z2 = ν − α         (10)
    α̇  = r dJᵀ/dψ (−K1 z1 + η̂̇_0) + Jᵀ(ψ)(−K1 ż1 + η̂̈_0),   ż1 = Jν − η̂̇_0   (13)
    τ  = −Jᵀ(ψ) z1 − K2 z2 + Ŵᵀ S(ν) + M α̇           (16); with Ŵ = W̄ constant: (27)

The Function is generic: the agent's M, K1, K2 are inputs, so one compiled kernel
serves all agents (``Function.map``); :func:`controller_function` can also bake them in.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..scenario import Lattice
from .plant import rotation, rotation_derivative
from .rbf import nn_output, rbf_basis

__all__ = [
    "CONTROLLER_INPUTS",
    "CONTROLLER_OUTPUTS",
    "tracking_error",
    "virtual_control",
    "virtual_control_derivative",
    "virtual_control_derivative_ad",
    "control_law",
    "controller_function",
    "controller_core_function",
    "CORE_INPUTS",
    "CORE_OUTPUTS",
]

#: Inputs of the generic controller Function (shapes: 3-vectors, W N_n×3, matrices 3×3).
CONTROLLER_INPUTS = ("eta", "nu", "eta_ref", "eta_ref_dot", "eta_ref_ddot", "offset", "W",
                     "M", "K1", "K2")
#: Outputs of the controller Function.
CONTROLLER_OUTPUTS = ("tau", "z1", "z2", "alpha", "alpha_dot", "WS", "S")


def tracking_error(eta, eta_ref, offset):
    """Eq. (9): z1 = η − η̂_d with η̂_d = η̂_0 + d."""
    return eta - (eta_ref + offset)


def virtual_control(psi, z1, eta_ref_dot, K1):
    """Eq. (10): α = Jᵀ(ψ)(−K1 z1 + η̂̇_0)."""
    return ca.mtimes(rotation(psi).T, -ca.mtimes(K1, z1) + eta_ref_dot)


def virtual_control_derivative(psi, r, z1, z1_dot, eta_ref_dot, eta_ref_ddot, K1):
    """Eq. (13): α̇ = J̇ᵀ(−K1 z1 + η̂̇_0) + Jᵀ(−K1 ż1 + η̂̈_0), J̇ᵀ = r dJᵀ/dψ."""
    JdT = r * rotation_derivative(psi).T
    JT = rotation(psi).T
    return (ca.mtimes(JdT, -ca.mtimes(K1, z1) + eta_ref_dot)
            + ca.mtimes(JT, -ca.mtimes(K1, z1_dot) + eta_ref_ddot))


def virtual_control_derivative_ad(eta, nu, eta_ref, eta_ref_dot, eta_ref_ddot, offset, K1):
    """α̇ by forward-mode AD of α along the closed-loop vector field (cross-check of eq. 13).

    α depends on (η, η̂_0, η̂̇_0), whose time derivatives are (J(ψ)ν, η̂̇_0, η̂̈_0);
    one ``jtimes`` gives α̇ exactly, without the hand expansion of (13).
    """
    if not (isinstance(eta, ca.SX) and eta.is_symbolic()):
        raise TypeError("virtual_control_derivative_ad needs purely symbolic SX inputs")
    args = ca.vertcat(eta, eta_ref, eta_ref_dot)
    alpha = virtual_control(eta[2], tracking_error(eta, eta_ref, offset), eta_ref_dot, K1)
    rates = ca.vertcat(ca.mtimes(rotation(eta[2]), nu), eta_ref_dot, eta_ref_ddot)
    return ca.jtimes(alpha, args, rates)


def control_law(psi, z1, z2, K2, WS, M, alpha_dot):
    """Eq. (16) (and (27) with W̄): τ = −Jᵀ(ψ) z1 − K2 z2 + ŴᵀS(ν) + M α̇."""
    return -ca.mtimes(rotation(psi).T, z1) - ca.mtimes(K2, z2) + WS + ca.mtimes(M, alpha_dot)


CORE_INPUTS = ("eta", "nu", "eta_ref", "eta_ref_dot", "eta_ref_ddot", "offset", "WS", "M", "K1", "K2")
CORE_OUTPUTS = ("tau", "z1", "z2", "alpha", "alpha_dot")


def _symbols(nn: int) -> dict:
    return {
        "eta": ca.SX.sym("eta", 3),
        "nu": ca.SX.sym("nu", 3),
        "eta_ref": ca.SX.sym("eta_ref", 3),
        "eta_ref_dot": ca.SX.sym("eta_ref_dot", 3),
        "eta_ref_ddot": ca.SX.sym("eta_ref_ddot", 3),
        "offset": ca.SX.sym("offset", 3),
        "W": ca.SX.sym("W", nn, 3),
        "WS": ca.SX.sym("WS", 3),
        "M": ca.SX.sym("M", 3, 3),
        "K1": ca.SX.sym("K1", 3, 3),
        "K2": ca.SX.sym("K2", 3, 3),
    }


def _backstepping(val: dict, alpha_dot: str):
    eta, nu = val["eta"], val["nu"]
    psi, r = eta[2], nu[2]
    z1 = tracking_error(eta, val["eta_ref"], val["offset"])
    alpha = virtual_control(psi, z1, val["eta_ref_dot"], val["K1"])
    z2 = nu - alpha
    if alpha_dot == "formula":
        z1_dot = ca.mtimes(rotation(psi), nu) - val["eta_ref_dot"]
        adot = virtual_control_derivative(psi, r, z1, z1_dot, val["eta_ref_dot"],
                                          val["eta_ref_ddot"], val["K1"])
    elif alpha_dot == "ad":
        adot = virtual_control_derivative_ad(eta, nu, val["eta_ref"], val["eta_ref_dot"],
                                             val["eta_ref_ddot"], val["offset"], val["K1"])
    else:
        raise ValueError(f"alpha_dot must be 'formula' or 'ad', got {alpha_dot!r}")
    return z1, alpha, z2, adot


def _bake(sym: dict, constants: dict | None, allowed) -> dict:
    constants = dict(constants or {})
    unknown = set(constants) - set(allowed)
    if unknown:
        raise ValueError(f"constants: unknown controller inputs {sorted(unknown)}")
    val = {k: (ca.DM(np.asarray(constants[k], float)) if k in constants else s)
           for k, s in sym.items()}
    for k in constants:
        if val[k].shape != sym[k].shape:
            raise ValueError(f"constants[{k!r}]: shape {val[k].shape}, expected {sym[k].shape}")
    return val


def controller_core_function(alpha_dot: str = "formula", name: str = "controller_core",
                             constants: dict | None = None) -> ca.Function:
    """Eqs. (9), (10), (13), (16) with the network output ŴᵀS given as an input.

    The same kernel serves (16) (WS from the adapting Ŵ) and (27) (WS from W̄); the
    network assembly feeds it ``WS = nn_output(W, rbf(nu))``.

    Returns
    -------
    casadi.Function
        Inputs ``eta, nu, eta_ref, eta_ref_dot, eta_ref_ddot, offset, WS, M, K1, K2``
        (minus ``constants``); outputs ``tau, z1, z2, alpha, alpha_dot``.
    """
    sym = {k: v for k, v in _symbols(1).items() if k in CORE_INPUTS}
    val = _bake(sym, constants, CORE_INPUTS)
    if alpha_dot == "ad" and constants:
        raise ValueError("alpha_dot='ad' is the symbolic cross-check; use it without constants")
    z1, alpha, z2, adot = _backstepping(val, alpha_dot)
    tau = control_law(val["eta"][2], z1, z2, val["K2"], val["WS"], val["M"], adot)
    in_names = [k for k in CORE_INPUTS if k not in (constants or {})]
    return ca.Function(name, [sym[k] for k in in_names], [tau, z1, z2, alpha, adot],
                       in_names, list(CORE_OUTPUTS))


def controller_function(lattice: Lattice, alpha_dot: str = "formula", name: str = "controller",
                        constants: dict | None = None) -> ca.Function:
    """The DDL controller (16) of one agent, regressor included, as a CasADi Function.

    Parameters
    ----------
    lattice : Lattice
        RBF lattice; the regressor is S(ν).
    alpha_dot : {"formula", "ad"}
        Compute α̇ by the paper's eq. (13) or by AD (``jtimes``) of α; equal to round-off.
    name : str
        Function name.
    constants : dict, optional
        Inputs to bake in as constants (e.g. ``{"M": M, "K1": K1, "K2": K2, "offset": d}``
        for one agent's firmware, or ``{"W": W_bar}`` for the experience controller (27));
        they disappear from the inputs.

    Returns
    -------
    casadi.Function
        Inputs :data:`CONTROLLER_INPUTS` (minus ``constants``), outputs
        :data:`CONTROLLER_OUTPUTS`: ``tau`` (16), ``z1`` (9), ``z2`` and ``alpha`` (10),
        ``alpha_dot`` (13), ``WS`` = ŴᵀS(ν), ``S`` the regressor (for the adaptation law 17).
    """
    sym = {k: v for k, v in _symbols(lattice.size).items() if k in CONTROLLER_INPUTS}
    val = _bake(sym, constants, CONTROLLER_INPUTS)
    if alpha_dot == "ad" and constants:
        raise ValueError("alpha_dot='ad' is the symbolic cross-check; use it without constants")
    z1, alpha, z2, adot = _backstepping(val, alpha_dot)
    S = rbf_basis(lattice, val["nu"])
    WS = nn_output(val["W"], S)
    tau = control_law(val["eta"][2], z1, z2, val["K2"], WS, val["M"], adot)
    in_names = [k for k in CONTROLLER_INPUTS if k not in (constants or {})]
    return ca.Function(
        name,
        [sym[k] for k in in_names],
        [tau, z1, z2, alpha, adot, WS, S],
        in_names,
        list(CONTROLLER_OUTPUTS),
    )
