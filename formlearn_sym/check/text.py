"""The text of ``formlearn check``: one function per part of the report, each with its rule.

Every condition prints ``[PASS]`` or ``[FAIL]`` with its kind (SUFFICIENT, NECESSARY, LOCAL),
then the rule it is judged by (:data:`RULES`), then the numbers. A condition that cannot
fail for the scenario (the thrust with no limit set) prints ``[INFO]`` and says why.
:func:`verdicts` gives the same verdicts as data (``CheckReport.verdicts``, the run report's
table).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

if TYPE_CHECKING:  # pragma: no cover
    from .report import CheckReport, EigenGroup

__all__ = ["format_report", "format_comms_lines", "verdicts", "Verdict", "RULES", "fmt_c",
           "fmt_pm", "fmt_groups", "fmt_reals", "fmt_rate"]

#: The rule of each condition, as the text and the run report state it.
RULES: dict[str, str] = {
    "assumption1": "every eigenvalue of A0 on the imaginary axis (max |Re| <= tolerance) and "
                   "semisimple (geometric = algebraic multiplicity)",
    "assumption2": "the leader reaches every agent along the edges (a directed spanning tree "
                   "rooted at node 0; then min Re eig(H) > 0)",
    "theorem1": "the observer error Jacobian of (5)(6) is Hurwitz: max Re < 0 in the chi~ and "
                "A~ blocks, and it equals the closed form",
    "theorem2": "K1, K2, every M_i symmetric positive definite, K2 - K1 positive definite (the "
                "proof), sigma > 0, Gamma > 0, the nominal (18) Hurwitz; the printed "
                "lambda(K2) > 2 lambda(K1) is a warning only",
    "lower_layer": "growth rate x learning time = max(0, max Re eig) / omega_learn <= 1 for "
                   "every agent, at the initial state and along the reference orbit (a positive "
                   "eigenvalue passes while the adaptation (17) outpaces it)",
    "thrust": "max |tau_ref| <= tau_max on every axis of every agent",
    "thrust_unlimited": "cannot fail here: no thrust limit is set (actuators.tau_max, "
                        "agents[].tau_max); the need is shown to size the thrusters",
    "comms": "spectral radius of the one-period error map < 1 for chi_hat and A_hat (with "
             "switching: of the product over the cycle; with TDMA: of the frame map too), and "
             "the union of the digraphs over every window has a spanning tree rooted at the "
             "leader",
}

_INDENT = "       "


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


@dataclass(frozen=True)
class Verdict:
    """One condition's verdict, as the text prints it and the run report tabulates it.

    Attributes
    ----------
    part : str
        The report part (``assumption1``, ..., ``thrust``, ``comms``).
    title : str
        What it checks, in words.
    kind : str
        ``sufficient``, ``necessary`` or ``local``.
    verdict : {"PASS", "FAIL", "INFO"}
        ``INFO``: the condition cannot fail for this scenario (it is reported, not judged).
    rule : str
        What passes (:data:`RULES`).
    result : str
        The deciding numbers.
    """

    part: str
    title: str
    kind: str
    verdict: str
    rule: str
    result: str


def _verdict(part) -> str:
    return "PASS" if part.ok else "FAIL"


def _head(v: Verdict) -> list[str]:
    return [f"[{v.verdict}] {v.title} ({v.kind.upper()})", f"{_INDENT}rule: {v.rule}"]


def verdicts(r: "CheckReport") -> tuple[Verdict, ...]:
    """Every condition of ``r`` with its verdict, rule and deciding numbers, in report order."""
    a1, a2, t1, t2 = r.assumption1, r.assumption2, r.theorem1, r.theorem2
    out = [
        Verdict("assumption1", "Assumption 1  leader neutrally stable", a1.kind, _verdict(a1),
                RULES["assumption1"], f"max |Re eig(A0)| = {a1.max_abs_real:.3g} (tolerance "
                f"{a1.tolerance:.3g}); semisimple: {'yes' if a1.semisimple else 'no'}"),
        Verdict("assumption2", "Assumption 2  directed spanning tree rooted at the leader",
                a2.kind, _verdict(a2), RULES["assumption2"],
                f"min Re eig(H) = {a2.H_min_real:.6g}" + (
                    f"; unreachable: agents {list(a2.unreachable)}" if a2.unreachable else "")),
        Verdict("theorem1", "Theorem 1     observer error Jacobian at the origin", t1.kind,
                _verdict(t1), RULES["theorem1"],
                f"max Re = {t1.whole_max_real:.10g}; decay rate {t1.decay_rate:.10g} 1/s"),
        Verdict("theorem2", "Theorem 2     gain conditions", t2.kind, _verdict(t2),
                RULES["theorem2"], f"lambda_min(K2 - K1) = {t2.K2_minus_K1_min_eig:.6g}; "
                f"nominal (18) max Re = {t2.nominal_max_real:.6g}"),
    ]
    ll, th, c = r.lower_layer, r.thrust, r.comms
    if ll is not None:
        worst = max(ll.agents, key=lambda a: a.growth_ratio, default=None)
        res = ("not evaluated" if worst is None else
               f"worst agent {worst.id}: growth x learning time {worst.growth_ratio:.3g} "
               f"({'>' if worst.growth_ratio > 1 else '<='} 1)")
        out.append(Verdict("lower_layer", "Lower layer   (eta, nu) Jacobian of plant (1) + "
                           "controller (16), W^ = 0", ll.kind, _verdict(ll), RULES["lower_layer"],
                           res))
    if th is not None:
        limited = th.limited
        need = max((max(a.max_abs) for a in th.agents), default=math.nan)
        res = (f"smallest margin {min(min(a.margin) for a in th.agents if a.margin):.6g} "
               "(N or N m)" if limited else
               f"largest need {need:.6g} (N or N m), no limit to compare with")
        out.append(Verdict("thrust", "Thrust        tau_ref = M nu_ref_dot + F along the "
                           "reference", th.kind,
                           _verdict(th) if (limited or th.failures) else "INFO",
                           RULES["thrust" if limited else "thrust_unlimited"], res))
    if c is not None:
        s = c.sampled
        res = (f"spectral radius {s['spectral_radius']:.4g} (chi_hat), "
               f"{s['estimator_radius']:.4g} (A_hat)" if "spectral_radius" in s
               else "no sampled agent-to-agent link")
        res += "; jointly connected: " + ("yes" if c.connectivity["jointly_connected"] else "no")
        out.append(Verdict("comms", "Comms         sampled, delayed observer (exact error map "
                           "once A_hat converged)", c.kind, _verdict(c), RULES["comms"], res))
    return tuple(out)


def _paper_parts(r: "CheckReport", v: dict[str, Verdict]) -> list[str]:
    a1, a2, t1, t2 = r.assumption1, r.assumption2, r.theorem1, r.theorem2
    L = _head(v["assumption1"]) + [
        f"{_INDENT}eig(A0) = {fmt_groups(a1.eigenvalues)}",
        f"{_INDENT}max |Re| = {a1.max_abs_real:.3g} (tolerance {a1.tolerance:.3g}); "
        f"semisimple: {'yes' if a1.semisimple else 'no'}"]
    L += _head(v["assumption2"]) + [
        f"{_INDENT}eig(H) = {fmt_groups(a2.H_eigenvalues)}; min Re = {a2.H_min_real:.6g}"]
    if a2.unreachable:
        L.append(f"{_INDENT}unreachable from the leader: agents {list(a2.unreachable)}")
    L += _head(v["theorem1"]) + [
        f"{_INDENT}{t1.n_states} states, beta1 = {t1.beta1:g}, beta2 = {t1.beta2:g}",
        f"{_INDENT}chi~ block I(x)A0 - b1 H(x)I6 : max Re = {t1.observer_max_real:.10g} "
        f"(closed form {t1.closed_form_observer_max_real:.10g})",
        f"{_INDENT}A~ block  -b2 H(x)I36         : max Re = {t1.estimator_max_real:.10g} "
        f"(closed form {t1.closed_form_estimator_max_real:.10g})",
        f"{_INDENT}whole Jacobian: max Re = {t1.whole_max_real:.10g}; decay rate "
        f"{t1.decay_rate:.10g} 1/s",
        f"{_INDENT}Jacobian vs closed form: eigenvalues {t1.closed_form_discrepancy:.2g}, "
        f"entries {t1.structure_residual:.2g}"]
    L += _head(v["theorem2"]) + [
        f"{_INDENT}eig(K1) = {fmt_reals(t2.K1_eigenvalues)}, eig(K2) = "
        f"{fmt_reals(t2.K2_eigenvalues)}; lambda_min(K2 - K1) = "
        f"{t2.K2_minus_K1_min_eig:.6g} (proof: > 0)",
        f"{_INDENT}lambda_min(K2) - 2 lambda_max(K1) = {t2.stated_margin:.6g} "
        f"(printed condition: > 0; warning only)",
        f"{_INDENT}sigma = {t2.sigma:g}, Gamma = {t2.Gamma:g}"]
    for a in t2.agents:
        rho = "n/a" if a.rho is None else f"{a.rho:.4g}"
        L.append(f"{_INDENT}agent {a.id}: eig(M) = {fmt_reals(a.M_eigenvalues)}, rho = {rho}, "
                 f"nominal (18) slowest eigenvalue {fmt_c(a.nominal_slowest)} "
                 f"over {t2.headings} headings")
    return L


def _initial_label(ll) -> str:
    if getattr(ll, "initial_estimates", "zero") == "converged":
        return 'observers converged, leader.estimates0 = "converged"'
    return 'observers at zero, leader.estimates0 = "zero"'


def _lower_layer(r: "CheckReport", v: dict[str, Verdict]) -> list[str]:
    ll = r.lower_layer
    if ll is None:
        return []
    L = _head(v["lower_layer"]) + [
        f"{_INDENT}initial state ({_initial_label(ll)}): max Re = {fmt_rate(ll.initial_max_real)}",
        f"{_INDENT}reference orbit (z = 0, observers converged, {ll.samples} samples of the "
        f"{ll.period:.4g} s period): max Re = {fmt_rate(ll.reference_max_real)}"]
    for a in ll.agents:
        ok = "PASS" if a.growth_ratio <= 1 else "FAIL"
        L.append(f"{_INDENT}agent {a.id}: growth x learning time {a.growth_ratio:.3g} [{ok}]; "
                 f"max Re initial {a.initial_max_real:+.4g}, reference "
                 f"{a.reference_max_real:+.4g} at t = {a.reference_time:.4g} s "
                 f"(t = 0: {a.reference_start_max_real:+.4g}; mode {a.reference_mode}) 1/s; "
                 f"learning rate {a.learning_rate:.3g} 1/s")
    lam0 = max((a.reference_start_max_real for a in ll.agents), default=0.0)
    if not ll.ok and lam0 > 0 and math.isfinite(lam0):
        L.append(f"{_INDENT}at the start of the orbit a deviation grows 1e4-fold in "
                 f"{math.log(1e4) / lam0:.3g} s (ln(1e4) / {lam0:.4g} 1/s): expect a run that "
                 "learns from W^ = 0 to leave the orbit on this time scale (a LOCAL estimate)")
    pe = r.partial_pe
    lam = ll.reference_max_real
    if pe is not None and pe.status != "ok" and lam > 0:
        n = (pe.window[1]) * lam
        L.append(f"{_INDENT}the run of {pe.source} stopped ({pe.status}) at t = "
                 f"{pe.window[1]:.4g} s = {n:.3g} e-folding times of the reference growth rate")
    return L


def _thrust(r: "CheckReport", v: dict[str, Verdict]) -> list[str]:
    th = r.thrust
    if th is None:
        return []
    L = _head(v["thrust"]) + [f"{_INDENT}{th.samples} samples; max |tau| / RMS per axis "
                              "(N, N, N m)"]
    for a in th.agents:
        line = f"{_INDENT}agent {a.id}: max {fmt_reals(a.max_abs)}, RMS {fmt_reals(a.rms)}"
        if a.margin is not None:
            line += f", margin to tau_max {fmt_reals(a.margin)}"
        L.append(line)
    return L


def _bound(b: dict, unit: str = "s") -> str:
    lo, hi = b["search_range"]
    if b["stable_throughout"]:
        return f"stable over the whole search range {lo:g}-{hi:g} {unit}"
    if b["value"] is None or math.isnan(b["value"]):
        return f"unstable already at {lo:g} {unit}"
    return f"{b['value']:.4g} {unit} (unstable from {b['bracket'][1]:.4g} {unit})"


def _sampled_lines(c) -> list[str]:
    """The sampled observer's lines, from the comms part's data."""
    s = c.sampled
    if "spectral_radius" not in s:
        return []
    tag = "PASS" if s["ok"] else "FAIL"
    L = [f"sampled observer [{tag}]: period {s['period']:g} s, delay {s['delay']:g} s, "
         f"{s['hold']} hold: spectral radius of the period map {s['spectral_radius']:.4g} "
         f"(chi_hat), {s['estimator_radius']:.4g} (A_hat); rule < 1"]
    if "period_boundary" in s:
        L += [f"largest stable period (delay {s['delay'] / s['period']:g} periods): "
              + _bound(s["period_boundary"]),
              f"largest stable delay at {s['period']:g} s: " + _bound(s["delay_boundary"])]
    else:
        L.append("stability boundaries not searched here (formlearn check searches them)")
    L.append(f"for contrast, own estimate held too: spectral radius "
             f"{s['fully_discrete_radius']:.4g}")
    sw = s.get("switching")
    if sw is not None:
        L.append(f"switching: mode radii {', '.join(f'{x:.4g}' for x in sw['mode_radii'])}; "
                 f"product over the cycle {sw['product_radius']:.4g} "
                 f"({sw['per_period_radius']:.4g} per period, norm {sw['product_norm']:.4g})")
    if c.tdma_frame_radius is not None:
        L.append(f"TDMA frame map ({s['period']:g} s frame, staggered slots): spectral radius "
                 f"{c.tdma_frame_radius:.4g}; rule < 1")
    return L


def format_comms_lines(c) -> list[str]:
    """The body lines of the comms part ``c`` (no indent): sampled observer, sampled leader,
    connectivity, caveats."""
    L = _sampled_lines(c)
    lead = c.sampled.get("leader")
    if lead is not None:
        L.append(f"sampled leader every {lead['period']:g} s: its message is exact, no error "
                 "state, the spectral radius is unchanged; " + (
                     "propagating hold: no lag" if lead["hold"] == "propagate" else
                     f"zero-order hold: lag of the agents hearing it up to "
                     f"{lead['zoh_lag_m']:.3g} m (|chi0_dot| = {lead['speed']:.3g} m/s)"))
    cn = c.connectivity
    L.append(f"Assumption 2 per mode: {cn['modes_with_tree']}/{cn['n_modes']} modes have a "
             "spanning tree rooted at the leader")
    bad = cn.get("first_window_without_tree")
    L.append(f"joint connectivity over {cn['window']:g} s windows: " + (
        "yes" if cn["jointly_connected"] else
        f"no (e.g. [{bad['start']:g}, {bad['end']:g}) s: agents "
        f"{', '.join(map(str, bad['unreachable']))} unreachable)"))
    if c.caveats:
        L.append("caveats: " + "; ".join(c.caveats))
    return L


def _comms(r: "CheckReport", v: dict[str, Verdict]) -> list[str]:
    c = getattr(r, "comms", None)
    if c is None:
        return []
    return _head(v["comms"]) + [_INDENT + line for line in c.text.splitlines() if line.strip()]


def _partial_pe(r: "CheckReport") -> list[str]:
    pe = r.partial_pe
    if pe is None:
        return []
    L = [f"[INFO] Partial PE    {pe.source}: window [{pe.window[0]:.6g}, "
         f"{pe.window[1]:.6g}] s, neurons with max activation >= {pe.threshold:g}"]
    for a in pe.agents:
        flag = "" if a.resolvable else " (below round-off: numerically zero)"
        L.append(f"{_INDENT}agent {a.id}: {a.n_neurons} neurons, lambda_min = "
                 f"{a.lambda_min:.3e}, lambda_max = {a.lambda_max:.3e}{flag}")
    if pe.observer_decay_rate is not None:
        L.append(f"{_INDENT}observer error of the run decays at {pe.observer_decay_rate:.4g} 1/s "
                 f"(Theorem 1: {r.theorem1.decay_rate:.4g})")
    return L


_KINDS = [
    "Kinds of condition: Assumptions 1-2 and Theorems 1-2 are SUFFICIENT (the paper's "
    "guarantees hold when they do);",
    "  the thrust is NECESSARY (no controller holds the orbit with less); the lower-layer "
    "eigenvalues and the comms map are LOCAL",
    "  (a linearisation at sampled points: they predict small deviations there, not the whole "
    "transient). [INFO]: reported, cannot fail for this scenario.",
]


def format_report(r: "CheckReport") -> str:
    """Human-readable report (what ``formlearn check`` prints)."""
    v = {x.part: x for x in verdicts(r)}
    L = [f"formlearn check: scenario {r.scenario!r}, {r.n_agents} agents "
         f"(relative tolerance {r.tolerance:g})", ""]
    L += (_paper_parts(r, v) + _lower_layer(r, v) + _thrust(r, v) + _comms(r, v)
          + _partial_pe(r))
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
