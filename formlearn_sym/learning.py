"""Learning (24) and experience (27): average the weights, store them, reuse them.

After the transient the adaptive weights Ŵ_i(t) of (17) settle into a small
neighbourhood of their ideal values along the periodic orbit; their time mean over
a window [t_a, t_b] after the transient,

    W̄_k,i = mean_{t ∈ [t_a, t_b]} Ŵ_k,i(t)                              (24)

is the agent's learned knowledge. The experience controller (27) runs the same
observer with τ = −Jᵀz1 − K2 z2 + W̄ᵀS(ν) + M α̇ and no adaptation.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import KnowledgeError
from .io import atomic_savez
from .network import Network, build_network
from .scenario import Lattice, Scenario
from .simulate import SimulationResult, simulate

__all__ = ["Knowledge", "LearningRun", "averaging_window", "average_weights", "learn", "reuse"]

KNOWLEDGE_FORMAT = 1


@dataclass(frozen=True)
class Knowledge:
    """Learned weights W̄ of every agent, with the lattice they belong to.

    Attributes
    ----------
    W_bar : (N, N_n, 3) array
        Eq. (24), one N_n×3 matrix per agent.
    lattice : Lattice
        The RBF lattice the weights were learned on (a different lattice makes them
        meaningless, so loading checks it).
    window : (float, float)
        [t_a, t_b] of the average.
    scenario_name : str
    scenario_hash : str
    """

    W_bar: np.ndarray
    lattice: Lattice
    window: tuple[float, float]
    scenario_name: str = ""
    scenario_hash: str = ""

    @property
    def n_agents(self) -> int:
        return int(self.W_bar.shape[0])

    def save(self, path: str | Path) -> Path:
        """Write an npz (atomically): ``W_bar``, the lattice fields, window and provenance."""
        lat = self.lattice
        return atomic_savez(path, {
            "format": np.array(KNOWLEDGE_FORMAT),
            "W_bar": self.W_bar,
            "n_agents": np.array(self.n_agents),
            "lattice_lower": np.array(lat.lower),
            "lattice_upper": np.array(lat.upper),
            "lattice_nodes": np.array(lat.nodes),
            "lattice_widths": np.array(lat.widths),
            "window": np.array(self.window),
            "scenario_name": np.array(self.scenario_name),
            "scenario_hash": np.array(self.scenario_hash),
        })

    @classmethod
    def load(cls, path: str | Path, scenario: Scenario | None = None) -> "Knowledge":
        """Read a knowledge file; with ``scenario``, refuse one that does not fit it.

        Raises
        ------
        KnowledgeError
            If the file is missing or unreadable, W̄ is malformed or non-finite, or its
            lattice or agent count differs from the scenario's (the message says which
            field and both values).
        """
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise KnowledgeError(f"{path}: cannot read knowledge file: not found") from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise KnowledgeError(
                f"{path}: cannot read knowledge file: not a readable .npz ({exc})") from None
        need = ("W_bar", "lattice_lower", "lattice_upper", "lattice_nodes", "lattice_widths")
        missing = [k for k in need if k not in data]
        if missing:
            raise KnowledgeError(f"{path}: not a knowledge file (missing {', '.join(missing)})")
        try:
            lat = Lattice(
                lower=tuple(float(v) for v in data["lattice_lower"]),
                upper=tuple(float(v) for v in data["lattice_upper"]),
                nodes=tuple(int(v) for v in data["lattice_nodes"]),
                widths=tuple(float(v) for v in data["lattice_widths"]),
            )
        except (TypeError, ValueError) as exc:
            raise KnowledgeError(f"{path}: malformed lattice fields: {exc}") from None
        W = np.asarray(data["W_bar"], float)
        if W.ndim != 3 or W.shape[1:] != (lat.size, 3):
            raise KnowledgeError(f"{path}: W_bar has shape {W.shape}, expected (N, {lat.size}, 3)")
        if not np.all(np.isfinite(W)):
            raise KnowledgeError(f"{path}: W_bar contains non-finite values")
        k = cls(W, lat, tuple(float(v) for v in data.get("window", (np.nan, np.nan))),
                str(data.get("scenario_name", "")), str(data.get("scenario_hash", "")))
        if scenario is not None:
            k.check(scenario, source=str(path))
        return k

    def check(self, scenario: Scenario, source: str = "knowledge") -> None:
        """Raise :class:`KnowledgeError` unless lattice and agent count match ``scenario``."""
        mine, theirs = self.lattice, scenario.lattice
        for fld in ("nodes", "lower", "upper", "widths"):
            a, b = np.asarray(getattr(mine, fld), float), np.asarray(getattr(theirs, fld), float)
            if a.shape != b.shape or not np.allclose(a, b, rtol=1e-12, atol=0):
                raise KnowledgeError(
                    f"{source}: lattice {fld} {a.tolist()} does not match the scenario's "
                    f"rbf.{fld} {b.tolist()}: weights learned on another lattice cannot be reused"
                )
        if self.n_agents != scenario.n_agents:
            raise KnowledgeError(
                f"{source}: has weights for {self.n_agents} agents, the scenario has {scenario.n_agents}"
            )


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
                         scenario.structure_hash())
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
