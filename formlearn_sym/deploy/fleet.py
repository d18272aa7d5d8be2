"""``formlearn fleet``: the generated firmware as a fleet of processes over Eclipse Zenoh.

One OS process per agent runs its firmware step (:class:`~formlearn_sym.deploy.nodes.AgentNode`),
one process runs the plants and the virtual leader (:class:`~formlearn_sym.deploy.nodes.PlantNode`);
they exchange the wire-format packets of ``fl_wire.c`` over Zenoh on 127.0.0.1
(:mod:`~formlearn_sym.deploy.transport`). This process orchestrates: it builds the host
libraries once, listens on the port every node connects to, runs the handshake (ready /
go), watches the nodes, and ends them all on a failure, a timeout or a signal. With
``--transport inproc`` the same nodes run as threads of this process.

The lockstep mode equals :func:`~formlearn_sym.export.sil.run_sil` bit for bit
(``max_abs_diff_vs_sil`` 0 with float64 packets); the realtime mode measures latency and loss
per link and can write them as a ``[comms]`` section (``--links-out``).
"""

from __future__ import annotations

import json
import math
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import FormlearnError

__all__ = ["FleetError", "FleetSettings", "FleetResult", "run_fleet", "TRANSPORTS", "MODES"]

TRANSPORTS = ("zenoh", "inproc")
MODES = ("lockstep", "realtime")
#: How long a node gets to end after SIGTERM before SIGKILL, s.
GRACE_S = 3.0
#: Name prefix of the run folders in the temporary folder (then the orchestrator's pid).
RUN_DIR_PREFIX = "formlearn-fleet-"


class FleetError(FormlearnError):
    """Bad settings, an unusable environment, or a node that failed (the message says which)."""


@dataclass(frozen=True)
class FleetSettings:
    """A fleet run.

    Attributes
    ----------
    generated : Path
        A generation folder (default ``generated``, the committed one).
    transport : {"zenoh", "inproc"}
    mode : {"lockstep", "realtime"}
    duration, h : float
        Simulated time and sample period, s (``round(duration / h)`` steps, as the SIL).
    firmware : {"learning", "experience"}
    initial : {"scenario", "orbit"}
        The scenario's start, or on the converged formation (:func:`on_orbit_initial`).
    port : int
        The orchestrator's Zenoh port on 127.0.0.1 (0: a free one).
    wait_timeout : float
        Longest any node waits for a packet, s (default 20).
    handshake_timeout : float
        Longest start-up (processes, sessions, handshake), s (default 120).
    timeout : float or None
        Longest run after go, s (default 60 + 30 × duration).
    compare : bool
        Run :func:`run_sil` and report ``max_abs_diff_vs_sil`` (lockstep).
    """

    generated: Path = Path("generated")
    transport: str = "zenoh"
    mode: str = "lockstep"
    duration: float = 10.0
    h: float = 0.01
    firmware: str = "learning"
    initial: str = "scenario"
    port: int = 0
    wait_timeout: float = 20.0
    handshake_timeout: float = 120.0
    timeout: float | None = None
    compare: bool = True

    def check(self) -> None:
        """Raise FleetError naming the first setting that breaks its rule."""
        rules = [(self.transport in TRANSPORTS, f"--transport must be one of {', '.join(TRANSPORTS)}"),
                 (self.mode in MODES, f"--mode must be one of {', '.join(MODES)}"),
                 (self.firmware in ("learning", "experience"), "--firmware must be learning or experience"),
                 (self.initial in ("scenario", "orbit"), "--initial must be scenario or orbit"),
                 (math.isfinite(self.h) and self.h > 0, f"--h must be a positive number of seconds, got {self.h:g}"),
                 (math.isfinite(self.duration) and self.duration >= self.h,
                  f"--duration must be a finite number of seconds >= h, got {self.duration:g}"),
                 (round(self.duration / self.h) <= 10 ** 6, "--duration / --h: at most 1e6 steps"),
                 (0 <= self.port <= 65535, f"--port must be in 0..65535, got {self.port}"),
                 (self.wait_timeout > 0 and self.handshake_timeout > 0, "timeouts must be positive"),
                 (self.timeout is None or self.timeout > 0, "--timeout must be positive")]
        for ok, why in rules:
            if not ok:
                raise FleetError(why)


@dataclass
class FleetResult:
    """What :func:`run_fleet` measured.

    Attributes
    ----------
    summary : dict
        The JSON of ``--json`` (see docs/export.md).
    plant, agents : dict
        The nodes' raw results (trajectories, messages, counts, latencies).
    links : list of dict
        :func:`~formlearn_sym.deploy.linkstats.link_table`.
    """

    summary: dict
    plant: dict
    agents: dict
    links: list = field(default_factory=list)


# ----------------------------------------------------------------------------- workers

class _Processes:
    """The nodes as worker processes (one per node)."""

    def __init__(self, cfg_path: Path, names: list[str], run_dir: Path):
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.out = {n: run_dir / f"{n}.npz" for n in names}
        for n in names:
            self.logs[n] = run_dir / f"{n}.log"
            with open(self.logs[n], "wb") as log:
                self.procs[n] = subprocess.Popen(
                    [sys.executable, "-m", "formlearn_sym.deploy.worker", str(cfg_path), n, str(self.out[n])],
                    stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)

    def failure(self) -> str | None:
        for n, p in self.procs.items():
            rc = p.poll()
            if rc is not None and rc < 0:
                return f"{n} (pid {p.pid}) was killed by {signal.Signals(-rc).name}"
            if rc is not None and rc != 0:
                text = self.logs[n].read_text(errors="replace").strip().splitlines()
                last = text[-1] if text else ""
                return f"{n} (pid {p.pid}) ended with exit {rc}: {last[:300]}"
        return None

    def done(self) -> bool:
        return all(p.poll() == 0 for p in self.procs.values())

    def results(self) -> dict:
        from .worker import load_result

        return {n: load_result(p) for n, p in self.out.items()}

    def shutdown(self) -> None:
        """SIGTERM to every live node, SIGKILL after :data:`GRACE_S`, every one reaped."""
        live = [p for p in self.procs.values() if p.poll() is None]
        for p in live:
            p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + GRACE_S
        for p in live:
            try:
                p.wait(max(0.05, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    pass  # unkillable (in the kernel): nothing more a process can do


class _Threads:
    """The nodes as threads of this process (the in-process transport)."""

    def __init__(self, nodes: dict):
        self.res: dict = {}
        self.err: dict = {}
        self.threads = {n: threading.Thread(target=self._run, args=(n, node), daemon=True, name=n)
                        for n, node in nodes.items()}
        for t in self.threads.values():
            t.start()

    def _run(self, name, node) -> None:
        try:
            self.res[name] = node.run()
        except Exception as exc:  # reported by failure(), the orchestrator stops the rest
            self.err[name] = f"{type(exc).__name__}: {exc}"

    def failure(self) -> str | None:
        return next((f"{n}: {e}" for n, e in self.err.items()), None)

    def done(self) -> bool:
        return len(self.res) == len(self.threads)

    def results(self) -> dict:
        return dict(self.res)

    def shutdown(self) -> None:
        deadline = time.monotonic() + GRACE_S + 5
        for t in self.threads.values():  # they stop at the orchestrator's stop or their timeout
            t.join(max(0.0, deadline - time.monotonic()))


def _orchestrate(hub, keys, workers, names: set[str], s: FleetSettings, steps: int,
                 on_start=None) -> tuple[dict, float]:
    """Ready, go, watch; returns the nodes' results and the wall time from go to the end.
    ``on_start()`` is called once every node has started."""
    from .frames import PROBE, attachment
    from .transport import Inbox

    inbox = Inbox()
    hub.subscribe(keys.ctl("ready"), inbox)
    hub.subscribe(keys.ctl("started"), inbox)
    go, stop = hub.publisher(keys.ctl("go")), hub.publisher(keys.ctl("stop"))

    def wait_for(what: str, deadline: float, send=None) -> None:
        got, last = set(), 0.0
        while got != names:
            if (why := workers.failure()) is not None:
                raise FleetError(f"fleet node failed: {why}")
            now = time.monotonic()
            if now > deadline:
                raise FleetError(f"start-up timed out after {s.handshake_timeout:g} s: no {what} "
                                 f"from {sorted(names - got)}")
            if send is not None and now - last > 0.05:
                last = now
                send()
            smp = inbox.get(0.05)
            if smp is not None and smp.key == keys.ctl(what):
                got.add(smp.payload.decode(errors="replace"))

    try:
        deadline = time.monotonic() + s.handshake_timeout
        wait_for("ready", deadline)
        t_go = time.monotonic()
        wait_for("started", deadline, lambda: go(json.dumps({"steps": steps}).encode(),
                                                attachment(PROBE, time.monotonic_ns())))
        if on_start is not None:
            on_start()
        limit = s.timeout if s.timeout is not None else 60.0 + 30.0 * s.duration
        while not workers.done():
            if (why := workers.failure()) is not None:
                raise FleetError(f"fleet node failed: {why}")
            if time.monotonic() - t_go > limit:
                raise FleetError(f"the fleet run timed out after {limit:g} s (--timeout)")
            time.sleep(0.05)
        return workers.results(), time.monotonic() - t_go
    except BaseException:
        try:
            for _ in range(3):
                stop(b"", attachment(PROBE, time.monotonic_ns()))
        except Exception:
            pass
        raise
    finally:
        workers.shutdown()


def _remove_stale_run_dirs() -> None:
    """Remove the run folders of orchestrators that were killed (their pid is gone)."""
    for d in Path(tempfile.gettempdir()).glob(f"{RUN_DIR_PREFIX}*-*"):
        try:
            pid = int(d.name[len(RUN_DIR_PREFIX):].split("-", 1)[0])
            os.kill(pid, 0)
        except ValueError:
            continue  # not one of ours
        except ProcessLookupError:
            shutil.rmtree(d, ignore_errors=True)
        except OSError:
            continue  # alive (another user's): leave it


def _free_port(port: int) -> int:
    """``port`` if free on 127.0.0.1 (0: any free one); FleetError if it is in use."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sk:
        try:
            sk.bind(("127.0.0.1", port))
        except OSError:
            raise FleetError(f"--port {port}: 127.0.0.1:{port} is in use (choose another, "
                             f"or 0 for a free one)") from None
        return sk.getsockname()[1]


def _prepare(s: FleetSettings, run_dir: Path):
    """The generation, its host libraries and the nodes' configuration."""
    from ..comms.setup import comms_setup
    from ..export.build import BuildError, build_shared
    from ..export.codegen import load_generated
    from ..export.wire import build_wire_library
    from .nodes import NodeConfig

    gen = Path(s.generated)
    if not (gen / "manifest.json").is_file():
        raise FleetError(f"{gen} is not a generation (no manifest.json): give the folder of "
                         f"`formlearn codegen --out DIR` with --generated DIR")
    try:
        scenario, W, manifest = load_generated(gen)
    except (OSError, ValueError, KeyError) as exc:
        raise FleetError(f"cannot read the generation in {gen}: {exc}") from None
    if s.firmware == "experience" and W is None:
        raise FleetError(f"--firmware experience needs weights: {gen} was generated without "
                         f"--weights (no experience step)")
    quant = comms_setup(scenario).quant
    try:
        lib = build_shared(gen, ["fl_firmware"])
        wire = build_wire_library(run_dir / "wire", quant.format, quant.ranges)
    except BuildError as exc:
        raise FleetError(f"the host build failed: {str(exc).splitlines()[0]}") from None
    cfg = NodeConfig(run=secrets.token_hex(4), generated=str(gen.resolve()), firmware_library=str(lib),
                     wire_library=wire.path, wire_format=quant.format, h=s.h,
                     steps=int(round(s.duration / s.h)), mode=s.mode, firmware=s.firmware,
                     initial=s.initial, wait_timeout=s.wait_timeout,
                     handshake_timeout=s.handshake_timeout, parent_pid=os.getpid())
    return scenario, W, lib, cfg


def run_fleet(settings: FleetSettings, on_start=None) -> FleetResult:
    """Run the fleet; see the module docstring.

    ``on_start()``, if given, is called when every node has started (after the handshake).

    Raises
    ------
    FleetError
        Bad settings, not a generation, no weights for experience, Zenoh absent, the port
        in use, a node that failed or a timeout (every node is ended first).
    """
    from .frames import Keys
    from .transport import InProcBus, InProcTransport, TransportError, ZenohTransport

    s = settings
    s.check()
    if s.transport == "zenoh":  # the environment first: nothing is built for a run that cannot start
        from .transport import zenoh_available

        if not zenoh_available():
            raise FleetError("--transport zenoh needs eclipse-zenoh: pip install 'formlearn_sym[deploy]' "
                             "(or --transport inproc)")
        if s.port:
            _free_port(s.port)
    _remove_stale_run_dirs()
    run_dir = Path(tempfile.mkdtemp(prefix=f"{RUN_DIR_PREFIX}{os.getpid()}-"))
    hub = None
    try:
        scenario, W, lib, cfg = _prepare(s, run_dir)
        keys = Keys(cfg.run)
        names = ["plant"] + [f"agent_{a.id}" for a in scenario.agents]
        t_start = time.monotonic()
        if s.transport == "zenoh":
            port = _free_port(s.port)
            try:
                hub = ZenohTransport(listen=port)
            except TransportError as exc:
                raise FleetError(str(exc)) from None
            cfg = replace(cfg, port=port)
            cfg_path = run_dir / "node.json"
            cfg_path.write_text(cfg.to_json())
            workers = _Processes(cfg_path, names, run_dir)
        else:
            from .nodes import AgentNode, PlantNode

            cfg = replace(cfg, parent_pid=0)  # threads: no parent to watch
            bus = InProcBus()
            hub = InProcTransport(bus)
            nodes = {"plant": PlantNode(cfg, InProcTransport(bus))}
            nodes.update({f"agent_{a.id}": AgentNode(cfg, InProcTransport(bus), a.id) for a in scenario.agents})
            workers = _Threads(nodes)
        results, wall = _orchestrate(hub, keys, workers, set(names), s, cfg.steps, on_start)
        startup = time.monotonic() - t_start - wall
    finally:
        if hub is not None:
            hub.close()
        shutil.rmtree(run_dir, ignore_errors=True)
    return _result(s, scenario, W, lib, cfg, keys, results, wall, startup)


def _result(s, scenario, W, lib, cfg, keys, results, wall, startup) -> FleetResult:
    from ..comms.quantize import message_bytes
    from .linkstats import link_table

    plant = results["plant"]
    agents = {n: r for n, r in results.items() if n != "plant"}
    links = link_table(scenario, results, keys)
    diff = _compare(s, scenario, W, lib, plant, agents) if (s.compare and s.mode == "lockstep") else None
    msg_links = [r for r in links if r["kind"] == "msg"]
    sent = sum(r["sent"] for r in msg_links)
    summary = {
        "transport": s.transport, "mode": s.mode, "processes": len(results) if s.transport == "zenoh" else 1,
        "nodes": len(results), "firmware": s.firmware, "initial": s.initial, "h": s.h,
        "duration": s.duration, "steps": cfg.steps, "format": cfg.wire_format,
        "packet_bytes": message_bytes(cfg.wire_format), "wall_s": wall, "loop_s": plant["wall_s"],
        "startup_s": startup, "real_time_factor": s.duration / plant["wall_s"] if plant["wall_s"] > 0 else None,
        "max_abs_diff_vs_sil": None if diff is None else diff["max"],
        "diff_vs_sil": diff, "messages_sent": sent,
        "messages_lost": sum(r["sent"] - r["received"] for r in msg_links),
        "links": links, "cpu_s": {n: r["cpu_s"] for n, r in results.items()},
        "counts": {n: r.get("counts", {}) for n, r in results.items()},
    }
    return FleetResult(summary, plant, agents, links)


def _compare(s, scenario, W, lib, plant, agents) -> dict:
    """max |fleet − run_sil| per field (η, ν, τ, z1 and the messages)."""
    from ..export.sil import FirmwareLibrary, run_sil
    from .nodes import initial_state

    sil = run_sil(scenario, FirmwareLibrary(lib), s.h, s.duration, s.firmware,
                  initial=initial_state(scenario, s.initial, s.firmware, W))
    msgs = np.stack([agents[f"agent_{a.id}"]["messages"] for a in scenario.agents], axis=1)
    d = {k: float(np.max(np.abs(plant[k] - getattr(sil, k)))) for k in ("eta", "nu", "tau", "z1")}
    d["messages"] = float(np.max(np.abs(msgs - sil.messages)))
    d["max"] = max(d.values())
    return d
