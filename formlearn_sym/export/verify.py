"""Equality of generated C with its CasADi original at random points.

:func:`random_inputs` draws inputs in physically meaningful ranges (per input name);
:func:`compare` evaluates two Functions (the original in CasADi's virtual machine and the
compiled one, e.g. ``casadi.external``) and returns the worst normwise relative error per
output; :func:`write_vectors` writes the same points for the C test driver
(``codegen/test_functions.c``), so C, Python and CasADi see identical inputs.

Error measure: for each output y, ‖y_c − y_ref‖∞ / ‖y_ref‖∞ (normwise relative). A
componentwise ratio is meaningless near cancellation zeros (τ sums terms of size 10–100
that may cancel), while the normwise ratio measures rounding against the output's scale.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import casadi as ca
import numpy as np

__all__ = ["INPUT_RANGES", "random_inputs", "compare", "ComparisonResult", "write_vectors",
           "write_generated_vectors", "write_points"]

#: Sampling of inputs by name: (kind, parameters). Unknown names: standard normal.
INPUT_RANGES: dict[str, tuple[str, tuple]] = {
    "h": ("uniform", (1e-3, 0.05)),
    "nbr_weights": ("weights", ()),
    "nbr_msgs": ("normal", (0.0, 5.0)),
    "nbr_sum": ("normal", (0.0, 5.0)),
    "deg": ("uniform", (0.0, 3.0)),
    "eta": ("pose", ()),
    "nu": ("velocity", ()),
    "Z": ("velocity", ()),
    "chi_hat": ("normal", (0.0, 10.0)),
    "chi0": ("normal", (0.0, 10.0)),
    "A_hat": ("normal", (0.0, 1.0)),
    "W": ("normal", (0.0, 1.0)),
    "S": ("uniform", (0.0, 1.0)),
    "M": ("spd", ()),
    "K1": ("spd", ()),
    "K2": ("spd", ()),
    "Gamma": ("uniform", (0.1, 50.0)),
    "sigma": ("uniform", (1e-5, 1e-2)),
    "tau": ("normal", (0.0, 20.0)),
}


def _draw(name: str, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    kind, par = INPUT_RANGES.get(name, ("normal", (0.0, 1.0)))
    r, c = shape
    if kind == "uniform":
        return rng.uniform(par[0], par[1], size=shape)
    if kind == "normal":
        return rng.normal(par[0], par[1], size=shape)
    if kind == "weights":  # slot weights: unused (0), unit, or a general positive weight
        choice = rng.integers(0, 3, size=shape)
        return np.where(choice == 0, 0.0, np.where(choice == 1, 1.0, rng.uniform(0.2, 2.0, shape)))
    if kind == "pose":
        v = rng.uniform(-30.0, 30.0, size=shape)
        v[2] = rng.uniform(-np.pi, np.pi)
        return v
    if kind == "velocity":  # inside and a little outside the scaled lattice box
        return rng.uniform(-1.2, 1.2, size=shape) * np.array([[3.0], [3.0], [0.1]])[:r]
    if kind == "spd":
        B = rng.normal(size=(r, r))
        return B @ B.T + r * np.eye(r)
    raise ValueError(kind)


def random_inputs(f: ca.Function, rng: np.random.Generator) -> list[np.ndarray]:
    """One random point: a dense array per input of ``f`` (shape of the input)."""
    return [_draw(f.name_in(k), (f.size1_in(k), f.size2_in(k)), rng) for k in range(f.n_in())]


@dataclass
class ComparisonResult:
    """Worst normwise relative error of each output over the points.

    Attributes
    ----------
    function : str
    points : int
    max_rel : dict of str to float
        Output name → max over points of ‖y_c − y_ref‖∞ / ‖y_ref‖∞.
    """

    function: str
    points: int
    max_rel: dict[str, float]

    @property
    def worst(self) -> float:
        """The largest error over all outputs."""
        return max(self.max_rel.values()) if self.max_rel else 0.0


def compare(reference: ca.Function, candidate: Callable, points: int = 100,
            seed: int = 0, inputs: Sequence[Sequence[np.ndarray]] | None = None) -> ComparisonResult:
    """Evaluate ``reference`` and ``candidate`` at the same random points.

    Parameters
    ----------
    reference : casadi.Function
        The CasADi original.
    candidate : callable
        Called with the same positional inputs; returns the outputs (tuple or single).
    points : int
        Number of random points (ignored if ``inputs`` is given).
    seed : int
    inputs : sequence of input lists, optional

    Returns
    -------
    ComparisonResult
    """
    rng = np.random.default_rng(seed)
    pts = inputs if inputs is not None else [random_inputs(reference, rng) for _ in range(points)]
    worst = {reference.name_out(k): 0.0 for k in range(reference.n_out())}
    for x in pts:
        ref = _as_list(reference(*x))
        got = _as_list(candidate(*x))
        if len(got) != len(ref):
            raise ValueError(f"{reference.name()}: candidate returned {len(got)} outputs, "
                             f"expected {len(ref)}")
        for k, (r, g) in enumerate(zip(ref, got)):
            r = _flat(r)
            g = _flat(g)
            scale = np.max(np.abs(r)) if r.size else 0.0
            diff = np.max(np.abs(g - r)) if r.size else 0.0
            err = diff / scale if scale > 0 else (0.0 if diff == 0 else np.inf)
            name = reference.name_out(k)
            worst[name] = max(worst[name], float(err))
    return ComparisonResult(reference.name(), len(pts), worst)


def _as_list(v) -> list:
    return list(v) if isinstance(v, (tuple, list)) else [v]


def _flat(v) -> np.ndarray:
    if isinstance(v, np.ndarray):
        return v.ravel(order="F").astype(float)
    return np.asarray(ca.DM(v)).ravel(order="F")


def write_points(path: str | Path, cases: Sequence[tuple[ca.Function, Sequence]]) -> None:
    """Write given points (one per case: a Function and its inputs) in the vector format
    of :func:`write_vectors` (e.g. a realistic closed-loop state for the benchmark)."""
    with open(path, "wb") as fp:
        fp.write(b"FLVEC02\n")
        fp.write(struct.pack("=i", len(cases)))
        for f, x in cases:
            nnz = [f.nnz_in(k) for k in range(f.n_in())] + [f.nnz_out(k) for k in range(f.n_out())]
            fp.write(f.name().encode().ljust(64, b"\0"))
            fp.write(struct.pack(f"=3i{len(nnz)}i", 1, f.n_in(), f.n_out(), *nnz))
            vals = [np.asarray(v, float).ravel(order="F") for v in x]
            vals += [_flat(v) for v in _as_list(f(*x))]
            np.concatenate(vals).astype("=f8").tofile(fp)


def write_vectors(path: str | Path, functions: Sequence[ca.Function], points: int = 100,
                  seed: int = 0) -> None:
    """Write test vectors (inputs and CasADi's outputs) for the C test driver.

    Binary, native byte order (layout in ``codegen/flvec.h``): ``FLVEC02\\n``, int32
    function count, then per function a 64-byte name, int32 points, inputs, outputs,
    the nonzero count of each input and output, and the float64 values of every point
    (inputs then outputs, column-major). Every function draws its points from a fresh
    generator seeded with ``seed``, so the ``fl32_*`` functions see exactly the points of
    their double originals and one function's points do not depend on the others.
    """
    with open(path, "wb") as fp:
        fp.write(b"FLVEC02\n")
        fp.write(struct.pack("=i", len(functions)))
        for f in functions:
            rng = np.random.default_rng(seed)
            name = f.name().encode()
            if len(name) >= 64:
                raise ValueError(f"function name too long for the vector format: {f.name()}")
            nnz = [f.nnz_in(k) for k in range(f.n_in())] + [f.nnz_out(k) for k in range(f.n_out())]
            fp.write(name.ljust(64, b"\0"))
            fp.write(struct.pack(f"=3i{len(nnz)}i", points, f.n_in(), f.n_out(), *nnz))
            for _ in range(points):
                x = random_inputs(f, rng)
                vals = [np.asarray(v, float).ravel(order="F") for v in x]
                vals += [_flat(v) for v in _as_list(f(*x))]
                np.concatenate(vals).astype("=f8").tofile(fp)


def write_generated_vectors(directory: str | Path, path: str | Path, points: int = 100,
                            seed: int = 0) -> list[str]:
    """Test vectors for every function of a generated directory (both precisions).

    The single-precision functions (``fl32_*``) get the same points as their double
    originals; each C driver skips the names its registry does not hold.

    Returns
    -------
    list of str
        The function names written.
    """
    from .codegen import load_generated, unit_functions

    scenario, W, _ = load_generated(directory)
    funcs = [f for fs in unit_functions(scenario, W).values() for f in fs]
    write_vectors(path, funcs, points, seed)
    return [f.name() for f in funcs]


def _main(argv: Sequence[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m formlearn_sym.export.verify",
                                 description="Write C test vectors for a generated directory.")
    ap.add_argument("vectors", help="output file")
    ap.add_argument("--generated", default="generated", help="generated directory")
    ap.add_argument("--points", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    names = write_generated_vectors(a.generated, a.vectors, a.points, a.seed)
    print(f"{len(names)} functions x {a.points} points -> {a.vectors}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main())
