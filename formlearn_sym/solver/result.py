"""The result of one simulated phase: sampled signals, status, diagnosis, solver statistics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..io import atomic_savez
from .recorder import SIGNALS

__all__ = ["SimulationResult"]


@dataclass
class SimulationResult:
    """Sampled signals of one simulated phase.

    Attributes
    ----------
    mode : str
        Network mode (``learning``, ``experience``, ``oracle``).
    time : (n,) array
    eta, nu, tau, z1, z2, WS, F, eta_ref : (n, N, 3) arrays
        Pose, velocity, control input (16)/(27), tracking error (9), z2 (10), network
        output ŴᵀS (or W̄ᵀS; F itself in oracle mode), true F (14), observer
        reference η̂_0^i.
    chi_hat : (n, N, 6) array
        Observer estimates χ̂_0^i.
    A_hat_error : (n, N) array
        ‖Â_0^i − A0‖_F.
    chi0 : (n, 6) array
        Leader state.
    weight_norms : (n, N, 3) array
        ‖Ŵ_k,i‖ per agent and output (learning mode; zeros otherwise).
    period_mean_weights : (P, N, N_n, 3) array
        Mean of Ŵ over each complete leader period [pT, (p+1)T] (learning mode).
    window_mean_weights : (N, N_n, 3) array or None
        Mean of Ŵ over the averaging window of eq. (24), if one was requested.
    window : (float, float) or None
        [t_a, t_b] of that window.
    final_state : (n_x,) array
        State at the last sample (the point to continue from).
    status : str
        ``"ok"``, ``"diverged"`` (left the envelope / non-finite), ``"failed"``
        (integrator error) or ``"interrupted"`` (ended by SIGINT, SIGTERM or SIGHUP).
    diagnosis : dict or None
        Where and when it went wrong (``time``, ``agent``, ``state``, ``value``,
        ``reason``, ``solver_stats``); an interrupted run also has ``signal``, the
        signal's number (exit with 128 + it).
    stats : dict
        Solver statistics summed over chunks, ``create_s`` and ``wall_s``.
    held : (n, L, 6) array or None
        With sampled ``[comms]`` links: the χ̂ each receiver holds of its sender over each
        sampled link (in the network's ``links.sampled`` order), as it uses it at each sample
        (the propagated value with ``hold = "propagate"``); None otherwise.
    """

    mode: str
    period: float
    offsets: np.ndarray
    time: np.ndarray
    eta: np.ndarray
    nu: np.ndarray
    tau: np.ndarray
    z1: np.ndarray
    z2: np.ndarray
    WS: np.ndarray
    F: np.ndarray
    eta_ref: np.ndarray
    chi_hat: np.ndarray
    A_hat_error: np.ndarray
    chi0: np.ndarray
    weight_norms: np.ndarray
    period_mean_weights: np.ndarray
    window_mean_weights: np.ndarray | None
    window: tuple[float, float] | None
    final_state: np.ndarray
    status: str = "ok"
    diagnosis: dict | None = None
    stats: dict = field(default_factory=dict)
    held: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        """True if the run reached its end without diverging."""
        return self.status == "ok"

    @property
    def n_agents(self) -> int:
        return self.eta.shape[1]

    def eta_desired(self) -> np.ndarray:
        """True desired pose η_d,i = η_0 + d_i, shape (n, N, 3)."""
        return self.chi0[:, None, 0:3] + self.offsets[None, :, :]

    def tracking_error(self) -> np.ndarray:
        """η_i − η_d,i against the *true* leader, shape (n, N, 3)."""
        return self.eta - self.eta_desired()

    def observer_error(self) -> np.ndarray:
        """‖χ̂_0^i − χ0‖, shape (n, N)."""
        return np.linalg.norm(self.chi_hat - self.chi0[:, None, :], axis=2)

    def last_periods(self, periods: float) -> np.ndarray:
        """Boolean mask of the samples in the last ``periods`` leader periods."""
        t_end = self.time[-1]
        return self.time >= t_end - periods * self.period - 1e-9

    def arrays(self) -> dict[str, np.ndarray]:
        """All array fields by name (what :meth:`save` writes)."""
        out = {k: getattr(self, k) for k in
               ("time", *SIGNALS, "chi_hat", "A_hat_error", "chi0", "weight_norms",
                "period_mean_weights", "final_state", "offsets")}
        if self.window_mean_weights is not None:
            out["window_mean_weights"] = self.window_mean_weights
        if self.held is not None:
            out["held"] = self.held
        return out

    def save(self, path, prefix: str = "") -> None:
        """Write the arrays to ``path`` (npz, atomically), names prefixed by ``prefix``."""
        atomic_savez(path, {prefix + k: v for k, v in self.arrays().items()})
