"""Regenerate reference_scaled.json: a short closed-loop run of the `scaled` preset.

Run from the repository root:  python tests/data/make_reference.py

The reference is integrated at a tight tolerance (rtol 1e-10, atol 1e-12) so that it
is a property of the equations, not of the default solver settings; the test runs
at the preset's own tolerance and compares within a bound justified there.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np

from formlearn_sym.network.assembly import build_network
from formlearn_sym.scenario import load_preset
from formlearn_sym.solver.engine import simulate

TIMES = (1.0, 5.0, 10.0, 20.0)


def reference(rtol=1e-10, atol=1e-12):
    sc = load_preset("scaled")
    so = dataclasses.replace(sc.solver, rtol=rtol, atol=atol, output_dt=0.5, chunk_s=20.0)
    res = simulate(build_network(sc, "learning"), TIMES[-1], settings=so)
    idx = [int(np.argmin(np.abs(res.time - t))) for t in TIMES]
    return {
        "times": list(TIMES),
        "eta": res.eta[idx].tolist(),
        "nu": res.nu[idx].tolist(),
        "weight_norms": res.weight_norms[idx].tolist(),
        "tau": res.tau[idx].tolist(),
        "rtol": rtol,
        "atol": atol,
    }


if __name__ == "__main__":
    out = Path(__file__).with_name("reference_scaled.json")
    out.write_text(json.dumps(reference(), indent=1) + "\n")
    print(f"wrote {out}")
