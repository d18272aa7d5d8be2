"""Embedded C export (issue 4): generated code equals CasADi; firmware equals the network.

Tolerances:
* generated C vs its CasADi original: 1e-12 normwise relative (issue 4). gcc -O2
  without -ffast-math keeps CasADi's operation order (no FMA contraction in ISO C mode
  on x86-64), so the measured error is 0; 1e-12 leaves room for another libm.
* MX compositions vs the core SX Functions (same math, other summation order): 1e-12.
* firmware step vs the continuous network at the same state: τ, messages to 1e-12
  (identical expressions); (x_next − x)/h vs ẋ at h = 1e-7 to 1e-6 relative (the
  one-step error is O(h) ≈ 1e-7 · |ẍ|/|ẋ|, plus rounding ε|x|/h ≈ 1e-8).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from formlearn_sym.errors import KnowledgeError
from formlearn_sym.export import codegen as cg
from formlearn_sym.export.build import (
    ALLOCATORS,
    allocation_symbols,
    build_shared,
    compile_objects,
    undefined_symbols,
)
from formlearn_sym.export.firmware import (
    controller_block_function,
    experience_controller_function,
    firmware_step_function,
    make_kernels,
    n_slots,
)
from formlearn_sym.export.freshness import stale_files
from formlearn_sym.learning.knowledge import load_knowledge, save_knowledge
from formlearn_sym.export.sil import leader_message_np
from formlearn_sym.export.verify import compare
from formlearn_sym.lower.controller import controller_function
from formlearn_sym.network.assembly import build_network
from formlearn_sym.upper.graph import Digraph

REPO = Path(__file__).resolve().parents[1]
COMMITTED = REPO / "generated"
WEIGHTS = COMMITTED / "weights.npz"
TOL_C = 1e-12  # see module docstring
needs_cc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")


@pytest.fixture(scope="module")
def W_bar(scaled):
    return load_knowledge(WEIGHTS, scaled)


@pytest.fixture(scope="module")
def gen(tmp_path_factory, scaled):
    out = tmp_path_factory.mktemp("generated")
    manifest = cg.generate(scaled, out, weights=WEIGHTS, source={"preset": "scaled"})
    return out, manifest


@pytest.fixture(scope="module")
def units(scaled, W_bar):
    return cg.unit_functions(scaled, W_bar)


@pytest.fixture(scope="module")
def host_lib(gen):
    out, _ = gen
    return build_shared(out, ["fl_blocks", "fl_firmware"])


# ----------------------------------------------------------------------------- equality

@needs_cc
def test_every_generated_function_equals_casadi(units, host_lib):
    """Compiled by gcc, loaded back with casadi.external, 100 random points each."""
    funcs = units["fl_blocks"] + units["fl_firmware"]
    assert len(funcs) == 26
    worst = {}
    for k, f in enumerate(funcs):
        ext = ca.external(f.name(), str(host_lib))
        res = compare(f, ext, points=100, seed=k)
        assert res.points >= 100
        worst[f.name()] = res.worst
    bad = {n: e for n, e in worst.items() if not e <= TOL_C}
    assert not bad, bad


def test_composed_controller_equals_core_sx(scaled, W_bar):
    """The MX controller (16) and the (27) blocks equal the core's SX controller_function."""
    kern = make_kernels(scaled)
    block = controller_block_function(scaled, kern)
    core = controller_function(scaled.lattice)
    assert compare(core, block, points=100, seed=1).worst <= TOL_C
    for k, a in enumerate(scaled.agents):
        exp = experience_controller_function(scaled, a.id, W_bar[k], kern)
        ref = controller_function(scaled.lattice, constants={
            "W": W_bar[k], "M": a.hydro.mass_matrix(), "K1": np.asarray(scaled.gains.K1),
            "K2": np.asarray(scaled.gains.K2), "offset": np.asarray(a.offset)})
        # (27) has no S output; compare the shared outputs
        ins = ref.mx_in()
        sub = ca.Function("ref", ins, ref.call(ins)[:6], ref.name_in(), ref.name_out()[:6])
        assert compare(sub, exp, points=100, seed=2 + k).worst <= TOL_C


@pytest.mark.parametrize("mode", ["learning", "experience"])
def test_firmware_step_matches_network(scaled, W_bar, mode):
    """At a random network state, each agent's step gives the network's τ, and its state
    update over a tiny h is the network's derivative (the discretization is consistent)."""
    rng = np.random.default_rng(7)
    net = build_network(scaled, mode)
    lay = net.layout
    x = net.initial_state()
    x[lay.n_weights:] += rng.normal(0, 0.5, lay.size - lay.n_weights)
    if mode == "learning":
        x[: lay.n_weights] = rng.normal(0, 1, lay.n_weights)
    p = net.params(W_bar)
    xdot = np.asarray(net.rhs(x, p)).ravel()
    tau_net = np.asarray(net.outputs(x, p)[0])
    A0 = np.asarray(scaled.leader.A0)
    graph = Digraph(scaled.n_agents, scaled.edges)
    K = n_slots(scaled)
    msgs = {0: leader_message_np(A0, x[lay.leader])}
    for a in scaled.agents:
        msgs[a.id] = np.concatenate([x[lay.field(a.id, "chi_hat")], x[lay.field(a.id, "A_hat")],
                                     xdot[lay.field(a.id, "chi_hat")]])
    kern = make_kernels(scaled)
    for k, a in enumerate(scaled.agents):
        f = firmware_step_function(scaled, a.id, mode, W_bar=W_bar[k], kernels=kern)
        nb = graph.neighbours(a.id)
        slots = np.zeros((48, K))
        wts = np.zeros(K)
        for s, (j, w) in enumerate(nb):
            slots[:, s], wts[s] = msgs[j], w
        state = {"chi_hat_next": x[lay.field(a.id, "chi_hat")], "A_hat_next": x[lay.field(a.id, "A_hat")]}
        rates = {"chi_hat_next": xdot[lay.field(a.id, "chi_hat")],
                 "A_hat_next": xdot[lay.field(a.id, "A_hat")]}
        if mode == "learning":
            state["W_next"], rates["W_next"] = x[lay.weights(a.id)], xdot[lay.weights(a.id)]

        def step(h):
            args = [h, slots, wts, x[lay.field(a.id, "eta")], x[lay.field(a.id, "nu")],
                    x[lay.field(a.id, "chi_hat")],
                    x[lay.field(a.id, "A_hat")].reshape(6, 6, order="F")]
            if mode == "learning":
                args.append(x[lay.weights(a.id)].reshape(-1, 3, order="F"))
            return {n: np.asarray(v).ravel(order="F") for n, v in zip(f.name_out(), f(*args))}

        out = step(1e-2)
        tau = out["tau"]
        np.testing.assert_allclose(tau, tau_net[:, k], rtol=TOL_C, atol=TOL_C * np.abs(tau_net).max())
        # the broadcast describes t_k + h: own χ̂, Â there, and χ̂̇ there (O(h) from t_k)
        assert np.array_equal(out["msg"][:6], out["chi_hat_next"])
        assert np.array_equal(out["msg"][6:42], out["A_hat_next"])
        # consistency: Richardson extrapolation of the one-step rate, 2 D(h/2) - D(h), is
        # the network's derivative to O(h^2) (h = 1e-4: ~1e-8 relative) plus rounding
        # 3 eps |x| / h (~1e-10 relative); tolerance 1e-6
        h = 1e-4
        o1, o2 = step(h), step(h / 2)
        for name, x0 in state.items():
            rich = 2 * (o2[name] - x0) / (h / 2) - (o1[name] - x0) / h
            scale = np.abs(rates[name]).max()
            np.testing.assert_allclose(rich, rates[name], rtol=0, atol=1e-6 * scale, err_msg=name)
        # its χ̂̇ block is that of t_k + h: first-order close to the network's at t_k
        chi_dot = rates["chi_hat_next"]
        e1 = np.abs(o1["msg"][42:] - chi_dot).max()
        e2 = np.abs(o2["msg"][42:] - chi_dot).max()
        assert 0.45 < e2 / e1 < 0.55, (e1, e2)


def test_unused_slot_content_is_ignored(scaled, W_bar):
    """A slot with weight 0 contributes exactly nothing, whatever finite data it holds."""
    f = firmware_step_function(scaled, 2, "learning")
    rng = np.random.default_rng(3)
    args = [0.01, np.zeros((48, 2)), np.array([1.0, 0.0]), rng.normal(size=3), rng.normal(size=3),
            rng.normal(size=6), rng.normal(size=(6, 6)), rng.normal(size=(512, 3))]
    args[1][:, 0] = rng.normal(size=48)
    clean = f(*args)
    args[1][:, 1] = rng.normal(0, 1e3, size=48)
    dirty = f(*args)
    for a, b in zip(clean, dirty):
        assert np.array_equal(np.asarray(a), np.asarray(b))


# ----------------------------------------------------------------------------- C properties

@needs_cc
def test_no_dynamic_allocation_no_static_state(gen, tmp_path):
    """nm shows no allocator; the objects have no writable data (work is caller-provided)."""
    out, _ = gen
    # -O0 compiles in a fraction of the time; an allocator call would be in the source at
    # any level (gcc does not introduce malloc), and writable data does not depend on it
    objs = compile_objects([out / f"{u}.c" for u in ("fl_blocks", "fl_firmware", "fl_firmware_f32")],
                           tmp_path, ["-O0"])
    for obj in objs:
        assert allocation_symbols(obj) == set(), obj.name
        size = subprocess.run(["size", str(obj)], capture_output=True, text=True, check=True)
        text, data, bss = (int(v) for v in size.stdout.splitlines()[1].split()[:3])
        assert data == 0 and bss == 0, f"{obj.name}: data {data}, bss {bss}"
    # the single-precision unit calls only float libm
    imports = undefined_symbols(objs[2])
    assert {"expf", "sinf", "cosf"} <= imports
    assert not imports & {"exp", "sin", "cos", "expm1"}, imports
    assert not imports & ALLOCATORS


def test_single_precision_transform():
    src = ('/* 2.5 */ a=2.5e-01*x; b=exp(a)+casadi_expm1(c)+expm1 (d); s="1.0"; n=3; c=1.;'
           ' f=1.5f; w=w+3325; y=sin(x);')
    out = cg.to_single_precision(src)
    assert out == ('/* 2.5 */ a=2.5e-01f*x; b=expf(a)+casadi_expm1(c)+expm1f (d); s="1.0"; n=3; '
                   'c=1.f; f=1.5f; w=w+3325; y=sinf(x);')


# ----------------------------------------------------------------------------- manifest

def test_manifest(gen, units, scaled):
    out, manifest = gen
    text = (out / "manifest.json").read_text()
    assert json.loads(text) == manifest
    assert text == json.dumps(manifest, indent=1, sort_keys=True) + "\n"
    assert manifest["casadi_version"] == ca.__version__
    assert manifest["scenario"]["structure_hash"] == scaled.structure_hash()
    assert manifest["slots"] == 2
    assert manifest["codegen_options"]["fl_firmware"]["with_mem"] is False
    all_funcs = [f for fs in units.values() for f in fs]
    assert set(manifest["functions"]) == {f.name() for f in all_funcs}
    for f in all_funcs:
        m = manifest["functions"][f.name()]
        assert [i["name"] for i in m["inputs"]] == f.name_in()
        assert [o["shape"] for o in m["outputs"]] == [list(f.size_out(k)) for k in range(f.n_out())]
        for kind in ("arg", "res", "iw", "w"):
            assert f"#define {f.name()}_SZ_{kind.upper()} {m['sz_' + kind]}" in \
                (out / f"{m['unit']}.h").read_text()
    step = manifest["functions"]["fl_step_learning_1"]
    assert [i["name"] for i in step["inputs"]] == ["h", "nbr_msgs", "nbr_weights", "eta", "nu",
                                                  "chi_hat", "A_hat", "W"]
    assert step["inputs"][1]["shape"] == [48, 2]
    for name, digest in manifest["files"].items():
        import hashlib
        assert hashlib.sha256((out / name).read_bytes()).hexdigest() == digest


def test_generation_is_byte_deterministic(gen, scaled, tmp_path):
    out, _ = gen
    cg.generate(scaled, tmp_path, weights=WEIGHTS, source={"preset": "scaled"})
    for p in out.iterdir():
        assert (tmp_path / p.name).read_bytes() == p.read_bytes(), p.name


def test_committed_generated_is_fresh():
    """CI gate: generated/ equals a fresh generation (python -m formlearn_sym.export.freshness)."""
    assert stale_files(COMMITTED) == []


def test_freshness_detects_changes(tmp_path):
    d = tmp_path / "g"
    shutil.copytree(COMMITTED, d)
    p = d / "fl_firmware.c"
    p.write_text(p.read_text().replace("casadi_f0", "casadi_fX", 1))
    (d / "stray.txt").write_text("x")
    problems = stale_files(d)
    assert "changed: fl_firmware.c" in problems and "extra: stray.txt" in problems


# ----------------------------------------------------------------------------- CLI, knowledge

def _args(*argv):
    ap = argparse.ArgumentParser()
    cg.add_codegen_arguments(ap)
    return ap.parse_args(list(argv))


def test_cli_codegen(tmp_path, capsys):
    assert cg.codegen_command(_args("--preset", "scaled", "--out", str(tmp_path / "a"))) == 0
    m = cg.read_manifest(tmp_path / "a")
    assert m["weights"] is None and "fl_step_experience_1" not in m["functions"]
    assert "note: no --weights" in capsys.readouterr().out
    assert cg.codegen_command(_args("--preset", "nope", "--out", str(tmp_path / "b"))) == 2
    assert "unknown preset" in capsys.readouterr().err
    assert cg.codegen_command(_args("--scenario", str(tmp_path / "missing.toml"),
                                    "--out", str(tmp_path / "c"))) == 2
    assert cg.codegen_command(_args("--preset", "paper", "--weights", str(WEIGHTS),
                                    "--out", str(tmp_path / "d"))) == 2
    assert "another lattice" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _args("--preset", "scaled", "--scenario", "x.toml")


def test_knowledge_checks(scaled, tmp_path, W_bar):
    save_knowledge(tmp_path / "w.npz", W_bar[:, :100], scaled)
    with pytest.raises(KnowledgeError, match="shape"):
        load_knowledge(tmp_path / "w.npz", scaled)
    with pytest.raises(KnowledgeError, match="not found"):
        load_knowledge(tmp_path / "none.npz", scaled)
    (tmp_path / "bad.npz").write_text("not a zip")
    with pytest.raises(KnowledgeError, match="readable"):
        load_knowledge(tmp_path / "bad.npz", scaled)
    save_knowledge(tmp_path / "a.npz", W_bar, scaled)
    save_knowledge(tmp_path / "b.npz", W_bar, scaled)
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    assert np.array_equal(load_knowledge(tmp_path / "a.npz", scaled), W_bar)
