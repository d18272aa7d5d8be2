"""Stability checks: the paper's conditions, and the lower layer beyond them.

Holds one module per condition, the report and the command; may import scenario, network,
upper, lower, sea, comms and the base modules (never the solver: nothing is simulated).

``formlearn check`` answers, before anything is simulated, whether a scenario satisfies the
conditions under which the paper's guarantees hold, and by how much — one module per
condition:

* :mod:`~formlearn_sym.check.assumption1` — the eigenvalues of A0 lie on the imaginary axis
  and are semisimple: the leader is neutrally stable.
* :mod:`~formlearn_sym.check.assumption2` — the digraph has a directed spanning tree rooted at
  the leader; on failure the agents the leader cannot reach are named.
* :mod:`~formlearn_sym.check.theorem1` — the observer error dynamics (5)(6), from the CasADi
  Jacobian of the observer network, are Hurwitz; cross-checked against the closed form.
* :mod:`~formlearn_sym.check.theorem2` — K1, K2, M_i SPD, σ, Γ > 0, the proof's K2 − K1 ≻ 0,
  the nominal tracking-error Jacobian (18) Hurwitz; the printed λ(K2) > 2 λ(K1) as a warning.
* :mod:`~formlearn_sym.check.lower_layer` — beyond the paper: the eigenvalues of the lower
  layer's (η, ν) Jacobian with Ŵ = 0 at the initial state and along the reference orbit (a
  LOCAL condition), and the thrust needed to hold the orbit (a NECESSARY condition).
* :mod:`~formlearn_sym.check.excitation` — given a run, the partial persistent excitation of
  Theorem 4 (informational).

:mod:`~formlearn_sym.check.eigen` holds the eigen-analysis helpers,
:mod:`~formlearn_sym.check.report` the report dataclasses and their one serialiser,
:mod:`~formlearn_sym.check.run` :func:`run_check`, :mod:`~formlearn_sym.check.cli` the command.
"""

# the names below are imported from their modules on first use: importing one module of
# the check (a run reads check.inputs) does not import the others (CasADi graphs, SciPy)
_WHERE = {
    "ResultsFileError": "..errors",
    "check_assumption1": ".assumption1", "check_assumption2": ".assumption2",
    "add_check_arguments": ".cli", "check_command": ".cli", "main": ".cli",
    "block_eigvals": ".eigen", "group_eigenvalues": ".eigen", "match_eigenvalues": ".eigen",
    "DEFAULT_TOL": ".inputs",
    "DEFAULT_ORBIT_SAMPLES": ".lower_layer", "DEFAULT_THRUST_SAMPLES": ".lower_layer",
    "LEARNING_MARGIN": ".lower_layer", "check_lower_layer": ".lower_layer",
    "lower_layer_function": ".lower_layer", "observer_reference_function": ".lower_layer",
    "reference_orbit": ".lower_layer", "reference_state_function": ".lower_layer",
    "reference_thrust": ".lower_layer",
    "DEFAULT_PE_THRESHOLD": ".excitation", "load_results": ".excitation",
    "observer_decay_rate": ".excitation", "partial_pe": ".excitation",
    "run_check": ".run",
    "check_theorem1": ".theorem1", "observer_error_function": ".theorem1",
    "observer_error_jacobian_function": ".theorem1", "observer_network_function": ".theorem1",
    "DEFAULT_HEADINGS": ".theorem2", "check_theorem2": ".theorem2",
    "tracking_error_function": ".theorem2", "tracking_error_jacobian_function": ".theorem2",
    **{name: ".report" for name in (
        "AgentExcitation", "AgentGainReport", "AgentLowerLayer", "AgentThrust",
        "Assumption1Report", "Assumption2Report", "CheckReport", "EigenGroup", "Finding",
        "LowerLayerReport", "PartialPEReport", "Theorem1Report", "Theorem2Report",
        "ThrustReport", "to_data")},
}


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_WHERE[name], __name__), name)
    globals()[name] = value  # once: later lookups do not come here
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))


__all__ = [
    "DEFAULT_TOL",
    "DEFAULT_HEADINGS",
    "DEFAULT_PE_THRESHOLD",
    "DEFAULT_ORBIT_SAMPLES",
    "DEFAULT_THRUST_SAMPLES",
    "LEARNING_MARGIN",
    "ResultsFileError",
    "Finding",
    "EigenGroup",
    "Assumption1Report",
    "Assumption2Report",
    "Theorem1Report",
    "AgentGainReport",
    "Theorem2Report",
    "AgentExcitation",
    "PartialPEReport",
    "AgentLowerLayer",
    "LowerLayerReport",
    "AgentThrust",
    "ThrustReport",
    "CheckReport",
    "to_data",
    "block_eigvals",
    "group_eigenvalues",
    "match_eigenvalues",
    "observer_network_function",
    "observer_error_function",
    "observer_error_jacobian_function",
    "tracking_error_function",
    "tracking_error_jacobian_function",
    "observer_reference_function",
    "reference_state_function",
    "lower_layer_function",
    "reference_orbit",
    "check_assumption1",
    "check_assumption2",
    "check_theorem1",
    "check_theorem2",
    "check_lower_layer",
    "reference_thrust",
    "load_results",
    "partial_pe",
    "observer_decay_rate",
    "run_check",
    "add_check_arguments",
    "check_command",
    "main",
]
