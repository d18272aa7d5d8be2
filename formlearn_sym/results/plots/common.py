"""What every figure of a run shares: the agents' styles, the legends' names, windows, saving."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ...scenario import Scenario
from ...solver.result import SimulationResult

__all__ = ["TRANSIENT_S", "COMPONENTS", "agent_style"]

#: Length of the zoomed transient window [s].
TRANSIENT_S = 20.0

#: Names and units of the three components of τ and F (body axes u, v, r).
COMPONENTS: tuple[tuple[str, str], ...] = (("surge force", "N"), ("sway force", "N"),
                                           ("yaw moment", "N·m"))

_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2",
           "#7f7f7f", "#bcbd22", "#17becf")
_LINES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)))
_MARKERS = ("o", "s", "^", "v", "D", "P", "X", "<", ">", "*")

#: Controllers as the legends name them.
_L16 = "learning (16)+(17), Ŵ adapting"
_L27 = "experience (27), constant W̄"
_L27_0 = "(27) with W̄ = 0 (no knowledge)"
_PHASE_COLORS = {"learning": "#1f77b4", "experience": "#d62728", "experience_zero": "#7f7f7f"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def agent_style(i: int, n_marks: int = 8, n_samples: int | None = None) -> dict[str, Any]:
    """Matplotlib keywords of agent index ``i`` (0-based): colour, line style and marker.

    With ``n_samples``, markers are spaced to about ``n_marks`` per curve and staggered
    between agents, so coinciding curves still show every agent's marker.
    """
    st: dict[str, Any] = {"color": _COLORS[i % len(_COLORS)], "ls": _LINES[i % len(_LINES)],
                          "marker": _MARKERS[i % len(_MARKERS)], "ms": 4.5, "lw": 1.1,
                          "mfc": "none", "mew": 1.0}
    if n_samples is not None and n_samples > 1:
        step = max(1, n_samples // n_marks)
        st["markevery"] = (min(n_samples - 1, (i * step) // 5), step)
    return st


def _save(fig, path: Path) -> Path:
    import io

    from ...io import atomic_write_bytes

    from matplotlib.ticker import LogLocator, NullLocator

    for ax in fig.axes:
        if ax.get_yscale() == "log":
            # decades only: minor log ticks triple the drawing time and add nothing to read
            ax.yaxis.set_major_locator(LogLocator(base=10, numticks=8))
            ax.yaxis.set_minor_locator(NullLocator())
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format="png")
    _plt().close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def _same_curves(Y: np.ndarray, rtol: float = 1e-3) -> list[list[int]]:
    """Groups of columns of Y (n, N) that coincide to ``rtol`` of the largest value."""
    scale = np.nanmax(np.abs(Y)) or 1.0
    groups: list[list[int]] = []
    for i in range(Y.shape[1]):
        for g in groups:
            if np.nanmax(np.abs(Y[:, i] - Y[:, g[0]])) <= rtol * scale:
                g.append(i)
                break
        else:
            groups.append([i])
    return [g for g in groups if len(g) > 1]


def _moving_rms(t: np.ndarray, y: np.ndarray, width: float) -> np.ndarray:
    """RMS of y over the trailing window [t − width, t] (trapezoidal), same length as t."""
    c = np.r_[0.0, np.cumsum(np.diff(t) * (y[1:] ** 2 + y[:-1] ** 2) / 2)]
    lo = np.searchsorted(t, t - width)
    span = t - t[lo]
    out = np.sqrt(np.divide(c - c[lo], span, out=y[:1] ** 2 * np.ones_like(t), where=span > 0))
    return out


def _phase_axis(res: SimulationResult, periods: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples of the last ``periods`` periods and their time modulo periods·T.

    The windows that summary.json compares end at each run's t_end, so the leader is at
    different points of its orbit in them; plotted over t mod (periods·T) they line up
    (a NaN breaks the line where the modulo wraps).
    """
    m = np.where(res.last_periods(periods))[0]
    L = periods * res.period
    x = np.mod(res.time[m], L)
    x[np.isclose(x, L)] = L
    return m, x


def _wrapline(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cut = np.where(np.diff(x) < 0)[0]
    return np.insert(x, cut + 1, np.nan), np.insert(y.astype(float), cut + 1, np.nan)


def _window(t: np.ndarray, a: float, b: float) -> np.ndarray:
    return (t >= a - 1e-9) & (t <= b + 1e-9)


def _ids(sc: Scenario) -> list[int]:
    return [int(a.id) for a in sc.agents]


def _agent_index(sc: Scenario, agent: int) -> int:
    ids = _ids(sc)
    return ids.index(agent) if agent in ids else min(agent, len(ids)) - 1
