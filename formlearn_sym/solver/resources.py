"""The output grid of a run and the memory it needs, known before any work starts.

:class:`ChunkPlan` splits [0, duration] into chunks whose samples fall on multiples of
``solver.output_dt``: equal chunks of at most ``solver.chunk_s`` when each holds a whole
number of samples (1000 s in 20 s chunks); otherwise full chunks of ``solver.chunk_s``
(rounded down to a multiple of ``output_dt``), then one shorter chunk for the rest (50 s:
20 + 20 + 10 s). If the duration itself is not a multiple of ``output_dt``, its end is
one more sample (the state to continue from).

:func:`estimate_resources` adds up what :func:`formlearn_sym.solver.engine.simulate` will
hold in memory; ``simulate`` refuses a run above its limit (default
:data:`DEFAULT_MAX_MEMORY_GB`, or ``$FORMLEARN_MAX_MEMORY_GB``, or its
``max_memory_gb`` argument) with a :class:`ResourceLimitError` naming the estimate,
instead of failing half-way with ``MemoryError`` or ``std::bad_alloc``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..errors import ScenarioError, SettingError
from ..network.layout import StateLayout

__all__ = ["ChunkPlan", "ResourceEstimate", "ResourceLimitError", "estimate_resources",
           "check_resources", "memory_limit_gb", "DEFAULT_MAX_MEMORY_GB",
           "SAMPLE_FLOATS_PER_AGENT", "PACKET_BYTES", "SEND_BYTES", "HOLD_PIECE_BYTES"]

#: Memory limit of one simulation (GB = 1e9 bytes) unless overridden.
DEFAULT_MAX_MEMORY_GB = 8.0
#: Floats stored per sample and agent: 8 signals × 3, χ̂ (6), ‖Â − A0‖ (1), ‖Ŵ‖ (3).
SAMPLE_FLOATS_PER_AGENT = 8 * 3 + 6 + 1 + 3
#: Bytes of one entry of a ``[comms]`` event list while it is built and sorted (five
#: 8-byte fields, copied by the concatenation and the sort).
PACKET_BYTES = 120
#: Bytes of one broadcast message kept for its deliveries (48 floats, its key, the dict).
SEND_BYTES = 600
#: Bytes of one integration piece of a chunk cut at the navigation hold edges.
HOLD_PIECE_BYTES = 300
_REL = 1e-9


class ResourceLimitError(ScenarioError):
    """A run would need more memory than its limit (exit code 2 like any bad input)."""


@dataclass(frozen=True)
class ChunkPlan:
    """Chunks of one run and their output grids, relative to each chunk's start.

    The grids are built on first use, so a plan (and an estimate from it) costs nothing
    however many samples it describes.

    Attributes
    ----------
    duration : float
    chunk : float
        Length of a full chunk.
    n_full : int
        Number of full chunks.
    samples_per_chunk : int
        Samples of a full chunk (its grid ends at ``chunk``).
    rest : float
        Length of the final, shorter chunk (0 if there is none).
    output_dt : float
    """

    duration: float
    chunk: float
    n_full: int
    samples_per_chunk: int
    rest: float
    output_dt: float

    @classmethod
    def of(cls, duration: float, settings) -> "ChunkPlan":
        """The plan for ``duration`` seconds under ``settings`` (a SolverSettings)."""
        dt, cs = float(settings.output_dt), float(settings.chunk_s)
        # equal chunks when they hold a whole number of samples (the grid of earlier
        # versions, kept so that their runs are reproduced step for step) ...
        k = max(1, math.ceil(duration / cs - _REL))
        equal = duration / k
        n = round(equal / dt)
        if n >= 1 and abs(n * dt - equal) <= _REL * equal:
            return cls(duration, equal, k, n, 0.0, dt)
        # ... else full chunks of a whole number of samples and a shorter last one
        n = max(1, int(math.floor(cs / dt + _REL)))
        chunk = cs if abs(n * dt - cs) <= _REL * cs else n * dt
        n_full = int(math.floor(duration / chunk + _REL))
        rest = duration - n_full * chunk
        if rest <= _REL * max(duration, 1.0):
            rest = 0.0
        if n_full == 0 and rest == 0.0:  # shorter than round-off of one chunk
            return cls(duration, duration, 1, _count(duration, dt), 0.0, dt)
        return cls(duration, chunk, n_full, n, rest, dt)

    @cached_property
    def grid(self) -> np.ndarray:
        """Output times of a full chunk."""
        n = self.samples_per_chunk
        if abs(n * self.output_dt - self.chunk) <= _REL * self.chunk:
            return self.chunk * np.arange(1, n + 1) / n
        return _grid(self.chunk, self.output_dt)

    @cached_property
    def last_grid(self) -> np.ndarray | None:
        """Output times of the shorter last chunk, or None."""
        return _grid(self.rest, self.output_dt) if self.rest else None

    @property
    def n_chunks(self) -> int:
        return self.n_full + (self.rest > 0)

    @property
    def max_samples_per_chunk(self) -> int:
        last = _count(self.rest, self.output_dt) if self.rest else 0
        return max(self.samples_per_chunk if self.n_full else 0, last)

    @property
    def n_samples(self) -> int:
        """Samples of the whole run, t = 0 included."""
        last = _count(self.rest, self.output_dt) if self.rest else 0
        return 1 + self.n_full * self.samples_per_chunk + last

    def chunks(self):
        """(t_start, length, grid) of every chunk in order."""
        for k in range(self.n_full):
            yield k * self.chunk, self.chunk, self.grid
        if self.rest:
            t0 = self.n_full * self.chunk
            yield t0, self.duration - t0, self.last_grid


def _count(length: float, dt: float) -> int:
    """Samples of :func:`_grid` (length, dt)."""
    m = int(math.floor(length / dt + _REL))
    return m if (m and abs(m * dt - length) <= _REL * length) else m + 1


def _grid(length: float, dt: float) -> np.ndarray:
    """Output times in (0, length]: the multiples of dt, and ``length`` if it is not one."""
    m = int(math.floor(length / dt + _REL))
    if m and abs(m * dt - length) <= _REL * length:
        return length * np.arange(1, m + 1) / m
    return np.concatenate([dt * np.arange(1, m + 1), [length]])


@dataclass(frozen=True)
class ResourceEstimate:
    """Memory a simulation will hold, by part (bytes), and its size.

    Attributes
    ----------
    n_states, samples_per_chunk, n_samples, n_chunks, n_periods : int
    buffer_bytes : int
        One chunk's state and output buffers (states × samples per chunk).
    signal_bytes : int
        The stored signals over the whole horizon (twice: pieces and joined result).
    period_bytes : int
        The per-period weight means (learning mode) and the averaging window.
    extra_parts : tuple of (field, what, bytes)
        The at-sea and ``[comms]`` parts (the navigation noise table, the event list and
        the held messages), each with the TOML field that scales it.
    """

    n_states: int
    samples_per_chunk: int
    n_samples: int
    n_chunks: int
    n_periods: int
    buffer_bytes: int
    signal_bytes: int
    period_bytes: int
    extra_parts: tuple = ()

    @property
    def total_bytes(self) -> int:
        return (self.buffer_bytes + self.signal_bytes + self.period_bytes
                + sum(b for _, _, b in self.extra_parts))

    @property
    def total_gb(self) -> float:
        return self.total_bytes / 1e9

    def summary(self) -> str:
        """One line: the total and its parts."""
        extra = "".join(f"; {what} {b / 1e9:.3g} GB ({fld})" for fld, what, b in self.extra_parts)
        return (f"~{self.total_gb:.3g} GB (output buffers {self.buffer_bytes / 1e9:.3g} GB: "
                f"{self.n_states} states x {self.samples_per_chunk} samples per chunk; stored "
                f"signals {self.signal_bytes / 1e9:.3g} GB: {self.n_samples} samples; "
                f"per-period means {self.period_bytes / 1e9:.3g} GB: {self.n_periods} periods"
                f"{extra})")

    def largest_part(self) -> tuple[str, str, float, str]:
        """(field, what, bytes, advice) of the part that needs the most memory."""
        parts = [("solver.output_dt", "one chunk's output buffers", self.buffer_bytes,
                  "coarsen solver.output_dt or shorten solver.chunk_s"),
                 ("duration", "the stored signals", self.signal_bytes,
                  "shorten the run or coarsen solver.output_dt"),
                 ("duration", "the per-period weight means", self.period_bytes,
                  "shorten the learning phase")]
        parts += [(fld, what, b, f"change {fld}") for fld, what, b in self.extra_parts]
        return max(parts, key=lambda x: x[2])


def estimate_resources(scenario, duration: float, settings=None,
                       mode: str = "learning") -> ResourceEstimate:
    """Memory :func:`~formlearn_sym.solver.engine.simulate` needs for ``duration`` seconds.

    Parameters
    ----------
    scenario : Scenario
    duration : float
        Simulated seconds (positive, finite).
    settings : SolverSettings, optional
        Default: the scenario's.
    mode : {"learning", "experience", "oracle"}

    Returns
    -------
    ResourceEstimate
    """
    so = settings or scenario.solver
    N, nn = scenario.n_agents, scenario.lattice.size
    lay = StateLayout(N, nn, with_weights=(mode == "learning"))
    n_params = N * nn * 3 if mode == "experience" else 0
    plan = ChunkPlan.of(duration, so)
    m = plan.max_samples_per_chunk
    # the state block (and |X| and the envelope test on it), the parameters tiled over
    # the samples, the six 3×N outputs
    buffers = m * (8 * (2 * lay.size + n_params + 18 * N) + lay.size)
    signals = 2 * 8 * plan.n_samples * (1 + 6 + SAMPLE_FLOATS_PER_AGENT * N)
    n_periods = int(math.floor(duration / scenario.leader.period + _REL)) if lay.with_weights else 0
    periods = 8 * lay.n_weights * (2 * n_periods + 3)
    return ResourceEstimate(lay.size, m, plan.n_samples, plan.n_chunks, n_periods,
                            int(buffers), int(signals), int(periods),
                            _event_parts(scenario, duration, so, mode))


def _event_parts(scenario, duration: float, settings, mode: str) -> tuple:
    """The memory of the navigation table and the ``[comms]`` events (see the constants)."""
    from .event_estimate import estimate_events

    out = []
    nav = getattr(scenario, "navigation", None)
    if nav is not None and nav.enabled:
        # the table is drawn over max(2 × the time reached, 100 s): the draw, the filter
        # and the stacked table hold three copies; a chunk is cut at every edge in it
        rows = max(2.0 * duration, 100.0) * nav.rate_hz + 1
        table = 3 * 8 * 6 * scenario.n_agents * rows
        pieces = HOLD_PIECE_BYTES * min(duration, float(settings.chunk_s)) * nav.rate_hz
        out.append(("navigation.rate_hz", "navigation noise table", table + pieces))
    if getattr(scenario, "comms", None) is not None:
        ev = estimate_events(scenario, duration, mode=mode)
        by_field: dict[str, float] = {}
        for s in ev.sources:
            b = PACKET_BYTES * s.count + (SEND_BYTES * s.count if s.kind == "sends" else 0)
            by_field[s.field] = by_field.get(s.field, 0.0) + b
        out += [(fld, "[comms] event list and messages", b) for fld, b in by_field.items()
                if fld.startswith("comms.")]
        if ev.integrators is not None:
            out.append(("comms.tick", "segment integrators kept", ev.integrator_bytes))
    return tuple((fld, what, _bytes(b)) for fld, what, b in out)


def _bytes(b: float) -> int:
    """A byte count as an int (an astronomically large or infinite count saturates)."""
    return int(min(b, 1e30))


def memory_limit_gb(max_memory_gb: float | None = None) -> float:
    """The memory limit in GB: ``max_memory_gb``, else ``$FORMLEARN_MAX_MEMORY_GB``, else
    :data:`DEFAULT_MAX_MEMORY_GB`.

    Raises
    ------
    SettingError
        If the value (the argument or the variable) is not a finite number > 0: ``nan``,
        ``inf``, ``0``, ``-1`` and text such as ``"8GB"`` are refused, naming where it came from.
    """
    if max_memory_gb is not None:
        where, raw = "max_memory_gb", max_memory_gb
    else:
        env = os.environ.get("FORMLEARN_MAX_MEMORY_GB")
        if env is None or not env.strip():
            return DEFAULT_MAX_MEMORY_GB
        where, raw = "$FORMLEARN_MAX_MEMORY_GB", env
    try:
        value = float(raw)
    except (TypeError, ValueError):
        value = None
    if isinstance(raw, bool) or value is None or not (math.isfinite(value) and value > 0):
        shown = repr(raw[:40] if isinstance(raw, str) else raw)
        raise SettingError(where, f"the memory limit must be a finite number of GB > 0 "
                                  f"(e.g. 8), got {shown}")
    return value


def check_resources(estimate: ResourceEstimate, max_memory_gb: float | None = None) -> None:
    """Raise :class:`ResourceLimitError` if ``estimate`` exceeds the limit.

    The limit is :func:`memory_limit_gb` (``max_memory_gb``, else
    ``$FORMLEARN_MAX_MEMORY_GB``, else :data:`DEFAULT_MAX_MEMORY_GB`). The error names the
    field that scales the largest part of the estimate and what to change.
    """
    limit = memory_limit_gb(max_memory_gb)
    if estimate.total_gb <= limit:
        return
    path, what, size, advice = estimate.largest_part()
    raise ResourceLimitError(path, f"the run would need {estimate.summary()}, above the limit "
                             f"of {limit:g} GB; the largest part is {what} ({size / 1e9:.3g} GB): "
                             f"{advice}, or raise the limit with max_memory_gb or "
                             "$FORMLEARN_MAX_MEMORY_GB")
