"""The variables of the formlearn FMUs: one table for modelDescription.xml and the C wrapper.

An FMU's interface is a list of :class:`Block` s (a parameter, input or output of one
shape). Every block is stored column-major, as CasADi stores the firmware's matrices, so
the C wrapper hands the firmware pointers into one value array and no copy reorders
anything. The same table gives

* the FMI 2.0 scalar variables, with structured names (``nbr_msgs[r,s]``: entry r of the
  message in slot s; ``A_hat0[r,c]``; indices from 1), one value reference per entry;
* the FMI 3.0 array variables, one value reference per block, with the dimensions listed
  so that FMI's row-major order is the column-major memory (an r×c block is declared
  [c][r]: ``nbr_msgs`` is [K][48], one message per slot);
* the start values the C wrapper compiles in (Python's shortest round-trip ``repr``, so
  the double the XML names is the double the C holds).

:func:`agent_model` describes one agent's firmware step (``agent_<i>``);
:func:`plant_model` one agent's plant (1) (``plant_<i>``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

import numpy as np

from ..export.firmware import slot_table
from ..scenario import Scenario
from ..upper.observer import MESSAGE_SIZE

__all__ = ["Block", "FmuModel", "agent_model", "plant_model", "DEFAULT_SAMPLE_PERIOD",
           "DEFAULT_SUBSTEPS"]

#: Default sample period of an agent FMU (parameter ``h``), s.
DEFAULT_SAMPLE_PERIOD = 0.01
#: Default RK4 substeps per communication step of a plant FMU (parameter ``substeps``).
DEFAULT_SUBSTEPS = 10

_CAUSALITY = {"parameter": 0, "input": 1, "output": 2}


@dataclass(frozen=True)
class Block:
    """One variable of an FMU: a scalar, vector or column-major matrix.

    Attributes
    ----------
    name : str
        Base name (``"nbr_msgs"``); also the C role the wrapper binds it to.
    shape : tuple of int
        (rows, columns).
    causality : {"parameter", "input", "output"}
    variability : {"fixed", "discrete", "continuous"}
    type : {"Real", "Boolean", "Integer"}
    start : tuple or None
        Start values, column-major (None: an output the FMU calculates).
    description : str
    offset : int
        First element in the FMU's value array of this type.
    vr : int
        Value reference of the first element (FMI 2.0) and of the array (FMI 3.0 uses
        :attr:`vr3`).
    vr3 : int
        FMI 3.0 value reference of the whole block.
    """

    name: str
    shape: tuple[int, int]
    causality: str
    variability: str
    type: str
    start: tuple | None
    description: str
    offset: int = 0
    vr: int = 0
    vr3: int = 0

    @property
    def size(self) -> int:
        """Number of entries."""
        return self.shape[0] * self.shape[1]

    @property
    def causality_code(self) -> int:
        """0 parameter, 1 input, 2 output (the C wrapper's table)."""
        return _CAUSALITY[self.causality]

    def element_names(self) -> list[str]:
        """FMI 2.0 structured names of the entries, column-major, indices from 1."""
        r, c = self.shape
        if r * c == 1:
            return [self.name]
        if c == 1:
            return [f"{self.name}[{i + 1}]" for i in range(r)]
        return [f"{self.name}[{i + 1},{j + 1}]" for j in range(c) for i in range(r)]

    def fmi3_dims(self) -> tuple[int, ...]:
        """FMI 3.0 dimensions: none for a scalar, (r,) for a vector, (c, r) for a matrix."""
        r, c = self.shape
        if r * c == 1:
            return ()
        return (r,) if c == 1 else (c, r)

    def start_text(self, k: int | None = None) -> str:
        """Start value(s) as XML text: entry ``k``, or all (FMI 3.0, space separated)."""
        vals = self.start if k is None else (self.start[k],)
        return " ".join(_lit(v, self.type) for v in vals)


def _lit(v, kind: str) -> str:
    if kind == "Real":
        return repr(float(v))
    if kind == "Boolean":
        return "true" if v else "false"
    return str(int(v))


@dataclass(frozen=True)
class FmuModel:
    """Everything that defines one FMU (interface, firmware functions, identity).

    Attributes
    ----------
    identifier : str
        modelIdentifier and file stem (``agent_3``, ``plant_3``).
    kind : {"agent", "plant"}
    agent_id : int
    blocks : tuple of Block
        In ModelVariables order.
    description : str
    step_size : float
        DefaultExperiment stepSize (the agent's sample period).
    fixed_step : bool
        True for an agent (every doStep is one sample period h).
    functions : dict
        C names of the firmware functions the wrapper calls, by role.
    extra : dict
        Kind-specific settings for the templates (slot count, neuron count, ...).
    """

    identifier: str
    kind: str
    agent_id: int
    blocks: tuple[Block, ...]
    description: str
    step_size: float
    fixed_step: bool
    functions: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def of_type(self, kind: str) -> list[Block]:
        """The blocks of one FMI type (``"Real"``, ``"Boolean"``, ``"Integer"``)."""
        return [b for b in self.blocks if b.type == kind]

    def n_values(self, kind: str) -> int:
        """Number of entries of one type (the C value array's length)."""
        return sum(b.size for b in self.of_type(kind))

    def block(self, name: str) -> Block:
        """The block called ``name``."""
        for b in self.blocks:
            if b.name == name:
                return b
        raise KeyError(name)

    def has(self, name: str) -> bool:
        """Whether the FMU has a block called ``name``."""
        return any(b.name == name for b in self.blocks)

    def token(self, *extra: bytes) -> str:
        """The GUID / instantiation token: a hash of the interface, the functions and ``extra``."""
        h = hashlib.sha256(json.dumps([self.identifier, self.kind, self.functions, self.extra,
                                       [(b.name, b.shape, b.causality, b.type, b.start)
                                        for b in self.blocks]], sort_keys=True).encode())
        for e in extra:
            h.update(e)
        d = h.hexdigest()
        return f"{{{d[0:8]}-{d[8:12]}-{d[12:16]}-{d[16:20]}-{d[20:32]}}}"


def _layout(blocks: list[Block]) -> tuple[Block, ...]:
    """Offsets per type, FMI 2.0 value references unique over all types (0, 1, ...), FMI 3.0
    value references one per block from 1 (0 is the independent variable ``time``)."""
    out, offsets, vr = [], {}, 0
    for k, b in enumerate(blocks):
        off = offsets.get(b.type, 0)
        offsets[b.type] = off + b.size
        out.append(Block(b.name, b.shape, b.causality, b.variability, b.type, b.start,
                         b.description, off, vr, k + 1))
        vr += b.size
    return tuple(out)


def _real(name, shape, causality, variability, start, description) -> Block:
    st = None if start is None else tuple(float(v) for v in np.asarray(start, float).ravel(order="F"))
    return Block(name, shape, causality, variability, "Real", st, description)


def agent_model(scenario: Scenario, agent_id: int, manifest: dict, h: float = DEFAULT_SAMPLE_PERIOD) -> FmuModel:
    """The FMU of agent ``agent_id``'s firmware step (``agent_<id>``).

    Parameters
    ----------
    scenario : Scenario
    agent_id : int
    manifest : dict
        The generation's manifest (which steps exist and their inputs and outputs).
    h : float
        Default sample period (parameter ``h``).

    Returns
    -------
    FmuModel
        Parameters ``h``, ``nbr_weights`` (K), ``chi_hat0`` (6), ``A_hat0`` (6×6),
        ``experience`` (with weights), ``feedthrough``; inputs ``nbr_msgs`` (48×K),
        ``eta``, ``nu`` (3) and ``tau_applied`` (3, rate-limited thrusters with
        anti-windup); outputs ``tau``, ``msg`` (48), ``z1``.
    """
    fns = manifest["functions"]
    learn = f"fl_step_learning_{agent_id}"
    if learn not in fns:
        raise KeyError(f"the generation has no {learn}")
    exp = f"fl_step_experience_{agent_id}"
    nodes, weights = slot_table(scenario, agent_id)
    K = len(nodes)
    conv = scenario.leader.estimates0 == "converged"
    chi0 = np.asarray(scenario.leader.chi0, float) if conv else np.zeros(6)
    A0 = np.asarray(scenario.leader.A0, float) if conv else np.zeros((6, 6))
    learn_in = [r["name"] for r in fns[learn]["inputs"]]
    blocks = [
        _real("h", (1, 1), "parameter", "fixed", [h], "sample period: every doStep is one step of this length, s"),
        _real("nbr_weights", (K, 1), "parameter", "fixed", weights,
              f"a_ij of each message slot (slots hear nodes {nodes}; -1 unused, weight 0)"),
        _real("chi_hat0", (6, 1), "parameter", "fixed", chi0, "observer state chi_hat at the start"),
        _real("A_hat0", (6, 6), "parameter", "fixed", A0, "observer matrix A_hat at the start (column-major)"),
    ]
    if exp in fns:
        blocks.append(Block("experience", (1, 1), "parameter", "fixed", "Boolean", (False,),
                            "run the experience step (27) with the learned weights compiled in, "
                            "instead of learning (16)(17) from resources/W0.bin"))
    blocks.append(Block("feedthrough", (1, 1), "parameter", "fixed", "Boolean", (False,),
                        "false: tau and z1 are latched at doStep (the step of the inputs set "
                        "before it); true: tau and z1 follow the current inputs at once"))
    blocks += [
        _real("nbr_msgs", (MESSAGE_SIZE, K), "input", "discrete", np.zeros((MESSAGE_SIZE, K)),
              "message of each slot's node describing the current time (column per slot)"),
        _real("eta", (3, 1), "input", "discrete", np.zeros(3), "measured pose [x, y, psi] (m, m, rad)"),
        _real("nu", (3, 1), "input", "discrete", np.zeros(3), "measured body velocity [u, v, r] (m/s, m/s, rad/s)"),
    ]
    if "tau_applied" in learn_in:
        blocks.append(_real("tau_applied", (3, 1), "input", "discrete", np.zeros(3),
                            "thrust the rate-limited thrusters deliver (N, N, N m)"))
    blocks += [
        _real("tau", (3, 1), "output", "discrete", None, "thrust command held over the step (N, N, N m)"),
        _real("msg", (MESSAGE_SIZE, 1), "output", "discrete", None,
              "this agent's broadcast describing the current time [chi_hat, vec A_hat, chi_hat_dot]"),
        _real("z1", (3, 1), "output", "discrete", None, "tracking error of the step (m, m, rad)"),
    ]
    res = {m: [r["name"] for r in fns[f]["outputs"]] for m, f in (("learning", learn), ("experience", exp))
           if f in fns}
    args = {m: [r["name"] for r in fns[f]["inputs"]] for m, f in (("learning", learn), ("experience", exp))
            if f in fns}
    functions = {"learning": learn, "message": "fl_message"}
    if exp in fns:
        functions["experience"] = exp
    return FmuModel(
        f"agent_{agent_id}", "agent", agent_id, _layout(blocks),
        f"formlearn_sym firmware step of agent {agent_id} (scenario {scenario.name}, structure "
        f"hash {scenario.structure_hash()})", float(h), True, functions,
        {"n_slots": K, "n_neurons": scenario.lattice.size, "slot_nodes": nodes,
         "args": args, "results": res})


def plant_model(scenario: Scenario, agent_id: int, h: float = DEFAULT_SAMPLE_PERIOD,
                substeps: int = DEFAULT_SUBSTEPS) -> FmuModel:
    """The FMU of agent ``agent_id``'s plant (1), ``M ν̇ + C(ν)ν + D(ν)ν = τ + Δ``, ``η̇ = J(ψ)ν``.

    Integrated by classical RK4 with ``substeps`` equal substeps per communication step,
    τ held (the calm sea: no current, waves or actuator lag).

    Returns
    -------
    FmuModel
        Parameters ``eta0``, ``nu0`` (3), ``substeps`` (Integer); input ``tau`` (3);
        outputs ``eta``, ``nu`` (3).
    """
    a = next(a for a in scenario.agents if a.id == agent_id)
    blocks = [
        _real("eta0", (3, 1), "parameter", "fixed", a.eta0, "initial pose (m, m, rad)"),
        _real("nu0", (3, 1), "parameter", "fixed", a.nu0, "initial body velocity (m/s, m/s, rad/s)"),
        Block("substeps", (1, 1), "parameter", "fixed", "Integer", (int(substeps),),
              "RK4 substeps per communication step (at least 1)"),
        _real("tau", (3, 1), "input", "continuous", np.zeros(3), "applied thrust, held over the step (N, N, N m)"),
        _real("eta", (3, 1), "output", "continuous", None, "pose [x, y, psi] (m, m, rad)"),
        _real("nu", (3, 1), "output", "continuous", None, "body velocity [u, v, r] (m/s, m/s, rad/s)"),
    ]
    return FmuModel(
        f"plant_{agent_id}", "plant", agent_id, _layout(blocks),
        f"formlearn_sym plant (1) of agent {agent_id} (scenario {scenario.name}), RK4", float(h),
        False, {"plant": f"fl_plant_{agent_id}"}, {})
