"""Learning (24) and experience (27): average the weights, store them, reuse them.

After the transient the adaptive weights Ŵ_i(t) of (17) settle into a small
neighbourhood of their ideal values along the periodic orbit; their time mean over
a window [t_a, t_b] after the transient,

    W̄_k,i = mean_{t ∈ [t_a, t_b]} Ŵ_k,i(t)                              (24)

is the agent's learned knowledge. The experience controller (27) runs the same
observer with τ = −Jᵀz1 − K2 z2 + W̄ᵀS(ν) + M α̇ and no adaptation.
"""

from __future__ import annotations

import hashlib
import io
import json
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import KnowledgeError
from .io import atomic_write_bytes
from .network import Network, build_network
from .scenario import Lattice, Scenario, scenario_to_dict
from .simulate import SimulationResult, simulate

__all__ = ["Knowledge", "LearningRun", "plant_hash", "averaging_window", "average_weights", "learn", "reuse"]

KNOWLEDGE_FORMAT = 2  # 2: plant_hash and source added; uncompressed, deterministic bytes


#: Largest ``W_bar`` member read from a knowledge file when no scenario gives its exact size
#: (an .npz can decompress to far more than its size on disk).
MAX_WEIGHTS_BYTES = 256 * 2**20
#: Largest of the small members (lattice, window, provenance).
_MAX_SMALL_BYTES = 2**20
_MEMBERS = ("format", "W_bar", "n_agents", "lattice_lower", "lattice_upper", "lattice_nodes",
            "lattice_widths", "window", "scenario_name", "scenario_hash", "plant_hash", "source")


def plant_hash(scenario: Scenario) -> str:
    """Hash of what learned weights mean: the agents' plants (hydrodynamics, Δ) and the lattice.

    Weights are knowledge of F_i = C_i ν + D_i ν + Δ_i on one lattice; gains, solver,
    durations or initial conditions may differ without making them foreign.
    """
    d = scenario_to_dict(scenario)
    blob = json.dumps({"rbf": d["rbf"], "agents": [{k: a[k] for k in ("id", "hydro", "delta")}
                                                   for a in d["agents"]]}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Knowledge:
    """Learned weights W̄ of every agent, with the lattice they belong to.

    Attributes
    ----------
    W_bar : (N, N_n, 3) array
        Eq. (24), one N_n×3 matrix per agent.
    lattice : Lattice
        The RBF lattice the weights were learned on (a different lattice makes them
        meaningless, so loading checks it).
    window : (float, float)
        [t_a, t_b] of the average.
    scenario_name : str
    scenario_hash : str
        :meth:`Scenario.structure_hash` of the learning scenario.
    plant_hash : str
        :func:`plant_hash` of the learning scenario ("" if unknown: files of format 1).
    source : str
        Free text on where the weights came from.
    """

    W_bar: np.ndarray
    lattice: Lattice
    window: tuple[float, float]
    scenario_name: str = ""
    scenario_hash: str = ""
    plant_hash: str = ""
    source: str = ""

    @property
    def n_agents(self) -> int:
        return int(self.W_bar.shape[0])

    def save(self, path: str | Path) -> Path:
        """Write the knowledge file atomically: W̄, lattice, window and provenance.

        An uncompressed zip with fixed timestamps, members in sorted order, no pickles:
        equal knowledge gives equal bytes.
        """
        lat = self.lattice
        arrays = {
            "format": np.array(KNOWLEDGE_FORMAT),
            "W_bar": np.asarray(self.W_bar, float),
            "n_agents": np.array(self.n_agents, np.int64),
            "lattice_lower": np.array(lat.lower, float),
            "lattice_upper": np.array(lat.upper, float),
            "lattice_nodes": np.array(lat.nodes, np.int64),
            "lattice_widths": np.array(lat.widths, float),
            "window": np.array(self.window, float),
            "scenario_name": np.array(self.scenario_name),
            "scenario_hash": np.array(self.scenario_hash),
            "plant_hash": np.array(self.plant_hash),
            "source": np.array(self.source),
        }
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
            for key in sorted(arrays):
                member = io.BytesIO()
                np.lib.format.write_array(member, arrays[key], allow_pickle=False)
                zf.writestr(zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0)),
                            member.getvalue())
        return atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | Path, scenario: Scenario | None = None,
             accept_foreign: bool = False) -> "Knowledge":
        """Read a knowledge file; with ``scenario``, refuse one that does not fit it.

        Only the known members are read, each after its uncompressed size is checked
        (W̄ against the exact size the scenario implies, else :data:`MAX_WEIGHTS_BYTES`).

        Raises
        ------
        KnowledgeError
            If the file is missing, unreadable or too large, W̄ is malformed (not a real
            3-d array, complex, non-finite), the lattice fields are not integers/reals, or
            it does not fit the scenario (lattice, agent count, or — unless
            ``accept_foreign`` — a plant other than the scenario's).
        """
        cap = MAX_WEIGHTS_BYTES
        if scenario is not None:
            # room for complex128 of the right shape, so that case gets the clearer message
            cap = min(cap, 2 * scenario.n_agents * scenario.lattice.size * 3 * 8 + 4096)
        data = _read_members(Path(path), cap)
        need = ("W_bar", "lattice_lower", "lattice_upper", "lattice_nodes", "lattice_widths")
        missing = [k for k in need if k not in data]
        if missing:
            raise KnowledgeError(f"{path}: not a knowledge file (missing {', '.join(missing)})")
        lat = Lattice(lower=_reals(data, "lattice_lower", path, 3),
                      upper=_reals(data, "lattice_upper", path, 3),
                      nodes=tuple(int(v) for v in _ints(data, "lattice_nodes", path)),
                      widths=_reals(data, "lattice_widths", path, 3))
        W = data["W_bar"]
        if W.dtype.kind not in "fiu":
            raise KnowledgeError(f"{path}: W_bar must be an array of real numbers, got dtype {W.dtype}")
        W = np.asarray(W, float)
        if W.ndim != 3 or W.shape[1:] != (lat.size, 3) or W.shape[0] < 1:
            raise KnowledgeError(f"{path}: W_bar has shape {W.shape}, expected (N, {lat.size}, 3)")
        if not np.all(np.isfinite(W)):
            raise KnowledgeError(f"{path}: W_bar contains non-finite values")
        window = _reals(data, "window", path, 2, finite=False) if "window" in data else (np.nan, np.nan)
        k = cls(W, lat, window, *(_text(data, f, path) for f in
                                  ("scenario_name", "scenario_hash", "plant_hash", "source")))
        if scenario is not None:
            k.check(scenario, source=str(path), accept_foreign=accept_foreign)
        return k

    def check(self, scenario: Scenario, source: str = "knowledge",
              accept_foreign: bool = False) -> None:
        """Raise :class:`KnowledgeError` unless the weights fit ``scenario``.

        Lattice and agent count must match always; the plant (:func:`plant_hash`) must
        match unless ``accept_foreign`` (then a warning says so). Knowledge without a
        plant hash (format 1) is checked by its scenario hash only, with a warning when
        that differs.
        """
        mine, theirs = self.lattice, scenario.lattice
        for fld in ("nodes", "lower", "upper", "widths"):
            a, b = np.asarray(getattr(mine, fld), float), np.asarray(getattr(theirs, fld), float)
            if a.shape != b.shape or not np.allclose(a, b, rtol=1e-12, atol=0):
                raise KnowledgeError(
                    f"{source}: lattice {fld} {a.tolist()} does not match the scenario's "
                    f"rbf.{fld} {b.tolist()}: weights learned on another lattice cannot be reused"
                )
        if self.n_agents != scenario.n_agents:
            raise KnowledgeError(
                f"{source}: has weights for {self.n_agents} agents, the scenario has {scenario.n_agents}"
            )
        if self.plant_hash:
            mine_h = plant_hash(scenario)
            if self.plant_hash != mine_h:
                msg = (f"{source}: weights learned on other plants (plant hash {self.plant_hash}, "
                       f"scenario {self.scenario_name!r}) than this scenario's (plant hash {mine_h})")
                if not accept_foreign:
                    raise KnowledgeError(msg + "; pass --accept-foreign-weights to use them anyway")
                warnings.warn(msg + "; used anyway (accept_foreign)", RuntimeWarning, stacklevel=2)
        elif self.scenario_hash and self.scenario_hash != scenario.structure_hash():
            warnings.warn(f"{source}: knowledge file without plant provenance (format 1), learned "
                          f"under scenario hash {self.scenario_hash}, this scenario's is "
                          f"{scenario.structure_hash()}: the plants cannot be verified",
                          RuntimeWarning, stacklevel=2)


def _read_members(path: Path, cap: int) -> dict[str, np.ndarray]:
    try:
        zf = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise KnowledgeError(f"{path}: cannot read knowledge file: not found") from None
    except IsADirectoryError:
        raise KnowledgeError(f"{path}: cannot read knowledge file: is a folder") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise KnowledgeError(f"{path}: cannot read knowledge file: not a readable .npz ({exc})") from None
    data: dict[str, np.ndarray] = {}
    try:
        with zf:
            infos = {i.filename: i for i in zf.infolist()}
            for key in _MEMBERS:
                info = infos.get(f"{key}.npy")
                if info is None:
                    continue
                limit = cap if key == "W_bar" else _MAX_SMALL_BYTES
                if info.file_size > limit:
                    raise KnowledgeError(f"{path}: member {key} is {info.file_size} bytes "
                                         f"uncompressed, more than the {limit} it can be")
                with zf.open(info) as fh:
                    data[key] = np.lib.format.read_array(fh, allow_pickle=False)
    except KnowledgeError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, RuntimeError) as exc:
        raise KnowledgeError(f"{path}: cannot read knowledge file: not a readable .npz ({exc})") from None
    return data


def _reals(data: dict, key: str, path, n: int, finite: bool = True) -> tuple[float, ...]:
    a = data[key]
    if a.dtype.kind not in "fiu" or a.shape != (n,) or (finite and not np.all(np.isfinite(a))):
        what = "lattice fields" if key.startswith("lattice") else "field"
        raise KnowledgeError(f"{path}: malformed {what}: {key} must be {n} "
                             f"{'finite ' if finite else ''}real numbers, got dtype {a.dtype}, "
                             f"shape {a.shape}")
    return tuple(float(v) for v in a)


def _ints(data: dict, key: str, path) -> np.ndarray:
    a = data[key]
    if a.dtype.kind not in "iu" or a.shape != (3,) or np.any(a < 1):
        raise KnowledgeError(f"{path}: malformed lattice fields: {key} must be 3 positive "
                             f"integers, got dtype {a.dtype}, shape {a.shape}")
    return a


def _text(data: dict, key: str, path) -> str:
    if key not in data:
        return ""
    a = data[key]
    if a.ndim != 0 or a.dtype.kind not in "US":
        raise KnowledgeError(f"{path}: {key} must be a string")
    return str(a)[:1000]


@dataclass
class LearningRun:
    """The learning phase and what it produced."""

    result: SimulationResult
    knowledge: Knowledge | None


def averaging_window(scenario: Scenario, duration: float | None = None) -> tuple[float, float]:
    """[t_a, t_b] of eq. (24): the last ``phases.window_periods`` periods of learning."""
    t_b = float(duration if duration is not None else scenario.phases.learning_s)
    t_a = max(0.0, t_b - scenario.phases.window_periods * scenario.leader.period)
    return t_a, t_b


def average_weights(result: SimulationResult) -> np.ndarray:
    """Eq. (24): W̄ = mean of Ŵ over the result's averaging window, shape (N, N_n, 3)."""
    if result.window_mean_weights is None:
        raise ValueError("the simulation was run without an averaging window (or did not finish)")
    return result.window_mean_weights


def learn(scenario: Scenario, duration: float | None = None, progress: bool = False,
          network: Network | None = None, **kwargs) -> LearningRun:
    """Run the learning phase (3)(4)(16)(17) from zero weights and average (24).

    Parameters
    ----------
    scenario : Scenario
    duration : float, optional
        Learning length (default ``phases.learning_s``).
    progress : bool
        Progress bar.
    network : Network, optional
        A prebuilt learning network.

    Returns
    -------
    LearningRun
        ``knowledge`` is None if the run diverged.
    """
    T = float(duration if duration is not None else scenario.phases.learning_s)
    net = network or build_network(scenario, "learning")
    window = averaging_window(scenario, T)
    res = simulate(net, T, window=window, progress=progress, **kwargs)
    know = None
    if res.ok:
        know = Knowledge(average_weights(res), scenario.lattice, window, scenario.name,
                         scenario.structure_hash(), plant_hash(scenario), "formlearn learn (24)")
    return LearningRun(res, know)


def reuse(scenario: Scenario, knowledge: Knowledge | np.ndarray, duration: float | None = None,
          progress: bool = False, network: Network | None = None, **kwargs) -> SimulationResult:
    """Run the experience controller (27) with constant W̄ from the same initial conditions.

    ``knowledge`` may be a :class:`Knowledge` (checked against the scenario) or a raw
    (N, N_n, 3) array (e.g. zeros, the no-knowledge baseline).
    """
    if isinstance(knowledge, Knowledge):
        knowledge.check(scenario)
        W = knowledge.W_bar
    else:
        W = np.asarray(knowledge, float)
        if W.shape != (scenario.n_agents, scenario.lattice.size, 3):
            raise KnowledgeError(f"weights have shape {W.shape}, expected "
                                 f"({scenario.n_agents}, {scenario.lattice.size}, 3)")
    T = float(duration if duration is not None else scenario.phases.experience_s)
    net = network or build_network(scenario, "experience")
    return simulate(net, T, weights=W, progress=progress, **kwargs)
