"""Figures of what the agents went through beyond the paper: the sea (Fig. 11) and the link (Fig. 12).

Both draw signals recomputed after the run (:mod:`formlearn_sym.results.environment`), with
their units, over time: the current over the whole phase; the wave force and the navigation
noise over a window short enough to see their periods and holds; the link's deliveries and
losses, their delays, the loss fraction and the error of the held estimates.
"""

from __future__ import annotations

import numpy as np

from ..environment import NOISE_UNITS, LinkSignals, SeaSignals
from .common import _COLORS, _ids, _plt, agent_style

__all__ = ["fig_sea", "fig_link", "WAVE_WINDOW_S", "NOISE_WINDOW_S", "EVENT_WINDOW_S"]

#: The window of the wave-force panels (s): a few wave periods.
WAVE_WINDOW_S = 60.0
#: The window of the navigation-noise panels (s): enough holds to see them.
NOISE_WINDOW_S = 5.0
#: The window of the delivery raster (s).
EVENT_WINDOW_S = 30.0


def _first(t: np.ndarray, width: float) -> np.ndarray:
    return t <= t[0] + width + 1e-9


def _current_panel(ax, sea: SeaSignals) -> None:
    t, v = sea.time, sea.current
    ax.plot(t, v[:, 0], color=_COLORS[0], lw=1.0, label=r"$v_{c,x}$ (earth frame)")
    ax.plot(t, v[:, 1], color=_COLORS[1], lw=1.0, label=r"$v_{c,y}$")
    ax.plot(t, np.linalg.norm(v, axis=1), color="k", lw=1.2, ls="--", label=r"$|v_c|$")
    ax.set(xlabel="time t [s]", ylabel="current [m/s]", xlim=(t[0], t[-1]),
           title="ocean current v_c(t), the whole phase")
    ax.legend(fontsize=8, loc="best")


def _wave_panels(axes, sea: SeaSignals) -> None:
    m = _first(sea.time, WAVE_WINDOW_S)
    t, w = sea.time[m], sea.wave_force[m]
    rms = np.sqrt(np.mean(sea.wave_force ** 2, axis=0))
    a, b = axes
    same = np.allclose(sea.wave_force[:, 0], sea.wave_force[:, 1], rtol=1e-12, atol=0)
    a.plot(t, w[:, 0], color=_COLORS[0], lw=1.0,
           label=f"X (surge){' = Y (sway): same gain and phases' if same else ''}, "
                 f"RMS {rms[0]:.3g} N")
    if not same:
        a.plot(t, w[:, 1], color=_COLORS[1], lw=1.0, ls="--", label=f"Y (sway), RMS {rms[1]:.3g} N")
    a.set(ylabel="wave force [N]", title=f"wave force τ_w on every AUV, first {t[-1] - t[0]:.0f} s "
          "(RMS over the phase)")
    b.plot(t, w[:, 2], color=_COLORS[2], lw=1.0, label=f"N (yaw), RMS {rms[2]:.3g} N·m")
    b.set(ylabel="wave moment [N·m]", title="wave yaw moment τ_w,N on every AUV")
    for ax in axes:
        ax.set(xlabel="time t [s]", xlim=(t[0], t[-1]))
        ax.legend(fontsize=8, loc="upper right")


def _noise_panels(axes, sc, sea: SeaSignals, agent: int) -> None:
    ids = _ids(sc)
    i = ids.index(agent) if agent in ids else 0
    m = _first(sea.time, NOISE_WINDOW_S)
    t, n = sea.time[m], sea.noise[m, i]
    rms = np.sqrt(np.mean(sea.noise[:, i] ** 2, axis=0))
    for ax, chans in zip(axes, ((0, 1), (2,), (3, 4), (5,))):
        unit = NOISE_UNITS[chans[0]][1]
        for c, color, ls in zip(chans, (_COLORS[0], _COLORS[1]), ("-", "--")):
            ax.step(t, n[:, c], where="post", color=color, ls=ls, lw=1.0,
                    label=f"{NOISE_UNITS[c][0]}: RMS {rms[c]:.3g} {unit}")
        names = " and ".join(NOISE_UNITS[c][0] for c in chans)
        ax.set(xlabel="time t [s]", ylabel=f"noise [{unit}]", xlim=(t[0], t[-1]),
               title=f"navigation noise of AUV {ids[i]} on {names}, first {t[-1] - t[0]:.0f} s")
        ax.legend(fontsize=8, loc="upper right", ncol=len(chans))


def fig_sea(sc, sea: SeaSignals, agent: int = 3):
    """Fig. 11: the current, the wave force and the navigation noise of the phase (the noise
    of ``agent``; every agent draws its own, with the same statistics)."""
    plt = _plt()
    panels = (1 if sea.current is not None else 0) + (2 if sea.wave_force is not None else 0) + \
        (4 if sea.noise is not None else 0)
    rows = (panels + 1) // 2
    fig, axs = plt.subplots(rows, 2, figsize=(12.5, 2.9 * rows + 0.8), layout="constrained",
                            squeeze=False)
    flat = list(axs.ravel())
    k = 0
    if sea.current is not None:
        _current_panel(flat[k], sea)
        k += 1
    if sea.wave_force is not None:
        _wave_panels(flat[k:k + 2], sea)
        k += 2
    if sea.noise is not None:
        _noise_panels(flat[k:k + 4], sc, sea, agent)
        k += 4
    for ax in flat[:k]:
        ax.grid(True, alpha=0.3)
    for ax in flat[k:]:
        ax.set_visible(False)
    fig.suptitle("Fig. 11 — the sea of the learning phase: the scenario's seeded current, wave "
                 "force and navigation noise, as the run used them", fontsize=10.5)
    return fig


def _raster(ax, link: LinkSignals) -> None:
    m = link.send <= link.send.min() + EVENT_WINDOW_S if link.send.size else link.send > 0
    for k, (j, i) in enumerate(link.links):
        sel = m & (link.sender == j) & (link.receiver == i)
        ok, lost = sel & (link.outcome == 0), sel & (link.outcome != 0)
        ax.plot(link.deliver[ok], np.full(ok.sum(), k), "|", color=_COLORS[2], ms=9,
                label="delivered (at its delivery time)" if k == 0 else None)
        ax.plot(link.send[lost], np.full(lost.sum(), k), "x", color=_COLORS[1], ms=6,
                label="lost (at its send time)" if k == 0 else None)
    ax.set_yticks(range(len(link.links)), [f"{j}→{i}" for j, i in link.links], fontsize=7)
    ax.set(xlabel="time t [s]", ylabel="link (sender → receiver; 0 = leader)",
           title=f"packets, first {EVENT_WINDOW_S:g} s")
    ax.legend(fontsize=7.5, loc="upper right", framealpha=0.9)


def _delay_panel(ax, link: LinkSignals) -> None:
    ok = link.outcome == 0
    d = link.deliver[ok] - link.send[ok]
    ax.plot(link.send[ok], d, ".", ms=2, color=_COLORS[0],
            label=f"{ok.sum()} delivered: mean {d.mean():.3g} s, max {d.max():.3g} s"
            if d.size else "none delivered")
    ax.set(xlabel="send time [s]", ylabel="delay [s]", title="delay of every delivered packet",
           ylim=(0, 1.25 * max(float(d.max()) if d.size else 0.0, 1e-3)))
    ax.legend(fontsize=8, loc="upper right")


def _loss_panel(ax, link: LinkSignals) -> None:
    t_end = float(link.time[-1])
    width = max(t_end / 40, 1e-9)
    edges = np.arange(0.0, t_end + width, width)
    sent, _ = np.histogram(link.send, edges)
    lost, _ = np.histogram(link.send[link.outcome != 0], edges)
    frac = np.divide(lost, sent, out=np.zeros(len(sent)), where=sent > 0)
    total = float(np.mean(link.outcome != 0)) if link.outcome.size else 0.0
    ax.step(edges[:-1], frac, where="post", color=_COLORS[1], lw=1.0,
            label=f"lost or in outage: {int(np.sum(link.outcome != 0))} of {link.outcome.size} "
                  f"({100 * total:.1f} %)")
    ax.set(xlabel="send time [s]", ylabel="fraction lost", ylim=(0, max(0.05, frac.max() * 1.2)),
           title=f"losses per {width:.3g} s of sends, all links")
    ax.legend(fontsize=8, loc="upper right")


def _held_panel(ax, link: LinkSignals) -> None:
    if link.held_error is None:
        ax.text(0.5, 0.5, "held estimates not recorded", ha="center", transform=ax.transAxes)
        return
    for k, (j, i) in enumerate(link.links):
        st = agent_style(k, 10, link.time.size)
        ax.semilogy(link.time, np.maximum(link.held_error[:, k], 1e-12), color=st["color"],
                    ls=st["ls"], lw=0.8, label=f"{j}→{i}")
    ax.set(xlabel="time t [s]", ylabel="|held − sender's own| position [m]",
           xlim=(link.time[0], link.time[-1]),
           title=f"error of the held estimate ({link.hold} hold) against the sender's own")
    ax.legend(fontsize=7, loc="lower center", ncol=min(6, len(link.links)), title="link",
              title_fontsize=7, framealpha=0.9)


def fig_link(sc, link: LinkSignals, radius: float | None = None):
    """Fig. 12: deliveries and losses, delays, loss fraction, the held estimates' error."""
    plt = _plt()
    fig, axs = plt.subplots(2, 2, figsize=(12.5, 7.6), layout="constrained")
    _raster(axs[0, 0], link)
    _delay_panel(axs[0, 1], link)
    _loss_panel(axs[1, 0], link)
    _held_panel(axs[1, 1], link)
    for ax in axs.ravel():
        ax.grid(True, alpha=0.3)
    rho = ("" if radius is None else f"; formlearn check: spectral radius of the period map "
           f"{radius:.4g} ({'< 1, stable' if radius < 1 else '>= 1, unstable'})")
    fig.suptitle(f"Fig. 12 — the acoustic link of the learning phase{rho}", fontsize=10.5)
    return fig
