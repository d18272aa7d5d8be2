"""The FMI co-simulation units on this machine: size, µs per step through fmpy, equality with the SIL.

Generates the default scenario with the committed weights into a temporary folder, builds
its FMI 2.0 and 3.0 units (``formlearn codegen --fmu all``) and, for each version:

* the unit sizes (agent and plant ``.fmu``);
* ``replay``: the five agent units driven by a SIL run's plant states, max |Δ| of τ, z1 and
  the messages against :func:`run_sil` (must be 0), in both modes;
* ``cosimulate``: the 5 + 5 units in closed loop from the converged formation, max |Δη| and
  |Δτ| against :func:`run_sil` (the plants' RK4 against CVODES), and the wall time of one
  agent step through fmpy (inputs set, doStep, outputs read; µs, mean over the run).

Usage: ``PYTHONPATH=. python benchmarks/bench_fmu.py [--duration 10] [--json out.json]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from formlearn_sym.cli.main import main as formlearn  # noqa: E402
from formlearn_sym.deploy.cosim import cosimulate, replay  # noqa: E402
from formlearn_sym.export.build import build_shared  # noqa: E402
from formlearn_sym.learning.knowledge import load_knowledge  # noqa: E402
from formlearn_sym.export.sil import FirmwareLibrary, on_orbit_initial, run_sil  # noqa: E402
from formlearn_sym.scenario import load_preset  # noqa: E402

H = 0.01


def measure(duration: float) -> dict:
    sc = load_preset("scaled")
    W = load_knowledge(REPO / "generated" / "weights.npz", sc)
    init = on_orbit_initial(sc, W)
    out: dict = {"duration": duration, "h": H, "load_average": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        gen = Path(tmp) / "gen"
        t = time.perf_counter()
        assert formlearn(["codegen", "--weights", str(REPO / "generated" / "weights.npz"),
                          "--out", str(gen), "--fmu", "all"]) == 0
        out["build_s"] = time.perf_counter() - t
        lib = FirmwareLibrary(build_shared(gen, ["fl_firmware"]))
        sil = run_sil(sc, lib, H, duration, "learning", initial=init)
        for version, folder in (("2", gen / "fmu"), ("3", gen / "fmu" / "fmi3")):
            row = {"agent_fmu_bytes": (folder / "agent_1.fmu").stat().st_size,
                   "plant_fmu_bytes": (folder / "plant_1.fmu").stat().st_size}
            for mode in ("latched", "feedthrough"):
                r = replay(folder, sc, sil, mode, "learning", init)
                row[f"replay_{mode}_max_diff"] = max(float(np.abs(getattr(r, k) - getattr(sil, k)).max())
                                                     for k in ("tau", "z1", "messages"))
                c = cosimulate(folder, sc, H, duration, mode, "learning", init)
                row[f"cosim_{mode}_eta_diff_m"] = float(np.abs(c.eta - sil.eta).max())
                row[f"cosim_{mode}_tau_diff_N"] = float(np.abs(c.tau - sil.tau).max())
                row[f"agent_step_us_{mode}"] = c.info["agent_step_us"]
            out[f"fmi{version}"] = row
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    res = measure(a.duration)
    text = json.dumps(res, indent=1)
    print(text)
    if a.json is not None:
        a.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
