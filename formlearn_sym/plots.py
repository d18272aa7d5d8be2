"""Figures of a run, equivalents of the paper's Figs. 4–10. Plots take results; they never simulate.

Every axis carries its quantity and unit; each figure zooms where its story is — the
first :data:`TRANSIENT_S` seconds for the observer and the transient, the last leader
period(s) for tracking, the learned dynamics and the comparison of (16) with (27). Agents
have their own colour, line style and marker (:func:`agent_style`), so curves that
coincide (agents at the same distance from the leader in the digraph) stay readable,
and the legend says when two curves are the same.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .learning import Knowledge
from .metrics import approximation_rel_rms, control_effort, rbf_basis_numpy, tracking_rms
from .scenario import Scenario
from .simulate import SimulationResult

__all__ = ["TRANSIENT_S", "COMPONENTS", "agent_style", "write_figures", "fig_observer",
           "fig_tracking", "fig_formation", "fig_weights", "fig_approximation",
           "fig_tracking_comparison", "fig_control_comparison"]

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

    from .io import atomic_write_bytes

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


# ----------------------------------------------------------------------------- Fig. 4

def fig_observer(sc: Scenario, lres: SimulationResult):
    """Observer convergence (3)(4), first :data:`TRANSIENT_S` s, log scale."""
    plt = _plt()
    t = lres.time
    m = _window(t, 0, TRANSIENT_S)
    ids = _ids(sc)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.3), layout="constrained")
    floor = 1e-16
    data = [np.maximum(lres.observer_error()[m], floor), np.maximum(lres.A_hat_error[m], floor)]
    for k, Y in enumerate(data):
        for i in range(Y.shape[1]):
            ax[k].semilogy(t[m], Y[:, i], label=f"AUV {ids[i]}", **agent_style(i, 10, int(m.sum())))
        ax[k].set_xlim(0, t[m][-1])
        ax[k].set_xlabel("time t [s]")
        ax[k].grid(True, which="major", alpha=0.3)
    ax[0].set_ylabel(r"$\|\hat\chi_0^i-\chi_0\|$  [m, m/s, rad, rad/s stacked]")
    ax[0].set_title(r"leader-state estimate, eq. (3)")
    ax[1].set_ylabel(r"$\|\hat A_0^i-A_0\|_F$  [1/s]")
    ax[1].set_title(r"leader-matrix estimate, eq. (4)")
    same = _same_curves(np.log10(data[0][: max(2, int(m.sum() * 0.4))]), rtol=1e-3)
    note = ", ".join(" = ".join(f"AUV {ids[i]}" for i in g) for g in same)
    ax[0].legend(fontsize=8, loc="upper right",
                 title=(f"curves that coincide:\n{note}" if note else None), title_fontsize=7.5)
    fig.suptitle(f"Fig. 4 — distributed adaptive observer: every AUV's estimate of the leader "
                 f"converges (first {TRANSIENT_S:g} s; floor 1e-16 = round-off)", fontsize=10.5)
    return fig


# ----------------------------------------------------------------------------- Fig. 5

def fig_tracking(sc: Scenario, lres: SimulationResult):
    """Position tracking (16)(17): η against η_d = η0 + d_i and |e_xy|, transient and last period."""
    plt = _plt()
    t = lres.time
    T = lres.period
    ids = _ids(sc)
    N = lres.n_agents
    ed = lres.eta_desired()
    err = lres.tracking_error()
    exy = np.linalg.norm(err[:, :, :2], axis=2)
    wins = [(0.0, min(TRANSIENT_S, t[-1])), (max(0.0, t[-1] - T), t[-1])]
    fig = plt.figure(figsize=(12, 11), layout="constrained")
    gs = fig.add_gridspec(5, 2, height_ratios=[1, 1, 1, 1, 1.1])
    labels = ("x [m]", "y [m]", r"heading $\psi$ [rad]")
    axes = np.empty((4, 2), dtype=object)
    for c, (a, b) in enumerate(wins):
        m = _window(t, a, b)
        n = int(m.sum())
        for r in range(4):
            ax = fig.add_subplot(gs[r, c], sharex=axes[0, c] if r else None)
            axes[r, c] = ax
            for i in range(N):
                st = agent_style(i, 6, n)
                if r < 3:
                    ax.plot(t[m], lres.eta[m, i, r], label=f"AUV {ids[i]}", **st)
                    ax.plot(t[m], ed[m, i, r], color="k", lw=0.8, ls=":", zorder=0)
                else:
                    ax.semilogy(t[m], np.maximum(exy[m, i], 1e-6), **st)
            ax.set_ylabel(labels[r] if r < 3 else r"$|\eta_{xy}-\eta_{d,xy}|$ [m]")
            ax.grid(True, alpha=0.3)
            if r < 3:
                ax.tick_params(labelbottom=False)
        axes[3, c].set_xlabel("time t [s]")
        axes[3, c].set_xlim(a, b)
    axes[0, 0].set_title(f"transient: first {wins[0][1]:g} s")
    rms = tracking_rms(lres, 1.0)
    axes[0, 1].set_title(f"last leader period, {wins[1][0]:.0f}–{wins[1][1]:.0f} s "
                         f"(RMS |e_xy| {rms.min():.3g}–{rms.max():.3g} m)")
    big = np.abs(err[:, :, 2]).max(axis=0)
    j = int(np.argmax(big))
    if big[j] > 1.0:
        axes[2, 0].annotate(f"AUV {ids[j]} yaws {err[:, j, 2][np.argmax(np.abs(err[:, j, 2]))]:+.2f} rad "
                            "in the first second (Ŵ = 0, large z1): a real transient, not a wrap",
                            (0.98, 0.05), xycoords="axes fraction", ha="right", fontsize=7.5,
                            color="0.25")
    # the whole run: the tracking error falls as the weights learn
    ax = fig.add_subplot(gs[4, :])
    width = T / 4
    for i in range(N):
        ax.semilogy(t, _moving_rms(t, exy[:, i], width), label=f"AUV {ids[i]}",
                    **agent_style(i, 12, t.size))
    for a, b in wins:
        ax.axvspan(a, b, color="0.88", zorder=0)
    ax.set(xlabel="time t [s]", ylabel=rf"RMS $|e_{{xy}}|$ over {width:.3g} s [m]", xlim=(0, t[-1]),
           title=f"tracking error over the whole learning phase, moving RMS over a quarter leader "
                 f"period (grey: the zoomed windows)")
    ax.grid(True, alpha=0.3)
    handles, lab = axes[0, 0].get_legend_handles_labels()
    from matplotlib.lines import Line2D

    handles.append(Line2D([], [], color="k", lw=0.8, ls=":"))
    lab.append(r"desired $\eta_{d,i}=\eta_0+d_i$ (true leader)")
    fig.legend(handles, lab, loc="outside lower center", ncol=N + 1, fontsize=8.5)
    fig.suptitle("Fig. 5 — position tracking with the learning controller (16)(17)", fontsize=11)
    return fig


# ----------------------------------------------------------------------------- Fig. 6

def _ring(pts: np.ndarray) -> np.ndarray:
    """Indices of the outer agents in angular order (a closed polygon), centre agents left out."""
    c = pts.mean(axis=0)
    r = np.linalg.norm(pts - c, axis=1)
    outer = np.where(r > 0.3 * r.max())[0] if r.max() > 0 else np.arange(len(pts))
    ang = np.arctan2(pts[outer, 1] - c[1], pts[outer, 0] - c[0])
    o = outer[np.argsort(ang)]
    return np.r_[o, o[:1]]


def _draw_formation(ax, pts: np.ndarray, ids, leader_xy, desired: np.ndarray | None, label: str,
                    annotate: list[str] | None = None, ms: float = 8):
    ring = _ring(pts)
    ax.plot(pts[ring, 0], pts[ring, 1], "-", color="k", lw=1.0, alpha=0.8, label=label, zorder=4)
    for i, (x, y) in enumerate(pts):
        st = agent_style(i)
        ax.plot([leader_xy[0], x], [leader_xy[1], y], ":", color="0.4", lw=0.8, zorder=3)
        ax.plot(x, y, marker=st["marker"], color=st["color"], ms=ms, mfc=st["color"], ls="none",
                zorder=6)
        if annotate is not None:
            # labels point away from the formation's centre; a centre agent's goes below
            dv = np.array([x, y]) - pts.mean(axis=0)
            r = np.linalg.norm(dv)
            off = (0.0, -1.0) if r <= 0.3 * np.linalg.norm(pts - pts.mean(axis=0), axis=1).max() \
                else (0.0, np.sign(dv[1]) or 1.0)
            ax.annotate(annotate[i], (x, y), xytext=(10 * off[0], 11 * off[1]),
                        textcoords="offset points", fontsize=8.5, fontweight="bold",
                        color=st["color"], zorder=7, ha="center",
                        va="bottom" if off[1] > 0 else "top")
    if desired is not None:
        ax.plot(desired[:, 0], desired[:, 1], "o", ms=ms + 6, mfc="none", mec="k", mew=0.8, zorder=5,
                label=r"desired $\eta_0+d_i$")
    ax.plot(*leader_xy, "*", color="k", ms=ms + 5, zorder=7, mfc="w", mew=1.2,
            label="virtual leader, same instant")


def fig_formation(sc: Scenario, lres: SimulationResult):
    """Formation in the plane: the first seconds, the last leader period, and the final formation."""
    plt = _plt()
    t = lres.time
    T = lres.period
    ids = _ids(sc)
    N = lres.n_agents
    ed = lres.eta_desired()
    fig, axs = plt.subplots(1, 3, figsize=(16, 6.2), layout="constrained",
                            gridspec_kw={"width_ratios": [1, 1, 0.8]})
    t_tr = min(TRANSIENT_S, t[-1])
    wins = [(0.0, t_tr, f"transient: first {t_tr:g} s"),
            (max(0.0, t[-1] - T), t[-1], f"last leader period, {max(0.0, t[-1] - T):.0f}–{t[-1]:.0f} s")]
    for ax, (a, b, title) in zip(axs, wins):
        m = _window(t, a, b)
        # the leader underneath as a wide band, so AUV 1 (offset 0, on the leader) does not hide it
        ax.plot(lres.chi0[m, 0], lres.chi0[m, 1], color="0.55", lw=7, alpha=0.4,
                solid_capstyle="round", label=r"virtual leader $\eta_0$ (path)", zorder=1)
        for i in range(N):
            st = agent_style(i, 6, int(m.sum()))
            ax.plot(lres.eta[m, i, 0], lres.eta[m, i, 1], label=f"AUV {ids[i]}",
                    **{**st, "lw": 0.9}, zorder=3)
        if a == 0.0:
            p0 = lres.eta[0, :, :2]
            for i in range(N):
                ax.plot(*p0[i], marker="x", color=agent_style(i)["color"], ms=8, mew=1.6, zorder=5)
            ax.plot([], [], "kx", ms=8, label="start positions")
        else:
            # snapshots along the last period: the square moves with the leader, unchanged
            for s_ in np.linspace(a, b, 5)[1:-1]:
                j = int(np.argmin(np.abs(t - s_)))
                pts = lres.eta[j, :, :2]
                ring = _ring(pts)
                ax.plot(pts[ring, 0], pts[ring, 1], "-", color="0.35", lw=0.9, zorder=4)
                ax.annotate(f"t = {t[j]:.0f} s", pts.mean(axis=0), xytext=(0, -4),
                            textcoords="offset points", fontsize=7.5, color="0.3", ha="center",
                            va="top")
        k = np.where(m)[0][-1]
        _draw_formation(ax, lres.eta[k, :, :2], ids, lres.chi0[k, :2], None,
                        label=f"formation at t = {t[k]:.0f} s", annotate=[str(x) for x in ids], ms=6)
        ax.set(aspect="equal", xlabel="x [m]", ylabel="y [m]", title=title)
        ax.grid(True, alpha=0.3)
    axs[1].legend(fontsize=8, loc="center", framealpha=0.9)
    # the final formation, zoomed on the leader
    ax = axs[2]
    k = t.size - 1
    pts, lead = lres.eta[k, :, :2], lres.chi0[k, :2]
    e_mm = 1e3 * np.linalg.norm(pts - ed[k, :, :2], axis=1)
    d = np.array([a.offset for a in sc.agents])
    labels = [f"AUV {ids[i]}  d=({d[i, 0]:g}, {d[i, 1]:g}) m\n|e| = {e_mm[i]:.1f} mm" for i in range(N)]
    _draw_formation(ax, pts, ids, lead, ed[k, :, :2], label="formation (outer AUVs joined)",
                    annotate=labels, ms=9)
    v = lres.chi0[k, 3:5]
    if np.linalg.norm(v) > 0:
        u = v / np.linalg.norm(v)
        ax.annotate("", lead + 2.5 * u, lead, arrowprops={"arrowstyle": "->", "color": "k", "lw": 1.2})
        ax.annotate("leader velocity", lead + 2.6 * u, fontsize=7.5, ha="center")
    R = float(np.abs(d[:, :2]).max()) + 2.5
    ax.set(aspect="equal", xlim=(lead[0] - R - 1, lead[0] + R + 1), ylim=(lead[1] - R - 0.5, lead[1] + R + 0.5),
           xlabel="x [m]", ylabel="y [m]", title=f"final formation, t = {t[k]:.0f} s (zoom)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    fig.suptitle("Fig. 6 — formation in the plane: every AUV i holds its offset d_i to the virtual "
                 "leader (dotted: leader to AUV)", fontsize=11)
    return fig


# ----------------------------------------------------------------------------- Fig. 7

def fig_weights(sc: Scenario, lres: SimulationResult, know: Knowledge | None, agent: int):
    """Weight norms ‖Ŵ_k‖ of one agent, one panel per output k with its unit; window (24) shaded."""
    plt = _plt()
    i = _agent_index(sc, agent)
    t = lres.time
    fig, ax = plt.subplots(3, 1, figsize=(10, 7.2), sharex=True, layout="constrained")
    for k in range(3):
        name, unit = COMPONENTS[k]
        ax[k].plot(t, lres.weight_norms[:, i, k], color=_COLORS[k], lw=1.0,
                   label=rf"$\|\hat W_{{{k + 1},{agent}}}(t)\|$")
        if know is not None:
            a, b = know.window
            ax[k].axvspan(a, b, color="0.88", zorder=0,
                          label=f"averaging window of (24), {a:.0f}–{b:.0f} s")
            wb = float(np.linalg.norm(know.W_bar[i, :, k]))
            ax[k].axhline(wb, color="k", ls="--", lw=0.8,
                          label=rf"$\|\bar W_{{{k + 1},{agent}}}\|$ = {wb:.4g} {unit}")
        ax[k].set_ylabel(rf"$\|\hat W_{{{k + 1}}}\|$ [{unit}]")
        ax[k].set_title(f"k = {k + 1}: weights of the {name} estimate $f_{k + 1}$", fontsize=9.5,
                        loc="left")
        ax[k].legend(fontsize=8, loc="lower right")
        ax[k].grid(True, alpha=0.3)
    ax[-1].set_xlabel("time t [s]")
    ax[-1].set_xlim(0, t[-1])
    fig.suptitle(f"Fig. 7 — weight convergence of AUV {agent}, eq. (17): Euclidean norm of each "
                 f"{sc.lattice.size}-weight vector " + r"$\hat W_{k,i}$" + "\n(k: the output, "
                 f"1 surge, 2 sway, 3 yaw; i = {agent}: the agent)", fontsize=10)
    return fig


# ----------------------------------------------------------------------------- Fig. 8

def fig_approximation(sc: Scenario, lres: SimulationResult, know: Knowledge, agent: int):
    """F vs ŴᵀS vs W̄ᵀS over the last leader period with error panels and the relative RMS."""
    plt = _plt()
    i = _agent_index(sc, agent)
    t = lres.time
    T = lres.period
    m = _window(t, max(0.0, t[-1] - T), t[-1])
    WbS = rbf_basis_numpy(sc.lattice, lres.nu[m, i, :]) @ know.W_bar[i]
    rel = approximation_rel_rms(lres, know.W_bar, sc.lattice, sc.phases.metric_periods)[i]
    F, WS = lres.F[m, i, :], lres.WS[m, i, :]
    fig, ax = plt.subplots(3, 2, figsize=(12.5, 8), sharex=True, layout="constrained")
    for k in range(3):
        name, unit = COMPONENTS[k]
        ax[k, 0].plot(t[m], F[:, k], color="k", lw=2.2, alpha=0.35, label=r"true $F$ (eq. 14)")
        ax[k, 0].plot(t[m], WS[:, k], color="#1f77b4", lw=1.0, ls="--",
                      label=r"$\hat W^T S$ (adapting, eq. 16)")
        ax[k, 0].plot(t[m], WbS[:, k], color="#d62728", lw=1.0, ls=":",
                      label=r"$\bar W^T S$ (learned, eq. 24)")
        ax[k, 0].set_ylabel(f"$f_{k + 1}$, {name} [{unit}]")
        ax[k, 1].plot(t[m], F[:, k] - WbS[:, k], color="#d62728", lw=1.0,
                      label=r"$F-\bar W^T S$")
        ax[k, 1].plot(t[m], F[:, k] - WS[:, k], color="#1f77b4", lw=0.8, ls="--", alpha=0.8,
                      label=r"$F-\hat W^T S$")
        ax[k, 1].axhline(0, color="k", lw=0.5)
        ax[k, 1].set_ylabel(f"error [{unit}]")
        ax[k, 1].set_title(rf"$f_{k + 1}$: RMS$(F-\bar W^TS)$/RMS$(F)$ = {100 * rel[k]:.2f} %",
                           fontsize=9.5)
        for a in ax[k]:
            a.grid(True, alpha=0.3)
    ax[0, 0].legend(fontsize=8, loc="upper right", framealpha=0.9)
    ax[0, 1].legend(fontsize=8, loc="upper right", framealpha=0.9)
    for a in ax[-1]:
        a.set_xlabel("time t [s]")
        a.set_xlim(t[m][0], t[m][-1])
    fig.suptitle(f"Fig. 8 — learned dynamics of AUV {agent} along the last leader period "
                 f"({t[m][0]:.0f}–{t[m][-1]:.0f} s); relative RMS over the last "
                 f"{sc.phases.metric_periods:g} periods, as summary.json approx_rel_rms",
                 fontsize=10)
    return fig


# ----------------------------------------------------------------------------- Fig. 9

def _runs(lres, eres, zres):
    runs = [("learning", lres, _L16), ("experience", eres, _L27)]
    if zres is not None:
        runs.append(("experience_zero", zres, _L27_0))
    return runs


def _windows_text(lres: SimulationResult, eres: SimulationResult, P: float) -> str:
    L = P * lres.period
    return (f"learning {lres.time[-1] - L:.0f}–{lres.time[-1]:.0f} s, "
            f"experience {eres.time[-1] - L:.0f}–{eres.time[-1]:.0f} s")


def fig_tracking_comparison(sc: Scenario, lres: SimulationResult, eres: SimulationResult,
                            zres: SimulationResult | None):
    """|e_xy| of (16) vs (27) (and W̄ = 0): from the same initial conditions, and at the end."""
    plt = _plt()
    ids = _ids(sc)
    N = lres.n_agents
    P = sc.phases.metric_periods
    te = eres.time
    nl = int(np.searchsorted(lres.time, te[-1] + 1e-9))
    runs = _runs(lres, eres, zres)
    fig, ax = plt.subplots(N, 2, figsize=(12.5, 1.75 * N + 2.2), sharex="col", squeeze=False,
                           layout="constrained")
    for name, res, lab in runs:
        e = np.linalg.norm(res.tracking_error()[:, :, :2], axis=2)
        m, x = _phase_axis(res, P)
        rms = tracking_rms(res, P)
        ls = "-" if name != "experience" else "--"
        for i in range(N):
            n = nl if name == "learning" else res.time.size
            ax[i, 0].semilogy(res.time[:n], np.maximum(e[:n, i], 1e-5), color=_PHASE_COLORS[name],
                              lw=0.8, ls=ls, label=lab)
            ax[i, 1].semilogy(*_wrapline(x, np.maximum(e[m, i], 1e-5)), color=_PHASE_COLORS[name],
                              lw=0.8, ls=ls, label=f"RMS {rms[i]:.3g} m")
    for i in range(N):
        ax[i, 0].set_ylabel(f"AUV {ids[i]}\n" + r"$|e_{xy}|$ [m]")
        ax[i, 1].set_ylabel(r"$|e_{xy}|$ [m]")
        ax[i, 1].legend(fontsize=7, loc="lower right", ncol=len(runs), framealpha=0.85,
                        handlelength=1.6)
        for a in ax[i]:
            a.grid(True, alpha=0.3)
    L = P * lres.period
    ax[-1, 0].set_xlabel("time since the start t [s]")
    ax[-1, 0].set_xlim(0, te[-1])
    ax[-1, 1].set_xlabel(f"leader phase: t mod {P:g}T [s] (T = {lres.period:.4g} s)")
    ax[-1, 1].set_xlim(0, L)
    ax[0, 0].set_title(f"from the same initial conditions: the first {te[-1]:g} s of each run\n"
                       "((16) starts from Ŵ = 0, (27) reuses W̄ from the start)", fontsize=9.5)
    ax[0, 1].set_title(f"what summary.json tracking_rms compares: the last {P:g} periods\n"
                       f"({_windows_text(lres, eres, P)}; legend: RMS)", fontsize=9.5)
    h, lab = ax[0, 0].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside lower center", ncol=len(runs), fontsize=9)
    fig.suptitle(r"Fig. 9 — tracking error $|\eta_{xy}-\eta_{d,xy}|$ against the true leader: "
                 "learning (16) vs experience (27)", fontsize=11)
    return fig


# ----------------------------------------------------------------------------- Fig. 10

def fig_control_comparison(sc: Scenario, lres: SimulationResult, eres: SimulationResult,
                           zres: SimulationResult | None, agent: int,
                           summary: Mapping[str, Any] | None = None, know: Knowledge | None = None):
    """τ of one agent, (16) vs (27): transient and last periods, with energy and compute cost."""
    plt = _plt()
    i = _agent_index(sc, agent)
    ids = _ids(sc)
    N = lres.n_agents
    P = sc.phases.metric_periods
    te = eres.time
    t_tr = min(TRANSIENT_S, te[-1])
    runs = _runs(lres, eres, zres)
    eff = {ph: control_effort(res, P) for ph, res, _ in runs}
    start = {ph: control_effort(res, None, (0.0, te[-1])) for ph, res, _ in runs}
    fig = plt.figure(figsize=(13, 12), layout="constrained")
    gs = fig.add_gridspec(4, 1, height_ratios=[1, 1, 1, 1.2])
    top = [gs[k].subgridspec(1, 2) for k in range(3)]
    ax0 = [fig.add_subplot(top[k][0]) for k in range(3)]
    ax1 = [fig.add_subplot(top[k][1]) for k in range(3)]
    for k in range(3):
        name, unit = COMPONENTS[k]
        a0, a1 = ax0[k], ax1[k]
        skip = 1.0  # the first second (τ up to 1e4 N while z1 is large) is off scale, noted
        lo_hi = []
        for ph, res, lab in runs[:2]:
            ls = "-" if ph == "learning" else "--"
            n = int(np.searchsorted(res.time, t_tr + 1e-9))
            a0.plot(res.time[:n], res.tau[:n, i, k], color=_PHASE_COLORS[ph], lw=0.9, ls=ls, label=lab)
            lo_hi.append(res.tau[(res.time >= skip) & (res.time <= t_tr), i, k])
            m, x = _phase_axis(res, P)
            a1.plot(*_wrapline(x, res.tau[m, i, k]), color=_PHASE_COLORS[ph], lw=0.9, ls=ls,
                    label=f"RMS {eff[ph].tau_rms[i, k]:.3g} {unit}")
        v = np.concatenate(lo_hi)
        if v.size == 0:  # a phase that ended (diverged) within the first second
            v = np.r_[lres.tau[:, i, k], eres.tau[:, i, k]]
        pad = 0.1 * (v.max() - v.min() + 1e-9)
        a0.set_ylim(v.min() - pad, v.max() + pad)
        peak = max(float(np.abs(res.tau[res.time < skip, i, k]).max()) for _, res, _ in runs[:2])
        a0.text(0.99, 0.04, f"t < {skip:g} s off scale: peak |τ{k + 1}| = {peak:.3g} {unit}",
                transform=a0.transAxes, ha="right", fontsize=7.5, color="0.3")
        a0.set_ylabel(rf"$\tau_{k + 1}$, {name} [{unit}]")
        a1.set_ylabel(rf"$\tau_{k + 1}$ [{unit}]")
        a1.legend(fontsize=7.5, loc="upper right", ncol=2, framealpha=0.85)
        a0.set_xlim(0, t_tr)
        a1.set_xlim(0, P * lres.period)
        for a in (a0, a1):
            a.grid(True, alpha=0.3)
        if k < 2:
            a0.tick_params(labelbottom=False)
            a1.tick_params(labelbottom=False)
    ax0[-1].set_xlabel("time since the start t [s]")
    ax1[-1].set_xlabel(f"leader phase: t mod {P:g}T [s] (T = {lres.period:.4g} s)")
    ax0[0].set_title(f"AUV {agent}: first {t_tr:g} s from the same initial conditions", fontsize=9.5)
    ax1[0].set_title(f"AUV {agent}: last {P:g} periods ({_windows_text(lres, eres, P)})",
                     fontsize=9.5)
    # effort and compute cost of every agent
    bottom = gs[3].subgridspec(1, 3, width_ratios=[1, 1, 1])
    x = np.arange(N)
    width = 0.8 / len(runs)
    for c, (src, title) in enumerate(((eff, f"last {P:g} periods of each run "
                                              f"({P * lres.period:.0f} s)"),
                                      (start, f"first {te[-1]:g} s, same initial conditions"))):
        ae = fig.add_subplot(bottom[c])
        for j, (ph, _, lab) in enumerate(runs):
            v = src[ph].energy_J / 1e3
            bars = ae.bar(x + (j - (len(runs) - 1) / 2) * width, v, width, color=_PHASE_COLORS[ph],
                          label=lab)
            ae.bar_label(bars, fmt="%.3g", fontsize=6, padding=1, rotation=90)
        ae.set_xticks(x, [f"AUV {a}" for a in ids], fontsize=8)
        ae.set_ylabel(r"energy $\int|\tau^T\nu|\,dt$ [kJ]")
        ae.set_title(f"mechanical energy, {title}", fontsize=9)
        ae.margins(y=0.22)
        ae.grid(True, axis="y", alpha=0.3)
    ac = fig.add_subplot(bottom[2])
    cost = (summary or {}).get("compute_cost")
    if cost is None and know is not None:
        from .metrics import compute_cost

        cost = compute_cost(sc, know.W_bar)
    if cost is not None:
        lf = np.asarray(cost["learning_step"]["flops"], float)
        ef = np.asarray(cost["experience_step"]["flops"], float)
        b1 = ac.bar(x - 0.2, lf, 0.4, color=_PHASE_COLORS["learning"], label="(3)(4)+(16)+(17)")
        b2 = ac.bar(x + 0.2, ef, 0.4, color=_PHASE_COLORS["experience"], label="(3)(4)+(27)")
        ac.bar_label(b1, fmt="%d", fontsize=6, padding=1, rotation=90)
        ac.bar_label(b2, fmt="%d", fontsize=6, padding=1, rotation=90)
        ac.set_xticks(x, [f"AUV {a}" for a in ids], fontsize=8)
        ac.set_ylabel("operations per control step [flops]")
        r = 100 * ef / lf
        share = f"{r.min():.0f} %" if round(r.min()) == round(r.max()) else f"{r.min():.0f}–{r.max():.0f} %"
        ac.set_title(f"compute cost of one firmware step:\n(27) needs {share} of the operations "
                     "of (16)+(17)", fontsize=9)
        ac.margins(y=0.2)
        ac.legend(fontsize=7, loc="lower right", framealpha=0.9)
        ac.grid(True, axis="y", alpha=0.3)
    else:
        ac.set_axis_off()
        ac.text(0.5, 0.5, "compute cost: needs W̄ (summary.json compute_cost)", ha="center",
                transform=ac.transAxes)
    h, lab = [], []
    for ph, _, lb in runs:
        h.append(plt.Line2D([], [], color=_PHASE_COLORS[ph], ls="--" if ph == "experience" else "-",
                            lw=2))
        lab.append(lb)
    fig.legend(h, lab, loc="outside lower center", ncol=len(runs), fontsize=9)
    fig.suptitle(f"Fig. 10 — control input τ of AUV {agent} (body axes u, v, r), learning (16) vs "
                 f"experience (27), and the effort and compute cost of every agent", fontsize=11)
    return fig


# ----------------------------------------------------------------------------- all

def write_figures(folder: Path, sc: Scenario, lres: SimulationResult, eres: SimulationResult | None,
                  zres: SimulationResult | None, know: Knowledge | None, agent: int = 3,
                  summary: Mapping[str, Any] | None = None) -> list[Path]:
    """Write Figs. 4–10 equivalents into ``folder``; returns the files written.

    Parameters
    ----------
    folder : Path
    sc : Scenario
    lres, eres, zres : SimulationResult or None
        Learning, experience (27) with W̄ and (27) with W̄ = 0.
    know : Knowledge or None
        W̄ (Figs. 7 and 8).
    agent : int
        The agent of Figs. 7, 8 and 10 (its id).
    summary : mapping, optional
        ``summary.json`` content; its ``compute_cost`` is drawn in Fig. 10.
    """
    folder = Path(folder)
    agent = int(agent) if agent in _ids(sc) else _ids(sc)[min(agent, sc.n_agents) - 1]
    files = [_save(fig_observer(sc, lres), folder / "fig4_observer.png"),
             _save(fig_tracking(sc, lres), folder / "fig5_tracking.png"),
             _save(fig_formation(sc, lres), folder / "fig6_formation.png"),
             _save(fig_weights(sc, lres, know, agent), folder / f"fig7_weights_auv{agent}.png")]
    if know is not None:
        files.append(_save(fig_approximation(sc, lres, know, agent),
                           folder / f"fig8_approximation_auv{agent}.png"))
    if eres is not None:
        files.append(_save(fig_tracking_comparison(sc, lres, eres, zres),
                           folder / "fig9_tracking_comparison.png"))
        files.append(_save(fig_control_comparison(sc, lres, eres, zres, agent, summary, know),
                           folder / f"fig10_control_comparison_auv{agent}.png"))
    return files
