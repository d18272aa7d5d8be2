"""The virtual leader's messages and the slot tables, as the SIL forms them.

A co-simulation master and the fleet's plant process provide the leader's message
m_0(t_k) = [χ0, vec A0, A0 χ0] with χ0(t_k+1) = exp(A0 h) χ0(t_k), the same recurrence and
the same floating-point operations as :func:`~formlearn_sym.export.sil.run_sil`, so the
agents see the same bits.
"""

from __future__ import annotations

import numpy as np

from ..export.firmware import slot_table
from ..export.sil.agents import slot_matrix
from ..linalg import expm
from ..scenario import Scenario
from ..upper.observer import leader_message_np

__all__ = ["LeaderReference", "slot_nodes", "slot_matrix"]


class LeaderReference:
    """χ0(t_k) and m_0(t_k), advanced one sample period at a time.

    Parameters
    ----------
    scenario : Scenario
    h : float
        Sample period, s.
    """

    def __init__(self, scenario: Scenario, h: float):
        self.A0 = np.asarray(scenario.leader.A0, float)
        self.Phi = expm(self.A0 * h)
        self.chi0 = np.asarray(scenario.leader.chi0, float)
        self.k = 0

    def message(self) -> np.ndarray:
        """m_0 at the current sample instant (48 numbers)."""
        return leader_message_np(self.A0, self.chi0)

    def advance(self) -> None:
        """To the next sample instant: χ0 ← exp(A0 h) χ0."""
        self.chi0 = self.Phi @ self.chi0
        self.k += 1


def slot_nodes(scenario: Scenario, agent_id: int) -> list[int]:
    """The node each message slot of agent ``agent_id`` hears (0 the leader, -1 unused)."""
    return slot_table(scenario, agent_id)[0]
