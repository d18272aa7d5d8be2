"""Embedded C export: what an AUV's onboard computer runs, generated from the CasADi graphs.

Pipeline (``formlearn codegen``): the per-agent firmware step and the building blocks
(:mod:`~formlearn_sym.export.firmware`) → CasADi C code, a single-precision copy, API
headers and a manifest (:mod:`~formlearn_sym.export.codegen`) → host and Cortex-M4F
builds (:mod:`~formlearn_sym.export.build`, :mod:`~formlearn_sym.export.arm`, and
``codegen/`` Makefile/CMake) → checks: equality with CasADi at random points
(:mod:`~formlearn_sym.export.verify`), the closed loop of the compiled steps with the
CVODES plants (:mod:`~formlearn_sym.export.sil`), and byte-for-byte freshness of the
committed ``generated/`` (:mod:`~formlearn_sym.export.freshness`).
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
from .knowledge import load_knowledge, orbit_fit_weights, save_knowledge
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
    "load_knowledge",
    "orbit_fit_weights",
    "save_knowledge",
    "FirmwareLibrary",
    "SilResult",
    "continuous_reference",
    "on_orbit_initial",
    "run_sil",
]
