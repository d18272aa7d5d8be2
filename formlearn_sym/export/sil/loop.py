"""The SIL's sample loop, one for every scenario, and its synchronous bus.

At t_k every agent reads the messages its bus gives it, steps (its firmware, on the
navigation output of its plant) and hands the message it formed for t_k+1 to the bus; the
plants then advance over [t_k, t_k+h) with τ_k held. Which messages an agent reads is the
bus's business: :class:`IdealBus` is the synchronous bus of :func:`run_sil` (every agent
reads the messages describing t_k, the virtual leader's exact), and
:class:`~formlearn_sym.export.sil.links.LinkBus` routes them through the scenario's
``[comms]`` link model. The sea (current, waves, rate-limited thrusters) lives in the
plants, the navigation noise in what the firmware reads: every option composes with any bus.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...linalg import expm
from ...scenario import Scenario
from ...upper.observer import MESSAGE_SIZE, leader_message_np
from .agents import FirmwareAgent, Fleet, boot_messages, build_fleet
from .library import FirmwareLibrary
from .plants import navigation_noise, plant_params

__all__ = ["SilResult", "IdealBus", "fleet_loop", "run_sil", "check_mode"]


@dataclass
class SilResult:
    """Samples of a SIL run at the sample instants t_k = k h.

    Attributes
    ----------
    time : (n,) array
    eta, nu, tau, z1 : (n, N, 3) arrays
        Measured pose and velocity at t_k, the τ_k applied over [t_k, t_k+h), z1_k. With
        rate-limited thrusters (``actuators.rate_max``) τ_k is the firmware's command; the
        thrusters deliver their lagged state.
    messages : (n, N, 48) array
        What each agent broadcast at t_k (for t_k+1); the only inter-agent data.
    h : float
    precision : str
    mode : str
    info : dict
        What the bus reports (the link-routed bus: packets, bytes, deliveries).
    """

    time: np.ndarray
    eta: np.ndarray
    nu: np.ndarray
    tau: np.ndarray
    z1: np.ndarray
    messages: np.ndarray
    h: float
    precision: str
    mode: str
    info: dict = field(default_factory=dict)


class IdealBus:
    """The synchronous bus: at t_k every agent reads its neighbours' messages for t_k.

    The virtual leader's message is exact, m_0(t_k) = [χ0, vec A0, A0 χ0] with
    χ0(t_k) = exp(A0 h)^k χ0(0).

    Parameters
    ----------
    scenario : Scenario
    h : float
        Sample period.
    messages : dict of int to (48,) array
        The bus after boot (:func:`~.agents.boot_messages`), node 0 the leader.
    """

    def __init__(self, scenario: Scenario, h: float, messages: dict[int, np.ndarray]):
        self.A0 = np.asarray(scenario.leader.A0, float)
        self.Phi = expm(self.A0 * h)
        self.chi0 = np.asarray(scenario.leader.chi0, float)
        self.messages = dict(messages)
        self._next: dict[int, np.ndarray] = {}

    @property
    def info(self) -> dict:
        """What the bus reports in :attr:`SilResult.info` (nothing: it is ideal)."""
        return {}

    def begin(self, k: int, t: float) -> None:
        """Start step k at t = t_k (nothing to do on the synchronous bus)."""

    def read(self, agent: FirmwareAgent) -> tuple[dict[int, np.ndarray], np.ndarray]:
        """What ``agent`` reads at t_k: the messages by node, and its slots' a_ij."""
        return self.messages, agent.slot_weights

    def publish(self, k: int, agent_id: int, msg: np.ndarray) -> None:
        """The message agent ``agent_id`` formed at step k (it describes t_k+1)."""
        self._next[agent_id] = msg

    def advance(self, k: int) -> None:
        """From t_k to t_k+1: the leader by exp(A0 h), the agents' new messages."""
        self.chi0 = self.Phi @ self.chi0
        self._next[0] = leader_message_np(self.A0, self.chi0)
        self.messages, self._next = self._next, {}


def check_mode(mode: str) -> None:
    """A clear error for a firmware mode the SIL does not run."""
    if mode not in ("learning", "experience"):
        raise ValueError(f"mode must be 'learning' or 'experience', got {mode!r}")


def fleet_loop(scenario: Scenario, library: FirmwareLibrary, mode: str, h: float,
               duration: float, fleet: Fleet, bus: IdealBus) -> SilResult:
    """The SIL's sample loop over ``round(duration / h)`` steps (module docstring).

    Parameters
    ----------
    scenario : Scenario
    library : FirmwareLibrary
        Its precision is recorded in the result.
    mode : {"learning", "experience"}
    h, duration : float
    fleet : Fleet
        The agents, plants and plant states (:func:`~.agents.build_fleet`), advanced in place.
    bus : IdealBus
        Or one of its subclasses (:class:`~formlearn_sym.export.sil.links.LinkBus`).

    Returns
    -------
    SilResult
    """
    agents, plants, x = fleet.agents, fleet.plants, fleet.states
    N = scenario.n_agents
    steps = int(round(duration / h))
    out = {k: np.zeros((steps + 1, N, 3)) for k in ("eta", "nu", "tau", "z1")}
    msgs = np.zeros((steps + 1, N, MESSAGE_SIZE))
    noise = navigation_noise(scenario, duration)
    for k in range(steps + 1):
        n_k = noise(k * h) if noise is not None else None
        bus.begin(k, k * h)
        for n, ag in enumerate(agents):
            xi = x[ag.agent_id]
            # the firmware reads the navigation output (held noise); the plant stays true
            meas = xi[0:6] if n_k is None else xi[0:6] + n_k[ag.agent_id]
            seen, weights = bus.read(ag)
            tau, msg, z1 = ag(h, seen, meas[0:3], meas[3:6],
                              xi[6:9] if ag.thrust_feedback else None, weights)
            out["eta"][k, n], out["nu"][k, n] = xi[0:3], xi[3:6]
            out["tau"][k, n], out["z1"][k, n] = tau, z1
            msgs[k, n] = msg
            bus.publish(k, ag.agent_id, msg)
        if k == steps:
            break
        for n, ag in enumerate(agents):
            res = plants[n](x0=x[ag.agent_id], p=plant_params(scenario, out["tau"][k, n], k * h))
            x[ag.agent_id] = np.asarray(res["xf"]).ravel()
        bus.advance(k)
    t = h * np.arange(steps + 1)
    return SilResult(t, out["eta"], out["nu"], out["tau"], out["z1"], msgs, h,
                     library.precision, mode, bus.info)


def run_sil(scenario: Scenario, library: FirmwareLibrary, h: float, duration: float,
            mode: str = "learning", initial: dict[int, dict] | None = None,
            plant_rtol: float = 1e-10, plant_atol: float = 1e-12) -> SilResult:
    """Closed loop of the generated firmware steps and the CasADi/CVODES plants, on the
    synchronous bus (:class:`IdealBus`; the ``[comms]`` link model:
    :func:`~formlearn_sym.export.sil.links.run_sil_comms`).

    Parameters
    ----------
    scenario : Scenario
        Every at-sea option (thrust and rate limits, anti-windup, current, waves,
        navigation noise) is simulated; ``[comms]`` is not (the bus is ideal).
    library : FirmwareLibrary
        Compiled firmware (its precision is the run's).
    h : float
        Sample period.
    duration : float
        Simulated time; ``round(duration / h)`` steps.
    mode : {"learning", "experience"}
        Which firmware step runs (experience needs a library generated with weights).
    initial : dict, optional
        Per-agent overrides of the initial state, ``{agent_id: {"eta", "nu", "chi_hat",
        "A_hat", "W"}}`` (any subset; e.g. :func:`~.reference.on_orbit_initial`, or one
        perturbed pose to show that only the agents downstream in the digraph notice).
    plant_rtol, plant_atol : float
        CVODES tolerances of the plants (tight: the plant is the reference world).

    Returns
    -------
    SilResult
    """
    check_mode(mode)
    fleet = build_fleet(scenario, library, mode, initial, h, plant_rtol, plant_atol)
    bus = IdealBus(scenario, h, boot_messages(scenario, library, fleet.agents))
    return fleet_loop(scenario, library, mode, h, duration, fleet, bus)
