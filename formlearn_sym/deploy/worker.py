"""One fleet node as an OS process: ``python -m formlearn_sym.deploy.worker CONFIG ROLE OUT``.

ROLE is ``plant`` or ``agent_<i>``; CONFIG a :class:`~formlearn_sym.deploy.nodes.NodeConfig`
JSON file; OUT where the node's result (``.npz``) is written. The process

* asks the kernel to send it SIGTERM when its parent dies (Linux ``PR_SET_PDEATHSIG``; every
  wait also checks that the parent is still the orchestrator), so a killed orchestrator
  leaves no orphan;
* ends on SIGTERM or SIGINT with exit 128 + n, closing its Zenoh session;
* exits 3 when a wait timed out or the orchestrator said stop (the reason on stderr as one
  line), 4 on an unexpected error (the traceback on stderr), 0 with its result written.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import traceback
from pathlib import Path

__all__ = ["main", "die_with_parent", "save_result", "load_result"]


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """Have the kernel send ``sig`` to this process when its parent exits (Linux only)."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(sig), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def save_result(path: Path, result: dict) -> None:
    """Arrays as arrays, everything else as one JSON string; written atomically."""
    import numpy as np

    arrays = {k: v for k, v in result.items() if isinstance(v, np.ndarray)}
    rest = {k: v for k, v in result.items() if not isinstance(v, np.ndarray)}
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays, _json=np.array(json.dumps(rest)))
    os.replace(tmp, path)


def load_result(path: Path) -> dict:
    """The dict :func:`save_result` wrote (no pickles)."""
    import numpy as np

    with np.load(path, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files if k != "_json"}
        out.update(json.loads(str(z["_json"])))
    return out


def _on_signal(signum, frame):
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    """Run one node; the exit code says how it ended (see the module docstring)."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 3:
        print("usage: python -m formlearn_sym.deploy.worker CONFIG ROLE OUT", file=sys.stderr)
        return 2
    die_with_parent()
    import warnings

    warnings.simplefilter("ignore")  # the orchestrator has shown the generation's warnings
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, _on_signal)
    from .nodes import AgentNode, FleetStopped, FleetTimeout, NodeConfig, PlantNode
    from .transport import TransportError, ZenohTransport

    cfg = NodeConfig.from_json(Path(args[0]).read_text())
    role = args[1]
    if cfg.parent_pid and os.getppid() != cfg.parent_pid:
        return 3  # the orchestrator died before we started
    transport = None
    try:
        # lockstep must lose nothing (a full queue blocks); realtime drops as a link would
        transport = ZenohTransport(connect=cfg.port, block=cfg.mode == "lockstep",
                                   connect_timeout=cfg.handshake_timeout)
        node = (PlantNode(cfg, transport) if role == "plant"
                else AgentNode(cfg, transport, int(role.split("_", 1)[1])))
        save_result(Path(args[2]), node.run())
        return 0
    except (FleetTimeout, FleetStopped, TransportError) as exc:
        print(f"{role}: {exc}", file=sys.stderr)
        return 3
    except SystemExit:
        raise
    except Exception:
        traceback.print_exc()
        return 4
    finally:
        if transport is not None:
            transport.close()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
