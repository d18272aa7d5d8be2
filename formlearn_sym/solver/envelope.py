"""The divergence envelope of a run, and where a failed integration went wrong.

After every chunk the samples are checked against the scenario's envelope
(:class:`~formlearn_sym.scenario.Envelope`), so a run that goes wrong stops cleanly and
keeps everything computed before. When the integrator itself fails,
:func:`diagnose_failure` re-integrates the chunk in small pieces to the last good state
and names the state that ran away.
"""

from __future__ import annotations

import math
import re

import numpy as np

from ..network.layout import AGENT_BLOCK
from ..network.assembly import Network

__all__ = ["EnvelopeCheck", "diagnose_failure"]

_CVODES_FLAGS = {
    "CV_TOO_MUCH_WORK": "too many steps (solver.max_num_steps) in one chunk",
    "CV_ERR_FAILURE": "error test failed repeatedly or the step shrank to solver.min_step",
    "CV_CONV_FAILURE": "corrector convergence failed repeatedly",
    "CV_RHSFUNC_FAIL": "the right-hand side failed (non-finite values)",
    "CV_REPTD_RHSFUNC_ERR": "the right-hand side failed repeatedly (non-finite values)",
    "CV_TOO_MUCH_ACC": "the requested accuracy is out of reach",
}
#: Pieces a failed chunk is re-integrated in by :func:`diagnose_failure`.
DIAGNOSIS_PIECES = 50


class EnvelopeCheck:
    """``check(ts, X) -> diagnosis or None``: the first sample outside the envelope.

    Outside means a non-finite state, any |state| above ``envelope.max_abs``, or a
    velocity further than ``envelope.nu_factor`` lattice half-widths from the lattice
    centre (where the RBF network cannot represent F).
    """

    def __init__(self, network: Network):
        sc = network.scenario
        self.layout = network.layout
        self.N = sc.n_agents
        self.max_abs = sc.envelope.max_abs
        half = (np.asarray(sc.lattice.upper) - np.asarray(sc.lattice.lower)) / 2
        self.centre = (np.asarray(sc.lattice.upper) + np.asarray(sc.lattice.lower)) / 2
        self.nu_limit = sc.envelope.nu_factor * half

    def __call__(self, ts: np.ndarray, X: np.ndarray) -> dict | None:
        if self._inside(X):
            return None
        return self._first_outside(ts, X)

    def _inside(self, X: np.ndarray) -> bool:
        """True if every sample of X is inside the envelope (the common case, checked cheaply).

        A sample is outside if any state is non-finite or |state| > ``max_abs``, that
        is, if its column's maximum is above ``max_abs``, its minimum below −max_abs, or
        either is not finite (NaN propagates through the reductions). Two reductions
        over the columns, no temporary of X's size; the velocity test is on the 3N
        velocities only.
        """
        lay = self.layout
        hi, lo = X.max(axis=0), X.min(axis=0)
        if not (np.all(hi <= self.max_abs) and np.all(lo >= -self.max_abs)
                and np.all(np.isfinite(hi)) and np.all(np.isfinite(lo))):
            return False
        agents = X[lay.n_weights: lay.agents_stop].reshape(self.N, AGENT_BLOCK, -1)
        nu = agents[:, 3:6, :]
        return not np.any(np.abs(nu - self.centre[None, :, None]) > self.nu_limit[None, :, None])

    def _first_outside(self, ts: np.ndarray, X: np.ndarray) -> dict | None:
        """The diagnosis of the first sample outside the envelope (None if there is none)."""
        lay, centre, nu_limit = self.layout, self.centre, self.nu_limit
        bad = ~np.isfinite(X) | (np.abs(X) > self.max_abs)
        agents = X[lay.n_weights: lay.agents_stop].reshape(self.N, AGENT_BLOCK, -1)
        nu_dev = np.abs(agents[:, 3:6, :] - centre[None, :, None]) > nu_limit[None, :, None]
        cols = np.where(bad.any(axis=0) | nu_dev.any(axis=(0, 1)))[0]
        if cols.size == 0:
            return None
        c = cols[0]
        if bad[:, c].any():
            k = int(np.where(bad[:, c])[0][0])
            reason = "non-finite state" if not np.isfinite(X[k, c]) else \
                f"|state| > envelope.max_abs = {self.max_abs:g}"
        else:
            i, comp = map(int, np.argwhere(nu_dev[:, :, c])[0])
            k = lay.field(i + 1, "nu").start + comp
            reason = (f"|nu[{comp}] - {centre[comp]:g}| > envelope.nu_factor x lattice half-width "
                      f"= {nu_limit[comp]:g} (the RBF network cannot represent F out there)")
        agent, label = lay.describe(k)
        return {"time": float(ts[c]), "agent": agent, "state": label, "index": int(k),
                "value": float(X[k, c]), "reason": reason}


def _cvodes_flag(message: str) -> str:
    m = re.search(r'returned "(\w+)"', message)
    if m is None:
        lines = message.strip().splitlines()
        return lines[-1][:300] if lines else "unknown failure"
    flag = m.group(1)
    return f"{flag} ({_CVODES_FLAGS.get(flag, 'see the CVODES documentation')})"


def _fastest_state(f, x, p, lay):
    """(index, agent, label, |dx/dt|) of the state whose derivative is largest at x."""
    rate = np.abs(np.asarray(f(x, p, *[0.0] * (f.n_in() - 2))).ravel())  # t = 0 if timed
    k = int(np.nanargmax(np.where(np.isfinite(rate), rate, np.inf)))
    agent, label = lay.describe(k)
    return k, agent, label, rate[k]


def diagnose_failure(network: Network, backend, stepper, x, p, t_start: float, chunk: float, so,
                     stats: dict, message: str, check: EnvelopeCheck) -> dict:
    """Locate an integrator failure: re-integrate the segment in small pieces to the last
    good state.

    ``stepper`` is the run's (:mod:`~formlearn_sym.solver.steppers`), ``x`` and ``p`` the
    state and parameters at the failed segment's start ``t_start``, ``chunk`` its length.
    Returns the diagnosis dict (``time``, ``agent``, ``state``, ``value``, ``reason``,
    ``solver_stats``); ``state`` is None when no state ran away (a solver limit).
    """
    lay, f = network.layout, backend.rhs
    flag = _cvodes_flag(message)
    tcur = stats.get("tcur", math.nan)
    info = {"time": float(t_start + tcur) if math.isfinite(tcur) else float(t_start),
            "agent": None, "state": None, "value": None,
            "reason": f"{'CVODES' if so.method in ('bdf', 'adams') else so.method} failed: {flag}",
            "solver_stats": {k: stats[k] for k in ("nsteps", "nfevals", "netfails", "nncfails")
                             if k in stats}}
    if flag.startswith(("CV_TOO_MUCH_WORK", "CV_TOO_MUCH_ACC")):
        # a solver limit, not a state leaving the envelope: status "failed", with a hint
        k, agent, label, rate = _fastest_state(f, x, p, lay)
        info["reason"] += (f"; the state is finite (fastest-changing: {label} of agent {agent}, "
                           f"|dx/dt| = {rate:.3g}); raise solver.max_num_steps "
                           f"(now {so.max_num_steps}) or loosen solver.rtol/atol")
        return info
    # fine pieces: find the first piece whose end is bad or which fails
    h = chunk / DIAGNOSIS_PIECES
    xk = x
    for j in range(DIAGNOSIS_PIECES):
        if network.time_input:  # the segment's held inputs, this piece's start time
            p = p.copy()
            p[network.p_slice("t0")] = t_start + j * h
        try:
            xn = np.asarray(stepper.integrate(xk, p[:, None], np.array([h]), np.array([h]))).ravel()
        except RuntimeError:
            xn = None
        if xn is None or not np.all(np.isfinite(xn)):
            # the state that grows fastest over the last good piece is the culprit
            k, agent, label, rate = _fastest_state(f, xk, p, lay)
            info.update({"time": float(t_start + j * h), "agent": agent, "state": label,
                         "index": k, "value": float(xk[k]),
                         "reason": info["reason"] + f"; last finite state at t = {t_start + j * h:.6g} s, "
                         f"fastest-growing state {label} of agent {agent} (|dx/dt| = {rate:.3g})"})
            return info
        d = check(np.array([t_start + (j + 1) * h]), xn[:, None])
        if d is not None:
            d["reason"] += "; " + info["reason"]
            d["solver_stats"] = info["solver_stats"]
            return d
        xk = xn
    return info
