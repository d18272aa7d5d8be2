"""Assumption 1: the leader χ̇0 = A0 χ0 of eq. (2) is neutrally stable."""

from __future__ import annotations

import numpy as np

from ..scenario import Scenario
from .eigen import block_eigvals, group_eigenvalues, scale
from .inputs import DEFAULT_TOL, leader_matrix
from .report import Assumption1Report, EigenGroup, Finding
from .text import fmt_pm

__all__ = ["check_assumption1"]


def _multiplicities(A0: np.ndarray, g: EigenGroup, s: float) -> tuple[int, int]:
    """(geometric multiplicity, size of the largest Jordan block) of one eigenvalue group.

    Ranks of (A0 − λI)^k use the singular-value threshold 1e-7·‖A0‖^k, computed on
    (A0 − λI)/‖A0‖ so that the powers cannot overflow.
    """
    N0 = (A0 - g.value * np.eye(6)) / s
    P = np.eye(6, dtype=complex)
    ranks = []
    for _ in range(g.multiplicity):
        P = P @ N0
        ranks.append(int(np.sum(np.linalg.svd(P, compute_uv=False) > 1e-7)))
    # index of the eigenvalue = size of its largest Jordan block
    index = next((k + 1 for k, r in enumerate(ranks) if r <= 6 - g.multiplicity), g.multiplicity)
    return 6 - ranks[0], index


def _findings(groups: tuple[EigenGroup, ...], index: list[int], axis_tol: float,
              s: float) -> list[Finding]:
    fails = []
    for g, idx in zip(groups, index):
        if g.value.imag < 0 and any(abs(h.value - g.value.conjugate()) <= 1e-6 * s for h in groups):
            continue  # reported with its conjugate
        lam, plural = fmt_pm(g.value), "s" if g.value.imag else ""
        if g.value.real > axis_tol:
            fails.append(Finding(
                "assumption1.imaginary_axis",
                f"leader.A0 has eigenvalue{plural} {lam} with positive real part {g.value.real:.6g} "
                f"(> tolerance {axis_tol:.3g}): the leader's trajectory grows without bound; "
                "Assumption 1 needs every eigenvalue on the imaginary axis"))
        elif g.value.real < -axis_tol:
            fails.append(Finding(
                "assumption1.imaginary_axis",
                f"leader.A0 has eigenvalue{plural} {lam} with negative real part {g.value.real:.6g} "
                f"(< -tolerance {axis_tol:.3g}): the leader decays to rest, its orbit is not "
                "recurrent; Assumption 1 needs every eigenvalue on the imaginary axis"))
        gm = g.geometric_multiplicity
        if gm < g.multiplicity:
            fails.append(Finding(
                "assumption1.semisimple",
                f"leader.A0 eigenvalue{plural} {lam} {'have' if g.value.imag else 'has'} algebraic "
                f"multiplicity {g.multiplicity} but geometric multiplicity {gm} (a Jordan block of "
                f"size {idx}): chi0 grows like t^{idx - 1}; A0 is not neutrally stable"))
    return fails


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
    A0 = leader_matrix(scenario)
    s = scale(A0)
    axis_tol = tol * s
    groups, index = [], []
    for g in group_eigenvalues(block_eigvals(A0), 1e-6 * s):
        gm, idx = _multiplicities(A0, g, s)
        groups.append(EigenGroup(g.value, g.multiplicity, gm))
        index.append(idx)
    groups = tuple(groups)
    return Assumption1Report(
        eigenvalues=groups, max_abs_real=max(abs(g.value.real) for g in groups),
        tolerance=axis_tol, semisimple=all(g.geometric_multiplicity == g.multiplicity for g in groups),
        failures=tuple(_findings(groups, index, axis_tol, s)),
    )
