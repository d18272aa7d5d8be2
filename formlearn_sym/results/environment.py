"""The sea and the link a run went through, as signals with units, recomputed after the run.

Nothing here is simulated again: the sea's signals are the network's own seeded realisation
(the current v_c(t) from the same kernel and numbers, its Gauss–Markov piece from
:class:`~formlearn_sym.network.inputs.HeldInputs`; the wave force τ_w(t) from the same
:class:`~formlearn_sym.sea.waves.WaveTrain`; the navigation noise the run held), evaluated at
the run's sample times. The link's events are the seeded schedule the run applied
(:class:`~formlearn_sym.comms.schedule.EventSchedule`, delivery times rounded up to
``comms.tick`` as :class:`~formlearn_sym.solver.link_events.LinkEvents` does), and the error of the
held estimates comes from what the run recorded (``SimulationResult.held``).

:func:`sea_signals` and :func:`link_signals` give the signals (for the figures);
:meth:`SeaSignals.summary` and :meth:`LinkSignals.summary` their statistics (``summary.json``
``sea`` and ``link``, the report's tables).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..network.assembly import Network
from ..solver.result import SimulationResult

__all__ = ["SeaSignals", "LinkSignals", "sea_signals", "link_signals", "NOISE_UNITS"]

#: The navigation noise's channels and units (η then ν).
NOISE_UNITS = (("x", "m"), ("y", "m"), ("psi", "rad"), ("u", "m/s"), ("v", "m/s"), ("r", "rad/s"))


def _rms(a: np.ndarray, axis=0) -> np.ndarray:
    return np.sqrt(np.mean(np.square(a), axis=axis))


@dataclass(frozen=True)
class SeaSignals:
    """The sea of one phase at its sample times.

    Attributes
    ----------
    time : (n,) array
        s.
    current : (n, 2) array or None
        v_c in the earth frame (m/s), when ``[current]`` is on.
    wave_force : (n, 3) array or None
        τ_w (N, N, N·m), when ``[waves]`` is on (the same on every agent).
    noise : (n, N, 6) array or None
        The navigation noise held at each sample, per agent (:data:`NOISE_UNITS`).
    """

    time: np.ndarray
    current: np.ndarray | None
    wave_force: np.ndarray | None
    noise: np.ndarray | None

    def summary(self) -> dict:
        """Statistics with their units (``summary.json`` ``sea``)."""
        out: dict = {"duration_s": float(self.time[-1] - self.time[0])}
        if self.current is not None:
            speed = np.linalg.norm(self.current, axis=1)
            out["current"] = {"mean_m_s": self.current.mean(axis=0).tolist(),
                              "speed_mean_m_s": float(speed.mean()),
                              "speed_max_m_s": float(speed.max())}
        if self.wave_force is not None:
            out["wave_force"] = {"rms": _rms(self.wave_force).tolist(),
                                 "max_abs": np.abs(self.wave_force).max(axis=0).tolist(),
                                 "units": ["N", "N", "N m"]}
        if self.noise is not None:
            flat = self.noise.reshape(-1, 6)
            out["noise"] = {"channels": [c for c, _ in NOISE_UNITS],
                            "units": [u for _, u in NOISE_UNITS],
                            "rms": _rms(flat).tolist(), "max_abs": np.abs(flat).max(axis=0).tolist()}
        return out


def sea_signals(network: Network, time: np.ndarray) -> SeaSignals | None:
    """The sea of ``network``'s scenario at ``time`` (None when it is still water)."""
    from ..network.params import number_values
    from ..sea.waves import wave_train

    sc = network.scenario
    t = np.asarray(time, float)
    if not (sc.current.enabled or sc.waves.enabled or sc.navigation.enabled):
        return None
    current = waves = noise = None
    if sc.current.enabled:
        f = network.kernels["current"].map(t.size)
        args = [t[None, :], np.repeat(number_values(sc)["current"][:, None], t.size, axis=1)]
        if f.n_in() > 2:  # the Gauss–Markov piece that holds at each time
            args.append(network.inputs.gm_at(t).T)
        current = np.asarray(f(*args)[0]).T
    if sc.waves.enabled:
        waves = wave_train(sc.waves).force(t)
    if sc.navigation.enabled:
        noise = network.noise_at(t).reshape(t.size, sc.n_agents, 6)
    return SeaSignals(t, current, waves, noise)


@dataclass(frozen=True)
class LinkSignals:
    """The link of one phase: its events and the error of the held estimates.

    Attributes
    ----------
    links : tuple of (j, i)
        The sampled links (sender j, receiver i; 0 is the leader), in the network's order.
    send, deliver : (m,) arrays
        Every packet's send time and delivery time (s; NaN when not delivered).
    sender, receiver : (m,) int arrays
    outcome : (m,) int array
        ``DELIVERED`` (0), ``LOST`` (1, the loss model) or ``OUTAGE`` (2, the link down).
    time : (n,) array
        The phase's sample times (s).
    held_error : (n, L) array or None
        |position part of the held estimate − the sender's own current estimate| per link
        (m): what the link costs the receiver (delay, hold, losses, quantisation).
    hold : str
        ``zoh`` or ``propagate``.
    """

    links: tuple
    send: np.ndarray
    deliver: np.ndarray
    sender: np.ndarray
    receiver: np.ndarray
    outcome: np.ndarray
    time: np.ndarray
    held_error: np.ndarray | None
    hold: str

    def delays(self) -> np.ndarray:
        """Delivery − send time of every delivered packet (s)."""
        ok = self.outcome == 0
        return self.deliver[ok] - self.send[ok]

    def summary(self) -> dict:
        """Counts, delays and the held estimate's error (``summary.json`` ``link``)."""
        d = self.delays()
        per = []
        for k, (j, i) in enumerate(self.links):
            sel = (self.sender == j) & (self.receiver == i)
            row = {"sender": int(j), "receiver": int(i), "sent": int(sel.sum()),
                   "delivered": int(np.sum(sel & (self.outcome == 0))),
                   "lost": int(np.sum(sel & (self.outcome == 1))),
                   "outage": int(np.sum(sel & (self.outcome == 2)))}
            if self.held_error is not None:
                row["held_error_rms_m"] = float(_rms(self.held_error[:, k]))
                row["held_error_max_m"] = float(self.held_error[:, k].max())
            per.append(row)
        n = len(self.outcome)
        return {"hold": self.hold, "packets": n, "delivered": int(np.sum(self.outcome == 0)),
                "lost": int(np.sum(self.outcome == 1)), "outage": int(np.sum(self.outcome == 2)),
                "loss_fraction": float(np.mean(self.outcome != 0)) if n else 0.0,
                "delay_mean_s": float(d.mean()) if d.size else None,
                "delay_max_s": float(d.max()) if d.size else None, "links": per}


def link_signals(network: Network, result: SimulationResult) -> LinkSignals | None:
    """The link of ``network`` over the phase ``result`` ran (None for ideal links)."""
    from ..comms.schedule import EventSchedule

    links = network.links
    if links is None or not links.sampled:
        return None
    setup = links.setup
    t = np.asarray(result.time, float)
    duration = float(t[-1]) if t.size else 0.0
    ev = EventSchedule(setup.link_model, setup.topology, duration, setup.outages).all()
    deliver = np.where(ev.outcome == 0, ev.deliver, np.nan)
    if setup.tick > 0:  # as the run applied them
        deliver = np.ceil(deliver / setup.tick - 1e-9) * setup.tick
    late = deliver > duration + 1e-9  # delivered after the phase ended: never applied
    outcome = np.where(late, -1, ev.outcome)
    keep = outcome >= 0
    pairs = tuple(links.links[e] for e in links.sampled)
    err = None
    if result.held is not None and result.held.shape[0] == t.size:
        own = np.concatenate([result.chi0[:, None, :], result.chi_hat], axis=1)  # node 0..N
        src = np.array([j for j, _ in pairs])
        err = np.linalg.norm(result.held[:, :, 0:2] - own[:, src, 0:2], axis=2)
    return LinkSignals(pairs, ev.send[keep], deliver[keep], ev.sender[keep], ev.receiver[keep],
                       outcome[keep], t, err, links.hold)
