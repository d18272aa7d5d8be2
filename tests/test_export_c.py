"""The C side of the export: codegen/ Makefile and CMake builds, the C test drivers, the
example main loop, and all of it under AddressSanitizer + UBSan.

The test vectors (100 random points per function, inputs and CasADi's outputs) are
written by formlearn_sym.export.verify; the C driver compares with tolerance 1e-12
(double; see tests/test_export.py) and 1e-5 (single precision: float rounding of
≈ 6e-8 amplified along the step's expression chain; measured 8e-7).
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from formlearn_sym.export.codegen import generate
from formlearn_sym.export.verify import write_generated_vectors

REPO = Path(__file__).resolve().parents[1]
CODEGEN = REPO / "codegen"
F32_TOL = "1e-5"  # see module docstring

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="gcc and make needed")


@pytest.fixture(scope="module")
def gen_dir(tmp_path_factory, scaled):
    """A fresh generation (current preset, committed weights): these tests check what the
    generator emits; whether generated/ is up to date is test_export.py's business."""
    out = tmp_path_factory.mktemp("generated")
    generate(scaled, out, weights=REPO / "generated" / "weights.npz", source={"preset": "scaled"})
    return out


def _make(gen: Path, build: Path, *targets: str, **vars: str) -> str:
    cmd = ["make", "-C", str(CODEGEN), "-j2", f"GEN={gen}", f"BUILD={build}",
           *[f"{k}={v}" for k, v in vars.items()], *targets]
    p = subprocess.run(cmd, capture_output=True, text=True)
    assert p.returncode == 0, f"{' '.join(cmd)}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    return p.stdout


@pytest.fixture(scope="module")
def vectors(tmp_path_factory, gen_dir):
    path = tmp_path_factory.mktemp("vec") / "vectors.bin"
    names = write_generated_vectors(gen_dir, path, points=100)
    assert len(names) == 39
    return path


@pytest.fixture(scope="module")
def host_build(tmp_path_factory, gen_dir):
    build = tmp_path_factory.mktemp("build")
    _make(gen_dir, build, "all")
    return build


def _run(exe: Path, *args: str) -> str:
    p = subprocess.run([str(exe), *args], capture_output=True, text=True)
    assert p.returncode == 0, f"{exe.name} {' '.join(args)}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    return p.stdout


def test_c_driver_equals_casadi(host_build, vectors):
    out = _run(host_build / "host" / "test_functions", str(vectors), "1e-12")
    assert "26 functions" in out and "PASS" in out
    out32 = _run(host_build / "host" / "test_functions_f32", str(vectors), F32_TOL)
    assert "13 functions" in out32 and "PASS" in out32


def test_c_driver_catches_a_wrong_result(host_build, vectors, tmp_path):
    """The driver is not vacuous: a corrupted expected value fails it."""
    data = bytearray(vectors.read_bytes())
    # flip a high mantissa byte of the last value in the file (an expected output)
    data[-2] ^= 0x40
    bad = tmp_path / "bad.bin"
    bad.write_bytes(bytes(data))
    p = subprocess.run([str(host_build / "host" / "test_functions_f32"), str(bad), F32_TOL],
                       capture_output=True, text=True)
    assert p.returncode == 1 and "FAIL" in p.stdout


def test_example_main_loop(host_build):
    out = _run(host_build / "host" / "example_agent")
    *_, final, verdict = out.strip().splitlines()
    assert final.startswith("final |z1_xy|")
    assert float(final.split("=")[1].split()[0]) < 1.0
    # the example says what it judged by (issue 27): the criterion beside the verdict
    assert verdict == ("PASS: pass criterion: the state stays finite (|x| < 1e6) and the "
                       "final |z1_xy| < 1 m")


def test_static_libraries(host_build):
    for lib in ("libformlearn_fw.a", "libformlearn_fw_f32.a", "libformlearn_blocks.a"):
        assert (host_build / lib).stat().st_size > 0


@pytest.mark.slow  # a second build of everything, instrumented (~16 s CPU); CI runs -m slow
def test_sanitizers(tmp_path, vectors, gen_dir):
    """C tests and the example under AddressSanitizer + UBSan (-fno-sanitize-recover)."""
    build = tmp_path / "asan"
    # -O0: gcc's sanitizer instrumentation of the large generated units at -O1/-O2 takes
    # ~40 s of CPU per unit (2 s at -O0), and -O0 hides nothing from ASan/UBSan
    _make(gen_dir, build, "all", SAN="1", OPT="-O0")
    out = _run(build / "host" / "test_functions", str(vectors), "1e-12")
    assert "PASS" in out
    assert "PASS" in _run(build / "host" / "test_functions_f32", str(vectors), F32_TOL)
    assert "final |z1_xy|" in _run(build / "host" / "example_agent")


@pytest.mark.skipif(shutil.which("cmake") is None, reason="cmake not available")
def test_cmake_build(tmp_path, vectors, gen_dir):
    build = tmp_path / "cmake"
    # Debug (-O0): this checks the CMake logic; the -O2 objects are built by the Makefile test
    for cmd in (["cmake", "-S", str(CODEGEN), "-B", str(build), f"-DFL_VECTORS={vectors}",
                 f"-DFL_GENERATED={gen_dir}",
                 "-DCMAKE_BUILD_TYPE=Debug"],
                ["cmake", "--build", str(build), "-j2"],
                ["ctest", "--test-dir", str(build), "--output-on-failure"]):
        p = subprocess.run(cmd, capture_output=True, text=True)
        assert p.returncode == 0, f"{' '.join(cmd)}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    assert "3 tests" in p.stdout or "out of 3" in p.stdout


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not available")
def test_valgrind_memcheck(host_build, vectors):
    for exe, tol in (("test_functions", "1e-12"), ("example_agent", None)):
        args = [str(vectors), tol] if tol else []
        p = subprocess.run(["valgrind", "--error-exitcode=9", "--leak-check=full", "-q",
                            str(host_build / "host" / exe), *args], capture_output=True, text=True)
        assert p.returncode == 0, p.stderr[-3000:]
