"""Figures from result objects (synthetic, no simulation): names, units, nothing clipped."""

import numpy as np
import pytest

from formlearn_sym.results import plots
from formlearn_sym.learning.phases import Knowledge
from formlearn_sym.solver.result import SimulationResult

README_NAMES = ["fig4_observer.png", "fig5_tracking.png", "fig6_formation.png",
                "fig7_weights_auv3.png", "fig8_approximation_auv3.png",
                "fig9_tracking_comparison.png", "fig10_control_comparison_auv3.png"]


def _result(sc, duration, mode, seed, dt=0.5):
    """Smooth synthetic signals on the leader's circle: agents at their offsets plus a decaying error."""
    rng = np.random.default_rng(seed)
    N, T = sc.n_agents, sc.leader.period
    t = np.arange(0.0, duration + 1e-9, dt)
    w = 2 * np.pi / T
    chi0 = np.zeros((t.size, 6))
    chi0[:, 0], chi0[:, 1] = 20 * np.sin(w * t), 20 * np.cos(w * t)
    chi0[:, 2] = 0.5 * np.sin(w * t)
    chi0[:, 3], chi0[:, 4] = 20 * w * np.cos(w * t), -20 * w * np.sin(w * t)
    off = np.array([a.offset for a in sc.agents], float)
    decay = np.exp(-t / 30.0)[:, None, None]
    eta = chi0[:, None, :3] + off[None] + decay * rng.normal(size=(1, N, 3)) + 1e-3 * np.sin(3 * w * t)[:, None, None]
    nu = 0.5 * np.sin(w * t[:, None, None] + rng.uniform(0, 6, (1, N, 3))) * np.array([2, 1, 0.05])
    F = 10 * np.sin(w * t[:, None, None] + rng.uniform(0, 6, (1, N, 3)))
    tau = F + 1e3 * decay**8
    # agents 2, 3 share their observer error (same distance to the leader), as do 4, 5
    obs = np.exp(-np.outer(t, [3.0, 2.0, 2.0, 1.5, 1.5][:N]))
    chi_hat = chi0[:, None, :] + obs[:, :, None] * np.ones(6)
    nn = sc.lattice.size
    learning = mode == "learning"
    n_p = int(duration // T) if learning else 0
    return SimulationResult(
        mode=mode, period=T, offsets=off, time=t, eta=eta, nu=nu, tau=tau, z1=eta * 0, z2=nu * 0,
        WS=F * (1 + 0.01 * decay), F=F, eta_ref=eta * 0, chi_hat=chi_hat, A_hat_error=obs.copy(),
        chi0=chi0, weight_norms=np.abs(F) * (1 - decay) if learning else np.zeros_like(F),
        period_mean_weights=np.zeros((n_p, N, nn, 3)), window_mean_weights=None, window=None,
        final_state=np.zeros(1))


@pytest.fixture(scope="module")
def runs(scaled):
    L = _result(scaled, 300.0, "learning", 1)
    E = _result(scaled, 200.0, "experience", 2)
    Z = _result(scaled, 200.0, "experience", 3)
    W = np.random.default_rng(4).normal(scale=0.1, size=(scaled.n_agents, scaled.lattice.size, 3))
    know = Knowledge(W, scaled.lattice, (300.0 - 2 * scaled.leader.period, 300.0))
    cost = {"learning_step": {"flops": [10176] + [10178] * 4}, "experience_step": {"flops": [5562] * 5}}
    return L, E, Z, know, {"compute_cost": cost}


def _figures(scaled, runs):
    L, E, Z, know, summary = runs
    return {
        "fig4": plots.fig_observer(scaled, L),
        "fig5": plots.fig_tracking(scaled, L),
        "fig6": plots.fig_formation(scaled, L),
        "fig7": plots.fig_weights(scaled, L, know, 3),
        "fig8": plots.fig_approximation(scaled, L, know, 3),
        "fig9": plots.fig_tracking_comparison(scaled, L, E, Z),
        "fig10": plots.fig_control_comparison(scaled, L, E, Z, 3, summary),
    }


def test_write_figures_names_and_pngs(tmp_path, scaled, runs):
    L, E, Z, know, summary = runs
    files = plots.write_figures(tmp_path, scaled, L, E, Z, know, summary=summary)
    assert [f.name for f in files] == README_NAMES
    for f in files:
        head = f.read_bytes()[:8]
        assert head == b"\x89PNG\r\n\x1a\n", f.name
        assert f.stat().st_size > 20_000, f.name  # a drawn figure, not an empty canvas
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(README_NAMES)  # no temp files


@pytest.mark.slow  # a second pipeline run (~8 s); CI runs -m slow
def test_without_experience_only_learning_figures(tmp_path, scaled, runs):
    L, _, _, know, _ = runs
    files = plots.write_figures(tmp_path, scaled, L, None, None, know)
    assert [f.name for f in files] == README_NAMES[:5]


def test_every_axis_named_with_a_unit_and_nothing_clipped(scaled, runs):
    import matplotlib.pyplot as plt

    for name, fig in _figures(scaled, runs).items():
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        box = fig.bbox
        for ax in fig.axes:
            if not ax.axison:
                continue
            assert "[" in ax.get_ylabel() and "]" in ax.get_ylabel(), (name, ax.get_ylabel())
            for lab in (ax.xaxis.label, ax.yaxis.label, ax.title):
                if lab.get_text():
                    e = lab.get_window_extent(r)
                    # inside the canvas (1 px of anti-aliasing slack): the fig7 x-label was cut
                    assert e.x0 >= -1 and e.y0 >= -1 and e.x1 <= box.x1 + 1 and e.y1 <= box.y1 + 1, \
                        (name, lab.get_text())
        extra = [fig._suptitle] if fig._suptitle is not None else []
        extra += [lg for lg in fig.legends] + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
        for art in extra:
            e = art.get_window_extent(r)
            assert e.x0 >= -1 and e.y0 >= -1 and e.x1 <= box.x1 + 1 and e.y1 <= box.y1 + 1, \
                (name, type(art).__name__)
        # every figure has a time or position axis label with its unit
        xl = [ax.get_xlabel() for ax in fig.axes if ax.get_xlabel()]
        assert any("[s]" in x or "[m]" in x for x in xl), (name, xl)
        plt.close(fig)


def test_overlapping_agents_are_told_apart(scaled, runs):
    import matplotlib.pyplot as plt

    styles = {(str(plots.agent_style(i)["ls"]), plots.agent_style(i)["marker"]) for i in range(5)}
    assert len(styles) == 5  # line style and marker differ for every agent, not only colour
    fig = plots.fig_observer(scaled, runs[0])
    leg = fig.axes[0].get_legend()
    assert "AUV 2 = AUV 3" in leg.get_title().get_text()
    assert "AUV 4 = AUV 5" in leg.get_title().get_text()
    plt.close(fig)


def test_same_curves_groups():
    Y = np.array([[1.0, 1.0, 2.0, 3.0], [2.0, 2.0, 1.0, 3.0]])
    assert plots._same_curves(Y) == [[0, 1]]


def test_leader_visible_above_auv1_and_final_formation_labelled(scaled, runs):
    import matplotlib.pyplot as plt

    fig = plots.fig_formation(scaled, runs[0])
    for ax in fig.axes[:2]:
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        lead = next(ln for k, ln in lines.items() if k.startswith("virtual leader $"))
        auv1 = lines["AUV 1"]
        # AUV 1 flies on the leader (offset 0): the leader is a wider band, so both show
        assert lead.get_linewidth() >= 4 * auv1.get_linewidth()
    texts = [t.get_text() for t in fig.axes[2].texts]
    for a in scaled.agents:
        assert any(t.startswith(f"AUV {a.id} ") and "mm" in t for t in texts), texts
    plt.close(fig)


def test_comparison_figures_say_what_they_compare(scaled, runs):
    import matplotlib.pyplot as plt

    figs = _figures(scaled, runs)
    titles = " ".join(ax.get_title() for ax in figs["fig9"].axes)
    assert "same initial conditions" in titles and "summary.json" in titles
    assert "learning 174–300 s" in titles  # the learned-phase reference: its last 2 periods
    f10 = figs["fig10"]
    txt = " ".join([ax.get_title() for ax in f10.axes] + [ax.get_ylabel() for ax in f10.axes])
    assert "[N]" in txt and "[N·m]" in txt and "[kJ]" in txt
    assert "55 %" in txt  # 5562 / 10178 of the compute cost
    labels = [t.get_text() for ax in f10.axes for t in ax.texts]  # bar labels: the numbers
    assert len(labels) >= 3 * 5 * 2
    for f in figs.values():
        plt.close(f)


def test_fig8_error_panel_and_component_names(scaled, runs):
    import matplotlib.pyplot as plt

    L, _, _, know, _ = runs
    fig = plots.fig_approximation(scaled, L, know, 3)
    ylabels = [ax.get_ylabel() for ax in fig.axes]
    assert any("surge force [N]" in y for y in ylabels)
    assert any("sway force [N]" in y for y in ylabels)
    assert any("yaw moment [N·m]" in y for y in ylabels)
    assert sum("error" in y for y in ylabels) == 3
    assert all("%" in ax.get_title() for ax in fig.axes[1::2])
    plt.close(fig)


# the single-agent case runs 100 s of (27) (~13 s): slow, CI runs -m slow
@pytest.mark.parametrize("n_agents,exp_s", [pytest.param(1, 100.0, marks=pytest.mark.slow), (2, 0.5)])
def test_few_agents_and_a_phase_that_stopped_early(tmp_path, scaled, n_agents, exp_s):
    from formlearn_sym.scenario import scenario_from_dict, scenario_to_dict

    d = scenario_to_dict(scaled)
    d["agents"] = d["agents"][:n_agents]
    d["graph"] = {"edges": [[i, i + 1, 1.0] for i in range(n_agents)]}
    sc = scenario_from_dict(d)
    L = _result(sc, 300.0, "learning", 1)
    E = _result(sc, exp_s, "experience", 2, dt=0.1)  # 0.5 s: an experience phase that diverged
    know = Knowledge(np.full((n_agents, sc.lattice.size, 3), 0.01), sc.lattice, (174.0, 300.0))
    files = plots.write_figures(tmp_path, sc, L, E, None, know)
    assert len(files) == 7 and files[3].name == f"fig7_weights_auv{n_agents}.png"
