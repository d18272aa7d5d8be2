"""Scaling benchmark: build, compile and simulate time versus the number of agents.

N agents on a ring digraph (leader → 1 → 2 → … → N) cycle through the preset's agents
(hydrodynamics, Δ, initial pose); offsets spread them on a 3 m circle. Prints, per N:
states, network build time, compile time of the composed graph (cold, in a temporary
cache), integrator creation, and simulate time on the virtual machine and compiled paths.

    python benchmarks/bench_scaling.py                 # N = 5, 10, 20, 50; 5 s simulated
    python benchmarks/bench_scaling.py --n 5,10 --horizon 2 --json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
import time
import warnings

warnings.filterwarnings("ignore", category=FutureWarning)

from formlearn_sym.solver.compiled_rhs import compile_network_rhs  # noqa: E402
from formlearn_sym.network.assembly import build_network  # noqa: E402
from formlearn_sym.scenario import load_preset  # noqa: E402
from formlearn_sym.solver.engine import simulate  # noqa: E402


def ring_scenario(base, n: int):
    """``base`` with n agents cycling through its agents, on a ring digraph."""
    agents = []
    for k in range(n):
        a = base.agents[k % len(base.agents)]
        ang = 2 * math.pi * k / n
        off = (3.0 * math.cos(ang), 3.0 * math.sin(ang), 0.0)
        eta0 = (a.eta0[0] + 0.1 * (k // len(base.agents)), a.eta0[1], a.eta0[2])
        agents.append(dataclasses.replace(a, id=k + 1, offset=off, eta0=eta0))
    edges = tuple((k, k + 1, 1.0) for k in range(n))
    return dataclasses.replace(base, name=f"{base.name}_ring{n}", agents=tuple(agents), edges=edges)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="scaled")
    ap.add_argument("--n", default="5,10,20,50")
    ap.add_argument("--horizon", type=float, default=5.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    base = load_preset(a.preset)
    rows = []
    for n in [int(v) for v in a.n.split(",")]:
        sc = ring_scenario(base, n)
        t0 = time.perf_counter()
        net = build_network(sc, "learning")
        build_s = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            f, info = compile_network_rhs(net, directory=tmp)
            compile_total_s = time.perf_counter() - t0
            vm = simulate(net, a.horizon, settings=dataclasses.replace(sc.solver, compile=False))
            so = dataclasses.replace(sc.solver, compile=True)
            cp = simulate(net, a.horizon, settings=so, rhs=f)
        row = {"n_agents": n, "n_states": net.layout.size, "build_s": build_s,
               "compile_s": compile_total_s, "c_bytes": info.source_bytes,
               "vm_create_s": vm.stats["create_s"], "vm_sim_s": vm.stats["wall_s"],
               "compiled_create_s": cp.stats["create_s"], "compiled_sim_s": cp.stats["wall_s"],
               "steps": vm.stats.get("nsteps"), "status": (vm.status, cp.status)}
        rows.append(row)
        if not a.json:
            print(f"N={n:3d} states={row['n_states']:6d} build {build_s:6.2f} s  compile "
                  f"{compile_total_s:6.2f} s ({info.source_bytes / 1e3:.0f} kB C)  VM: create "
                  f"{row['vm_create_s']:6.2f} s sim {row['vm_sim_s']:6.2f} s  compiled: create "
                  f"{row['compiled_create_s']:5.2f} s sim {row['compiled_sim_s']:6.2f} s  "
                  f"steps {row['steps']}", flush=True)
    if a.json:
        print(json.dumps({"horizon_s": a.horizon, "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    main(sys.argv[1:])
