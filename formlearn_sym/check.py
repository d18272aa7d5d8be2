"""Stability checks: Assumptions 1–2, Theorem 1 from CasADi Jacobians, Theorem 2 gain conditions.

``formlearn check`` answers, before anything is simulated, whether a scenario satisfies the
conditions under which the paper's guarantees hold, and by how much:

* **Assumption 1** — the eigenvalues of A0 lie on the imaginary axis (|Re λ| ≤ tolerance) and
  are semisimple (algebraic = geometric multiplicity: no Jordan growth), i.e. the leader is
  neutrally stable.
* **Assumption 2** — the digraph has a directed spanning tree rooted at the leader 0
  (equivalently H is nonsingular and all its eigenvalues have positive real part); on failure
  the agents the leader cannot reach are named.
* **Theorem 1** — the observer (3)(4) of all agents is assembled over the digraph as one CasADi
  graph with the leader state χ0 as input, rewritten in the error coordinates
  χ̃ = χ̂ − 1⊗χ0, Ã = Â − 1⊗A0 (eqs. 5–6), and differentiated with ``casadi.jacobian`` at the
  origin. The χ̃ block (I_N⊗A0 − β1 H⊗I6), the Ã block (−β2 H⊗I36) and the whole Jacobian
  must be Hurwitz; their largest real parts are the guaranteed decay rates and are
  cross-checked against the closed form λ(A0) − β1 λ(H) and −β2 λ(H).
* **Theorem 2** — K1, K2 and every M_i symmetric positive definite, σ, Γ > 0, the proof's
  K2 − K1 ≻ 0, and the Jacobian of the nominal tracking-error dynamics (18) with W̃ = 0 Hurwitz
  at sampled headings. The condition as printed, λ(K2) > 2 λ(K1) read as
  λ_min(K2) > 2 λ_max(K1), is reported as a figure and a *warning* (see ``docs/check.md``:
  the paper's own simulation gains violate it and its proof does not use it).
* **Partial PE** (Theorem 4, optional) — from a simulated orbit (``results.npz``), the smallest
  eigenvalue of ∫ S_ζ S_ζᵀ dt over the last leader period, for the neurons near the orbit.

Eigenvalues are computed on the block-triangular (strongly connected component) form of each
matrix's sparsity pattern (:func:`block_eigvals`). The presets' tree digraph makes H defective
(eigenvalue 1 with a Jordan block of size 3), and a dense eigen-solver then perturbs the
eigenvalues of I⊗A0 − β1 H⊗I6 by (ε‖J‖)^{1/3} ≈ 4e-5; on the block form they are exact to
round-off.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time as _time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import casadi as ca
import numpy as np

from .errors import ResultsFileError, ScenarioError
from .lower.plant import rotation
from .lower.rbf import rbf_function
from .scenario import Scenario, ScenarioWarning, load_preset, load_scenario
from .upper.graph import Digraph
from .upper.observer import MESSAGE_SIZE, leader_message, observer_function

__all__ = [
    "DEFAULT_TOL",
    "DEFAULT_HEADINGS",
    "DEFAULT_PE_THRESHOLD",
    "ResultsFileError",
    "Finding",
    "EigenGroup",
    "Assumption1Report",
    "Assumption2Report",
    "Theorem1Report",
    "AgentGainReport",
    "Theorem2Report",
    "AgentExcitation",
    "PartialPEReport",
    "CheckReport",
    "block_eigvals",
    "group_eigenvalues",
    "match_eigenvalues",
    "observer_network_function",
    "observer_error_function",
    "observer_error_jacobian_function",
    "tracking_error_function",
    "tracking_error_jacobian_function",
    "check_assumption1",
    "check_assumption2",
    "check_theorem1",
    "check_theorem2",
    "load_results",
    "partial_pe",
    "observer_decay_rate",
    "run_check",
    "add_check_arguments",
    "check_command",
    "main",
]

#: Relative tolerance of every eigenvalue test (scaled by max(1, ‖matrix‖₂)).
DEFAULT_TOL = 1e-9
#: Reference headings ψ_d sampled for the nominal tracking-error Jacobian of Theorem 2.
DEFAULT_HEADINGS = 16
#: A neuron is "near the orbit" when its largest activation along the orbit is at least this
#: (centre within √(−ln 0.9) ≈ 0.32 widths of the orbit).
DEFAULT_PE_THRESHOLD = 0.9

_EPS = np.finfo(float).eps


# ----------------------------------------------------------------------------- report parts


@dataclass(frozen=True)
class Finding:
    """One failed condition or warning.

    Attributes
    ----------
    condition : str
        Dotted name of the condition, e.g. ``"assumption2.spanning_tree"``.
    message : str
        What is wrong, with the numbers, in words.
    """

    condition: str
    message: str

    def to_dict(self) -> dict:
        """``{"condition": ..., "message": ...}``."""
        return {"condition": self.condition, "message": self.message}


@dataclass(frozen=True)
class EigenGroup:
    """A distinct eigenvalue (cluster mean) and how many computed eigenvalues it groups.

    Attributes
    ----------
    value : complex
    multiplicity : int
    """

    value: complex
    multiplicity: int

    def to_dict(self) -> dict:
        """``{"value": [re, im], "multiplicity": m}``."""
        return {"value": _cplx(self.value), "multiplicity": self.multiplicity}


class _Conditions:
    """Shared by the condition reports: ``ok`` iff nothing in ``failures``."""

    failures: tuple  # a dataclass field of each report

    @property
    def ok(self) -> bool:
        """No failed condition."""
        return not self.failures


@dataclass(frozen=True)
class Assumption1Report(_Conditions):
    """Assumption 1: A0 neutrally stable (imaginary-axis, semisimple eigenvalues).

    Attributes
    ----------
    eigenvalues : tuple of EigenGroup
        Distinct eigenvalues of A0 with algebraic multiplicity.
    geometric_multiplicities : tuple of int
        Geometric multiplicity of each group (same order).
    max_abs_real : float
        max |Re λ(A0)|.
    tolerance : float
        Absolute tolerance of the imaginary-axis test (``tol``·max(1, ‖A0‖₂)).
    semisimple : bool
        Every eigenvalue has equal algebraic and geometric multiplicity.
    failures, warnings : tuple of Finding
    """

    eigenvalues: tuple[EigenGroup, ...]
    geometric_multiplicities: tuple[int, ...]
    max_abs_real: float
    tolerance: float
    semisimple: bool
    failures: tuple[Finding, ...] = ()
    warnings: tuple[Finding, ...] = ()

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "ok": self.ok,
            "eigenvalues": [
                dict(g.to_dict(), geometric_multiplicity=gm)
                for g, gm in zip(self.eigenvalues, self.geometric_multiplicities)
            ],
            "max_abs_real": self.max_abs_real,
            "tolerance": self.tolerance,
            "semisimple": self.semisimple,
            **_findings_dict(self),
        }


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

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "ok": self.ok,
            "unreachable": list(self.unreachable),
            "no_in_neighbours": list(self.no_in_neighbours),
            "H_eigenvalues": [g.to_dict() for g in self.H_eigenvalues],
            "H_min_real": self.H_min_real,
            **_findings_dict(self),
        }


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

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "ok": self.ok,
            "beta1": self.beta1,
            "beta2": self.beta2,
            "observer_max_real": self.observer_max_real,
            "estimator_max_real": self.estimator_max_real,
            "whole_max_real": self.whole_max_real,
            "decay_rate": self.decay_rate,
            "closed_form_observer_max_real": self.closed_form_observer_max_real,
            "closed_form_estimator_max_real": self.closed_form_estimator_max_real,
            "closed_form_discrepancy": self.closed_form_discrepancy,
            "structure_residual": self.structure_residual,
            "observer_eigenvalues": [g.to_dict() for g in self.observer_eigenvalues],
            "estimator_eigenvalues": [g.to_dict() for g in self.estimator_eigenvalues],
            "n_states": self.n_states,
            **_findings_dict(self),
        }


@dataclass(frozen=True)
class AgentGainReport:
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

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "id": self.id,
            "M_eigenvalues": list(self.M_eigenvalues),
            "M_spd": self.M_spd,
            "rho": self.rho,
            "nominal_max_real": self.nominal_max_real,
            "nominal_slowest": _cplx(self.nominal_slowest),
        }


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

    @property
    def nominal_max_real(self) -> float:
        """Largest real part of the nominal tracking-error Jacobian over agents and headings."""
        return max(a.nominal_max_real for a in self.agents)

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "ok": self.ok,
            "reading": "lambda_min(K2) > 2 lambda_max(K1) (printed; warning); "
                       "K2 - K1 positive definite (proof; condition)",
            "K1_eigenvalues": list(self.K1_eigenvalues),
            "K2_eigenvalues": list(self.K2_eigenvalues),
            "K1_spd": self.K1_spd,
            "K2_spd": self.K2_spd,
            "K2_minus_K1_min_eig": self.K2_minus_K1_min_eig,
            "stated_margin": self.stated_margin,
            "sigma": self.sigma,
            "Gamma": self.Gamma,
            "headings": self.headings,
            "nominal_max_real": self.nominal_max_real,
            "agents": [a.to_dict() for a in self.agents],
            **_findings_dict(self),
        }


@dataclass(frozen=True)
class AgentExcitation:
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

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {"id": self.id, "n_neurons": self.n_neurons, "lambda_min": self.lambda_min,
                "lambda_max": self.lambda_max, "resolvable": self.resolvable}


@dataclass(frozen=True)
class PartialPEReport:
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
    """

    source: str
    window: tuple[float, float]
    period: float
    threshold: float
    agents: tuple[AgentExcitation, ...]
    observer_decay_rate: float | None = None
    warnings: tuple[Finding, ...] = ()

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "source": self.source,
            "window": list(self.window),
            "period": self.period,
            "threshold": self.threshold,
            "agents": [a.to_dict() for a in self.agents],
            "observer_decay_rate": self.observer_decay_rate,
            "warnings": [w.to_dict() for w in self.warnings],
        }


@dataclass(frozen=True)
class CheckReport:
    """Everything ``formlearn check`` reports about one scenario.

    Attributes
    ----------
    scenario : str
        Scenario name.
    n_agents : int
    tolerance : float
        Relative tolerance of the eigenvalue tests.
    assumption1, assumption2, theorem1, theorem2
        The parts.
    partial_pe : PartialPEReport or None
        Only with a results file.
    elapsed_s : float
        Wall time of the check.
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

    def _parts(self):
        return (self.assumption1, self.assumption2, self.theorem1, self.theorem2)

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

    def to_dict(self) -> dict:
        """The report as JSON-ready data (complex numbers as ``[re, im]``)."""
        return {
            "ok": self.ok,
            "scenario": self.scenario,
            "n_agents": self.n_agents,
            "tolerance": self.tolerance,
            "failures": [f.to_dict() for f in self.failures],
            "warnings": [w.to_dict() for w in self.warnings],
            "assumption1": self.assumption1.to_dict(),
            "assumption2": self.assumption2.to_dict(),
            "theorem1": self.theorem1.to_dict(),
            "theorem2": self.theorem2.to_dict(),
            "partial_pe": None if self.partial_pe is None else self.partial_pe.to_dict(),
            "elapsed_s": self.elapsed_s,
        }

    def format_text(self) -> str:
        """Human-readable report (what ``formlearn check`` prints)."""
        a1, a2, t1, t2 = self._parts()
        tag = lambda p: "PASS" if p.ok else "FAIL"  # noqa: E731
        L = [f"formlearn check: scenario {self.scenario!r}, {self.n_agents} agents "
             f"(relative tolerance {self.tolerance:g})", ""]
        L.append(f"[{tag(a1)}] Assumption 1  leader neutrally stable")
        L.append(f"       eig(A0) = {_fmt_groups(a1.eigenvalues)}")
        L.append(f"       max |Re| = {a1.max_abs_real:.3g} (tolerance {a1.tolerance:.3g}); "
                 f"semisimple: {'yes' if a1.semisimple else 'no'}")
        L.append(f"[{tag(a2)}] Assumption 2  directed spanning tree rooted at the leader")
        L.append(f"       eig(H) = {_fmt_groups(a2.H_eigenvalues)}; min Re = {a2.H_min_real:.6g}")
        if a2.unreachable:
            L.append(f"       unreachable from the leader: agents {list(a2.unreachable)}")
        L.append(f"[{tag(t1)}] Theorem 1     observer error Jacobian at the origin "
                 f"({t1.n_states} states, beta1 = {t1.beta1:g}, beta2 = {t1.beta2:g})")
        L.append(f"       chi~ block I(x)A0 - b1 H(x)I6 : max Re = {t1.observer_max_real:.10g} "
                 f"(closed form {t1.closed_form_observer_max_real:.10g})")
        L.append(f"       A~ block  -b2 H(x)I36         : max Re = {t1.estimator_max_real:.10g} "
                 f"(closed form {t1.closed_form_estimator_max_real:.10g})")
        L.append(f"       whole Jacobian: max Re = {t1.whole_max_real:.10g}; decay rate "
                 f"{t1.decay_rate:.10g} 1/s")
        L.append(f"       Jacobian vs closed form: eigenvalues {t1.closed_form_discrepancy:.2g}, "
                 f"entries {t1.structure_residual:.2g}")
        L.append(f"[{tag(t2)}] Theorem 2     gain conditions")
        L.append(f"       eig(K1) = {_fmt_reals(t2.K1_eigenvalues)}, eig(K2) = "
                 f"{_fmt_reals(t2.K2_eigenvalues)}; lambda_min(K2 - K1) = "
                 f"{t2.K2_minus_K1_min_eig:.6g} (proof: > 0)")
        L.append(f"       lambda_min(K2) - 2 lambda_max(K1) = {t2.stated_margin:.6g} "
                 f"(printed condition: > 0; warning only)")
        L.append(f"       sigma = {t2.sigma:g}, Gamma = {t2.Gamma:g}")
        for a in t2.agents:
            rho = "n/a" if a.rho is None else f"{a.rho:.4g}"
            L.append(f"       agent {a.id}: eig(M) = {_fmt_reals(a.M_eigenvalues)}, rho = {rho}, "
                     f"nominal (18) slowest eigenvalue {_fmt_c(a.nominal_slowest)} "
                     f"over {t2.headings} headings")
        if self.partial_pe is not None:
            pe = self.partial_pe
            L.append(f"[INFO] Partial PE    {pe.source}: window [{pe.window[0]:.6g}, "
                     f"{pe.window[1]:.6g}] s, neurons with max activation >= {pe.threshold:g}")
            for a in pe.agents:
                flag = "" if a.resolvable else " (below round-off: numerically zero)"
                L.append(f"       agent {a.id}: {a.n_neurons} neurons, lambda_min = "
                         f"{a.lambda_min:.3e}, lambda_max = {a.lambda_max:.3e}{flag}")
            if pe.observer_decay_rate is not None:
                L.append(f"       observer error of the run decays at {pe.observer_decay_rate:.4g} 1/s "
                         f"(Theorem 1: {t1.decay_rate:.4g})")
        if self.failures:
            L.append("")
            L.append("Failed conditions:")
            L += [f"  - {f.condition}: {f.message}" for f in self.failures]
        if self.warnings:
            L.append("")
            L.append("Warnings:")
            L += [f"  - {w.condition}: {w.message}" for w in self.warnings]
        L.append("")
        n = len(self.failures)
        L.append("Result: every condition holds." if self.ok
                 else f"Result: {n} condition{'s' if n != 1 else ''} failed.")
        L.append(f"(checked in {self.elapsed_s:.2f} s)")
        return "\n".join(L)


# ----------------------------------------------------------------------------- helpers


def _cplx(z: complex) -> list[float]:
    z = complex(z)
    return [float(z.real), float(z.imag)]


def _findings_dict(part) -> dict:
    return {"failures": [f.to_dict() for f in part.failures],
            "warnings": [w.to_dict() for w in part.warnings]}


def _fmt_c(z: complex) -> str:
    z = complex(z)
    re = 0.0 if abs(z.real) < 1e-12 * max(1.0, abs(z)) else z.real
    im = 0.0 if abs(z.imag) < 1e-12 * max(1.0, abs(z)) else z.imag
    if im == 0.0:
        return f"{re:.6g}"
    if re == 0.0:
        return f"{im:.6g}j"
    return f"{re:.6g}{im:+.6g}j"


def _fmt_pm(z: complex) -> str:
    """A complex-conjugate pair as ``a±bj`` (a real eigenvalue as itself)."""
    z = complex(z)
    if _fmt_c(z.imag) == "0" or z.imag == 0:
        return _fmt_c(z.real)
    re = _fmt_c(z.real)
    return f"{'' if re == '0' else re}±{_fmt_c(abs(z.imag))}j"


def _fmt_groups(groups: Sequence[EigenGroup], limit: int = 8) -> str:
    items = [f"{_fmt_c(g.value)}" + (f" (x{g.multiplicity})" if g.multiplicity > 1 else "")
             for g in groups[:limit]]
    if len(groups) > limit:
        items.append(f"... ({len(groups) - limit} more)")
    return ", ".join(items)


def _fmt_reals(vals: Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in vals) + "]"


def _scale(M: np.ndarray) -> float:
    return max(1.0, float(np.linalg.norm(M, 2))) if M.size else 1.0


def block_eigvals(M: np.ndarray) -> np.ndarray:
    """Eigenvalues of a square matrix through its block-triangular (Frobenius) form.

    The strongly connected components of the sparsity pattern of ``M`` (entry ``M[i, j] != 0``
    is an edge j → i) order it into block-triangular form, whose eigenvalues are the union of
    those of the diagonal blocks. This is exact, and it keeps Jordan chains that run *between*
    blocks (as in H⊗I for a tree digraph) from degrading the accuracy to (ε‖M‖)^{1/k}.

    Parameters
    ----------
    M : (n, n) array

    Returns
    -------
    (n,) complex array
        Eigenvalues, ordered by block.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    M = np.asarray(M, float)
    n = M.shape[0]
    if n == 0:
        return np.zeros(0, complex)
    n_comp, labels = connected_components(csr_matrix(M != 0), directed=True, connection="strong")
    out = []
    for c in range(n_comp):
        idx = np.flatnonzero(labels == c)
        out.append(np.linalg.eigvals(M[np.ix_(idx, idx)]).astype(complex))
    return np.concatenate(out)


def group_eigenvalues(eigs: Iterable[complex], radius: float) -> tuple[EigenGroup, ...]:
    """Cluster eigenvalues closer than ``radius`` (single linkage) into their means.

    Parameters
    ----------
    eigs : iterable of complex
    radius : float
        Absolute clustering radius.

    Returns
    -------
    tuple of EigenGroup
        Sorted by decreasing real part, then increasing imaginary part.
    """
    ev = np.asarray(list(eigs), complex)
    n = ev.size
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    if n:
        d = np.abs(ev[:, None] - ev[None, :])
        for i, j in zip(*np.nonzero(np.triu(d <= radius, 1))):
            parent[find(i)] = find(j)
    clusters: dict[int, list[int]] = {}
    for i in range(n):
        clusters.setdefault(find(i), []).append(i)
    groups = [EigenGroup(complex(ev[idx].mean()), len(idx)) for idx in clusters.values()]
    return tuple(sorted(groups, key=lambda g: (-round(g.value.real, 12), round(g.value.imag, 12))))


def match_eigenvalues(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance between two eigenvalue multisets under the optimal one-to-one matching.

    Parameters
    ----------
    a, b : complex arrays of equal length

    Returns
    -------
    float
        ``inf`` if the lengths differ.
    """
    from scipy.optimize import linear_sum_assignment

    a, b = np.asarray(a, complex), np.asarray(b, complex)
    if a.size != b.size:
        return math.inf
    if a.size == 0:
        return 0.0
    d = np.abs(a[:, None] - b[None, :])
    r, c = linear_sum_assignment(d)
    return float(d[r, c].max())


def _sym_eig(K: np.ndarray) -> tuple[np.ndarray, float]:
    """Eigenvalues of the symmetric part (ascending) and the asymmetry max|K − Kᵀ|."""
    K = np.asarray(K, float)
    return np.linalg.eigvalsh(0.5 * (K + K.T)), float(np.abs(K - K.T).max())


def _is_spd(K: np.ndarray) -> tuple[bool, np.ndarray, float]:
    K = np.asarray(K, float)
    if not np.all(np.isfinite(K)):
        return False, np.full(K.shape[0], np.nan), math.inf
    lam, asym = _sym_eig(K)
    symmetric = asym <= 1e-12 * max(1.0, float(np.abs(K).max()))
    return bool(symmetric and lam.min() > 0), lam, asym


def _graph(sc: Scenario) -> Digraph:
    n = sc.n_agents
    for k, e in enumerate(sc.edges):
        if len(e) != 3:
            raise ScenarioError(f"graph.edges[{k}]", "must be (from, to, weight)")
        j, i, _ = e
        if not (0 <= int(j) <= n) or not (1 <= int(i) <= n) or int(i) == int(j):
            raise ScenarioError(f"graph.edges[{k}]",
                                f"edge {j}->{i} names a node outside leader 0 / agents 1..{n}")
    return Digraph(n, sc.edges)


def _A0(sc: Scenario) -> np.ndarray:
    A0 = np.asarray(sc.leader.A0, float)
    if A0.shape != (6, 6) or not np.all(np.isfinite(A0)):
        raise ScenarioError("leader.A0", "must be a finite 6x6 matrix")
    return A0


# ----------------------------------------------------------------------------- CasADi graphs


def observer_network_function(scenario: Scenario, name: str = "observer_network") -> ca.Function:
    """The DA observers (3)(4) of all agents over the digraph, the leader state as input.

    Built from the per-agent :func:`~formlearn_sym.upper.observer.observer_function` and the
    messages of Remark 5, exactly as :func:`~formlearn_sym.network.build_network` wires them.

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
    graph = _graph(sc)
    A0 = _A0(sc)
    obs = observer_function(sc.gains.beta1, sc.gains.beta2)
    chi_hat = ca.SX.sym("chi_hat", 6 * N)
    A_hat = ca.SX.sym("A_hat", 36 * N)
    chi0 = ca.SX.sym("chi0", 6)
    msgs = [leader_message(A0, chi0)]
    for k in range(N):
        msgs.append(ca.vertcat(chi_hat[6 * k:6 * k + 6], A_hat[36 * k:36 * k + 36], ca.SX.zeros(6)))
    chi_dots, A_dots = [], []
    for i in range(1, N + 1):
        nbr = ca.SX.zeros(MESSAGE_SIZE)
        for j, a_ij in graph.neighbours(i):
            nbr += a_ij * msgs[j]
        out = obs(chi_hat=chi_hat[6 * (i - 1):6 * i],
                  A_hat=ca.reshape(A_hat[36 * (i - 1):36 * i], 6, 6),
                  nbr_sum=nbr, deg=graph.in_degree(i))
        chi_dots.append(out["chi_hat_dot"])
        A_dots.append(ca.vec(out["A_hat_dot"]))
    return ca.Function(
        name, [chi_hat, A_hat, chi0],
        [ca.vertcat(*chi_dots), ca.vertcat(*A_dots), ca.mtimes(ca.DM(A0), chi0)],
        ["chi_hat", "A_hat", "chi0"], ["chi_hat_dot", "A_hat_dot", "chi0_dot"],
    )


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
    A0 = _A0(scenario)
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


def tracking_error_function(name: str = "tracking_error_dynamics") -> ca.Function:
    """Nominal tracking-error dynamics (18) with W̃ = 0 and ε = 0.

        ż1 = −K1 z1 + J(ψ) z2,    ż2 = M⁻¹(−Jᵀ(ψ) z1 − K2 z2),    ψ = ψ_d + z1[2]

    Returns
    -------
    casadi.Function
        Inputs ``z1`` (3), ``z2`` (3), ``psi_d`` (reference heading), ``M``, ``K1``, ``K2``
        (3×3); outputs ``z1_dot``, ``z2_dot``.
    """
    z1 = ca.SX.sym("z1", 3)
    z2 = ca.SX.sym("z2", 3)
    psi_d = ca.SX.sym("psi_d")
    M = ca.SX.sym("M", 3, 3)
    K1 = ca.SX.sym("K1", 3, 3)
    K2 = ca.SX.sym("K2", 3, 3)
    J = rotation(psi_d + z1[2])
    z1_dot = -ca.mtimes(K1, z1) + ca.mtimes(J, z2)
    z2_dot = ca.solve(M, -ca.mtimes(J.T, z1) - ca.mtimes(K2, z2))
    return ca.Function(name, [z1, z2, psi_d, M, K1, K2], [z1_dot, z2_dot],
                       ["z1", "z2", "psi_d", "M", "K1", "K2"], ["z1_dot", "z2_dot"])


def tracking_error_jacobian_function(name: str = "tracking_error_jacobian") -> ca.Function:
    """``casadi.jacobian`` of :func:`tracking_error_function` in z = [z1; z2] at z = 0.

    Returns
    -------
    casadi.Function
        Inputs ``psi_d``, ``M``, ``K1``, ``K2``; output ``J`` (6×6).
    """
    f = tracking_error_function()
    z1, z2, psi_d, M, K1, K2 = f.sx_in()
    z = ca.vertcat(z1, z2)
    J = ca.jacobian(ca.vertcat(*f(z1, z2, psi_d, M, K1, K2)), z)
    J0 = ca.substitute(J, z, ca.SX.zeros(6))
    return ca.Function(name, [psi_d, M, K1, K2], [J0], ["psi_d", "M", "K1", "K2"], ["J"])


# ----------------------------------------------------------------------------- the checks


def check_assumption1(scenario: Scenario, tol: float = DEFAULT_TOL) -> Assumption1Report:
    """Assumption 1: all eigenvalues of A0 on the imaginary axis and semisimple.

    Parameters
    ----------
    scenario : Scenario
    tol : float
        Relative tolerance; the imaginary-axis test is |Re λ| ≤ ``tol``·max(1, ‖A0‖₂).

    Returns
    -------
    Assumption1Report
    """
    A0 = _A0(scenario)
    s = _scale(A0)
    axis_tol = tol * s
    groups = group_eigenvalues(block_eigvals(A0), 1e-6 * s)
    geo, index = [], []
    for g in groups:
        N0 = A0 - g.value * np.eye(6)
        P = np.eye(6, dtype=complex)
        ranks = []
        for k in range(1, g.multiplicity + 1):
            P = P @ N0
            sv = np.linalg.svd(P, compute_uv=False)
            ranks.append(int(np.sum(sv > 1e-7 * s ** k)))
        geo.append(6 - ranks[0])
        # index of the eigenvalue = size of its largest Jordan block
        index.append(next((k + 1 for k, r in enumerate(ranks) if r <= 6 - g.multiplicity),
                          g.multiplicity))
    fails = []
    max_abs_real = max(abs(g.value.real) for g in groups)
    for g, gm, idx in zip(groups, geo, index):
        if g.value.imag < 0 and any(abs(h.value - g.value.conjugate()) <= 1e-6 * s for h in groups):
            continue  # reported with its conjugate
        lam = _fmt_pm(g.value)
        if g.value.real > axis_tol:
            fails.append(Finding(
                "assumption1.imaginary_axis",
                f"leader.A0 has eigenvalue{'s' if g.value.imag else ''} {lam} with positive real part {g.value.real:.6g} "
                f"(> tolerance {axis_tol:.3g}): the leader's trajectory grows without bound; "
                "Assumption 1 needs every eigenvalue on the imaginary axis"))
        elif g.value.real < -axis_tol:
            fails.append(Finding(
                "assumption1.imaginary_axis",
                f"leader.A0 has eigenvalue{'s' if g.value.imag else ''} {lam} with negative real part {g.value.real:.6g} "
                f"(< -tolerance {axis_tol:.3g}): the leader decays to rest, its orbit is not "
                "recurrent; Assumption 1 needs every eigenvalue on the imaginary axis"))
        if gm < g.multiplicity:
            fails.append(Finding(
                "assumption1.semisimple",
                f"leader.A0 eigenvalue{'s' if g.value.imag else ''} {lam} {'have' if g.value.imag else 'has'} algebraic multiplicity {g.multiplicity} but "
                f"geometric multiplicity {gm} (a Jordan block of size {idx}): chi0 grows like "
                f"t^{idx - 1}; A0 is not neutrally stable"))
    return Assumption1Report(
        eigenvalues=groups, geometric_multiplicities=tuple(geo), max_abs_real=max_abs_real,
        tolerance=axis_tol, semisimple=all(gm == g.multiplicity for g, gm in zip(groups, geo)),
        failures=tuple(fails),
    )


def check_assumption2(scenario: Scenario, tol: float = DEFAULT_TOL) -> Assumption2Report:
    """Assumption 2: a directed spanning tree rooted at the leader.

    Parameters
    ----------
    scenario : Scenario
    tol : float
        Relative tolerance of the test min Re λ(H) > 0.

    Returns
    -------
    Assumption2Report
        On failure the message names the unreachable agents and those that hear nobody.
    """
    graph = _graph(scenario)
    H = graph.H
    unreachable = tuple(graph.unreachable())
    deaf = tuple(i for i in range(1, graph.n + 1) if graph.in_degree(i) <= 0)
    lamH = block_eigvals(H)
    s = _scale(H)
    groups = group_eigenvalues(lamH, 1e-6 * s)
    min_re = float(lamH.real.min()) if lamH.size else math.inf
    fails = []
    if unreachable:
        why = ""
        if deaf:
            who = ", ".join(f"agent {i}" for i in deaf)
            why = f" ({who} hear{'s' if len(deaf) == 1 else ''} nobody)"
        fails.append(Finding(
            "assumption2.spanning_tree",
            f"no directed spanning tree rooted at the leader: agents {list(unreachable)} cannot "
            f"be reached from node 0{why}; their observers never learn chi0 and A0, and H is "
            f"singular (min Re eig(H) = {min_re:.3g})"))
    elif not min_re > tol * s:
        fails.append(Finding(
            "assumption2.H_nonsingular",
            f"every agent is reachable but H has an eigenvalue with real part {min_re:.3g} <= 0 "
            "(non-positive edge weights?)"))
    return Assumption2Report(unreachable=unreachable, no_in_neighbours=deaf, H_eigenvalues=groups,
                             H_min_real=min_re, failures=tuple(fails))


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
    A0 = _A0(sc)
    H = _graph(sc).H
    jac = observer_error_jacobian_function(sc)
    out = jac(chi_tilde=np.zeros(6 * N), A_tilde=np.zeros(36 * N), chi0=np.asarray(sc.leader.chi0, float))
    J, Jcc, JcA, JAc, JAA = (np.asarray(ca.DM(out[k]).full()) for k in
                             ("J", "J_chi_chi", "J_chi_A", "J_A_chi", "J_A_A"))
    ev_c, ev_A, ev_J = block_eigvals(Jcc), block_eigvals(JAA), block_eigvals(J)

    # closed form: λ_a(A0) − β1 λ_h(H) for the χ̃ block, −β2 λ_h(H) (×36) for the Ã block
    lamA0, lamH = block_eigvals(A0), block_eigvals(H)
    cf_c = (lamA0[None, :] - b1 * lamH[:, None]).ravel()
    cf_A = np.repeat(-b2 * lamH, 36)
    disc = max(match_eigenvalues(ev_c, cf_c), match_eigenvalues(ev_A, cf_A),
               match_eigenvalues(ev_J, np.concatenate([cf_c, cf_A])))
    resid = max(
        float(np.abs(Jcc - (np.kron(np.eye(N), A0) - b1 * np.kron(H, np.eye(6)))).max()),
        float(np.abs(JAA + b2 * np.kron(H, np.eye(36))).max()),
        float(np.abs(JAc).max()),
    )
    s = _scale(J)
    omax, emax, wmax = (float(e.real.max()) for e in (ev_c, ev_A, ev_J))
    cf_omax = float(lamA0.real.max() - b1 * lamH.real.min())
    cf_emax = float(-b2 * lamH.real.min())

    fails, warns = [], []
    for key, val, eq in (("beta1", b1, "(3)"), ("beta2", b2, "(4)")):
        if not val > 0:
            fails.append(Finding(
                f"theorem1.{key}",
                f"gains.{key} = {val:g}: Theorem 1 needs {key} > 0 (observer gain of eq. {eq[1:-1]})"))
    if not omax < -tol * s:
        fails.append(Finding(
            "theorem1.observer_block",
            f"the chi~ block I_N(x)A0 - beta1 H(x)I6 is not Hurwitz: largest real part "
            f"{omax:.6g} (= max Re eig(A0) {lamA0.real.max():.3g} - beta1 {b1:g} x min Re eig(H) "
            f"{lamH.real.min():.3g}); the state estimates chi_hat do not converge to chi0"))
    if not emax < -tol * s:
        fails.append(Finding(
            "theorem1.estimator_block",
            f"the A~ block -beta2 H(x)I36 is not Hurwitz: largest real part {emax:.6g} "
            f"(= -beta2 {b2:g} x min Re eig(H) {lamH.real.min():.3g}); the estimates A_hat "
            "do not converge to A0"))
    # consistency with eqs. (5)(6): the entries must be the closed form (else the implemented
    # observer is not the paper's: a failure); the eigenvalues agree to round-off unless a
    # strongly connected block of H is itself defective (ill-conditioned: a warning)
    cf_tol = 1e3 * _EPS * s * max(1.0, abs(b1), abs(b2))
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
        decay_rate=-wmax, closed_form_observer_max_real=cf_omax,
        closed_form_estimator_max_real=cf_emax, closed_form_discrepancy=disc,
        structure_residual=resid, observer_eigenvalues=group_eigenvalues(ev_c, rad),
        estimator_eigenvalues=group_eigenvalues(ev_A, rad), n_states=J.shape[0],
        failures=tuple(fails), warnings=tuple(warns),
    )


def check_theorem2(scenario: Scenario, tol: float = DEFAULT_TOL,
                   headings: int = DEFAULT_HEADINGS) -> Theorem2Report:
    """Theorem 2 gain conditions and the nominal tracking-error Jacobian.

    Conditions (failures): K1, K2, every M_i symmetric positive definite; σ > 0, Γ > 0;
    K2 − K1 positive definite (the proof's K2 = K1 + K22, K22 ≻ 0); the Jacobian of (18)
    with W̃ = 0 Hurwitz at ``headings`` reference headings in [0, 2π).
    Warning: the printed λ(K2) > 2 λ(K1), read as λ_min(K2) > 2 λ_max(K1).

    Parameters
    ----------
    scenario : Scenario
    tol : float
        Relative tolerance of the Hurwitz test.
    headings : int
        Number of sampled reference headings.

    Returns
    -------
    Theorem2Report
    """
    g = scenario.gains
    K1 = np.asarray(g.K1, float)
    K2 = np.asarray(g.K2, float)
    k1_ok, lam1, asym1 = _is_spd(K1)
    k2_ok, lam2, asym2 = _is_spd(K2)
    lam21 = (_sym_eig(K2 - K1)[0] if np.all(np.isfinite(K2 - K1))
             else np.full(3, np.nan))
    stated = float(lam2.min() - 2.0 * lam1.max())
    fails, warns = [], []
    for key, ok_, lam, asym in (("K1", k1_ok, lam1, asym1), ("K2", k2_ok, lam2, asym2)):
        if not ok_:
            Kk = np.asarray(getattr(g, key), float)
            if not np.all(np.isfinite(Kk)):
                what = "not finite"
            elif asym > 1e-12 * max(1.0, float(np.abs(Kk).max())):
                what = f"not symmetric (max |K - K^T| = {asym:.3g})"
            else:
                what = "not positive definite"
            fails.append(Finding(
                f"theorem2.{key}",
                f"gains.{key} is {what}; eigenvalues of its symmetric part "
                f"{_fmt_reals(lam)}; Theorem 2 needs {key} symmetric positive definite"))
    if not lam21.min() > 0:
        fails.append(Finding(
            "theorem2.K2_minus_K1",
            f"K2 - K1 is not positive definite (lambda_min = {lam21.min():.6g}): the proofs of "
            "Theorems 2 and 5 split K2 = K1 + K22 with K22 positive definite"))
    if not stated > 0:
        warns.append(Finding(
            "theorem2.printed_condition",
            f"the condition as printed, lambda(K2) > 2 lambda(K1) read as lambda_min(K2) > "
            f"2 lambda_max(K1), fails: {lam2.min():.6g} <= 2 x {lam1.max():.6g} = "
            f"{2 * lam1.max():.6g} (margin {stated:.6g}). The proof only uses K2 - K1 > 0 "
            f"(lambda_min = {lam21.min():.6g}); the paper's own simulation gains "
            "(K1 = 30 I, K2 = 50 I) violate the printed condition too"))
    for key in ("sigma", "Gamma"):
        val = float(getattr(g, key))
        if not (math.isfinite(val) and val > 0):
            fails.append(Finding(f"theorem2.{key}",
                                 f"gains.{key} = {val:g}: Theorem 2 needs {key} > 0"))

    jac = tracking_error_jacobian_function().map(headings)
    psis = np.linspace(0.0, 2.0 * np.pi, headings, endpoint=False)
    agents, unstable = [], []
    for a in scenario.agents:
        M = a.hydro.mass_matrix()
        m_ok, lamM, _ = _is_spd(M)
        rho = (float(min(2 * lam1.min(), 2 * lam1.min() / lamM.max()))
               if (k1_ok and m_ok) else None)
        if not m_ok:
            fails.append(Finding(
                f"theorem2.M[{a.id}]",
                f"agent {a.id}: mass matrix M is not symmetric positive definite "
                f"(eigenvalues {_fmt_reals(lamM)})"))
        finite = bool(np.all(np.isfinite(K1)) and np.all(np.isfinite(K2)) and np.all(np.isfinite(M)))
        if finite and abs(np.linalg.det(M)) > 0:
            Js = np.asarray(jac(psi_d=psis[None, :], M=np.tile(M, headings),
                                K1=np.tile(K1, headings), K2=np.tile(K2, headings))["J"])
            best, slowest = -math.inf, 0j
            for h in range(headings):
                Jh = Js[:, 6 * h:6 * h + 6]
                ev = np.linalg.eigvals(Jh)
                i = int(np.argmax(ev.real))
                if ev[i].real > best:
                    best, slowest = float(ev[i].real), complex(ev[i])
                    s = _scale(Jh)
        else:
            best, slowest, s = math.inf, complex(math.inf), 1.0
        if not best < -tol * s:
            unstable.append(f"agent {a.id} {_fmt_c(slowest)}")
        agents.append(AgentGainReport(
            id=a.id, M_eigenvalues=tuple(float(x) for x in lamM), M_spd=m_ok, rho=rho,
            nominal_max_real=best, nominal_slowest=slowest))
    if unstable:
        fails.append(Finding(
            "theorem2.nominal",
            "the nominal tracking-error dynamics (18) (W~ = 0) are not Hurwitz at z = 0; "
            f"largest-real-part eigenvalue over {headings} headings: " + ", ".join(unstable)))
    return Theorem2Report(
        K1_eigenvalues=tuple(float(x) for x in lam1), K2_eigenvalues=tuple(float(x) for x in lam2),
        K1_spd=k1_ok, K2_spd=k2_ok, K2_minus_K1_min_eig=float(lam21.min()), stated_margin=stated,
        sigma=float(g.sigma), Gamma=float(g.Gamma), headings=headings, agents=tuple(agents),
        failures=tuple(fails), warnings=tuple(warns),
    )


# ----------------------------------------------------------------------------- runs (partial PE)


def load_results(path: str | Path, scenario: Scenario | None = None,
                 phase: str | None = None) -> dict[str, np.ndarray]:
    """Read the arrays of one phase of a ``results.npz`` written by ``formlearn run``.

    Two layouts are accepted: flat keys (``time``, ``nu``, optionally ``chi_hat``, ``chi0``,
    ``eta``), or one group per phase, ``<phase>/time``, ``<phase>/nu``, ... as written by
    :mod:`formlearn_sym.pipeline` (phases ``learning``, ``experience``, ``experience_zero``).

    Parameters
    ----------
    path : str or Path
    scenario : Scenario, optional
        If given, the agent count must match.
    phase : str, optional
        Phase group to read; default ``learning`` if present, else the first group (ignored for
        the flat layout).

    Returns
    -------
    dict of str to ndarray
        Keys without the phase prefix, plus ``phase`` (0-d str array, "" for the flat layout).

    Raises
    ------
    ResultsFileError
        Missing or unreadable file, unknown phase, missing arrays, inconsistent shapes.
    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as data:
            raw = {k: np.asarray(data[k]) for k in data.files}
    except FileNotFoundError:
        raise ResultsFileError(f"results file {str(p)!r} does not exist") from None
    except Exception as exc:  # zipfile / pickle / format errors
        raise ResultsFileError(f"cannot read results file {str(p)!r}: {exc}") from None
    groups = sorted({k.split("/", 1)[0] for k in raw if "/" in k})
    if "time" in raw or not groups:
        if phase not in (None, ""):
            raise ResultsFileError(f"{p}: has no phase groups, cannot select phase {phase!r}")
        arrays, name = raw, ""
    else:
        name = phase or ("learning" if "learning" in groups else groups[0])
        if name not in groups:
            raise ResultsFileError(f"{p}: no phase {name!r} (has {', '.join(groups)})")
        arrays = {k.split("/", 1)[1]: v for k, v in raw.items() if k.startswith(name + "/")}
    where = f"{p}" + (f" [{name}]" if name else "")
    for key in ("time", "nu"):
        if key not in arrays:
            raise ResultsFileError(f"{where}: array {key!r} is missing (has {sorted(arrays)})")
    t, nu = arrays["time"], arrays["nu"]
    if t.ndim != 1 or t.size < 2 or nu.ndim != 3 or nu.shape[0] != t.size or nu.shape[2] != 3:
        raise ResultsFileError(
            f"{where}: expected time (n,) and nu (n, N, 3), got {t.shape} and {nu.shape}")
    if not np.all(np.diff(t) > 0):
        raise ResultsFileError(f"{where}: time must be strictly increasing")
    if scenario is not None and nu.shape[1] != scenario.n_agents:
        raise ResultsFileError(
            f"{where}: nu has {nu.shape[1]} agents, the scenario {scenario.n_agents}")
    if "chi_hat" in arrays and "chi0" in arrays:
        ch, c0 = arrays["chi_hat"], arrays["chi0"]
        if ch.shape != (t.size, nu.shape[1], 6) or c0.shape != (t.size, 6):
            raise ResultsFileError(f"{where}: expected chi_hat (n, N, 6) and chi0 (n, 6), got "
                                   f"{ch.shape} and {c0.shape}")
    out = dict(arrays)
    out["phase"] = np.array(name)
    return out


def observer_decay_rate(time: np.ndarray, chi_hat: np.ndarray, chi0: np.ndarray,
                        upper: float = 1e-2, lower: float = 1e-8) -> float | None:
    """Exponential decay rate of the observer error of a run, fitted on log max_i |χ̃_i|.

    The fit (least squares on log |χ̃| against t) uses the samples after the error has fallen
    below ``upper`` × its maximum and before it reaches ``lower`` × max(1, max|χ0|) (where the
    integrator tolerance and the cancellation in χ̂ − χ0 take over).

    Parameters
    ----------
    time : (n,) array
    chi_hat : (n, N, 6) array
    chi0 : (n, 6) array
    upper, lower : float
        Relative bounds of the fitted window.

    Returns
    -------
    float or None
        The rate r of |χ̃| ∝ e^{−r t} (positive when decaying); ``None`` with fewer than 5
        samples in the window.
    """
    t = np.asarray(time, float)
    err = np.linalg.norm(np.asarray(chi_hat, float) - np.asarray(chi0, float)[:, None, :], axis=2).max(axis=1)
    peak = int(np.argmax(err))
    hi = upper * err[peak]
    lo = lower * max(1.0, float(np.abs(chi0).max()))
    after = np.arange(t.size) >= peak
    first = np.flatnonzero(after & (err <= hi))
    if first.size == 0:
        return None
    below = np.flatnonzero(after & (err <= lo))
    stop = below[0] if below.size else t.size
    sel = np.arange(first[0], stop)
    sel = sel[err[sel] > 0]
    if sel.size < 5:
        return None
    slope = np.polyfit(t[sel], np.log(err[sel]), 1)[0]
    return float(-slope)


def partial_pe(scenario: Scenario, time: np.ndarray, nu: np.ndarray,
               threshold: float = DEFAULT_PE_THRESHOLD, source: str = "<arrays>",
               chi_hat: np.ndarray | None = None, chi0: np.ndarray | None = None) -> PartialPEReport:
    """Partial PE level of each agent over the last leader period of an orbit.

    For agent i, ζ is the set of neurons whose largest activation s_j(ν_i(t)) over the window
    [t_end − T, t_end] is at least ``threshold``; the level is the smallest eigenvalue of
    Φ = ∫ S_ζ(ν_i) S_ζ(ν_i)ᵀ dt (trapezoidal rule on the samples).

    Parameters
    ----------
    scenario : Scenario
    time : (n,) array
    nu : (n, N, 3) array
        Body velocities = the NN input Z_i.
    threshold : float
        Activation threshold of "near the orbit".
    source : str
        Name of the orbit's origin, for the report.
    chi_hat, chi0 : arrays, optional
        If given, the observer error decay rate of the run is fitted too.

    Returns
    -------
    PartialPEReport
    """
    t = np.asarray(time, float)
    nu = np.asarray(nu, float)
    T = float(scenario.leader.period)
    warns = []
    t1 = float(t[-1])
    t0 = t1 - T
    if t0 < t[0] - 1e-9 * max(1.0, abs(t1)):
        warns.append(Finding("partial_pe.window",
                             f"the orbit covers {t1 - t[0]:.6g} s, less than one leader period "
                             f"{T:.6g} s: the integral uses all of it"))
        t0 = float(t[0])
    sel = t >= t0 - 1e-12 * max(1.0, abs(t1))
    ts = t[sel]
    w = np.zeros(ts.size)
    if ts.size > 1:
        dt = np.diff(ts)
        w[:-1] += dt / 2
        w[1:] += dt / 2
    rbf = rbf_function(scenario.lattice).map(int(ts.size))
    agents = []
    for k, a in enumerate(scenario.agents):
        Z = nu[sel, k, :]
        if not np.all(np.isfinite(Z)):
            agents.append(AgentExcitation(a.id, 0, 0.0, 0.0, False))
            warns.append(Finding(f"partial_pe.agent[{a.id}]",
                                 f"agent {a.id}: non-finite nu in the window (a diverged run?)"))
            continue
        S = np.asarray(rbf(Z.T))  # N_n × n
        near = S.max(axis=1) >= threshold
        Sz = S[near]
        if Sz.shape[0] == 0:
            agents.append(AgentExcitation(a.id, 0, 0.0, 0.0, False))
            warns.append(Finding(f"partial_pe.agent[{a.id}]",
                                 f"agent {a.id}: no neuron reaches activation {threshold:g} "
                                 "along the orbit (the orbit leaves the lattice?)"))
            continue
        Phi = (Sz * w) @ Sz.T
        lam = np.linalg.eigvalsh(Phi)
        floor = Sz.shape[0] * _EPS * lam.max()  # numpy.linalg.matrix_rank's default
        agents.append(AgentExcitation(a.id, int(Sz.shape[0]), float(lam.min()), float(lam.max()),
                                      bool(lam.min() > floor)))
    rate = None
    if chi_hat is not None and chi0 is not None:
        rate = observer_decay_rate(t, chi_hat, chi0)
    return PartialPEReport(source=source, window=(float(ts[0]), t1), period=T, threshold=threshold,
                           agents=tuple(agents), observer_decay_rate=rate, warnings=tuple(warns))


# ----------------------------------------------------------------------------- entry points


def run_check(scenario: Scenario | str, results_path: str | Path | None = None,
              tol: float = DEFAULT_TOL, headings: int = DEFAULT_HEADINGS,
              pe_threshold: float = DEFAULT_PE_THRESHOLD, phase: str | None = None) -> CheckReport:
    """Check Assumptions 1–2 and Theorems 1–2 (and partial PE given a run) for a scenario.

    Works on any :class:`~formlearn_sym.scenario.Scenario` object, including ones the loader
    would reject (e.g. built with :func:`dataclasses.replace`): a broken condition is reported
    as a failure with a message, never raised.

    Parameters
    ----------
    scenario : Scenario or str
        The scenario, or the name of a shipped preset.
    results_path : str or Path, optional
        A ``results.npz`` of ``formlearn run``; adds the partial PE levels (and the observer
        error decay rate of the run).
    tol : float
        Relative tolerance of the eigenvalue tests.
    headings : int
        Reference headings sampled for the nominal tracking-error Jacobian.
    pe_threshold : float
        Activation threshold of the neurons near the orbit.
    phase : str, optional
        Phase group of the results file (default ``learning``; see :func:`load_results`).

    Returns
    -------
    CheckReport

    Raises
    ------
    ScenarioError
        Unknown preset name, or a scenario too malformed to analyse (A0 not 6×6, edges naming
        nodes that do not exist).
    ResultsFileError
        Unreadable or inconsistent results file.
    """
    start = _time.perf_counter()
    sc = load_preset(scenario) if isinstance(scenario, str) else scenario
    a1 = check_assumption1(sc, tol)
    a2 = check_assumption2(sc, tol)
    t1 = check_theorem1(sc, tol)
    t2 = check_theorem2(sc, tol, headings)
    pe = None
    if results_path is not None:
        data = load_results(results_path, sc, phase)
        name = str(data["phase"])
        pe = partial_pe(sc, data["time"], data["nu"], pe_threshold,
                        source=str(results_path) + (f" [{name}]" if name else ""),
                        chi_hat=data.get("chi_hat"), chi0=data.get("chi0"))
        status = str(data["status"]) if "status" in data else "ok"
        if status != "ok":
            pe = dataclasses.replace(pe, warnings=pe.warnings + (Finding(
                "partial_pe.status", f"the run's status is {status!r}: the orbit is truncated "
                "and the levels describe its last period before the stop"),))
    return CheckReport(scenario=sc.name, n_agents=sc.n_agents, tolerance=tol, assumption1=a1,
                       assumption2=a2, theorem1=t1, theorem2=t2, partial_pe=pe,
                       elapsed_s=_time.perf_counter() - start)


def add_check_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the options of ``formlearn check`` to ``parser``.

    ``--preset NAME`` | ``--scenario FILE`` (default: preset ``scaled``), ``--results FILE``,
    ``--phase NAME``, ``--json``, ``--pe-threshold X``.

    Returns
    -------
    argparse.ArgumentParser
        The same parser.
    """
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--preset", metavar="NAME", default=None,
                     help="shipped preset to check (scaled, paper); default scaled")
    src.add_argument("--scenario", metavar="FILE", default=None, help="scenario TOML file to check")
    parser.add_argument("--results", metavar="FILE", default=None,
                        help="results.npz of 'formlearn run': adds partial PE levels per agent")
    parser.add_argument("--phase", metavar="NAME", default=None,
                        help="phase of the results file to use (default learning)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--pe-threshold", type=float, default=DEFAULT_PE_THRESHOLD, metavar="X",
                        help="activation threshold of the neurons near the orbit "
                             f"(default {DEFAULT_PE_THRESHOLD})")
    return parser


def check_command(args: argparse.Namespace) -> int:
    """Run ``formlearn check`` for parsed ``args``; print the report; return the exit code.

    Returns
    -------
    int
        0 every condition holds; 1 a condition fails; 2 the scenario (or results file) cannot
        be read — including scenario files the loader rejects (unreachable agents, β ≤ 0,
        gains not SPD), whose :class:`~formlearn_sym.errors.ScenarioError` message is printed.
    """
    as_json = bool(getattr(args, "json", False))
    scenario_file = getattr(args, "scenario", None)
    preset = getattr(args, "preset", None)

    def fail(exc: Exception, kind: str) -> int:
        print(f"formlearn check: error: {exc}", file=sys.stderr)
        if as_json:
            err: dict[str, Any] = {"kind": kind, "message": str(exc)}
            if isinstance(exc, ScenarioError):
                err.update(path=exc.path, rule=exc.rule)
            print(json.dumps({"ok": False, "error": err}, indent=2))
        return 2

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ScenarioWarning)
            sc = load_scenario(scenario_file) if scenario_file else load_preset(preset or "scaled")
        for w in caught:
            print(f"formlearn check: warning: {w.message}", file=sys.stderr)
        report = run_check(sc, results_path=getattr(args, "results", None),
                           pe_threshold=getattr(args, "pe_threshold", DEFAULT_PE_THRESHOLD),
                           phase=getattr(args, "phase", None))
    except ScenarioError as exc:
        return fail(exc, "scenario")
    except ResultsFileError as exc:
        return fail(exc, "results")
    if as_json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(report.format_text())
    return 0 if report.ok else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry point: ``python -m formlearn_sym.check [options]``."""
    parser = argparse.ArgumentParser(prog="formlearn check", description=__doc__.splitlines()[0])
    add_check_arguments(parser)
    return check_command(parser.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
