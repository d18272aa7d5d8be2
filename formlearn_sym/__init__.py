"""formlearn_sym: formation learning control of heterogeneous AUVs as CasADi graphs.

Holds the packages and the base modules (errors, linalg, io, interrupts, outdir); may import
the base modules and scenario (the names below).

Yuan, Licht & He, "Formation Learning Control of Multiple Autonomous Underwater
Vehicles With Heterogeneous Nonlinear Uncertain Dynamics", IEEE Trans. Cybernetics.

The packages follow the path of a run, each importing only those below it:
:mod:`~formlearn_sym.upper` (leader (2), digraph, observer (3)(4)) and
:mod:`~formlearn_sym.comms` (imperfect links) → :mod:`~formlearn_sym.scenario` (the study, as
data) → :mod:`~formlearn_sym.lower` (plant (1), RBF network (15), controller (9)(10)(13)(16),
adaptation (17)) and :mod:`~formlearn_sym.sea` → :mod:`~formlearn_sym.network` (the closed
loop) → :mod:`~formlearn_sym.solver` (the engine) and :mod:`~formlearn_sym.check` (the
conditions) → :mod:`~formlearn_sym.learning` (24)(27) → :mod:`~formlearn_sym.export` (the
firmware) → :mod:`~formlearn_sym.results` and :mod:`~formlearn_sym.deploy` →
:mod:`~formlearn_sym.run` (the pipeline) → :mod:`~formlearn_sym.sweep` → :mod:`~formlearn_sym.cli`.
``docs/architecture.md`` draws it.
"""

from .errors import DivergenceError, FormlearnError, KnowledgeError, ScenarioError

__version__ = "0.1.0"

_SCENARIO_NAMES = ("Scenario", "load_preset", "load_scenario")


def __getattr__(name: str):
    # imported on first use: `formlearn --version` and `--help` need only __version__, and
    # the scenario package brings NumPy (0.3 s) with it
    if name in _SCENARIO_NAMES:
        from . import scenario

        return getattr(scenario, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = [
    "DivergenceError",
    "FormlearnError",
    "KnowledgeError",
    "ScenarioError",
    "Scenario",
    "load_preset",
    "load_scenario",
    "__version__",
]
