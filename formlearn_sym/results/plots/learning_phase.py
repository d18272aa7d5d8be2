"""Figures of the learning run (Figs. 4–8): observer, tracking, formation, weights, learned F."""

from __future__ import annotations

import numpy as np

from ...learning.phases import Knowledge
from ..metrics import approximation_rel_rms, rbf_basis_numpy, tracking_rms
from ...scenario import Scenario
from ...solver.result import SimulationResult
from .common import (_COLORS, COMPONENTS, TRANSIENT_S, _agent_index, _ids, _moving_rms, _plt,
                     _same_curves, _window, agent_style)

__all__ = ["fig_observer", "fig_tracking", "fig_formation", "fig_weights", "fig_approximation"]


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
    fig.suptitle(f"Fig. 4 — distributed adaptive observer, first {TRANSIENT_S:g} s (floor 1e-16 = "
                 f"round-off):\n{_observer_story(sc, data[0])}", fontsize=10.5)
    return fig


def _observer_story(sc: Scenario, err: np.ndarray) -> str:
    """What the window shows, read off the errors (n, N): a title that says "converges" only
    when they fall."""
    from ...comms.setup import comms_setup

    start, end, top = float(err[0].max()), float(err[-1].max()), float(err.max())
    link = ("" if comms_setup(sc).ideal else
            ", set by the sampled link (delays, losses, the message format)")
    if end <= 1e-3 * start:
        return "every AUV's estimate of the leader converges"
    if sc.leader.estimates0 == "converged":
        return (f'the estimates start at the leader (leader.estimates0 = "converged") and stay '
                f"within {top:.2g}{link}")
    return f"the largest estimate error goes from {start:.2g} to {end:.2g}{link}"


def _learning_run(sc: Scenario, lres: SimulationResult):
    """What Figs. 5 and 6 read of the learning run: time, leader period, agent ids, N and η_d."""
    return lres.time, lres.period, _ids(sc), lres.n_agents, lres.eta_desired()


# ----------------------------------------------------------------------------- Fig. 5

def fig_tracking(sc: Scenario, lres: SimulationResult):
    """Position tracking (16)(17): η against η_d = η0 + d_i and |e_xy|, transient and last period."""
    plt = _plt()
    t, T, ids, N, ed = _learning_run(sc, lres)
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
    P = sc.phases.metric_periods
    rms = tracking_rms(lres, P)  # the summary's window: the last metric_periods periods
    axes[0, 1].set_title(f"last leader period, {wins[1][0]:.0f}–{wins[1][1]:.0f} s\n"
                         f"RMS |e_xy|, last {P:g} periods (summary.json): "
                         f"{rms.min():.4g}–{rms.max():.4g} m", fontsize=10)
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


def _snapshots(ax, lres: SimulationResult, t: np.ndarray, a: float, b: float, m: np.ndarray) -> None:
    """Snapshots along the last period: the square moves with the leader, unchanged. Each
    time is written beside its square, towards the orbit's centre, on a white box."""
    centre = lres.chi0[m, :2].mean(axis=0)
    for s_ in np.linspace(a, b, 5)[1:-1]:
        j = int(np.argmin(np.abs(t - s_)))
        pts = lres.eta[j, :, :2]
        ring = _ring(pts)
        ax.plot(pts[ring, 0], pts[ring, 1], "-", color="0.35", lw=0.9, zorder=4)
        c = pts.mean(axis=0)
        d = centre - c
        d = d / (np.linalg.norm(d) or 1.0)
        size = float(np.linalg.norm(pts - c, axis=1).max())
        ax.annotate(f"t = {t[j]:.0f} s", c + d * (size + 1.5), fontsize=8.5, color="0.15",
                    ha="center", va="center", zorder=8,
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "0.6", "alpha": 0.9})


def fig_formation(sc: Scenario, lres: SimulationResult):
    """Formation in the plane: the first seconds, the last leader period, and the final formation."""
    plt = _plt()
    t, T, ids, N, ed = _learning_run(sc, lres)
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
            _snapshots(ax, lres, t, a, b, m)
        k = np.where(m)[0][-1]
        _draw_formation(ax, lres.eta[k, :, :2], ids, lres.chi0[k, :2], None,
                        label=f"formation at t = {t[k]:.0f} s", annotate=[str(x) for x in ids], ms=6)
        ax.set(aspect="equal", xlabel="x [m]", ylabel="y [m]", title=title)
        ax.grid(True, alpha=0.3)
    axs[1].legend(fontsize=8, loc="center", framealpha=0.9)
    # the transient's own marks: the start positions (x) and the leader's path
    h, lab = axs[0].get_legend_handles_labels()
    keep = [k for k, x in enumerate(lab) if x == "start positions" or x.startswith("virtual leader")]
    axs[0].legend([h[k] for k in keep], [lab[k] for k in keep], fontsize=8, loc="best",
                  framealpha=0.9)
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

def fig_approximation(sc: Scenario, lres: SimulationResult, know: Knowledge, agent: int,
                      sea=None):
    """F vs ŴᵀS vs W̄ᵀS over the last leader period with error panels and the relative RMS.

    At sea (``sea`` with a wave force, :class:`~formlearn_sym.results.environment.SeaSignals`)
    the error panels also draw τ_w: the plant is M ν̇ = τ + τ_w − F, so the adaptation
    absorbs what it can of τ_w and F − ŴᵀS carries it; the titles give the relative RMS
    against F (as ``summary.json``) and RMS(τ_w)/RMS(F), which says when it exceeds 100 %.
    """
    plt = _plt()
    i = _agent_index(sc, agent)
    t = lres.time
    T = lres.period
    m = _window(t, max(0.0, t[-1] - T), t[-1])
    WbS = rbf_basis_numpy(sc.lattice, lres.nu[m, i, :]) @ know.W_bar[i]
    rel = approximation_rel_rms(lres, know.W_bar, sc.lattice, sc.phases.metric_periods)[i]
    F, WS = lres.F[m, i, :], lres.WS[m, i, :]
    tw = None
    if sea is not None and sea.wave_force is not None and sea.time.size == t.size:
        tw = sea.wave_force[m]
        wave_to_F = _wave_to_F(sc, lres, i, sea.wave_force)
    fig, ax = plt.subplots(3, 2, figsize=(12.5, 8.4 if tw is not None else 8), sharex=True,
                           layout="constrained")
    for k in range(3):
        name, unit = COMPONENTS[k]
        ax[k, 0].plot(t[m], F[:, k], color="k", lw=2.2, alpha=0.35, label=r"true $F$ (eq. 14)")
        ax[k, 0].plot(t[m], WS[:, k], color="#1f77b4", lw=1.0, ls="--",
                      label=r"$\hat W^T S$: adapting weights (16)(17)")
        ax[k, 0].plot(t[m], WbS[:, k], color="#d62728", lw=1.0, ls=":",
                      label=r"$\bar W^T S$: learned, averaged weights (24)")
        ax[k, 0].set_ylabel(f"$f_{k + 1}$, {name} [{unit}]")
        if tw is not None:
            ax[k, 1].plot(t[m], tw[:, k], color="0.55", lw=1.6, alpha=0.7,
                          label=r"wave force $\tau_w$ (absorbed in part by $\hat W^T S$)")
        ax[k, 1].plot(t[m], F[:, k] - WbS[:, k], color="#d62728", lw=1.0,
                      label=r"$F-\bar W^T S$: error of the learned weights (24)")
        ax[k, 1].plot(t[m], F[:, k] - WS[:, k], color="#1f77b4", lw=0.8, ls="--", alpha=0.8,
                      label=r"$F-\hat W^T S$: error of the adapting weights")
        ax[k, 1].axhline(0, color="k", lw=0.5)
        ax[k, 1].set_ylabel(f"error [{unit}]")
        title = rf"$f_{k + 1}$: RMS$(F-\bar W^TS)$/RMS$(F)$ = {100 * rel[k]:.2f} %"
        if tw is not None:
            title += rf"; RMS$(\tau_w)$/RMS$(F)$ = {100 * wave_to_F[k]:.0f} %"
        ax[k, 1].set_title(title, fontsize=9.5)
        for a in ax[k]:
            a.grid(True, alpha=0.3)
    ax[0, 0].legend(fontsize=8, loc="upper right", framealpha=0.9)
    ax[0, 1].legend(fontsize=8, loc="upper right", framealpha=0.9)
    for a in ax[-1]:
        a.set_xlabel("time t [s]")
        a.set_xlim(t[m][0], t[m][-1])
    head = (f"Fig. 8 — learned dynamics of AUV {agent} along the last leader period "
            f"({t[m][0]:.0f}–{t[m][-1]:.0f} s); relative RMS over the last "
            f"{sc.phases.metric_periods:g} periods, as summary.json approx_rel_rms")
    if tw is not None:
        head += ("\nat sea the plant is M dν/dt = τ + τ_w − F: the adaptation absorbs what it "
                 "can of the wave force τ_w (grey; not a function of ν, so the averaged W̄ᵀS "
                 "cannot hold it),\nand F − WᵀS carries it: where τ_w is larger than F the "
                 "relative error exceeds 100 %. Flat at 0: ν outside the lattice, S(ν) ≈ 0")
    fig.suptitle(head, fontsize=10)
    return fig


def _wave_to_F(sc: Scenario, lres: SimulationResult, i: int, wave: np.ndarray) -> np.ndarray:
    """RMS(τ_w)/RMS(F) per axis over the summary's window (the last periods): how large the
    disturbance the learned term absorbs is against what it is compared with."""
    m = lres.last_periods(sc.phases.metric_periods)
    F = lres.F[m, i, :]
    return np.sqrt(np.mean(wave[m] ** 2, axis=0)) / np.maximum(np.sqrt(np.mean(F ** 2, axis=0)),
                                                               1e-300)
