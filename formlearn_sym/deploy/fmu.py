"""``formlearn codegen ... --fmu``: FMI co-simulation units of the generated firmware and plants.

For every agent i of a generation (a folder ``formlearn codegen`` wrote) this builds

* ``agent_<i>.fmu``: the firmware step ``fl_step_learning_<i>`` (and
  ``fl_step_experience_<i>`` with weights) as a co-simulation FMU: modelDescription.xml,
  ``binaries/linux64/agent_<i>.so`` (the generated ``fl_firmware.c``, compiled with the SIL's
  flags, and the wrapper of :mod:`~formlearn_sym.deploy.fmu_render`), and
  ``resources/W0.bin``, Ŵ_i at the start (the knowledge W̄_i with ``--weights``, else zeros:
  1,536 little-endian doubles for the 8×8×8 lattice, column-major N_n×3);
* ``plant_<i>.fmu``: the generated plant (1) ``fl_plant_<i>`` (``fl_blocks.c``), RK4 over
  each communication step (calm sea only: a scenario with a current, waves or thruster
  rate limits gets agent FMUs and no plant FMUs).

FMI 2.0 units go to ``DIR/fmu/``, FMI 3.0 units (array variables) to ``DIR/fmu/fmi3/``.
The units are staged inside the folder and moved in when all are built, under the
folder's lock. Each binary exports the FMI functions only (a linker version script), so
several FMUs load into one process without their firmware symbols meeting.

The modes a master needs (parameter ``feedthrough``) are described in docs/export.md
("FMI co-simulation units").
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ExitCode, FormlearnError, OutputError
from .fmi_model import DEFAULT_SAMPLE_PERIOD, DEFAULT_SUBSTEPS, FmuModel, agent_model, plant_model
from .fmu_render import render_model_description, render_wrapper

__all__ = ["FmuError", "FmuSet", "fmi_headers", "binary_platform", "build_fmus", "add_fmu_arguments",
           "codegen_fmu_command"]

#: FMI versions :func:`build_fmus` knows, and the sub-folder of ``DIR/fmu`` each goes to.
FMI_FOLDERS = {"2": ".", "3": "fmi3"}


class FmuError(FormlearnError):
    """An FMU cannot be built: no FMI headers, not a generation, a compiler failure."""


@dataclass(frozen=True)
class FmuSet:
    """The FMUs one build wrote.

    Attributes
    ----------
    folder : Path
        ``DIR/fmu``.
    agents, plants : dict
        ``{fmi version: [path of agent_<i>.fmu (or plant_<i>.fmu), ...]}`` in agent order.
    plants_skipped : str or None
        Why no plant FMU was built (a sea the RK4 plant does not model), else None.
    sizes : dict
        File name (relative to ``folder``) -> bytes.
    """

    folder: Path
    agents: dict
    plants: dict
    plants_skipped: str | None = None
    sizes: dict = field(default_factory=dict)


def fmi_headers(version: str = "2") -> Path:
    """The folder of the FMI headers (``fmi2Functions.h`` ...) that fmpy ships.

    Raises
    ------
    FmuError
        If fmpy is not installed (the ``deploy`` extra).
    """
    spec = importlib.util.find_spec("fmpy")
    if spec is None or spec.origin is None:
        raise FmuError("--fmu needs the FMI headers of fmpy: pip install 'formlearn_sym[deploy]'")
    d = Path(spec.origin).parent / "c-code"
    if not (d / f"fmi{version}Functions.h").is_file():
        raise FmuError(f"fmpy at {d.parent} has no fmi{version}Functions.h")
    return d


def _parallel(cmds: list[list[str]]) -> None:
    """Run the compiler commands, as many at a time as there are cores; the first failure raises."""
    width = max(1, os.cpu_count() or 1)
    for k in range(0, len(cmds), width):
        try:
            procs = [(c, subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
                     for c in cmds[k:k + width]]
        except OSError as exc:
            raise FmuError(f"cannot run the C compiler {cmds[k][0]!r}: {exc.strerror or exc}") from None
        errors = []
        for c, p in procs:
            out, _ = p.communicate()
            if p.returncode != 0:
                errors.append(f"$ {' '.join(c)}\n{out[-3000:]}")
        if errors:
            raise FmuError("the C build of an FMU failed:\n" + "\n".join(errors))


def _objects(gen: Path, units: list[str], tmp: Path) -> dict[str, Path]:
    """The generated units compiled once, with the flags of the SIL's host build
    (:func:`~formlearn_sym.export.build.build_shared`): the same object code, so the same bits."""
    from ..export.build import BuildError, compile_objects

    try:
        objs = compile_objects([gen / f"{u}.c" for u in units], tmp, ["-O2", "-fPIC"])
    except BuildError as exc:
        raise FmuError(f"the generated C does not compile:\n{exc}") from None
    return dict(zip(units, objs))


@dataclass
class _Job:
    """One FMU to build: its model, FMI version, firmware object and resources."""

    model: FmuModel
    version: str
    objects: list[Path]
    resources: dict[str, bytes]
    token: str
    src: Path
    so: Path


def _build_binaries(jobs: list[_Job], headers: dict[str, Path], gen: Path, tmp: Path) -> None:
    """Every job's wrapper rendered, compiled (strict flags) and linked with its firmware
    object; only the FMI functions are exported (a linker version script)."""
    from ..export.build import STRICT_FLAGS, cc

    maps = {}
    for v in {j.version for j in jobs}:
        maps[v] = tmp / f"exports{v}.map"
        maps[v].write_text(f"{{ global: fmi{v}*; local: *; }};\n")
    for j in jobs:
        j.src.write_text(render_wrapper(j.model, j.token, j.version))
    _parallel([[cc(), *STRICT_FLAGS, "-O2", "-fPIC", f"-I{headers[j.version]}", f"-I{gen}", "-c",
                str(j.src), "-o", str(j.src.with_suffix(".o"))] for j in jobs])
    _parallel([[cc(), "-shared", str(j.src.with_suffix(".o")), *map(str, j.objects), "-o",
                str(j.so), "-lm", f"-Wl,--version-script={maps[j.version]}"] for j in jobs])


def _zip(path: Path, members: dict[str, bytes]) -> None:
    """A deterministic zip (fixed dates, sorted names, deflated)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(members):
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
            zf.writestr(info, members[name])


def _w0_bytes(W: np.ndarray | None, k: int, n_neurons: int) -> bytes:
    Wi = np.zeros((n_neurons, 3)) if W is None else np.asarray(W[k], float)
    return np.asarray(Wi, "<f8").ravel(order="F").tobytes()


def binary_platform(version: str) -> str:
    """The ``binaries/`` folder of this host for FMI ``version`` (``linux64`` / ``x86_64-linux``).

    Raises
    ------
    FmuError
        On a host the builder does not target (it builds Linux shared libraries with gcc).
    """
    import platform

    machine = platform.machine().lower()
    if not sys.platform.startswith("linux") or machine not in ("x86_64", "amd64", "aarch64", "arm64"):
        raise FmuError(f"the FMU builder targets Linux on x86-64 or aarch64, this is "
                       f"{sys.platform} on {machine}")
    if machine in ("x86_64", "amd64"):
        return "linux64" if version == "2" else "x86_64-linux"
    return "aarch64-linux"


def _package(j: _Job, out: Path) -> None:
    """The .fmu of a built job: modelDescription.xml, the binary, the resources."""
    plat = binary_platform(j.version)
    members = {"modelDescription.xml": render_model_description(j.model, j.token, j.version).encode(),
               f"binaries/{plat}/{j.model.identifier}.so": j.so.read_bytes()}
    members.update({f"resources/{k}": v for k, v in j.resources.items()})
    _zip(out, members)


def build_fmus(directory: str | Path, out: str | Path | None = None, versions=("2",),
               h: float = DEFAULT_SAMPLE_PERIOD, substeps: int = DEFAULT_SUBSTEPS) -> FmuSet:
    """Build the agent and plant FMUs of a generation.

    Parameters
    ----------
    directory : str or Path
        A folder ``formlearn codegen`` wrote (its manifest names the scenario and weights).
    out : str or Path, optional
        Where the units go (default ``directory/fmu``); FMI 3.0 in its ``fmi3/``.
    versions : sequence of {"2", "3"}
    h : float
        Default sample period of the agents (parameter ``h``, DefaultExperiment stepSize).
    substeps : int
        Default RK4 substeps of the plants per communication step.

    Returns
    -------
    FmuSet

    Raises
    ------
    FmuError
        No FMI headers (fmpy absent), not a generation, or the C build failed.
    OutputError
        The output folder cannot be used.
    """
    from ..export.codegen import load_generated
    from ..outdir import OutputLock, new_staging_dir, prepare_output_dir, remove_stale_staging

    gen = Path(directory)
    if not (gen / "manifest.json").is_file():
        raise FmuError(f"{gen} is not a generation (no manifest.json; run formlearn codegen first)")
    bad = [v for v in versions if v not in FMI_FOLDERS]
    if bad or not versions:
        raise FmuError(f"FMI versions must be among {sorted(FMI_FOLDERS)}, got {list(versions)}")
    if not (h > 0 and np.isfinite(h)) or int(substeps) < 1:
        raise FmuError("the sample period must be positive and finite and substeps at least 1")
    headers = {v: fmi_headers(v) for v in versions}
    for v in versions:
        binary_platform(v)
    try:
        scenario, W, manifest = load_generated(gen)
    except (OSError, ValueError, KeyError) as exc:
        raise FmuError(f"cannot read the generation in {gen}: {exc}") from None
    skipped = None
    if scenario.time_varying or scenario.rate_limited:
        skipped = ("the plant FMUs integrate the calm-sea plant (1); this scenario has a current, "
                   "waves or thruster rate limits")
    agents = [agent_model(scenario, a.id, manifest, h) for a in scenario.agents]
    plants = [] if skipped else [plant_model(scenario, a.id, h, substeps) for a in scenario.agents]
    fmu_dir = prepare_output_dir(Path(out) if out is not None else gen / "fmu", "FMU folder")
    with OutputLock(fmu_dir, "formlearn codegen --fmu"):
        remove_stale_staging(fmu_dir)
        stage = new_staging_dir(fmu_dir)
        try:
            built = _build_all(gen, stage, versions, headers, agents, plants, W, scenario)
            return _commit(fmu_dir, stage, built, skipped)
        finally:
            shutil.rmtree(stage, ignore_errors=True)


def _build_all(gen, stage, versions, headers, agents, plants, W, scenario):
    """Every unit into ``stage``; returns {(version, kind): [names]} relative to the FMU folder."""
    import hashlib

    try:
        tmp = Path(tempfile.mkdtemp(prefix="fmu-", dir=stage))
        objs = _objects(gen, ["fl_firmware", "fl_blocks"], tmp)
    except OSError as exc:
        raise OutputError(f"cannot build the FMUs in {stage}: {exc.strerror or exc}") from None
    sha = {u: hashlib.sha256((gen / f"{u}.c").read_bytes()).digest() for u in objs}
    jobs, names = [], {}
    for v in versions:
        (stage / FMI_FOLDERS[v]).mkdir(exist_ok=True)
        for kind, models, unit in (("agent", agents, "fl_firmware"), ("plant", plants, "fl_blocks")):
            names[(v, kind)] = []
            for k, m in enumerate(models):
                res = {"W0.bin": _w0_bytes(W, k, scenario.lattice.size)} if kind == "agent" else {}
                stem = tmp / f"{m.identifier}_fmi{v}"
                jobs.append(_Job(m, v, [objs[unit]], res, m.token(sha[unit]), stem.with_suffix(".c"),
                                 stem.with_suffix(".so")))
                names[(v, kind)].append(str(Path(FMI_FOLDERS[v]) / f"{m.identifier}.fmu"))
    _build_binaries(jobs, headers, gen, tmp)
    for j in jobs:
        _package(j, stage / FMI_FOLDERS[j.version] / f"{j.model.identifier}.fmu")
    shutil.rmtree(tmp, ignore_errors=True)
    return names


def _commit(fmu_dir: Path, stage: Path, built: dict, skipped: str | None) -> FmuSet:
    """Move the staged units in (sub-folders created), return what was written."""
    agents, plants, sizes = {}, {}, {}
    for (v, kind), names in built.items():
        paths = []
        for name in names:
            dst = fmu_dir / name
            dst.parent.mkdir(exist_ok=True)
            os.replace(stage / name, dst)
            rel = str(Path(name))
            sizes[rel] = dst.stat().st_size
            paths.append(dst)
        (agents if kind == "agent" else plants)[v] = paths
    return FmuSet(fmu_dir, agents, plants, skipped, sizes)


# ----------------------------------------------------------------------------- CLI

def add_fmu_arguments(parser: argparse.ArgumentParser) -> None:
    """``--fmu [2|3|all]`` and ``--fmu-step H`` on ``formlearn codegen``."""
    parser.add_argument("--fmu", nargs="?", const="2", default=None, choices=("2", "3", "all"),
                        help="also build FMI co-simulation units of every agent's firmware step "
                             "and plant in OUT/fmu/ (FMI 2.0; 3: FMI 3.0 in OUT/fmu/fmi3/; all: "
                             "both); needs the deploy extra (fmpy's FMI headers) and gcc")
    parser.add_argument("--fmu-step", type=float, default=DEFAULT_SAMPLE_PERIOD, metavar="H",
                        help=f"default sample period of the agent FMUs, s (default {DEFAULT_SAMPLE_PERIOD})")


def codegen_fmu_command(args: argparse.Namespace) -> int:
    """``formlearn codegen``, then (with ``--fmu``) :func:`build_fmus` on its output folder."""
    from ..export.codegen import codegen_command

    if getattr(args, "fmu", None) is not None:
        try:  # before generating: a missing extra or a bad step is reported without writing anything
            if not (np.isfinite(args.fmu_step) and args.fmu_step > 0):
                raise FmuError(f"--fmu-step must be a positive number of seconds, got {args.fmu_step:g}")
            for v in ("2", "3") if args.fmu == "all" else (args.fmu,):
                fmi_headers(v)
        except FmuError as exc:
            print(f"formlearn codegen: error: {exc}", file=sys.stderr)
            return ExitCode.BAD_INPUT
    rc = codegen_command(args)
    if rc != ExitCode.OK or getattr(args, "fmu", None) is None:
        return rc
    versions = ("2", "3") if args.fmu == "all" else (args.fmu,)
    try:
        res = build_fmus(args.out, versions=versions, h=args.fmu_step)
    except (FmuError, OutputError) as exc:
        print(f"formlearn codegen: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    for v in versions:
        n_a, n_p = len(res.agents.get(v, [])), len(res.plants.get(v, []))
        size = sum(s for k, s in res.sizes.items() if Path(k).parent == Path(FMI_FOLDERS[v]))
        print(f"  fmu: {n_a} agent + {n_p} plant FMI {v}.0 co-simulation units in "
              f"{res.folder / FMI_FOLDERS[v]}/ ({size / 1e3:.0f} kB)")
    if res.plants_skipped:
        print(f"  fmu: no plant units: {res.plants_skipped}")
    return ExitCode.OK
