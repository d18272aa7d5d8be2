"""Scenario: everything that defines one simulation study, as frozen dataclasses.

A scenario is data, never code. It is read from TOML (:func:`load_scenario`,
:func:`load_preset`) and validated once, at load time; every error names the TOML
path of the field and the rule it breaks (:class:`~formlearn_sym.errors.ScenarioError`).

The two shipped presets (``scaled``, the default, and ``paper``) reconstruct the
paper's Table I and Fig. 3, which did not survive in our copy of the paper; see
``docs/presets.md``.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import hashlib
import json
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .errors import ScenarioError
from .expr import ExpressionError, check_expression, evaluate_expression

__all__ = [
    "Hydrodynamics",
    "Agent",
    "Leader",
    "Gains",
    "Lattice",
    "Phases",
    "SolverSettings",
    "Envelope",
    "Scenario",
    "PRESETS",
    "load_preset",
    "load_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
    "validate",
    "ScenarioWarning",
    "MAX_NEURONS",
]

#: Largest lattice accepted: the learning state holds 3·N_n weights per agent.
MAX_NEURONS = 100_000

PRESETS: tuple[str, ...] = ("scaled", "paper", "scaled_original")


class ScenarioWarning(UserWarning):
    """A scenario is valid but probably not what was meant (e.g. lattice too small)."""


Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Hydrodynamics:
    """Hydrodynamic coefficients of one AUV, notation of Fossen / CyberShip II.

    All default to zero except ``m`` and ``I_z``, which must be given. See eq. (1) and
    ``docs/presets.md`` for how M, C(ν) and D(ν) are built from them.
    """

    m: float
    I_z: float
    x_g: float = 0.0
    X_udot: float = 0.0
    Y_vdot: float = 0.0
    Y_rdot: float = 0.0
    N_rdot: float = 0.0
    X_u: float = 0.0
    X_uu: float = 0.0
    Y_v: float = 0.0
    Y_vv: float = 0.0
    Y_rv: float = 0.0
    Y_r: float = 0.0
    Y_vr: float = 0.0
    Y_rr: float = 0.0
    N_v: float = 0.0
    N_vv: float = 0.0
    N_rv: float = 0.0
    N_r: float = 0.0
    N_vr: float = 0.0
    N_rr: float = 0.0

    def mass_matrix(self) -> np.ndarray:
        """Inertia matrix M = M_RB + M_A of eq. (1) (known to the controller)."""
        m11 = self.m - self.X_udot
        m22 = self.m - self.Y_vdot
        m23 = self.m * self.x_g - self.Y_rdot
        m33 = self.I_z - self.N_rdot
        return np.array([[m11, 0.0, 0.0], [0.0, m22, m23], [0.0, m23, m33]])

    def scaled(self, s: float) -> "Hydrodynamics":
        """Every coefficient except ``x_g`` multiplied by ``s`` (presets' agent variation)."""
        vals = {f.name: getattr(self, f.name) * (1.0 if f.name == "x_g" else s)
                for f in dataclasses.fields(self)}
        return Hydrodynamics(**vals)


@dataclass(frozen=True)
class Agent:
    """One AUV of the formation.

    Attributes
    ----------
    id : int
        Node number in the digraph, 1..N (0 is the virtual leader).
    hydro : Hydrodynamics
        Its (unknown to the controller, except M) dynamics.
    delta : tuple of 3 str
        Unmodelled dynamics Δ_i(χ_i) of eq. (1), expressions over u, v, r, x, y, psi.
    eta0 : Vec3
        Initial pose η_i(0) = [x, y, ψ].
    nu0 : Vec3
        Initial body velocity ν_i(0) = [u, v, r]; default zero.
    offset : Vec3
        Formation offset d_i: η_d,i = η_0 + d_i.
    """

    id: int
    hydro: Hydrodynamics
    delta: tuple[str, str, str] = ("0", "0", "0")
    eta0: Vec3 = (0.0, 0.0, 0.0)
    nu0: Vec3 = (0.0, 0.0, 0.0)
    offset: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Leader:
    """Virtual leader χ̇0 = A0 χ0 of eq. (2).

    Attributes
    ----------
    A0 : tuple of 6 rows of 6 floats
        System matrix acting on χ0 = col(η0, ν0).
    chi0 : tuple of 6 floats
        Initial state χ0(0).
    period_s : float or None
        Period of the reference orbit; ``None`` derives 2π / (smallest non-zero |Im λ(A0)|).
    """

    A0: tuple[tuple[float, ...], ...]
    chi0: tuple[float, ...]
    period_s: float | None = None

    @property
    def period(self) -> float:
        """Leader period in seconds (explicit, else from the eigenvalues of A0)."""
        if self.period_s is not None:
            return float(self.period_s)
        lam = np.linalg.eigvals(np.asarray(self.A0, dtype=float))
        w = np.abs(lam.imag)
        w = w[w > 1e-9]
        if w.size == 0:
            raise ScenarioError("leader.period_s", "A0 has no oscillatory mode; give period_s")
        return float(2.0 * math.pi / w.min())


@dataclass(frozen=True)
class Gains:
    """Observer and controller gains (Theorems 1–2).

    Attributes
    ----------
    beta1, beta2 : float
        Observer gains of eqs. (3) and (4); default 5 (paper).
    K1, K2 : 3×3 matrices
        Backstepping gains of eqs. (10) and (16); symmetric positive definite.
    Gamma : float
        Adaptation gain Γ of eq. (17); default 10 (paper).
    sigma : float
        σ-modification of eq. (17); default 1e-4 (paper).
    """

    beta1: float = 5.0
    beta2: float = 5.0
    K1: Matrix3 = ((30.0, 0, 0), (0, 30.0, 0), (0, 0, 30.0))
    K2: Matrix3 = ((50.0, 0, 0), (0, 50.0, 0), (0, 0, 50.0))
    Gamma: float = 10.0
    sigma: float = 1e-4


@dataclass(frozen=True)
class Lattice:
    """Regular lattice of Gaussian RBF centres over the NN input Z = ν (eq. 15).

    Attributes
    ----------
    lower, upper : Vec3
        Box corners; centres are evenly spaced including both ends.
    nodes : tuple of 3 int
        Centres per axis (paper: 8 × 8 × 8).
    widths : Vec3
        Per-axis widths γ_k of s_j(Z) = exp(−Σ_k ((Z_k − ξ_jk)/γ_k)²).
    """

    lower: Vec3 = (-100.0, -100.0, -100.0)
    upper: Vec3 = (100.0, 100.0, 100.0)
    nodes: tuple[int, int, int] = (8, 8, 8)
    widths: Vec3 = (60.0, 60.0, 60.0)

    @property
    def size(self) -> int:
        """Number of neurons N_n."""
        return int(np.prod(self.nodes))

    def axes(self) -> list[np.ndarray]:
        """Centre coordinates along each axis."""
        return [np.linspace(lo, hi, n) for lo, hi, n in zip(self.lower, self.upper, self.nodes)]

    def centres(self) -> np.ndarray:
        """All centres ξ_j, shape (N_n, 3), axis 0 slowest (C order of ``nodes``)."""
        grids = np.meshgrid(*self.axes(), indexing="ij")
        return np.stack([g.ravel() for g in grids], axis=1)


@dataclass(frozen=True)
class Phases:
    """Durations of the learning (16)(17) and experience (27) phases.

    Attributes
    ----------
    learning_s : float
        Length of the learning phase.
    window_periods : float
        The averaging window of eq. (24) is the last ``window_periods`` leader periods
        of the learning phase (default 2).
    experience_s : float
        Length of the experience phase (27), run from the same initial conditions.
    metric_periods : float
        Tracking RMS figures are taken over the last ``metric_periods`` periods of a phase.
    """

    learning_s: float = 1000.0
    window_periods: float = 2.0
    experience_s: float = 260.0
    metric_periods: float = 2.0


@dataclass(frozen=True)
class SolverSettings:
    """CVODES settings (see :mod:`formlearn_sym.simulate`).

    Attributes
    ----------
    method : {"bdf", "adams"}
        Linear multistep method (default ``bdf``). ``bdf``: Newton iteration with a
        sparse LU of the Newton matrix built from the block Jacobian of
        :mod:`formlearn_sym.newton`; it steps over the stiff error loops (eigenvalues
        to −114 1/s on ``scaled``) and is the measured fastest with ``compile = true``
        (1000 s of learning in 9.4 s vs 17.1 s, docs/speed.md). ``adams``: functional
        iteration, no Jacobian, stability-limited to ~8 ms steps; the faster choice
        on CasADi's virtual machine (``compile = false`` or no C compiler).
    rtol, atol : float
        Tolerances.
    output_dt : float
        Spacing of the output grid.
    chunk_s : float
        The run is integrated in chunks of this length (progress, divergence checks).
    max_num_steps : int
        CVODES step limit per chunk.
    min_step : float
        Smallest step CVODES may take; a diverging run hits it at once instead of
        grinding through ``max_num_steps`` ever smaller steps (default 1e-9 s).
    compile : bool
        Compile the composed network right-hand side to C with gcc, cached on disk by
        the hash of the generated C; same trajectory as the virtual machine to
        round-off; falls back to the virtual machine with a warning when no compiler is
        found (docs/speed.md).
    """

    method: str = "bdf"
    rtol: float = 1e-6
    atol: float = 1e-8
    output_dt: float = 0.1
    chunk_s: float = 20.0
    max_num_steps: int = 100000
    min_step: float = 1e-9
    compile: bool = True


@dataclass(frozen=True)
class Envelope:
    """Divergence envelope: a run stops cleanly when a state leaves it.

    Attributes
    ----------
    nu_factor : float
        |ν_k − centre_k| may not exceed ``nu_factor`` × the lattice half-width of axis k
        (far beyond it the RBF network cannot represent F). The default, 1000, lets
        through the violent but recovering start of ``scaled`` (|r| reaches 33 rad/s
        at t = 0.2 s against a half-width of 0.1) and stops ``paper`` long before it
        overflows.
    max_abs : float
        Any state with |x| above this counts as diverged.
    """

    nu_factor: float = 1000.0
    max_abs: float = 1e6


@dataclass(frozen=True)
class Scenario:
    """A complete study: agents, digraph, leader, gains, lattice, phases, solver.

    Attributes
    ----------
    name : str
        Short name, used for output folders.
    agents : tuple of Agent
        Agents 1..N in id order.
    edges : tuple of (int, int, float)
        Digraph edges ``(j, i, a_ij)``: agent i hears node j with weight a_ij > 0;
        node 0 is the leader.
    leader, gains, lattice, phases, solver, envelope
        See the respective classes.
    description : str
        Free text.
    """

    name: str
    agents: tuple[Agent, ...]
    edges: tuple[tuple[int, int, float], ...]
    leader: Leader
    gains: Gains = field(default_factory=Gains)
    lattice: Lattice = field(default_factory=Lattice)
    phases: Phases = field(default_factory=Phases)
    solver: SolverSettings = field(default_factory=SolverSettings)
    envelope: Envelope = field(default_factory=Envelope)
    description: str = ""

    @property
    def n_agents(self) -> int:
        """Number of AUVs N."""
        return len(self.agents)

    def replace(self, **changes: Any) -> "Scenario":
        """A copy with top-level fields replaced, re-validated."""
        new = dataclasses.replace(self, **changes)
        validate(new)
        return new

    def with_updates(self, updates: Mapping[str, Any]) -> "Scenario":
        """A copy with dotted TOML paths set, e.g. ``{"gains.Gamma": 50}``; re-validated."""
        data = scenario_to_dict(self)
        for key, value in updates.items():
            node = data
            parts = str(key).split(".")
            try:
                for p in parts[:-1]:
                    node = node[int(p)] if isinstance(node, list) else node.setdefault(p, {})
                last = parts[-1]
                if isinstance(node, list):
                    node[int(last)] = value
                elif isinstance(node, dict):
                    node[last] = value
                else:
                    raise TypeError
            except (ValueError, IndexError, TypeError, AttributeError):
                raise ScenarioError(str(key), "no such field to update") from None
        return scenario_from_dict(data, source=f"{self.name} with updates")

    def structure_hash(self) -> str:
        """SHA-256 of the whole scenario as canonical JSON (16 hex digits)."""
        blob = json.dumps(scenario_to_dict(self), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


# ----------------------------------------------------------------------------- loading

_HYDRO_FIELDS = tuple(f.name for f in dataclasses.fields(Hydrodynamics))


class _Reader:
    """Walks a TOML table, checking keys, types, shapes and finiteness with paths."""

    def __init__(self, table: Any, path: str):
        if not isinstance(table, dict):
            raise ScenarioError(path or "<root>", f"must be a table, got {_tname(table)}")
        self.table = table
        self.path = path
        self.used: set[str] = set()

    def _p(self, key: str) -> str:
        key = _key(key)
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.table

    def raw(self, key: str, default: Any = ..., required: bool = False) -> Any:
        self.used.add(key)
        if key not in self.table:
            if required or default is ...:
                raise ScenarioError(self._p(key), "required field is missing")
            return default
        return self.table[key]

    def number(self, key, default=..., positive=False, nonneg=False) -> float:
        val = self.raw(key, default)
        return _number(val, self._p(key), positive=positive, nonneg=nonneg)

    def integer(self, key, default=..., minimum=None, maximum=None) -> int:
        val = self.raw(key, default)
        path = self._p(key)
        if isinstance(val, bool) or not isinstance(val, int):
            raise ScenarioError(path, f"must be an integer, got {_tname(val)}")
        if minimum is not None and val < minimum:
            raise ScenarioError(path, f"must be >= {minimum}, got {val}")
        if maximum is not None and val > maximum:
            raise ScenarioError(path, f"must be <= {maximum}, got {val}")
        return int(val)

    def vector(self, key, n, default=...) -> tuple[float, ...]:
        val = self.raw(key, default)
        return _vector(val, self._p(key), n)

    def matrix(self, key, n, default=...) -> tuple[tuple[float, ...], ...]:
        val = self.raw(key, default)
        return _matrix(val, self._p(key), n)

    def gain_matrix(self, key, default=...) -> Matrix3:
        """Scalar k → k·I, list of 3 → diag, 3×3 → as given."""
        val = self.raw(key, default)
        path = self._p(key)
        if isinstance(val, (int, float)) and not isinstance(val, bool):
            k = _number(val, path)
            return tuple(tuple(k if r == c else 0.0 for c in range(3)) for r in range(3))
        if isinstance(val, (list, tuple)) and len(val) == 3 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in val
        ):
            d = _vector(val, path, 3)
            return tuple(tuple(d[r] if r == c else 0.0 for c in range(3)) for r in range(3))
        return _matrix(val, path, 3)

    def string(self, key, default=..., choices=None) -> str:
        val = self.raw(key, default)
        path = self._p(key)
        if not isinstance(val, str):
            raise ScenarioError(path, f"must be a string, got {_tname(val)}")
        if choices is not None and val not in choices:
            raise ScenarioError(path, f"must be one of {', '.join(map(repr, choices))}, got {val!r}")
        return val

    def boolean(self, key, default=...) -> bool:
        val = self.raw(key, default)
        if not isinstance(val, bool):
            raise ScenarioError(self._p(key), f"must be true or false, got {_tname(val)}")
        return val

    def sub(self, key, required=False) -> "_Reader":
        val = self.raw(key, {} if not required else ..., required=required)
        return _Reader(val, self._p(key))

    def finish(self, allowed: Sequence[str] | None = None) -> None:
        """Reject keys that were not read (with a did-you-mean suggestion)."""
        known = set(allowed) if allowed is not None else self.used
        for key in self.table:
            if key not in known and key not in self.used:
                near = difflib.get_close_matches(key, sorted(known | self.used), n=1)
                hint = f"; did you mean {near[0]!r}?" if near else ""
                raise ScenarioError(self._p(key), f"unknown key{hint}")


def _key(key: Any) -> str:
    """A key as written in a TOML path: bare if it can be, else a quoted string."""
    text = str(key)
    if text and all(c.isascii() and (c.isalnum() or c in "_-") for c in text):
        return text
    return json.dumps(text)


def _tname(v: Any) -> str:
    names = {dict: "table", list: "array", tuple: "array", str: "string", bool: "boolean",
             int: "integer", float: "float", type(None): "None"}
    return names.get(type(v), type(v).__name__)


def _number(val, path, positive=False, nonneg=False) -> float:
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise ScenarioError(path, f"must be a number, got {_tname(val)}")
    try:
        x = float(val)
    except OverflowError:
        raise ScenarioError(path, "must be finite, got an integer too large for a float") from None
    if not math.isfinite(x):
        raise ScenarioError(path, f"must be finite, got {x}")
    if positive and not x > 0:
        raise ScenarioError(path, f"must be positive, got {x}")
    if nonneg and not x >= 0:
        raise ScenarioError(path, f"must be non-negative, got {x}")
    return x


def _vector(val, path, n) -> tuple[float, ...]:
    if not isinstance(val, (list, tuple)):
        raise ScenarioError(path, f"must be an array of {n} numbers, got {_tname(val)}")
    if len(val) != n:
        raise ScenarioError(path, f"must have length {n}, got {len(val)}")
    return tuple(_number(v, f"{path}[{k}]") for k, v in enumerate(val))


def _matrix(val, path, n) -> tuple[tuple[float, ...], ...]:
    if not isinstance(val, (list, tuple)) or len(val) != n or not all(
        isinstance(row, (list, tuple)) for row in val
    ):
        raise ScenarioError(path, f"must be a {n}x{n} array of arrays")
    return tuple(_vector(row, f"{path}[{k}]", n) for k, row in enumerate(val))


def _read_hydro(rd: _Reader, base: Hydrodynamics | None) -> Hydrodynamics:
    vals = {}
    for name in _HYDRO_FIELDS:
        if rd.has(name):
            vals[name] = rd.number(name)
        elif base is not None:
            vals[name] = getattr(base, name)
        elif name in ("m", "I_z"):
            rd.raw(name, required=True)
        else:
            vals[name] = 0.0
    rd.finish(_HYDRO_FIELDS)
    return Hydrodynamics(**vals)


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """Build and validate a :class:`Scenario` from a TOML-shaped mapping.

    Parameters
    ----------
    data : mapping
        The parsed TOML document (see ``formlearn_sym/presets/scaled.toml``).
    source : str
        Where it came from, for messages.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Naming the TOML path and the rule of the first problem found.
    """
    sc = _build(data)
    _check_rules(sc)
    return sc


_NAME_FORBIDDEN = set('/\\:*?"<>|')


def _check_name(name: str) -> str:
    bad = sorted({c for c in name if c in _NAME_FORBIDDEN or not c.isprintable()})
    if not name.strip() or name.strip(".") == "" or bad:
        what = f" (contains {', '.join(map(repr, bad))})" if bad else ""
        raise ScenarioError(
            "name", f"must be a non-empty name usable as a folder name (it names runs/<name>){what}, "
                    f"got {name!r}")
    return name


def _build(data: Any) -> Scenario:
    """Per-field checks (keys, types, shapes, finiteness, graph entries); no cross-field rules."""
    if not isinstance(data, Mapping):
        raise ScenarioError("<root>", f"must be a table, got {_tname(data)}")
    root = _Reader(copy.deepcopy(dict(data)), "")
    name = _check_name(root.string("name", "custom"))
    description = root.string("description", "")

    # base vehicle, then agents that scale and/or override it
    base = None
    if root.has("vehicle"):
        base = _read_hydro(root.sub("vehicle"), None)
    agents_raw = root.raw("agents", required=True)
    if not isinstance(agents_raw, list) or not agents_raw:
        raise ScenarioError("agents", "must be a non-empty array of tables ([[agents]])")
    agents = []
    for k, a in enumerate(agents_raw):
        ar = _Reader(a, f"agents[{k}]")
        aid = ar.integer("id", k + 1, minimum=1)
        scale = ar.number("scale", 1.0, positive=True)
        if base is None and ar.has("scale"):
            raise ScenarioError(f"agents[{k}].scale", "scales the [vehicle] table, which is missing")
        hyd = ar.sub("hydro")
        if base is None and not hyd.table:
            raise ScenarioError(f"agents[{k}].hydro", "required when there is no [vehicle] table")
        h = _read_hydro(hyd, base.scaled(scale) if base is not None else None)
        delta_raw = ar.raw("delta", ["0", "0", "0"])
        if not isinstance(delta_raw, list) or len(delta_raw) != 3:
            raise ScenarioError(f"agents[{k}].delta", "must be an array of 3 expression strings")
        delta = []
        for c, s in enumerate(delta_raw):
            if isinstance(s, (int, float)) and not isinstance(s, bool):
                s = repr(_number(s, f"agents[{k}].delta[{c}]"))
            try:
                check_expression(s)
            except ExpressionError as exc:
                raise ScenarioError(f"agents[{k}].delta[{c}]", str(exc)) from None
            delta.append(s)
        agents.append(
            Agent(
                id=aid,
                hydro=h,
                delta=tuple(delta),
                eta0=ar.vector("eta0", 3, (0.0, 0.0, 0.0)),
                nu0=ar.vector("nu0", 3, (0.0, 0.0, 0.0)),
                offset=ar.vector("offset", 3, (0.0, 0.0, 0.0)),
            )
        )
        ar.finish()
    ids = [a.id for a in agents]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ScenarioError("agents", f"duplicate agent ids {dup}")
    if sorted(ids) != list(range(1, len(ids) + 1)):
        raise ScenarioError("agents", f"ids must be 1..{len(ids)} (got {sorted(ids)})")
    agents.sort(key=lambda a: a.id)

    gr = root.sub("graph", required=True)
    edges_raw = gr.raw("edges", required=True)
    if not isinstance(edges_raw, list):
        raise ScenarioError("graph.edges", "must be an array of [from, to] or [from, to, weight]")
    edges = []
    for k, e in enumerate(edges_raw):
        p = f"graph.edges[{k}]"
        if not isinstance(e, list) or len(e) not in (2, 3):
            raise ScenarioError(p, "must be [from, to] or [from, to, weight]")
        j, i = e[0], e[1]
        for v, what in ((j, "from"), (i, "to")):
            if isinstance(v, bool) or not isinstance(v, int):
                raise ScenarioError(p, f"'{what}' must be an integer node id, got {_tname(v)}")
        w = _number(e[2], f"{p}[2]") if len(e) == 3 else 1.0
        if not w > 0:
            raise ScenarioError(f"{p}[2]", f"edge weight must be positive, got {w}")
        if i == j:
            raise ScenarioError(p, f"self-loop on node {i} is not allowed (a_ii = 0)")
        if not (0 <= j <= len(agents)) or not (1 <= i <= len(agents)):
            raise ScenarioError(
                p, f"edge {j}->{i} names a node that does not exist (leader 0, agents 1..{len(agents)}; "
                "no edge may point to the leader)"
            )
        if any(x[0] == j and x[1] == i for x in edges):
            raise ScenarioError(p, f"duplicate edge {j}->{i}")
        edges.append((int(j), int(i), w))
    gr.finish()

    lr = root.sub("leader", required=True)
    leader = Leader(
        A0=lr.matrix("A0", 6, ...),
        chi0=lr.vector("chi0", 6),
        period_s=lr.number("period_s", None, positive=True) if lr.has("period_s") else None,
    )
    lr.finish(["A0", "chi0", "period_s"])

    g = root.sub("gains")
    dg = Gains()
    gains = Gains(
        beta1=g.number("beta1", dg.beta1),
        beta2=g.number("beta2", dg.beta2),
        K1=g.gain_matrix("K1", dg.K1),
        K2=g.gain_matrix("K2", dg.K2),
        Gamma=g.number("Gamma", dg.Gamma),
        sigma=g.number("sigma", dg.sigma),
    )
    g.finish()

    r = root.sub("rbf")
    dl = Lattice()
    nodes_raw = r.raw("nodes", list(dl.nodes))
    if not isinstance(nodes_raw, list) or len(nodes_raw) != 3 or not all(
        isinstance(n, int) and not isinstance(n, bool) for n in nodes_raw
    ):
        raise ScenarioError("rbf.nodes", "must be an array of 3 integers")
    lattice = Lattice(
        lower=r.vector("lower", 3, dl.lower),
        upper=r.vector("upper", 3, dl.upper),
        nodes=tuple(int(n) for n in nodes_raw),
        widths=r.vector("widths", 3, dl.widths),
    )
    r.finish()

    ph = root.sub("phases")
    dp = Phases()
    phases = Phases(
        learning_s=ph.number("learning_s", dp.learning_s),
        window_periods=ph.number("window_periods", dp.window_periods),
        experience_s=ph.number("experience_s", dp.experience_s),
        metric_periods=ph.number("metric_periods", dp.metric_periods),
    )
    ph.finish()

    so = root.sub("solver")
    ds = SolverSettings()
    solver = SolverSettings(
        method=so.string("method", ds.method, choices=("bdf", "adams", "lowrank")),
        rtol=so.number("rtol", ds.rtol),
        atol=so.number("atol", ds.atol),
        output_dt=so.number("output_dt", ds.output_dt),
        chunk_s=so.number("chunk_s", ds.chunk_s),
        max_num_steps=so.integer("max_num_steps", ds.max_num_steps, minimum=1, maximum=2**31 - 1),
        min_step=so.number("min_step", ds.min_step, positive=True),
        compile=so.boolean("compile", ds.compile),
    )
    so.finish()

    en = root.sub("envelope")
    de = Envelope()
    envelope = Envelope(
        nu_factor=en.number("nu_factor", de.nu_factor),
        max_abs=en.number("max_abs", de.max_abs),
    )
    en.finish()
    root.finish()

    sc = Scenario(
        name=name,
        agents=tuple(agents),
        edges=tuple(edges),
        leader=leader,
        gains=gains,
        lattice=lattice,
        phases=phases,
        solver=solver,
        envelope=envelope,
        description=description,
    )
    return sc


def _is_spd(M: np.ndarray) -> bool:
    if not np.all(np.isfinite(M)):
        return False
    if not np.allclose(M, M.T, rtol=0, atol=1e-12 * max(1.0, np.abs(M).max())):
        return False
    try:
        return bool(np.linalg.eigvalsh(M).min() > 0)
    except np.linalg.LinAlgError:
        return False


def _eigs(M: np.ndarray, symmetric: bool) -> list:
    if not np.all(np.isfinite(M)):
        return ["non-finite entries"]
    try:
        lam = np.linalg.eigvalsh(M) if symmetric else np.linalg.eigvals(M).real
    except np.linalg.LinAlgError:
        return ["not computable"]
    return np.round(lam, 6).tolist()


def _plain(v: Any) -> Any:
    """numpy arrays/scalars and tuples as the TOML-shaped Python values the loader reads."""
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _need(obj: Any, cls: type, path: str) -> Any:
    if not isinstance(obj, cls):
        raise ScenarioError(path, f"must be a {cls.__name__}, got {type(obj).__name__}")
    return obj


def _fields(obj: Any) -> dict:
    return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}


def _as_toml_dict(sc: "Scenario") -> dict:
    """A Python-built scenario as the dict the loader checks (no assumption on field types)."""
    agents_in = sc.agents
    if not isinstance(agents_in, (list, tuple)):
        raise ScenarioError("agents", f"must be a tuple of Agent, got {_tname(agents_in)}")
    agents = []
    for k, a in enumerate(agents_in):
        _need(a, Agent, f"agents[{k}]")
        _need(a.hydro, Hydrodynamics, f"agents[{k}].hydro")
        agents.append({"id": _plain(a.id), "hydro": _fields(a.hydro), "delta": _plain(a.delta),
                       "eta0": _plain(a.eta0), "nu0": _plain(a.nu0), "offset": _plain(a.offset)})
    lead = _need(sc.leader, Leader, "leader")
    leader = {"A0": _plain(lead.A0), "chi0": _plain(lead.chi0)}
    if lead.period_s is not None:
        leader["period_s"] = _plain(lead.period_s)
    lat = _need(sc.lattice, Lattice, "rbf")
    return {
        "name": sc.name,
        "description": sc.description,
        "agents": agents,
        "graph": {"edges": _plain(sc.edges)},
        "leader": leader,
        "gains": _fields(_need(sc.gains, Gains, "gains")),
        "rbf": _fields(lat),
        "phases": _fields(_need(sc.phases, Phases, "phases")),
        "solver": _fields(_need(sc.solver, SolverSettings, "solver")),
        "envelope": _fields(_need(sc.envelope, Envelope, "envelope")),
    }


def validate(sc: Scenario) -> None:
    """Check a scenario built in Python exactly as :func:`scenario_from_dict` checks TOML.

    Every field is checked for type, shape and finiteness (errors name the TOML path the
    field would have, e.g. ``agents[1].offset``), then the rules that span fields.
    ``Scenario(...)`` itself does not validate (the check module builds deliberately
    broken scenarios); :func:`load_scenario`, :func:`load_preset`, :meth:`Scenario.replace`
    and :meth:`Scenario.with_updates` do.

    Raises
    ------
    ScenarioError
        On the first broken rule. Also warns (:class:`ScenarioWarning`) when the lattice
        box does not contain the leader's velocity orbit.
    """
    _need(sc, Scenario, "<root>")
    built = _build(_as_toml_dict(sc))
    for k, a in enumerate(sc.agents):
        if a.id != k + 1:
            raise ScenarioError(f"agents[{k}].id", f"agents must be in id order 1..{sc.n_agents}; "
                                f"position {k} holds id {a.id}")
    _check_rules(built)


def _check_rules(sc: Scenario) -> None:
    """The rules that span fields, on a scenario whose fields passed :func:`_build`."""
    with np.errstate(all="ignore"):  # absurd magnitudes are reported, not warned about
        _check_rules_impl(sc)


def _check_rules_impl(sc: Scenario) -> None:
    from .upper.graph import Digraph  # local: graph imports nothing from here

    for k, a in enumerate(sc.agents):
        M = a.hydro.mass_matrix()
        if not _is_spd(M):
            raise ScenarioError(
                f"agents[{k}].hydro",
                f"mass matrix M (m - X_udot, m - Y_vdot, m*x_g - Y_rdot, I_z - N_rdot) must be "
                f"symmetric positive definite; eigenvalues {_eigs(M, True)}",
            )
    g = sc.gains
    for key in ("beta1", "beta2", "Gamma", "sigma"):
        val = getattr(g, key)
        if not (math.isfinite(val) and val > 0):
            raise ScenarioError(f"gains.{key}", f"must be positive, got {val}")
    for key in ("K1", "K2"):
        K = np.asarray(getattr(g, key), dtype=float)
        if not np.all(np.isfinite(K)):
            raise ScenarioError(f"gains.{key}", "must be finite")
        if not _is_spd(K):
            raise ScenarioError(
                f"gains.{key}",
                f"must be symmetric positive definite; eigenvalues {_eigs(K, False)}",
            )
    A0 = np.asarray(sc.leader.A0, dtype=float)
    if A0.shape != (6, 6) or not np.all(np.isfinite(A0)):
        raise ScenarioError("leader.A0", "must be a finite 6x6 matrix")
    if len(sc.leader.chi0) != 6 or not np.all(np.isfinite(sc.leader.chi0)):
        raise ScenarioError("leader.chi0", "must be 6 finite numbers")

    graph = Digraph(sc.n_agents, sc.edges)
    unreachable = graph.unreachable()
    if unreachable:
        raise ScenarioError(
            "graph.edges",
            f"no directed spanning tree rooted at the leader (Assumption 2): agents "
            f"{unreachable} cannot be reached from node 0",
        )

    lat = sc.lattice
    for k in range(3):
        if lat.nodes[k] < 2:
            raise ScenarioError(f"rbf.nodes[{k}]", f"must be >= 2 nodes per axis, got {lat.nodes[k]}")
        if not lat.upper[k] > lat.lower[k]:
            raise ScenarioError(f"rbf.upper[{k}]", f"must exceed rbf.lower[{k}] ({lat.lower[k]}), "
                                                   f"got {lat.upper[k]}")
        if not lat.widths[k] > 0:
            raise ScenarioError(f"rbf.widths[{k}]", f"must be positive, got {lat.widths[k]}")
    n_neurons = math.prod(lat.nodes)
    if n_neurons > MAX_NEURONS:
        raise ScenarioError("rbf.nodes", f"lattice of {n_neurons} neurons is too large "
                                         f"(at most {MAX_NEURONS}; the state holds 3 weights per neuron and agent)")

    ph = sc.phases
    for key in ("learning_s", "experience_s", "window_periods", "metric_periods"):
        val = getattr(ph, key)
        if not val > 0:
            raise ScenarioError(f"phases.{key}", f"must be positive, got {val}")
    try:
        T = sc.leader.period
    except np.linalg.LinAlgError:
        raise ScenarioError("leader.A0", "eigenvalues cannot be computed (entries too large)") from None
    if not (math.isfinite(T) and T > 0):
        raise ScenarioError("leader.period_s", f"the leader period must be positive and finite, got {T}")
    if ph.window_periods * T > ph.learning_s + 1e-9:
        raise ScenarioError(
            "phases.window_periods",
            f"averaging window ({ph.window_periods} periods = {ph.window_periods * T:.6g} s) "
            f"must lie inside the learning phase ({ph.learning_s:.6g} s)",
        )

    so = sc.solver
    for key in ("rtol", "atol", "output_dt", "chunk_s"):
        val = getattr(so, key)
        if not val > 0:
            raise ScenarioError(f"solver.{key}", f"must be positive, got {val}")
    if so.chunk_s < so.output_dt:
        raise ScenarioError("solver.chunk_s", f"must be >= solver.output_dt ({so.output_dt}), got {so.chunk_s}")
    if so.min_step >= so.output_dt:
        raise ScenarioError("solver.min_step", f"must be smaller than solver.output_dt ({so.output_dt}), "
                                               f"got {so.min_step}")
    en = sc.envelope
    for key in ("nu_factor", "max_abs"):
        if not getattr(en, key) > 0:
            raise ScenarioError(f"envelope.{key}", f"must be positive, got {getattr(en, key)}")

    # Δ_i must be finite where the run starts (else the first right-hand side is inf/nan)
    for k, a in enumerate(sc.agents):
        state = dict(zip(("x", "y", "psi", "u", "v", "r"), (*a.eta0, *a.nu0)))
        for c, text in enumerate(a.delta):
            val = evaluate_expression(text, state)
            if not math.isfinite(val):
                raise ScenarioError(
                    f"agents[{k}].delta[{c}]",
                    f"{text!r} is {val} at the agent's initial state (eta0, nu0); it must be finite")

    # the leader's velocity orbit should lie inside the box (eq. 15 needs a compact set)
    try:
        lo, hi = _leader_velocity_range(A0, np.asarray(sc.leader.chi0, float), T)
    except (ValueError, np.linalg.LinAlgError, OverflowError):  # orbit not computable: no warning
        return
    if np.any(lo < np.asarray(lat.lower)) or np.any(hi > np.asarray(lat.upper)):
        warnings.warn(
            f"rbf lattice box {list(lat.lower)}..{list(lat.upper)} does not contain the leader's "
            f"velocity orbit {np.round(lo, 4).tolist()}..{np.round(hi, 4).tolist()}",
            ScenarioWarning,
            stacklevel=3,
        )


def _leader_velocity_range(A0: np.ndarray, chi0: np.ndarray, T: float):
    from scipy.linalg import expm

    ts = np.linspace(0.0, T, 200)
    Phi = expm(A0 * (ts[1] - ts[0]))
    x = chi0.copy()
    vals = []
    for _ in ts:
        vals.append(x[3:6].copy())
        x = Phi @ x
        if not np.all(np.isfinite(x)) or np.abs(x).max() > 1e12:
            break
    v = np.array(vals)
    # the body velocity of a follower is J(ψ)ᵀ η̇0; its components are bounded by |η̇0_xy|
    sp = np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2)
    lo = np.array([-sp.max(), -sp.max(), v[:, 2].min()])
    hi = np.array([sp.max(), sp.max(), v[:, 2].max()])
    return lo, hi


def scenario_to_dict(sc: Scenario) -> dict:
    """The scenario as a TOML-shaped dict (fully resolved: no [vehicle] base, no scales)."""
    agents = []
    for a in sc.agents:
        agents.append(
            {
                "id": a.id,
                "hydro": dataclasses.asdict(a.hydro),
                "delta": list(a.delta),
                "eta0": list(a.eta0),
                "nu0": list(a.nu0),
                "offset": list(a.offset),
            }
        )
    lead = {"A0": [list(r) for r in sc.leader.A0], "chi0": list(sc.leader.chi0)}
    if sc.leader.period_s is not None:
        lead["period_s"] = sc.leader.period_s
    g = dataclasses.asdict(sc.gains)
    g["K1"] = [list(r) for r in sc.gains.K1]
    g["K2"] = [list(r) for r in sc.gains.K2]
    lat = sc.lattice
    return {
        "name": sc.name,
        "description": sc.description,
        "agents": agents,
        "graph": {"edges": [[j, i, w] for j, i, w in sc.edges]},
        "leader": lead,
        "gains": g,
        "rbf": {
            "lower": list(lat.lower),
            "upper": list(lat.upper),
            "nodes": list(lat.nodes),
            "widths": list(lat.widths),
        },
        "phases": dataclasses.asdict(sc.phases),
        "solver": dataclasses.asdict(sc.solver),
        "envelope": dataclasses.asdict(sc.envelope),
    }


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file.

    Raises
    ------
    ScenarioError
        If the file is missing, is not valid TOML, or breaks a rule (the message names
        the TOML path).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError("", f"cannot read scenario file {str(p)!r}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError("", f"{p}: not valid TOML: not UTF-8 text (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"{p}: not valid TOML: {exc}") from None
    if "preset" in data:
        base = _preset_dict(_require_preset(data.pop("preset")))
        data = _merge(base, data)
    return scenario_from_dict(data, source=str(p))


def _require_preset(name: Any) -> str:
    if name not in PRESETS:
        near = difflib.get_close_matches(str(name), PRESETS, n=1)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise ScenarioError("preset", f"unknown preset {name!r} (known: {', '.join(PRESETS)}){hint}")
    return name


def _merge(base: dict, over: Mapping) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _preset_dict(name: str) -> dict:
    text = resources.files("formlearn_sym").joinpath("presets", f"{name}.toml").read_text("utf-8")
    return tomllib.loads(text)


def load_preset(name: str = "scaled") -> Scenario:
    """Load a shipped preset (``"scaled"``, the default, or ``"paper"``)."""
    return scenario_from_dict(_preset_dict(_require_preset(name)), source=f"preset {name}")
