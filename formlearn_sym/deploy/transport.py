"""Publish/subscribe transports of the fleet: Eclipse Zenoh on loopback, or in-process.

A node publishes bytes on a key and receives, in its :class:`Inbox`, every :class:`Sample`
published on the keys it subscribed to, stamped with the receive time
(``time.monotonic_ns``: CLOCK_MONOTONIC, one clock for every process of the machine, so
a send stamp from another process gives the one-way latency). Each sample carries an
*attachment* beside its payload (:mod:`~formlearn_sym.deploy.frames`), so the payload
stays exactly the wire-format packet.

:class:`ZenohTransport`: one Zenoh session per process, peer mode, multicast scouting
off, TCP on 127.0.0.1 only: the orchestrator listens on a given port and every node
connects to it (peers then find each other through it). Publish/subscribe is not
durable: a sample published before a subscriber exists is lost, hence the handshake of
:mod:`~formlearn_sym.deploy.nodes`. :class:`InProcBus`: the same interface between
threads of one process, for tests and machines without Zenoh.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from dataclasses import dataclass
from typing import Callable

__all__ = ["Sample", "Inbox", "Transport", "InProcBus", "InProcTransport", "ZenohTransport",
           "zenoh_available", "TransportError"]


class TransportError(RuntimeError):
    """The transport cannot be used (Zenoh absent, a port in use, no connection)."""


@dataclass(frozen=True)
class Sample:
    """One received publication.

    Attributes
    ----------
    key : str
    payload : bytes
    attachment : bytes
    recv_ns : int
        ``time.monotonic_ns()`` when it arrived.
    """

    key: str
    payload: bytes
    attachment: bytes
    recv_ns: int


class Inbox:
    """A thread-safe FIFO of samples with a bounded wait."""

    def __init__(self):
        self._q: queue.SimpleQueue = queue.SimpleQueue()

    def push(self, s: Sample) -> None:
        """Add a sample (any thread)."""
        self._q.put(s)

    def get(self, timeout: float) -> Sample | None:
        """The oldest sample, waiting at most ``timeout`` s; None if none came."""
        try:
            return self._q.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None


class Transport:
    """What a node needs: publishers, subscriptions, close."""

    def publisher(self, key: str) -> Callable[[bytes, bytes], None]:
        """A function ``put(payload, attachment)`` publishing on ``key``."""
        raise NotImplementedError

    def subscribe(self, key: str, inbox: Inbox) -> None:
        """Deliver every sample published on ``key`` to ``inbox``."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the session (idempotent)."""


class InProcBus:
    """The broker of :class:`InProcTransport`: key -> subscribed inboxes."""

    def __init__(self):
        self._subs: dict[str, list[Inbox]] = {}
        self._lock = threading.Lock()

    def put(self, key: str, payload: bytes, attachment: bytes) -> None:
        with self._lock:
            inboxes = list(self._subs.get(key, ()))
        for box in inboxes:
            box.push(Sample(key, bytes(payload), bytes(attachment), time.monotonic_ns()))

    def add(self, key: str, inbox: Inbox) -> None:
        with self._lock:
            self._subs.setdefault(key, []).append(inbox)


class InProcTransport(Transport):
    """A node's view of an :class:`InProcBus` (same semantics: nothing is stored)."""

    def __init__(self, bus: InProcBus):
        self.bus = bus

    def publisher(self, key: str):
        return lambda payload, attachment=b"": self.bus.put(key, payload, attachment)

    def subscribe(self, key: str, inbox: Inbox) -> None:
        self.bus.add(key, inbox)


def zenoh_available() -> bool:
    """Whether the ``zenoh`` module (eclipse-zenoh) imports."""
    try:
        import zenoh  # noqa: F401
    except ImportError:
        return False
    return True


class ZenohTransport(Transport):
    """One Zenoh session on loopback.

    Parameters
    ----------
    listen : int or None
        Port to listen on (the orchestrator), else an ephemeral port.
    connect : int or None
        Port of the orchestrator to connect to (a node).
    block : bool
        Congestion control: True blocks a publisher on a full queue (lockstep: nothing may be
        dropped), False drops the sample (realtime: an overloaded link loses packets, as a
        modem's would; Zenoh's default).
    connect_timeout : float
        How long opening waits for the connection, s.
    """

    def __init__(self, listen: int | None = None, connect: int | None = None, block: bool = True,
                 connect_timeout: float = 10.0):
        try:
            import zenoh
        except ImportError:
            raise TransportError("--transport zenoh needs eclipse-zenoh: "
                                 "pip install 'formlearn_sym[deploy]'") from None
        self._zenoh = zenoh
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("listen/endpoints",
                          json.dumps([f"tcp/127.0.0.1:{listen if listen is not None else 0}"]))
        if connect is not None:
            conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{connect}"]))
            conf.insert_json5("connect/timeout_ms", str(int(connect_timeout * 1000)))
            conf.insert_json5("connect/exit_on_failure", "true")
        try:
            self.session = zenoh.open(conf)
        except Exception as exc:  # zenoh.ZError: the port is taken, nobody listens
            msg = str(exc).split(" at /")[0]
            raise TransportError(f"cannot open a Zenoh session on 127.0.0.1: {msg}") from None
        self._cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self._entities: list = []
        self._closed = False

    def publisher(self, key: str):
        pub = self.session.declare_publisher(key, congestion_control=self._cc, express=True)
        self._entities.append(pub)
        return lambda payload, attachment=b"": pub.put(payload, attachment=attachment)

    def subscribe(self, key: str, inbox: Inbox) -> None:
        def on_sample(s):
            att = s.attachment
            inbox.push(Sample(str(s.key_expr), s.payload.to_bytes(),
                              att.to_bytes() if att is not None else b"", time.monotonic_ns()))

        self._entities.append(self.session.declare_subscriber(key, on_sample))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except Exception:  # the session may already be going away
                pass
        try:
            self.session.close()
        except Exception:
            pass
