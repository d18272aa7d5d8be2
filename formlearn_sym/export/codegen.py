"""``formlearn codegen``: generate the embedded C of a scenario, with a manifest.

Pipeline (acados-style: describe → generate → render → build → load):

1. the Functions of :mod:`formlearn_sym.export.firmware` (building blocks and firmware
   steps) are generated with CasADi's C code generator (``with_header``, no ``main``,
   no ``with_mem``) into ``fl_blocks.c/.h`` and ``fl_firmware.c/.h``;
2. a single-precision copy of the firmware, ``fl_firmware_f32.c/.h`` (C names ``fl32_*``),
   is generated with ``casadi_real=float`` and then made single precision on purpose:
   CasADi's option only changes the typedef, so every floating literal gets an ``f``
   suffix and every libm call its ``f`` variant (:func:`to_single_precision`); the build
   proves it with ``-Wdouble-promotion -Wfloat-conversion -Werror`` and, on ARM, by the
   absence of software double routines (``__aeabi_d*``);
3. ``formlearn_fw.h`` / ``formlearn_fw_f32.h`` (scenario constants, slot tables, the
   discretization), ``fl_registry*.c/.h`` (a table of the generated functions for the C
   test driver), rendered from the templates ``formlearn_fw.h.j2`` and ``fl_registry.*.j2``
   (:mod:`formlearn_sym.export.render`), a byte copy of the weights and ``manifest.json``.

Everything is byte-deterministic: no timestamps, sorted JSON, fixed CasADi options; the
output depends only on the CasADi version (recorded, and checked by
:mod:`formlearn_sym.export.freshness`), the scenario and the weights file.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Sequence

import casadi as ca
import numpy as np

from .. import __version__
from ..comms.setup import comms_active, comms_setup
from ..errors import ExitCode, KnowledgeError, OutputError, ScenarioError
from ..learning.knowledge import file_sha256, load_knowledge
from ..outdir import OutputLock, member, new_staging_dir, prepare_output_dir, remove_stale_staging
from ..scenario import Scenario, load_preset, load_scenario
from ..scenario.select import add_scenario_arguments, load_from_args
from ..upper.observer import MESSAGE_SIZE, message_layout
from .firmware import (
    DISCRETIZATION,
    block_functions,
    firmware_functions,
    make_kernels,
    n_slots,
    slot_table,
)
from .render import render
from .wire import wire_manifest, wire_sources

__all__ = [
    "CODEGEN_OPTIONS",
    "MANIFEST_FORMAT",
    "FILE_GROUPS",
    "generate",
    "unit_functions",
    "load_generated",
    "to_single_precision",
    "read_manifest",
    "add_codegen_arguments",
    "codegen_command",
]

#: Options passed to :class:`casadi.CodeGenerator` (recorded in the manifest).
CODEGEN_OPTIONS = {"with_header": True, "with_mem": False, "main": False, "verbose": True,
                   "indent": 2, "casadi_int": "long long int"}
#: Version of the manifest layout.
MANIFEST_FORMAT = 1
#: Suffixes of the files a generation writes (only such files of an old manifest are removed).
GENERATED_SUFFIXES = (".c", ".h", ".json", ".npz")
#: Generated C units and what goes in them.
FILE_GROUPS = {
    "fl_blocks": "building blocks: observer (3)(4), controller (16), adaptation (17), "
                 "constant-weight controller (27) per agent, plant (1) per agent",
    "fl_firmware": "firmware steps per agent (double precision), boot message, virtual leader",
    "fl_firmware_f32": "the firmware in single precision (C names fl32_*)",
}

_MATH_FUNCTIONS = frozenset(
    "exp expm1 log log1p sin cos tan asin acos atan atan2 sinh cosh tanh sqrt cbrt fabs "
    "pow floor ceil fmod fmin fmax copysign erf erfc round trunc hypot".split())

_TOKEN = re.compile(
    r"(?P<comment>/\*.*?\*/|//[^\n]*)"
    r"|(?P<string>\"(?:\\.|[^\"\\])*\")"
    r"|(?P<ident>[A-Za-z_]\w*)"
    r"|(?P<float>(?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?P<suffix>[fFlL]?)"
    r"|(?P<int>\d\w*)",
    re.S,
)


def to_single_precision(source: str) -> str:
    """Make CasADi C generated with ``casadi_real=float`` really single precision.

    Floating literals outside comments and strings get an ``f`` suffix (so ``x*2.5``
    stays in float instead of promoting to double), and calls of libm functions
    (``exp(``, ``sin(`` …) become their float versions (``expf(`` …). Identifiers
    such as ``casadi_expm1`` and integer literals are untouched.
    """

    def repl(m: re.Match) -> str:
        if m.group("float") is not None:
            return m.group("float") + (m.group("suffix") or "f")
        ident = m.group("ident")
        if ident is not None and ident in _MATH_FUNCTIONS:
            rest = source[m.end():m.end() + 40].lstrip()
            if rest.startswith("("):
                return ident + "f"
        return m.group(0)

    return _TOKEN.sub(repl, source)


def _generate_unit(name: str, functions: Sequence[ca.Function], out: Path,
                   options: dict) -> None:
    cg = ca.CodeGenerator(f"{name}.c", dict(options))
    for f in functions:
        cg.add(f)
    cg.generate(str(out) + os.sep)


_SZ = re.compile(r"#define (\w+)_SZ_(ARG|RES|IW|W) (\d+)")


def _work_sizes(header: str) -> dict[str, dict[str, int]]:
    sizes: dict[str, dict[str, int]] = {}
    for fname, kind, val in _SZ.findall(header):
        sizes.setdefault(fname, {})[f"sz_{kind.lower()}"] = int(val)
    return sizes


def _io(f: ca.Function, inputs: bool) -> list[dict]:
    n = f.n_in() if inputs else f.n_out()
    rows = []
    for k in range(n):
        sp = f.sparsity_in(k) if inputs else f.sparsity_out(k)
        rows.append({"name": f.name_in(k) if inputs else f.name_out(k),
                     "shape": [sp.size1(), sp.size2()], "nnz": sp.nnz(), "dense": sp.is_dense()})
    return rows


def _registry(table: str, headers: Sequence[str], names: Sequence[str]) -> tuple[str, str]:
    """``<table>.h`` and ``<table>.c``: the entry points of ``names`` in one C array."""
    data = {"table": table, "guard": f"{table.upper()}_H", "headers": list(headers), "names": list(names)}
    return render("fl_registry.h.j2", **data), render("fl_registry.c.j2", **data)


def c_comment_safe(text: str, limit: int = 200) -> str:
    """User text (a scenario name or path) made safe inside a C ``/* */`` comment.

    Printable ASCII only (others become ``?``), no line breaks, no ``*/`` that would end
    the comment and no ``/*`` that would open another; at most ``limit`` characters.
    """
    t = "".join(c if " " <= c <= "~" else "?" for c in str(text))
    while "*/" in t or "/*" in t:
        t = t.replace("*/", "*_/").replace("/*", "/_*")
    return t if len(t) <= limit else t[: limit - 3] + "..."


def _literals(values, real: str) -> list[str]:
    """C literals of ``values`` in ``real`` precision (shortest round trip, ``f`` for float)."""
    suffix = "f" if real == "float" else ""
    return [f"{float(v)!r}{suffix}" for v in values]


def _api_header(scenario: Scenario, prefix: str, unit: str, sizes: dict, names: Sequence[str],
                source: dict, weights_sha: str | None) -> str:
    """``formlearn_fw.h`` (``prefix`` ``fl``) or ``formlearn_fw_f32.h`` (``fl32``) of ``unit``."""
    K = n_slots(scenario)
    real = "float" if prefix == "fl32" else "double"
    agents = []
    for a in scenario.agents:
        nodes, weights = slot_table(scenario, a.id)
        agents.append({"id": a.id, "slot_nodes": nodes, "slot_weights": _literals(weights, real),
                       "eta0": _literals(a.eta0, real), "nu0": _literals(a.nu0, real)})
    return render(
        "formlearn_fw.h.j2", P=prefix.upper(), prefix=prefix, unit=unit, real=real,
        scenario_name=c_comment_safe(repr(scenario.name)), source=c_comment_safe(_source_text(source)),
        structure_hash=scenario.structure_hash(), casadi_version=ca.__version__,
        weights_sha=weights_sha[:16] if weights_sha else None,
        anti_windup=scenario.actuators.anti_windup, rate_limited=scenario.rate_limited,
        discretization=DISCRETIZATION.rstrip("\n").split("\n"),
        message={k: [v.start, v.stop - 1] for k, v in message_layout().items()},
        n_agents=scenario.n_agents, n_slots=K, msg_size=MESSAGE_SIZE,
        n_neurons=scenario.lattice.size, w_size=3 * scenario.lattice.size,
        agents=agents, chi0=_literals(scenario.leader.chi0, real),
        max_sizes={kind: max(sizes[n][f"sz_{kind}"] for n in names) for kind in ("arg", "res", "iw", "w")})


def _source_text(source: dict) -> str:
    if "preset" in source:
        return f"preset {source['preset']}"
    return f"scenario file {source.get('file')}"


def unit_functions(scenario: Scenario, W_bar: np.ndarray | None) -> dict[str, list[ca.Function]]:
    """The Functions of each generated unit (:data:`FILE_GROUPS`), by unit name."""
    kern = make_kernels(scenario, "fl")
    return {
        "fl_blocks": block_functions(scenario, W_bar, kern),
        "fl_firmware": firmware_functions(scenario, W_bar, "fl", kern),
        "fl_firmware_f32": firmware_functions(scenario, W_bar, "fl32", make_kernels(scenario, "fl32")),
    }


def load_generated(directory: str | Path) -> tuple[Scenario, np.ndarray | None, dict]:
    """Scenario, weights and manifest a generated directory was made from.

    The scenario is reloaded from the preset or file the manifest names, the weights
    from the directory's ``weights.npz``.
    """
    d = Path(directory)
    manifest = read_manifest(d)
    src = manifest["scenario"]
    scenario = load_preset(src["preset"]) if "preset" in src else load_scenario(src["file"])
    W = load_knowledge(d / manifest["weights"]["file"], scenario) if manifest["weights"] else None
    return scenario, W, manifest


def generate(scenario: Scenario, out_dir: str | Path, weights: str | Path | None = None,
             source: dict | None = None, accept_foreign: bool = False,
             wire: bool | None = None) -> dict:
    """Generate the C of ``scenario`` into ``out_dir``; return the manifest.

    Parameters
    ----------
    scenario : Scenario
    out_dir : str or Path
        Created if missing; files of a previous manifest there are replaced.
    weights : str or Path, optional
        Knowledge file (``W_bar``). Without it the experience variants (27) are omitted.
    source : dict, optional
        How the scenario was named, recorded for regeneration: ``{"preset": "scaled"}``
        or ``{"file": "path.toml"}``.
    accept_foreign : bool
        Use weights whose provenance names another plant or lattice (see
        :meth:`~formlearn_sym.learning.knowledge.Knowledge.check`).
    wire : bool, optional
        Also emit the message packers ``fl_wire.c/.h`` (:mod:`formlearn_sym.export.wire`,
        in ``comms.format`` with ``[comms.ranges]``) and a ``"wire"`` manifest entry. Default
        (None): emit them when the scenario's ``[comms]`` is not ideal
        (:func:`~formlearn_sym.comms.setup.comms_active`); the presets have no ``[comms]``,
        so their output is unchanged.

    Returns
    -------
    dict
        The manifest, as written to ``out_dir/manifest.json``.

    Raises
    ------
    KnowledgeError
        If the weights do not fit the scenario.
    OutputError
        If ``out_dir`` cannot be used (a file, not writable, full, in use); it is then
        left as it was.
    """
    # the weights are checked first: a refused file leaves no folder behind
    W = load_knowledge(weights, scenario, accept_foreign) if weights is not None else None
    out = prepare_output_dir(out_dir, "codegen output folder")
    source = dict(source or {"preset": scenario.name})

    units = unit_functions(scenario, W)
    opts = {"fl_blocks": dict(CODEGEN_OPTIONS, casadi_real="double"),
            "fl_firmware": dict(CODEGEN_OPTIONS, casadi_real="double"),
            "fl_firmware_f32": dict(CODEGEN_OPTIONS, casadi_real="float")}

    old = _old_manifest(out)
    files = _c_sources(units, opts, scenario)
    sizes = {}
    for unit in units:
        sizes.update(_work_sizes(files[f"{unit}.h"].decode()))
    weights_sha = file_sha256(weights) if weights is not None else None
    fw_names = [f.name() for f in units["fl_firmware"]]
    fw32_names = [f.name() for f in units["fl_firmware_f32"]]
    files["formlearn_fw.h"] = _api_header(scenario, "fl", "fl_firmware", sizes, fw_names,
                                          source, weights_sha).encode()
    files["formlearn_fw_f32.h"] = _api_header(scenario, "fl32", "fl_firmware_f32", sizes,
                                              fw32_names, source, weights_sha).encode()
    double_names = [f.name() for f in units["fl_blocks"]] + fw_names
    rh, rc = _registry("fl_registry", ["fl_blocks.h", "fl_firmware.h"], double_names)
    files["fl_registry.h"], files["fl_registry.c"] = rh.encode(), rc.encode()
    rh, rc = _registry("fl_registry_f32", ["fl_firmware_f32.h"], fw32_names)
    files["fl_registry_f32.h"], files["fl_registry_f32.c"] = rh.encode(), rc.encode()
    wire_entry = _wire_files(scenario, files, wire)
    manifest = _manifest(scenario, source, units, opts, sizes, files, weights_sha)
    if wire_entry is not None:
        manifest["wire"] = wire_entry
    _write_generated(out, files, manifest, Path(weights) if weights is not None else None, old)
    return manifest


def _wire_files(scenario: Scenario, files: dict[str, bytes], wire: bool | None) -> dict | None:
    """Add ``fl_wire.c/.h`` to ``files`` if asked (or, by default, if ``[comms]`` is active)."""
    if wire is None:
        wire = comms_active(scenario)
    if not wire:
        return None
    quant = comms_setup(scenario).quant
    files.update(wire_sources(quant.format, quant.ranges, scenario.name))
    return wire_manifest(quant.format, quant.ranges)


def _c_sources(units: dict[str, list[ca.Function]], opts: dict,
               scenario: Scenario) -> dict[str, bytes]:
    """The .c/.h of every unit, generated by CasADi in a temporary folder; the network
    kernels' bodies replaced by their template's C (:mod:`~formlearn_sym.export.nnkernel`),
    then the float unit made single precision."""
    from .nnkernel import KERNEL_KINDS, substitute_kernels

    files: dict[str, bytes] = {}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            tdir = Path(tmp)
            for unit, funcs in units.items():
                _generate_unit(unit, funcs, tdir, opts[unit])
            for unit in units:
                for ext in (".c", ".h"):
                    text = (tdir / f"{unit}{ext}").read_text()
                    prefix = "fl32" if unit == "fl_firmware_f32" else "fl"
                    if ext == ".c":
                        text = substitute_kernels(text, scenario.lattice,
                                                  {k: f"{prefix}_{k}" for k in KERNEL_KINDS})
                    if unit == "fl_firmware_f32":
                        text = to_single_precision(text)
                    files[f"{unit}{ext}"] = text.encode()
    except OSError as exc:  # the temporary folder is full or not writable
        raise OutputError(f"cannot generate the C in a temporary folder: {exc.strerror or exc}") from None
    return files


def _manifest(scenario: Scenario, source: dict, units: dict, opts: dict, sizes: dict,
              files: dict[str, bytes], weights_sha: str | None) -> dict:
    """``manifest.json``: versions, options, scenario, weights, per-function sizes and I/O, file hashes."""
    functions = {}
    for unit, funcs in units.items():
        for f in funcs:
            functions[f.name()] = {"unit": unit, **sizes[f.name()],
                                   "inputs": _io(f, True), "outputs": _io(f, False)}
    return {
        "format": MANIFEST_FORMAT,
        "generator": f"formlearn_sym {__version__}",
        "casadi_version": ca.__version__,
        "codegen_options": {u: opts[u] for u in units},
        "single_precision": "fl_firmware_f32: casadi_real=float, then every floating literal "
                            "suffixed f and every libm call replaced by its float version",
        "scenario": {**source, "name": scenario.name, "structure_hash": scenario.structure_hash(),
                     "n_agents": scenario.n_agents, "n_neurons": scenario.lattice.size},
        "weights": ({"file": "weights.npz", "sha256": weights_sha} if weights_sha else None),
        "slots": n_slots(scenario),
        "message_layout": {k: [v.start, v.stop] for k, v in message_layout().items()},
        "discretization": DISCRETIZATION.rstrip("\n").split("\n"),
        "units": FILE_GROUPS,
        "kernels": _hand_written(files),
        "functions": functions,
        "files": {k: _sha(v) for k, v in sorted(files.items())},
    }


def _hand_written(files: dict[str, bytes]) -> dict[str, str]:
    """The functions whose C body is a template's, not CasADi's (name → template)."""
    from .nnkernel import KERNEL_KINDS

    out = {}
    for unit, prefix in (("fl_firmware", "fl"), ("fl_firmware_f32", "fl32")):
        text = files.get(f"{unit}.c", b"")
        for kind in KERNEL_KINDS:
            if f"/* {prefix}_{kind}: hand-written".encode() in text:
                out[f"{prefix}_{kind}"] = "formlearn_sym/templates/nn_kernels.c.j2"
    return out


def _old_manifest(out: Path) -> dict | None:
    """The manifest already in ``out``, or None if absent or unreadable (then nothing is deleted)."""
    if not (out / "manifest.json").is_file():
        return None
    try:
        old = read_manifest(out)
        if isinstance(old, dict) and isinstance(old.get("files", {}), dict):
            return old
    except (OSError, ValueError):
        pass
    warnings.warn(f"{out / 'manifest.json'} is unreadable; it is replaced and no older "
                  f"generated file is removed", RuntimeWarning, stacklevel=3)
    return None


def _write_generated(out: Path, files: dict[str, bytes], manifest: dict,
                     weights: Path | None, old: dict | None) -> None:
    """Stage every file inside ``out``, then move them in, the manifest last.

    A full disk fails while staging and leaves ``out`` as it was. Of an older manifest's
    files only plain names inside ``out`` that this generation no longer writes are
    removed: a crafted manifest cannot reach outside the folder.
    """
    with OutputLock(out, "formlearn codegen"):
        remove_stale_staging(out)
        stage = new_staging_dir(out)
        try:
            try:
                for name, data in files.items():
                    (stage / name).write_bytes(data)
                names = list(files)
                if weights is not None:
                    dst = out / "weights.npz"
                    if not (dst.exists() and os.path.samefile(weights, dst)):
                        shutil.copyfile(weights, stage / "weights.npz")
                        names.append("weights.npz")
                (stage / "manifest.json").write_text(
                    json.dumps(manifest, indent=1, sort_keys=True) + "\n")
            except OSError as exc:
                raise OutputError(f"cannot write the generated files into {out}: "
                                  f"{exc.strerror or exc}") from None
            # the old manifest goes first: a crash in between leaves no manifest that
            # claims files it does not describe
            (out / "manifest.json").unlink(missing_ok=True)
            for name in names:
                os.replace(stage / name, out / name)
            for name in (old or {}).get("files", {}):
                p = member(out, name)
                if p is not None and name not in files and p.suffix in GENERATED_SUFFIXES \
                        and p.is_file():
                    p.unlink()
            os.replace(stage / "manifest.json", out / "manifest.json")
        finally:
            shutil.rmtree(stage, ignore_errors=True)


def _sha(data: bytes) -> str:
    import hashlib

    return hashlib.sha256(data).hexdigest()


def read_manifest(directory: str | Path) -> dict:
    """Load ``manifest.json`` of a generated directory."""
    return json.loads((Path(directory) / "manifest.json").read_text())


# ----------------------------------------------------------------------------- CLI

def add_codegen_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``formlearn codegen`` options to ``parser``.

    ``--preset NAME | --scenario FILE`` (default preset ``scaled``), ``--weights FILE``
    (knowledge file; enables the experience firmware (27)), ``--out DIR`` (required),
    ``--force`` (write into a folder git tracks, e.g. the committed ``generated/``, or a
    non-empty folder that holds no formlearn manifest).
    """
    add_scenario_arguments(parser)
    parser.add_argument("--weights", metavar="FILE", default=None,
                        help="knowledge file (.npz with W_bar, from `formlearn run`); "
                             "without it the experience firmware (27) is not emitted")
    parser.add_argument("--accept-foreign-weights", action="store_true",
                        help="use weights learned under another scenario (plant or lattice)")
    parser.add_argument("--out", metavar="DIR", required=True, type=Path,
                        help="output folder (required; files of an earlier generation there "
                             "are replaced)")
    parser.add_argument("--force", action="store_true",
                        help="also write into a folder under version control or one that "
                             "holds other files and no formlearn manifest")
    parser.add_argument("--wire", action=argparse.BooleanOptionalAction, default=None,
                        help="emit the message packers fl_wire.c/.h (comms.format, "
                             "comms.ranges); default: when the scenario's [comms] is not ideal")


def _git_tracked(folder: Path) -> bool:
    """True if git tracks any file of ``folder`` (the committed ``generated/``, say)."""
    import subprocess

    try:
        r = subprocess.run(["git", "-C", str(folder), "ls-files", "--", "."],
                           capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return False
    return r.returncode == 0 and bool(r.stdout.strip())


def _refuse_foreign(out: Path) -> None:
    """Raise OutputError unless ``out`` is new, empty or a formlearn generation not under git."""
    if not out.exists():
        return
    if not out.is_dir():
        raise OutputError(f"--out {out} exists and is not a folder")
    if _git_tracked(out):
        raise OutputError(f"--out {out} holds files under version control (a committed "
                          f"generation?); regenerate it deliberately with --force")
    entries = [p.name for p in out.iterdir() if not p.name.startswith(".")]
    if entries and "manifest.json" not in entries:
        raise OutputError(f"--out {out} is not empty and holds no formlearn manifest.json; "
                          f"refusing to write into a foreign folder (use --force)")


def codegen_command(args: argparse.Namespace) -> int:
    """Run ``formlearn codegen``; return the exit code (0 ok, 2 bad scenario, weights or folder)."""
    out = Path(args.out)
    try:
        scenario = load_from_args(args)
        source = ({"file": str(args.scenario)} if args.scenario is not None
                  else {"preset": args.preset or "scaled"})
        if not args.force:
            _refuse_foreign(out)
        manifest = generate(scenario, out, weights=args.weights, source=source,
                            accept_foreign=getattr(args, "accept_foreign_weights", False),
                            wire=getattr(args, "wire", None))
    except (ScenarioError, KnowledgeError, OutputError) as exc:
        print(f"formlearn codegen: error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    n = len(manifest["functions"])
    print(f"formlearn codegen: {n} functions for scenario {scenario.name!r} "
          f"(hash {manifest['scenario']['structure_hash']}) written to {out}/")
    with_w = manifest["weights"] is not None
    if not with_w:
        print("  note: no --weights given, experience firmware and constant-weight "
              "controller (27) not emitted")
    for unit, text in FILE_GROUPS.items():
        if not with_w:
            text = text.replace(", constant-weight controller (27) per agent", "")
        print(f"  {unit}.c/.h: {text}")
    if manifest.get("wire"):
        w = manifest["wire"]
        print(f"  fl_wire.c/.h: message pack/unpack, {w['format']} "
              f"({w['packet_bytes'][w['format']]} bytes per packet; float64/float32/int16 "
              f"{'/'.join(str(v) for v in w['packet_bytes'].values())})")
    return ExitCode.OK
