"""Learning (24) and experience (27): average the weights, store them, reuse them.

After the transient the adaptive weights Ŵ_i(t) of (17) settle into a small
neighbourhood of their ideal values along the periodic orbit; their time mean over
a window [t_a, t_b] after the transient,

    W̄_k,i = mean_{t ∈ [t_a, t_b]} Ŵ_k,i(t)                              (24)

is the agent's learned knowledge (:class:`~formlearn_sym.learning.knowledge.Knowledge`, the
file ``weights.npz``). The experience controller (27) runs the same observer with
τ = −Jᵀz1 − K2 z2 + W̄ᵀS(ν) + M α̇ and no adaptation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import KnowledgeError
from ..network.assembly import Network, build_network
from ..scenario import Scenario
from ..solver.engine import simulate
from ..solver.result import SimulationResult
from .knowledge import Knowledge, plant_hash

__all__ = ["LearningRun", "averaging_window", "average_weights", "learn", "reuse"]


@dataclass
class LearningRun:
    """The learning phase and what it produced."""

    result: SimulationResult
    knowledge: Knowledge | None


def averaging_window(scenario: Scenario, duration: float | None = None) -> tuple[float, float]:
    """[t_a, t_b] of eq. (24): the last ``phases.window_periods`` periods of learning."""
    t_b = float(duration if duration is not None else scenario.phases.learning_s)
    t_a = max(0.0, t_b - scenario.phases.window_periods * scenario.leader.period)
    return t_a, t_b


def average_weights(result: SimulationResult) -> np.ndarray:
    """Eq. (24): W̄ = mean of Ŵ over the result's averaging window, shape (N, N_n, 3)."""
    if result.window_mean_weights is None:
        raise ValueError("the simulation was run without an averaging window (or did not finish)")
    return result.window_mean_weights


def learn(scenario: Scenario, duration: float | None = None, progress: bool = False,
          network: Network | None = None, **kwargs) -> LearningRun:
    """Run the learning phase (3)(4)(16)(17) from zero weights and average (24).

    Parameters
    ----------
    scenario : Scenario
    duration : float, optional
        Learning length (default ``phases.learning_s``).
    progress : bool
        Progress bar.
    network : Network, optional
        A prebuilt learning network.

    Returns
    -------
    LearningRun
        ``knowledge`` is None if the run diverged.
    """
    T = float(duration if duration is not None else scenario.phases.learning_s)
    net = network or build_network(scenario, "learning")
    window = averaging_window(scenario, T)
    res = simulate(net, T, window=window, progress=progress, **kwargs)
    know = None
    if res.ok:
        know = Knowledge(average_weights(res), scenario.lattice, window, scenario.name,
                         scenario.structure_hash(), plant_hash(scenario), "formlearn learn (24)")
    return LearningRun(res, know)


def reuse(scenario: Scenario, knowledge: Knowledge | np.ndarray, duration: float | None = None,
          progress: bool = False, network: Network | None = None, **kwargs) -> SimulationResult:
    """Run the experience controller (27) with constant W̄ from the same initial conditions.

    ``knowledge`` may be a :class:`Knowledge` (checked against the scenario) or a raw
    (N, N_n, 3) array (e.g. zeros, the no-knowledge baseline).
    """
    if isinstance(knowledge, Knowledge):
        knowledge.check(scenario)
        W = knowledge.W_bar
    else:
        W = np.asarray(knowledge, float)
        if W.shape != (scenario.n_agents, scenario.lattice.size, 3):
            raise KnowledgeError(f"weights have shape {W.shape}, expected "
                                 f"({scenario.n_agents}, {scenario.lattice.size}, 3)")
    T = float(duration if duration is not None else scenario.phases.experience_s)
    net = network or build_network(scenario, "experience")
    return simulate(net, T, weights=W, progress=progress, **kwargs)
