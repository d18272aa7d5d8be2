"""Running a sweep: each point through the pipeline, on Dask or in this process, resumable.

:func:`run_point` is what a worker executes (and what the serial mode calls): it rebuilds
the scenario from a plain dict and runs :func:`~formlearn_sym.run.pipeline.run_pipeline` with
the steps of the spec. :func:`run_sweep` skips the points whose ``point.json`` holds a
final status (:data:`COMPLETE`) and whose ``summary.json`` agrees with it, sends the others
to a ``LocalCluster`` (or the scheduler named), writes each record as it arrives and the
table at the end, whatever happened.

A signal that ends the sweep (SIGINT, SIGTERM, SIGHUP) stops the point being run at the
end of its current chunk; that point is recorded ``interrupted`` (run again on resume), the
table is written, and :class:`SweepInterrupted` carries the signal for the exit status.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import socket
import sys
import threading
import time
import traceback
import uuid
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

from ..errors import DivergenceError, Interrupted, ScenarioError
from ..interrupts import signal_name, signal_of
from ..io import atomic_write_json
from ..scenario import scenario_from_dict
from .estimate import estimate_costs, point_cost
from .points import SweepPoint, expand_points
from .spec import PIPELINE_STEPS, RunOptions, SweepSpec, load_sweep_spec
from .table import table_row, write_table

__all__ = ["COMPLETE", "LOCAL_CLUSTER_OPTIONS", "SweepInterrupted", "SweepResult", "run_point",
           "read_record", "run_sweep"]

#: Final statuses: a point with one of these in its ``point.json`` is not run again.
#: ``"error"`` (an unexpected exception), ``"killed"`` (its worker died
#: ``distributed.scheduler.allowed-failures`` times) and ``"interrupted"`` (a signal
#: stopped it) are run again by the next invocation.
COMPLETE: tuple[str, ...] = ("ok", "diverged", "failed", "invalid")

#: How the LocalCluster is started: one single-threaded process per worker (CasADi and
#: the compile cache are per process) and no dashboard. The scheduler's HTTP server
#: (health checks) still starts; on a free port of localhost, so it never fights another
#: Dask over port 8787 ("Port 8787 is already in use").
LOCAL_CLUSTER_OPTIONS: dict[str, Any] = {
    "threads_per_worker": 1, "processes": True, "dashboard_address": None,
    "scheduler_kwargs": {"dashboard": False, "dashboard_address": "127.0.0.1:0"},
}

_INTERRUPTED_MESSAGE = "interrupted before the point ended; it runs again when the sweep resumes"

_STOP_SIGNALS = tuple(getattr(signal, s) for s in ("SIGTERM", "SIGHUP") if hasattr(signal, s))


class SweepInterrupted(Interrupted):
    """A signal ended the sweep; the complete points and the table are on disk.

    ``signum`` is the signal (``SIGINT``, ``SIGTERM`` or ``SIGHUP``); ``exit_code`` is
    128 + it.
    """

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signum)
        self.args = (f"interrupted by {signal_name(self.signum)}",)


@contextlib.contextmanager
def _stop_signals() -> Iterator[list[int]]:
    """SIGTERM and SIGHUP act as SIGINT does (the run stops at the end of its chunk).

    They are handed to whatever handles SIGINT at that moment: the simulation's handler
    (which finishes the chunk) or Python's default (KeyboardInterrupt). Yields the list of
    signals received, first one first.
    """
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return

    def on_signal(signum, frame):
        received.append(signum)
        handler = signal.getsignal(signal.SIGINT)
        if callable(handler):
            handler(signal.SIGINT, frame)
        else:
            raise KeyboardInterrupt

    # SIGINT itself keeps Python's handler: the simulation replaces only that one with its
    # own (which lets the current chunk finish)
    old = {s: signal.signal(s, on_signal) for s in _STOP_SIGNALS}
    try:
        yield received
    finally:
        for s, h in old.items():
            signal.signal(s, h)


# ----------------------------------------------------------------------------- one point

def _run_steps(payload: Mapping[str, Any], out: Path) -> None:
    """The pipeline on one point; raises what it raises."""
    from ..run.pipeline import run_pipeline

    run = RunOptions(**payload["run"])
    steps = PIPELINE_STEPS[run.steps]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = scenario_from_dict(payload["scenario"], source=f"sweep point {payload['key']}")
    run_pipeline(sc, out, duration=run.duration, experience_duration=run.experience_duration,
                 progress=False, figures=run.figures and "reuse" in steps, steps=steps,
                 log=lambda *a, **k: None)


def _read_summary(out: Path, rec: dict) -> None:
    """Take the status and diagnosis of the point's ``summary.json`` into its record."""
    try:
        rec["summary"] = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    st = rec["summary"].get("status") if isinstance(rec["summary"], dict) else None
    if st == "interrupted":
        rec["status"] = "interrupted"
    elif rec["status"] in ("ok", "diverged") and st in ("ok", "diverged", "failed"):
        rec["status"] = st
    if rec["diagnosis"] is None and isinstance(rec["summary"], dict) and rec["summary"].get("diagnosis"):
        rec["diagnosis"] = rec["summary"]["diagnosis"]


def run_point(payload: Mapping[str, Any]) -> dict:
    """Run one point; what a Dask worker (or the serial mode) executes.

    Parameters
    ----------
    payload : mapping
        ``key``, ``scenario`` (a plain scenario dict), ``run`` (the
        :class:`RunOptions` fields) and ``out_dir`` (the point's folder).

    Returns
    -------
    dict
        The point record: ``key``, ``status``, ``message``, ``diagnosis``, ``summary``
        (the point's ``summary.json`` as written), ``wall_s``, ``cpu_s``, ``worker``.
        Never raises for a failing point: divergence gives its status, an interrupt
        (KeyboardInterrupt, which SIGTERM and SIGHUP become during a sweep)
        ``"interrupted"``, anything else ``"error"``.
    """
    os.environ.setdefault("MPLBACKEND", "Agg")
    warnings.filterwarnings("ignore", category=FutureWarning, module="casadi")
    t0, c0 = time.perf_counter(), time.process_time()
    rec: dict[str, Any] = {"key": payload["key"], "status": "error", "message": "",
                           "diagnosis": None, "summary": {},
                           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    out = Path(payload["out_dir"])
    try:
        out.mkdir(parents=True, exist_ok=True)
        _run_steps(payload, out)
        rec["status"] = "ok"
    except KeyboardInterrupt as exc:
        rec["status"] = "interrupted"
        rec["message"] = _INTERRUPTED_MESSAGE
        rec["signal"] = signal_of(exc)  # the simulation stops on TERM/HUP itself and names it
    except DivergenceError as exc:
        rec["status"] = "diverged"
        rec["message"] = str(exc)
        rec["diagnosis"] = exc.diagnosis
    except ScenarioError as exc:
        rec["status"] = "invalid"
        rec["message"] = str(exc)
    except Exception as exc:  # noqa: BLE001 - recorded, the sweep goes on
        rec["status"] = "error"
        rec["message"] = f"{type(exc).__name__}: {exc}"
        rec["diagnosis"] = {"traceback": traceback.format_exc(limit=8)}
    _read_summary(out, rec)
    rec["wall_s"] = time.perf_counter() - t0
    rec["cpu_s"] = time.process_time() - c0
    return rec


# ----------------------------------------------------------------------------- resume

def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, default=str)  # NaN == NaN here, unlike in ==


def read_record(pdir: Path, key: str, warn: Callable[[str], None]) -> dict | None:
    """The record of a complete point in ``pdir``, or ``None`` if the point must run.

    A ``point.json`` that is not a record of this point (unreadable, not a JSON object,
    another key, no status), or a ``summary.json`` next to it that does not parse or
    differs from the record, makes the point run again, with one ``warn`` line. (A
    missing ``summary.json`` is trusted: with a scheduler on another filesystem the
    per-point files stay on the workers.)
    """
    path = pdir / "point.json"
    if not path.exists():
        return None
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        warn(f"{path} is unreadable ({type(exc).__name__}); the point runs again")
        return None
    if not isinstance(rec, dict) or rec.get("key") != key or not isinstance(rec.get("status"), str):
        warn(f"{path} is not the record of point {key}; the point runs again")
        return None
    if rec["status"] not in COMPLETE:
        return None
    sfile = pdir / "summary.json"
    if sfile.exists():
        try:
            same = _canonical(json.loads(sfile.read_text(encoding="utf-8"))) == _canonical(rec.get("summary"))
        except (OSError, ValueError):
            same = False
        if not same:
            warn(f"{sfile} is corrupt or does not match point.json; the point runs again")
            return None
    return rec


# ----------------------------------------------------------------------------- runners

def _run_serial(payloads, progress: "_Progress") -> None:
    progress.start()
    for p in payloads:
        rec = run_point(p)
        progress(rec)
        if rec["status"] == "interrupted":
            raise Interrupted(rec.get("signal", signal.SIGINT))


def _failed_record(key: str, exc: BaseException | None, status: str | None = None) -> dict:
    status = status or ("killed" if type(exc).__name__ == "KilledWorker" else "error")
    msg = f"{type(exc).__name__}: {exc}" if exc is not None else _INTERRUPTED_MESSAGE
    return {"key": key, "status": status, "message": msg, "diagnosis": None, "summary": {},
            "wall_s": None, "cpu_s": None, "worker": ""}


def _connect(scheduler, workers, log) -> tuple[Any, list]:
    """A client for ``scheduler``, or for a new LocalCluster; and what to close after."""
    from distributed import Client, LocalCluster

    if scheduler:
        client = Client(scheduler)
        log(f"[sweep] connected to {scheduler} "
            f"({len(client.scheduler_info().get('workers', {}))} workers)")
        return client, [client]
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, **LOCAL_CLUSTER_OPTIONS)
    client = Client(cluster)
    # a Ctrl-C reaches the whole process group: our own workers leave it to this process,
    # which cancels their points and closes them (instead of each printing a traceback)
    client.run(_worker_setup)
    log(f"[sweep] LocalCluster: {n} worker processes, 1 thread each")
    return client, [client, cluster]


def _worker_setup() -> None:
    """In a worker of our LocalCluster: SIGINT is the sweep's to handle, not the worker's;
    the tasks the sweep cancels then are not the worker's to warn about."""
    import logging

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.getLogger("distributed.worker.state_machine").setLevel(logging.ERROR)


@contextlib.contextmanager
def _quiet_dask(names: tuple[str, ...] = ("distributed", "tornado", "asyncio")) -> Iterator[None]:
    """Dask's and tornado's loggers silent while a cluster shuts down under an interrupt
    (cancelled tasks, closed comms, killed workers: expected, and not the user's to read)."""
    import logging

    old = {n: logging.getLogger(n).level for n in names}
    for n in names:
        logging.getLogger(n).setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for n, level in old.items():
            logging.getLogger(n).setLevel(level)


def _started(payload: Mapping[str, Any], since: float) -> bool:
    """The point's folder changed after ``since`` (a run began there): it was running."""
    try:
        with os.scandir(payload["out_dir"]) as it:
            return any(e.stat(follow_symlinks=False).st_mtime >= since for e in it)
    except OSError:
        return False


def _collect(completed, futures: Mapping, on_result, done: set) -> None:
    for fut in completed:
        try:
            rec = fut.result()
        except Exception as exc:  # noqa: BLE001 - KilledWorker, lost scheduler, ...
            rec = _failed_record(futures[fut], exc)
        on_result(rec)
        done.add(futures[fut])


def _gather(client, payloads, on_result) -> None:
    from distributed import as_completed

    futures, by_key = {}, {p["key"]: p for p in payloads}
    since = time.time() - 1.0  # file times are coarse on some file systems
    for p in payloads:
        fut = client.submit(run_point, p, key=f"formlearn-point-{p['key']}-{uuid.uuid4().hex[:8]}",
                            pure=False)
        futures[fut] = p["key"]
    done: set[str] = set()
    try:
        # tornado logs the wait interrupted by Ctrl-C as an error of its own callback
        with _quiet_dask(("tornado.application",)):
            _collect(as_completed(list(futures)), futures, on_result, done)
    except BaseException:
        with _quiet_dask():
            for fut in futures:
                fut.cancel()
        # a point that began is recorded interrupted (it runs again on resume); one still
        # waiting for a worker stays pending: it never started
        for key in futures.values():
            if key not in done and _started(by_key[key], since):
                on_result(_failed_record(key, None, "interrupted"))
        raise


def _run_dask(payloads, progress: "_Progress", scheduler, workers, client, log) -> None:
    own: list = []
    try:
        if client is None:
            client, own = _connect(scheduler, workers, log)
        progress.start()  # below the cluster's line
        _gather(client, payloads, progress)
    finally:
        progress.close()  # before the cluster closes and its workers log their exit
        with _quiet_dask():
            for obj in own:
                with contextlib.suppress(Exception):
                    obj.close()


# ----------------------------------------------------------------------------- the sweep

@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    rows : list of dict
        One per point, the same as the table (typed values).
    table : Path
        ``DIR/sweep.csv``.
    out_dir : Path
    n_points, n_run, n_skipped : int
        Points in the spec, points run now, points already complete.
    counts : dict
        Status → number of points.
    wall_s : float
        Wall time of the run (without the final plots).
    plots : list of Path
    """

    rows: list[dict]
    table: Path
    out_dir: Path
    n_points: int
    n_run: int
    n_skipped: int
    counts: dict
    wall_s: float
    plots: list[Path] = field(default_factory=list)


def _plan(spec: SweepSpec, points: list[SweepPoint], out: Path, force: bool,
          log: Callable[..., None]) -> tuple[dict[str, dict], dict[str, SweepPoint]]:
    """(records of the points that are done or invalid, points to run by key)."""
    records: dict[str, dict] = {}
    todo: dict[str, SweepPoint] = {}
    warn = (lambda msg: log(f"[sweep] warning: {msg}"))
    for p in points:
        pdir = out / "points" / p.key
        rec = None if force else read_record(pdir, p.key, warn)
        if rec is not None:
            records[p.key] = rec
        elif p.scenario is None:
            rec = {"key": p.key, "status": "invalid", "message": p.error, "diagnosis": None,
                   "summary": {}, "wall_s": 0.0, "worker": ""}
            atomic_write_json(pdir / "point.json", rec)
            records[p.key] = rec
        elif p.key not in todo:
            todo[p.key] = p
    return records, todo


class _Progress:
    """The records as they arrive: ``point.json``, and the bar (on a terminal) or, when the
    output is not a terminal, one log line per finished point with its estimate. With
    ``progress`` off only the points that did not end ``ok`` are logged."""

    def __init__(self, spec, out, todo, records, progress, log, estimates=None):
        self.spec, self.out, self.todo, self.records, self.log = spec, out, todo, records, log
        self.show_bar = progress and bool(todo) and sys.stderr.isatty()
        self.lines = progress and not self.show_bar
        self.estimates = estimates or {}
        self.done = 0
        self.bar = None

    def start(self) -> None:
        if self.show_bar:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=len(self.todo), unit="point", desc=f"sweep {self.spec.name}")

    def __call__(self, rec: dict) -> None:
        p = self.todo[rec["key"]]
        rec["values"] = p.values
        rec["warnings"] = p.warnings
        atomic_write_json(self.out / "points" / p.key / "point.json", rec)
        self.records[p.key] = rec
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix_str(f"last: {rec['status']}")
        elif self.lines:
            self.log(self._line(p, rec))
        elif rec["status"] != "ok":
            self.log(f"[sweep] point {p.index} {p.values}: {rec['status']}: {rec.get('message', '')}")

    def _line(self, p, rec) -> str:
        """``[sweep] 3/9 point 2 {...}: ok, 41.2 s (CPU 40.1 s, estimated 38 s)``."""
        took = [f"{rec['wall_s']:.1f} s"] if rec.get("wall_s") is not None else []
        cpu = [f"CPU {rec['cpu_s']:.1f} s"] if rec.get("cpu_s") is not None else []
        est = self.estimates.get(p.key)
        cpu += [f"estimated {est.run_s:.2g}-{est.run_s + est.compile_s:.2g} s"] if est else []
        line = (f"[sweep] {self.done}/{len(self.todo)} point {p.index} "
                f"{json.dumps(p.values, default=str)}: {rec['status']}")
        line += (", " + took[0] if took else "") + (f" ({', '.join(cpu)})" if cpu else "")
        if rec["status"] != "ok" and rec.get("message"):
            line += f": {rec['message']}"
        return line

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _write_sweep_json(spec: SweepSpec, points: list[SweepPoint], out: Path) -> None:
    atomic_write_json(out / "sweep.json", {
        "name": spec.name, "description": spec.description, "base_source": spec.base_source,
        "axes": spec.axes, "n_points": len(points), "run": dataclasses.asdict(spec.run),
        "points": [{"index": p.index, "key": p.key, "values": p.values} for p in points],
    })


def run_sweep(spec: SweepSpec | str | Path, out_dir: str | Path | None = None, *,
              scheduler: str | None = None, workers: int | None = None, client=None,
              serial: bool = False, force: bool = False, progress: bool = True,
              plots: bool = True, log: Callable[..., None] = print) -> SweepResult:
    """Run every point of a sweep not already complete; write the table and plots.

    Parameters
    ----------
    spec : SweepSpec or path
        The spec or its TOML file.
    out_dir : path, optional
        Default ``runs/sweeps/<spec name>``.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); workers there need
        formlearn_sym installed and ``out_dir`` on a filesystem they share with this
        machine for the per-point files (the table is built from what they return).
    workers : int, optional
        Worker processes of the LocalCluster started when there is no ``scheduler``
        (default: the number of cores).
    client : distributed.Client, optional
        Use this client instead (``scheduler`` and ``workers`` are then ignored).
    serial : bool
        Run the points one after another in this process, without Dask.
    force : bool
        Run complete points again.
    progress : bool
        A progress bar over points when stderr is a terminal, else one ``log`` line per
        finished point (its status, wall and CPU time, and its estimate).
    plots : bool
        Write ``plots/*.png``.
    log : callable

    Returns
    -------
    SweepResult

    Raises
    ------
    SweepInterrupted
        After SIGINT, SIGTERM or SIGHUP; the records and the table are written first.
    """
    if not isinstance(spec, SweepSpec):
        spec = load_sweep_spec(spec)
    out = Path(out_dir) if out_dir is not None else Path("runs") / "sweeps" / spec.name
    with _stop_signals() as received:
        try:
            return _sweep(spec, out, scheduler, workers, client, serial, force, progress, plots, log)
        except KeyboardInterrupt as exc:
            raise SweepInterrupted(received[0] if received else signal_of(exc)) from None


def _sweep(spec, out, scheduler, workers, client, serial, force, progress, plots, log) -> SweepResult:
    (out / "points").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    points = expand_points(spec)
    _write_sweep_json(spec, points, out)
    records, todo = _plan(spec, points, out, force, log)
    n_skipped = len({p.key for p in points}) - len(todo)
    n_workers = 1 if serial else (workers or os.cpu_count() or 1)
    costs = {k: point_cost(p.scenario, spec.run) for k, p in todo.items()}
    est = estimate_costs(costs.values(), n_workers,
                         cluster=not serial and client is None and not scheduler)
    log(f"[sweep] {spec.name}: {len(points)} points, {len(todo)} to run, "
        f"{n_skipped} already complete or invalid; output in {out}/"
        + (f"; {est.describe()}" if todo else ""))
    payloads = [{"key": k, "scenario": p.scenario, "run": dataclasses.asdict(spec.run),
                 "out_dir": str((out / "points" / k).resolve())} for k, p in todo.items()]
    prog = _Progress(spec, out, todo, records, progress, log, costs)
    rows: list[dict] = []
    try:
        if payloads and serial:
            _run_serial(payloads, prog)
        elif payloads:
            _run_dask(payloads, prog, scheduler, workers, client, log)
    finally:
        prog.close()
        empty = {"status": "pending", "message": "", "summary": {}}
        rows = [table_row(p.index, p.key, p.values, records.get(p.key, empty)) for p in points]
        write_table(out / "sweep.csv", rows, spec.axes)
    wall = time.perf_counter() - t0
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    files: list[Path] = []
    if plots and spec.axes and rows:
        from .plots import plot_sweep

        files = plot_sweep(rows, spec.axes, out / "plots")
    if rows:
        from ..results.report import write_sweep_report

        files.append(write_sweep_report(out))
    log(f"[sweep] {spec.name}: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
        + f"; {len(payloads)} run in {wall:.1f} s; table {out / 'sweep.csv'}")
    return SweepResult(rows, out / "sweep.csv", out, len(points), len(payloads), n_skipped,
                       counts, wall, files)
