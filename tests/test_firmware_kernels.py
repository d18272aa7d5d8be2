"""The firmware's kernels: the network part (hand-written C from nn_kernels.c.j2 against its
CasADi reference, the reference against the textbook Gaussian network) and the observer
over one period (closed-form Â stages against four evaluations of (4))."""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from formlearn_sym.export.build import STRICT_FLAGS
from formlearn_sym.export.codegen import to_single_precision
from formlearn_sym.export.firmware import make_kernels, observer_step_function
from formlearn_sym.export.sil import CFunction
from formlearn_sym.export.nnkernel import (
    axis_plans,
    nn_factors_function,
    nn_learning_function,
    nn_output_function,
    substitute_kernels,
)
from formlearn_sym.lower.rbf import rbf_axis_factors, rbf_basis_direct
from formlearn_sym.scenario import load_preset
from formlearn_sym.scenario.model import Lattice
from formlearn_sym.upper.observer import observer_function

LATTICES = {
    "scaled": load_preset("scaled").lattice,
    "paper": load_preset("paper").lattice,
    # a 2-node axis and one spaced 10 widths apart: both take the direct formula
    "direct_axes": Lattice(lower=(-1.0, -2.0, -0.5), upper=(1.0, 2.0, 0.5), nodes=(2, 5, 3),
                           widths=(0.3, 1.0, 0.05)),
}


def _points(lattice: Lattice, rng, n: int = 60) -> list[np.ndarray]:
    """ν inside and around the box, far outside (the direct formula's range) and a NaN."""
    box = np.maximum(np.abs(lattice.upper), np.abs(lattice.lower))
    pts = [rng.uniform(-1.3, 1.3, 3) * box for _ in range(n)]
    pts += [np.array([40.0, -1.0, 0.0]) * box, np.array([0.1, 0.0, -30.0]) * box]
    return pts


@pytest.mark.parametrize("name", sorted(LATTICES))
def test_axis_plans_follow_the_rules(name):
    for plan, c, w in zip(axis_plans(LATTICES[name]), LATTICES[name].axes(),
                          LATTICES[name].widths):
        delta = plan.spacing / plan.width
        assert plan.recurrence == (len(c) >= 3 and delta <= 5.0 and plan.limit > 0)
        if plan.recurrence:  # no ratio overflows in float: 2δ·limit ≤ 80
            assert 2 * delta * plan.limit <= 80.0 + 1e-12
    assert [p.recurrence for p in axis_plans(LATTICES["direct_axes"])] == [False, True, False]


@pytest.mark.parametrize("name", sorted(LATTICES))
def test_reference_is_the_gaussian_network(name):
    """The references against rbf_axis_factors / rbf_basis_direct (one exp per neuron):
    the recurrence from the nearest node carries ~1 ulp per step on factors that fall off
    as exp(-j²δ²) (measured ≤ 1.1e-15 per axis): 1e-14 normwise leaves a margin of 10."""
    lat = LATTICES[name]
    rng = np.random.default_rng(3)
    fac, out, learn = nn_factors_function(lat), nn_output_function(lat), nn_learning_function(lat)
    Z = ca.SX.sym("Z", 3)
    direct = ca.Function("d", [Z], [ca.vertcat(*rbf_axis_factors(lat, Z))])
    for z in _points(lat, rng):
        E, Ed = np.array(fac(z)).ravel(), np.array(direct(z)).ravel()
        off = 0
        for n in lat.nodes:
            seg = slice(off, off + n)
            off += n
            scale = np.abs(Ed[seg]).max()
            if scale > 1e-290:  # an axis far from every node is 0 (or subnormal) in both
                assert np.abs(E[seg] - Ed[seg]).max() <= 1e-14 * scale
        S = rbf_basis_direct(lat, z)
        W, Wu, g = rng.normal(size=(lat.size, 3)), rng.normal(size=(lat.size, 3)), rng.normal(size=3)
        ws = np.array(out(E, W)).ravel()
        np.testing.assert_allclose(ws, W.T @ S, rtol=0, atol=1e-14 * (np.abs(W).T @ S).max() + 1e-300)
        ws2, W_next = (np.array(v) for v in learn(E, W, Wu, g, 0.97))
        np.testing.assert_array_equal(ws2.ravel(), ws)
        np.testing.assert_allclose(W_next, 0.97 * Wu + np.outer(S, g), rtol=0,
                                   atol=1e-14 * (np.abs(Wu).max() + np.abs(g).max()))


def _kernel_library(lattice: Lattice, tmp: Path, single: bool = False):
    """The three kernels as exported C (CasADi's wrappers, the template's bodies)."""
    E = ca.MX.sym("E", sum(lattice.nodes))
    W, Wu = ca.MX.sym("W", lattice.size, 3), ca.MX.sym("Wu", lattice.size, 3)
    g, phi, nu = ca.MX.sym("g", 3), ca.MX.sym("phi"), ca.MX.sym("nu", 3)
    k = {"nn_factors": nn_factors_function(lattice, "k_nn_factors"),
         "nn_output": nn_output_function(lattice, "k_nn_output"),
         "nn_learning": nn_learning_function(lattice, "k_nn_learning")}
    wraps = [ca.Function("t_factors", [nu], [k["nn_factors"](nu)]),
             ca.Function("t_output", [E, W], [k["nn_output"](E, W)]),
             # the firmware's call (the same array twice: one pass) and the general one
             ca.Function("t_learning", [E, W, g, phi], k["nn_learning"](E, W, W, g, phi)),
             ca.Function("t_learning2", [E, W, Wu, g, phi], k["nn_learning"](E, W, Wu, g, phi))]
    cg = ca.CodeGenerator("kern.c", {"with_header": False,
                                     "casadi_real": "float" if single else "double"})
    for f in wraps:
        cg.add(f)
    cg.generate(str(tmp) + "/")
    src = substitute_kernels((tmp / "kern.c").read_text(), lattice,
                             {kind: f.name() for kind, f in k.items()})
    assert src.count("hand-written (template nn_kernels.c.j2") == 3
    if single:
        src = to_single_precision(src)
    (tmp / "kern.c").write_text(src)
    lib = tmp / ("kern32.so" if single else "kern.so")
    flags = [*STRICT_FLAGS, "-Wno-unused-parameter", "-O2", "-fPIC", "-shared"]
    if single:
        flags += ["-Wdouble-promotion", "-Wfloat-conversion"]
    subprocess.run(["gcc", *flags, str(tmp / "kern.c"), "-o", str(lib), "-lm"], check=True)
    return wraps, lib


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc needed")
@pytest.mark.parametrize("name", sorted(LATTICES))
def test_c_kernels_equal_their_reference_bit_for_bit(name, tmp_path):
    """Double precision: the template's C performs the reference's operations in its order,
    so every output is equal to the last bit (glibc's exp on both sides), NaN included."""
    lat = LATTICES[name]
    wraps, lib = _kernel_library(lat, tmp_path)
    rng = np.random.default_rng(5)
    fac = wraps[0]
    for z in _points(lat, rng, 30) + [np.array([np.nan, 0.0, 0.0])]:
        E = np.array(fac(z))
        W, Wu, g = rng.normal(size=(lat.size, 3)), rng.normal(size=(lat.size, 3)), 50 * rng.normal(size=3)
        args = {"t_factors": [z], "t_output": [E, W], "t_learning": [E, W, g, 0.99],
                "t_learning2": [E, W, Wu, g, 0.99]}
        for f in wraps:
            ref = f(*args[f.name()])
            got = ca.external(f.name(), str(lib))(*args[f.name()])
            for r, c in zip(ref if isinstance(ref, tuple) else [ref],
                            got if isinstance(got, tuple) else [got]):
                np.testing.assert_array_equal(np.array(c), np.array(r), err_msg=f"{f.name()} {z}")


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc needed")
def test_single_precision_kernels_build_strict_and_track_double(tmp_path):
    """The float version compiles under -Wdouble-promotion -Wfloat-conversion -Werror and
    stays within 2e-6 normwise of the double reference (float rounding ~6e-8 along the
    eight-term sums and the recurrence; measured ≤ 6e-7)."""
    lat = LATTICES["scaled"]
    wraps, path = _kernel_library(lat, tmp_path, single=True)
    lib = ctypes.CDLL(str(path))
    rng = np.random.default_rng(7)
    for z in _points(lat, rng, 20):
        E = np.array(wraps[0](z))
        W, g = rng.normal(size=(lat.size, 3)), 50 * rng.normal(size=3)
        for f, args in ((wraps[0], [z]), (wraps[1], [E, W]), (wraps[2], [E, W, g, 0.99])):
            ref = f(*args)
            got = CFunction(lib, f.name(), np.float32)(*args)  # float arrays through ctypes
            for r, c in zip(ref if isinstance(ref, tuple) else [ref], got):
                r, c = np.array(r), np.asarray(c, float)
                assert np.abs(c - r).max() <= 2e-6 * max(np.abs(r).max(), 1e-30), f.name()


def test_substitution_needs_the_casadi_definition():
    lat = LATTICES["scaled"]
    untouched = "int main(void) { return 0; }\n"
    assert substitute_kernels(untouched, lat, {"nn_output": "fl_nn_output"}) == untouched
    broken = "/* fl_nn_output is called here */\nint f(void) { return fl_nn_output(0); }\n"
    with pytest.raises(ValueError, match="fl_nn_output"):
        substitute_kernels(broken, lat, {"nn_output": "fl_nn_output"})


def _rk4_four_evaluations(obs, chi, A, nbr, deg, h):
    """The observer period as four evaluations of (3)(4) (the scheme before the closed form)."""
    def nbr_at(s):
        return np.r_[nbr[0:6] + s * nbr[42:48], nbr[6:48]]

    def f(c, a, s):
        cd, ad, _, _ = obs(c, a, nbr_at(s), deg)
        return np.array(cd).ravel(), np.array(ad)

    k1c, k1A = f(chi, A, 0.0)
    k2c, k2A = f(chi + h / 2 * k1c, A + h / 2 * k1A, h / 2)
    k3c, k3A = f(chi + h / 2 * k2c, A + h / 2 * k2A, h / 2)
    k4c, k4A = f(chi + h * k3c, A + h * k3A, h)
    chi_n = chi + h / 6 * (k1c + 2 * k2c + 2 * k3c + k4c)
    A_n = A + h / 6 * (k1A + 2 * k2A + 2 * k3A + k4A)
    return chi_n, A_n, np.array(obs(chi_n, A_n, nbr_at(h), deg)[3]).ravel()


@pytest.mark.parametrize("h", [0.001, 0.01, 0.05])
def test_observer_step_is_rk4(h, scaled):
    """Â's stages in closed form equal four evaluations of (4) up to round-off: the same
    polynomial in c = β2·deg·h (measured ≤ 4e-16 normwise); χ̂ and the message follow."""
    g = scaled.gains
    obs = observer_function(g.beta1, g.beta2)
    step = observer_step_function(obs, g.beta2, 2)
    rng = np.random.default_rng(11)
    for _ in range(20):
        msgs, w = rng.normal(0, 5, (48, 2)), rng.uniform(0.2, 2.0, 2)
        chi, A = rng.normal(0, 10, 6), rng.normal(0, 1, (6, 6))
        ref_dot, ref_ddot, chi_n, A_n, msg = (np.array(v) for v in step(h, msgs, w, chi, A))
        want = _rk4_four_evaluations(obs, chi, A, msgs @ w, w.sum(), h)
        for got, exp in zip((chi_n.ravel(), A_n, msg.ravel()), want):
            assert np.abs(got - exp).max() <= 1e-14 * np.abs(exp).max()
        # at t_k (3)(4) themselves; the slot sum in another order than NumPy's: 1e-15
        cd, _, cdd, _ = obs(chi, A, msgs @ w, w.sum())
        for got, exp in ((ref_dot, cd), (ref_ddot, cdd)):
            exp = np.array(exp).ravel()[:3]
            assert np.abs(got.ravel() - exp).max() <= 1e-15 * np.abs(exp).max()


def test_kernels_are_shared_and_recorded(scaled, tmp_path):
    """One copy of each kernel in the firmware unit; the manifest names the hand-written ones."""
    from formlearn_sym.export.codegen import generate

    man = generate(scaled, tmp_path / "g", source={"preset": "scaled"})
    assert sorted(man["kernels"]) == sorted(f"{p}_{k}" for p in ("fl", "fl32")
                                            for k in ("nn_factors", "nn_learning"))
    text = (tmp_path / "g" / "fl_firmware.c").read_text()
    assert text.count("/* fl_nn_learning: hand-written") == 1
    kern = make_kernels(scaled)
    assert kern.nn_learning.sz_w() < 200  # Ŵ read twice keeps the reference's work small
