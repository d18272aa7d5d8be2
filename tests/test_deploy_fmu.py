"""FMI co-simulation units of the firmware and the plants (``formlearn codegen ... --fmu``).

The units are built once through the CLI (FMI 2.0 and 3.0). What is checked:

* fmpy's validator finds no problem in any of the 20 units;
* replayed with the plant states of a SIL run, every agent unit's outputs (τ, z1 and the
  broadcast message) equal :func:`run_sil`'s bit for bit, in both modes (latched and
  direct feedthrough), learning and experience, from the scenario's start and on the orbit;
* the 5 + 5 units in closed loop follow :func:`run_sil`: the agents are the same, the plant
  integrator is not (RK4 substeps of 1 ms against CVODES at rtol 1e-10), so the difference
  is the integrators' (measured 1.2e-9 m over 1 s on the orbit);
* bad calls and bad resources fail with an FMI error, not a crash; the FMU state rolls back.
"""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy", reason="fmpy (the deploy extra) is not installed")

from formlearn_sym.cli.main import main  # noqa: E402
from formlearn_sym.export.build import build_shared  # noqa: E402
from formlearn_sym.learning.knowledge import load_knowledge  # noqa: E402
from formlearn_sym.export.sil import FirmwareLibrary, on_orbit_initial, run_sil  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
WEIGHTS = REPO / "generated" / "weights.npz"
H = 0.01

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")


@pytest.fixture(scope="module")
def gen(tmp_path_factory):
    """A generation with the committed weights and its FMI 2.0 units, through the CLI."""
    out = tmp_path_factory.mktemp("gen") / "g"
    rc = main(["codegen", "--preset", "scaled", "--weights", str(WEIGHTS), "--out", str(out), "--fmu"])
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def gen3(gen):
    """The same generation with its FMI 3.0 units too (``--fmu 3`` into the same folder; the
    FMI 3.0 tests are ``slow``: building ten more units costs several seconds)."""
    rc = main(["codegen", "--preset", "scaled", "--weights", str(WEIGHTS), "--out", str(gen),
               "--fmu", "3"])
    assert rc == 0
    return gen


@pytest.fixture(scope="module")
def lib(gen):
    return FirmwareLibrary(build_shared(gen, ["fl_firmware"]), "double")


@pytest.fixture(scope="module")
def W_bar(scaled):
    return load_knowledge(WEIGHTS, scaled)


def _folder(gen, version):
    return gen / "fmu" if version == "2" else gen / "fmu" / "fmi3"


@pytest.mark.parametrize("version", ["2", pytest.param("3", marks=pytest.mark.slow)])
def test_units_exist_and_validate(request, gen, version):
    from fmpy.validation import validate_fmu

    if version == "3":
        request.getfixturevalue("gen3")
    names = sorted(p.name for p in _folder(gen, version).glob("*.fmu"))
    assert names == [f"{k}_{i}.fmu" for k in ("agent", "plant") for i in range(1, 6)]
    for p in _folder(gen, version).glob("*.fmu"):
        assert validate_fmu(str(p)) == [], p
    platform = "linux64" if version == "2" else "x86_64-linux"
    with zipfile.ZipFile(_folder(gen, version) / "agent_3.fmu") as zf:
        assert sorted(zf.namelist()) == [f"binaries/{platform}/agent_3.so", "modelDescription.xml",
                                         "resources/W0.bin"]
        # W0.bin is the agent's knowledge, 512 x 3 little-endian doubles, column-major
        W0 = np.frombuffer(zf.read("resources/W0.bin"), "<f8").reshape((512, 3), order="F")
    np.testing.assert_array_equal(W0, load_knowledge(WEIGHTS, _scaled())[2])


def _scaled():
    from formlearn_sym.scenario import load_preset

    return load_preset("scaled")


def _cases(scaled, W_bar):
    zero_w = {a.id: {"W": np.zeros((scaled.lattice.size, 3))} for a in scaled.agents}
    return {"start": ("learning", zero_w),  # the scenario's own start, W_hat = 0
            "orbit": ("learning", on_orbit_initial(scaled, W_bar)),
            "experience": ("experience", on_orbit_initial(scaled))}


@pytest.mark.parametrize("version,case", [("2", "start"), ("2", "orbit"), ("2", "experience"),
                                          pytest.param("3", "orbit", marks=pytest.mark.slow)])
@pytest.mark.parametrize("mode", ["latched", "feedthrough"])
def test_replay_equals_sil_bit_for_bit(request, gen, lib, scaled, W_bar, version, case, mode):
    from formlearn_sym.deploy.cosim import replay

    if version == "3":
        request.getfixturevalue("gen3")

    firmware, init = _cases(scaled, W_bar)[case]
    sil = run_sil(scaled, lib, H, 0.5, firmware, initial=init)
    r = replay(_folder(gen, version), scaled, sil, mode, firmware, init)
    for key in ("tau", "z1", "messages"):
        np.testing.assert_array_equal(getattr(r, key), getattr(sil, key), err_msg=key)


@pytest.mark.parametrize("version", ["2", pytest.param("3", marks=pytest.mark.slow)])
def test_five_plus_five_units_follow_run_sil(request, gen, lib, scaled, W_bar, version):
    """The closed loop of 5 agent and 5 plant units against the SIL, both modes."""
    from formlearn_sym.deploy.cosim import cosimulate

    if version == "3":
        request.getfixturevalue("gen3")

    init = on_orbit_initial(scaled, W_bar)
    sil = run_sil(scaled, lib, H, 1.0, "learning", initial=init)
    runs = {m: cosimulate(_folder(gen, version), scaled, H, 1.0, m, "learning", init)
            for m in ("latched", "feedthrough")}
    # the two modes are the same sample loop for their masters: equal bit for bit
    for key in ("eta", "nu", "tau", "z1", "messages"):
        np.testing.assert_array_equal(getattr(runs["latched"], key), getattr(runs["feedthrough"], key))
    c = runs["latched"]
    # the plants' RK4 (1 ms substeps) against CVODES (rtol 1e-10): measured 1.2e-9 m in eta,
    # 1.4e-7 N in tau over 1 s; 100x margin
    assert np.abs(c.eta - sil.eta).max() < 1e-7
    assert np.abs(c.tau - sil.tau).max() < 1e-5
    assert np.abs(c.eta - sil.eta).max() > 0  # a different integrator: not the same numbers
    assert c.info["agent_step_us"] > 0


def _unit(gen, name="agent_2", resources=None):
    from formlearn_sym.deploy.cosim import FmuUnit

    return FmuUnit(gen / "fmu" / f"{name}.fmu", name, resources)


def test_bad_calls_are_fmi_errors(gen):
    from fmpy.fmi1 import FMICallException

    u = _unit(gen)
    try:
        with pytest.raises(FMICallException):
            u.get("tau")  # values are readable from initialization mode on
        u.setup()
        with pytest.raises(FMICallException):
            u.set("tau", [1.0, 2.0, 3.0])  # an output
        u.set("h", 0.01)  # a parameter, still allowed in initialization mode
        u.fmu.exitInitializationMode()
        with pytest.raises(FMICallException):
            u.set("h", 0.02)  # fixed after initialization
        with pytest.raises(FMICallException):
            u.fmu.doStep(0.0, 0.02)  # not one sample period
        with pytest.raises(FMICallException):
            u.get("tau")  # the instance is in the error state now
    finally:
        u.close()


@pytest.mark.parametrize("data", [b"", b"\0" * 100, np.zeros(1537).tobytes(),
                                  np.full(1536, np.nan).tobytes()],
                         ids=["empty", "short", "long", "not-finite"])
def test_bad_resource_refused_at_instantiation(gen, data):
    with pytest.raises(Exception, match="Failed to instantiate"):
        _unit(gen, resources={"W0.bin": data})


def test_bad_parameter_refused_at_exit_initialization(gen):
    from fmpy.fmi1 import FMICallException

    u = _unit(gen, "plant_1")
    try:
        u.setup()
        u.set("substeps", 0)
        with pytest.raises(FMICallException):
            u.fmu.exitInitializationMode()
    finally:
        u.close()


def test_fmu_state_rolls_back(gen):
    """Get the state, step, set it back, step again: the same outputs, also through
    serialize / deserialize."""
    from formlearn_sym.deploy.reference import LeaderReference

    u = _unit(gen)
    try:
        u.setup()
        u.fmu.exitInitializationMode()
        m0 = LeaderReference(_scaled(), H).message()
        u.set("nbr_msgs", np.stack([m0, m0], axis=1))  # something to observe: the observer moves
        u.set("eta", [3.0, 17.0, 0.1])
        u.set("nu", [1.0, 0.2, 0.0])
        s0 = u.fmu.getFMUstate()
        u.fmu.doStep(0.0, H)
        first = u.get("tau").copy(), u.get("msg").copy()
        blob = u.fmu.serializeFMUstate(s0)
        u.fmu.doStep(H, H)
        assert not np.array_equal(u.get("msg"), first[1])
        u.fmu.setFMUstate(u.fmu.deSerializeFMUstate(blob))
        u.fmu.doStep(0.0, H)
        np.testing.assert_array_equal(u.get("tau"), first[0])
        np.testing.assert_array_equal(u.get("msg"), first[1])
        u.fmu.freeFMUstate(s0)
    finally:
        u.close()


def test_cli_refuses_without_fmpy_headers(tmp_path, monkeypatch, capsys):
    """No fmpy: one line, exit 2, nothing generated."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "fmpy" else real(n, *a))
    out = tmp_path / "g"
    assert main(["codegen", "--out", str(out), "--fmu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "deploy" in err[0] and "fmpy" in err[0]
    assert not out.exists()


def test_build_refuses_a_folder_without_manifest(tmp_path):
    from formlearn_sym.deploy.fmu import FmuError, build_fmus

    with pytest.raises(FmuError, match="not a generation"):
        build_fmus(tmp_path)
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_rendering_is_deterministic(scaled):
    import json

    from formlearn_sym.deploy.fmi_model import agent_model, plant_model
    from formlearn_sym.deploy.fmu_render import render_model_description, render_wrapper

    manifest = json.loads((REPO / "generated" / "manifest.json").read_text())
    m = agent_model(scaled, 4, manifest)
    for v in ("2", "3"):
        assert render_wrapper(m, m.token(b"x"), v) == render_wrapper(agent_model(scaled, 4, manifest),
                                                                     m.token(b"x"), v)
    assert m.token(b"x") != m.token(b"y")  # another firmware source, another GUID
    names = [v for b in m.blocks for v in b.element_names()]
    assert len(names) == len(set(names)) == 203 and "nbr_msgs[48,2]" in names
    p = plant_model(scaled, 1)
    assert [b.name for b in p.blocks] == ["eta0", "nu0", "substeps", "tau", "eta", "nu"]
    assert 'dependencies=""' in render_model_description(p, p.token(), "2")
