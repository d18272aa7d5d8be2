"""formlearn_sym: formation learning control of heterogeneous AUVs as CasADi graphs.

Yuan, Licht & He, "Formation Learning Control of Multiple Autonomous Underwater
Vehicles With Heterogeneous Nonlinear Uncertain Dynamics", IEEE Trans. Cybernetics.

Upper layer (:mod:`formlearn_sym.upper`): leader (2), digraph, DA observer (3)(4).
Lower layer (:mod:`formlearn_sym.lower`): plant (1), RBF network (15), DDL controller
(9)(10)(13)(16), adaptation (17). Then :mod:`~formlearn_sym.network` (assembly),
:mod:`~formlearn_sym.simulate` (CVODES), :mod:`~formlearn_sym.learning` (24)(27).
"""

from .errors import DivergenceError, FormlearnError, KnowledgeError, ScenarioError
from .scenario import Scenario, load_preset, load_scenario

__version__ = "0.1.0"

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
