"""Builds and runs of the processor-in-the-loop harness: on the host and on an emulated Cortex-M.

The harness (``templates/pil_harness.c.j2``, rendered per firmware step) and the
generated firmware unit are compiled twice with the project's strict flags: with the
host compiler against ``pil_c/pil_io_host.c`` (stdio), and with Debian's
``arm-none-eabi-gcc`` (hard float, ``-O2 -ffunction-sections -fdata-sections
-Dcasadi_int=int``) against ``pil_c/pil_io_semihost.c`` and ``pil_c/pil_startup.c``,
linked bare metal by ``templates/pil_link.ld.j2`` with newlib-nano's libm (the image
makes no allocation and needs no C start-up code of newlib's). The image runs on
``qemu-system-arm`` with semihosting (the files of the working folder) and
``-icount shift=0``: the virtual clock advances exactly 1 ns per instruction, so the
SysTick counter, read around each step, counts instructions (at the board's 25 MHz a
tick is 40 instructions; the harness calibrates the ratio on a loop of known length).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ..errors import FormlearnError
from ..export.build import BuildError, cc, compile_objects

__all__ = ["PilTarget", "PIL_TARGETS", "APT_PACKAGES", "QEMU", "PilError", "tools_missing",
           "render_harness", "build_host", "build_target", "image_size", "run_host",
           "run_target", "C_DIR"]

#: Debian packages the target runs need (installed by ``.ci/run``).
APT_PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi", "qemu-system-arm")
QEMU = "qemu-system-arm"
ARM_CC = "arm-none-eabi-gcc"
ARM_SIZE = "arm-none-eabi-size"
#: Hand-written C of the harness (package data).
C_DIR = Path(__file__).resolve().parent / "pil_c"
_TEMPLATES = Path(__file__).resolve().parent / "templates"


class PilError(FormlearnError):
    """A processor-in-the-loop run cannot be done (a tool is missing, the run failed)."""


@dataclass(frozen=True)
class PilTarget:
    """An emulated processor: QEMU machine, compiler flags, memory map.

    Attributes
    ----------
    name : str
        ``--target`` value.
    machine : str
        ``qemu-system-arm -M`` machine.
    cflags : tuple of str
        Code generation flags (CPU, FPU, float ABI).
    double_fpu : bool
        Whether the FPU computes in double precision (else double is software).
    description : str
    code_kb, ram_kb : int
        Sizes of the code RAM at 0 and the data RAM at ``ram_origin``.
    ram_origin : str
    """

    name: str
    machine: str
    cflags: tuple[str, ...]
    double_fpu: bool
    description: str
    code_kb: int = 4096
    ram_kb: int = 4096
    ram_origin: str = "0x20000000"


PIL_TARGETS = {
    "qemu-m4": PilTarget("qemu-m4", "mps2-an386",
                         ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"),
                         False, "Cortex-M4F (single-precision FPU) on QEMU mps2-an386"),
    "qemu-m7": PilTarget("qemu-m7", "mps2-an500",
                         ("-mcpu=cortex-m7", "-mthumb", "-mfpu=fpv5-d16", "-mfloat-abi=hard"),
                         True, "Cortex-M7 (double-precision FPU) on QEMU mps2-an500"),
}


def tools_missing(target: PilTarget) -> list[str]:
    """What a run on ``target`` lacks (empty if nothing): tools, newlib, the QEMU machine."""
    missing = [t for t in (ARM_CC, ARM_SIZE, QEMU, cc()) if shutil.which(t) is None]
    if ARM_CC not in missing:
        p = subprocess.run([ARM_CC, *target.cflags, "-print-file-name=libm.a"],
                           capture_output=True, text=True)
        if p.returncode != 0 or not Path(p.stdout.strip()).is_absolute():
            missing.append("newlib for " + " ".join(target.cflags))
    if QEMU not in missing:
        p = subprocess.run([QEMU, "-M", "help"], capture_output=True, text=True)
        if p.returncode != 0 or not any(line.split()[:1] == [target.machine]
                                        for line in p.stdout.splitlines()):
            missing.append(f"QEMU machine {target.machine}")
    return missing


def _env():
    import jinja2

    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(_TEMPLATES)),
                              undefined=jinja2.StrictUndefined, trim_blocks=True,
                              lstrip_blocks=True, keep_trailing_newline=True)


def render_harness(context: dict, api_header: str, out: Path) -> Path:
    """Write ``pil_harness.c`` for a step (:meth:`StepSignature.template_context`)."""
    out = Path(out)
    out.write_text(_env().get_template("pil_harness.c.j2").render(**context,
                                                                  api_header=api_header))
    return out


def _objects(sources: Sequence[Path], obj_dir: Path, flags: Sequence[str],
             compiler: str, include: Sequence[Path]) -> list[Path]:
    """:func:`~formlearn_sym.export.build.compile_objects`, reusing an object whose source,
    headers, flags and compiler are those it was built from (their hash is in its name):
    a second run in the same work folder compiles the harness only."""
    obj_dir = Path(obj_dir)
    obj_dir.mkdir(parents=True, exist_ok=True)
    common = hashlib.sha256(" ".join([compiler, *flags]).encode())
    for d in include:
        for hdr in sorted(Path(d).glob("*.h")):
            common.update(hdr.name.encode() + hdr.read_bytes())
    named, todo = [], []
    for src in map(Path, sources):
        h = common.copy()
        h.update(src.read_bytes())
        obj = obj_dir / f"{src.stem}-{h.hexdigest()[:16]}.o"
        named.append(obj)
        if not obj.is_file():
            todo.append((src, obj))
    if todo:
        with tempfile.TemporaryDirectory(dir=obj_dir) as tmp:
            built = compile_objects([s for s, _ in todo], Path(tmp), flags, compiler, include)
            for (_, obj), b in zip(todo, built):
                os.replace(b, obj)
    return named


def build_host(generated: Path, unit: str, harness: Path, work: Path) -> Path:
    """The harness on the host (host compiler, -O2, stdio); returns the executable."""
    work = Path(work)
    objs = _objects([Path(generated) / f"{unit}.c", harness, C_DIR / "pil_io_host.c"],
                    work / "obj-host", ["-O2"], cc(), [Path(generated), C_DIR])
    exe = work / "pil_host"
    _link([cc(), *map(str, objs), "-o", str(exe), "-lm"])
    return exe


def build_target(generated: Path, unit: str, harness: Path, target: PilTarget,
                 work: Path) -> Path:
    """The bare-metal image of the harness for ``target``; returns the ELF file."""
    work = Path(work)
    ld = work / "pil_link.ld"
    ld.write_text(_env().get_template("pil_link.ld.j2").render(
        machine=target.machine, code_kb=target.code_kb, ram_kb=target.ram_kb,
        ram_origin=target.ram_origin))
    flags = [*target.cflags, "-O2", "-ffunction-sections", "-fdata-sections",
             "-Dcasadi_int=int"]
    srcs = [Path(generated) / f"{unit}.c", harness, C_DIR / "pil_io_semihost.c",
            C_DIR / "pil_startup.c"]
    objs = _objects(srcs, work / f"obj-{target.name}", flags, ARM_CC, [Path(generated), C_DIR])
    elf = work / f"pil_{target.name}.elf"
    _link([ARM_CC, *target.cflags, "-nostartfiles", "-T", str(ld), "--specs=nano.specs",
           "--specs=nosys.specs", "-Wl,--gc-sections", *map(str, objs), "-lm", "-o", str(elf)])
    return elf


def _link(cmd: list[str]) -> None:
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise BuildError(f"$ {' '.join(cmd)}\n{p.stdout[-2000:]}{p.stderr[-4000:]}")


def image_size(elf: Path) -> dict[str, int]:
    """``text``, ``data``, ``bss`` of an image (``arm-none-eabi-size``, Berkeley format)."""
    p = subprocess.run([ARM_SIZE, str(elf)], capture_output=True, text=True, check=True)
    text, data, bss = (int(v) for v in p.stdout.splitlines()[1].split()[:3])
    return {"text": text, "data": data, "bss": bss}


_EXIT = {2: "cannot open its files", 3: "input file short or of another precision",
         4: "the firmware step returned an error", 5: "cannot write its output"}


def _run(cmd: list[str], cwd: Path, timeout: float, what: str) -> None:
    try:
        p = subprocess.run(cmd, cwd=str(cwd), capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise PilError(f"{what} did not finish within {timeout:g} s") from None
    if p.returncode != 0:
        why = _EXIT.get(p.returncode, f"exit status {p.returncode}")
        raise PilError(f"{what} failed ({why}): {p.stderr.strip()[-1000:]}")


def run_host(exe: Path, cwd: Path, timeout: float = 600.0) -> None:
    """Run the host harness in ``cwd`` (its files are there)."""
    _run([str(exe)], cwd, timeout, "the host harness")


def run_target(elf: Path, target: PilTarget, cwd: Path, timeout: float = 600.0) -> None:
    """Run the image on QEMU in ``cwd``: semihosting on, 1 instruction = 1 ns (QEMU
    exits with the program's status, semihosting ``SYS_EXIT_EXTENDED``)."""
    cmd = [QEMU, "-M", target.machine, "-nographic", "-monitor", "none", "-serial", "null",
           "-semihosting-config", "enable=on,target=native", "-icount", "shift=0",
           "-kernel", str(Path(elf).resolve())]
    _run(cmd, cwd, timeout, f"the {target.name} image on QEMU {target.machine}")
