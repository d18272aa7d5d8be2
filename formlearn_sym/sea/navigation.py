"""Navigation noise: what the controller measures of η and ν, sampled, seeded, optionally biased.

The plant integrates the true state; only the controller's inputs change:

    η_meas(t) = η(t) + n_η(t),     ν_meas(t) = ν(t) + n_ν(t).

Each of the 6 channels [x (m), y (m), ψ (rad), u (m/s), v (m/s), r (rad/s)] of each agent
is a sequence n_k at the navigation rate f_s (Hz), samples at t_k = k/f_s:

* **white** (default): n_k = b + σ w_k, w_k ~ N(0, 1) i.i.d.;
* **band-limited**: n_k = b + x_k with x_k a first-order Gauss–Markov sequence of
  stationary σ and correlation time T_c = 1/(2π f_c) — white noise through a first-order
  low-pass filter of corner f_c (Hz), normalised to the same σ.

Between samples the measurement is either **held** (n(t) = n_k on [t_k, t_{k+1}), what a
navigation filter's output does) or **interpolated linearly** (a continuous signal). The
held signal jumps at every t_k: an integrator must stop there (see
:mod:`formlearn_sym.sea.edges` for the measurement and the recommendation).

Streams: agent i's noise comes from ``stream(seed, i)`` (all 6 channels), so it does not
depend on the number of agents.

For the simulation the table is a CasADi interpolant of the time t: ``"linear"``
interpolation, or a zero-order lookup — the linear interpolant over the sample index
evaluated at k = floor(t f_s + 1e-9), an integer node, so it returns sample k exactly (the
1e-9 of a sample period makes t = t_k land on sample k despite round-off in t f_s). The
table can be a parameter of the Function (``values`` input), so one integrator serves
chunks and seeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .gauss_markov import ar1_coefficient, gauss_markov_sequence, stream
from .settings import INTERPOLATIONS, NavigationNoise

__all__ = ["CHANNELS", "NoiseTable", "noise_table", "sampled_signal_function", "hold_index"]

#: The measured channels, in order.
CHANNELS = ("x", "y", "psi", "u", "v", "r")

#: Fraction of a sample period added before flooring t·f_s (round-off guard).
_EDGE_GUARD = 1e-9


def hold_index(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """Index k of the sample held at time t: floor(t f_s + 1e-9) (NumPy)."""
    return np.floor(np.asarray(t, float) * rate_hz + _EDGE_GUARD).astype(int)


@dataclass(frozen=True)
class NoiseTable:
    """One seeded realisation of the navigation noise of N agents.

    Attributes
    ----------
    rate_hz : float
        f_s (Hz); sample k is at t_k = k / f_s.
    time : (n,) array
        t_k (s), k = 0..n−1, covering [0, duration].
    values : (n, N, 6) array
        n_k per agent and channel (:data:`CHANNELS` units), bias included.
    interpolation : {"hold", "linear"}
    """

    rate_hz: float
    time: np.ndarray
    values: np.ndarray
    interpolation: str = "hold"

    @property
    def n_agents(self) -> int:
        """N."""
        return int(self.values.shape[1])

    def at(self, t) -> np.ndarray:
        """The noise at times ``t`` (NumPy reference of the CasADi Function), (n_t, N, 6)."""
        tt = np.atleast_1d(np.asarray(t, float))
        v = self.values.reshape(self.values.shape[0], -1)
        if self.interpolation == "hold":
            k = np.clip(hold_index(tt, self.rate_hz), 0, self.time.size - 1)
            out = v[k]
        else:
            out = np.stack([np.interp(tt, self.time, v[:, j]) for j in range(v.shape[1])], axis=1)
        return out.reshape(tt.size, *self.values.shape[1:])

    def function(self, name: str = "nav_noise") -> ca.Function:
        """``nav_noise(t) -> (n[6×N])``, the table baked in (one column per agent)."""
        return sampled_signal_function(self.time, self.values.reshape(self.time.size, -1),
                                       self.rate_hz, self.interpolation, name=name,
                                       shape=(self.values.shape[2], self.values.shape[1]))


def noise_table(settings: NavigationNoise, agent_ids, duration: float) -> NoiseTable:
    """Draw the navigation noise of the agents over [0, duration].

    Parameters
    ----------
    settings : NavigationNoise
    agent_ids : sequence of int
        The agents' ids (each has its own stream).
    duration : float
        Length covered (s), > 0; samples k = 0 .. ceil(duration f_s).

    Returns
    -------
    NoiseTable
    """
    if not duration > 0:
        raise ValueError(f"duration must be > 0, got {duration}")
    fs = settings.rate_hz
    n = int(np.ceil(duration * fs - 1e-9)) + 1
    if settings.bandwidth_hz is None:
        phi = 0.0
    else:
        phi = ar1_coefficient(1.0 / fs, 1.0 / (2 * np.pi * settings.bandwidth_hz))
    vals = np.stack([gauss_markov_sequence(stream(settings.seed, int(i)), n, settings.sigma, phi)
                     for i in agent_ids], axis=1) + settings.bias[None, None, :]
    return NoiseTable(fs, np.arange(n) / fs, vals, settings.interpolation)


def sampled_signal_function(time: np.ndarray, values: np.ndarray | None, rate_hz: float,
                            interpolation: str = "hold", name: str = "sampled",
                            shape: tuple[int, int] | None = None) -> ca.Function:
    """A sampled signal as a CasADi Function of time: zero-order hold or linear.

    Parameters
    ----------
    time : (n,) array
        Uniform sample times t_k = t_0 + k / f_s (s); only t_0 and n are used.
    values : (n, m) array or None
        The samples; None makes them an input ``values`` (m·n, sample-major:
        ``values.ravel()`` of an (n, m) array), so one Function serves any table — give
        ``shape`` then.
    rate_hz : float
        f_s (Hz).
    interpolation : {"hold", "linear"}
    name : str
    shape : (rows, cols), optional
        Reshape the m outputs (column-major) into this matrix.

    Returns
    -------
    casadi.Function
        ``name(t[, values]) -> (value)``; t is clamped to [t_0, t_{n−1}].
    """
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
    time = np.asarray(time, float)
    n = time.size
    t = ca.MX.sym("t")
    # interpolate in sample-index space s = (t − t_0) f_s: the nodes are the integers, so the
    # hold's s = k lands exactly on node k and returns that sample bit for bit
    s = ca.fmin(ca.fmax((t - time[0]) * rate_hz, 0), n - 1)
    if interpolation == "hold":
        s = ca.floor(s + _EDGE_GUARD)
    index = [np.arange(n, dtype=float)]
    if values is None:
        if shape is None:
            raise ValueError("a table given as an input needs its output shape")
        m = shape[0] * shape[1]
        itp = ca.interpolant(f"{name}_table", "linear", index, m)
        V = ca.MX.sym("values", m * n)
        out = itp(s, V)
        ins, names = [t, V], ["t", "values"]
    else:
        v = np.asarray(values, float).reshape(n, -1)
        itp = ca.interpolant(f"{name}_table", "linear", index, v.ravel(order="C"))
        out = itp(s)
        ins, names = [t], ["t"]
    if shape is not None:
        out = ca.reshape(out, shape[0], shape[1])
    return ca.Function(name, ins, [out], names, ["value"])
