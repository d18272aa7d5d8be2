"""``formlearn check`` states its rules (issue 27, item 8): every condition prints PASS, FAIL
or INFO with the rule beside it; the thrust with no limit cannot fail and says so; the comms
line is PASS/FAIL like the others; the lower layer starts from the scenario's own observer
estimates; a heading that looks like degrees is warned about; the check's modules import
each other without a circle."""

from __future__ import annotations

import ast
import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from formlearn_sym.check import run_check
from formlearn_sym.check.comms import check_comms
from formlearn_sym.check.text import RULES
from formlearn_sym.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
CHECK = REPO / "formlearn_sym" / "check"


def _imports(path: Path) -> set[str]:
    """The sibling modules of ``formlearn_sym.check`` that ``path`` imports, lazily or not."""
    out = set()
    tree = ast.parse(path.read_text())
    typing_only = {id(n) for blk in ast.walk(tree) if isinstance(blk, ast.If)
                   and getattr(blk.test, "id", None) == "TYPE_CHECKING"
                   for b in blk.body for n in ast.walk(b)}
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                out.add(node.module.split(".")[0])
            else:
                out.update(a.name for a in node.names)
    return out


def test_check_modules_import_without_a_circle():
    graph = {p.stem: _imports(p) for p in CHECK.glob("*.py") if p.stem not in ("__init__", "__main__")}
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        if state.get(m) == 1:
            pytest.fail("import circle: " + " -> ".join(path + [m]))
        if state.get(m) == 2 or m not in graph:
            return
        state[m] = 1
        for n in graph[m]:
            visit(n, path + [m])
        state[m] = 2

    for m in graph:
        visit(m, [])
    assert "findings" in graph and not graph["findings"]  # the leaf the others share


def _heads(text: str) -> list[tuple[str, str, str]]:
    """(tag, title, the line after it) of every condition header of a check's text."""
    lines = text.splitlines()
    return [(m.group(1), m.group(2), lines[k + 1]) for k, line in enumerate(lines)
            if (m := re.match(r"\[(PASS|FAIL|INFO|ok|FAIL)\] (\S.*)", line))
            and not line.startswith("[INFO] Partial PE")]


def test_every_condition_states_its_rule(scaled):
    rep = run_check(scaled)
    heads = _heads(rep.format_text())
    assert [h[1].split()[0] for h in heads] == ["Assumption", "Assumption", "Theorem", "Theorem",
                                               "Lower", "Thrust"]
    for tag, title, after in heads:
        assert tag in ("PASS", "FAIL", "INFO"), title
        assert after.strip().startswith("rule: "), (title, after)
        assert re.search(r"\((SUFFICIENT|NECESSARY|LOCAL)\)$", title), title
    # the verdicts as data carry the same rules (the run report's table)
    v = rep.to_dict()["verdicts"]
    assert [x["part"] for x in v] == ["assumption1", "assumption2", "theorem1", "theorem2",
                                      "lower_layer", "thrust"]
    assert v[0]["rule"] == RULES["assumption1"] and v[0]["verdict"] == "PASS"


def test_lower_layer_rule_names_the_ratio_a_positive_eigenvalue_passes_under(scaled):
    # scaled's reference orbit grows at +0.2 1/s and passes: the text says why
    rep = run_check(scaled)
    ll = rep.lower_layer
    assert ll.ok and ll.reference_max_real > 0
    text = rep.format_text()
    assert "growth rate x learning time" in text and "<= 1" in text
    for a in ll.agents:
        assert f"agent {a.id}: growth x learning time {a.growth_ratio:.3g} [PASS]" in text


def test_thrust_without_limits_is_info_and_cannot_fail(paper):
    rep = run_check(paper)  # 508 kN m of need, no limit set
    assert not rep.thrust.limited and rep.thrust.ok
    (tag, _, rule), = [h for h in _heads(rep.format_text()) if h[1].startswith("Thrust")]
    assert tag == "INFO" and "cannot fail here: no thrust limit is set" in rule
    assert rep.to_dict()["thrust"]["limited"] is False


@pytest.mark.parametrize("limit, verdict", [(1e6, "PASS"), (10.0, "FAIL")])
def test_thrust_with_limits_is_judged(scaled, limit, verdict):
    rep = run_check(scaled, tau_max=[limit, limit, limit])
    assert rep.thrust.limited
    (tag, _, rule), = [h for h in _heads(rep.format_text()) if h[1].startswith("Thrust")]
    assert tag == verdict and rule.strip() == "rule: " + RULES["thrust"]


def test_comms_line_is_pass_or_fail_with_its_rule(scaled):
    sc = scaled.with_updates({"comms.periods": 1.0, "comms.delay": 0.5,
                              "comms.hold": "propagate"})
    rep = run_check(sc, boundaries=False)
    text = rep.format_text()
    assert "[ok]" not in text
    (tag, title, rule), = [h for h in _heads(text) if h[1].startswith("Comms")]
    assert tag == "PASS" and rule.strip() == "rule: " + RULES["comms"]
    assert "stability boundaries not searched here" in text


def test_radii_without_the_boundary_search_are_the_searched_report_s(scaled):
    # two agents in line: the searched report stays cheap (a dozen 24-state period maps)
    sc = dataclasses.replace(scaled, agents=scaled.agents[:2], edges=((0, 1, 1.0), (1, 2, 1.0)))
    sc = sc.with_updates({"comms.periods": 2.0, "comms.delay": 1.0, "comms.hold": "zoh"})
    full, quick = check_comms(sc), check_comms(sc, boundaries=False)
    for key in ("spectral_radius", "estimator_radius", "fully_discrete_radius", "ok"):
        assert quick.sampled[key] == full.sampled[key], key  # the same maps, the same bits
    assert "period_boundary" in full.sampled and "period_boundary" not in quick.sampled
    assert [f.condition for f in quick.warnings] == [f.condition for f in full.warnings]


def test_lower_layer_starts_from_the_scenario_s_estimates():
    # examples/at_sea_acoustic.toml starts its observers converged: from zero estimates
    # agent 2's initial state would grow 2.5x faster than it learns; from converged ones
    # every agent passes (it failed the check only because the check assumed zero)
    sc = load_scenario(REPO / "examples" / "at_sea_acoustic.toml")
    assert sc.leader.estimates0 == "converged"
    sc = sc.with_updates({"phases.learning_s": 200.0})  # the thrust at sea: 2592 samples
    conv = run_check(sc, boundaries=False)
    zero = run_check(dataclasses.replace(sc, leader=dataclasses.replace(
        sc.leader, estimates0="zero")), boundaries=False)
    assert conv.lower_layer.initial_estimates == "converged" and conv.lower_layer.ok
    assert zero.lower_layer.initial_estimates == "zero" and not zero.lower_layer.ok
    assert 'initial state (observers converged, leader.estimates0 = "converged")' in conv.format_text()
    assert conv.ok, [f.message for f in conv.failures]
    # the reference part does not depend on how the observers start
    np.testing.assert_array_equal([a.reference_max_real for a in conv.lower_layer.agents],
                                  [a.reference_max_real for a in zero.lower_layer.agents])


@pytest.mark.parametrize("psi, warned", [(90.0, True), (-7.0, True), (1.5708, False), (6.28, False)])
def test_heading_that_looks_like_degrees_is_warned(scaled, psi, warned):
    a = scaled.agents[1]
    sc = dataclasses.replace(scaled, agents=(scaled.agents[0], dataclasses.replace(
        a, eta0=(a.eta0[0], a.eta0[1], psi)), *scaled.agents[2:]))
    w = [x for x in run_check(sc).warnings if x.condition == "scenario.heading"]
    assert bool(w) == warned
    if warned:
        assert "agents[1].eta0[2]" in w[0].message and f"{np.radians(psi):.6g}" in w[0].message
