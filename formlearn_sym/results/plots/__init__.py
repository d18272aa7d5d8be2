"""Figures of a run, equivalents of the paper's Figs. 4–10. Plots take results; they never simulate.

Holds the figures of a run; may import the rest of results, export (the operation count),
learning, solver (results), comms (the link's setup), scenario and the base modules.

Every axis carries its quantity and unit; each figure zooms where its story is — the
first :data:`TRANSIENT_S` seconds for the observer and the transient, the last leader
period(s) for tracking, the learned dynamics and the comparison of (16) with (27). Agents
have their own colour, line style and marker (:func:`agent_style`), so curves that
coincide (agents at the same distance from the leader in the digraph) stay readable,
and the legend says when two curves are the same.

* :mod:`~formlearn_sym.results.plots.common` — agent styles, legend names, windows, saving.
* :mod:`~formlearn_sym.results.plots.learning_phase` — Figs. 4–8, the learning run.
* :mod:`~formlearn_sym.results.plots.comparison` — Figs. 9 and 10, learning (16) against experience (27).
* :mod:`~formlearn_sym.results.plots.environment` — Figs. 11 and 12: the sea and the link a
  run went through (at sea, over a sampled ``[comms]`` link only).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from ...learning.phases import Knowledge
from ...scenario import Scenario
from ...solver.result import SimulationResult
from .common import _same_curves  # noqa: F401  (kept importable from here)
from .common import COMPONENTS, TRANSIENT_S, _ids, _save, agent_style
from ..environment import LinkSignals, SeaSignals
from .comparison import fig_control_comparison, fig_tracking_comparison
from .environment import fig_link, fig_sea
from .learning_phase import (fig_approximation, fig_formation, fig_observer, fig_tracking,
                             fig_weights)

__all__ = ["TRANSIENT_S", "COMPONENTS", "agent_style", "write_figures", "fig_observer",
           "fig_tracking", "fig_formation", "fig_weights", "fig_approximation",
           "fig_tracking_comparison", "fig_control_comparison", "fig_sea", "fig_link"]


def write_figures(folder: Path, sc: Scenario, lres: SimulationResult, eres: SimulationResult | None,
                  zres: SimulationResult | None, know: Knowledge | None, agent: int = 3,
                  summary: Mapping[str, Any] | None = None, sea: SeaSignals | None = None,
                  link: LinkSignals | None = None, radius: float | None = None) -> list[Path]:
    """Write Figs. 4–10 equivalents (and Figs. 11, 12 at sea, over a link) into ``folder``;
    returns the files written.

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
    sea, link : optional
        The sea and the link of the learning phase (:mod:`formlearn_sym.results.environment`):
        Fig. 11 and Fig. 12, and the wave force on Fig. 8.
    radius : float, optional
        The check's spectral radius of the sampled observer (Fig. 12's title).
    """
    folder = Path(folder)
    agent = int(agent) if agent in _ids(sc) else _ids(sc)[min(agent, sc.n_agents) - 1]
    files = [_save(fig_observer(sc, lres), folder / "fig4_observer.png"),
             _save(fig_tracking(sc, lres), folder / "fig5_tracking.png"),
             _save(fig_formation(sc, lres), folder / "fig6_formation.png"),
             _save(fig_weights(sc, lres, know, agent), folder / f"fig7_weights_auv{agent}.png")]
    if know is not None:
        files.append(_save(fig_approximation(sc, lres, know, agent, sea),
                           folder / f"fig8_approximation_auv{agent}.png"))
    if eres is not None:
        files.append(_save(fig_tracking_comparison(sc, lres, eres, zres),
                           folder / "fig9_tracking_comparison.png"))
        files.append(_save(fig_control_comparison(sc, lres, eres, zres, agent, summary, know),
                           folder / f"fig10_control_comparison_auv{agent}.png"))
    if sea is not None:
        files.append(_save(fig_sea(sc, sea), folder / "fig11_sea.png"))
    if link is not None:
        files.append(_save(fig_link(sc, link, radius), folder / "fig12_link.png"))
    return files
