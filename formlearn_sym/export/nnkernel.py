"""The network part of the firmware step on the separable lattice: CasADi reference and C kernels.

Three kernels, called by the firmware step (:mod:`~formlearn_sym.export.firmware`):

``<prefix>_nn_factors(nu[3]) -> (E[n1+n2+n3])``
    the Gaussian factors e_k(ν_k) of the three axes, stacked;
``<prefix>_nn_output(E, W[N_n×3]) -> (WS[3])``
    ŴᵀS(ν) of eq. (15)/(16) (the experience step passes W̄_i as a constant);
``<prefix>_nn_learning(E, W, W, g, phi) -> (WS[3], W_next[N_n×3])``
    ŴᵀS(ν) and law (17) over one period, Ŵ⁺ = φŴ + S(ν) gᵀ, in one pass over Ŵ (Ŵ is
    passed twice: see :func:`nn_learning_function`).

None forms the N_n-vector S(ν). With neuron j = (i1 n2 + i2) n3 + i3 and
s_j = e1[i1] e2[i2] e3[i3] (the separable Gaussian, :mod:`~formlearn_sym.lower.rbf`),
the contraction runs axis by axis: for each row (i1, i2), p = e1[i1] e2[i2] and
a_k = Σ_i3 Ŵ[j, k] e3[i3] (in order of i3), then WS_k = Σ_(i1,i2) p a_k (rows in
order); the update of a row is Ŵ⁺[j, k] = φ Ŵ[j, k] + (g_k p) e3[i3]. The factors take
two exponentials per axis by the recurrence on the uniform nodes (the low-rank
integrator's, :mod:`formlearn_sym.solver.lowrank.kernels`: round-off ≲ 60 ulp of the factor on
the shipped lattices, a few ulp near the node closest to ν), and the direct formula
(n_k exponentials) on an axis where ν is too far from the nodes for the recurrence to be
safe, or whose nodes are too few or too widely spaced.

The CasADi Functions here (SX) are the reference: the sequence of floating-point
operations the C performs, so the double-precision C equals them to the last bit where
the math library agrees. In the generated C their bodies are replaced by the C of the
template ``templates/nn_kernels.c.j2`` (:func:`substitute_kernels`): a loop over the rows
with the n3 products of a row unrolled, instead of 2·N_n or 3·N_n unrolled scalar
statements, and the direct formula evaluated only where the recurrence is not safe.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ..scenario import Lattice

__all__ = ["RECURRENCE_MAX_D", "RECURRENCE_MAX_EXPONENT", "RECURRENCE_MAX_SPACING", "AxisPlan", "axis_plans",
           "axis_factors", "nn_factors_function", "nn_output_function", "nn_learning_function",
           "kernel_operations", "render_kernel", "substitute_kernels", "KERNEL_KINDS"]

#: The recurrence runs only while every |d_k| = |z − c_k|/γ of the axis stays below this
#: (exp(−25²) ≈ 1e-272: no intermediate underflows to 0 next to a factor that matters, no
#: ratio overflows; in single precision factors below 1e-38 flush to 0, negligible) ...
RECURRENCE_MAX_D = 25.0
#: ... and 2δ|d| below this, so that no ratio exp(2δd − δ²) overflows in single precision
#: (exp(88.7) is the largest float) ...
RECURRENCE_MAX_EXPONENT = 80.0
#: ... and only on axes whose spacing is at most this many widths.
RECURRENCE_MAX_SPACING = 5.0
#: The kernels by kind, for :func:`substitute_kernels`.
KERNEL_KINDS = ("nn_factors", "nn_output", "nn_learning")


@dataclass(frozen=True)
class AxisPlan:
    """How the factors of one lattice axis are computed.

    Attributes
    ----------
    nodes : tuple of float
        The centre coordinates c_0 … c_{n−1}.
    width : float
        γ of the axis.
    recurrence : bool
        Two exponentials by the recurrence from the node nearest to z (else one per node).
    spacing : float
        Δ = (c_{n−1} − c_0)/(n − 1); the nearest node is m with |t − m| ≤ 1/2,
        t = (z − c_0)/Δ (clamped to the ends).
    c1, c2, q : float
        2δ, δ² and exp(−2δ²), δ = Δ / γ.
    limit : float
        The recurrence runs while |z − c_m|/γ ≤ limit.
    """

    nodes: tuple[float, ...]
    width: float
    recurrence: bool
    spacing: float
    c1: float
    c2: float
    q: float
    limit: float

    @property
    def q_powers(self) -> list[float]:
        """1, q, q², … (q^j by repeated multiplication in double), as many as nodes."""
        out = [1.0]
        for _ in range(len(self.nodes) - 1):
            out.append(out[-1] * self.q)
        return out


def axis_plans(lattice: Lattice) -> list[AxisPlan]:
    """The :class:`AxisPlan` of each axis of ``lattice``."""
    plans = []
    for c, w in zip(lattice.axes(), lattice.widths):
        n = len(c)
        spacing = (c[-1] - c[0]) / (n - 1)
        delta = spacing / w
        limit = min(RECURRENCE_MAX_D - (n - 1) * delta, RECURRENCE_MAX_EXPONENT / (2 * delta))
        rec = n >= 3 and delta <= RECURRENCE_MAX_SPACING and limit > 0
        plans.append(AxisPlan(tuple(float(v) for v in c), float(w), bool(rec), float(spacing),
                              float(2.0 * delta), float(delta * delta),
                              float(np.exp(-2.0 * delta * delta)), float(limit)))
    return plans


def _direct(plan: AxisPlan, z):
    out = []
    for c in plan.nodes:
        d = (z - c) / plan.width
        out.append(ca.exp(-(d * d)))
    return out


def _recurrence_from(plan: AxisPlan, z, m: int):
    """From node m: g_m = exp(−d_m²), r = exp(2δ d_m − δ²), s = q / r; upwards
    g_{m+j+1} = g_{m+j} (r q^j), downwards g_{m−j−1} = g_{m−j} (s q^j) (q^j a constant:
    each ratio is rounded once); also whether |d_m| ≤ limit."""
    n = len(plan.nodes)
    dm = (z - plan.nodes[m]) / plan.width
    g = [None] * n
    g[m] = ca.exp(-(dm * dm))
    r = ca.exp(plan.c1 * dm - plan.c2)
    s = plan.q / r
    qp = plan.q_powers
    for k in range(m, n - 1):
        g[k + 1] = g[k] * (r * qp[k - m])
    for k in range(m, 0, -1):
        g[k - 1] = g[k] * (s * qp[m - k])
    return g, ca.fabs(dm) <= plan.limit


def _recurrence(plan: AxisPlan, z):
    """The recurrence from the node nearest to z: its factor, the largest, is as accurate
    as the direct formula's, and the round-off carried along the recurrence stays on the
    factors that fall off as exp(−j²δ²). The node m is the C's: t ∈ [m − 1/2, m + 1/2),
    the end nodes beyond the ends (0 for a NaN). The choice is a chain of exact
    selections here (if_else of every candidate: the reference evaluates all of them)."""
    n = len(plan.nodes)
    t = (z - plan.nodes[0]) / plan.spacing
    sel, ok = None, None
    for m in range(n):
        cond = 1
        if m > 0:
            cond = t >= m - 0.5
        if m < n - 1:
            cond = ca.logic_and(cond, ca.logic_not(t >= m + 0.5)) if m > 0 else \
                ca.logic_not(t >= m + 0.5)
        g, ok_m = _recurrence_from(plan, z, m)
        if sel is None:
            sel, ok = g, ok_m
        else:
            sel = [ca.if_else(cond, a, b) for a, b in zip(g, sel)]
            ok = ca.if_else(cond, ok_m, ok)
    return sel, ok


def axis_factors(lattice: Lattice, Z) -> list[list]:
    """The factors e_k[i] of every axis (lists of SX scalars), as the C computes them."""
    out = []
    for k, plan in enumerate(axis_plans(lattice)):
        direct = _direct(plan, Z[k])
        if not plan.recurrence:
            out.append(direct)
            continue
        rec, ok = _recurrence(plan, Z[k])
        out.append([ca.if_else(ok, a, b) for a, b in zip(rec, direct)])
    return out


def _split(lattice: Lattice, E):
    n1, n2, _ = lattice.nodes
    return [E[i] for i in range(n1)], [E[n1 + i] for i in range(n2)], \
        [E[n1 + n2 + i] for i in range(lattice.nodes[2])]


def _rows(lattice: Lattice, E):
    """Per row (i1, i2) in order: (p, first neuron index j0, e3)."""
    e1, e2, e3 = _split(lattice, E)
    n1, n2, n3 = lattice.nodes
    for i1 in range(n1):
        for i2 in range(n2):
            yield e1[i1] * e2[i2], (i1 * n2 + i2) * n3, e3


def nn_factors_function(lattice: Lattice, name: str = "nn_factors") -> ca.Function:
    """``(nu[3]) -> (E[n1+n2+n3])``: the axis factors, the reference of the C kernel."""
    Z = ca.SX.sym("nu", 3)
    return ca.Function(name, [Z], [ca.vertcat(*sum(axis_factors(lattice, Z), []))],
                       ["nu"], ["E"])


def nn_output_function(lattice: Lattice, name: str = "nn_output") -> ca.Function:
    """``(E, W[N_n×3]) -> (WS[3])``: ŴᵀS(ν) from the factors, the reference of the C kernel."""
    E, W = ca.SX.sym("E", sum(lattice.nodes)), ca.SX.sym("W", lattice.size, 3)
    ws = [None] * 3
    for p, j0, e3 in _rows(lattice, E):
        for k in range(3):
            a = W[j0, k] * e3[0]
            for i3 in range(1, len(e3)):
                a = a + W[j0 + i3, k] * e3[i3]
            ws[k] = p * a if ws[k] is None else ws[k] + p * a
    return ca.Function(name, [E, W], [ca.vertcat(*ws)], ["E", "W"], ["WS"])


def _update_rows(lattice: Lattice, E, W, g, phi):
    out = ca.SX.zeros(lattice.size, 3)
    for p, j0, e3 in _rows(lattice, E):
        for k in range(3):
            gp = g[k] * p
            for i3, e in enumerate(e3):
                out[j0 + i3, k] = phi * W[j0 + i3, k] + gp * e
    return out


def nn_learning_function(lattice: Lattice, name: str = "nn_learning") -> ca.Function:
    """``(E, W[N_n×3], W_update[N_n×3], g[3], phi) -> (WS[3], W_next[N_n×3])``: ŴᵀS(ν) of
    ``W`` as :func:`nn_output_function`, and law (17) over a period on ``W_update``,
    Ŵ⁺ = φŴ + S(ν) gᵀ with g = −((1 − φ)/σ) z2 (the learning step passes Ŵ for both).

    Ŵ comes in twice because of how CasADi sizes the work of this reference: it reads
    each input entry into its work vector and keeps it there until its last use, so one
    Ŵ needed by both outputs would hold all 3·N_n entries at once (work the firmware
    would have to reserve and the C never uses); read twice, each entry is live for one
    product. The C makes one pass over the array when both point to it, two otherwise.
    """
    E = ca.SX.sym("E", sum(lattice.nodes))
    W, Wu = ca.SX.sym("W", lattice.size, 3), ca.SX.sym("W_update", lattice.size, 3)
    g, phi = ca.SX.sym("g", 3), ca.SX.sym("phi")
    ws = nn_output_function(lattice)(E, W)
    return ca.Function(name, [E, W, Wu, g, phi], [ws, _update_rows(lattice, E, Wu, g, phi)],
                       ["E", "W", "W_update", "g", "phi"], ["WS", "W_next"])


def kernel_operations(lattice: Lattice, kind: str) -> tuple[int, int]:
    """(floating-point operations, of them exponentials) the C of kernel ``kind`` performs.

    The path a firmware step takes: the recurrence on its axes (ν near the lattice), one
    pass over Ŵ. Counted as the C's statements are (comparisons, each ``+=`` and
    product, the divisions of d and t; ``exp`` counts 1), for the operation counts of
    :func:`formlearn_sym.export.cost.step_cost`: CasADi's reference of ``nn_factors`` evaluates
    every candidate node, so counting it would not describe the firmware.
    """
    if kind not in KERNEL_KINDS:
        raise ValueError(f"kind must be one of {KERNEL_KINDS}, got {kind!r}")
    n1, n2, n3 = lattice.nodes
    rows = n1 * n2
    if kind == "nn_factors":
        ops = exps = 0
        for plan in axis_plans(lattice):
            n = len(plan.nodes)
            if plan.recurrence:
                # t (2), the nearest node (4), d (2), the range test (2), exp(−d²) (3),
                # r (3), s (1), two products per further node
                ops, exps = ops + 17 + 2 * (n - 1), exps + 2
            else:
                ops, exps = ops + 5 * n, exps + n
        return ops, exps
    # per row p (1); per output k: n3 products, n3 − 1 sums, p·a and the sum into WS_k
    output = rows * (1 + 3 * (2 * n3 + 1))
    if kind == "nn_output":
        return output, 0
    # and the update: g_k·p, then per neuron φ·w, gp·e and their sum
    return output + rows * 3 * (1 + 3 * n3), 0


@functools.lru_cache(maxsize=1)  # one environment, one compiled template: every kernel of every unit
def _template():
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(Path(__file__).resolve().parents[1] / "templates")),
        undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
        keep_trailing_newline=True)
    # a double literal that reads back to the same double; negatives in parentheses
    env.filters["lit"] = lambda v: repr(float(v)) if float(v) >= 0 else f"({float(v)!r})"
    return env.get_template("nn_kernels.c.j2")


def render_kernel(lattice: Lattice, kind: str, name: str) -> str:
    """The C body (braces included) of kernel ``kind`` (:data:`KERNEL_KINDS`) named ``name``.

    Written with ``exp``/``fabs`` and double literals: the single-precision unit is
    post-processed with the rest (:func:`~formlearn_sym.export.codegen.to_single_precision`).
    """
    if kind not in KERNEL_KINDS:
        raise ValueError(f"kind must be one of {KERNEL_KINDS}, got {kind!r}")
    n1, n2, n3 = lattice.nodes
    text = _template().render(kind=kind, name=name, axes=axis_plans(lattice), n1=n1, n2=n2,
                              n3=n3, nn=lattice.size)
    # the template's macros leave empty lines; the C reads better without them
    return "".join(line + "\n" for line in text.splitlines() if line.strip())


def substitute_kernels(source: str, lattice: Lattice, names: dict[str, str]) -> str:
    """Replace the CasADi bodies of the kernels in one generated unit by the template's C.

    Parameters
    ----------
    source : str
        A unit as CasADi generated it.
    lattice : Lattice
    names : dict
        Kind (:data:`KERNEL_KINDS`) → Function name (e.g. ``fl32_nn_learning``); kernels
        absent from the unit are skipped.

    Raises
    ------
    ValueError
        If a kernel's definition is not where CasADi puts it (comment line naming the
        Function, then the definition) or has no end.
    """
    for kind, name in names.items():
        m = re.search(rf"^/\* {re.escape(name)}:\([^\n]*\*/\n"
                      r"static int (\w+)\(const casadi_real\*\* arg, [^\n]*\{\n", source, re.M)
        if m is None:
            if re.search(rf"\b{re.escape(name)}\b", source):
                raise ValueError(f"kernel {name}: its CasADi definition was not found")
            continue
        end = source.find("\n}\n", m.end())
        if end < 0:
            raise ValueError(f"kernel {name}: end of its CasADi definition not found")
        body = render_kernel(lattice, kind, name)
        source = (source[:m.start()] + source[m.start():m.end()].rsplit("{\n", 1)[0] + body
                  + source[end + 3:])
    return source
