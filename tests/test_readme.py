"""The README's code blocks work as written.

Every fenced block tagged ``toml`` must load as a scenario, every ``python`` block must
run, and every command of a ``bash`` block must be one the CLI accepts (its options parsed
by the real parser; cheap commands are also run). Synopses with ``[...]`` placeholders are
kept in untagged blocks, which are not executed.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from timing import HANG_S

from formlearn_sym.cli.main import build_parser

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()
BLOCKS = re.findall(r"^```(\w*)\n(.*?)^```", README, flags=re.S | re.M)


def _blocks(lang: str) -> list[str]:
    return [body for tag, body in BLOCKS if tag == lang]


def _commands() -> list[str]:
    cmds = []
    for body in _blocks("bash"):
        for line in body.splitlines():
            line = line.split(" #", 1)[0].strip()
            if line and not line.startswith("#"):
                cmds += [c.strip() for c in line.split("&&")]
    return cmds


def _make_targets() -> set[str]:
    text = (REPO / "codegen" / "Makefile").read_text()
    return {t for line in text.splitlines() if line.startswith(".PHONY:")
            for t in line.split(":", 1)[1].split()}


def test_readme_has_runnable_blocks():
    assert _blocks("bash") and _blocks("toml") and _blocks("python")


@pytest.mark.parametrize("body", _blocks("toml"), ids=lambda b: b.splitlines()[0][:30])
def test_toml_block_loads(tmp_path, body):
    from formlearn_sym.scenario import load_scenario

    path = tmp_path / "readme.toml"
    path.write_text(body)
    sc = load_scenario(path)
    assert sc.n_agents >= 1


@pytest.mark.parametrize("cmd", _commands())
def test_bash_command_is_valid(cmd):
    argv = shlex.split(cmd)
    if argv[0] == "formlearn":
        args = build_parser().parse_args(argv[1:])  # SystemExit on an unknown option
        assert callable(args.func)
    elif argv[:3] == ["python", "-m", "pytest"]:
        assert argv[3:] in ([ "-q"], ["-q", "-m", "slow"])
    elif argv[:2] == ["python", "-m"]:
        import importlib.util

        assert importlib.util.find_spec(argv[2]) is not None, f"README runs {argv[2]}, not a module"
    elif argv[:3] == ["make", "-C", "codegen"]:
        targets = [a for a in argv[3:] if "=" not in a]
        assert set(targets) <= _make_targets(), f"no such make target: {targets}"
    elif argv[0] in ("cmake", "ctest"):
        assert "codegen" in cmd or "--test-dir" in argv or "--build" in argv, cmd
    elif argv[0] == "python":
        script = REPO / argv[1]
        assert script.is_file(), f"README names {argv[1]}, which does not exist"
    elif argv[:2] == ["pip", "install"]:
        extra = re.search(r"\[(\w+)\]", cmd)
        text = (REPO / "pyproject.toml").read_text()
        assert extra is None or f"\n{extra.group(1)} = [" in text
    else:
        pytest.fail(f"unexpected command in a README bash block: {cmd}")


# what the README says these commands do (the paper preset fails its lower-layer check)
EXPECTED_EXIT = {"formlearn check --preset paper": 1}


@pytest.mark.parametrize("cmd", [c for c in _commands()
                                 if re.match(r"formlearn (check|presets|cache info|--version)", c)])
def test_cheap_commands_run(cmd):
    argv = shlex.split(cmd)
    r = subprocess.run([sys.executable, "-m", "formlearn_sym.cli", *argv[1:]], cwd=REPO,
                       capture_output=True, text=True, timeout=HANG_S)
    assert r.returncode == EXPECTED_EXIT.get(cmd, 0), r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("body", _blocks("python"), ids=lambda b: b.splitlines()[0][:30])
def test_python_block_runs(body):
    exec(compile(body, "README.md", "exec"), {"__name__": "readme"})


# ----------------------------------------------------------------------------- the TOML blocks run

def test_the_at_sea_block_is_the_example_file():
    # the README shows examples/at_sea_acoustic.toml itself (its header comment aside)
    text = (REPO / "examples" / "at_sea_acoustic.toml").read_text()
    body = "".join(line + "\n" for line in text.splitlines() if not line.startswith("#"))
    assert body.strip() in [b.strip() for b in _blocks("toml")]


@pytest.mark.parametrize("body", _blocks("toml"), ids=lambda b: b.splitlines()[1][:30])
def test_toml_block_starts_from_what_its_links_need(tmp_path, body):
    # the cheap half of "runs as written": a block with sampled links starts its observers
    # at the leader (from zero the run leaves its envelope in 2 s), and the check holds
    from formlearn_sym.check import run_check
    from formlearn_sym.scenario import load_scenario

    path = tmp_path / "readme.toml"
    path.write_text(body)
    sc = load_scenario(path)
    rep = run_check(sc.with_updates({"phases.learning_s": 130.0}), boundaries=False)
    assert not [w for w in rep.warnings if w.condition == "comms.zero_estimates"]
    assert rep.ok, [f.message for f in rep.failures]


@pytest.mark.slow  # every block for its full phases: ~3 min
@pytest.mark.parametrize("body", _blocks("toml"), ids=lambda b: b.splitlines()[1][:30])
def test_toml_block_runs_as_written(tmp_path, body):
    from formlearn_sym.cli.main import main

    path = tmp_path / "readme.toml"
    path.write_text(body)
    rc = main(["run", "--scenario", str(path), "--out", str(tmp_path / "run"), "--no-figures",
               "--no-progress"])
    assert rc == 0
