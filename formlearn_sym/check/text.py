"""The text of ``formlearn check``: one function per part of the report."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

if TYPE_CHECKING:  # pragma: no cover
    from .report import CheckReport, EigenGroup

__all__ = ["format_report", "fmt_c", "fmt_pm", "fmt_groups", "fmt_reals", "fmt_rate"]


def fmt_c(z: complex) -> str:
    """A complex number with round-off parts dropped: ``-5``, ``0.1j``, ``-1+2j``."""
    z = complex(z)
    re = 0.0 if abs(z.real) < 1e-12 * max(1.0, abs(z)) else z.real
    im = 0.0 if abs(z.imag) < 1e-12 * max(1.0, abs(z)) else z.imag
    if im == 0.0:
        return f"{re:.6g}"
    if re == 0.0:
        return f"{im:.6g}j"
    return f"{re:.6g}{im:+.6g}j"


def fmt_pm(z: complex) -> str:
    """A complex-conjugate pair as ``a±bj`` (a real eigenvalue as itself)."""
    z = complex(z)
    if fmt_c(z.imag) == "0" or z.imag == 0:
        return fmt_c(z.real)
    re = fmt_c(z.real)
    return f"{'' if re == '0' else re}±{fmt_c(abs(z.imag))}j"


def fmt_groups(groups: Sequence["EigenGroup"], limit: int = 8) -> str:
    """Eigenvalue groups as ``a (x3), b, ...``."""
    items = [f"{fmt_c(g.value)}" + (f" (x{g.multiplicity})" if g.multiplicity > 1 else "")
             for g in groups[:limit]]
    if len(groups) > limit:
        items.append(f"... ({len(groups) - limit} more)")
    return ", ".join(items)


def fmt_reals(vals: Sequence[float]) -> str:
    """``[a, b, c]`` with 6 significant digits."""
    return "[" + ", ".join(f"{v:.6g}" for v in vals) + "]"


def fmt_rate(lam: float) -> str:
    """A growth rate with its e-folding time: ``+252 1/s (grows e-fold in 3.97 ms)``."""
    if not math.isfinite(lam):
        return f"{lam:g} 1/s"
    if lam == 0:
        return "0 1/s"
    t = 1.0 / abs(lam)
    when = f"{t * 1e3:.3g} ms" if t < 1 else f"{t:.3g} s"
    return f"{lam:+.4g} 1/s ({'grows' if lam > 0 else 'decays'} e-fold in {when})"


def _tag(part) -> str:
    return "PASS" if part.ok else "FAIL"


def _paper_parts(r: "CheckReport") -> list[str]:
    a1, a2, t1, t2 = r.assumption1, r.assumption2, r.theorem1, r.theorem2
    L = [f"[{_tag(a1)}] Assumption 1  leader neutrally stable",
         f"       eig(A0) = {fmt_groups(a1.eigenvalues)}",
         f"       max |Re| = {a1.max_abs_real:.3g} (tolerance {a1.tolerance:.3g}); "
         f"semisimple: {'yes' if a1.semisimple else 'no'}",
         f"[{_tag(a2)}] Assumption 2  directed spanning tree rooted at the leader",
         f"       eig(H) = {fmt_groups(a2.H_eigenvalues)}; min Re = {a2.H_min_real:.6g}"]
    if a2.unreachable:
        L.append(f"       unreachable from the leader: agents {list(a2.unreachable)}")
    L += [f"[{_tag(t1)}] Theorem 1     observer error Jacobian at the origin "
          f"({t1.n_states} states, beta1 = {t1.beta1:g}, beta2 = {t1.beta2:g})",
          f"       chi~ block I(x)A0 - b1 H(x)I6 : max Re = {t1.observer_max_real:.10g} "
          f"(closed form {t1.closed_form_observer_max_real:.10g})",
          f"       A~ block  -b2 H(x)I36         : max Re = {t1.estimator_max_real:.10g} "
          f"(closed form {t1.closed_form_estimator_max_real:.10g})",
          f"       whole Jacobian: max Re = {t1.whole_max_real:.10g}; decay rate "
          f"{t1.decay_rate:.10g} 1/s",
          f"       Jacobian vs closed form: eigenvalues {t1.closed_form_discrepancy:.2g}, "
          f"entries {t1.structure_residual:.2g}",
          f"[{_tag(t2)}] Theorem 2     gain conditions",
          f"       eig(K1) = {fmt_reals(t2.K1_eigenvalues)}, eig(K2) = "
          f"{fmt_reals(t2.K2_eigenvalues)}; lambda_min(K2 - K1) = "
          f"{t2.K2_minus_K1_min_eig:.6g} (proof: > 0)",
          f"       lambda_min(K2) - 2 lambda_max(K1) = {t2.stated_margin:.6g} "
          f"(printed condition: > 0; warning only)",
          f"       sigma = {t2.sigma:g}, Gamma = {t2.Gamma:g}"]
    for a in t2.agents:
        rho = "n/a" if a.rho is None else f"{a.rho:.4g}"
        L.append(f"       agent {a.id}: eig(M) = {fmt_reals(a.M_eigenvalues)}, rho = {rho}, "
                 f"nominal (18) slowest eigenvalue {fmt_c(a.nominal_slowest)} "
                 f"over {t2.headings} headings")
    return L


def _lower_layer(r: "CheckReport") -> list[str]:
    ll = r.lower_layer
    if ll is None:
        return []
    L = [f"[{_tag(ll)}] Lower layer   (eta, nu) Jacobian of plant (1) + controller (16), "
         f"W^ = 0 (LOCAL)",
         f"       initial state (observers at zero): max Re = {fmt_rate(ll.initial_max_real)}",
         f"       reference orbit (z = 0, observers converged, {ll.samples} samples of the "
         f"{ll.period:.4g} s period): max Re = {fmt_rate(ll.reference_max_real)}"]
    for a in ll.agents:
        L.append(f"       agent {a.id}: initial {a.initial_max_real:+.4g}, reference "
                 f"{a.reference_max_real:+.4g} at t = {a.reference_time:.4g} s "
                 f"(t = 0: {a.reference_start_max_real:+.4g}; mode {a.reference_mode}) 1/s; "
                 f"learning rate {a.learning_rate:.3g} 1/s, growth x learning time "
                 f"{a.growth_ratio:.3g}")
    lam0 = max((a.reference_start_max_real for a in ll.agents), default=0.0)
    if not ll.ok and lam0 > 0 and math.isfinite(lam0):
        L.append(f"       at the start of the orbit a deviation grows 1e4-fold in "
                 f"{math.log(1e4) / lam0:.3g} s (ln(1e4) / {lam0:.4g} 1/s): expect a run that "
                 "learns from W^ = 0 to leave the orbit on this time scale (a LOCAL estimate)")
    pe = r.partial_pe
    lam = ll.reference_max_real
    if pe is not None and pe.status != "ok" and lam > 0:
        n = (pe.window[1]) * lam
        L.append(f"       the run of {pe.source} stopped ({pe.status}) at t = {pe.window[1]:.4g} s"
                 f" = {n:.3g} e-folding times of the reference growth rate")
    th = r.thrust
    if th is not None:
        L.append(f"[{_tag(th)}] Thrust        tau_ref = M nu_ref_dot + F along the reference "
                 f"(NECESSARY), {th.samples} samples; max |tau| / RMS per axis (N, N, N m)")
        for a in th.agents:
            line = (f"       agent {a.id}: max {fmt_reals(a.max_abs)}, RMS {fmt_reals(a.rms)}")
            if a.margin is not None:
                line += f", margin to tau_max {fmt_reals(a.margin)}"
            L.append(line)
    return L


def _partial_pe(r: "CheckReport") -> list[str]:
    pe = r.partial_pe
    if pe is None:
        return []
    L = [f"[INFO] Partial PE    {pe.source}: window [{pe.window[0]:.6g}, "
         f"{pe.window[1]:.6g}] s, neurons with max activation >= {pe.threshold:g}"]
    for a in pe.agents:
        flag = "" if a.resolvable else " (below round-off: numerically zero)"
        L.append(f"       agent {a.id}: {a.n_neurons} neurons, lambda_min = "
                 f"{a.lambda_min:.3e}, lambda_max = {a.lambda_max:.3e}{flag}")
    if pe.observer_decay_rate is not None:
        L.append(f"       observer error of the run decays at {pe.observer_decay_rate:.4g} 1/s "
                 f"(Theorem 1: {r.theorem1.decay_rate:.4g})")
    return L


_KINDS = [
    "Kinds of condition: Assumptions 1-2 and Theorems 1-2 are SUFFICIENT (the paper's "
    "guarantees hold when they do);",
    "  the thrust is NECESSARY (no controller holds the orbit with less); the lower-layer "
    "eigenvalues are LOCAL",
    "  (a linearisation at sampled points: they predict small deviations there, not the whole "
    "transient).",
]


def format_report(r: "CheckReport") -> str:
    """Human-readable report (what ``formlearn check`` prints)."""
    L = [f"formlearn check: scenario {r.scenario!r}, {r.n_agents} agents "
         f"(relative tolerance {r.tolerance:g})", ""]
    from .comms import format_comms

    L += _paper_parts(r) + _lower_layer(r) + format_comms(r) + _partial_pe(r)
    if r.failures:
        L += ["", "Failed conditions:"] + [f"  - {f.condition}: {f.message}" for f in r.failures]
    if r.warnings:
        L += ["", "Warnings:"] + [f"  - {w.condition}: {w.message}" for w in r.warnings]
    if r.lower_layer is not None:
        L += [""] + _KINDS
    n = len(r.failures)
    L += ["", "Result: every condition holds." if r.ok
          else f"Result: {n} condition{'s' if n != 1 else ''} failed.",
          f"(checked in {r.elapsed_s:.2f} s)"]
    return "\n".join(L)
