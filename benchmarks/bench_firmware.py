"""Cost of one firmware step on this machine: ns per step and instructions per step.

Builds ``codegen/`` (``make all``) against ``generated/``, writes a realistic input point
(the converged formation: exact observers, W = W̄ from generated/weights.npz, agent 1
with one slot in use and agent 5 with two) and runs:

* ``bench_step`` (C, clock_gettime): best of REPEATS × STEPS calls → ns per step;
* ``valgrind --tool=callgrind --toggle-collect=<step>`` over 1000 calls → instructions
  (Ir) per step, inclusive of libm;
* the same step on the emulated targets (``formlearn pil``: QEMU's Cortex-M4F
  ``mps2-an386`` and Cortex-M7 ``mps2-an500``, SysTick under ``-icount shift=0``) → mean
  instructions per step over ``--pil-steps`` steps of the recorded closed loop from the
  converged formation (n/a without the ARM toolchain and QEMU).

Usage: ``PYTHONPATH=. python benchmarks/bench_firmware.py [--json out.json] [--pil-steps N]``
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from formlearn_sym.deploy.pil import PilSettings, run_pil  # noqa: E402
from formlearn_sym.deploy.pil_build import PIL_TARGETS, tools_missing  # noqa: E402
from formlearn_sym.export.codegen import load_generated, unit_functions  # noqa: E402
from formlearn_sym.export.firmware import n_slots  # noqa: E402
from formlearn_sym.export.sil import leader_message_np, on_orbit_initial  # noqa: E402
from formlearn_sym.export.verify import write_points  # noqa: E402
from formlearn_sym.upper.graph import Digraph  # noqa: E402

AGENTS = (1, 5)


def realistic_cases(generated: Path):
    scenario, W, _ = load_generated(generated)
    funcs = {f.name(): f for fs in unit_functions(scenario, W).values() for f in fs}
    init = on_orbit_initial(scenario, W)
    A0 = np.asarray(scenario.leader.A0)
    chi0 = np.asarray(scenario.leader.chi0)
    m = leader_message_np(A0, chi0)  # every exact observer broadcasts the leader's message
    graph = Digraph(scenario.n_agents, scenario.edges)
    K = n_slots(scenario)
    cases = []
    for prefix in ("fl", "fl32"):
        for mode in ("learning", "experience"):
            for aid in AGENTS:
                st = init[aid]
                slots, wts = np.zeros((48, K)), np.zeros(K)
                for s, (j, w) in enumerate(graph.neighbours(aid)):
                    slots[:, s], wts[s] = m, w
                x = [0.01, slots, wts, st["eta"], st["nu"], st["chi_hat"], st["A_hat"]]
                if mode == "learning":
                    x.append(st["W"])
                cases.append((funcs[f"{prefix}_step_{mode}_{aid}"], x))
    return cases


def _emulated(gen: Path, function: str, steps: int, work: Path) -> dict:
    """Mean instructions per step of ``function`` on each emulated target (None if absent)."""
    prefix, _, mode, agent = function.split("_")
    out = {}
    for name, target in PIL_TARGETS.items():
        col = f"{name} instr/step"
        out[col] = None
        if steps > 0 and not tools_missing(target):
            res = run_pil(gen, PilSettings(target=name, mode=mode, agent=int(agent), steps=steps,
                                           precision="single" if prefix == "fl32" else "double"),
                          work / name)
            out[col] = res.instructions["mean"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--generated", default=str(REPO / "generated"))
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--pil-steps", type=int, default=200,
                    help="steps per emulated-target run (0: no emulated targets)")
    a = ap.parse_args(argv)
    gen = Path(a.generated).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        build = Path(tmp) / "build"
        subprocess.run(["make", "-C", str(REPO / "codegen"), "-j2", f"GEN={gen}", f"BUILD={build}",
                        "all"], check=True, capture_output=True)
        vec = Path(tmp) / "bench.bin"
        cases = realistic_cases(gen)
        write_points(vec, cases)
        rows = []
        for f, _ in cases:
            exe = build / "host" / ("bench_step_f32" if f.name().startswith("fl32") else "bench_step")
            p = subprocess.run([str(exe), str(vec), f.name(), str(a.steps), str(a.repeats)],
                               capture_output=True, text=True, check=True)
            ns = float(re.search(r"best ([\d.]+) ns/step", p.stdout).group(1))
            ir = None
            if shutil.which("valgrind"):
                out = Path(tmp) / f"cg.{f.name()}"
                q = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                                    f"--toggle-collect={f.name()}", str(exe), str(vec), f.name(),
                                    "1000", "1"], capture_output=True, text=True, check=True)
                ir = int(re.search(r"Collected : (\d+)", q.stderr).group(1)) / 1000
            rows.append({"function": f.name(), "ns_per_step": ns, "instructions_per_step": ir,
                         **_emulated(gen, f.name(), a.pil_steps, Path(tmp) / "pil")})
    cols = [f"{t} instr/step" for t in PIL_TARGETS]
    print(f"{'function':26s} {'ns/step':>9s} {'instr/step':>11s} " + " ".join(f"{c:>20s}" for c in cols))
    for r in rows:
        cells = [r["instructions_per_step"]] + [r.get(c) for c in cols]
        print(f"{r['function']:26s} {r['ns_per_step']:9.0f} "
              + " ".join(f"{v:{w}.0f}" if v else f"{'n/a':>{w}s}"
                         for v, w in zip(cells, [11] + [20] * len(cols))))
    if a.json:
        Path(a.json).write_text(json.dumps({"steps": a.steps, "repeats": a.repeats, "rows": rows},
                                           indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
