"""Reproduce the default study: the `scaled` preset, learn (16)(17) -> store (24) -> reuse (27).

    python examples/reproduce_default.py [OUT_DIR]

Same as ``formlearn run``. Set FORMLEARN_QUICK=1 for a 130 s learning phase (CI).
"""

import os
import sys

from formlearn_sym import load_preset
from formlearn_sym.run.pipeline import format_summary, run_pipeline

quick = os.environ.get("FORMLEARN_QUICK") == "1"
out = sys.argv[1] if len(sys.argv) > 1 else "runs/example_default"
scenario = load_preset("scaled")
result = run_pipeline(scenario, out,
                      duration=130.0 if quick else None,
                      experience_duration=70.0 if quick else None,
                      progress=not quick)
print(format_summary(result.summary))
learn_rms = result.summary["learning"]["tracking_rms"]
exp_rms = result.summary["experience"]["tracking_rms"]
zero_rms = result.summary["experience_zero"]["tracking_rms"]
for i, (a, b, c) in enumerate(zip(learn_rms, exp_rms, zero_rms), start=1):
    print(f"AUV {i}: learning {a:.3f} m, experience (27) {b:.3f} m, no knowledge {c:.3f} m")
