"""Knowledge files (learned weights W̄ of eq. 24) as the exporter reads them.

A knowledge file is the ``.npz`` that ``formlearn run`` writes (``runs/<preset>/weights.npz``):
``W_bar`` of shape (N, N_n, 3) and the lattice it was learned on (``lattice_lower``,
``lattice_upper``, ``lattice_nodes``, ``lattice_widths``) and ``n_agents``. The exporter
compiles W̄_i into the experience firmware (27) as static constant data, so the file must
fit the scenario exactly; :func:`load_knowledge` checks that.

:func:`orbit_fit_weights` makes a deterministic stand-in (a ridge fit of the true F_i
along the reference orbit) for when no learning run exists yet; it is not eq. (24).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..learning import Knowledge, plant_hash
from ..lower.plant import unknown_dynamics_function
from ..lower.rbf import rbf_function
from ..scenario import Scenario
from ..upper.leader import leader_state

__all__ = ["load_knowledge", "save_knowledge", "orbit_fit_weights", "file_sha256"]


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
        See :meth:`formlearn_sym.learning.Knowledge.load` (one reader for both).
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
