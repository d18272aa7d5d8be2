"""``solver.method = "auto"``: the low-rank integrator where it applies, else CVODES BDF.

``auto`` resolves, once per simulation, to

``lowrank``
    when a C compiler (``$CC`` or gcc) is on the PATH and nothing in the scenario refuses
    the method: the explicit DP5 loop of :mod:`formlearn_sym.lowrank` reads neither time,
    nor held inputs, nor extra per-agent states, nor held messages;
``bdf``
    otherwise: the scenario has ``[current]``, ``[waves]``, ``[navigation]``,
    ``actuators.rate_max`` or ``actuators.anti_windup`` (rule ``sea_options_need_cvodes``
    for an explicit ``lowrank``), a non-ideal ``[comms]`` (the hybrid run of
    :mod:`formlearn_sym.hybrid`, CVODES only), a replacement right-hand side was passed to
    :func:`~formlearn_sym.simulate.simulate`; or no C compiler exists and one of those
    options is on (BDF then runs on CasADi's virtual machine);
``adams``
    when no C compiler exists and nothing refuses ``lowrank``: on CasADi's virtual machine
    Adams with functional iteration is about 4× faster than BDF, whose Newton matrix the VM
    evaluates slowly (300 s of ``scaled``: 9.5 s against 42 s, docs/speed.md), and as close
    to a tight run (9.9e-3 m against 1.5e-2 m over 0–20 s).

The shipped ``scaled*`` presets use ``auto``: on them ``lowrank`` is faster (300 s of
learning 7.9×, 1000 s 4.7–6.7× in CPU time, docs/speed.md) and closer to a tight run
(max |η − η_tight| over 0–20 s 2.4e-3 m against BDF's 1.5e-2 m). ``paper`` keeps ``bdf``.
The method actually used is what a run records (``stats["method"]``, and
``stats["method_requested"] = "auto"``), so summaries and reports name it.
"""

from __future__ import annotations

import dataclasses

__all__ = ["AUTO", "lowrank_refusal", "resolve_method", "resolve_settings"]

#: The ``solver.method`` value that picks a method per run.
AUTO = "auto"


def lowrank_refusal(scenario) -> str | None:
    """Why ``lowrank`` cannot simulate ``scenario`` (a short phrase), or None if it can.

    Parameters
    ----------
    scenario : Scenario
    """
    on = [f"[{name}]" for name in ("current", "waves", "navigation")
          if getattr(scenario, name).enabled]
    if scenario.rate_limited:
        on.append("actuators.rate_max")
    if scenario.actuators.anti_windup:
        on.append("actuators.anti_windup")
    if on:
        return "time or held inputs of " + ", ".join(on)
    from .comms.setup import comms_active

    if comms_active(scenario):
        return "a non-ideal [comms] (the hybrid run)"
    return None


def resolve_method(scenario, settings=None, rhs=None) -> str:
    """The method ``settings.method`` (default ``scenario.solver``) stands for in a run.

    ``bdf``, ``adams`` and ``lowrank`` stand for themselves; ``auto`` is ``lowrank`` when a
    C compiler exists, no replacement right-hand side ``rhs`` is given and
    :func:`lowrank_refusal` finds nothing; ``adams`` (on the virtual machine) when only the
    compiler is missing; else ``bdf``.
    """
    so = settings or scenario.solver
    if so.method != AUTO:
        return so.method
    from .compile import compiler_available

    if rhs is None and lowrank_refusal(scenario) is None:
        return "lowrank" if compiler_available() else "adams"
    return "bdf"


def resolve_settings(scenario, settings=None, rhs=None):
    """``settings`` (default ``scenario.solver``) with ``auto`` replaced by the method used."""
    so = settings or scenario.solver
    if so.method != AUTO:
        return so
    return dataclasses.replace(so, method=resolve_method(scenario, so, rhs))
