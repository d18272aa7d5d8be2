"""Sweep plots: each figure of merit against each varied axis, ``DIR/plots/<axis>.png``.

Numeric axes are drawn on their values (on a log scale when they are positive and span
more than a decade), with a tick at each value when there are few of them, so a
``geomspace`` reads as its values and no two labels overlap. Seeds, digraphs and any
non-numeric axis are categories: one tick per value, labelled with it. The dots are the
``ok`` points; the line joins the mean over the other axes (in a one-axis sweep, the points
themselves, or their mean where a value repeats), and its legend says which.
"""

from __future__ import annotations

import io
import json
import math
import re
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..results.metrics import FIGURES_OF_MERIT

__all__ = ["FIGURES_OF_MERIT", "CATEGORICAL_AXES", "axis_label", "sweep_figure", "plot_sweep"]


#: Axes drawn as categories even when their values are numbers.
CATEGORICAL_AXES: tuple[str, ...] = ("seed", "graph")

_Y_LABELS = {"tracking_rms": "RMS error (m)", "ratio_to_learning": "ratio (-)",
             "approx_rel_rms": "relative RMS (-)", "weight_drift": "relative drift (-)"}

# what a grid axis varies, by the last part of its path: its unit, or the symbol of the
# paper for the gains (given as the paper writes them, in the units of its equations)
_UNITS = {"Gamma": "Γ, eq. 17", "sigma": "σ, eq. 17", "K1": "K₁, eq. 10", "K2": "K₂, eq. 16",
          "beta1": "β₁, eq. 3", "beta2": "β₂, eq. 4", "m": "kg", "eta0": "m, m, rad",
          "nu0": "m/s, m/s, rad/s", "nodes": "neurons per axis", "output_dt": "s",
          "window_periods": "leader periods", "metric_periods": "leader periods"}

_MAX_VALUE_TICKS = 8  # up to this many distinct values, one tick per value


def axis_label(name: str) -> str:
    """The x label of an axis: its name and, where known, its unit."""
    if name == "seed":
        return "seed (Monte Carlo draw)"
    if name == "graph":
        return "digraph"
    last = name.split(".")[-1].split("+")[0]
    unit = "s" if last.endswith("_s") else _UNITS.get(last)
    return f"{name} ({unit})" if unit else name


def _label(v: Any) -> str:
    return json.dumps(v) if isinstance(v, (list, dict)) else str(v)


def _positions(name: str, vals: list) -> tuple[list[float], list[str] | None]:
    """x of each row, and the category labels (``None`` for a numeric axis)."""
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)
    if numeric and name not in CATEGORICAL_AXES:
        return [float(v) for v in vals], None
    labels: list[str] = []
    for v in vals:
        if _label(v) not in labels:
            labels.append(_label(v))
    if numeric:  # seeds: in their numeric order
        labels.sort(key=float)
    return [float(labels.index(_label(v))) for v in vals], labels


def _format_x(a, xs: list[float], cats: list[str] | None) -> None:
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter, NullLocator

    if cats is not None:
        a.set_xticks(range(len(cats)))
        long = max(len(c) for c in cats) > 6 or len(cats) > 10
        a.set_xticklabels(cats, rotation=30 if long else 0, ha="right" if long else "center",
                          fontsize=8)
        a.set_xlim(-0.5, len(cats) - 0.5)
        return
    distinct = sorted(set(xs))
    log = min(xs) > 0 and max(xs) / min(xs) > 10
    if log:
        a.set_xscale("log")
    if len(distinct) <= _MAX_VALUE_TICKS:
        a.xaxis.set_major_locator(FixedLocator(distinct))
        a.xaxis.set_major_formatter(FuncFormatter(lambda x, _pos: f"{x:.3g}"))
        a.xaxis.set_minor_locator(NullLocator())
    a.xaxis.set_minor_formatter(NullFormatter())  # no labels on a log axis's minor ticks
    if log or len(distinct) > 1:
        lo, hi = min(distinct), max(distinct)
        pad = (hi / lo) ** 0.06 if log else 0.06 * (hi - lo)
        a.set_xlim(lo / pad, hi * pad) if log else a.set_xlim(lo - pad, hi + pad)
    a.tick_params(axis="x", labelsize=8)


def _line_label(x: np.ndarray, ux: np.ndarray, other_axes: bool) -> str:
    """What the line through the points is: a mean only where values share an x."""
    if all(np.sum(x == u) == 1 for u in ux):
        return "the points, joined" if not other_axes else "mean over the other axes (one point each)"
    return "mean over the other axes" if other_axes else "mean of the points at each value"


def _panel(a, rows, xs, col: str, title: str, ax_name: str, categorical: bool,
           other_axes: bool = True) -> None:
    pts = [(x, r.get(col)) for x, r in zip(xs, rows)
           if r.get("status") == "ok" and isinstance(r.get(col), float)]
    if pts:
        x, y = np.array(pts).T
        a.plot(x, y, "o", alpha=0.6, ms=4, label="ok points")
        ux = np.unique(x)
        # categories have no order between them: a mark per category, not a line
        a.plot(ux, [y[x == u].mean() for u in ux], "_" if categorical else "-", ms=18, mew=2,
               lw=1.2, label=_line_label(x, ux, other_axes))
    bad = sum(1 for r in rows if r.get("status") != "ok")
    a.set_title(title + (f"  ({bad} not ok)" if bad else ""), fontsize=9)
    a.set_xlabel(axis_label(ax_name), fontsize=9)
    a.set_ylabel(next((v for k, v in _Y_LABELS.items() if k in col), ""), fontsize=9)
    # no "1e-6+9.9999e-1" offset above the panel (it collides with the title): full values
    a.ticklabel_format(axis="y", useOffset=False)
    a.grid(alpha=0.3)


def sweep_figure(rows: Sequence[Mapping], ax_name: str, foms: Sequence[tuple[str, str]] | None = None,
                 other_axes: bool = True):
    """The figure of ``ax_name``: one panel per figure of merit present in ``rows``.

    ``other_axes``: the sweep varies more than ``ax_name`` (the line is then the mean over
    them; in a one-axis sweep it joins the points, or averages repeated values).

    Returns
    -------
    matplotlib.figure.Figure or None
        ``None`` when no row has any figure of merit.
    """
    import matplotlib.pyplot as plt

    foms = [(c, t) for c, t in (foms or FIGURES_OF_MERIT)
            if any(isinstance(r.get(c), float) for r in rows)]
    if not foms:
        return None
    xs, cats = _positions(ax_name, [r.get(ax_name) for r in rows])
    ncol = 2 if len(foms) > 1 else 1
    nrow = math.ceil(len(foms) / ncol)
    fig, axs = plt.subplots(nrow, ncol, figsize=(5.4 * ncol, 3.3 * nrow), squeeze=False)
    for k, (col, title) in enumerate(foms):
        a = axs[k // ncol][k % ncol]
        _panel(a, rows, xs, col, title, ax_name, cats is not None, other_axes)
        _format_x(a, xs, cats)
    for k in range(len(foms), nrow * ncol):
        axs[k // ncol][k % ncol].axis("off")
    axs[0][0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]+", "_", name).strip("_") or "axis"


def plot_sweep(rows: Sequence[Mapping], axes: Sequence[str], folder: str | Path) -> list[Path]:
    """One PNG per varied axis (:func:`sweep_figure`), written atomically into ``folder``."""
    import matplotlib

    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io import atomic_write_bytes

    folder = Path(folder)
    files = []
    for ax_name in axes:
        fig = sweep_figure(rows, ax_name, other_axes=len(axes) > 1)
        if fig is None:
            return []
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
        files.append(atomic_write_bytes(folder / f"{_safe(ax_name)}.png", buf.getvalue()))
    return files
