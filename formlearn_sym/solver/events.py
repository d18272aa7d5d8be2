"""The events of a run, merged from every source's own schedule.

A run is a sequence of segments between **restarts**, the instants where a held input of p
changes: navigation updates, Gauss–Markov current samples and topology switches (fixed in
advance, :class:`~formlearn_sym.network.inputs.HeldInputs`) and message deliveries
(:class:`~formlearn_sym.solver.link_events.LinkEvents`: their content is the sender's
state at its send time, so they are applied as the run reaches them). Between restarts the integrator needs the state at the
**sample** times: the output grid and the send times of the sampled links.

Conventions (every path of the engine keeps them):

* a held input is right-continuous: the value delivered or sampled at t is in effect from
  t on, and the outputs recorded at t use it;
* a send at t reads the state and the messages before the deliveries at t;
* simultaneous deliveries are one restart.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TOL", "merge_times", "times_within", "batch_grid", "BatchGrids"]

#: Two event times closer than this are one instant (s).
TOL = 1e-9


def times_within(v: np.ndarray, a: float, b: float) -> np.ndarray:
    """The times of sorted ``v`` in (a, b] (each end widened by :data:`TOL`): a slice."""
    return v[np.searchsorted(v, a + TOL, "right"): np.searchsorted(v, b + TOL, "right")]


def merge_times(*arrays: np.ndarray) -> np.ndarray:
    """The sorted union of ``arrays`` with times closer than :data:`TOL` merged (first kept)."""
    t = np.sort(np.concatenate([np.asarray(a, float).ravel() for a in arrays] + [np.zeros(0)]))
    if t.size < 2:
        return t
    return t[np.concatenate([[True], np.diff(t) > TOL])]


def batch_grid(a: float, b: float, outs: np.ndarray, sends: np.ndarray):
    """(points, output mask, send mask) of the interval (a, b]: its outputs, sends and b."""
    o, s = times_within(outs, a, b), times_within(sends, a, b)
    if o.size and abs(o[-1] - b) <= TOL:  # the common cases: outputs only, or sends on them
        is_send = np.zeros(o.size, bool)
        if not s.size:
            return o, np.ones(o.size, bool), is_send
        k = np.minimum(np.searchsorted(o, s - TOL), o.size - 1)
        if np.all(np.abs(o[k] - s) <= TOL):
            is_send[k] = True
            return o, np.ones(o.size, bool), is_send
    pts = merge_times(o, s, [b])
    if o.size:  # a grid time within TOL of an output time is that output time
        idx = np.clip(np.searchsorted(o, pts - TOL), 0, o.size - 1)
        pts = np.where(np.abs(o[idx] - pts) <= TOL, o[idx], pts)
    is_out = np.isin(pts, o)
    is_send = np.abs(pts[:, None] - s[None, :]).min(axis=1) <= TOL if s.size else \
        np.zeros(pts.size, bool)
    return pts, is_out, is_send


class BatchGrids:
    """The grids of a chunk's batches (:func:`batch_grid` of each), found for all at once.

    In the common case (a batch ends on an output time and each of its sends falls on one)
    a batch's grid is a slice of the chunk's output times and its masks are slices of two
    arrays made once per chunk (views: read them, do not write them); any other batch gets
    :func:`batch_grid`. Either way the arrays are those :func:`batch_grid` returns.

    Parameters
    ----------
    starts, bounds : (n,) arrays
        Each batch's start and end (s), increasing.
    outs, sends : arrays
        The chunk's output and send times (s), sorted.
    """

    def __init__(self, starts: np.ndarray, bounds: np.ndarray, outs: np.ndarray,
                 sends: np.ndarray):
        self.starts, self.bounds, self.outs, self.sends = starts, bounds, outs, sends
        # the slices of times_within(v, a, b) for every batch
        self.o = (np.searchsorted(outs, starts + TOL, "right"),
                  np.searchsorted(outs, bounds + TOL, "right"))
        self.s = (np.searchsorted(sends, starts + TOL, "right"),
                  np.searchsorted(sends, bounds + TOL, "right"))
        self.ones = np.ones(outs.size, bool)
        self.send_on = np.zeros(outs.size, bool)  # the outputs a send falls on
        if sends.size and outs.size:
            k = np.minimum(np.searchsorted(outs, sends - TOL), outs.size - 1)
            on = np.abs(outs[k] - sends) <= TOL
            self.send_on[k[on]] = True
        self.n_on = np.r_[0, np.cumsum(self.send_on)]
        last = np.maximum(self.o[1] - 1, 0)
        self.ends_on = (self.o[1] > self.o[0]) & (np.abs(outs[last] - bounds) <= TOL) \
            if outs.size else np.zeros(bounds.size, bool)

    def __call__(self, n: int):
        """(points, output mask, send mask) of batch ``n``."""
        i, j = int(self.o[0][n]), int(self.o[1][n])
        si, sj = int(self.s[0][n]), int(self.s[1][n])
        if self.ends_on[n] and self.n_on[j] - self.n_on[i] == sj - si:
            return self.outs[i:j], self.ones[i:j], self.send_on[i:j]
        return batch_grid(float(self.starts[n]), float(self.bounds[n]), self.outs, self.sends)
