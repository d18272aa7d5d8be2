"""The parts of a scenario the checks analyse, validated just enough to analyse them.

The checks run on any :class:`~formlearn_sym.scenario.Scenario` object, including ones the
loader would reject (a broken condition is a finding, not an exception). Only a scenario too
malformed to analyse at all raises :class:`~formlearn_sym.errors.ScenarioError` here.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ScenarioError
from ..scenario import Scenario
from ..upper.graph import Digraph
from .findings import Finding

__all__ = ["DEFAULT_TOL", "MAX_A0_ENTRY", "scenario_graph", "leader_matrix", "leader_state",
           "heading_findings"]

#: Relative tolerance of every eigenvalue test (scaled by max(1, ‖matrix‖₂)).
DEFAULT_TOL = 1e-9
#: Largest |entry| of A0 the checks analyse: A0 and the Jacobians built from it are squared
#: and multiplied by gains and by χ0, which must not overflow (1e150² = 1e300 < 1.8e308).
MAX_A0_ENTRY = 1e150


def scenario_graph(sc: Scenario) -> Digraph:
    """The scenario's digraph; raises ScenarioError for edges naming absent nodes."""
    n = sc.n_agents
    for k, e in enumerate(sc.edges):
        if len(e) != 3:
            raise ScenarioError(f"graph.edges[{k}]", "must be (from, to, weight)")
        j, i, _ = e
        if not (0 <= int(j) <= n) or not (1 <= int(i) <= n) or int(i) == int(j):
            raise ScenarioError(f"graph.edges[{k}]",
                                f"edge {j}->{i} names a node outside leader 0 / agents 1..{n}")
    return Digraph(n, sc.edges)


def _bounded(value, path: str, shape: tuple[int, ...], what: str, why: str) -> np.ndarray:
    """``value`` as a finite float array of ``shape`` with entries ≤ MAX_A0_ENTRY, else ScenarioError."""
    try:
        a = np.asarray(value, float)
    except (TypeError, ValueError):
        raise ScenarioError(path, f"must be {what}") from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise ScenarioError(path, f"must be {what}")
    big = float(np.abs(a).max())
    if big > MAX_A0_ENTRY:
        raise ScenarioError(path, f"entries must be at most {MAX_A0_ENTRY:g} in magnitude "
                            f"for the check (got {big:.3g}): {why}")
    return a


def leader_matrix(sc: Scenario) -> np.ndarray:
    """A0 as a float array; raises ScenarioError unless finite, 6×6 and of bounded size."""
    return _bounded(sc.leader.A0, "leader.A0", (6, 6), "a finite 6x6 matrix",
                    "its powers and Jacobians overflow")


def leader_state(sc: Scenario) -> np.ndarray:
    """χ0(0) as a float array; raises ScenarioError unless 6 finite numbers of bounded size."""
    return _bounded(sc.leader.chi0, "leader.chi0", (6,), "6 finite numbers",
                    "the Jacobians built from it overflow")


def heading_findings(sc: Scenario) -> tuple[Finding, ...]:
    """Warnings for initial headings beyond one turn (|psi| > 2 pi rad): given in degrees?

    Headings are in radians (``agents[].eta0[2]``, ``leader.chi0[2]``); 90.0 there is 14.3
    turns, which the controller unwinds as a real yaw error of 90 rad.
    """
    out = []
    places = [(f"agents[{k}].eta0[2]", a.eta0[2]) for k, a in enumerate(sc.agents)]
    places.append(("leader.chi0[2]", sc.leader.chi0[2]))
    for path, psi in places:
        try:
            psi = float(psi)
        except (TypeError, ValueError):
            continue
        if math.isfinite(psi) and abs(psi) > 2 * math.pi:
            out.append(Finding(
                "scenario.heading",
                f"{path} = {psi:g} rad is {abs(psi) / (2 * math.pi):.3g} turns: headings are in "
                f"radians; if {psi:g} was meant in degrees, write {math.radians(psi):.6g}"))
    return tuple(out)
