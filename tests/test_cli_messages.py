"""What the command line says (issue 27): ``--version`` and ``--help`` answer without NumPy or
CasADi, every subcommand prefixes its errors the same way, a misspelt table is named."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from timing import HANG_S

from formlearn_sym.cli.main import COMMANDS, build_parser, main

ROOT = Path(__file__).resolve().parents[1]

TWO_IN_LINE = '''preset = "scaled"
name = "two_in_line"
[grpah]
edges = [[0, 1], [1, 2]]
[[agents]]
id = 1
eta0 = [1.0, 19.0, 0.0]
offset = [0.0, 0.0, 0.0]
[[agents]]
id = 2
eta0 = [-2.0, 21.0, 0.0]
offset = [0.0, 3.0, 0.0]
'''


@pytest.mark.parametrize("argv", [["--version"], ["--help"]])
def test_version_and_help_import_neither_numpy_nor_casadi(argv):
    # the modules decide the time (1.5-4 s with NumPy and CasADi, 0.1 s without), so the
    # test asserts the modules, not a time
    code = ("import sys\nfrom formlearn_sym.cli import main\ntry:\n    main(%r)\nexcept SystemExit:\n"
            "    pass\nprint('MODULES', sorted({m.split('.')[0] for m in sys.modules} & "
            "{'numpy', 'casadi', 'scipy', 'matplotlib'}))" % argv)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=HANG_S)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "MODULES []"
    assert ("formlearn_sym 0" if argv == ["--version"] else "usage: formlearn") in r.stdout


def test_top_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert all(name in text for name in COMMANDS)


def test_a_subcommand_parser_is_the_full_one(capsys):
    # main builds only the subcommand it runs: its options are those of the full parser
    full = build_parser()
    sub = next(a for a in full._actions if a.__class__.__name__ == "_SubParsersAction")
    for name in COMMANDS:
        only = build_parser(name)
        osub = next(a for a in only._actions if a.__class__.__name__ == "_SubParsersAction")
        opts = lambda p: sorted(o for a in p._actions for o in a.option_strings)  # noqa: E731
        assert opts(osub.choices[name]) == opts(sub.choices[name]), name


@pytest.mark.parametrize("argv, cmd", [
    (["run", "--scenario", "{tmp}/missing.toml"], "run"),
    (["run", "--duration", "-1"], "run"),
    (["check", "--scenario", "{tmp}/missing.toml"], "check"),
    (["sweep", "{tmp}/missing.toml"], "sweep"),
    (["codegen", "--scenario", "{tmp}/missing.toml", "--out", "{tmp}/c"], "codegen"),
    (["run", "--scenario", "{tmp}/s.toml", "--out", "{tmp}/o"], "run"),
    (["check", "--scenario", "{tmp}/s.toml"], "check"),
])
def test_every_subcommand_prefixes_its_errors_alike(argv, cmd, tmp_path, capsys):
    (tmp_path / "s.toml").write_text('preset = "scaled"\n[gains]\nGamma = -1.0\n')
    rc = main([a.replace("{tmp}", str(tmp_path)) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines and all(ln.startswith(f"formlearn {cmd}: error: ") for ln in lines), err


@pytest.mark.parametrize("cmd", ["run", "check"])
def test_a_misspelt_table_is_named_not_what_the_preset_implies(cmd, tmp_path, capsys):
    # [grpah] let the preset's 5-agent edges stand beside a 2-agent [[agents]]: the error
    # was about edge 1->3; it names the misspelling now
    p = tmp_path / "two.toml"
    p.write_text(TWO_IN_LINE)
    rc = main([cmd, "--scenario", str(p), *(["--out", str(tmp_path / "o")] if cmd == "run" else [])])
    err = capsys.readouterr().err
    assert rc == 2
    assert "grpah: unknown key; did you mean 'graph'?" in err and "1->3" not in err
    assert not (tmp_path / "o").exists()  # refused before anything was written


def test_check_json_error_for_a_misspelt_table(tmp_path, capsys):
    p = tmp_path / "two.toml"
    p.write_text(TWO_IN_LINE)
    assert main(["check", "--scenario", str(p), "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert err["path"] == "grpah" and "did you mean 'graph'" in err["rule"]


ACOUSTIC_FROM_ZERO = '''preset = "scaled"
name = "acoustic"
[comms]
periods = 1.0
delay = 0.5
hold = "propagate"
format = "int16"
[comms.loss]
model = "bernoulli"
p = 0.1
'''


def test_a_divergence_from_zero_estimates_over_a_link_says_what_helps(tmp_path, capsys):
    # the README's acoustic block without leader.estimates0 leaves its envelope at 1.5 s:
    # the message names the agent and state, and the converged start, not the integrator
    p = tmp_path / "acoustic.toml"
    p.write_text(ACOUSTIC_FROM_ZERO)
    out = tmp_path / "run"
    assert main(["run", "--scenario", str(p), "--out", str(out), "--no-progress"]) == 3
    err = capsys.readouterr().err
    # the first line past the compile notices of a cold cache
    first = next(ln for ln in err.splitlines() if ": note: " not in ln)
    assert first.startswith("formlearn run: DIVERGED: acoustic: the learning phase")
    assert "in agent " in first and ", state nu[" in first
    assert 'set leader.estimates0 = "converged"' in first and "sampled links" in first
    assert "DP5" not in first and "min_step" not in first and "CV_" not in first
    # the diverged run has its report, with the check of the scenario in it
    html = (out / "report.html").read_text()
    assert 'id="verdicts"' in html and "comms.zero_estimates" in html
    assert json.loads((out / "summary.json").read_text())["status"] == "diverged"
