"""The check of a run's scenario: ``formlearn check``'s function, kept in the compile cache.

Every run's report carries the check of its scenario (:func:`formlearn_sym.check.run_check`:
the same conditions, rules and verdicts ``formlearn check`` prints), written as the run's
``check.json``. Two things keep it from slowing a run down:

* the sampled observer's stability boundaries are not searched (a few dozen period maps,
  seconds to tens of seconds; ``formlearn check`` searches them): the radii are the same;
* the result is kept in the compile cache's index under the SHA-256 of the whole scenario,
  this package's source and the versions of CasADi and NumPy, so a run of a scenario
  checked before reads it back (about a millisecond) and only a new scenario pays for the
  check (about 1 s on ``scaled``, the kernels the run built reused).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

__all__ = ["run_conditions", "conditions_key", "zero_estimates_hint"]


def conditions_key(scenario) -> str:
    """The cache key of the check of ``scenario`` (40 hex digits)."""
    import casadi as ca
    import numpy as np

    from ..scenario import scenario_to_dict
    from ..solver.compile import package_digest

    h = hashlib.sha256(json.dumps(scenario_to_dict(scenario), sort_keys=True).encode())
    h.update(f"\0{package_digest()}\0{ca.__version__}\0{np.__version__}\0run_check".encode())
    return h.hexdigest()[:40]


def run_conditions(scenario, kernels: dict | None = None, cache: bool = True) -> dict[str, Any]:
    """``run_check(scenario, boundaries=False).to_dict()``, read from the cache when it is there.

    Parameters
    ----------
    scenario : Scenario
    kernels : dict, optional
        The scenario's kernels (a run's network's), reused by the lower-layer parts.
    cache : bool
        Read and write the cached result (default True).

    Returns
    -------
    dict
        The JSON-ready report (``formlearn check --json`` without the boundary search).
    """
    from ..io import json_text
    from ..solver.compile import index_get_json, index_put

    key = conditions_key(scenario) if cache else ""
    cached = index_get_json("check", key) if cache else None
    if cached is not None:
        return cached
    from ..check.run import run_check  # only now: a cached check imports none of it

    data = json.loads(json_text(run_check(scenario, boundaries=False, kernels=kernels).to_dict(),
                                sort_keys=False))
    if cache:
        index_put("check", key, json.dumps(data))
    return data


def zero_estimates_hint(scenario) -> str | None:
    """What helps a run with sampled links that starts its observers at zero, or None."""
    from ..check.comms import zero_start_jump
    from ..comms.setup import comms_setup

    if not hasattr(scenario, "comms") or scenario.leader.estimates0 != "zero":
        return None
    setup = comms_setup(scenario)
    if setup.ideal:
        return None
    jump = zero_start_jump(scenario, setup)
    return None if jump is None else jump[1]
