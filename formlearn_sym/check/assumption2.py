"""Assumption 2: the digraph has a directed spanning tree rooted at the leader."""

from __future__ import annotations

import math

from ..scenario import Scenario
from .eigen import block_eigvals, group_eigenvalues, scale
from .inputs import DEFAULT_TOL, scenario_graph
from .report import Assumption2Report, Finding

__all__ = ["check_assumption2"]


def check_assumption2(scenario: Scenario, tol: float = DEFAULT_TOL) -> Assumption2Report:
    """Assumption 2: a directed spanning tree rooted at the leader.

    Tested by reachability from node 0; the eigenvalues of H are reported as well (min Re λ(H)
    is positive iff the assumption holds, for positive weights).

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
    graph = scenario_graph(scenario)
    H = graph.H
    unreachable = tuple(graph.unreachable())
    deaf = tuple(i for i in range(1, graph.n + 1) if graph.in_degree(i) <= 0)
    lamH = block_eigvals(H)
    s = scale(H)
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
    return Assumption2Report(unreachable=unreachable, no_in_neighbours=deaf,
                             H_eigenvalues=group_eigenvalues(lamH, 1e-6 * s),
                             H_min_real=min_re, failures=tuple(fails))
