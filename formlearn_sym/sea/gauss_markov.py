"""Seeded first-order Gauss–Markov sequences: the random part of the sea options.

A first-order Gauss–Markov process (an Ornstein–Uhlenbeck process) with stationary standard
deviation σ and correlation time T_c,

    dx = −x/T_c dt + σ √(2/T_c) dW,       E[x(t) x(t + s)] = σ² exp(−|s|/T_c),

is white noise through a first-order low-pass filter with corner frequency
f_c = 1/(2π T_c). Sampled every Δt it is exactly the AR(1) recursion

    x_{k+1} = φ x_k + σ √(1 − φ²) w_k,     φ = exp(−Δt/T_c),  w_k ~ N(0, 1) i.i.d.,

started from the stationary law x_0 ~ N(0, σ²), so every sample has variance σ² (no
start-up transient). T_c → 0 (φ = 0) gives white samples.

Random streams are keyed, not shared: :func:`stream` returns
``numpy.random.default_rng([seed, *key])``, so the noise of agent 3 does not change when
agent 5 is added or when another option draws numbers first.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = ["stream", "ar1_coefficient", "gauss_markov_sequence"]


def stream(seed: int, *key: int) -> np.random.Generator:
    """An independent random generator for ``(seed, *key)``.

    Parameters
    ----------
    seed : int
        The option's seed (non-negative).
    *key : int
        What the stream is for, e.g. ``(agent_id, channel)``; streams with different keys
        are statistically independent (NumPy's ``SeedSequence`` entropy mixing).

    Returns
    -------
    numpy.random.Generator
    """
    return np.random.default_rng([int(seed), *(int(k) for k in key)])


def ar1_coefficient(dt: float, correlation_time: float) -> float:
    """φ = exp(−Δt/T_c) of the sampled Gauss–Markov process (0 for T_c = 0: white noise).

    Parameters
    ----------
    dt : float
        Sample period Δt (s), > 0.
    correlation_time : float
        T_c (s), ≥ 0.
    """
    if correlation_time <= 0:
        return 0.0
    return math.exp(-dt / correlation_time)


def gauss_markov_sequence(rng: np.random.Generator, n: int, sigma: Sequence[float] | float,
                          phi: float) -> np.ndarray:
    """n stationary samples of independent AR(1) channels x_{k+1} = φ x_k + σ√(1−φ²) w_k.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the w_k (see :func:`stream`).
    n : int
        Number of samples (≥ 1).
    sigma : float or sequence of float
        Stationary standard deviation of each channel (its unit is the signal's); one
        channel per entry.
    phi : float
        AR(1) coefficient in [0, 1] (:func:`ar1_coefficient`); 1, the limit of a correlation
        time far beyond the sample spacing (exp(−Δt/T_c) rounds to 1), holds x_0.

    Returns
    -------
    (n, channels) array
        Row k is x_k; every entry has mean 0 and variance σ², lag-j correlation φ^j.
    """
    s = np.atleast_1d(np.asarray(sigma, float))
    if not 0.0 <= phi <= 1.0:
        raise ValueError(f"phi must be in [0, 1], got {phi}")
    w = rng.standard_normal((n, s.size))
    x = np.empty_like(w)
    x[0] = w[0]
    if n > 1:
        # x_k = φ x_{k−1} + g w_k for k ≥ 1, started from x_0 (the filter's state is φ x_0)
        g = math.sqrt(1.0 - phi * phi)
        from scipy.signal import lfilter  # 1.5 s to import: only when a current is sampled

        x[1:] = lfilter([g], [1.0, -phi], w[1:], axis=0, zi=phi * x[0][None, :])[0]
    return x * s[None, :]
