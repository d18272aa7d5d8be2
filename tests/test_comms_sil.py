"""Fleet SIL with the messages routed through the [comms] link model: the compiled firmware
steps against the engine's run of the same events.

From a state on the converged formation (as tests/test_export_sil.py), 0.5 s messages,
0.25 s delay, 5 s. The SIL sees a delivery at the first step after it (at most h late), so
the difference is O(h): measured max |Δη| (zero-order hold, float64) 0.147 m at h = 10 ms
and 0.074 m at 5 ms (every delivery makes the zero-order-held reference jump; with the
propagating hold 0.97 and 0.47 mm). A sampled leader, alone: 26.7 and 13.4 mm over 3 s.
Every option at once: tests/test_sil_every_option.py.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from formlearn_sym.comms.quantize import message_bytes
from formlearn_sym.export.build import build_shared
from formlearn_sym.export.codegen import generate
from formlearn_sym.learning.knowledge import load_knowledge
from formlearn_sym.export.sil import (FirmwareLibrary, continuous_reference,
                                      network_initial_state, on_orbit_initial, run_sil,
                                      run_sil_comms)
from formlearn_sym.network.assembly import build_network
from formlearn_sym.solver.engine import simulate

REPO = Path(__file__).resolve().parents[1]
WEIGHTS = REPO / "generated" / "weights.npz"
T = 5.0

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")


@pytest.fixture(scope="module")
def lib(tmp_path_factory, scaled):
    out = tmp_path_factory.mktemp("generated")
    generate(scaled, out, weights=WEIGHTS, source={"preset": "scaled"})
    return FirmwareLibrary(build_shared(out, ["fl_firmware"]), "double")


def _comms(scaled, fmt="float64"):
    return scaled.with_updates({"comms.periods": 0.5, "comms.delay": 0.25, "comms.format": fmt})


def _hybrid(sc, init):
    x0 = network_initial_state(sc, "learning", init)
    so = dataclasses.replace(sc.solver, rtol=1e-10, atol=1e-10)
    r = simulate(build_network(sc, "learning"), T, x0=x0, settings=so)
    assert r.ok and r.stats["comms"]["deliveries"] == 50
    return r


def _diff(sil, ref):
    stride = int(round(0.1 / sil.h))
    return float(np.abs(sil.eta[::stride] - ref.eta).max())


def test_sil_with_link_model_agrees_with_hybrid_run(scaled, lib):
    W_bar = load_knowledge(WEIGHTS, scaled)
    sc = _comms(scaled)
    init = on_orbit_initial(sc, W_bar)
    ref = _hybrid(sc, init)
    r10 = run_sil_comms(sc, lib, 0.01, T, "learning", initial=init)
    r5 = run_sil_comms(sc, lib, 0.005, T, "learning", initial=init)
    d10, d5 = _diff(r10, ref), _diff(r5, ref)
    # first order in h (measured ratio 0.50) and decimetres at 10 ms (measured 0.147 m)
    assert d5 < 0.65 * d10, (d10, d5)
    assert d10 < 0.3, d10
    # the same events: 10 broadcasts of each of the 5 agents, every one delivered
    assert r10.info["packets_sent"] == 50 and r10.info["deliveries"] == 50
    assert r10.info["bytes_sent"] == 50 * message_bytes("float64") == 50 * 392


def test_sil_carries_the_quantised_bytes(scaled, lib):
    W_bar = load_knowledge(WEIGHTS, scaled)
    sc = _comms(scaled, "int16")
    init = on_orbit_initial(sc, W_bar)
    r = run_sil_comms(sc, lib, 0.01, 2.0, "learning", initial=init)
    assert r.info["format"] == "int16" and r.info["packet_bytes"] == 104
    assert r.info["bytes_sent"] == r.info["packets_sent"] * 104
    # int16 positions step 1000/32767 m: the formation still holds to decimetres
    ref = _hybrid_short(sc, init, 2.0)
    assert _diff(r, ref) < 0.3


def _hybrid_short(sc, init, duration):
    x0 = network_initial_state(sc, "learning", init)
    so = dataclasses.replace(sc.solver, rtol=1e-10, atol=1e-10)
    return simulate(build_network(sc, "learning"), duration, x0=x0, settings=so)


def test_int16_message_function_matches_quantize_and_compiles(tmp_path):
    # the CasADi form of the int16 wire format (what a C generator emits next to the step)
    # equals quantize() on random messages inside and outside the ranges (no exact ties:
    # random reals), and compiles with gcc
    import casadi as ca

    from formlearn_sym.comms.quantize import QuantSettings, int16_message_function, quantize

    f = int16_message_function()
    rng = np.random.default_rng(0)
    for scale in (1.0, 50.0, 2000.0):
        m = rng.normal(size=48) * scale
        dec, clipped = quantize(m, QuantSettings("int16"))
        out = f(msg=m)
        np.testing.assert_array_equal(np.asarray(out["decoded"]).ravel(), dec)
        assert int(out["clipped"]) == clipped
    cg = ca.CodeGenerator("fl_message_int16.c", {"with_header": True})
    cg.add(f)
    cg.generate(str(tmp_path) + "/")
    r = subprocess.run(["gcc", "-c", "-O2", str(tmp_path / "fl_message_int16.c"), "-o",
                        str(tmp_path / "q.o")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("leader", [False, True], ids=["agents", "agents+leader"])
def test_sil_with_the_generated_wire_c_is_the_python_codec(scaled, lib, tmp_path, leader):
    # the C packer/unpacker (fl_wire.c) in the loop instead of encode/decode: the same bytes
    # (tests/test_comms_wire.py), hence the same run to the last bit; the leader's packets too
    from formlearn_sym.comms.setup import comms_setup
    from formlearn_sym.export.wire import build_wire_library

    W_bar = load_knowledge(WEIGHTS, scaled)
    sc = _comms(scaled, "int16").with_updates(LEADER if leader else {})
    q = comms_setup(sc).quant
    wl = build_wire_library(tmp_path, q.format, q.ranges)
    init = on_orbit_initial(sc, W_bar)
    a = run_sil_comms(sc, lib, 0.01, 1.0, "learning", initial=init)
    b = run_sil_comms(sc, lib, 0.01, 1.0, "learning", initial=init, wire_library=wl)
    assert b.info["wire"] == "c" and a.info["wire"] == "python"
    assert b.info["bytes_sent"] == a.info["bytes_sent"] == a.info["packets_sent"] * 104
    np.testing.assert_array_equal(b.eta, a.eta)
    np.testing.assert_array_equal(b.messages, a.messages)


#: The leader alone sampled: 0.4 s broadcasts, no delay, zero-order hold (the agents' links
#: stay continuous), from converged estimates as the engine's combination tests.
LEADER = {"leader.estimates0": "converged", "comms.leader_period": 0.4}


def test_sil_with_a_sampled_leader_agrees_with_the_engine(scaled, lib):
    # the leader's message goes through the link model like the agents' (sent every 0.4 s,
    # held by agent 1 between deliveries). Measured over 3 s: max |Δη| 26.7 mm at 10 ms and
    # 13.4 mm at 5 ms (ratio 0.50: first order, each delivery seen at a step and the held
    # leader extrapolated over it by the firmware); the synchronous bus, which ignores the
    # sampling (the leader exact at every step), ends 0.46 m away
    W_bar = load_knowledge(WEIGHTS, scaled)
    sc = scaled.with_updates(LEADER)
    init = on_orbit_initial(sc, W_bar)
    ref = continuous_reference(sc, np.arange(0.0, 3.0 + 1e-9, 0.1), "learning", initial=init)
    r10 = run_sil_comms(sc, lib, 0.01, 3.0, "learning", initial=init)
    r5 = run_sil_comms(sc, lib, 0.005, 3.0, "learning", initial=init)
    d10, d5 = _diff(r10, ref["result"]), _diff(r5, ref["result"])
    assert d5 < 0.65 * d10, (d10, d5)
    assert d10 < 0.05, d10
    # the same events as the engine's: the leader's 8 broadcasts (0, 0.4, ..., 2.8 s) are the
    # only packets, every one delivered (the boot exchange is counted apart)
    eng = ref["result"].stats["comms"]
    assert r10.info["packets_sent"] == eng["sends"] == 8 and r10.info["boot_packets"] == 1
    assert r10.info["deliveries"] == eng["deliveries"] == 8
    ideal = run_sil(sc, lib, 0.01, 3.0, "learning", initial=init)
    assert _diff(ideal, ref["result"]) > 5 * d10


def test_stepped_propagating_hold_is_the_direct_one(scaled, lib):
    # the SIL's propagating hold by steps of exp(Â h) (SteppedHold) against exp(Â·age) per
    # slot and step. Exponentials, hand-counted for 1 s (0.5 s messages, 0.25 s delay): the
    # 4 boot messages of the senders that have receivers (agent 5 has none) at t = 0, one
    # exp(A0 h) (every Â is A0 on the orbit), the 4 messages stamped 0.5 s at their
    # delivery (0.75 s); the message stamped 0 s, formed from the held boot messages, has
    # the boot message's bytes (float64) and continues its propagation. Direct: one per
    # sampled slot (5) and step (101). Measured differences 1.4e-13 (messages) and 3.8e-11 m
    # (η) over 5 s: rounding only
    W_bar = load_knowledge(WEIGHTS, scaled)
    sc = scaled.with_updates({"comms.periods": 0.5, "comms.delay": 0.25, "comms.hold": "propagate"})
    init = on_orbit_initial(sc, W_bar)
    a = run_sil_comms(sc, lib, 0.01, 1.0, "learning", initial=init, stepped_hold=False)
    b = run_sil_comms(sc, lib, 0.01, 1.0, "learning", initial=init)
    assert a.info["hold_exponentials"] is None and b.info["hold_exponentials"] == 4 + 1 + 4
    np.testing.assert_allclose(b.messages, a.messages, rtol=0, atol=1e-10)
    np.testing.assert_allclose(b.eta, a.eta, rtol=0, atol=1e-9)
