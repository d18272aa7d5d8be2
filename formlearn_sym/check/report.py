"""The report of ``formlearn check``: frozen dataclasses, serialised by one helper.

Every part of the report is a frozen dataclass; :func:`to_data` turns any of them into
JSON-ready data (complex numbers as ``[re, im]``, NumPy values as Python numbers, an ``ok``
property first, a class's ``_json_extra`` attributes after its fields). ``to_dict`` of every
report is that one function.

Each condition part carries its ``kind``:

* ``sufficient`` — the paper's assumptions and theorems: when they hold, the guarantees hold;
  when they fail, the paper says nothing (the scheme may still work).
* ``necessary`` — the thrust needed to hold the leader's orbit: no controller tracks the
  orbit with less.
* ``local`` — eigenvalues of a linearisation at sampled points: they predict what small
  deviations do near those points, not what the nonlinear closed loop does from afar.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from .findings import _OMIT_NONE, Finding, _Conditions, _Serialisable, to_data

__all__ = [
    "to_data",
    "Finding",
    "EigenGroup",
    "Assumption1Report",
    "Assumption2Report",
    "Theorem1Report",
    "AgentGainReport",
    "Theorem2Report",
    "AgentExcitation",
    "PartialPEReport",
    "AgentLowerLayer",
    "LowerLayerReport",
    "AgentThrust",
    "ThrustReport",
    "CheckReport",
]

@dataclass(frozen=True)
class EigenGroup(_Serialisable):
    """A distinct eigenvalue (cluster mean) and how many computed eigenvalues it groups.

    Attributes
    ----------
    value : complex
    multiplicity : int
        Algebraic multiplicity.
    geometric_multiplicity : int or None
        Where computed (Assumption 1): dimension of the eigenspace.
    """

    value: complex
    multiplicity: int
    geometric_multiplicity: int | None = field(default=None, metadata=_OMIT_NONE)


@dataclass(frozen=True)
class Assumption1Report(_Conditions):
    """Assumption 1: A0 neutrally stable (imaginary-axis, semisimple eigenvalues).

    Attributes
    ----------
    eigenvalues : tuple of EigenGroup
        Distinct eigenvalues of A0 with algebraic and geometric multiplicity.
    max_abs_real : float
        max |Re λ(A0)|.
    tolerance : float
        Absolute tolerance of the imaginary-axis test (``tol``·max(1, ‖A0‖₂)).
    semisimple : bool
        Every eigenvalue has equal algebraic and geometric multiplicity.
    failures, warnings : tuple of Finding
    """

    eigenvalues: tuple[EigenGroup, ...]
    max_abs_real: float
    tolerance: float
    semisimple: bool
    failures: tuple[Finding, ...] = ()
    warnings: tuple[Finding, ...] = ()

    @property
    def geometric_multiplicities(self) -> tuple[int, ...]:
        """Geometric multiplicity of each eigenvalue group (same order)."""
        return tuple(int(g.geometric_multiplicity) for g in self.eigenvalues)


@dataclass(frozen=True)
class Assumption2Report(_Conditions):
    """Assumption 2: a directed spanning tree rooted at the leader.

    Attributes
    ----------
    unreachable : tuple of int
        Agents the leader cannot reach (empty iff the assumption holds).
    no_in_neighbours : tuple of int
        Agents that hear nobody (a subset of the possible causes).
    H_eigenvalues : tuple of EigenGroup
        Eigenvalues of H (N×N block of the Laplacian acting on the agents).
    H_min_real : float
        min Re λ(H): positive iff the assumption holds (for positive weights).
    failures, warnings : tuple of Finding
    """

    unreachable: tuple[int, ...]
    no_in_neighbours: tuple[int, ...]
    H_eigenvalues: tuple[EigenGroup, ...]
    H_min_real: float
    failures: tuple[Finding, ...] = ()
    warnings: tuple[Finding, ...] = ()


@dataclass(frozen=True)
class Theorem1Report(_Conditions):
    """Theorem 1 from the Jacobian of the observer error dynamics (5)(6) at the origin.

    Attributes
    ----------
    beta1, beta2 : float
        Observer gains.
    observer_max_real : float
        Largest real part of the χ̃ block I_N⊗A0 − β1 H⊗I6 of the Jacobian.
    estimator_max_real : float
        Largest real part of the Ã block −β2 H⊗I36.
    whole_max_real : float
        Largest real part of the whole (6N + 36N)-square Jacobian.
    decay_rate : float
        −whole_max_real: guaranteed exponential rate of (χ̃, Ã) → 0 (up to polynomial factors
        from Jordan blocks of H).
    closed_form_observer_max_real, closed_form_estimator_max_real : float
        max Re(λ(A0)) − β1 min Re λ(H) and −β2 min Re λ(H).
    closed_form_discrepancy : float
        Largest distance between the Jacobian's eigenvalues and the closed form
        λ_a(A0) − β1 λ_h(H) (χ̃ block) and −β2 λ_h(H) (Ã block), optimally matched.
    structure_residual : float
        max |J − J_closed| over the χ̃, Ã and Ã→χ̃ blocks, where J_closed is
        I⊗A0 − β1 H⊗I6, −β2 H⊗I36 and 0.
    observer_eigenvalues, estimator_eigenvalues : tuple of EigenGroup
    n_states : int
        Size of the Jacobian, 42 N.
    failures, warnings : tuple of Finding
    """

    beta1: float
    beta2: float
    observer_max_real: float
    estimator_max_real: float
    whole_max_real: float
    decay_rate: float
    closed_form_observer_max_real: float
    closed_form_estimator_max_real: float
    closed_form_discrepancy: float
    structure_residual: float
    observer_eigenvalues: tuple[EigenGroup, ...]
    estimator_eigenvalues: tuple[EigenGroup, ...]
    n_states: int
    failures: tuple[Finding, ...] = ()
    warnings: tuple[Finding, ...] = ()


@dataclass(frozen=True)
class AgentGainReport(_Serialisable):
    """Theorem 2 figures of one agent.

    Attributes
    ----------
    id : int
        Agent id.
    M_eigenvalues : tuple of float
        Eigenvalues of the symmetric part of M_i (ascending).
    M_spd : bool
        M_i symmetric positive definite.
    rho : float or None
        ρ_i = min{2 λ_min(K1), 2 λ_min(K1)/λ_max(M_i)}, the rate of V_z in the proof's (23);
        ``None`` when K1 or M_i is not positive definite.
    nominal_max_real : float
        Largest real part of the Jacobian of (18) with W̃ = 0 over the sampled headings.
    nominal_slowest : complex
        The eigenvalue that attains it.
    """

    id: int
    M_eigenvalues: tuple[float, ...]
    M_spd: bool
    rho: float | None
    nominal_max_real: float
    nominal_slowest: complex


@dataclass(frozen=True)
class Theorem2Report(_Conditions):
    """Theorem 2 gain conditions.

    Attributes
    ----------
    K1_eigenvalues, K2_eigenvalues : tuple of float
        Eigenvalues of the symmetric parts (ascending).
    K1_spd, K2_spd : bool
    K2_minus_K1_min_eig : float
        λ_min(K2 − K1) (symmetric part): the proof's K2 = K1 + K22, K22 ≻ 0 needs it > 0.
    stated_margin : float
        λ_min(K2) − 2 λ_max(K1): the printed λ(K2) > 2 λ(K1) needs it > 0 (warning only).
    sigma, Gamma : float
    headings : int
        Number of sampled reference headings of the nominal Jacobian.
    agents : tuple of AgentGainReport
    failures, warnings : tuple of Finding
    """

    K1_eigenvalues: tuple[float, ...]
    K2_eigenvalues: tuple[float, ...]
    K1_spd: bool
    K2_spd: bool
    K2_minus_K1_min_eig: float
    stated_margin: float
    sigma: float
    Gamma: float
    headings: int
    agents: tuple[AgentGainReport, ...]
    failures: tuple[Finding, ...] = ()
    warnings: tuple[Finding, ...] = ()

    _json_extra: ClassVar[tuple[str, ...]] = ("kind", "reading", "nominal_max_real")
    #: How the lost bars over λ of Theorem 2 are read (docs/check.md).
    reading: ClassVar[str] = ("lambda_min(K2) > 2 lambda_max(K1) (printed; warning); "
                              "K2 - K1 positive definite (proof; condition)")

    @property
    def nominal_max_real(self) -> float:
        """Largest real part of the nominal tracking-error Jacobian over agents and headings."""
        return max(a.nominal_max_real for a in self.agents)


@dataclass(frozen=True)
class AgentExcitation(_Serialisable):
    """Partial PE level of one agent.

    Attributes
    ----------
    id : int
    n_neurons : int
        Neurons near the orbit (|ζ|).
    lambda_min, lambda_max : float
        Extreme eigenvalues of ∫ S_ζ S_ζᵀ dt over the window.
    resolvable : bool
        λ_min exceeds the round-off floor |ζ|·ε·λ_max (the rank tolerance of
        ``numpy.linalg.matrix_rank``); else it is numerically zero.
    """

    id: int
    n_neurons: int
    lambda_min: float
    lambda_max: float
    resolvable: bool


@dataclass(frozen=True)
class PartialPEReport(_Serialisable):
    """Partial persistent excitation along a simulated orbit (Theorem 4).

    Informational: it never makes the check fail (Theorem 4 asserts it; this measures it).

    Attributes
    ----------
    source : str
        Where the orbit came from (results file path).
    window : (float, float)
        Time window [t_end − T, t_end] of the integral.
    period : float
        Leader period T.
    threshold : float
        Activation threshold defining the neurons near the orbit.
    agents : tuple of AgentExcitation
    observer_decay_rate : float or None
        Slope of log max_i|χ̃_i| fitted on the run (``None`` without ``chi_hat``/``chi0``).
    warnings : tuple of Finding
    status : str
        The run's status (``ok``, ``diverged``, ...; ``ok`` when the file has none).
    """

    source: str
    window: tuple[float, float]
    period: float
    threshold: float
    agents: tuple[AgentExcitation, ...]
    observer_decay_rate: float | None = None
    warnings: tuple[Finding, ...] = ()
    status: str = "ok"


@dataclass(frozen=True)
class AgentLowerLayer(_Serialisable):
    """Local stability of one agent's lower layer, plant (1) + controller (16) with Ŵ = 0.

    Attributes
    ----------
    id : int
    initial_max_real : float
        Largest real part of the (η, ν) Jacobian at the initial state (the observers as
        ``leader.estimates0`` starts them).
    initial_slowest : complex
        The eigenvalue that attains it.
    reference_max_real : float
        Largest real part over the samples of the reference orbit (z = 0, observers converged).
    reference_slowest : complex
    reference_time : float
        Time along the leader period of the sample that attains it.
    reference_start_max_real : float
        Largest real part at the start of the reference orbit (t = 0).
    reference_mode : str
        The states that dominate the eigenvector of ``reference_slowest``.
    learning_rate : float
        ω_learn = sqrt(Γ min_t |S(ν_ref(t))|² / λ_max(M_i)), the natural frequency of the
        adaptation loop (17) on the reference (1/s).
    growth_ratio : float
        max(0, largest real part anywhere) / ω_learn: growth rate × learning time.
    """

    id: int
    initial_max_real: float
    initial_slowest: complex
    reference_max_real: float
    reference_slowest: complex
    reference_time: float
    reference_start_max_real: float
    reference_mode: str
    learning_rate: float
    growth_ratio: float


@dataclass(frozen=True)
class LowerLayerReport(_Conditions):
    """Eigenvalues of the closed-loop lower layer's (η, ν) Jacobian (a LOCAL condition).

    Attributes
    ----------
    period : float
        Leader period over which the reference orbit is sampled.
    samples : int
        Number of reference samples.
    agents : tuple of AgentLowerLayer
    failures, warnings : tuple of Finding
    initial_estimates : {"zero", "converged"}
        How the observers start at the initial state the check evaluates (the scenario's
        ``leader.estimates0``, as a run starts them).
    """

    period: float
    samples: int
    agents: tuple[AgentLowerLayer, ...]
    failures: tuple[Finding, ...] = ()
    warnings: tuple[Finding, ...] = ()
    initial_estimates: str = "zero"

    kind: ClassVar[str] = "local"
    _json_extra: ClassVar[tuple[str, ...]] = ("kind", "initial_max_real", "reference_max_real",
                                              "e_folding_s")

    @property
    def initial_max_real(self) -> float:
        """Largest real part at the initial state over the agents."""
        return max((a.initial_max_real for a in self.agents), default=-np.inf)

    @property
    def reference_max_real(self) -> float:
        """Largest real part on the reference orbit over the agents and samples."""
        return max((a.reference_max_real for a in self.agents), default=-np.inf)

    @property
    def e_folding_s(self) -> float:
        """1/|largest real part| anywhere: the e-folding time of growth (or of decay)."""
        lam = max(self.initial_max_real, self.reference_max_real)
        return float(1.0 / abs(lam)) if lam != 0 and np.isfinite(lam) else float("inf")


@dataclass(frozen=True)
class AgentThrust(_Serialisable):
    """Thrust one agent needs to hold the reference orbit, per axis (N, N, N·m).

    Attributes
    ----------
    id : int
    max_abs, rms : tuple of 3 float
        max_t |τ_ref,k| and its RMS over one leader period.
    tau_max : tuple of 3 float or None
        The agent's thrust limits, when given.
    margin : tuple of 3 float or None
        tau_max − max_abs (negative: the orbit cannot be held).
    """

    id: int
    max_abs: tuple[float, float, float]
    rms: tuple[float, float, float]
    tau_max: tuple[float, float, float] | None = field(default=None, metadata=_OMIT_NONE)
    margin: tuple[float, float, float] | None = field(default=None, metadata=_OMIT_NONE)


@dataclass(frozen=True)
class ThrustReport(_Conditions):
    """τ_ref = M ν̇_ref + F(η_ref, ν_ref) along the reference orbit (a NECESSARY condition).

    Attributes
    ----------
    period : float
    samples : int
    agents : tuple of AgentThrust
    failures, warnings : tuple of Finding
    """

    period: float
    samples: int
    agents: tuple[AgentThrust, ...]
    failures: tuple[Finding, ...] = ()
    warnings: tuple[Finding, ...] = ()

    kind: ClassVar[str] = "necessary"
    _json_extra: ClassVar[tuple[str, ...]] = ("kind", "limited")

    @property
    def limited(self) -> bool:
        """Thrust limits were given: only then can the condition fail (else it is reported)."""
        return any(a.tau_max is not None for a in self.agents)


@dataclass(frozen=True)
class CheckReport(_Serialisable):
    """Everything ``formlearn check`` reports about one scenario.

    Attributes
    ----------
    scenario : str
        Scenario name.
    n_agents : int
    tolerance : float
        Relative tolerance of the eigenvalue tests.
    assumption1, assumption2, theorem1, theorem2
        The paper's (sufficient) conditions.
    partial_pe : PartialPEReport or None
        Only with a results file.
    elapsed_s : float
        Wall time of the check.
    lower_layer : LowerLayerReport or None
        Local stability of the lower layer (Ŵ = 0).
    thrust : ThrustReport or None
        Thrust needed on the reference orbit.
    comms : CommsCheckReport or None
        The sampled, delayed observer and joint connectivity (a non-ideal ``[comms]`` only;
        :mod:`formlearn_sym.check.comms`).
    """

    scenario: str
    n_agents: int
    tolerance: float
    assumption1: Assumption1Report
    assumption2: Assumption2Report
    theorem1: Theorem1Report
    theorem2: Theorem2Report
    partial_pe: PartialPEReport | None = None
    elapsed_s: float = 0.0
    lower_layer: LowerLayerReport | None = None
    thrust: ThrustReport | None = None
    comms: Any = field(default=None, metadata=_OMIT_NONE)

    _json_extra: ClassVar[tuple[str, ...]] = ("failures", "warnings", "verdicts")

    @property
    def verdicts(self) -> tuple:
        """Every condition's verdict with its rule (:func:`formlearn_sym.check.text.verdicts`)."""
        from .text import verdicts

        return verdicts(self)

    def _parts(self) -> tuple:
        extra = tuple(p for p in (self.lower_layer, self.thrust, self.comms) if p is not None)
        return (self.assumption1, self.assumption2, self.theorem1, self.theorem2) + extra

    @property
    def ok(self) -> bool:
        """Every condition holds (warnings and partial PE do not count)."""
        return all(p.ok for p in self._parts())

    @property
    def failures(self) -> tuple[Finding, ...]:
        """All failed conditions, in report order."""
        return tuple(f for p in self._parts() for f in p.failures)

    @property
    def warnings(self) -> tuple[Finding, ...]:
        """All warnings, in report order."""
        out = [w for p in self._parts() for w in p.warnings]
        if self.partial_pe is not None:
            out += list(self.partial_pe.warnings)
        return tuple(out)

    def format_text(self) -> str:
        """Human-readable report (what ``formlearn check`` prints)."""
        from .text import format_report

        return format_report(self)
