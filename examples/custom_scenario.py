"""Build and run a custom scenario from a TOML file.

    python examples/custom_scenario.py [examples/custom_scenario.toml]

Loads the file (validated: errors name the TOML path), prints what it contains,
learns and reuses. FORMLEARN_QUICK=1 shortens the phases (CI).
"""

import os
import sys
from pathlib import Path

from formlearn_sym import load_scenario
from formlearn_sym.learning.phases import learn, reuse
from formlearn_sym.results.metrics import tracking_rms

path = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("custom_scenario.toml")
sc = load_scenario(path)
quick = os.environ.get("FORMLEARN_QUICK") == "1"
if quick:
    sc = sc.with_updates({"phases.window_periods": 0.5})
print(f"{sc.name}: {sc.n_agents} agents, edges {[(j, i) for j, i, _ in sc.edges]}, "
      f"leader period {sc.leader.period:.1f} s, {sc.lattice.size} neurons per agent")
for a in sc.agents:
    print(f"  AUV {a.id}: M diag {a.hydro.mass_matrix().diagonal().round(3)}, delta {a.delta}")

run = learn(sc, duration=80.0 if quick else None)
if not run.result.ok:
    sys.exit(f"learning diverged: {run.result.diagnosis}")
exp = reuse(sc, run.knowledge, duration=40.0 if quick else None)
periods = 0.5 if quick else sc.phases.metric_periods
lrms, erms = tracking_rms(run.result, periods), tracking_rms(exp, periods)
print("learning tracking RMS (m):  ", lrms.round(4))
print("experience tracking RMS (m):", erms.round(4))
print("ratio (27)/(16) per AUV:    ", (erms / lrms).round(2))
# what the ratio says, printed (a reader of the output has no source to look at)
learned_s = 80.0 if quick else sc.phases.learning_s
print(f"note: this scenario learns for {learned_s:g} s ({learned_s / sc.leader.period:.1f} leader "
      f"periods) with Gamma = {sc.gains.Gamma:g}; the `scaled` preset learns for 1000 s with "
      "Gamma = 30. Weights that have not converged leave the constant-weight controller (27) "
      "behind the adaptive one (16): lengthen phases.learning_s or raise gains.Gamma to "
      "close the gap, and watch the ratio above.")
