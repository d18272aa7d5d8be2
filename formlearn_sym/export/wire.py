"""The firmware's wire format: C that packs and unpacks the observer message (``fl_wire.c/.h``).

The acoustic link (docs/comms.md) carries the 48-number message ``[χ̂ (6), vec Â (36), χ̂̇ (6)]``
of the observer (3)(4) (Remark 5: only estimates cross the network) in one of three formats
(:mod:`formlearn_sym.comms.quantize`). This module renders hand-written, embedded-style C99
for them, byte for byte the layout of :func:`~formlearn_sym.comms.quantize.encode` /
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
from ..upper.observer import MESSAGE_SIZE

__all__ = ["WIRE_UNIT", "wire_sources", "wire_manifest"]

#: Name of the C unit (``fl_wire.c`` / ``fl_wire.h``).
WIRE_UNIT = "fl_wire"


def _table(values) -> str:
    rows = []
    vals = [repr(float(v)) for v in values]
    for k in range(0, len(vals), 6):
        rows.append("  " + ", ".join(vals[k:k + 6]))
    return ",\n".join(rows)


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
        from ..errors import ScenarioError

        raise ScenarioError("comms.format", f"must be one of {', '.join(FORMATS)}, got {fmt!r}")
    R = ranges.vector()
    step = R / _QMAX  # the same division quantize.decode performs
    name = "".join(c if " " <= c <= "~" and c not in "*/" else "?" for c in scenario_name)[:120]
    F = fmt.upper()
    h = f"""/* Wire format of the observer message (formlearn_sym, generated; docs/comms.md).
 * Scenario: {name}
 * Packet = 8-byte header (sender uint8, format uint8, sequence uint16 LE, stamp ms uint32 LE)
 * + the 48 numbers [chi_hat (6), vec A_hat (36, column-major), chi_hat_dot (6)], little-endian,
 * identical to formlearn_sym.comms.quantize.encode/decode. No allocation, no mutable state. */
#ifndef FL_WIRE_H
#define FL_WIRE_H

#include <stddef.h>
#include <stdint.h>

#define FL_MSG_NUMBERS {MESSAGE_SIZE}
#define FL_MSG_HEADER_BYTES {HEADER_BYTES}
#define FL_MSG_FORMAT_FLOAT64 {_FORMAT_ID["float64"]}
#define FL_MSG_FORMAT_FLOAT32 {_FORMAT_ID["float32"]}
#define FL_MSG_FORMAT_INT16 {_FORMAT_ID["int16"]}
#define FL_MSG_BYTES_FLOAT64 {message_bytes("float64")}
#define FL_MSG_BYTES_FLOAT32 {message_bytes("float32")}
#define FL_MSG_BYTES_INT16 {message_bytes("int16")}
#define FL_MSG_MAX_BYTES FL_MSG_BYTES_FLOAT64
#define FL_MSG_INT16_QMAX {_QMAX}

/* The scenario's format (comms.format = "{fmt}"): the size of its packet in bytes. */
#define FL_MSG_FORMAT FL_MSG_FORMAT_{F}
#define FL_MSG_BYTES FL_MSG_BYTES_{F}

/* fl_msg_unpack return codes */
#define FL_MSG_OK 0
#define FL_MSG_ERR_FORMAT (-1)
#define FL_MSG_ERR_LENGTH (-2)

/* A decoded packet. */
typedef struct {{
  uint8_t sender;
  uint8_t format;
  uint16_t sequence;
  uint32_t stamp_ms;
  double stamp;                 /* stamp_ms / 1000, s */
  double msg[FL_MSG_NUMBERS];   /* the 48 numbers as the receiver uses them */
}} fl_msg_packet;

/* int16 ranges R per entry (comms.ranges) and decoding steps R / 32767. */
extern const double fl_msg_int16_range[FL_MSG_NUMBERS];
extern const double fl_msg_int16_step[FL_MSG_NUMBERS];

/* Send time in s -> the header's stamp: rint(stamp * 1000) modulo 2^32. */
uint32_t fl_msg_stamp_ms(double stamp);

/* Pack msg into out (FL_MSG_BYTES_<FORMAT> bytes). The int16 packer returns the number of
 * entries outside +-R (clipped to +-32767), the float packers 0. */
int fl_msg_pack_float64(const double msg[FL_MSG_NUMBERS], uint8_t sender, uint16_t sequence,
                        double stamp, uint8_t out[FL_MSG_BYTES_FLOAT64]);
int fl_msg_pack_float32(const double msg[FL_MSG_NUMBERS], uint8_t sender, uint16_t sequence,
                        double stamp, uint8_t out[FL_MSG_BYTES_FLOAT32]);
int fl_msg_pack_int16(const double msg[FL_MSG_NUMBERS], uint8_t sender, uint16_t sequence,
                      double stamp, uint8_t out[FL_MSG_BYTES_INT16]);
/* The scenario's format (FL_MSG_FORMAT). */
int fl_msg_pack(const double msg[FL_MSG_NUMBERS], uint8_t sender, uint16_t sequence,
                double stamp, uint8_t out[FL_MSG_BYTES]);

/* Unpack a packet of len bytes of any format (read from its format byte): FL_MSG_OK, or
 * FL_MSG_ERR_FORMAT (unknown format id) / FL_MSG_ERR_LENGTH (len is not that format's size),
 * out then untouched. */
int fl_msg_unpack(const uint8_t *data, size_t len, fl_msg_packet *out);

#endif /* FL_WIRE_H */
"""
    c = f"""/* Wire format of the observer message (formlearn_sym, generated; see fl_wire.h). */
#include <math.h>
#include <string.h>

#include "fl_wire.h"

const double fl_msg_int16_range[FL_MSG_NUMBERS] = {{
{_table(R)}
}};

const double fl_msg_int16_step[FL_MSG_NUMBERS] = {{
{_table(step)}
}};

static void put_u16(uint8_t *p, uint16_t v) {{
  p[0] = (uint8_t)(v & 0xFFu);
  p[1] = (uint8_t)(v >> 8);
}}

static void put_u32(uint8_t *p, uint32_t v) {{
  int k;
  for (k = 0; k < 4; ++k) p[k] = (uint8_t)((v >> (8 * k)) & 0xFFu);
}}

static uint16_t get_u16(const uint8_t *p) {{
  return (uint16_t)((uint16_t)p[0] | (uint16_t)((uint16_t)p[1] << 8));
}}

static uint32_t get_u32(const uint8_t *p) {{
  return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}}

uint32_t fl_msg_stamp_ms(double stamp) {{
  /* int64 then uint32: the conversion to unsigned is modulo 2^32, as Python's % 2**32 */
  return (uint32_t)(int64_t)rint(stamp * 1000.0);
}}

static void put_header(uint8_t *out, uint8_t sender, uint8_t format, uint16_t sequence,
                       double stamp) {{
  out[0] = sender;
  out[1] = format;
  put_u16(out + 2, sequence);
  put_u32(out + 4, fl_msg_stamp_ms(stamp));
}}

int fl_msg_pack_float64(const double msg[FL_MSG_NUMBERS], uint8_t sender, uint16_t sequence,
                        double stamp, uint8_t out[FL_MSG_BYTES_FLOAT64]) {{
  int k, b;
  uint64_t u;
  put_header(out, sender, FL_MSG_FORMAT_FLOAT64, sequence, stamp);
  for (k = 0; k < FL_MSG_NUMBERS; ++k) {{
    memcpy(&u, &msg[k], sizeof u);
    for (b = 0; b < 8; ++b) out[FL_MSG_HEADER_BYTES + 8 * k + b] = (uint8_t)((u >> (8 * b)) & 0xFFu);
  }}
  return 0;
}}

int fl_msg_pack_float32(const double msg[FL_MSG_NUMBERS], uint8_t sender, uint16_t sequence,
                        double stamp, uint8_t out[FL_MSG_BYTES_FLOAT32]) {{
  int k;
  float f;
  uint32_t u;
  put_header(out, sender, FL_MSG_FORMAT_FLOAT32, sequence, stamp);
  for (k = 0; k < FL_MSG_NUMBERS; ++k) {{
    f = (float)msg[k]; /* round to nearest; |v| beyond FLT_MAX is not representable */
    memcpy(&u, &f, sizeof u);
    put_u32(out + FL_MSG_HEADER_BYTES + 4 * k, u);
  }}
  return 0;
}}

int fl_msg_pack_int16(const double msg[FL_MSG_NUMBERS], uint8_t sender, uint16_t sequence,
                      double stamp, uint8_t out[FL_MSG_BYTES_INT16]) {{
  int k, clipped = 0;
  double x;
  long q;
  put_header(out, sender, FL_MSG_FORMAT_INT16, sequence, stamp);
  for (k = 0; k < FL_MSG_NUMBERS; ++k) {{
    if (fabs(msg[k]) > fl_msg_int16_range[k]) ++clipped;
    x = msg[k] / fl_msg_int16_range[k] * (double)FL_MSG_INT16_QMAX;
    if (x != x) {{
      q = 0; /* NaN: sent as 0 */
    }} else {{
      x = rint(x);
      if (x > (double)FL_MSG_INT16_QMAX) x = (double)FL_MSG_INT16_QMAX;
      if (x < -(double)FL_MSG_INT16_QMAX) x = -(double)FL_MSG_INT16_QMAX;
      q = (long)x;
    }}
    put_u16(out + FL_MSG_HEADER_BYTES + 2 * k, (uint16_t)(q < 0 ? q + 65536L : q));
  }}
  return clipped;
}}

int fl_msg_pack(const double msg[FL_MSG_NUMBERS], uint8_t sender, uint16_t sequence,
                double stamp, uint8_t out[FL_MSG_BYTES]) {{
  return fl_msg_pack_{fmt}(msg, sender, sequence, stamp, out);
}}

int fl_msg_unpack(const uint8_t *data, size_t len, fl_msg_packet *out) {{
  int k, b;
  size_t need;
  uint8_t fmt;
  if (len < FL_MSG_HEADER_BYTES) return FL_MSG_ERR_LENGTH;
  fmt = data[1];
  if (fmt == FL_MSG_FORMAT_FLOAT64) need = FL_MSG_BYTES_FLOAT64;
  else if (fmt == FL_MSG_FORMAT_FLOAT32) need = FL_MSG_BYTES_FLOAT32;
  else if (fmt == FL_MSG_FORMAT_INT16) need = FL_MSG_BYTES_INT16;
  else return FL_MSG_ERR_FORMAT;
  if (len != need) return FL_MSG_ERR_LENGTH;
  out->sender = data[0];
  out->format = fmt;
  out->sequence = get_u16(data + 2);
  out->stamp_ms = get_u32(data + 4);
  out->stamp = (double)out->stamp_ms / 1000.0;
  for (k = 0; k < FL_MSG_NUMBERS; ++k) {{
    const uint8_t *p = data + FL_MSG_HEADER_BYTES;
    if (fmt == FL_MSG_FORMAT_FLOAT64) {{
      uint64_t u = 0;
      double v;
      for (b = 0; b < 8; ++b) u |= (uint64_t)p[8 * k + b] << (8 * b);
      memcpy(&v, &u, sizeof v);
      out->msg[k] = v;
    }} else if (fmt == FL_MSG_FORMAT_FLOAT32) {{
      uint32_t u = get_u32(p + 4 * k);
      float f;
      memcpy(&f, &u, sizeof f);
      out->msg[k] = (double)f;
    }} else {{
      uint16_t u = get_u16(p + 2 * k);
      long q = u >= 32768u ? (long)u - 65536L : (long)u;
      out->msg[k] = (double)q * fl_msg_int16_step[k];
    }}
  }}
  return FL_MSG_OK;
}}
"""
    return {f"{WIRE_UNIT}.h": h.encode(), f"{WIRE_UNIT}.c": c.encode()}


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
