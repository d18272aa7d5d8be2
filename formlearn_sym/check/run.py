"""``run_check``: every part of the check for one scenario."""

from __future__ import annotations

import dataclasses
import math
import time as _time
from pathlib import Path

import numpy as np

from ..network.kernels import kernel_functions
from ..scenario import Scenario, load_preset
from .assumption1 import check_assumption1
from .assumption2 import check_assumption2
from .comms import check_comms
from .inputs import DEFAULT_TOL, leader_matrix, leader_state, scenario_graph
from .lower_layer import DEFAULT_ORBIT_SAMPLES, check_lower_layer, reference_thrust
from .excitation import DEFAULT_PE_THRESHOLD, load_results, partial_pe
from .report import CheckReport, Finding, LowerLayerReport, PartialPEReport, ThrustReport
from .theorem1 import check_theorem1
from .theorem2 import DEFAULT_HEADINGS, check_theorem2
from .wave_filter import with_wave_filter

__all__ = ["run_check"]


def _partial_pe_from_file(sc: Scenario, path, threshold: float, phase: str | None) -> PartialPEReport:
    data = load_results(path, sc, phase)
    name = str(data["phase"])
    pe = partial_pe(sc, data["time"], data["nu"], threshold,
                    source=str(path) + (f" [{name}]" if name else ""),
                    chi_hat=data.get("chi_hat"), chi0=data.get("chi0"))
    status = str(data["status"]) if "status" in data else "ok"
    if status != "ok":
        pe = dataclasses.replace(pe, status=status, warnings=pe.warnings + (Finding(
            "partial_pe.status", f"the run's status is {status!r}: the orbit is truncated "
            "and the levels describe its last period before the stop"),))
    return pe


def _lower_parts(sc: Scenario, samples: int, tau_max,
                 kernels: dict | None = None) -> tuple[LowerLayerReport, ThrustReport]:
    """Both lower-layer parts; a scenario whose plant cannot be built (singular M) fails them."""
    try:
        kern = kernels if kernels is not None else kernel_functions(sc)
        return (check_lower_layer(sc, samples, kern), reference_thrust(sc, tau_max, kernels=kern))
    except np.linalg.LinAlgError as exc:
        why = (Finding("lower_layer.unavailable",
                       f"the lower-layer graph cannot be evaluated: {str(exc).splitlines()[-1]}"),)
        return (LowerLayerReport(math.nan, 0, (), failures=why),
                ThrustReport(math.nan, 0, (), failures=why))


def _comms_part(sc: Scenario, boundaries: bool):
    """The comms part (None for an ideal ``[comms]``, or a scenario without one)."""
    if not hasattr(sc, "comms"):
        return None
    return check_comms(sc, boundaries=boundaries)


def run_check(scenario: Scenario | str, results_path: str | Path | None = None,
              tol: float = DEFAULT_TOL, headings: int = DEFAULT_HEADINGS,
              pe_threshold: float = DEFAULT_PE_THRESHOLD, phase: str | None = None,
              orbit_samples: int = DEFAULT_ORBIT_SAMPLES, tau_max=None,
              boundaries: bool = True, kernels: dict | None = None) -> CheckReport:
    """Check Assumptions 1–2, Theorems 1–2, the lower layer (and partial PE given a run).

    Works on any :class:`~formlearn_sym.scenario.Scenario` object, including ones the loader
    would reject (e.g. built with :func:`dataclasses.replace`): a broken condition is reported
    as a failure with a message, never raised.

    Parameters
    ----------
    scenario : Scenario or str
        The scenario, or the name of a shipped preset.
    results_path : str or Path, optional
        A ``results.npz`` of ``formlearn run``; adds the partial PE levels (and the observer
        error decay rate of the run).
    tol : float
        Relative tolerance of the eigenvalue tests.
    headings : int
        Reference headings sampled for the nominal tracking-error Jacobian.
    pe_threshold : float
        Activation threshold of the neurons near the orbit.
    phase : str, optional
        Phase group of the results file (default ``learning``; see :func:`load_results`).
    orbit_samples : int
        Samples of the reference orbit for the lower-layer eigenvalues.
    tau_max : array_like, optional
        Thrust limits (3,) or (N, 3) in N, N, N·m: the thrust part then has margins and can
        fail. Default: the scenario's own limits (``[actuators] tau_max``, ``[[agents]]
        tau_max``) when any is finite, else none.
    boundaries : bool
        Search the sampled observer's largest stable period and delay (a ``[comms]``
        scenario; a few dozen period maps). A run's report leaves them out.
    kernels : dict, optional
        The scenario's kernels (:func:`~formlearn_sym.network.kernels.kernel_functions`),
        e.g. a run's network's; built when omitted.

    Returns
    -------
    CheckReport

    Raises
    ------
    ScenarioError
        Unknown preset name, or a scenario too malformed to analyse (A0 or χ0 not finite or
        beyond 1e150, edges naming nodes that do not exist).
    ResultsFileError
        Unreadable or inconsistent results file.
    """
    start = _time.perf_counter()
    sc = load_preset(scenario) if isinstance(scenario, str) else scenario
    scenario_graph(sc), leader_matrix(sc), leader_state(sc)  # malformed: raise before any work
    pe = None
    if results_path is not None:
        pe = _partial_pe_from_file(sc, results_path, pe_threshold, phase)
    if tau_max is None and sc.thrust_limited:
        tau_max = sc.thrust_limits()  # the scenario's [actuators] / [[agents]] tau_max
    lower, thrust = _lower_parts(sc, orbit_samples, tau_max, kernels)
    return with_wave_filter(CheckReport(  # the [wave_filter] part (check/wave_filter.py)
        scenario=sc.name, n_agents=sc.n_agents, tolerance=tol,
        assumption1=check_assumption1(sc, tol), assumption2=check_assumption2(sc, tol),
        theorem1=check_theorem1(sc, tol), theorem2=check_theorem2(sc, tol, headings),
        partial_pe=pe, lower_layer=lower, thrust=thrust, comms=_comms_part(sc, boundaries),
        elapsed_s=_time.perf_counter() - start), sc, orbit_samples)
