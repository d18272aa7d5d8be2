"""Embedded C export: what an AUV's onboard computer runs, generated from the CasADi graphs.

Holds the firmware, its C (CasADi's units and the templates), builds, checks and operation count;
may import learning, solver, network, sea, lower, upper, comms, scenario and the base modules.

Pipeline (``formlearn codegen``): the per-agent firmware step and the building blocks
(:mod:`~formlearn_sym.export.firmware`) → CasADi C code, a single-precision copy, API
headers and a manifest (:mod:`~formlearn_sym.export.codegen`) → host and Cortex-M4F
builds (:mod:`~formlearn_sym.export.build`, :mod:`~formlearn_sym.export.arm`, and
``codegen/`` Makefile/CMake) → checks: equality with CasADi at random points
(:mod:`~formlearn_sym.export.verify`), the closed loop of the compiled steps with the
CVODES plants (:mod:`~formlearn_sym.export.sil`), and byte-for-byte freshness of the
committed ``generated/`` (:mod:`~formlearn_sym.export.freshness`). The hand-written C (API
headers, function tables, the wire format ``fl_wire``) is rendered from ``templates/``
(:mod:`~formlearn_sym.export.render`); the weights come from a knowledge file
(:mod:`formlearn_sym.learning.knowledge`); :mod:`~formlearn_sym.export.cost` counts the
operations of a firmware step.
"""

from .codegen import (
    CODEGEN_OPTIONS,
    add_codegen_arguments,
    codegen_command,
    generate,
    load_generated,
    read_manifest,
    to_single_precision,
    unit_functions,
)
from .firmware import (
    DISCRETIZATION,
    block_functions,
    firmware_functions,
    firmware_step_function,
    leader_step_function,
    message_function,
    n_slots,
)
from .sil import FirmwareLibrary, SilResult, continuous_reference, on_orbit_initial, run_sil

__all__ = [
    "CODEGEN_OPTIONS",
    "DISCRETIZATION",
    "add_codegen_arguments",
    "codegen_command",
    "generate",
    "load_generated",
    "read_manifest",
    "to_single_precision",
    "unit_functions",
    "block_functions",
    "firmware_functions",
    "firmware_step_function",
    "leader_step_function",
    "message_function",
    "n_slots",
    "FirmwareLibrary",
    "SilResult",
    "continuous_reference",
    "on_orbit_initial",
    "run_sil",
]
