"""Render an FMU's text: modelDescription.xml and the C wrapper, from jinja2 templates.

The templates (package data, ``formlearn_sym/deploy/templates``) are

* ``fmi2_model.xml.j2`` / ``fmi3_model.xml.j2``: the model descriptions;
* ``fmi2.c.j2`` / ``fmi3.c.j2``: every entry point of the FMI version, around a *core*
  that knows nothing of FMI: ``agent_core.c.j2`` (the generated firmware step and the
  boot message) or ``plant_core.c.j2`` (the generated plant (1), integrated by RK4);
* ``fmu_values.c.j2``: the value arrays and the block table, shared by both.

Everything rendered is deterministic: the same model gives the same bytes.
"""

from __future__ import annotations

from functools import lru_cache

from .. import __version__
from .fmi_model import Block, FmuModel

__all__ = ["render_model_description", "render_wrapper", "TOOL"]

#: generationTool of the model descriptions.
TOOL = f"formlearn_sym {__version__}"

_TYPE_CODES = {"Real": "T_REAL", "Boolean": "T_BOOL", "Integer": "T_INT"}
_FMI3_TYPE = {"Real": "Float64", "Boolean": "Boolean", "Integer": "Int32"}

# where the agent core finds each firmware input and puts each output (by CasADi name)
_ARG = {"h": "&s->real[H_AT]", "nbr_msgs": "&s->real[NBR_MSGS_AT]",
        "nbr_weights": "&s->real[NBR_WEIGHTS_AT]", "eta": "&s->real[ETA_AT]",
        "nu": "&s->real[NU_AT]", "chi_hat": "s->chi", "A_hat": "s->A", "W": "s->W",
        "xi": "s->xi", "tau_applied": "&s->real[TAU_APPLIED_AT]"}
_RES = {"tau": "s->tau_n", "chi_hat_next": "s->chi_n", "A_hat_next": "s->A_n",
        "W_next": "s->W_n", "msg": "s->msg_n", "z1": "s->z1_n", "xi_next": "s->xi_n"}


@lru_cache(maxsize=1)
def _env():
    import jinja2

    env = jinja2.Environment(loader=jinja2.PackageLoader("formlearn_sym.deploy", "templates"),
                             autoescape=jinja2.select_autoescape(["xml.j2"], default=False),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
    env.filters["repr"] = lambda v: repr(float(v))
    return env


def _output_dependencies(m: FmuModel, b: Block) -> str | None:
    """ModelStructure dependencies of an output: "" (no input) or None (all inputs).

    The plant's outputs are its state; an agent's ``msg`` is latched (the boot message
    at exitInitializationMode, then every doStep's); ``tau`` and ``z1`` follow the inputs
    in the feedthrough mode, so they are declared dependent on all of them."""
    if m.kind == "plant" or b.name == "msg":
        return ""
    return None


def _scalar_rows(m: FmuModel) -> tuple[list[dict], list[dict]]:
    rows, outputs = [], []
    for b in m.blocks:
        for k, name in enumerate(b.element_names()):
            rows.append({"name": name, "vr": b.vr + k, "description": b.description,
                         "causality": b.causality, "variability": b.variability,
                         "initial": "calculated" if b.causality == "output" else None,
                         "type": b.type, "start": None if b.start is None else b.start_text(k)})
            if b.causality == "output":
                outputs.append({"index": len(rows), "dependencies": _output_dependencies(m, b)})
    return rows, outputs


def render_model_description(m: FmuModel, token: str, version: str = "2") -> str:
    """``modelDescription.xml`` of ``m`` for FMI ``version`` ("2" or "3")."""
    if version == "2":
        rows, outputs = _scalar_rows(m)
        return _env().get_template("fmi2_model.xml.j2").render(
            m=m, token=token, tool=TOOL, variables=rows, outputs=outputs)
    if version != "3":
        raise ValueError(f"FMI version must be '2' or '3', got {version!r}")
    arrays = []
    for b in m.blocks:
        arrays.append({"b": b, "type": _FMI3_TYPE[b.type], "dims": b.fmi3_dims(),
                       "start": None if b.start is None else b.start_text(),
                       "initial": "calculated" if b.causality == "output" else None,
                       "dependencies": _output_dependencies(m, b) if b.causality == "output" else None})
    return _env().get_template("fmi3_model.xml.j2").render(m=m, token=token, tool=TOOL, arrays=arrays)


def _lines(values, per_line: int = 4) -> list[str]:
    vals = [repr(float(v)) for v in values] or ["0.0"]
    return [", ".join(vals[k:k + per_line]) + "," for k in range(0, len(vals), per_line)]


def render_wrapper(m: FmuModel, token: str, version: str = "2") -> str:
    """The C source of ``m``'s binary for FMI ``version`` ("2" or "3")."""
    if version not in ("2", "3"):
        raise ValueError(f"FMI version must be '2' or '3', got {version!r}")

    def starts(kind):
        return [v for b in m.of_type(kind) for v in b.start] if m.of_type(kind) else []

    ctx = {"m": m, "token": token, "version": version, "tool": TOOL, "blocks": m.blocks, "type_codes": _TYPE_CODES,
           "n_real": m.n_values("Real"), "n_bool": m.n_values("Boolean"),
           "n_int": m.n_values("Integer"),
           "real_start": _lines(v if v is not None else 0.0 for v in _real_starts(m)),
           "bool_start": ", ".join("1" if v else "0" for v in starts("Boolean")) or "0",
           "int_start": ", ".join(str(int(v)) for v in starts("Integer")) or "0",
           "core_template": f"{m.kind}_core.c.j2", "exp_fn": m.functions.get("experience", "")}
    if m.kind == "agent":
        ctx["args"] = {mode: [_ARG[a] for a in names] for mode, names in m.extra["args"].items()}
        ctx["results"] = {mode: [_RES[r] for r in names] for mode, names in m.extra["results"].items()}
    return _env().get_template(f"fmi{version}.c.j2").render(**ctx)


def _real_starts(m: FmuModel) -> list[float]:
    """Start values of every Real entry (0 for the calculated outputs), in value-array order."""
    out = []
    for b in m.of_type("Real"):
        out += list(b.start) if b.start is not None else [0.0] * b.size
    return out
