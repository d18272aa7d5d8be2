"""Lower layer of the scheme: the AUV plant, the RBF network, the DDL controller and its adaptation.

Holds the plant (1), the RBF network (15), the controller and the adaptation (17) as named
CasADi Functions; may import scenario and the base modules.
"""

from .adaptation import adaptation_function, adaptation_law
from .controller import (
    CONTROLLER_INPUTS,
    CONTROLLER_OUTPUTS,
    control_law,
    controller_core_function,
    controller_function,
    tracking_error,
    virtual_control,
    virtual_control_derivative,
)
from .plant import (
    coriolis_matrix,
    damping_matrix,
    plant_function,
    rotation,
    unknown_dynamics,
    unknown_dynamics_function,
    unmodelled_dynamics,
)
from .rbf import nn_output, rbf_axis_factors, rbf_basis, rbf_basis_direct, rbf_function

__all__ = [
    "adaptation_function",
    "adaptation_law",
    "CONTROLLER_INPUTS",
    "CONTROLLER_OUTPUTS",
    "control_law",
    "controller_function",
    "controller_core_function",
    "tracking_error",
    "virtual_control",
    "virtual_control_derivative",
    "coriolis_matrix",
    "damping_matrix",
    "plant_function",
    "rotation",
    "unknown_dynamics",
    "unknown_dynamics_function",
    "unmodelled_dynamics",
    "nn_output",
    "rbf_axis_factors",
    "rbf_basis",
    "rbf_basis_direct",
    "rbf_function",
]
