"""Processor-in-the-loop (formlearn_sym.deploy.pil): the firmware step on QEMU's Cortex-M4F
(mps2-an386) and Cortex-M7 (mps2-an500) against the host builds.

The runs need Debian's gcc-arm-none-eabi, libnewlib-arm-none-eabi and qemu-system-arm
(.ci/run installs them) and skip without them; the checks of settings, files and the host
harness need gcc only.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from formlearn_sym.cli import main
from formlearn_sym.deploy import pil_build
from formlearn_sym.deploy.pil import MATH_FREE, PilSettings, compare_outputs, run_pil
from formlearn_sym.deploy.pil_build import (PIL_TARGETS, PilError, build_host, render_harness,
                                            run_host)
from formlearn_sym.deploy.pil_trace import (FILE_IN, FILE_OUT, Trace, read_outputs,
                                            step_signature, write_inputs)
from formlearn_sym.export.codegen import generate, read_manifest

REPO = Path(__file__).resolve().parents[1]
TOOLS = {name: pil_build.tools_missing(t) for name, t in PIL_TARGETS.items()}
needs = {name: pytest.mark.skipif(bool(m), reason=f"{name} needs {', '.join(m)} (apt-get "
                                  f"install {' '.join(pil_build.APT_PACKAGES)})")
         for name, m in TOOLS.items()}
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc needed")
#: The issue's budgets for the single-precision step on the M4F (measured 21,970 / 9,015).
BUDGET = {"learning": 25_000, "experience": 10_000}


@pytest.fixture(scope="module")
def gen(tmp_path_factory, scaled):
    out = tmp_path_factory.mktemp("generated")
    generate(scaled, out, weights=REPO / "generated" / "weights.npz", source={"preset": "scaled"})
    return out


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """One work folder for the module: objects of unchanged sources are reused."""
    return tmp_path_factory.mktemp("pil")


@needs["qemu-m4"]
@pytest.mark.parametrize("mode", ["learning", "experience"])
def test_m4_single_matches_the_host_within_budget(gen, work, mode):
    res = run_pil(gen, PilSettings(mode=mode, steps=60), work)
    assert res.bounds_ok
    for name in MATH_FREE:
        assert res.vs_host[name].bitwise, name
    # τ and Ŵ through newlib's exp/sin/cos: the C tests' float tolerance, normwise per step
    assert res.vs_host["tau"].max_rel <= 1e-5
    # against the double build: the precision's own error, here ~2e-4 of |τ| after 60 steps
    assert 0 < res.vs_double["tau"].max_rel < 1e-3
    assert res.instructions["per_tick"] == 40.0  # 25 MHz SysTick, 1 instruction = 1 ns
    assert 0 < res.instructions["mean"] <= BUDGET[mode]
    assert res.instructions["min"] <= res.instructions["mean"] <= res.instructions["max"]
    assert res.image["text"] > 10_000 and res.image["bss"] > 0


@needs["qemu-m7"]
def test_m7_double_precision(gen, work):
    """The M7's double-precision FPU: the double step in hardware, the math-free outputs
    bit for bit; far fewer instructions than the M4F's software double (~545,000)."""
    res = run_pil(gen, PilSettings(target="qemu-m7", precision="double", steps=40), work)
    assert res.bounds_ok and res.machine == "mps2-an500"
    assert res.vs_host["tau"].max_rel <= 1e-12
    assert res.vs_double["msg"].bitwise
    assert res.instructions["mean"] < 30_000


@needs["qemu-m4"]
def test_cli_json(gen, work, capsys):
    (work / "single" / FILE_OUT).unlink(missing_ok=True)
    rc = main(["pil", "--generated", str(gen), "--steps", "20", "--mode", "experience",
               "--agent", "5", "--json", "--work", str(work)])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["bounds_ok"]
    assert out["step"] == "fl32_step_experience_5" and out["machine"] == "mps2-an386"
    assert set(out["vs_host"]) == {"tau", "chi_hat_next", "A_hat_next", "msg", "z1"}
    assert out["instructions_per_step"]["mean"] <= BUDGET["experience"]
    assert (work / "single" / FILE_OUT).is_file()  # --work keeps the files


def test_compare_is_not_vacuous():
    a = {"x": np.array([[1.0, 2.0], [3.0, 4.0]])}
    b = {"x": np.array([[1.0, 2.0], [3.0, 4.0 + 2e-16 * 4]])}
    c = compare_outputs(a, b)["x"]
    assert not c.bitwise and c.steps_equal == 1 and c.max_abs > 0
    assert compare_outputs(a, a)["x"].bitwise
    z = compare_outputs({"x": np.array([[0.0]])}, {"x": np.array([[-0.0]])})["x"]
    assert not z.bitwise  # bit for bit means the sign of zero too


@pytest.mark.parametrize("args, field", [
    (["--steps", "0"], "steps"), (["--steps", "200000"], "steps"), (["--h", "0"], "h"),
    (["--agent", "9"], "agent"), (["--timeout", "-1"], "timeout_s"),
])
def test_bad_settings_exit_2(gen, args, field, capsys):
    assert main(["pil", "--generated", str(gen), *args]) == 2
    assert field in capsys.readouterr().err


def test_unusable_generated_folder_exits_2(tmp_path, scaled, capsys):
    assert main(["pil", "--generated", str(tmp_path / "nothing")]) == 2
    assert "manifest.json" in capsys.readouterr().err
    no_w = tmp_path / "no_weights"
    generate(scaled, no_w, source={"preset": "scaled"})
    assert main(["pil", "--generated", str(no_w), "--mode", "experience"]) == 2
    assert "weights" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "manifest.json").write_text("{not json")
    assert main(["pil", "--generated", str(bad)]) == 2
    assert "unreadable" in capsys.readouterr().err


def test_missing_tools_are_named(gen, monkeypatch):
    monkeypatch.setattr(pil_build.shutil, "which", lambda name: None)
    with pytest.raises(PilError, match="qemu-system-arm"):
        run_pil(gen, PilSettings(steps=5))


@needs_gcc
def test_host_harness_checks_its_input(gen, tmp_path):
    """The harness replays a trace and refuses a short input file (exit status 3)."""
    sig = step_signature("fl_step_experience_1",
                         read_manifest(gen)["functions"]["fl_step_experience_1"])
    harness = render_harness(sig.template_context(), "formlearn_fw.h", tmp_path / "h.c")
    exe = build_host(gen, "fl_firmware", harness, tmp_path)
    rng = np.random.default_rng(0)
    steps = [{"h": np.array([0.01]), "nbr_msgs": rng.normal(size=96), "nbr_weights": np.array([1.0, 0.0]),
              "eta": rng.normal(size=3), "nu": rng.normal(size=3) * 0.1} for _ in range(3)]
    trace = Trace(1, "experience", 0.01, {"chi_hat": rng.normal(size=6), "A_hat": rng.normal(size=36)},
                  steps)
    write_inputs(tmp_path / FILE_IN, trace, sig, np.float64)
    run_host(exe, tmp_path)
    out = read_outputs(tmp_path / FILE_OUT, sig, 3, np.float64)
    assert out["tau"].shape == (3, 3) and np.all(np.isfinite(out["tau"]))
    data = (tmp_path / FILE_IN).read_bytes()
    (tmp_path / FILE_IN).write_bytes(data[:-8])
    with pytest.raises(PilError, match="short"):
        run_host(exe, tmp_path)
    with pytest.raises(ValueError, match="expected 4 steps"):
        read_outputs(tmp_path / FILE_OUT, sig, 4, np.float64)


def test_manifest_names_cannot_reach_the_c():
    entry = {"inputs": [{"name": "h", "shape": [1, 1]}],
             "outputs": [{"name": "tau[0]; } int evil(void) {", "shape": [3, 1]}]}
    with pytest.raises(ValueError, match="C identifier"):
        step_signature("fl_step_learning_1", entry)
    with pytest.raises(ValueError, match="shapes"):
        step_signature("fl_step_learning_1", {"inputs": [{"name": "h"}], "outputs": []})
