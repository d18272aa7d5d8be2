"""Hand-written NumPy versions of the paper's equations, independent of the CasADi code.

Used by the tests as the "hand-computed values": every formula here is typed from
``shared/equations.md`` again, not imported from the package.
"""

import numpy as np


def J(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def dJ(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[-s, -c, 0], [c, -s, 0], [0, 0, 0.0]])


def mass(h):
    m11 = h.m - h.X_udot
    m22 = h.m - h.Y_vdot
    m23 = h.m * h.x_g - h.Y_rdot
    m33 = h.I_z - h.N_rdot
    return np.array([[m11, 0, 0], [0, m22, m23], [0, m23, m33]])


def C(h, nu):
    M = mass(h)
    u, v, r = nu
    return np.array([[0, 0, -M[1, 1] * v - M[1, 2] * r],
                     [0, 0, M[0, 0] * u],
                     [M[1, 1] * v + M[1, 2] * r, -M[0, 0] * u, 0]])


def D(h, nu):
    u, v, r = np.abs(nu)
    return np.array([
        [-(h.X_u + h.X_uu * u), 0, 0],
        [0, -(h.Y_v + h.Y_vv * v + h.Y_rv * r), -(h.Y_r + h.Y_vr * v + h.Y_rr * r)],
        [0, -(h.N_v + h.N_vv * v + h.N_rv * r), -(h.N_r + h.N_vr * v + h.N_rr * r)],
    ])


# the presets' Δ_i, typed again from presets.md
DELTA = {
    1: lambda u, v, r: np.array([0.0, 0.0, 0.0]),
    2: lambda u, v, r: np.array([0.2 * u**2 + 0.3 * v, -0.95, 0.33 * r]),
    3: lambda u, v, r: np.array([-0.58 + np.cos(v), 0.23 * r**3, 0.74 * u**2]),
    4: lambda u, v, r: np.array([-0.31, 0.0, 0.38 * u**2 + v**3]),
    5: lambda u, v, r: np.array([np.sin(v), np.cos(u + r), -0.65]),
}


def F(agent, nu):
    h = agent.hydro
    return C(h, nu) @ nu + D(h, nu) @ nu + DELTA[agent.id](*nu)


def plant(agent, eta, nu, tau):
    M = mass(agent.hydro)
    return J(eta[2]) @ nu, np.linalg.solve(M, tau - F(agent, nu))


def rbf(lattice, Z):
    axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(lattice.lower, lattice.upper, lattice.nodes)]
    out = []
    for a in axes[0]:
        for b in axes[1]:
            for c in axes[2]:
                d = (np.asarray(Z) - [a, b, c]) / np.asarray(lattice.widths)
                out.append(np.exp(-np.sum(d * d)))
    return np.array(out)


def controller(eta, nu, ref, ref_dot, ref_ddot, d, W, S, M, K1, K2):
    psi, r = eta[2], nu[2]
    z1 = eta - ref - d
    alpha = J(psi).T @ (-K1 @ z1 + ref_dot)
    z2 = nu - alpha
    z1_dot = J(psi) @ nu - ref_dot
    alpha_dot = r * dJ(psi).T @ (-K1 @ z1 + ref_dot) + J(psi).T @ (-K1 @ z1_dot + ref_ddot)
    tau = -J(psi).T @ z1 - K2 @ z2 + W.T @ S + M @ alpha_dot
    return tau, z1, z2, alpha, alpha_dot


def observer(chi, A, nbrs, beta1, beta2):
    """nbrs: list of (a_ij, chi_j, A_j, chi_dot_j)."""
    chi_dot = A @ chi + beta1 * sum(a * (cj - chi) for a, cj, _, _ in nbrs)
    A_dot = beta2 * sum(a * (Aj - A) for a, _, Aj, _ in nbrs)
    chi_ddot = A_dot @ chi + A @ chi_dot + beta1 * sum(a * (cdj - chi_dot) for a, _, _, cdj in nbrs)
    return chi_dot, A_dot, chi_ddot
