"""NumPy/SciPy baseline of the closed-loop network (the speed anchor of bench_speed.py).

An independent implementation of eqs. (1), (3), (4), (9), (10), (13), (14)-(17) in
plain NumPy, vectorized over the agents, in the state layout of
:class:`formlearn_sym.network.assembly.StateLayout` (learning mode: weights first). It shares
no code with the CasADi graph except the scenario data, so agreement with
``Network.rhs`` at random states is a real check of both.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["NumpyNetwork", "solve_ivp_baseline"]

_NP_FUNCS = {"sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log,
             "sqrt": np.sqrt, "abs": np.abs, "fabs": np.abs, "tanh": np.tanh}


class NumpyNetwork:
    """Learning-mode right-hand side f(x) of a scenario, NumPy only.

    Parameters
    ----------
    scenario : formlearn_sym.scenario.Scenario
    """

    def __init__(self, scenario):
        sc = scenario
        self.N = N = sc.n_agents
        self.nn = nn = sc.lattice.size
        self.nw = N * nn * 3
        self.size = self.nw + 48 * N + 6
        adj = np.zeros((N + 1, N + 1))
        for j, i, w in sc.edges:
            adj[i, j] = w
        self.adj = adj[1:, :]                      # N × (N+1), column 0 = leader
        self.deg = self.adj.sum(axis=1)            # N
        g = sc.gains
        self.b1, self.b2 = g.beta1, g.beta2
        self.K1 = np.asarray(g.K1, float)
        self.K2 = np.asarray(g.K2, float)
        self.Gamma, self.sigma = g.Gamma, g.sigma
        self.A0 = np.asarray(sc.leader.A0, float)
        self.axes = [np.asarray(a, float) for a in sc.lattice.axes()]
        self.widths = np.asarray(sc.lattice.widths, float)
        self.d = np.array([a.offset for a in sc.agents], float)                # N×3
        self.M = np.array([a.hydro.mass_matrix() for a in sc.agents], float)   # N×3×3
        self.Minv = np.linalg.inv(self.M)
        h = [a.hydro for a in sc.agents]
        col = lambda name: np.array([getattr(x, name) for x in h], float)  # noqa: E731
        self.m11, self.m22, self.m23 = self.M[:, 0, 0], self.M[:, 1, 1], self.M[:, 1, 2]
        self.hd = {k: col(k) for k in ("X_u", "X_uu", "Y_v", "Y_vv", "Y_rv", "Y_r", "Y_vr",
                                       "Y_rr", "N_v", "N_vv", "N_rv", "N_r", "N_vr", "N_rr")}
        self.delta = [[compile(s, "<delta>", "eval") for s in a.delta] for a in sc.agents]
        self.n_evals = 0

    # -- blocks ---------------------------------------------------------------------------
    def _delta(self, eta, nu):
        out = np.zeros((self.N, 3))
        for i, codes in enumerate(self.delta):
            env = dict(_NP_FUNCS, u=nu[i, 0], v=nu[i, 1], r=nu[i, 2], x=eta[i, 0], y=eta[i, 1],
                       psi=eta[i, 2], __builtins__={})
            for k, c in enumerate(codes):
                out[i, k] = eval(c, env)  # noqa: S307 - preset strings, restricted namespace
        return out

    def unknown_F(self, eta, nu):
        """F_i = C(ν)ν + D(ν)ν + Δ, eq. (14); (N,3)."""
        u, v, r = nu[:, 0], nu[:, 1], nu[:, 2]
        h = self.hd
        c13 = -self.m22 * v - self.m23 * r
        c23 = self.m11 * u
        Cn = np.stack([c13 * r, c23 * r, -c13 * u - c23 * v], axis=1)
        au, av, ar = np.abs(u), np.abs(v), np.abs(r)
        d11 = -(h["X_u"] + h["X_uu"] * au)
        d22 = -(h["Y_v"] + h["Y_vv"] * av + h["Y_rv"] * ar)
        d23 = -(h["Y_r"] + h["Y_vr"] * av + h["Y_rr"] * ar)
        d32 = -(h["N_v"] + h["N_vv"] * av + h["N_rv"] * ar)
        d33 = -(h["N_r"] + h["N_vr"] * av + h["N_rr"] * ar)
        Dn = np.stack([d11 * u, d22 * v + d23 * r, d32 * v + d33 * r], axis=1)
        return Cn + Dn + self._delta(np.asarray(eta), np.asarray(nu))

    def basis(self, nu):
        """S(ν) of all agents, separable Gaussians; (N, N_n)."""
        e = [np.exp(-((nu[:, k, None] - self.axes[k][None, :]) / self.widths[k]) ** 2)
             for k in range(3)]
        return (e[0][:, :, None, None] * e[1][:, None, :, None] * e[2][:, None, None, :]).reshape(
            self.N, -1)

    # -- right-hand side ------------------------------------------------------------------
    def rhs(self, t, x):
        """dx/dt in the layout of ``StateLayout`` (learning mode)."""
        self.n_evals += 1
        N, nn, nw = self.N, self.nn, self.nw
        W = x[:nw].reshape(N, 3, nn)                       # W[i, k, :] = column k of Ŵ_i
        ag = x[nw:nw + 48 * N].reshape(N, 48)
        eta, nu, chi = ag[:, 0:3], ag[:, 3:6], ag[:, 6:12]
        A = ag[:, 12:48].reshape(N, 6, 6).transpose(0, 2, 1)  # vec is column-major
        chi0 = x[nw + 48 * N:]
        # observer (3)(4): leader message then agents
        chi_all = np.vstack([chi0, chi])                    # (N+1)×6
        A_all = np.concatenate([self.A0[None], A], axis=0)
        dg = self.deg[:, None]
        chi_dot = np.einsum("ijk,ik->ij", A, chi) + self.b1 * (self.adj @ chi_all - dg * chi)
        A_dot = self.b2 * (np.einsum("ij,jkl->ikl", self.adj, A_all) - dg[:, :, None] * A)
        chid_all = np.vstack([self.A0 @ chi0, chi_dot])
        chi_ddot = (np.einsum("ijk,ik->ij", A_dot, chi) + np.einsum("ijk,ik->ij", A, chi_dot)
                    + self.b1 * (self.adj @ chid_all - dg * chi_dot))
        # controller (9)(10)(13)(16)
        psi, r = eta[:, 2], nu[:, 2]
        c, s = np.cos(psi), np.sin(psi)
        z = np.zeros(N)
        o = np.ones(N)
        J = np.stack([np.stack([c, -s, z], 1), np.stack([s, c, z], 1), np.stack([z, z, o], 1)], 1)
        dJ = np.stack([np.stack([-s, -c, z], 1), np.stack([c, -s, z], 1), np.stack([z, z, z], 1)], 1)
        JT = J.transpose(0, 2, 1)
        er, erd, erdd = chi[:, 0:3], chi_dot[:, 0:3], chi_ddot[:, 0:3]
        z1 = eta - (er + self.d)
        q = -z1 @ self.K1.T + erd
        alpha = np.einsum("ijk,ik->ij", JT, q)
        z2 = nu - alpha
        z1d = np.einsum("ijk,ik->ij", J, nu) - erd
        adot = (r[:, None] * np.einsum("ikj,ik->ij", dJ, q)
                + np.einsum("ijk,ik->ij", JT, -z1d @ self.K1.T + erdd))
        S = self.basis(nu)                                  # N×nn
        WS = np.einsum("ikn,in->ik", W, S)
        tau = (-np.einsum("ijk,ik->ij", JT, z1) - z2 @ self.K2.T + WS
               + np.einsum("ijk,ik->ij", self.M, adot))
        # plant (1)
        eta_dot = np.einsum("ijk,ik->ij", J, nu)
        nu_dot = np.einsum("ijk,ik->ij", self.Minv, tau - self.unknown_F(eta, nu))
        # adaptation (17)
        W_dot = -self.Gamma * (z2[:, :, None] * S[:, None, :] + self.sigma * W)
        out = np.empty_like(x)
        out[:nw] = W_dot.ravel()
        agd = np.concatenate([eta_dot, nu_dot, chi_dot,
                              A_dot.transpose(0, 2, 1).reshape(N, 36)], axis=1)
        out[nw:nw + 48 * N] = agd.ravel()
        out[nw + 48 * N:] = self.A0 @ chi0
        return out


def solve_ivp_baseline(scenario, x0, duration, rtol=1e-6, atol=1e-8, method="RK45",
                       output_dt=0.1):
    """Integrate with SciPy's ``solve_ivp``; returns (final state, stats dict)."""
    from scipy.integrate import solve_ivp

    net = NumpyNetwork(scenario)
    t_eval = np.linspace(0.0, duration, int(round(duration / output_dt)) + 1)
    t0 = time.perf_counter()
    sol = solve_ivp(net.rhs, (0.0, duration), np.asarray(x0, float), method=method, rtol=rtol,
                    atol=atol, t_eval=t_eval)
    wall = time.perf_counter() - t0
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    return sol.y[:, -1], {"wall_s": wall, "nfev": int(sol.nfev), "status": sol.message}
