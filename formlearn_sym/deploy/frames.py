"""What crosses the fleet's links: keys, attachments, and the three kinds of payload.

=========================  ==================================================================
key (``fl/<run>/...``)     payload
=========================  ==================================================================
``msg/<j>``                node j's observer message as a wire-format packet of ``fl_wire.c``
                           (8-byte header: sender j, format, sequence k mod 2¹⁶, stamp k·h in
                           ms; then the 48 numbers): the message describing t_k. j = 0 is the
                           virtual leader, published by the plant process.
``sense/<i>``              plant → agent i at t_k: uint32 k, then float64 η (3), ν (3) as the
                           navigation measures them and the delivered thrust (3), little-endian
``act/<i>``                agent i → plant: uint32 k, then float64 τ_k (3), z1_k (3)
``ctl/ready``, ``ctl/go``  the handshake (payload: the node's name), ``ctl/stop`` (end now),
``ctl/end``                ``ctl/end`` (the plant's last tick, realtime)
=========================  ==================================================================

Every sample's attachment is 9 bytes: its kind (uint8: data, probe, boot, end) and the send
time (uint64 ``time.monotonic_ns``), so the payload of a message is exactly the packet the
firmware would put on a modem.
"""

from __future__ import annotations

import struct

import numpy as np

from ..upper.observer import MESSAGE_SIZE

__all__ = ["DATA", "PROBE", "BOOT", "END", "attachment", "read_attachment", "Keys",
           "pack_sense", "unpack_sense", "pack_act", "unpack_act", "WireCodec", "unwrap_seq"]

#: Attachment kinds.
DATA, PROBE, BOOT, END = 0, 1, 2, 3

_ATT = struct.Struct("<BQ")
_SENSE = struct.Struct("<I9d")
_ACT = struct.Struct("<I6d")


def attachment(kind: int, send_ns: int) -> bytes:
    """The 9-byte attachment of a sample."""
    return _ATT.pack(kind, send_ns)


def read_attachment(data: bytes) -> tuple[int, int]:
    """(kind, send time ns) of an attachment; (-1, 0) if it is not one."""
    if len(data) != _ATT.size:
        return -1, 0
    return _ATT.unpack(data)


class Keys:
    """The key expressions of one run (``fl/<run>/...``)."""

    def __init__(self, run: str):
        self.run = run
        self.prefix = f"fl/{run}"

    def msg(self, j: int) -> str:
        return f"{self.prefix}/msg/{j}"

    def sense(self, i: int) -> str:
        return f"{self.prefix}/sense/{i}"

    def act(self, i: int) -> str:
        return f"{self.prefix}/act/{i}"

    def ctl(self, what: str) -> str:
        return f"{self.prefix}/ctl/{what}"


def pack_sense(k: int, eta, nu, tau_applied) -> bytes:
    """The sensor frame of step k."""
    return _SENSE.pack(k, *np.asarray(eta, float), *np.asarray(nu, float), *np.asarray(tau_applied, float))


def unpack_sense(data: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(k, η, ν, delivered τ) of a sensor frame; raises ValueError on a wrong size."""
    if len(data) != _SENSE.size:
        raise ValueError(f"a sensor frame has {_SENSE.size} bytes, got {len(data)}")
    v = _SENSE.unpack(data)
    return v[0], np.array(v[1:4]), np.array(v[4:7]), np.array(v[7:10])


def pack_act(k: int, tau, z1) -> bytes:
    """The actuator frame of step k."""
    return _ACT.pack(k, *np.asarray(tau, float), *np.asarray(z1, float))


def unpack_act(data: bytes) -> tuple[int, np.ndarray, np.ndarray]:
    """(k, τ, z1) of an actuator frame; raises ValueError on a wrong size."""
    if len(data) != _ACT.size:
        raise ValueError(f"an actuator frame has {_ACT.size} bytes, got {len(data)}")
    v = _ACT.unpack(data)
    return v[0], np.array(v[1:4]), np.array(v[4:7])


def unwrap_seq(seq16: int, near: int) -> int:
    """The full step number whose value modulo 2¹⁶ is ``seq16``, nearest to ``near``."""
    d = (seq16 - near) % 65536
    return near + (d - 65536 if d >= 32768 else d)


class WireCodec:
    """The generated ``fl_wire`` C (through ctypes) in the scenario's format.

    Parameters
    ----------
    library : WireLibrary
        :class:`~formlearn_sym.export.wire.WireLibrary`.
    fmt : {"float64", "float32", "int16"}
    h : float
        Sample period: the stamp of the message describing t_k is k·h.
    """

    def __init__(self, library, fmt: str, h: float):
        self.lib, self.fmt, self.h = library, fmt, h

    def pack(self, msg: np.ndarray, sender: int, k: int) -> bytes:
        """The packet of ``sender``'s message describing t_k."""
        return self.lib.pack(self.fmt, msg, sender, k % 65536, k * self.h)[0]

    def unpack(self, data: bytes, near: int) -> tuple[int, int, np.ndarray]:
        """(sender, full step number, the 48 numbers) of a packet; ValueError if refused."""
        rc, pkt = self.lib.unpack(data)
        if rc != 0:
            raise ValueError(f"fl_msg_unpack refused a packet of {len(data)} bytes (code {rc})")
        return int(pkt.sender), unwrap_seq(int(pkt.sequence), near), np.array(pkt.msg[:MESSAGE_SIZE])
