"""The fleet (``formlearn fleet``): agents and plants as separate nodes exchanging packets.

* The in-process transport (no Zenoh needed): lockstep equals :func:`run_sil` bit for bit
  (learning from the scenario's start, experience on the orbit); realtime has the structure
  and bounds it must have (no latency values are asserted: they depend on the machine's
  load), and its links written as a ``[comms]`` section load as the link model.
* Over Zenoh (skipped without eclipse-zenoh): six OS processes in lockstep equal run_sil bit
  for bit; a SIGTERM to the orchestrator, or a killed node, ends every process (no orphans);
  so does a SIGKILL to the orchestrator (the nodes' parent-death signal).
* Bad input: one line and exit 2 (not a generation, no weights for experience, the port in
  use, Zenoh absent).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from timing import HANG_S

from formlearn_sym.cli.main import main
from formlearn_sym.deploy.fleet import FleetError, FleetSettings, run_fleet
from formlearn_sym.deploy.transport import zenoh_available
from formlearn_sym.export.codegen import generate

REPO = Path(__file__).resolve().parents[1]
WEIGHTS = REPO / "generated" / "weights.npz"

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")
needs_zenoh = pytest.mark.skipif(not zenoh_available(), reason="eclipse-zenoh (the deploy extra) is not installed")


@pytest.fixture(scope="module")
def gen(tmp_path_factory, scaled):
    out = tmp_path_factory.mktemp("gen")
    generate(scaled, out, weights=WEIGHTS, source={"preset": "scaled"})
    return out


@pytest.fixture(scope="module")
def gen_no_weights(tmp_path_factory, scaled):
    out = tmp_path_factory.mktemp("gen_nw")
    generate(scaled, out, source={"preset": "scaled"})
    return out


def _check_links(sm, steps):
    """Every link of the digraph and the control links, with sane counts and latencies."""
    msg = {r["link"] for r in sm["links"] if r["kind"] == "msg"}
    assert msg == {"0->1", "1->2", "1->3", "3->4", "4->5", "2->5"}
    assert len([r for r in sm["links"] if r["kind"] in ("sense", "act")]) == 10
    for r in sm["links"]:
        assert 0 <= r["received"] <= r["sent"], r
        assert r["loss"] is not None and 0.0 <= r["loss"] <= 1.0
        lat = r["latency_ms"]
        assert lat["n"] == r["received"]
        if lat["n"]:
            assert 0.0 <= lat["p50"] <= lat["p99"] <= lat["max"]
    for r in sm["links"]:
        if r["kind"] == "sense":  # one measurement per sample instant
            assert r["sent"] == steps + 1


@pytest.mark.parametrize("firmware,initial", [("learning", "scenario"), ("experience", "orbit")])
def test_inproc_lockstep_equals_run_sil_bit_for_bit(gen, firmware, initial):
    res = run_fleet(FleetSettings(generated=gen, transport="inproc", duration=0.5,
                                  firmware=firmware, initial=initial))
    sm = res.summary
    assert sm["max_abs_diff_vs_sil"] == 0.0, sm["diff_vs_sil"]
    assert set(sm["diff_vs_sil"]) == {"eta", "nu", "tau", "z1", "messages", "max"}
    assert sm["steps"] == 50 and sm["messages_lost"] == 0
    _check_links(sm, 50)
    # lockstep: every agent steps at every instant, heard every message of its neighbours
    for name, c in sm["counts"].items():
        if name != "plant":
            assert c["steps"] == 51


def test_inproc_realtime_structure_and_comms_section(gen, tmp_path):
    from formlearn_sym.comms.setup import comms_setup
    from formlearn_sym.scenario import load_scenario

    links_out = tmp_path / "links.toml"
    rc = main(["fleet", "--generated", str(gen), "--transport", "inproc", "--mode", "realtime",
               "--duration", "0.3", "--h", "0.02", "--json", "--links-out", str(links_out)])
    assert rc == 0
    res = run_fleet(FleetSettings(generated=gen, transport="inproc", mode="realtime", duration=0.3, h=0.02))
    sm = res.summary
    assert sm["max_abs_diff_vs_sil"] is None and sm["steps"] == 15
    _check_links(sm, 15)
    for name, c in sm["counts"].items():
        if name != "plant":  # an agent steps at most once per instant, skipped ones counted
            assert 1 <= c["steps"] <= 16 and c["steps"] + c.get("skipped", 0) <= 16
    assert np.all(np.isfinite(res.plant["eta"]))  # the plants ran every instant
    # the measured links, appended to a scenario, are the link model's overrides
    scen = tmp_path / "measured.toml"
    scen.write_text('preset = "scaled"\nname = "measured"\n' + links_out.read_text())
    setup = comms_setup(load_scenario(scen))
    assert setup.link_model.period(1, 5) == 0.02
    pairs = {(o.sender, o.receiver) for o in setup.link_model.overrides}
    assert pairs == {(1, 2), (1, 3), (3, 4), (4, 5), (2, 5)}  # the leader's link stays ideal


def test_uniform_fit_keeps_median_and_p99():
    from formlearn_sym.deploy.linkstats import uniform_fit

    d, j = uniform_fit(0.010, 0.012)
    # the uniform law's median and 99th percentile are the measured ones (to rounding)
    np.testing.assert_allclose([d + j / 2, d + 0.99 * j], [0.010, 0.012], rtol=1e-12)
    d, j = uniform_fit(0.001, 0.02)  # a long tail: the fixed part clipped at 0
    assert d == 0.0 and j * 0.99 == pytest.approx(0.02)


def test_bad_input_is_one_line_and_exit_2(gen_no_weights, tmp_path, capsys):
    cases = [
        (["--generated", str(tmp_path)], "not a generation"),
        (["--generated", str(gen_no_weights), "--firmware", "experience"], "needs weights"),
        (["--generated", str(gen_no_weights), "--duration", "-1"], "--duration"),
        (["--generated", str(gen_no_weights), "--links-out", str(tmp_path / "no" / "x.toml")],
         "folder does not exist"),
    ]
    for argv, text in cases:
        assert main(["fleet", "--transport", "inproc", *argv]) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and text in err[0], err


def test_zenoh_absent_is_exit_2(gen_no_weights, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "zenoh", None)  # import zenoh raises ImportError
    assert main(["fleet", "--generated", str(gen_no_weights), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "eclipse-zenoh" in err[0]


@needs_zenoh
def test_port_in_use_is_exit_2(gen_no_weights, capsys):
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        sk.listen()
        port = sk.getsockname()[1]
        assert main(["fleet", "--generated", str(gen_no_weights), "--port", str(port)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "in use" in err[0] and str(port) in err[0]


def _cli(args, **kw):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.Popen([sys.executable, "-m", "formlearn_sym.cli", "fleet", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, **kw)


def _children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is ``pid``."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _wait_for(cond, timeout: float, step: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(step)
    return cond()


@needs_zenoh
def test_zenoh_lockstep_processes_equal_run_sil(gen):
    p = _cli(["--generated", str(gen), "--duration", "0.3", "--json"])
    out, err = p.communicate(timeout=HANG_S)
    assert p.returncode == 0, err
    sm = json.loads(out)
    assert sm["transport"] == "zenoh" and sm["nodes"] == 6 and sm["processes"] == 6
    assert sm["max_abs_diff_vs_sil"] == 0.0, sm["diff_vs_sil"]
    assert sm["messages_lost"] == 0
    _check_links(sm, 30)


def _start_long_fleet(gen):
    """A lockstep fleet that would run for minutes, once its six nodes run (the CLI's
    "every node started" line on stderr)."""
    import selectors

    p = _cli(["--generated", str(gen), "--duration", "600"])
    sel = selectors.DefaultSelector()
    sel.register(p.stderr, selectors.EVENT_READ)
    deadline, seen = time.monotonic() + HANG_S, ""
    while "every node started" not in seen:
        assert time.monotonic() < deadline and p.poll() is None, seen
        if sel.select(timeout=1.0):
            seen += p.stderr.readline()
    kids = _children(p.pid)
    assert len(kids) == 6
    return p, kids


@needs_zenoh
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_to_orchestrator_ends_every_process(gen, sig):
    p, kids = _start_long_fleet(gen)
    p.send_signal(sig)
    p.wait(HANG_S)
    assert p.returncode == 128 + sig
    assert _wait_for(lambda: not any(_alive(k) for k in kids), 15), [k for k in kids if _alive(k)]


@needs_zenoh
@pytest.mark.slow
def test_killed_node_ends_the_fleet(gen):
    p, kids = _start_long_fleet(gen)
    victim = kids[2]
    os.kill(victim, signal.SIGKILL)
    out, err = p.communicate(timeout=HANG_S)
    assert p.returncode == 2
    assert "killed by SIGKILL" in err and str(victim) in err
    assert _wait_for(lambda: not any(_alive(k) for k in kids), 15)


@needs_zenoh
@pytest.mark.slow
def test_killed_orchestrator_leaves_no_orphans(gen):
    p, kids = _start_long_fleet(gen)
    p.kill()
    p.wait(HANG_S)
    # PR_SET_PDEATHSIG: the kernel sends every node SIGTERM when the orchestrator dies
    assert _wait_for(lambda: not any(_alive(k) for k in kids), 20), [k for k in kids if _alive(k)]


@needs_zenoh
@pytest.mark.slow
def test_zenoh_realtime_structure(gen):
    p = _cli(["--generated", str(gen), "--mode", "realtime", "--duration", "0.5", "--json"])
    out, err = p.communicate(timeout=HANG_S)
    assert p.returncode == 0, err
    sm = json.loads(out)
    assert sm["mode"] == "realtime" and sm["max_abs_diff_vs_sil"] is None
    _check_links(sm, 50)


def test_inproc_timeout_is_a_clear_error(gen):
    """A node that cannot hear what it waits for fails within its timeout and ends the rest."""
    with pytest.raises(FleetError, match="timed out|handshake"):
        run_fleet(FleetSettings(generated=gen, transport="inproc", duration=0.2,
                                handshake_timeout=0.001))
