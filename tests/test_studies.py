"""The studies (studies/*.py): their output folders and the at-sea study's seeds and summaries."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from formlearn_sym.scenario import load_preset

ROOT = Path(__file__).resolve().parents[1]


def _study(name: str):
    spec = importlib.util.spec_from_file_location(f"study_{name}", ROOT / "studies" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def at_sea():
    return _study("at_sea")


@pytest.mark.parametrize("name", ["at_sea", "comms", "learning_target", "learning_study"])
def test_default_output_is_not_the_committed_figures(name):
    mod = _study(name)
    assert mod.DEFAULT_OUT.is_relative_to(ROOT / "runs")
    assert not mod.DEFAULT_OUT.is_relative_to(ROOT / "docs")


def test_seeds_move_the_initial_state_and_seed_the_sea(at_sea):
    base = load_preset("scaled")
    upd = {"navigation.sigma_eta": [0.03, 0.03, 0.003], "navigation.sigma_nu": [0.015, 0.015, 0.0015],
           "waves.amplitude": [[20.0, 20.0, 2.0]] * 3, "waves.frequency": [0.3, 0.7, 1.3]}
    a, b, a2 = at_sea.seeded(base, upd, 1), at_sea.seeded(base, upd, 2), at_sea.seeded(base, upd, 1)
    assert (a.navigation.seed, a.waves.seed, b.navigation.seed, b.waves.seed) == (1, 1, 2, 2)
    assert [ag.eta0 for ag in a.agents] == [ag.eta0 for ag in a2.agents]  # reproducible
    for ag, ref, other in zip(a.agents, base.agents, b.agents):
        d = np.hypot(ag.eta0[0] - ref.eta0[0], ag.eta0[1] - ref.eta0[1])
        assert d <= at_sea.PERTURBATION["position_radius"] + 1e-12
        assert abs(ag.eta0[2] - ref.eta0[2]) <= at_sea.PERTURBATION["heading"] + 1e-12
        assert ag.eta0 != other.eta0  # another seed, another draw
    # still water stays still water: a seed does not switch an option on
    still = at_sea.seeded(base, {}, 3)
    assert not still.navigation.enabled and not still.waves.enabled


def _run(learn, reuse, approx=0.05, sat=None):
    r = {"learn_ok": True, "reuse_ok": True, "method": "lowrank", "cpu_s": 1.0,
         "track_learn": [learn] * 5, "track_reuse": [reuse] * 5,
         "approx_rel": [[approx, 2 * approx, 3 * approx]] * 5}
    if sat is not None:
        r["saturated"] = [[sat, 0.0, 0.0]] * 5
    return r


def test_summary_is_median_and_range_over_seeds(at_sea):
    runs = [_run(0.1, 0.2), _run(0.3, 0.3), _run(0.2, 0.8)]
    s = at_sea.summary(runs)
    np.testing.assert_allclose(s["learn"], (0.2, 0.1, 0.3), rtol=1e-12)  # exact arithmetic
    np.testing.assert_allclose(s["ratio"], (2.0, 1.0, 4.0), rtol=1e-12)
    np.testing.assert_allclose(s["approx_Y"], (0.1, 0.1, 0.1), rtol=1e-12)
    assert np.isnan(s["saturated"][0])
    # a seed whose learning failed makes the point's figures NaN: never a median of the rest
    failed = at_sea.summary([{"learn_ok": False, "cpu_s": 1.0, "method": "lowrank"}, _run(0.1, 0.2)])
    assert np.isnan(failed["learn"][0]) and np.isnan(failed["reuse"][0])


def test_table_and_plot(at_sea, tmp_path):
    settings = {"learn_s": 400.0, "reuse_s": 190.0, "preset": "scaled", "seeds": 2,
                "perturbation": at_sea.PERTURBATION}
    res = {"settings": settings}
    for name, (_, values, _) in at_sea.SWEEPS.items():
        res[name] = {str(v): [_run(0.05 + v / 100, 0.1 + v / 50), _run(0.06, 0.12)] for v in values}
    res["thrust"] = {"1.1x": [_run(1.0, 2.0, sat=0.9)] * 2, "1.1x_aw": [_run(0.05, 0.1, sat=0.0)] * 2}
    text = at_sea.table(res)
    lines = text.splitlines()
    assert lines[2].startswith("| still water, no noise | 0.055 [0.050–0.060] |")
    assert "| τ_max = 1.1 × need, anti-windup |" in text and "90 [90–90] %" in text
    assert len(lines) == 2 + 1 + 3 + 2 + 2 + 2  # header, still water, the sweeps' other values, thrust
    at_sea.plot(res, tmp_path / "at_sea_sweeps.png")
    assert (tmp_path / "at_sea_sweeps.png").stat().st_size > 10_000
    json.dumps(res)  # what the study stores is plain JSON
