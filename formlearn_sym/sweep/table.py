"""The sweep table ``DIR/sweep.csv``: one row per point, read back exactly as written.

A row holds ``index`` and ``key``, one column per axis, the point's status, message,
diagnosis, wall and CPU time and worker, then every figure of its ``summary.json``
flattened to dotted names (``learning.tracking_rms.0``; each numeric list also gets
``.max`` and ``.mean``). Floats are written with ``repr`` so :func:`read_table` gives
back the same numbers.
"""

from __future__ import annotations

import csv
import io
import json
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..io import atomic_write_text

__all__ = ["RECORD_COLUMNS", "SUMMARY_TABLES", "is_reserved_column", "is_timing_column",
           "table_row", "write_table", "read_table"]

#: Columns every row has besides the axes: an axis may not take one of these names.
RECORD_COLUMNS: tuple[str, ...] = ("index", "key", "status", "message", "diagnosis",
                                   "point_wall_s", "point_cpu_s", "worker")

#: Top-level fields of a point's ``summary.json`` (each a column, or the prefix of the
#: columns ``<field>.<...>`` when it is a table or an array): not an axis name either.
SUMMARY_TABLES: tuple[str, ...] = (
    "scenario", "scenario_hash", "casadi_version", "n_agents", "n_neurons", "leader_period_s",
    "learning_s", "experience_s", "learning", "experience", "experience_zero", "wall_s",
)


def is_reserved_column(name: str) -> bool:
    """True if an axis named ``name`` would share a column with the record or the summary."""
    return name in RECORD_COLUMNS or name.split(".")[0] in SUMMARY_TABLES


def is_timing_column(name: str) -> bool:
    """True for columns that measure time or cache state (they differ between runs)."""
    last = name.split(".")
    return (name in ("worker", "point_wall_s", "point_cpu_s") or "wall_s" in last
            or any(p in ("create_s", "rhs_wall_s", "compile_s", "compile_cached") for p in last))


def _iter_flat(obj):
    for v in obj:
        if isinstance(v, list):
            yield from _iter_flat(v)
        else:
            yield v


def _flatten(prefix: str, obj: Any, out: dict) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == "diagnosis":
                continue
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(obj, list):
        flat = list(_iter_flat(obj))
        for k, v in enumerate(obj):
            _flatten(f"{prefix}.{k}", v, out)
        nums = [float(v) for v in flat if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if len(obj) > 1 and nums and len(nums) == len(flat):
            out[f"{prefix}.max"] = max(nums)
            out[f"{prefix}.mean"] = float(np.mean(nums))
    else:
        out[prefix] = obj


def _natural(s: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def table_row(index: int, key: str, values: Mapping[str, Any], rec: Mapping[str, Any]) -> dict:
    """One row: the point's index, key and axis values, its record and its summary, flat."""
    row: dict[str, Any] = {"index": index, "key": key}
    row.update(values)
    row["status"] = rec.get("status", "")
    row["message"] = rec.get("message", "")
    diag = rec.get("diagnosis")
    row["diagnosis"] = json.dumps(diag, sort_keys=True, default=str) if diag else ""
    row["point_wall_s"] = rec.get("wall_s")
    row["point_cpu_s"] = rec.get("cpu_s")
    row["worker"] = rec.get("worker", "")
    flat: dict[str, Any] = {}
    _flatten("", rec.get("summary") or {}, flat)
    flat.pop("status", None)
    for k in sorted(flat, key=_natural):
        row[k] = flat[k]
    return row


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)


def write_table(path: str | Path, rows: Sequence[Mapping], axes: Sequence[str]) -> None:
    """Write ``sweep.csv`` atomically: the record columns and axes first, then the rest sorted."""
    head = ["index", "key", *axes, "status", "message", "diagnosis", "point_wall_s", "point_cpu_s",
            "worker"]
    seen = set(head)
    rest = sorted({k for r in rows for k in r if k not in seen}, key=_natural)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head + rest)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in head + rest])
    atomic_write_text(path, buf.getvalue())


def _parse(s: str):
    if s == "":
        return None
    if s in ("true", "false"):
        return s == "true"
    if s[0] in "[{":
        try:
            return json.loads(s)
        except ValueError:
            return s
    for conv in (int, float):
        try:
            return conv(s)
        except ValueError:
            pass
    return s


def read_table(path: str | Path) -> list[dict]:
    """Read a ``sweep.csv`` back: numbers as float/int (exactly as written), blanks as None."""
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: _parse(v) for k, v in r.items()} for r in csv.DictReader(fh)]
