"""How long a sweep will take, estimated before it runs from a documented cost model.

The model charges each phase of a point (learning, experience (27), its W̄ = 0 baseline)
a setup and a cost per simulated second that grows with the agents × neurons of the
scenario. Its constants were measured on the development machine (2 cores, 2026-12-15,
the ``scaled`` preset with 4×4×4 and 8×8×8 lattices, BDF, compiled right-hand side):

- simulating: :data:`SIM_COST` = (5 ms + 5.2 µs × N × N_n) per simulated second, N agents
  and N_n neurons (6.8 ms for 5 × 64, 18.4 ms for 5 × 512); the CasADi VM
  (``solver.compile = false``) is :data:`VM_FACTOR` times slower;
- setup: :data:`SETUP_S` — 7 s to compile a right-hand side the compile cache does not
  hold yet, 0.3 s to create the integrator otherwise. Whether a point finds its library in
  the cache is only known once its C code exists, so the estimate is a range: every
  library cached (low) to every phase network compiled anew (high). The baseline runs on
  the experience network and needs no setup of its own;
- acoustic links (a ``[comms]`` section that is not ideal, e.g. a broadcast period, TDMA
  or a sampled leader): the hybrid simulation restarts CVODES at every delivery, :data:`COMMS_FACTOR`
  times the continuous cost per simulated second (low, high), by hold; measured on
  ``scaled``, 300 s, periods 0.25–8 s (docs/comms.md's study): the propagating hold
  1.0–2.2×, the zero-order hold 4.0–6.8× (its error keeps the steps short).

The estimate is of the wall time of the workers; it says nothing of a loaded machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping

from .spec import PIPELINE_STEPS, RunOptions

__all__ = ["SIM_COST", "VM_FACTOR", "SETUP_S", "COMMS_FACTOR", "CLUSTER_START_S", "Estimate", "point_seconds",
           "estimate_sweep"]

#: (seconds, seconds per agent·neuron) of worker time per simulated second.
SIM_COST: tuple[float, float] = (5.0e-3, 5.2e-6)

#: How much slower the CasADi VM is than the compiled right-hand side.
VM_FACTOR = 4.0

#: Setup of one phase network (s): compiling it, or only creating its integrator.
SETUP_S: dict[str, float] = {"compile": 7.0, "create": 0.3}

#: (low, high) factor on the cost per simulated second of a point over sampled links, by hold.
COMMS_FACTOR: dict[str, tuple[float, float]] = {"propagate": (1.0, 2.2), "zoh": (4.0, 6.8)}

#: Starting a LocalCluster and importing formlearn_sym in its workers (s).
CLUSTER_START_S = 3.0


def _comms_factor(scenario: Mapping) -> tuple[float, float]:
    """:data:`COMMS_FACTOR` of the point's hold when it takes the hybrid path (its
    ``[comms]`` is not ideal, :func:`~formlearn_sym.comms.setup.comms_active`), else (1, 1)."""
    if not scenario.get("comms"):  # an ideal section is omitted from the dict
        return (1.0, 1.0)
    import warnings

    from ..comms.setup import comms_active, comms_setup
    from ..scenario.load import scenario_from_dict

    with warnings.catch_warnings():  # the point was validated (and warned about) already
        warnings.simplefilter("ignore")
        sc = scenario_from_dict(dict(scenario))
    return COMMS_FACTOR[comms_setup(sc).hold] if comms_active(sc) else (1.0, 1.0)


def point_seconds(scenario: Mapping, run: RunOptions) -> tuple[float, float]:
    """(low, high) worker seconds of one point (see the module docstring for the model)."""
    n_agents = len(scenario["agents"])
    n_neurons = math.prod(scenario["rbf"]["nodes"])
    compiled = bool(scenario["solver"].get("compile", False))
    per_s = (SIM_COST[0] + SIM_COST[1] * n_agents * n_neurons) * (1.0 if compiled else VM_FACTOR)
    steps = PIPELINE_STEPS[run.steps]
    t_learn = run.duration if run.duration is not None else scenario["phases"]["learning_s"]
    t_exp = (run.experience_duration if run.experience_duration is not None
             else scenario["phases"]["experience_s"])
    simulated = t_learn + t_exp * (("reuse" in steps) + ("baseline" in steps))
    networks = 1 + ("reuse" in steps)
    high_setup = SETUP_S["compile"] if compiled else SETUP_S["create"]
    lo_f, hi_f = _comms_factor(scenario)
    return (networks * SETUP_S["create"] + simulated * per_s * lo_f,
            networks * high_setup + simulated * per_s * hi_f)


@dataclass(frozen=True)
class Estimate:
    """Estimated wall time of a sweep.

    Attributes
    ----------
    n_points : int
        Points that will run.
    low_s, high_s : float
        Worker seconds of those points, all compiled libraries cached / none cached.
    workers : int
        Processes running them at once (1 for ``--serial``).
    cluster : bool
        Whether a LocalCluster is started (adds :data:`CLUSTER_START_S`).
    """

    n_points: int
    low_s: float
    high_s: float
    workers: int
    cluster: bool

    def wall_s(self) -> tuple[float, float]:
        """(low, high) wall seconds: the points' time shared by the workers, plus the start."""
        start = CLUSTER_START_S if self.cluster and self.n_points else 0.0
        w = max(1, min(self.workers, self.n_points or 1))
        return self.low_s / w + start, self.high_s / w + start

    def describe(self) -> str:
        """One line, e.g. ``about 1.2-4.5 min on 2 workers for 8 points (cost model of docs/sweep.md)``."""
        lo, hi = self.wall_s()
        unit, div = ("min", 60.0) if hi >= 120 else ("s", 1.0)
        if hi >= 7200:
            unit, div = "h", 3600.0
        who = "in this process" if not self.cluster else f"on {self.workers} worker{'s' * (self.workers > 1)}"
        return (f"about {lo / div:.2g}-{hi / div:.2g} {unit} {who} for {self.n_points} points "
                f"(cost model of docs/sweep.md; the high end if every point compiles its own "
                f"right-hand side)")


def estimate_sweep(scenarios: Iterable[Mapping], run: RunOptions, workers: int,
                   cluster: bool = True) -> Estimate:
    """Estimate the sweep that runs ``scenarios`` (resolved scenario dicts) with ``run``."""
    n, low, high = 0, 0.0, 0.0
    for sc in scenarios:
        lo, hi = point_seconds(sc, run)
        n, low, high = n + 1, low + lo, high + hi
    return Estimate(n, low, high, workers, cluster)
