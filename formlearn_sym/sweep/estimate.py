"""How long a sweep will take, estimated before it runs from a measured cost model.

Every point is charged from its own options. The constants are CPU seconds of one worker,
measured by ``python benchmarks/sweep_costs.py`` (each case in a fresh process; docs/sweep.md
gives the measured values and the machine):

- **simulating**: per simulated second, :data:`SIM_COST` ``[network] = (a, b)`` gives
  a + b · N · N_n for N agents and N_n neurons, for the learning network (16)(17), the
  experience network (27) with the learned W̄ and with W̄ = 0 (the baseline), on the
  default integrator (``lowrank``); CVODES costs :data:`METHOD_FACTOR` times that;
- **options** multiply that cost, per network (:func:`option_factor`): a current (with or
  without a Gauss–Markov part), waves, navigation noise (per update per second), thrust
  limits, rate limits, and
  sampled links by hold (per restart per second, :func:`restart_rate`): the factors of
  :data:`OPTION_FACTOR`, measured one option at a time on ``scaled``; their extra costs add
  up: for ``examples/at_sea_acoustic.toml`` (every option at once) their sum gives 1.44×
  still water's cost on learning and 6.6× on (27), where 1.44× and 4.7× were measured;
- **setup**: :data:`SETUP_S` per point (building the networks, loading their libraries from
  the compile cache, the pipeline's own work: metrics and files);
- **compiling**: a library is keyed by the structure of a scenario, not by its numbers
  (:func:`structure_key`), so a sweep compiles once per distinct structure, whichever point
  comes first. The estimate is a range: every structure's libraries cached (low) to every
  distinct structure compiled once (high; :data:`COMPILE_S` per network).

The estimate is of the workers' CPU time; on a loaded machine a point takes longer.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Iterable, Mapping

from .spec import PIPELINE_STEPS, RunOptions

__all__ = ["SIM_COST", "METHOD_FACTOR", "OPTION_FACTOR", "SETUP_S", "COMPILE_S", "CLUSTER_START_S",
           "PointCost", "Estimate", "point_cost", "point_seconds", "option_factor", "restart_rate",
           "structure_key", "estimate_costs", "estimate_sweep"]

#: (a s, b s per agent·neuron) of CPU per simulated second on lowrank, by network: learning
#: (16)(17), experience (27) with the learned W̄, and (27) with W̄ = 0 (the baseline).
SIM_COST: dict[str, tuple[float, float]] = {
    "learning": (6.25e-4, 5.53e-7), "experience": (3.30e-4, 1.19e-7), "baseline": (1.82e-4, 7.58e-8)}

#: (learning, experience) CPU per simulated second of the other integrators relative to
#: lowrank, in still water (compiled, or ``_vm``: on CasADi's virtual machine).
METHOD_FACTOR: dict[str, tuple[float, float]] = {
    "lowrank": (1.0, 1.0), "bdf": (13.6, 6.8), "adams": (16.9, 7.2), "bdf_vm": (127.5, 16.4),
    "adams_vm": (26.6, 24.0)}

#: (learning, experience) factors on the cost per simulated second (:func:`option_factor`).
OPTION_FACTOR: dict[str, tuple[float, float]] = {
    "current": (0.975, 1.49),           # a current, constant or tidal
    "current_gm": (0.803, 1.59),        # a current with a Gauss–Markov part (held samples)
    "waves": (1.04, 1.92),              # waves (3 and 16 components cost alike)
    "navigation": (0.953, 1.81),        # navigation noise at f_s updates per second: c + k f_s
    "navigation_per_hz": (0.043, 0.160),
    "thrust": (0.984, 1.02),            # thrust limits
    "rate": (0.829, 1.14),              # rate limits (with or without anti-windup)
    "zoh": (1.64, 4.07),                # sampled links, zero-order hold: c + k r, r restarts/s
    "zoh_per_hz": (0.424, -0.156),      # (27): 4.0 at 1 and 0.5 restarts/s, a flat line
    "propagate": (0.882, 2.07),         # ... propagating hold
    "propagate_per_hz": (0.131, 0.442),
}

#: CPU per point outside the simulation (s): building its networks and loading their
#: libraries from the cache, the pipeline's metrics and files.
SETUP_S = 1.3

#: CPU of compiling the libraries of a new structure (s), by integrator and network.
COMPILE_S: dict[str, dict[str, float]] = {
    "lowrank": {"learning": 2.9, "experience": 2.0},
    "bdf": {"learning": 11.7, "experience": 11.4},
    "adams": {"learning": 12.5, "experience": 12.5},
    "bdf_vm": {"learning": 0.0, "experience": 0.0},  # nothing is compiled
    "adams_vm": {"learning": 0.0, "experience": 0.0},
}

#: Starting a LocalCluster and importing formlearn_sym in its workers (s).
CLUSTER_START_S = 3.0


def _scenario(data: Mapping):
    from ..scenario.load import scenario_from_dict

    with warnings.catch_warnings():  # the point was validated (and warned about) already
        warnings.simplefilter("ignore")
        return scenario_from_dict(dict(data))


def _method(sc) -> str:
    """The integrator the point runs on: ``lowrank``, ``bdf``, ``adams``, or ``bdf_vm`` and
    ``adams_vm`` (CVODES on CasADi's virtual machine: ``solver.compile = false``, or no C
    compiler)."""
    from ..solver.choice import resolve_method
    from ..solver.compile import compiler_available

    m = resolve_method(sc)
    if m != "lowrank" and not (sc.solver.compile and compiler_available()):
        return f"{m}_vm"
    return m


def restart_rate(sc) -> float:
    """Restarts per second that the sampled links cause: every distinct broadcast schedule
    (period, first send) of a sampled sender contributes 1/period (simultaneous deliveries
    are one restart)."""
    from ..network.links import link_structure

    links = link_structure(sc)
    if links is None or not links.sampled:
        return 0.0
    model, n = links.setup.link_model, sc.n_agents
    schedules = {(model.period(j, n), model.offset(j, n)) for j in model.senders(n)}
    return sum(1.0 / T for T, _ in schedules)


def _link_factor(sc, net: int) -> float:
    """:data:`OPTION_FACTOR` of the sampled links: c + k × :func:`restart_rate`, by hold."""
    rate = restart_rate(sc)
    if rate == 0.0:
        return 1.0
    from ..network.links import link_structure

    hold = link_structure(sc).hold
    return max(1.0, OPTION_FACTOR[hold][net] + OPTION_FACTOR[f"{hold}_per_hz"][net] * rate)


def option_factor(sc) -> tuple[float, float]:
    """(learning, experience): 1 plus the extra cost (factor − 1, at least 0) of every
    option ``sc`` has on. The extras add up rather than multiply: their restarts and short
    steps overlap (the product of the factors overcharges every option at once on (27)
    6.4×). An option
    that measures cheaper than still water alone (a current with its Gauss–Markov part,
    rate limits: they shorten the learning transient) is charged nothing, not credited:
    credited, every option at once would be charged 1.06× on learning, 1.44× measured."""
    f = OPTION_FACTOR
    out = []
    for net in (0, 1):
        extra = []
        if sc.current.enabled:
            extra.append(f["current_gm" if any(g > 0 for g in sc.current.gm_sigma) else "current"][net])
        if sc.waves.enabled:
            extra.append(f["waves"][net])
        if sc.navigation.enabled:
            extra.append(f["navigation"][net] + f["navigation_per_hz"][net] * sc.navigation.rate_hz)
        if sc.rate_limited:
            extra.append(f["rate"][net])
        elif sc.thrust_limited:
            extra.append(f["thrust"][net])
        extra.append(_link_factor(sc, net))
        out.append(1.0 + sum(max(0.0, x - 1.0) for x in extra))
    return out[0], out[1]


def structure_key(sc) -> tuple:
    """What the libraries of ``sc`` are keyed by, as far as the estimate can tell: the agent
    count, the lattice, the Δ expressions, the links, the parameter blocks (which options
    are on, how many wave and current components) and the integrator."""
    from ..network.links import link_structure
    from ..network.params import param_layout

    links = link_structure(sc)
    lat = sc.lattice
    return (sc.n_agents, tuple(lat.nodes), tuple(lat.lower), tuple(lat.upper), tuple(lat.widths),
            tuple(tuple(a.delta) for a in sc.agents), tuple((j, i) for j, i, _ in sc.edges),
            param_layout(sc, "learning", links).blocks, links.key() if links else None,
            sc.actuators.smooth, bool(sc.actuators.anti_windup), _method(sc))


@dataclass(frozen=True)
class PointCost:
    """What one point costs (CPU seconds of a worker).

    Attributes
    ----------
    run_s : float
        Its phases and setup, every library cached.
    compile_s : float
        Compiling its networks' libraries, if no earlier point of the same structure did.
    structure : tuple
        :func:`structure_key`.
    """

    run_s: float
    compile_s: float
    structure: tuple


def point_cost(scenario: Mapping, run: RunOptions) -> PointCost:
    """The :class:`PointCost` of one point (a resolved scenario dict) run with ``run``."""
    sc = _scenario(scenario)
    n = sc.n_agents * math.prod(sc.lattice.nodes)
    steps = PIPELINE_STEPS[run.steps]
    t_learn = run.duration if run.duration is not None else sc.phases.learning_s
    t_exp = run.experience_duration if run.experience_duration is not None else sc.phases.experience_s
    exp_runs = ("reuse" in steps) + ("baseline" in steps)
    method = _method(sc)
    per = {k: a + b * n for k, (a, b) in SIM_COST.items()}
    f_learn, f_exp = (m * o for m, o in zip(METHOD_FACTOR[method], option_factor(sc)))
    sim = t_learn * per["learning"] * f_learn
    sim += t_exp * f_exp * (("reuse" in steps) * per["experience"] + ("baseline" in steps) * per["baseline"])
    compile_s = COMPILE_S[method]["learning"] + (exp_runs > 0) * COMPILE_S[method]["experience"]
    return PointCost(SETUP_S + sim, compile_s, structure_key(sc))


def point_seconds(scenario: Mapping, run: RunOptions) -> tuple[float, float]:
    """(low, high) CPU seconds of one point alone: its libraries cached / compiled by it."""
    c = point_cost(scenario, run)
    return c.run_s, c.run_s + c.compile_s


@dataclass(frozen=True)
class Estimate:
    """Estimated wall time of a sweep.

    Attributes
    ----------
    n_points : int
        Points that will run.
    low_s, high_s : float
        Worker seconds of those points: every library cached / every distinct structure
        compiled once.
    workers : int
        Processes running them at once (1 for ``--serial``).
    cluster : bool
        Whether a LocalCluster is started (adds :data:`CLUSTER_START_S`).
    n_structures : int
        Distinct structures among the points (each compiles once at most).
    """

    n_points: int
    low_s: float
    high_s: float
    workers: int
    cluster: bool
    n_structures: int = 0

    def wall_s(self) -> tuple[float, float]:
        """(low, high) wall seconds: the points' time shared by the workers, plus the start."""
        start = CLUSTER_START_S if self.cluster and self.n_points else 0.0
        w = max(1, min(self.workers, self.n_points or 1))
        return self.low_s / w + start, self.high_s / w + start

    def describe(self) -> str:
        """One line, e.g. ``about 1.2-4.5 min on 2 workers for 8 points (...)``."""
        lo, hi = self.wall_s()
        unit, div = ("min", 60.0) if hi >= 120 else ("s", 1.0)
        if hi >= 7200:
            unit, div = "h", 3600.0
        who = "in this process" if not self.cluster else f"on {self.workers} worker{'s' * (self.workers > 1)}"
        s = "s" * (self.n_structures != 1)
        return (f"about {lo / div:.2g}-{hi / div:.2g} {unit} {who} for {self.n_points} points "
                f"(cost model of docs/sweep.md, free cores; the high end if the libraries of "
                f"the {self.n_structures} structure{s} are not in the compile cache yet)")


def estimate_costs(costs: Iterable[PointCost], workers: int, cluster: bool = True) -> Estimate:
    """The :class:`Estimate` of points whose :class:`PointCost` are ``costs``."""
    n, low, compile_by_structure = 0, 0.0, {}
    for c in costs:
        n, low = n + 1, low + c.run_s
        compile_by_structure[c.structure] = max(c.compile_s, compile_by_structure.get(c.structure, 0.0))
    return Estimate(n, low, low + sum(compile_by_structure.values()), workers, cluster,
                    len(compile_by_structure))


def estimate_sweep(scenarios: Iterable[Mapping], run: RunOptions, workers: int,
                   cluster: bool = True) -> Estimate:
    """Estimate the sweep that runs ``scenarios`` (resolved scenario dicts) with ``run``."""
    return estimate_costs((point_cost(sc, run) for sc in scenarios), workers, cluster)
