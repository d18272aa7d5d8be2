"""The firmware's wire format (issue 16): ``fl_wire.c`` packs the bytes ``comms.quantize.encode``
writes and unpacks them as ``decode`` does.

The C is compiled with the export's strict flags (gcc, ``-std=c99 -Werror -pedantic``) into a
shared library and called through ctypes on random messages; bytes are compared exactly
(``==`` on ``bytes``: the format is a byte layout, there is no tolerance to give).
"""

from __future__ import annotations

import ctypes
import json
import shutil

import numpy as np
import pytest

from formlearn_sym.comms.quantize import (FORMATS, MessageRanges, QuantSettings, decode, encode,
                                          error_bound, message_bytes, quantize)
from formlearn_sym.errors import ScenarioError
from formlearn_sym.export.build import allocation_symbols, compile_objects
from formlearn_sym.export.codegen import generate
from formlearn_sym.export.wire import build_wire_library, wire_sources

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")

#: Non-default ranges, so that the test sees the scenario's ranges reach the C tables.
RANGES = MessageRanges(position=250.0, velocity=20.0, A_hat=3.0, chi_hat_dot=40.0)


@pytest.fixture(scope="module")
def wire(tmp_path_factory):
    d = tmp_path_factory.mktemp("wire")
    lib = build_wire_library(d, "int16", RANGES)
    lib.dir = d
    return lib


def _c_pack(lib, fmt, msg, sender, seq, stamp):
    return lib.pack(fmt, msg, sender, seq, stamp)


def _c_unpack(lib, data):
    return lib.unpack(data)


def _messages(seed: int, n: int = 40) -> np.ndarray:
    """Random messages: most entries inside ±R, a few up to 1.5 R (clipped by int16), and
    exact int16 ties v = (q + 1/2)·R/32767 (the C must round them half to even, as numpy)."""
    rng = np.random.default_rng(seed)
    R = RANGES.vector()
    M = rng.uniform(-1.0, 1.0, (n, 48)) * R * rng.choice([0.01, 0.5, 1.0, 1.5], (n, 1))
    for row, q in enumerate(range(-5, 5)):  # the first 10 rows: ties where they are exact
        v = (q + 0.5) * (R / 32767)
        M[row] = np.where(v / R * 32767 == q + 0.5, v, M[row])
    return M


@pytest.mark.parametrize("fmt", list(FORMATS))
@pytest.mark.parametrize("seed", [0, 1])
def test_c_packer_writes_the_python_bytes(wire, fmt, seed):
    qs = QuantSettings(fmt, RANGES)
    rng = np.random.default_rng(100 + seed)
    M = _messages(seed)
    for k, msg in enumerate(M):
        sender, seq = int(rng.integers(0, 256)), int(rng.integers(0, 65536))
        # stamps to 49 days (uint32 ms wraps at 49.7 days), some on exact half milliseconds
        stamp = float(rng.uniform(0, 4.2e6)) if k % 3 else (int(rng.integers(0, 10 ** 6)) + 0.5) / 1000
        data, clipped = _c_pack(wire, fmt, msg, sender, seq, stamp)
        assert len(data) == message_bytes(fmt)
        assert data == encode(msg, sender, seq, stamp, qs), (fmt, k)
        assert clipped == (quantize(msg, qs)[1] if fmt == "int16" else 0)
        ret, p = _c_unpack(wire, data)
        assert ret == 0
        py = decode(data, qs)
        assert (p.sender, p.sequence, p.format) == (py.sender, py.sequence, list(FORMATS).index(fmt))
        assert p.stamp == py.stamp  # the same division ms / 1000
        # the C decode is the Python decode, bit for bit (same literals, same operations)
        np.testing.assert_array_equal(np.array(p.msg), py.message)
        # and the round trip stays within the format's bound inside the ranges (int16: R/65534)
        inside = np.abs(msg) <= RANGES.vector()
        err = np.abs(np.array(p.msg) - msg)
        # slack: msg and the decoded q·(R/32767) each carry one rounding (≤ 2^-53·R), which
        # matters only on exact ties, where the error is the bound itself
        slack = 4 * np.finfo(float).eps * RANGES.vector() if fmt == "int16" else 0.0
        assert np.all(err[inside] <= (error_bound(msg, qs) + slack)[inside])


def test_int16_ties_round_half_to_even(wire):
    # exact ties v/R·32767 = q + 1/2 (R = 250 m, the position range): rint sends the even
    # neighbour (0.5 -> 0, 1.5 -> 2, -0.5 -> 0, -1.5 -> -2), where floor(x + 1/2) would not
    R = RANGES.position
    ties = [q + 0.5 for q in range(-60, 60) if (q + 0.5) * (R / 32767) / R * 32767 == q + 0.5]
    assert len(ties) >= 10
    ties = ties[:48]
    msg = np.zeros(48)
    msg[:len(ties)] = np.array(ties) * (R / 32767)
    qs = QuantSettings("int16", MessageRanges(R, R, R, R))
    src = wire_sources("int16", qs.ranges)
    assert "250.0" in src["fl_wire.c"].decode()
    data = encode(msg, 1, 2, 3.0, qs)
    q = np.frombuffer(data, "<i2", offset=8)[:len(ties)]
    even = [int(t - 0.5) if int(t - 0.5) % 2 == 0 else int(t + 0.5) for t in ties]
    np.testing.assert_array_equal(q, even)
    # and the C library (ranges 250 m for positions) writes the same codes
    m = np.zeros(48)
    m[:3] = msg[:3]
    cdata, _ = _c_pack(wire, "int16", m, 1, 2, 3.0)
    np.testing.assert_array_equal(np.frombuffer(cdata, "<i2", offset=8)[:3], even[:3])


def test_header_layout_by_hand(wire):
    # sender 7, format int16 (2), sequence 0x1234, stamp 1.5 s = 1500 ms = 0x000005DC
    data, _ = _c_pack(wire, "int16", np.zeros(48), 7, 0x1234, 1.5)
    assert data[:8] == bytes([7, 2, 0x34, 0x12, 0xDC, 0x05, 0x00, 0x00])
    # a clipped entry: +2R -> +32767 = 0xFF 0x7F, -2R -> -32767 = 0x01 0x80
    msg = np.zeros(48)
    msg[0], msg[1] = 2 * RANGES.position, -2 * RANGES.position
    data, clipped = _c_pack(wire, "int16", msg, 0, 0, 0.0)
    assert data[8:12] == bytes([0xFF, 0x7F, 0x01, 0x80]) and clipped == 2
    # the scenario's format: fl_msg_pack is the int16 packer here
    buf = (ctypes.c_uint8 * 104)()
    m = np.ascontiguousarray(msg)
    f = wire._lib.fl_msg_pack
    f.argtypes = wire._lib.fl_msg_pack_int16.argtypes
    f(m.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), 0, 0, 0.0, buf)
    assert bytes(buf) == data


@pytest.mark.parametrize("data,code", [
    (bytes(8), -2),                           # a float64 header with no payload
    (bytes([0, 9]) + bytes(102), -1),          # unknown format id 9
    (bytes([0, 2]) + bytes(101), -2),          # int16 packet one byte short
    (bytes(3), -2),                            # shorter than a header
])
def test_unpack_refuses_bad_packets(wire, data, code):
    assert _c_unpack(wire, data)[0] == code


def test_header_defines_sizes_and_no_allocation(wire):
    h = (wire.dir / "fl_wire.h").read_text()
    for fmt in FORMATS:
        assert f"#define FL_MSG_BYTES_{fmt.upper()} {message_bytes(fmt)}" in h
    assert "#define FL_MSG_BYTES FL_MSG_BYTES_INT16" in h
    obj = compile_objects([wire.dir / "fl_wire.c"], wire.dir / "obj")[0]
    assert allocation_symbols(obj) == set()


def test_wire_sources_refuses_unknown_format():
    with pytest.raises(ScenarioError, match="comms.format"):
        wire_sources("int8")


def test_codegen_emits_wire_only_with_comms_or_asked(scaled, tmp_path):
    base = generate(scaled, tmp_path / "default", source={"preset": "scaled"})
    assert "wire" not in base and "fl_wire.c" not in base["files"]
    sc = scaled.with_updates({"comms.periods": 1.0, "comms.format": "int16",
                              "comms.ranges.position": 250.0})
    m = generate(sc, tmp_path / "comms", source={"preset": "scaled"})
    assert m["wire"]["format"] == "int16" and m["wire"]["packet_bytes"]["int16"] == 104
    assert "#define FL_MSG_BYTES FL_MSG_BYTES_INT16" in (tmp_path / "comms" / "fl_wire.h").read_text()
    assert "250.0" in (tmp_path / "comms" / "fl_wire.c").read_text()
    # the firmware itself does not change with [comms]: every other C file is the default's
    for name, sha in base["files"].items():
        if name.endswith((".c", ".h")) and name not in ("formlearn_fw.h", "formlearn_fw_f32.h"):
            assert m["files"][name] == sha, name
    off = generate(sc, tmp_path / "off", source={"preset": "scaled"}, wire=False)
    assert "wire" not in off
    on = generate(scaled, tmp_path / "on", source={"preset": "scaled"}, wire=True)
    assert on["wire"]["format"] == "float64"
    assert json.loads((tmp_path / "on" / "manifest.json").read_text())["wire"] == on["wire"]
