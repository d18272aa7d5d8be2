"""Sweeps: many formlearn runs over grids, seeded samples and digraphs, on Dask.

Holds the spec, the points, the runner and the sweep's outputs; may import run, results,
comms, network and solver (the estimate reads a point's structure), scenario and the base
modules.

A sweep spec (TOML) names a base scenario and the axes to vary:

* ``[[grid]]`` — values of any scenario field given by its dotted TOML path
  (``gains.Gamma``, ``rbf.nodes``, ``agents.*.hydro.m``; ``*`` means every element);
* ``[[graphs]]`` — alternative digraphs (``name``, ``edges``);
* ``[random]`` — seeded samples: initial positions moved within a radius, every
  hydrodynamic coefficient scaled by 1 ± p %.

The package follows the life of a sweep:

* :mod:`.spec` — the TOML layout and its validation (:func:`load_sweep_spec`), including
  the limit on the number of points, counted before any point exists;
* :mod:`.points` — the product of the axes, each point a validated scenario with a key
  (:func:`expand_points`, :func:`point_key`); :mod:`.paths` sets dotted paths;
* :mod:`.runner` — :func:`run_point` (what a worker runs: the pipeline with the spec's
  steps) and :func:`run_sweep` (Dask LocalCluster or a scheduler, resume, signals);
* :mod:`.table` — ``sweep.csv`` (:func:`read_table`); :mod:`.plots` — ``plots/*.png``;
* :mod:`.estimate` — the time a sweep will take; :mod:`.cli` — ``formlearn sweep``.

Each point is shipped to a worker as a plain dict
(:func:`~formlearn_sym.scenario.scenario_to_dict`); the worker rebuilds the scenario and
its CasADi functions and runs :func:`run_point` — the same function the serial mode
calls, so results do not depend on where a point ran. A point's files go to
``DIR/points/<key>/``; a point whose ``point.json`` holds a final status
(:data:`COMPLETE`) is not run again, so re-running a spec resumes it. See
``docs/sweep.md``.
"""

from .cli import add_sweep_arguments, dry_run, sweep_command
from .estimate import Estimate, estimate_sweep
from .paths import set_path
from .plots import FIGURES_OF_MERIT, plot_sweep, sweep_figure
from .points import SweepPoint, expand_points, iter_points, point_key
from .runner import COMPLETE, SweepInterrupted, SweepResult, run_point, run_sweep
from .spec import (DEFAULT_MAX_POINTS, STEPS, Axis, RandomSpec, RunOptions, SweepSpec, load_sweep_spec,
                   sweep_spec_from_dict)
from .table import is_reserved_column, is_timing_column, read_table

__all__ = [
    "COMPLETE",
    "STEPS",
    "DEFAULT_MAX_POINTS",
    "Axis",
    "RandomSpec",
    "RunOptions",
    "SweepSpec",
    "SweepPoint",
    "SweepResult",
    "SweepInterrupted",
    "Estimate",
    "load_sweep_spec",
    "sweep_spec_from_dict",
    "iter_points",
    "expand_points",
    "point_key",
    "set_path",
    "run_point",
    "run_sweep",
    "read_table",
    "is_timing_column",
    "is_reserved_column",
    "estimate_sweep",
    "plot_sweep",
    "sweep_figure",
    "FIGURES_OF_MERIT",
    "add_sweep_arguments",
    "sweep_command",
    "dry_run",
]
