"""The firmware's wire format: C that packs and unpacks the observer message (``fl_wire.c/.h``).

The acoustic link (docs/comms.md) carries the 48-number message ``[χ̂ (6), vec Â (36), χ̂̇ (6)]``
of the observer (3)(4) (Remark 5: only estimates cross the network) in one of three formats
(:mod:`formlearn_sym.comms.quantize`). This module renders hand-written, embedded-style C99
for them (the templates ``fl_wire.h.j2`` and ``fl_wire.c.j2``), byte for byte the layout of :func:`~formlearn_sym.comms.quantize.encode` /
:func:`~formlearn_sym.comms.quantize.decode`:

=========  =====  ====================================================================
offset     bytes  field
=========  =====  ====================================================================
0          1      sender id (uint8)
1          1      format id (uint8: 0 float64, 1 float32, 2 int16)
2          2      sequence number (uint16, little-endian, modulo 65536)
4          4      send time stamp in whole milliseconds (uint32, little-endian, modulo 2³²,
                  rounded half to even as Python's ``round``)
8          8·48   float64: IEEE 754 binary64, little-endian (392 bytes in all)
           4·48   float32: binary32 (round to nearest), little-endian (200 bytes)
           2·48   int16: q = clip(rint(v / R · 32767), ±32767), little-endian (104 bytes)
=========  =====  ====================================================================

Bytes are written with shifts, so the output does not depend on the target's endianness.
No allocation, no static mutable state, no work arrays (the packers stream into the caller's
buffer); the int16 ranges R (the scenario's ``[comms.ranges]``) and the decoding steps
R / 32767 are ``const`` tables whose literals are Python's shortest round-trip ``repr`` of
the same doubles :mod:`~formlearn_sym.comms.quantize` uses, so the C decode equals the Python
decode exactly. The int16 rounding is ``rint`` (round half to even in the default rounding
mode, as ``numpy.rint``); build without ``-ffast-math``.
"""

from __future__ import annotations

from ..comms.quantize import FORMATS, HEADER_BYTES, MessageRanges, _FORMAT_ID, _QMAX, message_bytes
from ..errors import ScenarioError
from ..upper.observer import MESSAGE_SIZE
from .render import render

__all__ = ["WIRE_UNIT", "wire_sources", "wire_manifest"]

#: Name of the C unit (``fl_wire.c`` / ``fl_wire.h``).
WIRE_UNIT = "fl_wire"


def _rows(values) -> list[list[str]]:
    """The shortest round-trip literals of ``values``, six to a row of a C table."""
    vals = [repr(float(v)) for v in values]
    return [vals[k:k + 6] for k in range(0, len(vals), 6)]


def wire_sources(fmt: str = "float64", ranges: MessageRanges = MessageRanges(),
                 scenario_name: str = "") -> dict[str, bytes]:
    """``fl_wire.h`` and ``fl_wire.c`` for the message formats.

    Parameters
    ----------
    fmt : {"float64", "float32", "int16"}
        The scenario's format (``comms.format``): ``FL_MSG_FORMAT``, ``FL_MSG_BYTES`` and
        ``fl_msg_pack`` use it; the three per-format packers are always emitted.
    ranges : MessageRanges
        The int16 ranges ±R per block (``[comms.ranges]``).
    scenario_name : str
        Recorded in the header comment (printable ASCII only is written).

    Returns
    -------
    dict
        ``{"fl_wire.h": bytes, "fl_wire.c": bytes}``, deterministic.
    """
    if fmt not in FORMATS:
        raise ScenarioError("comms.format", f"must be one of {', '.join(FORMATS)}, got {fmt!r}")
    R = ranges.vector()
    step = R / _QMAX  # the same division quantize.decode performs
    data = {
        "scenario_name": "".join(c if " " <= c <= "~" and c not in "*/" else "?"
                                 for c in scenario_name)[:120],
        "fmt": fmt, "n_numbers": MESSAGE_SIZE, "header_bytes": HEADER_BYTES, "qmax": _QMAX,
        "format_id": dict(_FORMAT_ID), "packet_bytes": {f: message_bytes(f) for f in FORMATS},
        "range_rows": _rows(R), "step_rows": _rows(step),
    }
    return {f"{WIRE_UNIT}.{ext}": render(f"{WIRE_UNIT}.{ext}.j2", **data).encode() for ext in ("h", "c")}


def wire_manifest(fmt: str, ranges: MessageRanges) -> dict:
    """The manifest entry of the wire unit: format, packet bytes per format, the int16 ranges."""
    return {"unit": WIRE_UNIT, "format": fmt,
            "packet_bytes": {f: message_bytes(f) for f in FORMATS},
            "header_bytes": HEADER_BYTES,
            "int16_ranges": {"position": ranges.position, "velocity": ranges.velocity,
                             "A_hat": ranges.A_hat, "chi_hat_dot": ranges.chi_hat_dot}}


class _CPacket:  # built lazily (ctypes imported only when a library is loaded)
    cls = None

    @classmethod
    def get(cls):
        if cls.cls is None:
            import ctypes

            class Packet(ctypes.Structure):
                _fields_ = [("sender", ctypes.c_uint8), ("format", ctypes.c_uint8),
                            ("sequence", ctypes.c_uint16), ("stamp_ms", ctypes.c_uint32),
                            ("stamp", ctypes.c_double), ("msg", ctypes.c_double * MESSAGE_SIZE)]
            cls.cls = Packet
        return cls.cls


class WireLibrary:
    """The compiled ``fl_wire`` unit, called through ctypes (the tests and the SIL).

    Parameters
    ----------
    path : str or Path
        Shared library built from ``fl_wire.c`` (:func:`build_wire_library`).
    """

    def __init__(self, path):
        import ctypes

        self.path = str(path)
        self._lib = lib = ctypes.CDLL(self.path)
        P = ctypes.POINTER
        for fmt in FORMATS:
            f = getattr(lib, f"fl_msg_pack_{fmt}")
            f.argtypes = [P(ctypes.c_double), ctypes.c_uint8, ctypes.c_uint16, ctypes.c_double,
                          P(ctypes.c_uint8)]
            f.restype = ctypes.c_int
        lib.fl_msg_unpack.argtypes = [P(ctypes.c_uint8), ctypes.c_size_t, P(_CPacket.get())]
        lib.fl_msg_unpack.restype = ctypes.c_int

    def pack(self, fmt: str, msg, sender: int, sequence: int, stamp: float) -> tuple[bytes, int]:
        """``fl_msg_pack_<fmt>``: the packet bytes and the number of clipped entries."""
        import ctypes

        import numpy as np

        buf = (ctypes.c_uint8 * message_bytes(fmt))()
        m = np.ascontiguousarray(np.asarray(msg, float).reshape(MESSAGE_SIZE))
        n = getattr(self._lib, f"fl_msg_pack_{fmt}")(
            m.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), int(sender), int(sequence) % 65536,
            float(stamp), buf)
        return bytes(buf), int(n)

    def unpack(self, data: bytes):
        """``fl_msg_unpack``: (return code, the C packet struct)."""
        import ctypes

        buf = (ctypes.c_uint8 * len(data)).from_buffer_copy(data)
        p = _CPacket.get()()
        return int(self._lib.fl_msg_unpack(buf, len(data), ctypes.byref(p))), p


def build_wire_library(directory, fmt: str = "float64",
                       ranges: MessageRanges = MessageRanges()) -> WireLibrary:
    """Write ``fl_wire.c/.h`` for (fmt, ranges) into ``directory`` and build it (gcc, strict flags)."""
    from pathlib import Path

    from .build import build_shared

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for name, data in wire_sources(fmt, ranges).items():
        (d / name).write_bytes(data)
    return WireLibrary(build_shared(d, [WIRE_UNIT], out=d / f"lib{WIRE_UNIT}.so"))


__all__ += ["WireLibrary", "build_wire_library"]
