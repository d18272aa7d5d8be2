"""The wave filter's own stability: eigenvalues of the filter with the lower layer (a LOCAL condition).

With ``[wave_filter]`` on, each agent's lower layer carries the filter's states
(:mod:`formlearn_sym.sea.wave_filter`): resonators driven by z2 (``harmonic``), notches on
the measurement (``measurement``) or on the training error (``training``). This part of
``formlearn check`` linearises plant (1), controller (16) and the filter together, the
(6 + n_f)-state block of each agent, along the reference orbit (z = 0, observers converged,
the filter at rest, one leader period sampled as in
:mod:`~formlearn_sym.check.lower_layer`), with ŴᵀS = F: the loop the filter works in once
the network has learned (with Ŵ = 0 the lower layer itself may grow slowly, which
:mod:`~formlearn_sym.check.lower_layer` reports). The same block without the filter is
evaluated too: the difference is the filter's doing.

It counts as a **failure** when the filtered block has an eigenvalue with a positive real
part anywhere on the orbit: small deviations then grow there, and the filter, not the
learning, is the cause when the block without it decays. A decay slower than
:data:`SLOW_DECAY` 1/s is a **warning**: the filter's transients (a resonator still ringing
from the start of a phase) last longer than ln(100)/rate seconds.

The part is attached to the report by :func:`with_wave_filter` (a
:class:`WaveFilterCheckReport` is a :class:`~formlearn_sym.check.report.CheckReport` with
one more part); without ``[wave_filter]`` the report is returned unchanged.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import ClassVar

import casadi as ca
import numpy as np

from ..network.kernels import kernel_functions
from ..network.lower import extra_fields, lower_graph
from ..scenario import Scenario
from .lower_layer import DEFAULT_ORBIT_SAMPLES, reference_orbit, reference_state_function
from .report import CheckReport, Finding, _Conditions, _Serialisable
from .text import fmt_c, fmt_rate

__all__ = ["SLOW_DECAY", "AgentWaveFilter", "WaveFilterReport", "WaveFilterCheckReport",
           "wave_filter_block_function", "check_wave_filter", "with_wave_filter",
           "format_wave_filter"]

#: Warning below this decay rate (1/s) of the slowest mode of the filtered block.
SLOW_DECAY = 0.01


@dataclass(frozen=True)
class AgentWaveFilter(_Serialisable):
    """One agent's filtered lower layer along the reference orbit.

    Attributes
    ----------
    id : int
    max_real : float
        Largest real part of the filtered block's eigenvalues over the orbit (1/s).
    slowest : complex
        That eigenvalue.
    time : float
        Where on the orbit (s from the period's start).
    unfiltered_max_real : float
        The same for the block without the filter (plant + controller, ŴᵀS = F).
    """

    id: int
    max_real: float
    slowest: complex
    time: float
    unfiltered_max_real: float


@dataclass(frozen=True)
class WaveFilterReport(_Conditions):
    """Eigenvalues of the filter with the lower layer (a LOCAL condition).

    Attributes
    ----------
    variant : str
    frequencies : tuple of float
        ω_j (rad/s).
    states : int
        Filter states per agent.
    period : float
    samples : int
    agents : tuple of AgentWaveFilter
    failures, warnings : tuple of Finding
    """

    variant: str
    frequencies: tuple[float, ...]
    states: int
    period: float
    samples: int
    agents: tuple[AgentWaveFilter, ...]
    failures: tuple[Finding, ...] = ()
    warnings: tuple[Finding, ...] = ()

    kind: ClassVar[str] = "local"
    _json_extra: ClassVar[tuple[str, ...]] = ("kind", "max_real")

    @property
    def max_real(self) -> float:
        """Largest real part over the agents and the orbit (1/s)."""
        return max((a.max_real for a in self.agents), default=-math.inf)


def wave_filter_block_function(scenario: Scenario, kernels: dict | None = None) -> ca.Function:
    """The filtered lower layer of all agents with ŴᵀS = F, and its per-agent Jacobians.

    Returns
    -------
    casadi.Function
        Inputs ``eta``, ``nu``, ``eta_ref``, ``eta_ref_dot``, ``eta_ref_ddot`` (3×N),
        ``filter`` (n_f×N); outputs ``J`` ((6+n_f)×(6+n_f)N, agent k's block in columns
        k(6+n_f)…, states [η, ν, filter]) and ``J0`` (6×6N, the block without the filter).
    """
    sc = scenario
    N = sc.n_agents
    n_f = dict(extra_fields(sc))["wave_filter"]
    kern = kernels if kernels is not None else kernel_functions(sc)
    # one symbol per agent and quantity: the Jacobian takes symbols, not slices of one
    e, v, f = ([ca.MX.sym(f"{n}_{k}", m) for k in range(N)]
               for n, m in (("eta", 3), ("nu", 3), ("filter", n_f)))
    eta, nu, wf = ca.horzcat(*e), ca.horzcat(*v), ca.horzcat(*f)
    refs = [ca.MX.sym(n, 3, N) for n in ("eta_ref", "eta_ref_dot", "eta_ref_ddot")]
    low = lower_graph(sc, kern, eta, nu, None, *refs, wf=wf)
    plain = dataclasses.replace(sc, wave_filter=dataclasses.replace(sc.wave_filter, enabled=False))
    low0 = lower_graph(plain, kern, eta, nu, None, *refs)
    blocks, blocks0 = [], []
    for k in range(N):  # agents couple only through the observers: one block each
        fk = ca.vertcat(low["eta_dot"][:, k], low["nu_dot"][:, k], low["wf_dot"][:, k])
        blocks.append(ca.jacobian(fk, ca.vertcat(e[k], v[k], f[k])))
        f0 = ca.vertcat(low0["eta_dot"][:, k], low0["nu_dot"][:, k])
        blocks0.append(ca.jacobian(f0, ca.vertcat(e[k], v[k])))
    return ca.Function("wave_filter_block", [eta, nu, *refs, wf],
                       [ca.horzcat(*blocks), ca.horzcat(*blocks0)],
                       ["eta", "nu", "eta_ref", "eta_ref_dot", "eta_ref_ddot", "filter"], ["J", "J0"])


def _max_eig(J: np.ndarray) -> complex:
    if not np.all(np.isfinite(J)):
        return complex(math.inf)
    ev = np.linalg.eigvals(J)
    return complex(ev[int(np.argmax(ev.real))])


def check_wave_filter(scenario: Scenario, samples: int = DEFAULT_ORBIT_SAMPLES,
                      kernels: dict | None = None) -> WaveFilterReport | None:
    """The filter's stability with the lower layer along the orbit (module docstring).

    Returns
    -------
    WaveFilterReport or None
        None without ``[wave_filter]``.
    """
    sc = scenario
    if not sc.wave_filtered:
        return None
    N = sc.n_agents
    n_f = dict(extra_fields(sc))["wave_filter"]
    t, chi0, T = reference_orbit(sc, samples)
    kern = kernels if kernels is not None else kernel_functions(sc)
    eta, nu, ref, rd, rdd = (np.asarray(v) for v in
                             reference_state_function(sc, kern).map(t.size)(chi0.T))
    out = wave_filter_block_function(sc, kern).map(t.size)(eta, nu, ref, rd, rdd,
                                                           np.zeros((n_f, N * t.size)))
    J, J0 = np.asarray(out[0]), np.asarray(out[1])
    m = 6 + n_f
    agents = []
    for k, a in enumerate(sc.agents):
        lam = [_max_eig(J[:, (p * N + k) * m:(p * N + k + 1) * m]) for p in range(t.size)]
        lam0 = [_max_eig(J0[:, (p * N + k) * 6:(p * N + k + 1) * 6]).real for p in range(t.size)]
        j = int(np.argmax([z.real for z in lam]))
        agents.append(AgentWaveFilter(a.id, float(lam[j].real), lam[j], float(t[j]), float(max(lam0))))
    return WaveFilterReport(sc.wave_filter.variant, sc.wave_filter.frequencies(sc.waves), n_f, T,
                            int(t.size), tuple(agents), *_findings(sc, agents))


def _findings(sc: Scenario, agents: list[AgentWaveFilter]) -> tuple[tuple, tuple]:
    variant = sc.wave_filter.variant
    bad = [a for a in agents if not a.max_real <= 0]
    fails, warns = [], []
    if bad:
        a = max(bad, key=lambda b: b.max_real)
        cause = ("the block without the filter decays there (max Re "
                 f"{a.unfiltered_max_real:+.4g} 1/s): the filter is the cause"
                 if a.unfiltered_max_real < 0 else
                 f"the block without the filter grows too (max Re {a.unfiltered_max_real:+.4g} 1/s)")
        fails.append(Finding(
            "wave_filter.stability",
            f"agents {[b.id for b in bad]}: plant (1) + controller (16) with the {variant} wave "
            f"filter (W^T S = F) grows along the reference orbit. Worst, agent {a.id} at t = "
            f"{a.time:.4g} s: eigenvalue {fmt_c(a.slowest)}, growth {fmt_rate(a.max_real)}; "
            f"{cause}. This is a LOCAL (linearised) condition"))
    slow = [a for a in agents if a not in bad and a.max_real > -SLOW_DECAY]
    if slow:
        a = max(slow, key=lambda b: b.max_real)
        warns.append(Finding(
            "wave_filter.slow",
            f"agents {[b.id for b in slow]}: the slowest mode of the filtered lower layer decays "
            f"at {-a.max_real:.3g} 1/s (agent {a.id}, eigenvalue {fmt_c(a.slowest)}), below "
            f"{SLOW_DECAY:g} 1/s: its transients last over {math.log(100) / SLOW_DECAY:.0f} s"))
    return tuple(fails), tuple(warns)


def format_wave_filter(w: WaveFilterReport) -> list[str]:
    """The lines of ``formlearn check`` for this part."""
    tag = "PASS" if w.ok else "FAIL"
    L = [f"[{tag}] Wave filter   {w.variant} at {', '.join(f'{x:g}' for x in w.frequencies)} "
         f"rad/s ({w.states} states per agent) with plant (1) + controller (16), W^T S = F, "
         f"along the reference orbit (LOCAL)"]
    for a in w.agents:
        L.append(f"       agent {a.id}: max Re = {fmt_rate(a.max_real)} at t = {a.time:.4g} s "
                 f"(eigenvalue {fmt_c(a.slowest)}); without the filter {a.unfiltered_max_real:+.4g} 1/s")
    return L


@dataclass(frozen=True)
class WaveFilterCheckReport(CheckReport):
    """A :class:`~formlearn_sym.check.report.CheckReport` with the wave filter's part.

    Attributes
    ----------
    wave_filter : WaveFilterReport or None
    """

    wave_filter: WaveFilterReport | None = field(default=None, metadata={"omit_none": True})

    def _parts(self) -> tuple:
        return super()._parts() + ((self.wave_filter,) if self.wave_filter is not None else ())

    def format_text(self) -> str:
        """The report's text with this part after the others (before the findings)."""
        lines = super().format_text().split("\n")
        if self.wave_filter is None:
            return "\n".join(lines)
        # the parts end at the first blank line after the header's
        end = next((i for i in range(2, len(lines)) if lines[i] == ""), len(lines))
        return "\n".join(lines[:end] + format_wave_filter(self.wave_filter) + lines[end:])


def with_wave_filter(report: CheckReport, scenario: Scenario,
                     samples: int = DEFAULT_ORBIT_SAMPLES) -> CheckReport:
    """``report`` with the wave filter's part (unchanged without ``[wave_filter]``, or for a
    scenario whose lower layer cannot be evaluated: that part already failed)."""
    if not getattr(scenario, "wave_filtered", False):
        return report
    start = time.perf_counter()
    try:
        part = check_wave_filter(scenario, samples)
    except np.linalg.LinAlgError:
        return report
    fields_ = {f.name: getattr(report, f.name) for f in dataclasses.fields(report)}
    fields_["elapsed_s"] = report.elapsed_s + time.perf_counter() - start
    return WaveFilterCheckReport(**fields_, wave_filter=part)
