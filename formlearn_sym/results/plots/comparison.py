"""Figures that compare the learning controller (16) with the experience controller (27) (Figs. 9, 10)."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ...learning.phases import Knowledge
from ..metrics import control_effort, tracking_rms
from ...scenario import Scenario
from ...solver.result import SimulationResult
from .common import (_L16, _L27, _L27_0, _PHASE_COLORS, COMPONENTS, TRANSIENT_S, _agent_index,
                     _ids, _phase_axis, _plt, _wrapline)

__all__ = ["fig_tracking_comparison", "fig_control_comparison"]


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

def _tau_panels(a0, a1, k: int, runs, i: int, P: float, t_tr: float, eff, lres, eres) -> None:
    """τ_k of agent index ``i``: from the start (a0) and over the leader phase (a1)."""
    name, unit = COMPONENTS[k]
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


def _energy_panels(fig, bottom, runs, ids, effort_titles) -> None:
    """Mechanical energy of every agent, one panel per (efforts, title), runs side by side."""
    x = np.arange(len(ids))
    width = 0.8 / len(runs)
    for c, (src, title) in enumerate(effort_titles):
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


def _compute_cost_panel(ac, sc: Scenario, ids, summary: Mapping[str, Any] | None,
                        know: Knowledge | None) -> None:
    """Operations per firmware step of (16)+(17) and (27), from summary.json or from W̄."""
    cost = (summary or {}).get("compute_cost")
    if cost is None and know is not None:
        from ...export.cost import compute_cost

        cost = compute_cost(sc, know.W_bar)
    if cost is None:
        ac.set_axis_off()
        ac.text(0.5, 0.5, "compute cost: needs W̄ (summary.json compute_cost)", ha="center",
                transform=ac.transAxes)
        return
    x = np.arange(len(ids))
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


def fig_control_comparison(sc: Scenario, lres: SimulationResult, eres: SimulationResult,
                           zres: SimulationResult | None, agent: int,
                           summary: Mapping[str, Any] | None = None, know: Knowledge | None = None):
    """τ of one agent, (16) vs (27): transient and last periods, with energy and compute cost."""
    plt = _plt()
    i = _agent_index(sc, agent)
    ids = _ids(sc)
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
        _tau_panels(ax0[k], ax1[k], k, runs, i, P, t_tr, eff, lres, eres)
    ax0[-1].set_xlabel("time since the start t [s]")
    ax1[-1].set_xlabel(f"leader phase: t mod {P:g}T [s] (T = {lres.period:.4g} s)")
    ax0[0].set_title(f"AUV {agent}: first {t_tr:g} s from the same initial conditions", fontsize=9.5)
    ax1[0].set_title(f"AUV {agent}: last {P:g} periods ({_windows_text(lres, eres, P)})",
                     fontsize=9.5)
    # effort and compute cost of every agent
    bottom = gs[3].subgridspec(1, 3, width_ratios=[1, 1, 1])
    _energy_panels(fig, bottom, runs, ids,
                   ((eff, f"last {P:g} periods of each run ({P * lres.period:.0f} s)"),
                    (start, f"first {te[-1]:g} s, same initial conditions")))
    _compute_cost_panel(fig.add_subplot(bottom[2]), sc, ids, summary, know)
    h, lab = [], []
    for ph, _, lb in runs:
        h.append(plt.Line2D([], [], color=_PHASE_COLORS[ph], ls="--" if ph == "experience" else "-",
                            lw=2))
        lab.append(lb)
    fig.legend(h, lab, loc="outside lower center", ncol=len(runs), fontsize=9)
    fig.suptitle(f"Fig. 10 — control input τ of AUV {agent} (body axes u, v, r), learning (16) vs "
                 f"experience (27), and the effort and compute cost of every agent", fontsize=11)
    return fig
