"""The closed loop assembled from the blocks: state layout, parameters, kernels, the network ODE.

Holds the model the solver integrates; may import scenario, upper, lower, sea, comms and the
base modules (never the solver).
"""

from .assembly import Network, build_network, converge_estimates
from .layout import AGENT_BLOCK, AGENT_FIELDS, MODES, StateLayout, pack_weights, unpack_weights

__all__ = ["Network", "build_network", "converge_estimates", "AGENT_BLOCK", "AGENT_FIELDS",
           "MODES", "StateLayout", "pack_weights", "unpack_weights"]
