"""Knowledge files: the learned weights W̄ of eq. (24) with what they were learned on.

A knowledge file is the ``.npz`` that ``formlearn run`` writes (``runs/<name>/weights.npz``):
``W_bar`` of shape (N, N_n, 3), the lattice it was learned on (``lattice_lower``,
``lattice_upper``, ``lattice_nodes``, ``lattice_widths``), ``n_agents``, the averaging window
and its provenance (scenario and plant hashes, source). :class:`Knowledge` writes it with
deterministic bytes and reads it back checked against a scenario; the experience phase (27)
reuses it, and the exporter compiles W̄_i into the experience firmware as constant data
(:func:`load_knowledge`), so the file must fit the scenario exactly.

:func:`orbit_fit_weights` makes a deterministic stand-in (a ridge fit of the true F_i
along the reference orbit) for when no learning run exists yet; it is not eq. (24).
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

from ..errors import KnowledgeError
from ..io import atomic_write_bytes
from ..lower.plant import unknown_dynamics_function
from ..lower.rbf import rbf_function
from ..scenario import Lattice, Scenario, scenario_to_dict
from ..upper.leader import leader_state

__all__ = ["Knowledge", "plant_hash", "load_knowledge", "save_knowledge", "orbit_fit_weights",
           "file_sha256"]

KNOWLEDGE_FORMAT = 2  # 2: plant_hash and source added; uncompressed, deterministic bytes
#: The formats :meth:`Knowledge.load` reads: 1 (no plant hash: checked by the scenario hash,
#: with a warning) and 2 (the plant hash is required and checked).
KNOWLEDGE_FORMATS = (1, 2)
_PLANT_HASH_CHARS = 16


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
            # without a plant hash the file is what format 1 was: no provenance to check
            "format": np.array(KNOWLEDGE_FORMAT if self.plant_hash else 1),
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
        data = _read_members(Path(path), cap, scenario)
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
        _check_format(data, k.plant_hash, path)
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


def _check_format(data: dict, plant: str, path) -> None:
    """Refuse a format this version does not read, and a format-2 file without a valid plant
    hash (stripping it would turn the provenance check into a warning)."""
    fmt = data.get("format")
    if fmt is None:
        version = 1  # the first files were written before the member existed
    elif fmt.ndim == 0 and fmt.dtype.kind in "iu":
        version = int(fmt)
    else:
        raise KnowledgeError(f"{path}: format must be an integer (knowledge formats "
                             f"{', '.join(map(str, KNOWLEDGE_FORMATS))}), got dtype {fmt.dtype}, "
                             f"shape {fmt.shape}")
    if version not in KNOWLEDGE_FORMATS:
        raise KnowledgeError(f"{path}: knowledge format {version} is not one this version reads "
                             f"({', '.join(map(str, KNOWLEDGE_FORMATS))}); it was written by "
                             f"another version of formlearn_sym, or altered")
    if version >= 2 and not (len(plant) == _PLANT_HASH_CHARS
                             and all(c in "0123456789abcdef" for c in plant)):
        raise KnowledgeError(f"{path}: knowledge format {version} needs its plant_hash "
                             f"({_PLANT_HASH_CHARS} hex digits), got {plant[:40]!r}: the file was "
                             f"altered and its plants cannot be verified")


def _too_large(path: Path, zf: zipfile.ZipFile, info, limit: int,
               scenario: Scenario | None) -> KnowledgeError:
    """The refusal of a W̄ member beyond ``limit``: read from its header (a few bytes), a
    well-formed W̄ for another agent count or lattice is named as that, not by its size."""
    if scenario is not None:
        try:
            with zf.open(info) as fh:
                version = np.lib.format.read_magic(fh)
                read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                        else np.lib.format.read_array_header_2_0)
                shape, _, dtype = read(fh)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, RuntimeError):
            shape, dtype = (), None
        if len(shape) == 3 and shape[2] == 3 and dtype is not None and dtype.kind in "fiu":
            n, nn = scenario.n_agents, scenario.lattice.size
            if shape[0] != n:
                return KnowledgeError(f"{path}: has weights for {shape[0]} agents, the scenario "
                                      f"has {n}")
            if shape[1] != nn:
                return KnowledgeError(f"{path}: W_bar has {shape[1]} neurons per agent and axis, "
                                      f"the scenario's lattice (rbf.nodes) has {nn}: weights "
                                      "learned on another lattice cannot be reused")
    return KnowledgeError(f"{path}: member W_bar is {info.file_size} bytes uncompressed, more "
                          f"than the {limit} it can be")


def _read_members(path: Path, cap: int, scenario: Scenario | None = None) -> dict[str, np.ndarray]:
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
                if info.file_size > limit and key == "W_bar":
                    raise _too_large(path, zf, info, limit, scenario)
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


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_knowledge(path: str | Path, scenario: Scenario, accept_foreign: bool = False) -> np.ndarray:
    """Read W̄ from a knowledge file and check it fits ``scenario``.

    Parameters
    ----------
    path : str or Path
        The ``.npz`` file.
    scenario : Scenario
        The scenario the firmware is generated for.
    accept_foreign : bool
        Accept weights learned on other plants (same lattice and agent count).

    Returns
    -------
    numpy.ndarray
        W̄, shape (N, N_n, 3), float64.

    Raises
    ------
    KnowledgeError
        See :meth:`Knowledge.load` (one reader for both).
    """
    return Knowledge.load(path, scenario, accept_foreign).W_bar


def save_knowledge(path: str | Path, W_bar: np.ndarray, scenario: Scenario,
                   source: str = "") -> None:
    """Write W̄ for ``scenario`` as a knowledge file (:meth:`Knowledge.save`; equal weights, equal bytes)."""
    Knowledge(np.asarray(W_bar, float), scenario.lattice, (np.nan, np.nan), scenario.name,
              scenario.structure_hash(), plant_hash(scenario), source).save(path)


def orbit_fit_weights(scenario: Scenario, samples: int = 2000,
                      ridge: float = 1e-3) -> np.ndarray:
    """Deterministic stand-in for W̄: ridge fit of W_iᵀS(ν) to the true F_i on the orbit.

    Along one leader period, each agent's desired motion η_d = η0 + d_i gives the body
    velocity ν_d = α(z1 = 0) = J(ψ_d)ᵀ η̇0; W_i minimizes
    Σ |W_iᵀ S(ν_d) − F_i(η_d, ν_d)|² + ridge · trace(SᵀS)/N_n · |W_i|².
    This is the kind of weight (24) converges to, but it is an oracle (it uses F_i),
    used only until a learning run provides real weights.

    Returns
    -------
    numpy.ndarray
        Shape (N, N_n, 3).
    """
    t = np.linspace(0.0, scenario.leader.period, samples, endpoint=False)
    chi0 = leader_state(np.asarray(scenario.leader.A0, float),
                        np.asarray(scenario.leader.chi0, float), t)
    rbf = rbf_function(scenario.lattice)
    out = []
    for a in scenario.agents:
        F = unknown_dynamics_function(a)
        eta_d = chi0[:, 0:3] + np.asarray(a.offset)
        eta_dot = chi0[:, 3:6]
        c, s = np.cos(eta_d[:, 2]), np.sin(eta_d[:, 2])
        # ν_d = J(ψ_d)ᵀ η̇0 (eq. 10 with z1 = 0)
        nu_d = np.stack([c * eta_dot[:, 0] + s * eta_dot[:, 1],
                         -s * eta_dot[:, 0] + c * eta_dot[:, 1], eta_dot[:, 2]], axis=1)
        S = np.array(rbf.map(samples)(nu_d.T)).T  # (samples, N_n)
        Fv = np.array(F.map(samples)(eta_d.T, nu_d.T)).T  # (samples, 3)
        G = S.T @ S
        lam = ridge * np.trace(G) / G.shape[0]
        out.append(np.linalg.solve(G + lam * np.eye(G.shape[0]), S.T @ Fv))
    return np.stack(out)
