"""Figures of a run, equivalents of the paper's Figs. 4–10. Plots take results; they never simulate.

Every axis carries its quantity and unit; each figure zooms where its story is — the
first :data:`TRANSIENT_S` seconds for the observer and the transient, the last leader
period(s) for tracking, the learned dynamics and the comparison of (16) with (27). Agents
have their own colour, line style and marker (:func:`agent_style`), so curves that
coincide (agents at the same distance from the leader in the digraph) stay readable,
and the legend says when two curves are the same.

* :mod:`~formlearn_sym.plots.common` — agent styles, legend names, windows, saving.
* :mod:`~formlearn_sym.plots.learning_phase` — Figs. 4–8, the learning run.
* :mod:`~formlearn_sym.plots.comparison` — Figs. 9 and 10, learning (16) against experience (27).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from ..learning import Knowledge
from ..scenario import Scenario
from ..simulate import SimulationResult
from .common import _same_curves  # noqa: F401  (kept importable from here)
from .common import COMPONENTS, TRANSIENT_S, _ids, _save, agent_style
from .comparison import fig_control_comparison, fig_tracking_comparison
from .learning_phase import (fig_approximation, fig_formation, fig_observer, fig_tracking,
                             fig_weights)

__all__ = ["TRANSIENT_S", "COMPONENTS", "agent_style", "write_figures", "fig_observer",
           "fig_tracking", "fig_formation", "fig_weights", "fig_approximation",
           "fig_tracking_comparison", "fig_control_comparison"]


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
