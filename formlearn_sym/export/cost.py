"""The compute cost of a control step: the operations of the firmware step, counted.

``summary.json``'s ``compute_cost`` (``docs/summary.md``): per agent, the floating-point and
transcendental operations of the learning (16)(17) and experience (27) firmware steps of
:mod:`formlearn_sym.export.firmware`, counted on their CasADi graphs expanded to SX. The
counts are deterministic (no timing) and kept in the compile cache's index.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..scenario import Scenario, scenario_to_dict
from ..solver.compile import index_get_json, index_put, package_digest
from .firmware import firmware_step_function, make_kernels
from .nnkernel import KERNEL_KINDS, kernel_operations

__all__ = ["StepCost", "step_cost", "counting_kernels", "compute_cost"]


@dataclass(frozen=True)
class StepCost:
    """Operation count of one firmware control step (one agent, one sample period).

    Attributes
    ----------
    flops : int
        Floating-point operations of the step expanded to scalar (SX) form: every
        SX instruction except inputs, outputs and constants (+, −, ×, ÷, exp, sin, …
        each count 1).
    transcendental : int
        Of those, exp, expm1, log, sin, cos, tan, sqrt, pow (the expensive ones).
    sx_instructions : int
        All SX instructions, including inputs, outputs and constants.
    """

    flops: int
    transcendental: int
    sx_instructions: int


def _count(f) -> StepCost:
    e = f.expand() if not f.is_a("SXFunction") else f
    # a call of a kernel kept out of line (step_cost adds its own count)
    skip = {ca.OP_CONST, ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CALL}
    trans = {getattr(ca, n) for n in ("OP_EXP", "OP_EXPM1", "OP_LOG", "OP_SIN", "OP_COS", "OP_TAN",
                                      "OP_SQRT", "OP_POW", "OP_CONSTPOW") if hasattr(ca, n)}
    ops = [e.instruction_id(k) for k in range(e.n_instructions())]
    return StepCost(sum(op not in skip for op in ops), sum(op in trans for op in ops), len(ops))


def step_cost(scenario: Scenario, agent_id: int, mode: str, W_bar: np.ndarray | None = None,
              kernels=None) -> StepCost:
    """Operation count of agent ``agent_id``'s firmware step in ``mode``.

    ``learning`` is observer (3)(4) + controller (16) + adaptation (17) (Ŵ as state,
    N_n × 3 numbers updated every step); ``experience`` is observer (3)(4) + the
    constant-weight controller (27) with the agent's W̄_i compiled in. Deterministic: it
    counts the CasADi graph, not a timing. The network kernels, whose C is hand-written,
    are kept out of the expansion and count the operations their C performs
    (:func:`~formlearn_sym.export.nnkernel.kernel_operations`). ``kernels``: those of
    :func:`counting_kernels` (built once for several counts).
    """
    calls = ("nn_factors", "nn_learning" if mode == "learning" else "nn_output")
    c = _count(firmware_step_function(scenario, agent_id, mode, W_bar=W_bar,
                                      kernels=kernels or counting_kernels(scenario)))
    extra = [kernel_operations(scenario.lattice, k) for k in calls]
    return StepCost(c.flops + sum(o for o, _ in extra), c.transcendental + sum(t for _, t in extra),
                    c.sx_instructions)


def counting_kernels(scenario: Scenario):
    """The firmware's kernels with the network kernels as calls kept out of any expansion
    (``never_inline``), so that :func:`step_cost` counts them by their C."""
    kern = make_kernels(scenario)
    opaque = {}
    for k in KERNEL_KINDS:
        f = getattr(kern, k)
        opaque[k] = ca.Function(f.name(), f.sx_in(), f.call(f.sx_in()), f.name_in(),
                                f.name_out(), {"never_inline": True})
    return dataclasses.replace(kern, **opaque)


def compute_cost(scenario: Scenario, W_bar: np.ndarray, cache: bool = True) -> dict[str, Any]:
    """Per-agent operation counts of the learning (16)(17) and experience (27) steps.

    Counting walks every SX instruction of ten expanded firmware steps (≈ 100 k calls
    into CasADi, 0.6 s), so the result is kept in the compile cache's index
    (:func:`formlearn_sym.solver.compile.index_put`) under the SHA-256 of the whole scenario,
    the bits of W̄, this package's source and CasADi's version: any change of what the
    counts depend on recomputes them.

    Parameters
    ----------
    scenario : Scenario
    W_bar : (N, N_n, 3) array
    cache : bool
        Read and write the cached counts (default True).

    Returns
    -------
    dict
        ``learning_step`` and ``experience_step`` (each ``flops``, ``transcendental``,
        ``sx_instructions``: lists over agents) and ``ratio`` (experience/learning flops
        per agent), as ``summary.json`` stores them.
    """
    if not cache:
        return _compute_cost(scenario, W_bar)
    W = np.ascontiguousarray(W_bar, dtype=float)
    h = hashlib.sha256(json.dumps(scenario_to_dict(scenario), sort_keys=True).encode())
    h.update(f"\0{W.shape}\0".encode())
    h.update(W.tobytes())
    h.update(f"\0{package_digest()}\0{ca.__version__}\0compute_cost".encode())
    key = h.hexdigest()[:40]
    cached = index_get_json("cost", key)
    if cached is not None:
        return cached
    out = _compute_cost(scenario, W_bar)
    index_put("cost", key, json.dumps(out))
    return out


def _compute_cost(scenario: Scenario, W_bar: np.ndarray) -> dict[str, Any]:
    """:func:`compute_cost` without the cache."""
    out: dict[str, Any] = {}
    kern = counting_kernels(scenario)
    for mode in ("learning", "experience"):
        costs = [step_cost(scenario, a.id, mode, W_bar[i] if mode == "experience" else None, kern)
                 for i, a in enumerate(scenario.agents)]
        out[f"{mode}_step"] = {k: [getattr(c, k) for c in costs]
                               for k in ("flops", "transcendental", "sx_instructions")}
    lf, ef = (np.asarray(out[k]["flops"], float) for k in ("learning_step", "experience_step"))
    out["ratio"] = (ef / lf).tolist()
    out["counts"] = ("operations of the firmware step expanded to SX: every instruction "
                     "except inputs, outputs and constants")
    return out
