"""Regenerate ``single_options.npz``: what each at-sea and link option ran before they composed.

The file holds, per option of ``tests/test_engine_combinations.py``'s ``REF_OPTIONS``, the
3 s run of the experience network (W̄ = 0.05·N(0, 1), seed 42) on CVODES BDF on CasADi's
virtual machine, as the code at commit 8a48a3a computed it (each option on its own path:
the continuous simulation with the sea's time input and hold edges, or the hybrid
simulation of the held messages). That code is not importable from this tree; to
regenerate, check it out beside it and run this script with it on the path::

    git worktree add /tmp/fl-8a48a3a 8a48a3a
    PYTHONPATH=/tmp/fl-8a48a3a python tests/data/make_single_options.py

One entry is this tree's: ``waves``. The wave sum moved to its quadrature form (one cosine
and one sine per component instead of a cosine per axis and component: the same sum to a
few ulp), and the stored run of the old form agrees with this tree's within BDF's own
error (1.2e-3 m over the 3 s; both within 1.9e-3 m of an rtol = 1e-10 run), not to the
bit. ``python tests/data/make_single_options.py --waves`` rewrites that entry alone with
this tree's engine and leaves the others as 8a48a3a computed them.
"""

import sys

import numpy as np

from formlearn_sym.network import build_network
from formlearn_sym.scenario import load_preset

CONVERGED = {"leader.estimates0": "converged"}
OPTIONS = {
    "ideal": {},
    "thrust": {"actuators.tau_max": [20.0, 60.0, 8.0]},
    "rate_aw": {"actuators.tau_max": [20.0, 60.0, 8.0], "actuators.rate_max": [40.0, 80.0, 10.0],
                "actuators.anti_windup": True},
    "waves": {"waves.spectrum": "jonswap", "waves.Hs": 0.5, "waves.Tp": 6.0,
              "waves.gain": [20.0, 20.0, 2.0], "waves.n_components": 16},
    "nav": {"navigation.rate_hz": 10.0, "navigation.sigma_eta": [0.01, 0.01, 0.002],
            "navigation.sigma_nu": [0.005, 0.005, 0.001]},
    "zoh": {**CONVERGED, "comms.periods": 1.0, "comms.delay": 0.5, "comms.loss": {"p": 0.2},
            "comms.format": "int16"},
    "propagate": {**CONVERGED, "comms.periods": 1.0, "comms.delay": 0.3, "comms.hold": "propagate"},
    "leader": {**CONVERGED, "comms.periods": 1.0, "comms.leader_period": 0.5},
}


def _run(simulate, name, W):
    sc = load_preset("scaled").with_updates({**OPTIONS[name], "solver.method": "bdf",
                                             "solver.compile": False})
    r = simulate(build_network(sc, "experience"), 3.0, weights=W)
    return {f"{name}/eta": r.eta, f"{name}/chi_hat": r.chi_hat, f"{name}/final": r.final_state}


if __name__ == "__main__" and "--waves" in sys.argv:
    from formlearn_sym.solver.engine import simulate

    W = 0.05 * np.random.default_rng(42).normal(size=(5, 512, 3))
    with np.load("tests/data/single_options.npz") as f:
        out = dict(f)
    out.update(_run(simulate, "waves", W))
    np.savez_compressed("tests/data/single_options.npz", **out)
elif __name__ == "__main__":
    from formlearn_sym.simulate import simulate  # the module of the code at 8a48a3a

    W = 0.05 * np.random.default_rng(42).normal(size=(5, 512, 3))
    out = {}
    for name in OPTIONS:
        out.update(_run(simulate, name, W))
    np.savez_compressed("tests/data/single_options.npz", **out)
