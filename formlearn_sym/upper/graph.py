"""Communication digraph of the leader (node 0) and the agents (nodes 1..N).

Notation of Section II: a_ij > 0 means agent i receives from node j; the Laplacian
of the (N+1)-node graph is partitioned as L = [[Σ a_0j, −a_0·], [−Δ 1_N, H]] and H is
the part that acts on the agents.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

__all__ = ["Digraph"]


class Digraph:
    """Weighted digraph over the leader 0 and agents 1..N.

    Parameters
    ----------
    n_agents : int
        N.
    edges : iterable of (j, i, a_ij)
        Agent ``i`` (1..N) hears node ``j`` (0..N) with weight ``a_ij > 0``.
    """

    def __init__(self, n_agents: int, edges: Iterable[tuple[int, int, float]]):
        self.n = int(n_agents)
        self.edges = tuple((int(j), int(i), float(w)) for j, i, w in edges)
        adj = np.zeros((self.n + 1, self.n + 1))
        for j, i, w in self.edges:
            adj[i, j] = w
        self._adj = adj

    @property
    def adjacency(self) -> np.ndarray:
        """[a_ij] for i, j in 0..N (row 0, the leader's, is zero: it hears nobody)."""
        return self._adj.copy()

    @property
    def laplacian(self) -> np.ndarray:
        """Laplacian L = diag(Σ_j a_ij) − [a_ij] of the (N+1)-node graph."""
        return np.diag(self._adj.sum(axis=1)) - self._adj

    @property
    def leader_weights(self) -> np.ndarray:
        """Δ = diag(a_10, ..., a_N0) as a vector."""
        return self._adj[1:, 0].copy()

    @property
    def H(self) -> np.ndarray:
        """H = diag(Σ_{j=0..N} a_ij) − [a_ij]_{i,j=1..N}: the agents' block of L."""
        return self.laplacian[1:, 1:]

    def in_degree(self, i: int) -> float:
        """Σ_{j=0..N} a_ij of agent i."""
        return float(self._adj[i].sum())

    def neighbours(self, i: int) -> list[tuple[int, float]]:
        """Nodes agent ``i`` hears, with their weights, in ascending node order."""
        return [(j, float(self._adj[i, j])) for j in range(self.n + 1) if self._adj[i, j] > 0]

    @property
    def max_in_neighbours(self) -> int:
        """Largest number of neighbours of any agent (message slots of the firmware)."""
        return max(len(self.neighbours(i)) for i in range(1, self.n + 1))

    def reachable(self) -> set[int]:
        """Nodes reachable from the leader along directed edges j → i."""
        seen = {0}
        stack = [0]
        while stack:
            j = stack.pop()
            for i in range(1, self.n + 1):
                if self._adj[i, j] > 0 and i not in seen:
                    seen.add(i)
                    stack.append(i)
        return seen

    def unreachable(self) -> list[int]:
        """Agents the leader cannot reach (empty iff Assumption 2 holds)."""
        r = self.reachable()
        return [i for i in range(1, self.n + 1) if i not in r]

    def has_spanning_tree(self) -> bool:
        """Assumption 2: a directed spanning tree rooted at node 0."""
        return not self.unreachable()

    def topological_order(self) -> list[int] | None:
        """Agents in an order where each agent's neighbours come first, or ``None`` if cyclic."""
        order, done = [], {0}
        remaining = set(range(1, self.n + 1))
        while remaining:
            ready = sorted(i for i in remaining if all(j in done for j, _ in self.neighbours(i)))
            if not ready:
                return None
            for i in ready:
                order.append(i)
                done.add(i)
                remaining.discard(i)
        return order

    def __repr__(self) -> str:
        es = ", ".join(f"{j}->{i}" + (f"({w:g})" if w != 1 else "") for j, i, w in self.edges)
        return f"Digraph(N={self.n}, edges=[{es}])"
