"""The fleet of the SIL: every agent's firmware, internal state and plant, and the boot.

A :class:`FirmwareAgent` is one AUV: its own compiled step (ctypes, caller-provided work
arrays), its own internal state (χ̂, Â, Ŵ, and ξ with anti-windup) and the table of slots it
hears. :func:`build_fleet` makes every agent, its plant integrator and its initial (η, ν)
from a scenario; :func:`boot_messages` is the exchange the firmware boots with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...scenario import Scenario
from ...upper.observer import MESSAGE_SIZE, leader_message_np
from ..firmware import slot_table
from .library import CFunction, FirmwareLibrary
from .plants import plant_integrator

__all__ = ["FirmwareAgent", "Fleet", "build_fleet", "boot_messages", "slot_matrix"]


def slot_matrix(nodes: list[int], messages: dict[int, np.ndarray]) -> np.ndarray:
    """The 48×K slot matrix (unused slots zero) from the messages by node."""
    m = np.zeros((MESSAGE_SIZE, len(nodes)))
    for s, j in enumerate(nodes):
        if j >= 0:
            m[:, s] = messages[j]
    return m


@dataclass
class FirmwareAgent:
    """One AUV in the SIL loop: firmware, internal state, slot table.

    Attributes
    ----------
    agent_id : int
    step : CFunction
        The agent's ``step_<mode>_<id>``.
    slot_nodes : list of int
        Node heard in each slot (0 = leader, -1 = unused).
    slot_weights : numpy.ndarray
        a_ij per slot (0 for unused slots).
    learning : bool
        Whether the step carries the weights Ŵ as state.
    chi_hat, A_hat, W : numpy.ndarray
        Internal state, in the firmware's precision.
    xi : numpy.ndarray or None
        [ξ1; ξ2] of the anti-windup system (``actuators.anti_windup``, learning only).
    thrust_feedback : bool
        Whether the step reads the delivered thrust (``tau_applied``: anti-windup with
        rate-limited thrusters).
    """

    agent_id: int
    step: CFunction
    slot_nodes: list[int]
    slot_weights: np.ndarray
    learning: bool
    chi_hat: np.ndarray
    A_hat: np.ndarray
    W: np.ndarray | None = None
    xi: np.ndarray | None = None
    thrust_feedback: bool = False

    def slots(self, bus: dict[int, np.ndarray]) -> np.ndarray:
        """The 48×K slot matrix from the bus (unused slots: zeros)."""
        return slot_matrix(self.slot_nodes, bus)

    def __call__(self, h: float, bus: dict[int, np.ndarray], eta: np.ndarray, nu: np.ndarray,
                 tau_applied: np.ndarray | None = None, weights: np.ndarray | None = None):
        """One firmware step; updates the internal state, returns (τ, message for t_k+1, z1).

        ``tau_applied`` is the thrust the actuators deliver at t_k; only a step with
        ``thrust_feedback`` reads it. ``weights`` are the a_ij of this step's slots
        (default :attr:`slot_weights`; a switching topology zeroes a link that is down)."""
        w = self.slot_weights if weights is None else weights
        args = [h, self.slots(bus), w, eta, nu, self.chi_hat, self.A_hat]
        if self.learning:
            args.append(self.W)
        if self.xi is not None:
            args.append(self.xi)
            if self.thrust_feedback:
                args.append(tau_applied)
        res = list(self.step(*args))
        if self.xi is not None:
            self.xi = res.pop()
        if self.learning:
            tau, chi, A, W, msg, z1 = res
            self.W = W
        else:
            tau, chi, A, msg, z1 = res
        self.chi_hat, self.A_hat = chi, A
        return tau.ravel().astype(float), msg.ravel().astype(float), z1.ravel().astype(float)


@dataclass
class Fleet:
    """What every SIL starts from (:func:`build_fleet`).

    Attributes
    ----------
    agents : list of FirmwareAgent
        In the scenario's agent order.
    plants : list of casadi.Function
        Each agent's plant integrator over one period (:func:`~.plants.plant_integrator`).
    states : dict of int to numpy.ndarray
        Each agent's true plant state [η, ν] (and τ_act = 0 with rate limits), by id.
    """

    agents: list[FirmwareAgent]
    plants: list
    states: dict[int, np.ndarray]


def build_fleet(scenario: Scenario, library: FirmwareLibrary, mode: str, initial, h: float,
                rtol: float, atol: float) -> Fleet:
    """Every agent's firmware (slots, weights, initial internal state), plant integrator and (η, ν).

    Parameters
    ----------
    scenario : Scenario
    library : FirmwareLibrary
    mode : {"learning", "experience"}
    initial : dict or None
        Per-agent overrides ``{agent_id: {"eta", "nu", "chi_hat", "A_hat", "W"}}``.
    h : float
        Sample period.
    rtol, atol : float
        The plants' CVODES tolerances.

    Returns
    -------
    Fleet
    """
    real, nn = library.real, scenario.lattice.size
    agents: list[FirmwareAgent] = []
    plants = []
    x = {}
    # leader.estimates0 = "converged": the firmware boots with χ̂ = χ0(0), Â = A0 (as x(0))
    conv = scenario.leader.estimates0 == "converged"
    chi_hat0 = np.asarray(scenario.leader.chi0, float) if conv else np.zeros(6)
    A_hat0 = np.asarray(scenario.leader.A0, float) if conv else np.zeros((6, 6))
    for a in scenario.agents:
        nodes, weights = slot_table(scenario, a.id)
        weights = np.array(weights)
        st = (initial or {}).get(a.id, {})
        windup = mode == "learning" and scenario.actuators.anti_windup
        agents.append(FirmwareAgent(
            a.id, library.function(f"step_{mode}_{a.id}"), nodes, weights, mode == "learning",
            np.asarray(st.get("chi_hat", chi_hat0), real),
            np.asarray(st.get("A_hat", A_hat0), real),
            np.asarray(st.get("W", np.zeros((nn, 3))), real) if mode == "learning" else None,
            np.zeros(6, real) if windup else None, windup and scenario.rate_limited))
        plants.append(plant_integrator(a, h, rtol, atol, scenario))
        # the actuators start at rest (τ_act = 0), as the network's extra states
        x[a.id] = np.concatenate([np.asarray(st.get("eta", a.eta0), float),
                                  np.asarray(st.get("nu", a.nu0), float)]
                                 + ([np.zeros(3)] if scenario.rate_limited else []))
    return Fleet(agents, plants, x)


def boot_messages(scenario: Scenario, library: FirmwareLibrary,
                  agents: list[FirmwareAgent]) -> dict[int, np.ndarray]:
    """The bus after boot: one exchange of [χ̂, vec Â, 0], then every agent's exact message
    (the firmware's ``message``), and the leader's [χ0, vec A0, A0 χ0] of t = 0."""
    leader = leader_message_np(np.asarray(scenario.leader.A0, float),
                               np.asarray(scenario.leader.chi0, float))
    boot = library.function("message")
    pre = {0: leader}
    for ag in agents:
        pre[ag.agent_id] = np.concatenate([ag.chi_hat, ag.A_hat.ravel(order="F"), np.zeros(6)])
    bus = {0: pre[0]}
    for ag in agents:
        bus[ag.agent_id] = boot(ag.slots(pre), ag.slot_weights, ag.chi_hat, ag.A_hat)[0].ravel()
    return bus
