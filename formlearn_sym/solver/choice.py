"""``solver.method = "auto"``: the low-rank integrator wherever a C compiler exists.

``auto`` resolves, once per simulation, to

``lowrank``
    when a C compiler (``$CC`` or gcc) is on the PATH and no replacement right-hand side
    was passed to :func:`~formlearn_sym.solver.engine.simulate`: the explicit DP5 loop of
    :mod:`formlearn_sym.solver.lowrank` carries every option of the scenario (time, held
    inputs, extra per-agent states, held messages) and restarts at no cost at every event;
``adams``
    when no C compiler exists: on CasADi's virtual machine Adams with functional iteration
    is about 4× faster than BDF, whose Newton matrix the VM evaluates slowly (300 s of
    ``scaled``: 9.5 s against 42 s, docs/speed.md); ``bdf`` instead when the scenario has
    time or held inputs (a current, waves, navigation noise, a non-ideal link), whose
    restarts cost a multistep method its history, or a replacement right-hand side was
    given.

The shipped ``scaled*`` presets use ``auto``; ``paper`` keeps ``bdf``. The method actually
used is what a run records (``stats["method"]``, and ``stats["method_requested"] =
"auto"``), so summaries and reports name it.
"""

from __future__ import annotations

import dataclasses

__all__ = ["AUTO", "resolve_method", "resolve_settings"]

#: The ``solver.method`` value that picks a method per run.
AUTO = "auto"


def _held_or_timed(scenario) -> bool:
    """True when the scenario's network has time or held inputs (restarts)."""
    from ..comms.setup import comms_active

    return (scenario.time_varying or scenario.navigation.enabled or comms_active(scenario))


def resolve_method(scenario, settings=None, rhs=None) -> str:
    """The method ``settings.method`` (default ``scenario.solver``) stands for in a run.

    ``bdf``, ``adams`` and ``lowrank`` stand for themselves; ``auto`` is ``lowrank`` when a
    C compiler exists and no replacement right-hand side ``rhs`` is given, else ``adams`` or
    ``bdf`` (module docstring).
    """
    so = settings or scenario.solver
    if so.method != AUTO:
        return so.method
    from .compile import compiler_available

    if rhs is None and compiler_available():
        return "lowrank"
    return "bdf" if rhs is not None or _held_or_timed(scenario) else "adams"


def resolve_settings(scenario, settings=None, rhs=None):
    """``settings`` (default ``scenario.solver``) with ``auto`` replaced by the method used."""
    so = settings or scenario.solver
    if so.method != AUTO:
        return so
    return dataclasses.replace(so, method=resolve_method(scenario, so, rhs))
