"""Reading TOML input: the file, its tables and its values, with paths in every error.

One module for every TOML document formlearn_sym reads (scenarios and sweep specs), so
that a user meets the same rules and the same messages everywhere:

- :func:`load_toml_file` reads a file safely: it refuses anything but a regular file
  (a folder, ``/dev/zero``, a FIFO, a socket) *before* opening it, so it never blocks;
  it refuses files over :data:`MAX_TOML_BYTES`; decode and syntax errors become one-line
  :class:`~formlearn_sym.errors.ScenarioError`.
- :func:`check_keys` refuses unknown keys with a "did you mean" suggestion
  (:func:`did_you_mean`).
- ``read_*`` check one value: numbers are finite real ``int`` or ``float`` (never a
  boolean, never complex), integers are ``int`` (``8.9`` and ``8.0`` are refused, not
  truncated), vectors and matrices have their stated shape.

Every error is a ``ScenarioError(path, rule)`` whose path is the TOML path of the value
(``gains.K1[2][0]``).
"""

from __future__ import annotations

import difflib
import errno
import json
import math
import os
import stat
import tomllib
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from ..errors import ScenarioError

__all__ = [
    "MAX_TOML_BYTES",
    "did_you_mean",
    "type_name",
    "toml_key",
    "join_path",
    "check_keys",
    "read_number",
    "read_integer",
    "read_bool",
    "read_string",
    "read_vector",
    "read_matrix",
    "load_toml_file",
]

#: Largest TOML file read (1 MiB). The shipped presets are about 2 KiB; a scenario of a
#: hundred agents with long Δ expressions stays far below. The cap keeps a mistaken
#: ``--scenario`` (a log, a binary) from being read into memory and parsed.
MAX_TOML_BYTES = 1 << 20

_TYPE_NAMES = {dict: "table", list: "array", tuple: "array", str: "string", bool: "boolean",
               int: "integer", float: "float", type(None): "None"}


def did_you_mean(name: Any, choices: Iterable[Any]) -> str:
    """``"; did you mean 'x'?"`` for the closest of ``choices`` to ``name``, else ``""``.

    Parameters
    ----------
    name : object
        What the user wrote (converted with ``str``).
    choices : iterable of str
        The accepted names.

    Returns
    -------
    str
        The hint, ready to append to a rule, or the empty string when nothing is close.
    """
    near = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1)
    return f"; did you mean {near[0]!r}?" if near else ""


def type_name(value: Any) -> str:
    """The TOML name of a value's type (``table``, ``array``, ``string``, ``float``...)."""
    return _TYPE_NAMES.get(type(value), type(value).__name__)


def toml_key(key: Any) -> str:
    """A key as written in a TOML path: bare if it can be, else a quoted string."""
    text = str(key)
    if text and all(c.isascii() and (c.isalnum() or c in "_-") for c in text):
        return text
    return json.dumps(text)


def join_path(where: str, key: Any) -> str:
    """The TOML path of ``key`` inside the table at ``where`` (``""`` is the root)."""
    key = toml_key(key)
    return f"{where}.{key}" if where else key


def check_keys(table: Mapping, allowed: Iterable[str], where: str) -> None:
    """Refuse any key of ``table`` not in ``allowed``.

    Raises
    ------
    ScenarioError
        ``<where>.<key>: unknown key; did you mean '<closest>'?`` for the first unknown key.
    """
    allowed = list(allowed)
    known = set(allowed)
    for key in table:
        if key not in known:
            raise ScenarioError(join_path(where, key), f"unknown key{did_you_mean(key, sorted(known))}")


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def read_number(value: Any, path: str, positive: bool = False, nonneg: bool = False) -> float:
    """A finite real number (``int`` or ``float``; not a boolean, not complex) as ``float``.

    Parameters
    ----------
    value : object
        The value read.
    path : str
        Its TOML path, for the message.
    positive, nonneg : bool
        Also require ``> 0`` or ``>= 0``.
    """
    if not _is_real(value):
        raise ScenarioError(path, f"must be a number, got {type_name(value)}")
    try:
        x = float(value)
    except OverflowError:
        raise ScenarioError(path, "must be finite, got an integer too large for a float") from None
    if not math.isfinite(x):
        raise ScenarioError(path, f"must be finite, got {x}")
    if positive and not x > 0:
        raise ScenarioError(path, f"must be positive, got {x}")
    if nonneg and not x >= 0:
        raise ScenarioError(path, f"must be non-negative, got {x}")
    return x


def read_integer(value: Any, path: str, minimum: int | None = None, maximum: int | None = None) -> int:
    """An ``int`` within ``[minimum, maximum]``; a float (even ``8.0``) or boolean is refused."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(path, f"must be an integer, got {type_name(value)}")
    if minimum is not None and value < minimum:
        raise ScenarioError(path, f"must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ScenarioError(path, f"must be <= {maximum}, got {value}")
    return int(value)


def read_bool(value: Any, path: str) -> bool:
    """``true`` or ``false`` (a number is refused)."""
    if not isinstance(value, bool):
        raise ScenarioError(path, f"must be true or false, got {type_name(value)}")
    return value


def read_string(value: Any, path: str, choices: Sequence[str] | None = None) -> str:
    """A string, optionally one of ``choices``."""
    if not isinstance(value, str):
        raise ScenarioError(path, f"must be a string, got {type_name(value)}")
    if choices is not None and value not in choices:
        raise ScenarioError(path, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def read_vector(value: Any, path: str, n: int) -> tuple[float, ...]:
    """An array of exactly ``n`` finite numbers (each checked by :func:`read_number`)."""
    if not isinstance(value, (list, tuple)):
        raise ScenarioError(path, f"must be an array of {n} numbers, got {type_name(value)}")
    if len(value) != n:
        raise ScenarioError(path, f"must have length {n}, got {len(value)}")
    return tuple(read_number(v, f"{path}[{k}]") for k, v in enumerate(value))


def read_matrix(value: Any, path: str, n: int) -> tuple[tuple[float, ...], ...]:
    """An ``n`` × ``n`` array of arrays of finite numbers."""
    if not isinstance(value, (list, tuple)) or len(value) != n or not all(
        isinstance(row, (list, tuple)) for row in value
    ):
        raise ScenarioError(path, f"must be a {n}x{n} array of arrays")
    return tuple(read_vector(row, f"{path}[{k}]", n) for k, row in enumerate(value))


_KINDS = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"))


def _not_regular(mode: int) -> str | None:
    """Why a file of this mode cannot be read as TOML, or ``None`` for a regular file."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return os.strerror(errno.EISDIR)
    kind = next((name for test, name in _KINDS if test(mode)), "not a file")
    return f"not a regular file ({kind})"


def _read_bytes(p: Path, what: str, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; never blocks on a FIFO."""
    def refuse(reason: str) -> ScenarioError:
        return ScenarioError("", f"cannot read {what} {str(p)!r}: {reason}")

    def too_large(size: int) -> ScenarioError:
        return refuse(f"{size} bytes is larger than the limit of {max_bytes} bytes")

    try:
        st = os.stat(p)  # stat first: opening a FIFO would block until a writer comes
        reason = _not_regular(st.st_mode)
        if reason:
            raise refuse(reason)
        if st.st_size > max_bytes:
            raise too_large(st.st_size)
        # O_NONBLOCK: if the file was swapped for a FIFO since the stat, open returns at once
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            reason = _not_regular(os.fstat(fh.fileno()).st_mode)
            if reason:
                raise refuse(reason)
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise refuse(str(exc.strerror or exc)) from None
    if len(data) > max_bytes:
        raise too_large(len(data))
    return data


def load_toml_file(path: str | Path, what: str = "TOML file", max_bytes: int = MAX_TOML_BYTES) -> dict:
    """Read and parse a TOML file, every failure one line.

    Parameters
    ----------
    path : str or Path
        The file.
    what : str
        What it is, for messages (``"scenario file"``, ``"sweep spec"``).
    max_bytes : int
        Size cap (default :data:`MAX_TOML_BYTES`).

    Returns
    -------
    dict
        The parsed document.

    Raises
    ------
    ScenarioError
        With an empty path: ``cannot read <what> '<path>': <reason>`` when the file is
        missing, unreadable, not a regular file or too large;
        ``<path>: not valid TOML: <reason>`` when it is not UTF-8 or not TOML.
    """
    p = Path(path)
    data = _read_bytes(p, what, max_bytes)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError("", f"{p}: not valid TOML: not UTF-8 text (byte {exc.start})") from None
    # universal newlines, as Path.read_text reads (the messages' line numbers depend on it)
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"{p}: not valid TOML: {exc}") from None
