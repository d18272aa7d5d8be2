"""The package's layers: each package imports only what its ``__init__`` says.

Every package's docstring says in its second paragraph what it holds and what it may import
("Holds ...; may import A, B and the base modules."); the base modules are the top-level
modules of formlearn_sym. Imports are read from the source with ``ast``: an import inside a
function counts, one under ``if TYPE_CHECKING`` (type hints only) does not.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "formlearn_sym"
ROOT = PACKAGE.name


def _modules() -> dict[str, Path]:
    out = {}
    for f in sorted(PACKAGE.rglob("*.py")):
        parts = list(f.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = f
    return out


MODULES = _modules()
PACKAGES = sorted(m for m, f in MODULES.items() if f.name == "__init__.py")
BASE = sorted(m.rpartition(".")[2] for m, f in MODULES.items()
              if m.count(".") == 1 and f.name != "__init__.py")


def _known(name: str) -> str:
    """The module (or package) ``name`` stands for: its longest prefix that exists."""
    while name not in MODULES:
        name = name.rpartition(".")[0]
    return name


class _Imports(ast.NodeVisitor):
    """The modules of the package one module imports (not under ``if TYPE_CHECKING``)."""

    def __init__(self, module: str):
        self.module, self.found = module, set()
        self.package = module if MODULES[module].name == "__init__.py" else module.rpartition(".")[0]

    def visit_If(self, node: ast.If) -> None:
        t = node.test
        if getattr(t, "id", None) == "TYPE_CHECKING" or getattr(t, "attr", None) == "TYPE_CHECKING":
            for n in node.orelse:
                self.visit(n)
            return
        self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        for a in node.names:
            if a.name.split(".")[0] == ROOT:
                self.found.add(_known(a.name))

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level:
            base = self.package.split(".")
            base = base[:len(base) - node.level + 1]
            full = ".".join(base + ([node.module] if node.module else []))
        elif (node.module or "").split(".")[0] == ROOT:
            full = node.module
        else:
            return
        for a in node.names:
            sub = f"{full}.{a.name}"
            self.found.add(sub if sub in MODULES else _known(full))


def _imports(module: str) -> set[str]:
    v = _Imports(module)
    v.visit(ast.parse(MODULES[module].read_text(encoding="utf-8")))
    return v.found - {module}


IMPORTS = {m: _imports(m) for m in MODULES}


def _allowed(package: str) -> tuple[set[str] | None, set[str]]:
    """What the docstring of ``package`` says it may import (None: anything) and never."""
    doc = ast.get_docstring(ast.parse(MODULES[package].read_text(encoding="utf-8"))) or ""
    m = re.search(r"Holds .*?;\s+may\s+import\s+(.*?)\.(?:\s|$)", doc, re.S)
    assert m, f"{package}/__init__.py says neither what it holds nor what it may import"
    text = " ".join(m.group(1).split())
    never = set(re.findall(r"never the (\w+)", text))
    text = re.sub(r"\([^)]*\)", "", text)  # asides name no permission
    if "every other package" in text:
        return None, never
    return set(re.findall(r"\w+", text)), never


def _owner(module: str) -> str:
    """The innermost package whose docstring rules ``module``."""
    return module if MODULES[module].name == "__init__.py" else module.rpartition(".")[0]


@pytest.mark.parametrize("package", PACKAGES)
def test_a_package_imports_only_what_its_init_says(package):
    allowed, never = _allowed(package)
    wrong = []
    for module in (m for m in MODULES if _owner(m) == package):
        for target in IMPORTS[module]:
            if target == package or target.startswith(package + "."):
                continue  # inside the package
            layer = target.split(".")[1] if "." in target else ROOT
            if layer in BASE or target == ROOT:
                continue  # the base modules, the package's version
            if layer in never or (allowed is not None and layer not in allowed):
                wrong.append(f"{module} -> {target}")
    assert not wrong, f"{package} may import {sorted(allowed or ['anything'])}: " + ", ".join(wrong)


def test_the_checks_see_a_forbidden_import(monkeypatch):
    # the network's docstring forbids the solver: an import of it is caught
    monkeypatch.setitem(IMPORTS, f"{ROOT}.network.params",
                        IMPORTS[f"{ROOT}.network.params"] | {f"{ROOT}.solver.engine"})
    with pytest.raises(AssertionError, match=r"network\.params -> formlearn_sym\.solver\.engine"):
        test_a_package_imports_only_what_its_init_says(f"{ROOT}.network")


def _long_functions(path: Path) -> list[tuple[str, int]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            if n >= 80:
                out.append((node.name, n))
    return out


@pytest.mark.parametrize("module", sorted(MODULES), ids=str)
def test_every_module_under_600_lines_and_its_functions_under_80(module):
    # issue 26's size rule (modules under 600 lines, functions under 80), for every module
    path = MODULES[module]
    assert len(path.read_text(encoding="utf-8").splitlines()) < 600, module
    assert not _long_functions(path), _long_functions(path)


def test_at_most_12_modules_at_the_top():
    top = [m for m, f in MODULES.items() if m.count(".") == 1 and f.name != "__init__.py"]
    assert len(top) <= 12, sorted(top)


def test_the_size_rule_sees_a_long_function(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n" + "    x = 1\n" * 85)
    assert _long_functions(f) == [("f", 86)]
