"""Processor-in-the-loop: one agent's generated firmware step on an emulated Cortex-M.

:func:`run_pil` replays one agent's step inputs, recorded in a closed loop on the host
(:mod:`~formlearn_sym.deploy.pil_trace`), on three builds of the same generated C and the
same harness (:mod:`~formlearn_sym.deploy.pil_build`): the target image on QEMU, the host
build of the same precision and the host build in double precision. Each build carries
its own state (χ̂, Â, Ŵ) from step to step, and the outputs are compared step by step:

* target vs host, same precision: the outputs that do not pass through the math library
  (:data:`MATH_FREE`: χ̂, Â, the message, z1) must be equal bit for bit; τ (sin, cos of
  ψ and exp through S(ν)) and Ŵ (exp through S(ν)) differ in the last bits, because
  newlib's exp/sin/cos are not glibc's, and must stay within :data:`BOUNDS`;
* target vs the double host build: the accuracy of the precision (reported, not checked).

The step clock is SysTick under QEMU's ``-icount shift=0`` (1 instruction = 1 ns of
virtual time): instructions per step, quantized to one tick (40 instructions at the
boards' 25 MHz); the mean over many steps is exact to well under a tick.
"""

from __future__ import annotations

import dataclasses
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .pil_build import (APT_PACKAGES, PIL_TARGETS, PilError, build_host, build_target,
                        image_size, render_harness, run_host, run_target, tools_missing)
from .pil_trace import (FILE_IN, FILE_OUT, FILE_TICKS, read_outputs, read_ticks,
                        record_trace, step_signature, write_inputs)

__all__ = ["PilSettings", "OutputComparison", "PilResult", "PilError", "run_pil",
           "compare_outputs",
           "MATH_FREE", "BOUNDS",
           "PRECISIONS", "STARTS", "MAX_STEPS"]

#: Outputs computed without the math library: equal bit for bit on every IEEE build.
MATH_FREE = ("chi_hat_next", "A_hat_next", "msg", "z1")
#: Normwise relative bound per step, target vs host of the same precision, of the outputs
#: that pass through exp/sin/cos: the tolerances of the C tests against CasADi.
BOUNDS = {"double": 1e-12, "single": 1e-5}
PRECISIONS = ("single", "double")
#: Where the recorded closed loop starts: the converged formation (exact observers, the
#: learned weights) or the scenario's own initial state (observers at zero, Ŵ = 0).
STARTS = ("orbit", "scenario")
MAX_STEPS = 100_000


@dataclass(frozen=True)
class PilSettings:
    """What a PIL run does.

    Attributes
    ----------
    target : str
        A key of :data:`~formlearn_sym.deploy.pil_build.PIL_TARGETS` (default ``qemu-m4``).
    precision : {"single", "double"}
        Which firmware unit runs (default ``single``: the M4F's FPU is single precision).
    mode : {"learning", "experience"}
        Step (16)(17) or (27) (default learning).
    agent : int
        Agent id (default 1).
    steps : int
        Number of steps, 1 … :data:`MAX_STEPS` (default 1000: 10 s at 100 Hz).
    h : float
        Sample period in seconds (default 0.01).
    start : {"orbit", "scenario"}
        See :data:`STARTS` (default ``orbit``).
    timeout_s : float
        Limit of each build's run (default 600 s).
    """

    target: str = "qemu-m4"
    precision: str = "single"
    mode: str = "learning"
    agent: int = 1
    steps: int = 1000
    h: float = 0.01
    start: str = "orbit"
    timeout_s: float = 600.0

    def check(self) -> None:
        """Raise :class:`PilError` naming the field and the rule it breaks."""
        rules = [
            ("target", self.target in PIL_TARGETS, f"one of {sorted(PIL_TARGETS)}"),
            ("precision", self.precision in PRECISIONS, f"one of {PRECISIONS}"),
            ("mode", self.mode in ("learning", "experience"), "learning or experience"),
            ("steps", isinstance(self.steps, int) and 1 <= self.steps <= MAX_STEPS,
             f"an integer from 1 to {MAX_STEPS}"),
            ("h", np.isfinite(self.h) and 0 < self.h <= 1.0, "a period in (0, 1] s"),
            ("start", self.start in STARTS, f"one of {STARTS}"),
            ("timeout_s", np.isfinite(self.timeout_s) and self.timeout_s > 0, "positive"),
        ]
        for name, ok, rule in rules:
            if not ok:
                option = "timeout" if name == "timeout_s" else name
                raise PilError(f"{name} (--{option}) must be {rule}, got {getattr(self, name)!r}")


@dataclass
class OutputComparison:
    """One output of the step, compared over all steps.

    Attributes
    ----------
    bitwise : bool
        Equal bit for bit at every step.
    steps_equal : int
        Steps at which it is equal bit for bit.
    max_abs : float
        Max over steps of ‖Δ‖∞.
    max_rel : float
        Max over steps of ‖Δ‖∞ / ‖reference‖∞ (normwise relative; 0/0 counts 0).
    """

    bitwise: bool
    steps_equal: int
    max_abs: float
    max_rel: float


@dataclass
class PilResult:
    """What :func:`run_pil` measured.

    Attributes
    ----------
    settings : PilSettings
    step : str
        C name of the step.
    machine, description : str
        The QEMU machine and the processor.
    image : dict
        ``text``, ``data``, ``bss`` of the target image (harness included).
    instructions : dict
        ``mean``, ``min``, ``max`` per step, ``per_tick`` (from the calibration).
    vs_host : dict of str to OutputComparison
        Target vs the host build of the same precision.
    vs_double : dict of str to OutputComparison
        Target vs the double-precision host build.
    bounds_ok : bool
        :data:`MATH_FREE` bit for bit and the other outputs within :data:`BOUNDS`.
    """

    settings: PilSettings
    step: str
    machine: str
    description: str
    image: dict
    instructions: dict
    vs_host: dict[str, OutputComparison]
    vs_double: dict[str, OutputComparison]
    bounds_ok: bool
    ticks: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    def to_json(self) -> dict:
        """A JSON-ready dict (the ``--json`` output)."""
        return {
            "settings": dataclasses.asdict(self.settings), "step": self.step,
            "machine": self.machine, "description": self.description, "image": self.image,
            "instructions_per_step": self.instructions,
            "bound_rel": BOUNDS[self.settings.precision], "math_free": list(MATH_FREE),
            "vs_host": {k: dataclasses.asdict(v) for k, v in self.vs_host.items()},
            "vs_double_host": {k: dataclasses.asdict(v) for k, v in self.vs_double.items()},
            "bounds_ok": self.bounds_ok,
        }

    def summary(self) -> str:
        """Human-readable lines (the command's output without ``--json``)."""
        s, ins, im = self.settings, self.instructions, self.image
        lines = [f"{self.step} on {self.description}: {s.steps} steps, h = {s.h:g} s, "
                 f"from {'the converged formation' if s.start == 'orbit' else 'the scenario start'}",
                 f"  instructions per step: mean {ins['mean']:,.0f} (min {ins['min']:,}, "
                 f"max {ins['max']:,}; 1 tick = {ins['per_tick']:g} instructions)",
                 f"  image: text {im['text']:,} B, data {im['data']:,} B, bss {im['bss']:,} B",
                 f"  {'output':14s} {'vs host ' + s.precision:>28s}   {'vs host double':>22s}"]
        for name, c in self.vs_host.items():
            d = self.vs_double[name]
            same = "bit for bit" if c.bitwise else f"{c.max_abs:9.2e} (rel {c.max_rel:8.2e})"
            lines.append(f"  {name:14s} {same:>28s}   {d.max_abs:9.2e} (rel {d.max_rel:8.2e})")
        verdict = "PASS" if self.bounds_ok else "FAIL"
        lines.append(f"  {verdict}: {', '.join(MATH_FREE)} bit for bit; the others within "
                     f"{BOUNDS[s.precision]:g} (normwise relative) of the host build")
        return "\n".join(lines)


def compare_outputs(got: dict[str, np.ndarray],
                    ref: dict[str, np.ndarray]) -> dict[str, OutputComparison]:
    """Per output, ``got`` against ``ref`` (both ``{name: (steps, size) array}``)."""
    out = {}
    for name, g in got.items():
        r = ref[name]
        diff = np.abs(g - r).max(axis=1)
        scale = np.abs(r).max(axis=1)
        rel = np.where(scale > 0, diff / np.where(scale > 0, scale, 1.0),
                       np.where(diff > 0, np.inf, 0.0))
        # bit patterns (float32 outputs are widened exactly): -0.0 differs from 0.0
        eq = np.all(np.ascontiguousarray(g, np.float64).view(np.uint64)
                    == np.ascontiguousarray(r, np.float64).view(np.uint64), axis=1)
        out[name] = OutputComparison(bool(eq.all()), int(eq.sum()), float(diff.max()),
                                     float(rel.max()))
    return out


def _unit(precision: str) -> tuple[str, str, str, type]:
    """(C prefix, unit, API header, numpy real) of a precision."""
    if precision == "double":
        return "fl", "fl_firmware", "formlearn_fw.h", np.float64
    return "fl32", "fl_firmware_f32", "formlearn_fw_f32.h", np.float32


def run_pil(generated: str | Path, settings: PilSettings = PilSettings(),
            work_dir: str | Path | None = None) -> PilResult:
    """Run one agent's firmware step on the emulated target and compare with the host.

    Parameters
    ----------
    generated : path
        A folder written by ``formlearn codegen`` (its manifest names the scenario;
        the experience step needs its ``weights.npz``).
    settings : PilSettings
    work_dir : path, optional
        Where the builds and files go (kept; objects of unchanged sources are reused by
        the next run); default a temporary folder, removed after.

    Raises
    ------
    PilError
        Bad settings, a missing tool or package, a build or run that failed.
    OutputError
        ``work_dir`` is in use by another run.
    """
    settings.check()
    loaded = _load(Path(generated), settings)
    target = PIL_TARGETS[settings.target]
    missing = tools_missing(target)
    if missing:
        raise PilError(f"--target {target.name} needs {', '.join(missing)} (Debian: apt-get "
                       f"install {' '.join(APT_PACKAGES)})")
    if work_dir is None:
        with tempfile.TemporaryDirectory(prefix="formlearn-pil-") as tmp:
            return _run(Path(generated), loaded, settings, Path(tmp))
    from ..outdir import OutputLock

    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    with OutputLock(work, "formlearn pil"):  # one run at a time writes the files there
        return _run(Path(generated), loaded, settings, work)


def _load(generated: Path, settings: PilSettings):
    """Scenario, weights and manifest of a generated folder, checked."""
    from ..export.codegen import load_generated

    if not (generated / "manifest.json").is_file():
        raise PilError(f"--generated {generated}: no manifest.json (a folder written by "
                       f"`formlearn codegen` is needed)")
    try:
        scenario, W, manifest = load_generated(generated)
        built_for = manifest["scenario"]["structure_hash"]
        functions = manifest["functions"]
    except (ValueError, KeyError, TypeError, OSError) as exc:
        raise PilError(f"--generated {generated}: unreadable manifest.json ({exc})") from None
    if built_for != scenario.structure_hash():
        raise PilError(f"--generated {generated} was generated for scenario hash {built_for}, "
                       f"the scenario it names now has {scenario.structure_hash()}: "
                       f"regenerate it (formlearn codegen ... --force)")
    ids = [a.id for a in scenario.agents]
    if settings.agent not in ids:
        raise PilError(f"agent must be one of the scenario's agent ids {ids}, got {settings.agent}")
    if settings.mode == "experience" and W is None:
        raise PilError(f"mode experience needs weights: {generated} was generated without "
                       f"--weights")
    return scenario, W, functions


def _signature(functions: dict, name: str):
    try:
        return step_signature(name, functions[name])
    except (KeyError, ValueError) as exc:
        raise PilError(f"manifest.json has no usable entry for {name} ({exc})") from None


def _read(reader, *args):
    """A harness's output file, or PilError if it is not complete (a run cut short)."""
    try:
        return reader(*args)
    except (OSError, ValueError) as exc:
        raise PilError(f"the harness's output is incomplete: {exc}") from None


def _run(generated: Path, loaded: tuple, s: PilSettings, work: Path) -> PilResult:
    from ..export.build import build_shared
    from ..export.sil import FirmwareLibrary, on_orbit_initial

    scenario, W, functions = loaded
    step = f"step_{s.mode}_{s.agent}"
    lib = FirmwareLibrary(build_shared(generated, ["fl_firmware"]), "double")
    initial = on_orbit_initial(scenario, W) if s.start == "orbit" else None
    trace = record_trace(scenario, lib, _signature(functions, f"fl_{step}"), s.agent, s.mode,
                         s.h, s.steps, initial)
    outputs, sizes, ticks, cal = {}, {}, None, (0, 1)
    for precision in dict.fromkeys([s.precision, "double"]):
        prefix, unit, header, real = _unit(precision)
        sig = _signature(functions, f"{prefix}_{step}")
        d = work / precision
        d.mkdir(parents=True, exist_ok=True)
        harness = render_harness(sig.template_context(), header, d / "pil_harness.c")
        write_inputs(d / FILE_IN, trace, sig, real)
        run_host(build_host(generated, unit, harness, d), d, s.timeout_s)
        outputs[("host", precision)] = _read(read_outputs, d / FILE_OUT, sig, s.steps, real)
        if precision == s.precision:
            elf = build_target(generated, unit, harness, PIL_TARGETS[s.target], d)
            sizes = image_size(elf)
            run_target(elf, PIL_TARGETS[s.target], d, s.timeout_s)
            outputs["target"] = _read(read_outputs, d / FILE_OUT, sig, s.steps, real)
            ticks, *cal = _read(read_ticks, d / FILE_TICKS, s.steps)
    if cal[1] <= 0:
        raise PilError("the step clock did not run (SysTick calibration counted no ticks)")
    per_tick = cal[0] / cal[1]
    vs_host = compare_outputs(outputs["target"], outputs[("host", s.precision)])
    vs_double = compare_outputs(outputs["target"], outputs[("host", "double")])
    ok = all(vs_host[n].bitwise for n in MATH_FREE if n in vs_host) and \
        all(c.max_rel <= BOUNDS[s.precision] for c in vs_host.values())
    ins = ticks * per_tick
    t = PIL_TARGETS[s.target]
    return PilResult(s, f"{_unit(s.precision)[0]}_{step}", t.machine, t.description, sizes,
                     {"mean": float(ins.mean()), "min": int(round(ins.min())),
                      "max": int(round(ins.max())), "per_tick": per_tick},
                     vs_host, vs_double, ok, ticks)
