"""The input trace of a processor-in-the-loop run, and the files the harness reads and writes.

A trace is what one agent's firmware step saw in a closed loop on the host: the software-
in-the-loop run of the generated double-precision firmware with the CVODES plants
(:func:`~formlearn_sym.export.sil.run_sil`), recorded at the agent's step. It holds the
initial state (χ̂, Â and, learning, Ŵ) and, per step, the inputs from outside the agent
(h, the slot messages and weights, η, ν). Replayed on a build, the step carries its own
state forward: a build that rounds differently drifts in its state, one that rounds the
same gives the same bits at every step.

File layout (:data:`FILE_IN`, :data:`FILE_OUT`, :data:`FILE_TICKS`, native byte order,
reals of the build's precision) is documented in the harness template
(``templates/pil_harness.c.j2``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["FILE_IN", "FILE_OUT", "FILE_TICKS", "STATE_OUTPUTS", "StepSignature", "Trace",
           "step_signature", "record_trace", "write_inputs", "read_outputs", "read_ticks"]

FILE_IN, FILE_OUT, FILE_TICKS = "pil_in.bin", "pil_out.bin", "pil_ticks.bin"
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
#: State inputs of the firmware step and the outputs that carry them to the next step.
STATE_OUTPUTS = {"chi_hat": "chi_hat_next", "A_hat": "A_hat_next", "W": "W_next",
                 "xi": "xi_next"}


@dataclass(frozen=True)
class StepSignature:
    """Inputs and outputs of a firmware step, split into what the harness feeds and keeps.

    Attributes
    ----------
    name : str
        C name of the step, e.g. ``fl32_step_learning_1``.
    arguments : list of (name, size, is_state)
        Every input in the Function's order.
    outputs : list of (name, size, state_input or None)
        Every output in order; ``state_input`` names the input an output feeds next step.
    """

    name: str
    arguments: list[tuple[str, int, bool]]
    outputs: list[tuple[str, int, str | None]]

    @property
    def inputs(self) -> list[tuple[str, int]]:
        """The per-step inputs (from outside the agent), in order."""
        return [(n, s) for n, s, st in self.arguments if not st]

    @property
    def states(self) -> list[tuple[str, int]]:
        """The state inputs, in order."""
        return [(n, s) for n, s, st in self.arguments if st]

    def template_context(self) -> dict:
        """What ``pil_harness.c.j2`` renders."""
        return {
            "step": self.name,
            "arguments": [{"name": n, "size": s, "state": st} for n, s, st in self.arguments],
            "inputs": [{"name": n, "size": s} for n, s in self.inputs],
            "states": [{"name": n, "size": s} for n, s in self.states],
            "outputs": [{"name": n, "size": s, "state": st} for n, s, st in self.outputs],
        }


def step_signature(name: str, entry: dict) -> StepSignature:
    """The :class:`StepSignature` of a firmware step from its manifest entry
    (``manifest["functions"][name]``: ``inputs`` and ``outputs`` with names and shapes)."""
    try:
        ins = [(str(r["name"]), int(r["shape"][0]) * int(r["shape"][1])) for r in entry["inputs"]]
        outs = [(str(r["name"]), int(r["shape"][0]) * int(r["shape"][1])) for r in entry["outputs"]]
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ValueError(f"manifest entry of {name}: no inputs/outputs with names and shapes "
                         f"({exc})") from None
    for n, size in ins + outs:  # the names become C identifiers of the harness
        if not _IDENT.fullmatch(n) or not 0 < size <= 1_000_000:
            raise ValueError(f"manifest entry of {name}: {n!r} of size {size} is not a C "
                             f"identifier with a size from 1 to 1,000,000")
    in_names = {n for n, _ in ins}
    back = {v: k for k, v in STATE_OUTPUTS.items()}
    args = [(n, size, n in STATE_OUTPUTS) for n, size in ins]
    outputs = [(n, size, back[n] if back.get(n) in in_names else None) for n, size in outs]
    return StepSignature(name, args, outputs)


@dataclass
class Trace:
    """One agent's step inputs over a closed loop run on the host.

    Attributes
    ----------
    agent : int
    mode : {"learning", "experience"}
    h : float
    initial : dict of str to ndarray
        The state inputs at step 0 (column-major flattened).
    steps : list of dict of str to ndarray
        Per step, the non-state inputs (flattened).
    """

    agent: int
    mode: str
    h: float
    initial: dict[str, np.ndarray]
    steps: list[dict[str, np.ndarray]] = field(default_factory=list)


class _Recorder:
    """Wraps one agent's step (a :class:`~formlearn_sym.export.sil.CFunction`) to record
    its inputs; the SIL loop calls it exactly as the step."""

    def __init__(self, step, sig: StepSignature, trace: Trace):
        self._step, self._sig, self._trace = step, sig, trace

    def __call__(self, *inputs):
        values = {n: np.asarray(x, float).ravel(order="F").copy()
                  for (n, _, _), x in zip(self._sig.arguments, inputs)}
        if not self._trace.initial:
            self._trace.initial = {n: values[n] for n, _ in self._sig.states}
        self._trace.steps.append({n: values[n] for n, _ in self._sig.inputs})
        return self._step(*inputs)


class _RecordingLibrary:
    """A :class:`~formlearn_sym.export.sil.FirmwareLibrary` whose ``step_<mode>_<agent>``
    records its inputs."""

    def __init__(self, lib, wanted: str, sig: StepSignature, trace: Trace):
        self._lib, self._wanted, self._sig, self._trace = lib, wanted, sig, trace
        self.precision, self.prefix, self.real = lib.precision, lib.prefix, lib.real

    def function(self, name: str):
        f = self._lib.function(name)
        return _Recorder(f, self._sig, self._trace) if name == self._wanted else f


def record_trace(scenario, library, sig: StepSignature, agent: int, mode: str, h: float,
                 steps: int, initial: dict | None = None) -> Trace:
    """Run the SIL for ``steps`` steps and record agent ``agent``'s step inputs.

    Parameters
    ----------
    scenario : Scenario
    library : FirmwareLibrary
        The host build the closed loop runs on (double precision).
    sig : StepSignature
        Of the agent's step.
    agent : int
    mode : {"learning", "experience"}
    h : float
    steps : int
    initial : dict, optional
        Initial-state overrides, as for :func:`~formlearn_sym.export.sil.run_sil`.
    """
    from ..export.sil import run_sil

    trace = Trace(agent, mode, h, {})
    rec = _RecordingLibrary(library, f"step_{mode}_{agent}", sig, trace)
    # run_sil steps k = 0..n (n + 1 calls): ask for steps - 1 periods
    run_sil(scenario, rec, h, (steps - 1) * h, mode, initial=initial)
    trace.steps = trace.steps[:steps]
    return trace


def write_inputs(path: Path, trace: Trace, sig: StepSignature, real) -> None:
    """``pil_in.bin`` for a build whose ``casadi_real`` is ``real`` (float32 or float64)."""
    real = np.dtype(real)
    parts = [np.array([len(trace.steps), real.itemsize], np.int32).tobytes()]
    parts += [np.asarray(trace.initial[n], real).tobytes() for n, _ in sig.states]
    for st in trace.steps:
        parts += [np.asarray(st[n], real).tobytes() for n, _ in sig.inputs]
    Path(path).write_bytes(b"".join(parts))


def read_outputs(path: Path, sig: StepSignature, steps: int, real) -> dict[str, np.ndarray]:
    """``pil_out.bin`` as ``{output name: (steps, size) array}``.

    Raises
    ------
    ValueError
        If the file does not hold ``steps`` complete records.
    """
    real = np.dtype(real)
    width = sum(s for _, s, _ in sig.outputs)
    data = np.fromfile(path, real)
    if data.size != steps * width:
        raise ValueError(f"{path}: {data.size} values, expected {steps} steps x {width}")
    data = data.reshape(steps, width)
    out, k = {}, 0
    for n, s, _ in sig.outputs:
        out[n] = data[:, k:k + s].astype(float)
        k += s
    return out


def read_ticks(path: Path, steps: int) -> tuple[np.ndarray, int, int]:
    """``pil_ticks.bin``: (ticks per step, calibration instructions, calibration ticks)."""
    t = np.fromfile(path, np.uint32)
    if t.size != steps + 2:
        raise ValueError(f"{path}: {t.size} values, expected 2 + {steps}")
    return t[2:].astype(np.int64), int(t[0]), int(t[1])
