"""Quantisation of the 48-number observer message, its size in bytes and the bit rate it needs.

Only observer estimates cross the network (Remark 5): the message of node j is
``m_j = [χ̂_0^j (6), vec Â_0^j (36), χ̂̇_0^j (6)]``. On an acoustic modem every byte counts,
so the message can be sent as

* ``float64``: 8 bytes per number, exact;
* ``float32``: 4 bytes per number, relative error ≤ 2⁻²⁴ (round to nearest) for
  |v| in the normal range;
* ``int16``: 2 bytes per number, each block scaled to a stated range ``[−R, R]``:
  q = round(v / R · 32767), v̂ = q · R / 32767; error ≤ R / (2·32767) inside the range, values
  outside are clipped to ±R (and counted as saturated).

A packet is an 8-byte header (:data:`HEADER_FORMAT`: sender id uint8, format id uint8,
sequence number uint16, send time stamp uint32 in milliseconds, little-endian) followed by the
48 numbers, little-endian: 392 / 200 / 104 bytes.
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass

import numpy as np

from ..errors import ScenarioError
from ..upper.observer import MESSAGE_SIZE

__all__ = [
    "FORMATS",
    "HEADER_FORMAT",
    "HEADER_BYTES",
    "MessageRanges",
    "QuantSettings",
    "Packet",
    "payload_bytes",
    "message_bytes",
    "encode",
    "decode",
    "quantize",
    "Quantizer",
    "error_bound",
    "BitRateRow",
    "BitRateTable",
    "bitrate_table",
]

#: Wire formats and their bytes per number.
FORMATS = {"float64": 8, "float32": 4, "int16": 2}
_FORMAT_ID = {"float64": 0, "float32": 1, "int16": 2}
_DTYPE = {"float64": "<f8", "float32": "<f4", "int16": "<i2"}
#: Header layout (struct format): sender, format id, sequence number, time stamp in ms.
HEADER_FORMAT = "<BBHI"
HEADER_BYTES = struct.calcsize(HEADER_FORMAT)
_QMAX = 32767


@dataclass(frozen=True)
class MessageRanges:
    """Ranges ±R of the int16 format, per block of the message.

    Parameters
    ----------
    position : float
        |χ̂| entries 0–2 (x, y in m, ψ in rad) (default 1000: step 0.031 m).
    velocity : float
        |χ̂| entries 3–5 (u, v in m/s, r in rad/s) (default 100: step 3.1 mm/s).
    A_hat : float
        |Â_0| entries (default 10: step 3.1e-4; covers ω up to about 3 rad/s in A0).
    chi_hat_dot : float
        |χ̂̇| entries (default 100).
    """

    position: float = 1000.0
    velocity: float = 100.0
    A_hat: float = 10.0
    chi_hat_dot: float = 100.0

    def __post_init__(self):
        for name in ("position", "velocity", "A_hat", "chi_hat_dot"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ScenarioError(f"comms.ranges.{name}", f"must be a finite number > 0, got {v!r}")

    def vector(self) -> np.ndarray:
        """R for each of the 48 entries of the message (a fresh array)."""
        return _range_vector(self).copy()


@dataclass(frozen=True)
class QuantSettings:
    """How the message is put on the wire.

    Parameters
    ----------
    format : {"float64", "float32", "int16"}
        Number format (default ``"float64"``: exact, today's behaviour).
    ranges : MessageRanges
        Ranges of the int16 format (ignored by the float formats).
    """

    format: str = "float64"
    ranges: MessageRanges = MessageRanges()

    def __post_init__(self):
        if self.format not in FORMATS:
            raise ScenarioError("comms.format", f"must be one of {', '.join(FORMATS)}, got {self.format!r}")


@dataclass(frozen=True)
class Packet:
    """A decoded packet: header fields and the 48 numbers as float64."""

    sender: int
    sequence: int
    stamp: float
    format: str
    message: np.ndarray


def payload_bytes(fmt: str, n: int = MESSAGE_SIZE) -> int:
    """Bytes of ``n`` numbers in format ``fmt``."""
    return FORMATS[fmt] * n


def message_bytes(fmt: str, n: int = MESSAGE_SIZE) -> int:
    """Bytes of one packet: header plus payload (392 / 200 / 104 for 48 numbers)."""
    return HEADER_BYTES + payload_bytes(fmt, n)


def quantize(msg: np.ndarray, settings: QuantSettings = QuantSettings()) -> tuple[np.ndarray, int]:
    """The message as the receiver sees it, and how many entries saturated (int16 only).

    Parameters
    ----------
    msg : (48,) array, or (48, k): k messages, one per column
    settings : QuantSettings

    Returns
    -------
    (numpy.ndarray, int)
        Decoded float64 values (the shape of ``msg``) and the number of clipped entries.
    """
    return _quantizer(settings)(msg)


class Quantizer:
    """:func:`quantize` for one :class:`QuantSettings`, its ranges looked up once (the
    engine's link events quantise every send instant's messages with one).

    Parameters
    ----------
    settings : QuantSettings
    """

    def __init__(self, settings: QuantSettings = QuantSettings()):
        self.format = settings.format
        R = _range_vector(settings.ranges)
        self._R = (R, R[:, None])
        self._step = (R / _QMAX, (R / _QMAX)[:, None])  # a decoded integer's value

    def __call__(self, msg: np.ndarray) -> tuple[np.ndarray, int]:
        """(decoded messages, clipped entries) of a (48,) or (48, k) ``msg``."""
        m = np.asarray(msg, float)
        m = m.reshape(MESSAGE_SIZE) if m.ndim < 2 else m.reshape(MESSAGE_SIZE, -1)
        if self.format == "float64":
            return m.copy(), 0
        if self.format == "float32":
            return m.astype(np.float32).astype(float), 0
        R, step = self._R[m.ndim - 1], self._step[m.ndim - 1]
        # the integers of _to_int16, kept as floats (exact: |q| <= 32767), in place; the
        # bounds one at a time (np.clip's wrapper costs more than the two ufuncs)
        q = m / R
        q *= _QMAX
        np.rint(q, out=q)
        np.maximum(q, -_QMAX, out=q)
        np.minimum(q, _QMAX, out=q)
        q *= step
        return q, int(np.count_nonzero(np.abs(m) > R))


@functools.lru_cache(maxsize=16)
def _quantizer(settings: QuantSettings) -> Quantizer:
    return Quantizer(settings)


@functools.lru_cache(maxsize=16)
def _range_vector(r: "MessageRanges") -> np.ndarray:
    return np.concatenate([np.full(3, r.position), np.full(3, r.velocity),
                           np.full(36, r.A_hat), np.full(6, r.chi_hat_dot)])


def _to_int16(m: np.ndarray, R: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(m / R * _QMAX), -_QMAX, _QMAX).astype(np.int16)


def error_bound(msg: np.ndarray, settings: QuantSettings = QuantSettings()) -> np.ndarray:
    """Largest |decoded − msg| per entry for values inside the format's range.

    float64: 0; float32: 2⁻²⁴·|v| (half an ulp, normal numbers); int16: R / (2·32767).
    """
    m = np.asarray(msg, float).reshape(MESSAGE_SIZE)
    if settings.format == "float64":
        return np.zeros(MESSAGE_SIZE)
    if settings.format == "float32":
        return np.abs(m) * 2.0 ** -24
    return settings.ranges.vector() / (2 * _QMAX)


def encode(msg: np.ndarray, sender: int, sequence: int, stamp: float,
           settings: QuantSettings = QuantSettings()) -> bytes:
    """The packet bytes: header then the 48 numbers, little-endian.

    Parameters
    ----------
    msg : (48,) array
    sender : int
        Node id, 0..255.
    sequence : int
        Packet counter (modulo 65536).
    stamp : float
        Send time, s (stored in whole milliseconds modulo 2³²).
    settings : QuantSettings
    """
    m = np.asarray(msg, float).reshape(MESSAGE_SIZE)
    head = struct.pack(HEADER_FORMAT, int(sender), _FORMAT_ID[settings.format],
                       int(sequence) % 65536, int(round(stamp * 1000.0)) % 2 ** 32)
    if settings.format == "int16":
        body = _to_int16(m, settings.ranges.vector()).astype("<i2").tobytes()
    else:
        body = m.astype(_DTYPE[settings.format]).tobytes()
    return head + body


def decode(data: bytes, settings: QuantSettings = QuantSettings()) -> Packet:
    """Inverse of :func:`encode` (the ranges must be the sender's)."""
    sender, fid, seq, ms = struct.unpack_from(HEADER_FORMAT, data)
    fmt = {v: k for k, v in _FORMAT_ID.items()}.get(fid)
    if fmt is None:
        raise ValueError(f"unknown message format id {fid}")
    if len(data) != message_bytes(fmt):
        raise ValueError(f"a {fmt} packet has {message_bytes(fmt)} bytes, got {len(data)}")
    vals = np.frombuffer(data, dtype=_DTYPE[fmt], offset=HEADER_BYTES).astype(float)
    if fmt == "int16":
        vals = vals * (settings.ranges.vector() / _QMAX)
    return Packet(sender, seq, ms / 1000.0, fmt, vals)


@dataclass(frozen=True)
class BitRateRow:
    """One row of :class:`BitRateTable`."""

    format: str
    packet_bytes: int
    period: float
    per_agent_bps: float
    total_bps: float


@dataclass(frozen=True)
class BitRateTable:
    """Bit rates of the scheme's messages per format and broadcast period."""

    n_senders: int
    rows: tuple[BitRateRow, ...]

    def format_text(self) -> str:
        """A Markdown table (bytes, period, bit/s per agent, bit/s on the shared channel)."""
        L = ["| format | bytes/packet | period (s) | bit/s per agent | bit/s, all "
             f"{self.n_senders} agents |", "|---|---:|---:|---:|---:|"]
        for r in self.rows:
            L.append(f"| {r.format} | {r.packet_bytes} | {r.period:g} | {r.per_agent_bps:.1f} "
                     f"| {r.total_bps:.1f} |")
        return "\n".join(L)


def bitrate_table(n_senders: int, periods: tuple[float, ...] = (1.0, 2.0, 5.0, 10.0),
                  formats: tuple[str, ...] = tuple(FORMATS)) -> BitRateTable:
    """Bit rate = packet bytes × 8 × (1 / period) × senders, for each format and period.

    Parameters
    ----------
    n_senders : int
        Number of broadcasting agents (the channel carries all of them, e.g. under TDMA).
    periods : tuple of float
        Broadcast periods, s (> 0).
    formats : tuple of str
        Wire formats.
    """
    rows = []
    for fmt in formats:
        if fmt not in FORMATS:
            raise ScenarioError("comms.format", f"must be one of {', '.join(FORMATS)}, got {fmt!r}")
        b = message_bytes(fmt)
        for T in periods:
            if not T > 0:
                raise ScenarioError("comms.periods", f"must be > 0 for a bit rate, got {T!r}")
            per = 8.0 * b / T
            rows.append(BitRateRow(fmt, b, float(T), per, per * n_senders))
    return BitRateTable(int(n_senders), tuple(rows))


def int16_message_function(ranges: MessageRanges = MessageRanges(),
                           name: str = "fl_message_int16") -> "casadi.Function":  # noqa: F821
    """The int16 wire format of the step's message as a CasADi Function (for C code generation).

    ``fl_message_int16(msg[48]) -> (code[48], decoded[48], clipped)``: ``code`` the int16
    values clip(round(msg / R · 32767), ±32767) (as reals; a C caller casts them to
    ``int16_t``; round half up, where :func:`quantize` rounds half to even: the two differ
    only on exact ties), ``decoded`` code · R / 32767 (what the receiver uses) and
    ``clipped`` the number of entries outside ±R. The packet is :data:`HEADER_BYTES` + 96
    bytes (:func:`message_bytes`); float32 needs no function (a cast, the ``_f32`` build).
    """
    import casadi as ca

    m = ca.SX.sym("msg", MESSAGE_SIZE)
    R = ca.DM(ranges.vector())
    code = ca.fmin(ca.fmax(ca.floor(m / R * _QMAX + 0.5), -_QMAX), _QMAX)
    clipped = ca.sum1(ca.fabs(m) > R)
    return ca.Function(name, [m], [code, code * (R / _QMAX), clipped], ["msg"],
                       ["code", "decoded", "clipped"])


__all__ += ["int16_message_function"]
