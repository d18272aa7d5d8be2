"""The C that the export writes by hand, rendered from jinja2 templates (package data).

The templates (``formlearn_sym/export/templates``) hold the C; Python prepares the numbers and
names they take. Blocks and loops take their whole lines (``trim_blocks``, ``lstrip_blocks``),
an undefined name is an error, and the rendering is deterministic: the same data give the
same bytes. CasADi's generated units are not rendered here (:mod:`formlearn_sym.export.codegen`).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, Iterable

__all__ = ["render", "braced"]


def braced(items: Iterable[Any]) -> str:
    """A C initializer ``{a, b, c}`` of already formatted items (a template filter)."""
    return "{" + ", ".join(str(v) for v in items) + "}"


@lru_cache(maxsize=1)
def _env():
    import jinja2

    env = jinja2.Environment(loader=jinja2.PackageLoader("formlearn_sym.export", "templates"),
                             autoescape=False, undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True, trim_blocks=True, lstrip_blocks=True)
    env.filters["braced"] = braced
    return env


def render(template: str, **data: Any) -> str:
    """The text of ``templates/<template>`` with ``data``."""
    return _env().get_template(template).render(**data)
