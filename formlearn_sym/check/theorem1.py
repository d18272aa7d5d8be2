"""Theorem 1 from CasADi Jacobians: the observer error dynamics (5)(6) decay exponentially.

The observers (3)(4) of all agents, wired over the digraph by
:func:`formlearn_sym.network.upper.observer_graph` (the same graph the simulated network uses), are
rewritten in the error coordinates χ̃ = χ̂ − 1⊗χ0, Ã = Â − 1⊗A0 and differentiated with
``casadi.jacobian`` at the origin. The χ̃ block (I_N⊗A0 − β1 H⊗I6), the Ã block (−β2 H⊗I36)
and the whole Jacobian must be Hurwitz; their largest real parts are cross-checked against
the closed form λ(A0) − β1 λ(H) and −β2 λ(H).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..network.upper import observer_graph
from ..scenario import Scenario
from ..upper.observer import observer_function
from .eigen import EPS, block_eigvals, group_eigenvalues, match_eigenvalues, scale
from .inputs import DEFAULT_TOL, leader_matrix, leader_state, scenario_graph
from .report import Finding, Theorem1Report

__all__ = ["observer_network_function", "observer_error_function",
           "observer_error_jacobian_function", "check_theorem1"]


def observer_network_function(scenario: Scenario, name: str = "observer_network") -> ca.Function:
    """The DA observers (3)(4) of all agents over the digraph, the leader state as input.

    A flat-vector view of :func:`formlearn_sym.network.upper.observer_graph`, expanded to SX.

    Parameters
    ----------
    scenario : Scenario
        Only the digraph, A0, β1 and β2 are used.
    name : str
        Function name.

    Returns
    -------
    casadi.Function
        Inputs ``chi_hat`` (6N, agent-major), ``A_hat`` (36N, vec Â_i column-major,
        agent-major), ``chi0`` (6). Outputs ``chi_hat_dot`` (6N), ``A_hat_dot`` (36N),
        ``chi0_dot`` (6) = A0 χ0.
    """
    sc = scenario
    N = sc.n_agents
    scenario_graph(sc)  # edges naming absent nodes: ScenarioError, not an index error
    A0 = leader_matrix(sc)
    kern = {"observer": observer_function(None, None)}  # the graph feeds it β1, β2
    chi_hat = ca.MX.sym("chi_hat", 6 * N)
    A_hat = ca.MX.sym("A_hat", 36 * N)
    chi0 = ca.MX.sym("chi0", 6)
    chi_dot, A_dot, _, _ = observer_graph(sc, kern, ca.reshape(chi_hat, 6, N),
                                          ca.reshape(A_hat, 36, N), chi0)
    f = ca.Function(name, [chi_hat, A_hat, chi0],
                    [ca.vec(chi_dot), ca.vec(A_dot), ca.mtimes(ca.DM(A0), chi0)],
                    ["chi_hat", "A_hat", "chi0"], ["chi_hat_dot", "A_hat_dot", "chi0_dot"])
    return f.expand()


def observer_error_function(scenario: Scenario, name: str = "observer_error") -> ca.Function:
    """The observer network in the error coordinates of eqs. (5)(6).

    χ̃ = χ̂ − 1_N⊗χ0 and Ã = Â − 1_N⊗A0 are substituted into
    :func:`observer_network_function`; χ̃̇ = χ̂̇ − 1_N⊗(A0 χ0) and Ã̇ = Â̇.

    Returns
    -------
    casadi.Function
        Inputs ``chi_tilde`` (6N), ``A_tilde`` (36N), ``chi0`` (6); outputs
        ``chi_tilde_dot`` (6N), ``A_tilde_dot`` (36N).
    """
    N = scenario.n_agents
    A0 = leader_matrix(scenario)
    net = observer_network_function(scenario)
    chi_t = ca.SX.sym("chi_tilde", 6 * N)
    A_t = ca.SX.sym("A_tilde", 36 * N)
    chi0 = ca.SX.sym("chi0", 6)
    out = net(chi_hat=ca.repmat(chi0, N, 1) + chi_t,
              A_hat=ca.repmat(ca.vec(ca.DM(A0)), N, 1) + A_t, chi0=chi0)
    chi_t_dot = out["chi_hat_dot"] - ca.repmat(out["chi0_dot"], N, 1)
    return ca.Function(name, [chi_t, A_t, chi0], [chi_t_dot, out["A_hat_dot"]],
                       ["chi_tilde", "A_tilde", "chi0"], ["chi_tilde_dot", "A_tilde_dot"])


def observer_error_jacobian_function(scenario: Scenario,
                                     name: str = "observer_error_jacobian") -> ca.Function:
    """``casadi.jacobian`` of :func:`observer_error_function` with respect to (χ̃, Ã).

    Returns
    -------
    casadi.Function
        Inputs ``chi_tilde``, ``A_tilde``, ``chi0``. Outputs ``J`` (42N × 42N, states ordered
        [χ̃; Ã]), and its blocks ``J_chi_chi`` (the χ̃ block, I_N⊗A0 − β1 H⊗I6 at the origin),
        ``J_chi_A`` (the coupling Ã_b(1⊗χ0) of eq. 5), ``J_A_chi`` (zero) and ``J_A_A``
        (−β2 H⊗I36).
    """
    f = observer_error_function(scenario)
    chi_t, A_t, chi0 = f.sx_in()
    chi_dot, A_dot = f(chi_t, A_t, chi0)
    J_cc = ca.jacobian(chi_dot, chi_t)
    J_cA = ca.jacobian(chi_dot, A_t)
    J_Ac = ca.jacobian(A_dot, chi_t)
    J_AA = ca.jacobian(A_dot, A_t)
    J = ca.jacobian(ca.vertcat(chi_dot, A_dot), ca.vertcat(chi_t, A_t))
    return ca.Function(name, [chi_t, A_t, chi0], [J, J_cc, J_cA, J_Ac, J_AA],
                       ["chi_tilde", "A_tilde", "chi0"],
                       ["J", "J_chi_chi", "J_chi_A", "J_A_chi", "J_A_A"])


def _jacobian_at_origin(sc: Scenario) -> dict[str, np.ndarray]:
    N = sc.n_agents
    out = observer_error_jacobian_function(sc)(
        chi_tilde=np.zeros(6 * N), A_tilde=np.zeros(36 * N),
        chi0=leader_state(sc))
    return {k: np.asarray(ca.DM(v).full()) for k, v in out.items()}


def _hurwitz_findings(b1, b2, omax, emax, lamA0, lamH, tol_abs) -> list[Finding]:
    fails = []
    for key, val, eq in (("beta1", b1, "3"), ("beta2", b2, "4")):
        if not val > 0:
            fails.append(Finding(
                f"theorem1.{key}",
                f"gains.{key} = {val:g}: Theorem 1 needs {key} > 0 (observer gain of eq. {eq})"))
    if not omax < -tol_abs:
        fails.append(Finding(
            "theorem1.observer_block",
            f"the chi~ block I_N(x)A0 - beta1 H(x)I6 is not Hurwitz: largest real part "
            f"{omax:.6g} (= max Re eig(A0) {lamA0.real.max():.3g} - beta1 {b1:g} x min Re eig(H) "
            f"{lamH.real.min():.3g}); the state estimates chi_hat do not converge to chi0"))
    if not emax < -tol_abs:
        fails.append(Finding(
            "theorem1.estimator_block",
            f"the A~ block -beta2 H(x)I36 is not Hurwitz: largest real part {emax:.6g} "
            f"(= -beta2 {b2:g} x min Re eig(H) {lamH.real.min():.3g}); the estimates A_hat "
            "do not converge to A0"))
    return fails


def check_theorem1(scenario: Scenario, tol: float = DEFAULT_TOL) -> Theorem1Report:
    """Theorem 1 from the CasADi Jacobian of the observer error dynamics at the origin.

    Parameters
    ----------
    scenario : Scenario
    tol : float
        Relative tolerance of the Hurwitz tests (max Re λ < −``tol``·max(1, ‖J‖₂)) and of the
        closed-form cross-check.

    Returns
    -------
    Theorem1Report
    """
    sc = scenario
    N = sc.n_agents
    b1, b2 = float(sc.gains.beta1), float(sc.gains.beta2)
    A0, H = leader_matrix(sc), scenario_graph(sc).H
    J = _jacobian_at_origin(sc)
    ev_c, ev_A, ev_J = block_eigvals(J["J_chi_chi"]), block_eigvals(J["J_A_A"]), block_eigvals(J["J"])
    # closed form: λ_a(A0) − β1 λ_h(H) for the χ̃ block, −β2 λ_h(H) (×36) for the Ã block
    lamA0, lamH = block_eigvals(A0), block_eigvals(H)
    cf_c = (lamA0[None, :] - b1 * lamH[:, None]).ravel()
    cf_A = np.repeat(-b2 * lamH, 36)
    disc = max(match_eigenvalues(ev_c, cf_c), match_eigenvalues(ev_A, cf_A),
               match_eigenvalues(ev_J, np.concatenate([cf_c, cf_A])))
    resid = max(
        float(np.abs(J["J_chi_chi"] - (np.kron(np.eye(N), A0) - b1 * np.kron(H, np.eye(6)))).max()),
        float(np.abs(J["J_A_A"] + b2 * np.kron(H, np.eye(36))).max()),
        float(np.abs(J["J_A_chi"]).max()),
    )
    s = scale(J["J"])
    omax, emax, wmax = (float(e.real.max()) for e in (ev_c, ev_A, ev_J))
    fails = _hurwitz_findings(b1, b2, omax, emax, lamA0, lamH, tol * s)
    warns = []
    # consistency with eqs. (5)(6): the entries must be the closed form (else the implemented
    # observer is not the paper's: a failure); the eigenvalues agree to round-off unless a
    # strongly connected block of H is itself defective (ill-conditioned: a warning)
    cf_tol = 1e3 * EPS * s * max(1.0, abs(b1), abs(b2))
    if resid > cf_tol:
        fails.append(Finding(
            "theorem1.closed_form",
            f"the observer Jacobian differs from the closed form of eqs. (5)(6) by {resid:.3g} "
            f"in its entries (tolerance {cf_tol:.3g}): the implemented observer is not (3)(4)"))
    elif disc > cf_tol:
        warns.append(Finding(
            "theorem1.closed_form_eigenvalues",
            f"the Jacobian's eigenvalues differ from the closed form eig(A0) - beta1 eig(H) by "
            f"{disc:.3g} (tolerance {cf_tol:.3g}): ill-conditioned (defective) eigenvalues; the "
            "largest real parts are accurate only to about this much"))
    rad = 1e-6 * s
    return Theorem1Report(
        beta1=b1, beta2=b2, observer_max_real=omax, estimator_max_real=emax, whole_max_real=wmax,
        decay_rate=-wmax, closed_form_observer_max_real=float(lamA0.real.max() - b1 * lamH.real.min()),
        closed_form_estimator_max_real=float(-b2 * lamH.real.min()), closed_form_discrepancy=disc,
        structure_residual=resid, observer_eigenvalues=group_eigenvalues(ev_c, rad),
        estimator_eigenvalues=group_eigenvalues(ev_A, rad), n_states=J["J"].shape[0],
        failures=tuple(fails), warnings=tuple(warns),
    )
