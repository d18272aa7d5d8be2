"""Cortex-M4F cross builds of the firmware: sizes and worst-case stack.

Runs ``make arm`` of ``codegen/Makefile`` (Debian's ``gcc-arm-none-eabi``;
``-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard``), which builds the
firmware object and two linked images per precision (agent 1 learning (16)(17) and
experience (27), ``codegen/arm_main.c``), then reports:

* ``arm-none-eabi-size`` (text, data, bss) of the object and of each image; an image's
  flash is text + data, its static RAM data + bss (work arrays and state buffers are
  static there);
* the worst stack depth from the firmware step: frames and call edges of our code from
  GCC's ``-fstack-usage``/``-fcallgraph-info=su``, plus the frames of the library
  functions it reaches (newlib libm, libgcc), read from their prologues (``push``,
  ``vpush``, ``sub sp``) in the linked image, since those come precompiled;
* the software double-precision routines (``__aeabi_d*``) the object needs: the
  single-precision build must need none (the FPU is single precision only).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["ARM_TOOLS", "toolchain_available", "ArmBuild", "build_arm", "stack_report",
           "default_codegen_dir", "APT_INSTALL"]

#: Tools the ARM build needs.
ARM_TOOLS = ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm", "arm-none-eabi-objdump")
#: How to get them on Debian/Ubuntu (measured: about 30 s including ``apt-get update``).
APT_INSTALL = "apt-get update && apt-get install -y gcc-arm-none-eabi"


def toolchain_available() -> bool:
    """True if every tool of :data:`ARM_TOOLS` is on the PATH and newlib is installed
    (``libnewlib-arm-none-eabi``, a recommended dependency of ``gcc-arm-none-eabi``)."""
    if not all(shutil.which(t) for t in ARM_TOOLS):
        return False
    p = subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard",
                        "-mfpu=fpv4-sp-d16", "-print-file-name=libm.a"],
                       capture_output=True, text=True)
    return p.returncode == 0 and Path(p.stdout.strip()).is_absolute()


def default_codegen_dir() -> Path:
    """``codegen/`` of the source checkout this package lives in."""
    return Path(__file__).resolve().parents[2] / "codegen"


@dataclass
class ArmBuild:
    """Sizes and stack of one precision's ARM build.

    Attributes
    ----------
    precision : {"double", "single"}
    object_size : dict
        ``text``, ``data``, ``bss`` of the firmware object (all agents' steps).
    images : dict
        ``learning`` / ``experience`` → ``{"text", "data", "bss", "flash", "ram",
        "stack", "stack_own", "stack_path"}``: sizes of the linked image of agent 1 and
        the worst stack from its step (``stack_own``: our code only, from -fstack-usage).
    soft_double : list of str
        ``__aeabi_d*`` routines the firmware object imports.
    log : str
        The make output (what the build printed).
    """

    precision: str
    object_size: dict
    images: dict
    soft_double: list[str]
    log: str = ""
    frames: dict = field(default_factory=dict)


_SIZE = re.compile(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-f]+\s+(\S+)\s*$", re.M)


def _sizes(tool: str, files: list[Path]) -> dict[str, dict[str, int]]:
    p = subprocess.run([tool, *map(str, files)], capture_output=True, text=True, check=True)
    return {Path(m.group(4)).name: {"text": int(m.group(1)), "data": int(m.group(2)),
                                    "bss": int(m.group(3))} for m in _SIZE.finditer(p.stdout)}


_CI_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "[^"]*?(?:\\n(\d+) bytes \((\w[\w,]*)\))?"')
_CI_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')


def _read_ci(files: list[Path]) -> tuple[dict[str, int], dict[str, set[str]], dict[str, str]]:
    """Frames (bytes), call edges and display names from GCC .ci files."""
    frames: dict[str, int] = {}
    edges: dict[str, set[str]] = {}
    kinds: dict[str, str] = {}
    for f in files:
        text = f.read_text()
        for title, size, kind in _CI_NODE.findall(text):
            if size:
                frames[title] = int(size)
                kinds[title] = kind
        for src, dst in _CI_EDGE.findall(text):
            edges.setdefault(src, set()).add(dst)
    return frames, edges, kinds


_FUNC = re.compile(r"^([0-9a-f]+) <([^>]+)>:\s*$")
_PUSH = re.compile(r"\b(?:push|stmdb\s+sp!,)\s*\{([^}]*)\}")
_VPUSH = re.compile(r"\bvpush\s*\{([^}]*)\}")
_SUBSP = re.compile(r"\bsub(?:w|\.w)?\s+sp,\s*(?:sp,\s*)?#(\d+)")
_CALL = re.compile(r"\b(?:bl|b\.w|b)\s+[0-9a-f]+\s+<([^+>]+)>")


def _reg_count(spec: str) -> list[str]:
    regs = []
    for part in spec.split(","):
        part = part.strip()
        m = re.fullmatch(r"([a-z]+)(\d+)-[a-z]+(\d+)", part)
        if m:
            regs += [f"{m.group(1)}{k}" for k in range(int(m.group(2)), int(m.group(3)) + 1)]
        elif part:
            regs.append(part)
    return regs


def _image_frames(objdump: str, elf: Path) -> tuple[dict[str, int], dict[str, set[str]]]:
    """Stack frame (prologue pushes and sp adjustment) and callees of every function."""
    p = subprocess.run([objdump, "-d", "--no-show-raw-insn", str(elf)], capture_output=True,
                       text=True, check=True)
    frames: dict[str, int] = {}
    calls: dict[str, set[str]] = {}
    cur = None
    for line in p.stdout.splitlines():
        m = _FUNC.match(line)
        if m:
            cur = m.group(2)
            frames[cur] = 0
            calls[cur] = set()
            continue
        if cur is None:
            continue
        if (m := _PUSH.search(line)):
            frames[cur] += 4 * len(_reg_count(m.group(1)))
        elif (m := _VPUSH.search(line)):
            regs = _reg_count(m.group(1))
            frames[cur] += sum(8 if r.startswith("d") else 4 for r in regs)
        elif (m := _SUBSP.search(line)):
            frames[cur] += int(m.group(1))
        if (m := _CALL.search(line)) and m.group(1) != cur:
            calls[cur].add(m.group(1))
    return frames, calls


def stack_report(root: str, ci_files: list[Path], elf: Path,
                 objdump: str = "arm-none-eabi-objdump") -> dict:
    """Worst stack depth from ``root`` (a C function name).

    Our functions use their -fstack-usage frames and -fcallgraph-info edges; callees
    outside them (libm, libgcc) use frames read from the image's disassembly.

    Returns
    -------
    dict
        ``stack`` (bytes, whole path), ``stack_own`` (bytes, our frames only),
        ``path`` (function names along the worst path, with frames).
    """
    frames, edges, _ = _read_ci(ci_files)
    img_frames, img_calls = _image_frames(objdump, elf)

    def short(title: str) -> str:
        return title.rsplit(":", 1)[-1]

    memo: dict[str, tuple[int, int, list]] = {}

    def worst(node: str, depth: int = 0) -> tuple[int, int, list]:
        if node in memo:
            return memo[node]
        if depth > 64:
            raise RuntimeError(f"call graph too deep or recursive at {node}")
        if node in frames:  # our code
            own = frames[node]
            kids = edges.get(node, set())
            mine = True
        else:  # library code: frames from the disassembly
            name = node.split(".")[0] if node not in img_frames else node
            own = img_frames.get(name, 0)
            kids = img_calls.get(name, set())
            mine = False
        best = (0, 0, [])
        for k in sorted(kids):
            if k == node:
                continue
            cand = worst(k, depth + 1)
            if cand[0] > best[0]:
                best = cand
        res = (own + best[0], (own if mine else 0) + best[1],
               [f"{short(node)} ({own} B{'' if mine else ', lib'})"] + best[2])
        memo[node] = res
        return res

    total, own, path = worst(root)
    return {"stack": total, "stack_own": own, "path": path}


_SOFT_DOUBLE = re.compile(r"__aeabi_(?:d\w+|[ui]?l2d|f2d|d2f)")


def build_arm(generated: str | Path, build_dir: str | Path,
              codegen_dir: str | Path | None = None) -> dict[str, ArmBuild]:
    """Run ``make arm`` and collect sizes, stack and soft-double imports.

    Parameters
    ----------
    generated : path
        Generated directory (``GEN``).
    build_dir : path
        Build directory (``BUILD``).
    codegen_dir : path, optional
        Directory of the Makefile (default :func:`default_codegen_dir`).

    Returns
    -------
    dict
        ``"double"`` and ``"single"`` → :class:`ArmBuild`.
    """
    cg = Path(codegen_dir) if codegen_dir else default_codegen_dir()
    gen, build = Path(generated).resolve(), Path(build_dir).resolve()
    p = subprocess.run(["make", "-C", str(cg), "arm", f"GEN={gen}", f"BUILD={build}"],
                       capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"make arm failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    out = {}
    for precision, sub, unit, prefix in (("double", "arm-double", "fl_firmware", "fl"),
                                         ("single", "arm-single", "fl_firmware_f32", "fl32")):
        d = build / sub
        sizes = _sizes("arm-none-eabi-size",
                       [d / f"{unit}.o", d / "arm_learning.elf", d / "arm_experience.elf"])
        nm = subprocess.run(["arm-none-eabi-nm", "-u", str(d / f"{unit}.o")],
                            capture_output=True, text=True, check=True).stdout
        soft = sorted({m.group(0) for m in _SOFT_DOUBLE.finditer(nm)})
        images = {}
        for mode in ("learning", "experience"):
            s = sizes[f"arm_{mode}.elf"]
            st = stack_report(f"{prefix}_step_{mode}_1", [d / f"{unit}.ci", d / f"arm_{mode}.ci"],
                              d / f"arm_{mode}.elf")
            images[mode] = {**s, "flash": s["text"] + s["data"], "ram": s["data"] + s["bss"],
                            "stack": st["stack"], "stack_own": st["stack_own"],
                            "stack_path": st["path"]}
        out[precision] = ArmBuild(precision, sizes[f"{unit}.o"], images, soft, p.stdout)
    return out
