"""Figures of a run, equivalents of the paper's Figs. 4–10. Plots take results; they never simulate."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .learning import Knowledge
from .metrics import rbf_basis_numpy
from .scenario import Scenario
from .simulate import SimulationResult

__all__ = ["write_figures"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    import os
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".png", dir=path.parent)
    os.close(fd)
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)
    _plt().close(fig)
    return path


def write_figures(folder: Path, sc: Scenario, lres: SimulationResult, eres: SimulationResult | None,
                  zres: SimulationResult | None, know: Knowledge | None, agent: int = 3) -> list[Path]:
    """Write Figs. 4–10 equivalents into ``folder``; returns the files written."""
    plt = _plt()
    folder = Path(folder)
    N = sc.n_agents
    agent = min(agent, N)
    files = []
    t = lres.time

    # Fig. 4: observer convergence
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for i in range(N):
        ax[0].semilogy(t, np.maximum(lres.observer_error()[:, i], 1e-16), label=f"AUV {i + 1}")
        ax[1].semilogy(t, np.maximum(lres.A_hat_error[:, i], 1e-16))
    ax[0].set(title=r"$|\hat\chi_0^i-\chi_0|$ (eq. 3)", xlabel="t [s]")
    ax[1].set(title=r"$\|\hat A_0^i-A_0\|_F$ (eq. 4)", xlabel="t [s]")
    ax[0].legend(fontsize=7)
    ax[0].set_xlim(0, min(t[-1], 10))
    ax[1].set_xlim(0, min(t[-1], 10))
    files.append(_save(fig, folder / "fig4_observer.png"))

    # Fig. 5: position tracking
    fig, ax = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    ed = lres.eta_desired()
    for k, lab in enumerate(("x [m]", "y [m]", r"$\psi$ [rad]")):
        for i in range(N):
            ax[k].plot(t, lres.eta[:, i, k], lw=0.8, label=f"AUV {i + 1}")
            ax[k].plot(t, ed[:, i, k], "k:", lw=0.5)
        ax[k].set_ylabel(lab)
    ax[0].legend(fontsize=7, ncol=N)
    ax[-1].set_xlabel("t [s]")
    ax[0].set_title("Position tracking, learning controller (16)(17); dotted: $\\eta_0+d_i$")
    files.append(_save(fig, folder / "fig5_tracking.png"))

    # Fig. 6: formation in the plane
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(lres.chi0[:, 0], lres.chi0[:, 1], "k--", lw=0.8, label="leader")
    for i in range(N):
        ax.plot(lres.eta[:, i, 0], lres.eta[:, i, 1], lw=0.6, label=f"AUV {i + 1}")
    last = -1
    pts = lres.eta[last, :, :2]
    ax.plot(np.r_[pts[:, 0], pts[0, 0]], np.r_[pts[:, 1], pts[0, 1]], "o-", color="gray", ms=4)
    ax.set(aspect="equal", xlabel="x [m]", ylabel="y [m]", title="Formation (final positions joined)")
    ax.legend(fontsize=7)
    files.append(_save(fig, folder / "fig6_formation.png"))

    # Fig. 7: weight norms of one agent
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for k in range(3):
        ax.plot(t, lres.weight_norms[:, agent - 1, k], label=rf"$\|\hat W_{k + 1}\|$")
    ax.set(title=f"Weight convergence, AUV {agent} (eq. 17)", xlabel="t [s]")
    ax.legend()
    files.append(_save(fig, folder / f"fig7_weights_auv{agent}.png"))

    # Fig. 8: F vs W^T S vs W_bar^T S
    if know is not None:
        m = lres.last_periods(sc.phases.metric_periods)
        WbS = rbf_basis_numpy(sc.lattice, lres.nu[m, agent - 1, :]) @ know.W_bar[agent - 1]
        fig, ax = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
        for k in range(3):
            ax[k].plot(t[m], lres.F[m, agent - 1, k], "k", lw=1.2, label="$F$")
            ax[k].plot(t[m], lres.WS[m, agent - 1, k], "--", label=r"$\hat W^TS$")
            ax[k].plot(t[m], WbS[:, k], ":", label=r"$\bar W^TS$")
            ax[k].set_ylabel(f"$f_{k + 1}$")
        ax[0].legend(fontsize=8, ncol=3)
        ax[0].set_title(f"Learned dynamics, AUV {agent} (eqs. 14, 24)")
        ax[-1].set_xlabel("t [s]")
        files.append(_save(fig, folder / f"fig8_approximation_auv{agent}.png"))

    # Figs. 9–10: (16) vs (27) (and W_bar = 0)
    if eres is not None:
        te = eres.time
        fig, ax = plt.subplots(N, 1, figsize=(9, 1.6 * N + 1), sharex=True)
        ax = np.atleast_1d(ax)
        nl = min(len(te), len(t))
        el = np.linalg.norm(lres.tracking_error()[:nl, :, :2], axis=2)
        ee = np.linalg.norm(eres.tracking_error()[:, :, :2], axis=2)
        for i in range(N):
            ax[i].semilogy(t[:nl], np.maximum(el[:, i], 1e-6), lw=0.8, label="learning (16)")
            ax[i].semilogy(te, np.maximum(ee[:, i], 1e-6), lw=0.8, label=r"experience (27), $\bar W$")
            if zres is not None:
                ez = np.linalg.norm(zres.tracking_error()[:, :, :2], axis=2)
                ax[i].semilogy(zres.time, np.maximum(ez[:, i], 1e-6), lw=0.6, alpha=0.7,
                               label=r"(27) with $\bar W=0$")
            ax[i].set_ylabel(f"AUV {i + 1}")
        ax[0].legend(fontsize=7, ncol=3)
        ax[0].set_title(r"$|\eta_{xy}-\eta_{d,xy}|$ [m], same initial conditions")
        ax[-1].set_xlabel("t [s]")
        files.append(_save(fig, folder / "fig9_tracking_comparison.png"))

        fig, ax = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
        for k in range(3):
            ax[k].plot(t[:nl], lres.tau[:nl, agent - 1, k], lw=0.8, label="(16)")
            ax[k].plot(te, eres.tau[:, agent - 1, k], lw=0.8, label="(27)")
            ax[k].set_ylabel(rf"$\tau_{k + 1}$")
            lo, hi = np.percentile(np.r_[eres.tau[:, agent - 1, k], lres.tau[:nl, agent - 1, k]], [1, 99])
            pad = 0.2 * (hi - lo + 1e-9)
            ax[k].set_ylim(lo - pad, hi + pad)
        ax[0].legend(fontsize=8)
        ax[0].set_title(f"Control input, AUV {agent} (1-99 percentile range shown)")
        ax[-1].set_xlabel("t [s]")
        files.append(_save(fig, folder / f"fig10_control_comparison_auv{agent}.png"))
    return files
