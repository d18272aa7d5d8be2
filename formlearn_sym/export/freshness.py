"""CI freshness check: regenerate ``generated/`` and compare it byte for byte.

``python -m formlearn_sym.export.freshness [DIR]`` (default ``generated``) reads the
manifest of DIR, regenerates from the same scenario (preset or file) and the weights
copy in DIR into a temporary directory, and exits 1 listing every file that differs,
is missing or is extra (0 if identical). The output depends only on the CasADi version
(a different one is reported as the likely cause), the scenario and the weights.
"""

from __future__ import annotations

import argparse
import difflib
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import casadi as ca

from .codegen import generate, load_generated, read_manifest

__all__ = ["stale_files", "main"]


def stale_files(directory: str | Path = "generated") -> list[str]:
    """Files of ``directory`` that a fresh generation would change.

    Returns
    -------
    list of str
        One line per difference (``"changed: fl_firmware.c"``, ``"missing: ..."``,
        ``"extra: ..."``); empty if the directory is fresh.
    """
    d = Path(directory)
    scenario, _, manifest = load_generated(d)
    src = {k: v for k, v in manifest["scenario"].items() if k in ("preset", "file")}
    weights = d / manifest["weights"]["file"] if manifest["weights"] else None
    problems = []
    with tempfile.TemporaryDirectory() as tmp:
        generate(scenario, tmp, weights=weights, source=src, wire=bool(manifest.get("wire")))
        # hidden files (the folder's lock) are bookkeeping, not generated output
        fresh = {p.name for p in Path(tmp).iterdir() if p.is_file() and not p.name.startswith(".")}
        have = {p.name for p in d.iterdir() if p.is_file() and not p.name.startswith(".")}
        for name in sorted(fresh | have):
            if name not in have:
                problems.append(f"missing: {name}")
            elif name not in fresh:
                problems.append(f"extra: {name}")
            elif (d / name).read_bytes() != (Path(tmp) / name).read_bytes():
                problems.append(f"changed: {name}")
                if name.endswith((".c", ".h", ".json")):
                    diff = difflib.unified_diff(
                        (d / name).read_text().splitlines(),
                        (Path(tmp) / name).read_text().splitlines(),
                        f"committed/{name}", f"fresh/{name}", n=1, lineterm="")
                    problems += ["    " + line for line in list(diff)[:12]]
    if problems and manifest.get("casadi_version") != ca.__version__:
        problems.insert(0, f"note: generated with CasADi {manifest.get('casadi_version')}, "
                           f"this is CasADi {ca.__version__} (pin casadi=={manifest.get('casadi_version')})")
    return problems


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: exit 0 if fresh, 1 if stale (with the list), 2 if unreadable."""
    ap = argparse.ArgumentParser(prog="python -m formlearn_sym.export.freshness",
                                 description="Check that a generated directory is up to date.")
    ap.add_argument("directory", nargs="?", default="generated")
    a = ap.parse_args(argv)
    try:
        read_manifest(a.directory)
        problems = stale_files(a.directory)
    except (OSError, KeyError, ValueError) as exc:
        print(f"freshness: cannot check {a.directory}: {exc}", file=sys.stderr)
        return 2
    if problems:
        man = read_manifest(a.directory)
        src = man["scenario"]
        what = f"--preset {src['preset']}" if "preset" in src else f"--scenario {src['file']}"
        wts = f" --weights {a.directory}/weights.npz" if man["weights"] else ""
        print(f"{a.directory}/ is stale; regenerate with:\n"
              f"  formlearn codegen {what}{wts} --out {a.directory}", file=sys.stderr)
        print("\n".join(problems), file=sys.stderr)
        return 1
    print(f"{a.directory}/ is fresh ({len(list(Path(a.directory).iterdir()))} files)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
