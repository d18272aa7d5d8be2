"""The tables of a scenario: the vehicle, the leader, gains, lattice, phases, solver, envelope, thrusters.

Each field is declared once (:mod:`.schema`); the declarations are the single source of the
TOML layout, the per-field rules, the written dicts and ``docs/scenario.md``. The sea tables
are in :mod:`.sea`, the acoustic links in :mod:`.comms_model`; :class:`~.model.Scenario`
gathers them all.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ScenarioError
from .fieldio import check_instance
from .schema import (POSITIVE, Rule, boolean, custom, expressions, gain_matrix, integer, integers,
                     limits, matrix, number, string, vector)

__all__ = ["Hydrodynamics", "Agent", "Leader", "Gains", "Lattice", "Phases", "SolverSettings",
           "Envelope", "ActuatorSettings", "SOLVER_METHODS", "RHS_KINDS"]

#: The methods ``solver.method`` may name: CVODES' linear multistep methods, the low-rank
#: DP5(4) loop, and ``auto`` (lowrank where it applies, else bdf: formlearn_sym.solver.choice).
SOLVER_METHODS: tuple[str, ...] = ("bdf", "adams", "lowrank", "auto")
#: The ``solver.rhs`` values: the compiled CasADi graph or the fused weight kernel.
RHS_KINDS: tuple[str, ...] = ("graph", "fused")

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
Vec3 = tuple[float, float, float]

#: At least two RBF centres per axis (both box corners are centres).
TWO_OR_MORE = Rule(">= 2", lambda n: n >= 2, lambda n: f"must be >= 2 nodes per axis, got {n}")


def _coefficient(unit: str, doc: str) -> Any:
    return number(0.0, unit=unit, doc=doc)


@dataclass(frozen=True)
class Hydrodynamics:
    """Hydrodynamic coefficients of one AUV, notation of Fossen / CyberShip II.

    All default to zero except ``m`` and ``I_z``, which must be given. See eq. (1) and
    ``docs/presets.md`` for how M, C(ν) and D(ν) are built from them.
    """

    m: float = number(unit="kg", doc="Mass.")
    I_z: float = number(unit="kg m^2", doc="Moment of inertia about the z axis.")
    x_g: float = number(0.0, unit="m", doc="Longitudinal position of the centre of gravity.")
    X_udot: float = _coefficient("kg", "Added mass in surge.")
    Y_vdot: float = _coefficient("kg", "Added mass in sway.")
    Y_rdot: float = _coefficient("kg m", "Added mass, sway from yaw acceleration.")
    N_rdot: float = _coefficient("kg m^2", "Added inertia in yaw.")
    X_u: float = _coefficient("kg/s", "Linear surge damping.")
    X_uu: float = _coefficient("kg/m", "Quadratic surge damping (|u| u).")
    Y_v: float = _coefficient("kg/s", "Linear sway damping.")
    Y_vv: float = _coefficient("kg/m", "Quadratic sway damping (|v| v).")
    Y_rv: float = _coefficient("kg", "Sway damping from |r| v.")
    Y_r: float = _coefficient("kg m/s", "Linear sway damping from yaw rate.")
    Y_vr: float = _coefficient("kg", "Sway damping from |v| r.")
    Y_rr: float = _coefficient("kg m", "Sway damping from |r| r.")
    N_v: float = _coefficient("kg m/s", "Linear yaw damping from sway.")
    N_vv: float = _coefficient("kg", "Yaw damping from |v| v.")
    N_rv: float = _coefficient("kg m", "Yaw damping from |r| v.")
    N_r: float = _coefficient("kg m^2/s", "Linear yaw damping.")
    N_vr: float = _coefficient("kg m", "Yaw damping from |v| r.")
    N_rr: float = _coefficient("kg m^2", "Quadratic yaw damping (|r| r).")

    def mass_matrix(self) -> np.ndarray:
        """Inertia matrix M = M_RB + M_A of eq. (1) (known to the controller)."""
        m11 = self.m - self.X_udot
        m22 = self.m - self.Y_vdot
        m23 = self.m * self.x_g - self.Y_rdot
        m33 = self.I_z - self.N_rdot
        return np.array([[m11, 0.0, 0.0], [0.0, m22, m23], [0.0, m23, m33]])

    def scaled(self, s: float) -> "Hydrodynamics":
        """Every coefficient except ``x_g`` multiplied by ``s`` (presets' agent variation)."""
        vals = {f.name: getattr(self, f.name) * (1.0 if f.name == "x_g" else s)
                for f in dataclasses.fields(self)}
        return Hydrodynamics(**vals)


@dataclass(frozen=True)
class Agent:
    """One AUV of the formation.

    Attributes
    ----------
    id : int
        Node number in the digraph, 1..N (0 is the virtual leader).
    hydro : Hydrodynamics
        Its (unknown to the controller, except M) dynamics.
    delta : tuple of 3 str
        Unmodelled dynamics Δ_i(χ_i) of eq. (1), expressions over u, v, r, x, y, psi.
    eta0 : Vec3
        Initial pose η_i(0) = [x, y, ψ].
    nu0 : Vec3
        Initial body velocity ν_i(0) = [u, v, r]; default zero.
    offset : Vec3
        Formation offset d_i: η_d,i = η_0 + d_i.
    """

    id: int = integer(doc="Node number in the digraph, 1..N (0 is the virtual leader).", minimum=1,
                      default_text="position in [[agents]], from 1")
    hydro: Hydrodynamics = custom(
        doc="Hydrodynamic coefficients; each absent one is the [vehicle] value times scale.",
        type_text="table (the keys of [vehicle])", default_text="the [vehicle] values × scale",
        rule_text="required when there is no [vehicle]; mass matrix M symmetric positive definite")
    delta: tuple[str, str, str] = expressions(
        3, ("0", "0", "0"), unit="N, N, N m",
        doc="Unmodelled dynamics Δ_i of eq. (1), expressions over u, v, r, x, y, psi.")
    eta0: Vec3 = vector(3, (0.0, 0.0, 0.0), unit="m, m, rad", doc="Initial pose η_i(0) = [x, y, ψ].")
    nu0: Vec3 = vector(3, (0.0, 0.0, 0.0), unit="m/s, m/s, rad/s",
                       doc="Initial body velocity ν_i(0) = [u, v, r].")
    offset: Vec3 = vector(3, (0.0, 0.0, 0.0), unit="m, m, rad",
                          doc="Formation offset d_i: the agent tracks η_0 + d_i.")
    tau_max: Vec3 | None = limits(3, None, unit="N, N, N m", optional=True, omit_default=True,
                                  default_text="actuators.tau_max",
                                  doc="This agent's thrust limits |τ_k| ≤ τ_max,k (X, Y, N), "
                                      "replacing actuators.tau_max.")


@dataclass(frozen=True)
class Leader:
    """Virtual leader χ̇0 = A0 χ0 of eq. (2).

    Attributes
    ----------
    A0 : tuple of 6 rows of 6 floats
        System matrix acting on χ0 = col(η0, ν0).
    chi0 : tuple of 6 floats
        Initial state χ0(0).
    period_s : float or None
        Period of the reference orbit; ``None`` derives 2π / (smallest non-zero |Im λ(A0)|).
    estimates0 : {"zero", "converged"}
        The agents' observer estimates at t = 0 (eqs. (3)(4)): ``"zero"`` (default, the
        paper: χ̂_i(0) = 0, Â_i(0) = 0) or ``"converged"`` (χ̂_i(0) = χ0(0), Â_i(0) = A0: the
        mission plan loaded on every vehicle; what sampled ``[comms]`` links need, see
        docs/comms.md).
    """

    A0: tuple[tuple[float, ...], ...] = matrix(6, unit="1/s", doc="System matrix of eq. (2), on χ0 = col(η0, ν0).")
    chi0: tuple[float, ...] = vector(6, unit="m, m, rad, m/s, m/s, rad/s", doc="Initial state χ0(0).")
    period_s: float | None = number(None, unit="s", rule=POSITIVE, optional=True,
                                    doc="Period of the reference orbit (default: 2π / smallest "
                                        "non-zero |Im λ(A0)|).")
    estimates0: str = string("zero", choices=("zero", "converged"), omit_default=True,
                             doc="The agents' observer estimates at t = 0: zero (the paper) or "
                                 "converged (χ̂_i(0) = χ0(0), Â_i(0) = A0; for sampled [comms] "
                                 "links, docs/comms.md).")

    @property
    def period(self) -> float:
        """Leader period in seconds (explicit, else from the eigenvalues of A0)."""
        if self.period_s is not None:
            return float(self.period_s)
        lam = np.linalg.eigvals(np.asarray(self.A0, dtype=float))
        w = np.abs(lam.imag)
        w = w[w > 1e-9]
        if w.size == 0:
            raise ScenarioError("leader.period_s", "A0 has no oscillatory mode; give period_s")
        return float(2.0 * math.pi / w.min())


_I30 = ((30.0, 0, 0), (0, 30.0, 0), (0, 0, 30.0))
_I50 = ((50.0, 0, 0), (0, 50.0, 0), (0, 0, 50.0))


@dataclass(frozen=True)
class Gains:
    """Observer and controller gains (Theorems 1–2).

    Attributes
    ----------
    beta1, beta2 : float
        Observer gains of eqs. (3) and (4); default 5 (paper).
    K1, K2 : 3×3 matrices
        Backstepping gains of eqs. (10) and (16); symmetric positive definite.
    Gamma : float
        Adaptation gain Γ of eq. (17); default 10 (paper).
    sigma : float
        σ-modification of eq. (17); default 1e-4 (paper).
    """

    beta1: float = number(5.0, unit="1/s", rule=POSITIVE, doc="Observer gain β1 of eq. (3).")
    beta2: float = number(5.0, unit="1/s", rule=POSITIVE, doc="Observer gain β2 of eq. (4).")
    K1: Matrix3 = gain_matrix(_I30, unit="1/s", doc="Backstepping gain K1 of eq. (10); "
                                                    "symmetric positive definite.")
    K2: Matrix3 = gain_matrix(_I50, unit="kg/s", doc="Backstepping gain K2 of eq. (16); "
                                                     "symmetric positive definite.")
    Gamma: float = number(10.0, rule=POSITIVE, doc="Adaptation gain Γ of eq. (17).")
    sigma: float = number(1e-4, rule=POSITIVE, doc="σ-modification of eq. (17).")


@dataclass(frozen=True)
class Lattice:
    """Regular lattice of Gaussian RBF centres over the NN input Z = ν (eq. 15).

    Attributes
    ----------
    lower, upper : Vec3
        Box corners; centres are evenly spaced including both ends.
    nodes : tuple of 3 int
        Centres per axis (paper: 8 × 8 × 8).
    widths : Vec3
        Per-axis widths γ_k of s_j(Z) = exp(−Σ_k ((Z_k − ξ_jk)/γ_k)²).
    """

    lower: Vec3 = vector(3, (-100.0, -100.0, -100.0), unit="m/s, m/s, rad/s",
                         doc="Lower corner of the box of centres over Z = ν.")
    upper: Vec3 = vector(3, (100.0, 100.0, 100.0), unit="m/s, m/s, rad/s",
                         doc="Upper corner of the box (each entry above lower).")
    nodes: tuple[int, int, int] = integers(3, (8, 8, 8), rule=TWO_OR_MORE,
                                           doc="Centres per axis, both corners included.")
    widths: Vec3 = vector(3, (60.0, 60.0, 60.0), unit="m/s, m/s, rad/s", rule=POSITIVE,
                          doc="Widths γ_k of s_j(Z) = exp(−Σ_k ((Z_k − ξ_jk)/γ_k)²).")

    @property
    def size(self) -> int:
        """Number of neurons N_n."""
        return int(np.prod(self.nodes))

    def axes(self) -> list[np.ndarray]:
        """Centre coordinates along each axis."""
        return [np.linspace(lo, hi, n) for lo, hi, n in zip(self.lower, self.upper, self.nodes)]

    def centres(self) -> np.ndarray:
        """All centres ξ_j, shape (N_n, 3), axis 0 slowest (C order of ``nodes``)."""
        grids = np.meshgrid(*self.axes(), indexing="ij")
        return np.stack([g.ravel() for g in grids], axis=1)


@dataclass(frozen=True)
class Phases:
    """Durations of the learning (16)(17) and experience (27) phases.

    Attributes
    ----------
    learning_s : float
        Length of the learning phase.
    window_periods : float
        The averaging window of eq. (24) is the last ``window_periods`` leader periods
        of the learning phase (default 2).
    experience_s : float
        Length of the experience phase (27), run from the same initial conditions.
    metric_periods : float
        Tracking RMS figures are taken over the last ``metric_periods`` periods of a phase.
    """

    learning_s: float = number(1000.0, unit="s", rule=POSITIVE, doc="Length of the learning phase (16)(17).")
    window_periods: float = number(2.0, unit="periods", rule=POSITIVE,
                                   doc="Averaging window of eq. (24): the last leader periods of learning.")
    experience_s: float = number(260.0, unit="s", rule=POSITIVE,
                                 doc="Length of the experience phase (27), same initial conditions.")
    metric_periods: float = number(2.0, unit="periods", rule=POSITIVE,
                                   doc="Tracking RMS figures use the last periods of a phase.")


@dataclass(frozen=True)
class SolverSettings:
    """CVODES settings (see :mod:`formlearn_sym.solver.engine`).

    Attributes
    ----------
    method : {"bdf", "adams", "lowrank", "auto"}
        Integration method (default ``bdf``, one of :data:`SOLVER_METHODS`; the shipped
        ``scaled*`` presets set ``auto``). ``auto``: ``lowrank`` when a C compiler exists
        and the scenario has none of the options lowrank cannot take (``[current]``,
        ``[waves]``, ``[navigation]``, ``actuators.rate_max``, ``actuators.anti_windup``, a
        non-ideal ``[comms]``), else ``bdf`` (:mod:`formlearn_sym.solver.choice`; a run
        records the method used). ``bdf``:
        Newton iteration with a sparse LU of the Newton matrix built from the block
        Jacobian of :mod:`formlearn_sym.solver.newton`; it steps over the stiff error loops
        (eigenvalues to −114 1/s on ``scaled``) and is the measured fastest with
        ``compile = true`` (1000 s of learning in 9.4 s vs 17.1 s, docs/speed.md).
        ``adams``: functional iteration, no Jacobian, stability-limited to ~8 ms steps;
        the faster choice on CasADi's virtual machine (``compile = false`` or no C
        compiler). ``lowrank``: Dormand–Prince 5(4) in C with the weights in low-rank
        stage form (:mod:`formlearn_sym.solver.lowrank`; needs a C compiler, else Adams on the
        virtual machine with a warning).
    rtol, atol : float
        Tolerances.
    output_dt : float
        Spacing of the output grid.
    chunk_s : float
        The run is integrated in chunks of this length (progress, divergence checks).
    max_num_steps : int
        CVODES step limit per chunk.
    min_step : float
        Smallest step CVODES may take; a diverging run hits it at once instead of
        grinding through ``max_num_steps`` ever smaller steps (default 1e-9 s).
    compile : bool
        Compile the composed network right-hand side to C with gcc, cached on disk by
        the hash of the generated C; same trajectory as the virtual machine to
        round-off; falls back to the virtual machine with a warning when no compiler is
        found (docs/speed.md).
    rhs : {"graph", "fused"}
        The right-hand side CVODES (``bdf``, ``adams``) evaluates with ``compile = true``:
        ``graph`` (default) the composed CasADi graph compiled to C; ``fused`` the
        hand-written fused weight kernel of :mod:`formlearn_sym.solver.fused` (ŴᵀS and Ŵ̇ of law
        (17) in two passes per agent, the rest from CasADi-generated kernels, the same
        block Newton Jacobian), equal to the graph to round-off. Needs ``compile = true``
        and none of the sea options (``[current]``, ``[waves]``, ``[navigation]``,
        ``actuators.rate_max``, ``actuators.anti_windup``) or a non-ideal ``[comms]``;
        ``lowrank`` has its own loop (with ``auto`` it applies when ``bdf`` is chosen).
        Left out of the written scenario while ``graph`` (hashes unchanged).
    """

    method: str = string("bdf", choices=SOLVER_METHODS,
                         doc="Integration method: CVODES bdf (Newton with the block Jacobian) or adams, "
                             "lowrank (DP5(4) in C), auto (lowrank where it applies, else bdf).")
    rtol: float = number(1e-6, rule=POSITIVE, doc="Relative tolerance.")
    atol: float = number(1e-8, rule=POSITIVE, doc="Absolute tolerance (in the units of each state).")
    output_dt: float = number(0.1, unit="s", rule=POSITIVE, doc="Spacing of the output grid.")
    chunk_s: float = number(20.0, unit="s", rule=POSITIVE,
                            doc="Integration chunk (progress, divergence checks); >= output_dt.")
    max_num_steps: int = integer(100000, minimum=1, maximum=2**31 - 1, doc="CVODES step limit per chunk.")
    min_step: float = number(1e-9, unit="s", rule=POSITIVE,
                             doc="Smallest step CVODES may take; below output_dt.")
    compile: bool = boolean(True, doc="Compile the right-hand side to C with gcc (cached; "
                                      "falls back to the virtual machine).")
    rhs: str = string("graph", choices=RHS_KINDS, omit_default=True,
                      doc="Right-hand side of bdf/adams with compile = true: the compiled graph, "
                          "or fused (hand-written weight kernel, same Newton Jacobian).")


@dataclass(frozen=True)
class Envelope:
    """Divergence envelope: a run stops cleanly when a state leaves it.

    Attributes
    ----------
    nu_factor : float
        |ν_k − centre_k| may not exceed ``nu_factor`` × the lattice half-width of axis k
        (far beyond it the RBF network cannot represent F). The default, 1000, lets
        through the violent but recovering start of ``scaled`` (|r| reaches 33 rad/s
        at t = 0.2 s against a half-width of 0.1) and stops ``paper`` long before it
        overflows.
    max_abs : float
        Any state with |x| above this counts as diverged.
    """

    nu_factor: float = number(1000.0, rule=POSITIVE,
                              doc="|ν_k − centre_k| may not exceed this × the lattice half-width.")
    max_abs: float = number(1e6, rule=POSITIVE, doc="Any state with |x| above this counts as diverged.")


_NO_LIMIT = (math.inf, math.inf, math.inf)


@dataclass(frozen=True)
class ActuatorSettings:
    """Thrust limits of the thrusters, beyond the paper (docs/at_sea.md).

    The plant receives sat(τ) where the controller (16)/(27) computes τ; the adaptation law
    (17) is unchanged (no anti-windup). With every limit ``inf`` (the default) the network
    is exactly the paper's.

    Attributes
    ----------
    tau_max : Vec3
        Limits |τ_k| ≤ τ_max,k on surge force X (N), sway force Y (N) and yaw moment N (N·m)
        of every agent (``[[agents]] tau_max`` overrides it per agent); ``inf`` means no
        limit on that axis.
    smooth : bool
        Saturate with τ_max tanh(τ/τ_max) instead of the clamp min(max(τ, −τ_max), τ_max).
    rate_max : Vec3
        Slew-rate limits ρ_max (N/s, N/s, N·m/s); any finite entry gives every agent three
        actuator states τ_act with τ̇_act = clamp((sat(τ_cmd) − τ_act)/T_a, ±ρ_max) and
        τ = τ_act (:func:`formlearn_sym.sea.actuators.actuator_rate`). Default: none.
    time_constant_s : float
        T_a (s) of that lag; default 0.1.
    anti_windup : bool
        Add the auxiliary system ξ̇1 = −K1 ξ1 + J ξ2, M ξ̇2 = −Jᵀ ξ1 − K2 ξ2 + Δτ (six states
        per agent) and train (17) on z2 − ξ2 (docs/at_sea.md). Default false: the paper's law.
    """

    tau_max: Vec3 = limits(3, _NO_LIMIT, unit="N, N, N m",
                           doc="Thrust limits |τ_k| ≤ τ_max,k (X, Y, N) of every agent; inf: no limit.")
    smooth: bool = boolean(False, doc="Smooth saturation τ_max tanh(τ/τ_max) instead of the clamp.")
    rate_max: Vec3 = limits(3, _NO_LIMIT, unit="N/s, N/s, N m/s", omit_default=True,
                            doc="Slew-rate limits of the delivered force; finite: 3 actuator states "
                                "per agent (a lag T_a whose rate is clamped).")
    time_constant_s: float = number(0.1, unit="s", rule=POSITIVE, omit_default=True,
                                    doc="Actuator lag T_a of the rate-limited thrusters.")
    anti_windup: bool = boolean(False, omit_default=True,
                                doc="Train (17) on z2 − ξ2 of the auxiliary system (6 states per "
                                    "agent); needs a finite tau_max or rate_max.")

    def __post_init__(self):
        # an instance built in Python is checked by the same declarations as TOML; the
        # rules that need the agents (smooth, anti_windup) are in rules.py
        check_instance(self, "actuators")

    @property
    def enabled(self) -> bool:
        """True when any scenario-wide limit is finite or anti-windup is on (per-agent
        limits are ``Scenario.thrust_limits()``)."""
        return bool(np.isfinite(self.tau_max).any() or np.isfinite(self.rate_max).any()
                    or self.anti_windup)

    def limits(self) -> np.ndarray:
        """τ_max (3,) of every agent without its own ``tau_max``, ``inf`` where unlimited."""
        return np.array(self.tau_max, float)

    def rate_limits(self) -> np.ndarray:
        """ρ_max (3,), ``inf`` where unlimited."""
        return np.array(self.rate_max, float)
