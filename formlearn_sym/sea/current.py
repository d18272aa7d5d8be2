"""Ocean current: an earth-frame velocity field v_c(t) and the plant (1) moving in it.

The standard marine model
-------------------------
The water moves with the earth-frame velocity v_c = [v_cx, v_cy] (m/s), the same
everywhere (the vehicle is small against the current's length scales) and irrotational:
it has no yaw rate. In the body frame it is ν_c = Jᵀ(ψ) [v_c; 0], and the velocity
relative to the water is

    ν_r = ν − Jᵀ(ψ) [v_c; 0],        r_r = r.

Hydrodynamic forces depend on ν_r, so damping, Coriolis and the unmodelled Δ (the paper
lumps the hydrodynamics it does not model into Δ) act on ν_r, and the kinematics on the
absolute ν:

    η̇ = J(ψ) ν = J(ψ) ν_r + [v_c; 0],
    M ν̇_r + C(ν_r) ν_r + D(ν_r) ν_r + Δ(η, ν_r) = τ.

The second line is exact for a constant current although C(ν) = C_RB(ν) + C_A(ν) mixes
rigid body and added mass: with ν̇_c = r (dJ/dψ)ᵀ [v_c; 0] = r [v_c,b, −u_c,b, 0] (u_c,b,
v_c,b the body-frame current) one finds M_RB ν̇_c + C_RB(ν) ν − C_RB(ν_r) ν_r = 0 for the
3-DOF M_RB, C_RB of eq. (1) (written with C_RB depending on r only; C_RB(ν)ν is the same
vector in any parametrization), so the rigid-body terms may be written on ν_r. For a
time-varying current an extra rigid-body term M_RB Jᵀ [v̇_c; 0] appears; the Froude–Krylov
force of the accelerating water, ρ∇ a_water, cancels it for a neutrally buoyant hull
(ρ∇ = m) whose centre of buoyancy is at its centre of gravity (also in yaw, through the
m x_g coupling). We keep the model above in that case, i.e. we assume that balance.

The plant's state stays the absolute ν (what the controller measures and what the
existing state layout holds), so

    ν̇ = ν̇_r + ν̇_c,     ν̇_c = d/dt (Jᵀ(ψ) [v_c; 0]) = r (dJ/dψ)ᵀ [v_c; 0] + Jᵀ(ψ) [v̇_c; 0].

For a constant current the body-frame current still changes, through ψ alone (the first
term). :func:`plant_with_current_function` builds exactly this from the existing plant
Function evaluated at ν_r, so it reduces to it for v_c = 0.

What the learning sees: M ν̇ = τ − F_eff with F_eff = F(η, ν_r) − M ν̇_c. The RBF network
(15) regresses on Z = ν, and F_eff is not a function of ν alone (it depends on ψ and t
through ν_c): the current is the time-varying disturbance of Remark 7.

The signal
----------
v_c(t) = constant + Gauss–Markov part + Σ_j a_j sin(2π t/T_j + φ_j). The Gauss–Markov
part (:mod:`~formlearn_sym.sea.gauss_markov`, correlation time T_c) is sampled every
Δt = T_c/20 by default and reconstructed by a cubic spline through the samples (CasADi
``bspline`` interpolant), so v_c is twice continuously differentiable: CVODES meets no
edge and v̇_c is the spline's exact derivative. The phases φ_j are seeded.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..lower.plant import plant_function, rotation, rotation_derivative, unknown_dynamics_function
from ..scenario import Agent
from .gauss_markov import ar1_coefficient, gauss_markov_sequence, stream
from .settings import Current

__all__ = ["current_function", "current_body", "current_body_rate", "relative_velocity",
           "plant_with_current_function", "CurrentSignal", "current_signal"]


def _planar(v_c):
    return ca.vertcat(v_c[0], v_c[1], 0)


def current_body(psi, v_c):
    """ν_c = Jᵀ(ψ) [v_c; 0]: the earth-frame current (m/s) in the body frame (m/s, m/s, 0)."""
    return ca.mtimes(rotation(psi).T, _planar(v_c))


def current_body_rate(psi, r, v_c, v_c_dot):
    """ν̇_c = r (dJ/dψ)ᵀ [v_c; 0] + Jᵀ(ψ) [v̇_c; 0] (m/s²; the third entry is 0).

    Parameters
    ----------
    psi, r : scalar
        Heading (rad) and yaw rate (rad/s) of the vehicle.
    v_c, v_c_dot : (2)
        Earth-frame current (m/s) and its time derivative (m/s²).
    """
    return (r * ca.mtimes(rotation_derivative(psi).T, _planar(v_c))
            + ca.mtimes(rotation(psi).T, _planar(v_c_dot)))


def relative_velocity(psi, nu, v_c):
    """ν_r = ν − Jᵀ(ψ) [v_c; 0], the velocity through the water (r_r = r)."""
    return nu - current_body(psi, v_c)


def plant_with_current_function(agent: Agent, name: str | None = None,
                                parametric: tuple | None = None) -> ca.Function:
    """The plant (1) of one AUV in an earth-frame current (module docstring).

    Built from :func:`~formlearn_sym.lower.plant.plant_function`: ν̇ is that plant's ν̇
    evaluated at (η, ν_r, τ) plus ν̇_c; η̇ = J(ψ) ν on the absolute velocity. The current
    has two components: an irrotational current has no yaw part (r_r = r).

    Parameters
    ----------
    agent : Agent
    name : str, optional
        Default ``plant_current_<id>``.
    parametric : tuple of str, optional
        As in :func:`~formlearn_sym.lower.plant.plant_function`: the damping coefficients,
        M and M⁻¹ are inputs (``hydro``, ``M``, ``Minv``, after ``v_c_dot``).

    Returns
    -------
    casadi.Function
        ``plant_current_<id>(eta[3], nu[3], tau[3], v_c[2], v_c_dot[2]) ->
        (eta_dot[3], nu_dot[3], nu_r[3], F_eff[3])``: v_c (m/s) and v̇_c (m/s²) in the
        earth frame; ``nu_r`` the relative velocity; ``F_eff`` = F(η, ν_r) − M ν̇_c
        (= τ − M ν̇, but independent of τ), the unknown dynamics the controller's network
        faces.
    """
    plant = plant_function(agent, parametric=parametric)
    F = unknown_dynamics_function(agent, parametric=parametric)
    eta, nu, tau = ca.SX.sym("eta", 3), ca.SX.sym("nu", 3), ca.SX.sym("tau", 3)
    v_c, v_c_dot = ca.SX.sym("v_c", 2), ca.SX.sym("v_c_dot", 2)
    if parametric is None:
        coef, M = [], ca.DM(agent.hydro.mass_matrix())
        extra, names = [], []
    else:
        hyd, M, Minv = ca.SX.sym("hydro", len(parametric)), ca.SX.sym("M", 3, 3), ca.SX.sym("Minv", 3, 3)
        coef, extra, names = [hyd, M], [hyd, M, Minv], ["hydro", "M", "Minv"]
    psi, r = eta[2], nu[2]
    nu_r = relative_velocity(psi, nu, v_c)
    _, nu_r_dot = plant(eta, nu_r, tau, *extra)
    nu_c_dot = current_body_rate(psi, r, v_c, v_c_dot)
    nu_dot = nu_r_dot + nu_c_dot
    eta_dot = ca.mtimes(rotation(psi), nu)
    # F(η, ν_r) − M ν̇_c (= τ − M ν̇), formed without τ so that the oracle network can feed
    # it to the controller without an algebraic loop
    F_eff = F(eta, nu_r, *coef) - ca.mtimes(M, nu_c_dot)
    return ca.Function(name or f"plant_current_{agent.id}", [eta, nu, tau, v_c, v_c_dot, *extra],
                       [eta_dot, nu_dot, nu_r, F_eff],
                       ["eta", "nu", "tau", "v_c", "v_c_dot", *names],
                       ["eta_dot", "nu_dot", "nu_r", "F_eff"])


@dataclass(frozen=True)
class CurrentSignal:
    """One seeded realisation of v_c(t) on [0, duration].

    Attributes
    ----------
    settings : Current
    duration : float
        Covered time span (s); the spline is clamped to its end values beyond it.
    gm_time : (n,) array
        Sample times of the Gauss–Markov part (s), spacing ``settings.sample_s``.
    gm_values : (n, 2) array
        Its samples (m/s).
    sin_phase : (K, 2) array
        Seeded phases φ_j per axis (rad).
    """

    settings: Current
    duration: float
    gm_time: np.ndarray
    gm_values: np.ndarray
    sin_phase: np.ndarray

    def _sines(self, t: np.ndarray):
        s = self.settings
        v = np.zeros((t.size, 2))
        vd = np.zeros((t.size, 2))
        for a, T, ph in zip(s.sin_amplitude, s.sin_period_s, self.sin_phase):
            w = 2 * np.pi / T
            arg = w * t[:, None] + ph[None, :]
            v += np.asarray(a)[None, :] * np.sin(arg)
            vd += np.asarray(a)[None, :] * w * np.cos(arg)
        return v, vd

    def function(self, name: str = "current", parts: str = "all") -> ca.Function:
        """``current(t) -> (v_c[2], v_c_dot[2])``: the realisation as a CasADi Function.

        t is absolute time (s). The Gauss–Markov samples are baked in as a cubic
        ``bspline`` interpolant (C² in t; v̇_c by AD of it), the sinusoids as
        expressions; outside [0, duration] t is clamped for the spline part.
        ``parts = "gm"``: the Gauss–Markov part alone (what :meth:`pieces` reads).
        """
        s = self.settings
        t = ca.MX.sym("t")
        v = ca.DM(s.velocity) if parts == "all" else ca.DM.zeros(2)
        if self.gm_values.size and np.any(self.gm_values):
            spline = ca.interpolant(f"{name}_gm", "bspline", [self.gm_time],
                                    self.gm_values.ravel(order="C"))
            tc = ca.fmin(ca.fmax(t, self.gm_time[0]), self.gm_time[-1])
            v = v + spline(tc)
        for a, T, ph in zip(s.sin_amplitude, s.sin_period_s, self.sin_phase):
            if parts == "all":
                v = v + ca.DM(a) * ca.sin(2 * np.pi / T * t + ca.DM(ph))
        v = ca.MX(v) if isinstance(v, ca.DM) else v
        v_dot = ca.jacobian(v, t)
        return ca.Function(name, [t], [v, v_dot], ["t"], ["v_c", "v_c_dot"])

    def pieces(self) -> tuple[np.ndarray, np.ndarray]:
        """The Gauss–Markov part as cubic pieces: (knots t_k (n,), coefficients (n, 2, 4)).

        On [t_k, t_k+1) the spline of :meth:`function` is the cubic
        Σ_m c[k, axis, m] (t − t_k)^m; the last piece (from the last knot on) is the
        clamped constant. The coefficients are read off the spline itself (four
        evaluations per interval), so the pieces equal it to round-off.
        """
        f = self.function("gm_only", parts="gm")
        tk = self.gm_time
        n = tk.size
        coef = np.zeros((n, 2, 4))
        theta = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])
        for k in range(n - 1):
            h = tk[k + 1] - tk[k]
            tau = theta * h
            V = np.vander(tau, 4, increasing=True)
            vals = np.array([np.asarray(f(tk[k] + s)[0]).ravel() for s in tau])  # (4, 2)
            coef[k] = np.linalg.solve(V, vals).T
        coef[n - 1, :, 0] = np.asarray(f(tk[-1])[0]).ravel()
        return tk.copy(), coef

    def sample(self, t) -> np.ndarray:
        """v_c at times ``t`` (NumPy; the sinusoids exact, the Gauss–Markov part linear
        between samples — for plots and statistics, not for integration)."""
        tt = np.atleast_1d(np.asarray(t, float))
        v = np.tile(np.asarray(self.settings.velocity), (tt.size, 1))
        if self.gm_values.size:
            for k in range(2):
                v[:, k] += np.interp(tt, self.gm_time, self.gm_values[:, k])
        return v + self._sines(tt)[0]


def current_function(n_sines: int, gm: bool, name: str = "current") -> ca.Function:
    """The current as a Function of its numbers: one compiled kernel for every value.

    ``current(t, c[2 + 5K], gm[9]) -> (v_c[2], v_c_dot[2])`` with ``c`` = [velocity (2),
    sinusoid amplitudes (2K, per sinusoid x then y), ω (K), phases (2K)] and ``gm`` =
    [t_k, cubic coefficients of x (4), of y (4)] of the Gauss–Markov piece that holds at t
    (:meth:`formlearn_sym.network.inputs.HeldInputs.gm_at`; only with ``gm``). v̇_c by AD in t, as in
    :meth:`CurrentSignal.function`.
    """
    t = ca.MX.sym("t")
    c = ca.MX.sym("c", 2 + 5 * n_sines)
    ins, names = [t, c], ["t", "c"]
    v = c[0:2]
    if gm:
        g = ca.MX.sym("gm", 9)
        tau = t - g[0]
        for axis in range(2):
            cf = g[1 + 4 * axis: 5 + 4 * axis]
            piece = cf[0] + tau * (cf[1] + tau * (cf[2] + tau * cf[3]))
            v = v + ca.vertcat(piece, 0) if axis == 0 else v + ca.vertcat(0, piece)
        ins, names = ins + [g], names + ["gm"]
    amp = c[2: 2 + 2 * n_sines]
    om = c[2 + 2 * n_sines: 2 + 3 * n_sines]
    ph = c[2 + 3 * n_sines: 2 + 5 * n_sines]
    for j in range(n_sines):
        v = v + amp[2 * j: 2 * j + 2] * ca.sin(om[j] * t + ph[2 * j: 2 * j + 2])
    v_dot = ca.jacobian(v, t)
    return ca.Function(name, ins, [v, v_dot], names, ["v_c", "v_c_dot"])


def current_signal(settings: Current, duration: float) -> CurrentSignal:
    """Draw the seeded realisation of ``settings`` over [0, duration].

    Streams: ``stream(seed, 0)`` for the Gauss–Markov samples (both axes),
    ``stream(seed, 1)`` for the sinusoids' phases, uniform in [0, 2π).

    Parameters
    ----------
    settings : Current
    duration : float
        Length of the run (s), > 0.

    Returns
    -------
    CurrentSignal
    """
    if not duration > 0:
        raise ValueError(f"duration must be > 0, got {duration}")
    dt = settings.sample_s
    n = int(np.ceil(duration / dt - 1e-9)) + 1
    n = max(n, 4)  # a cubic spline needs four points
    times = dt * np.arange(n)
    if any(s > 0 for s in settings.gm_sigma):
        phi = ar1_coefficient(dt, settings.gm_correlation_s)
        vals = gauss_markov_sequence(stream(settings.seed, 0), n, settings.gm_sigma, phi)
    else:
        vals = np.zeros((n, 2))
    ph = stream(settings.seed, 1).uniform(0, 2 * np.pi, (len(settings.sin_amplitude), 2))
    return CurrentSignal(settings, float(duration), times, vals, ph)
