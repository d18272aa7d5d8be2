"""Atomic file output: a reader never sees a half-written file.

Every file is written to a temporary name in the same folder and renamed over the
target (``os.replace`` is atomic on POSIX), so an interrupted run leaves either the
previous complete file or the new complete one. Files get the mode the process umask
gives (``0o666 & ~umask``), as ``open()`` would.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["atomic_write_bytes", "atomic_write_text", "atomic_write_json", "atomic_savez", "json_text"]


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # os.open with 0o666 lets the kernel apply the umask (mkstemp would force 0o600);
    # the temporary name stays short so a long target name cannot exceed NAME_MAX
    tmp = path.parent / f".{path.name[:64]}.{secrets.token_hex(6)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 text atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _jsonable(obj: Any):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def json_text(data: Any, sort_keys: bool = True) -> str:
    """Indented standard JSON: NaN and ±inf written as null (JSON has no such numbers)."""
    def clean(o):
        if isinstance(o, float) and not np.isfinite(o):
            return None
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [clean(v) for v in o]
        if isinstance(o, np.ndarray):
            return clean(o.tolist())
        if isinstance(o, np.floating):
            return clean(float(o))
        return o
    return json.dumps(clean(data), indent=2, sort_keys=sort_keys, default=_jsonable,
                      allow_nan=False)


def atomic_write_json(path: str | os.PathLike, data: Mapping[str, Any]) -> Path:
    """Write ``data`` as indented, key-sorted JSON atomically (NaN written as null)."""
    return atomic_write_text(path, json_text(dict(data)) + "\n")


def atomic_savez(path: str | os.PathLike, arrays: Mapping[str, np.ndarray],
                 compress: bool = False) -> Path:
    """``numpy.savez`` (or ``savez_compressed``) to ``path`` atomically.

    Uncompressed by default: a run's ``results.npz`` is mostly sampled floating-point
    signals, which deflate only to about 70 % of their size while compressing costs
    about 1.2 s per write of a ``scaled`` run (written twice per run) against 0.05 s
    stored (docs/speed.md). ``numpy.load`` reads both forms.
    """
    import io

    buf = io.BytesIO()
    save = np.savez_compressed if compress else np.savez
    save(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return atomic_write_bytes(path, buf.getvalue())
