"""Partial persistent excitation (Theorem 4) along a simulated orbit, from a results file.

Informational: it never makes the check fail (Theorem 4 asserts it; this measures it).
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np

from ..errors import ResultsFileError
from ..lower.rbf import rbf_function
from ..scenario import Scenario
from .eigen import EPS
from .report import AgentExcitation, Finding, PartialPEReport

__all__ = ["DEFAULT_PE_THRESHOLD", "MAX_MEMBER_BYTES", "load_results", "observer_decay_rate",
           "partial_pe"]

#: A neuron is "near the orbit" when its largest activation along the orbit is at least this
#: (centre within √(−ln 0.9) ≈ 0.32 widths of the orbit).
DEFAULT_PE_THRESHOLD = 0.9
#: Largest uncompressed size of one array read from a results file (a 1000 s run of a
#: 5-agent preset stores ν in 1.2 MB; 256 MiB is two orders of magnitude of headroom).
MAX_MEMBER_BYTES = 256 * 2**20
#: The arrays the check reads (with or without a ``<phase>/`` prefix); nothing else is loaded.
_MEMBERS = ("time", "nu", "chi_hat", "chi0", "status")


def _open(p: Path) -> tuple[zipfile.ZipFile, dict[str, str]]:
    """The zip of an .npz and its array names → member names, or ResultsFileError."""
    if not p.exists():
        raise ResultsFileError(f"results file {str(p)!r} does not exist")
    if not p.is_file():
        raise ResultsFileError(f"results file {str(p)!r} is not a regular file")
    try:
        zf = zipfile.ZipFile(p)
    except (OSError, zipfile.BadZipFile) as exc:
        raise ResultsFileError(f"cannot read results file {str(p)!r}: {exc}") from None
    names = {n[:-4]: n for n in zf.namelist() if n.endswith(".npy")}
    return zf, names


def _header(fh) -> tuple[tuple, np.dtype]:
    """Shape and dtype from a .npy header, without reading the data."""
    fmt = np.lib.format
    version = fmt.read_magic(fh)
    if version == (1, 0):
        shape, _, dtype = fmt.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, _, dtype = fmt.read_array_header_2_0(fh)
    else:
        shape, _, dtype = fmt._read_array_header(fh, version)  # 3.0: no public reader
    return shape, dtype


def _read(zf: zipfile.ZipFile, member: str, where: str, key: str) -> np.ndarray:
    """One array, refused before anything is allocated when it exceeds the size cap."""
    try:
        with zf.open(member) as fh:
            shape, dtype = _header(fh)
        size = max(zf.getinfo(member).file_size, math.prod(shape) * dtype.itemsize)
        if size > MAX_MEMBER_BYTES:
            raise ResultsFileError(f"{where}: array {key!r} holds {size:,} bytes, more than "
                                   f"the limit of {MAX_MEMBER_BYTES:,} bytes")
        with zf.open(member) as fh:
            return np.lib.format.read_array(fh, allow_pickle=False)
    except ResultsFileError:
        raise
    except Exception as exc:  # truncated member, pickled objects, bad header
        raise ResultsFileError(f"{where}: cannot read array {key!r}: {exc}") from None


def _real(arrays: dict, key: str, where: str) -> np.ndarray:
    a = arrays[key]
    if a.dtype.kind not in "iuf":
        raise ResultsFileError(f"{where}: array {key!r} must hold real numbers, "
                               f"got dtype {a.dtype.str!r}")
    return a.astype(float, copy=False)


def _validate(arrays: dict, where: str, scenario: Scenario | None) -> dict:
    for key in ("time", "nu"):
        if key not in arrays:
            raise ResultsFileError(f"{where}: array {key!r} is missing (has {sorted(arrays)})")
    t, nu = _real(arrays, "time", where), _real(arrays, "nu", where)
    if t.ndim != 1 or t.size < 2 or nu.ndim != 3 or nu.shape[0] != t.size or nu.shape[2] != 3:
        raise ResultsFileError(
            f"{where}: expected time (n,) with n >= 2 and nu (n, N, 3), got {t.shape} and {nu.shape}")
    if not np.all(np.isfinite(t)):
        raise ResultsFileError(f"{where}: time must be finite")
    if not np.all(np.diff(t) > 0):
        raise ResultsFileError(f"{where}: time must be strictly increasing")
    if scenario is not None and nu.shape[1] != scenario.n_agents:
        raise ResultsFileError(
            f"{where}: nu has {nu.shape[1]} agents, the scenario {scenario.n_agents}")
    out = dict(arrays, time=t, nu=nu)
    if "chi_hat" in arrays and "chi0" in arrays:
        ch, c0 = _real(arrays, "chi_hat", where), _real(arrays, "chi0", where)
        if ch.shape != (t.size, nu.shape[1], 6) or c0.shape != (t.size, 6):
            raise ResultsFileError(f"{where}: expected chi_hat (n, N, 6) and chi0 (n, 6), got "
                                   f"{ch.shape} and {c0.shape}")
        out.update(chi_hat=ch, chi0=c0)
    if "status" in arrays:
        st = arrays["status"]
        if st.dtype.kind not in "US" or st.ndim != 0:
            raise ResultsFileError(f"{where}: 'status' must be one string, got dtype "
                                   f"{st.dtype.str!r} and shape {st.shape}")
    return out


def load_results(path: str | Path, scenario: Scenario | None = None,
                 phase: str | None = None) -> dict[str, np.ndarray]:
    """Read the arrays of one phase of a ``results.npz`` written by ``formlearn run``.

    Two layouts are accepted: flat keys (``time``, ``nu``, optionally ``chi_hat``, ``chi0``,
    ``status``), or one group per phase, ``<phase>/time``, ``<phase>/nu``, ... as written by
    :mod:`formlearn_sym.run.pipeline` (phases ``learning``, ``experience``, ``experience_zero``).
    Only those arrays are read, each at most :data:`MAX_MEMBER_BYTES` uncompressed.

    Parameters
    ----------
    path : str or Path
    scenario : Scenario, optional
        If given, the agent count must match.
    phase : str, optional
        Phase group to read; default ``learning`` if present, else the first group (ignored for
        the flat layout).

    Returns
    -------
    dict of str to ndarray
        Keys without the phase prefix (numbers as float arrays), plus ``phase`` (0-d str
        array, "" for the flat layout).

    Raises
    ------
    ResultsFileError
        Missing or unreadable file, unknown phase, missing arrays, arrays that are not real
        numbers, non-finite or non-increasing time, inconsistent shapes, oversized arrays.
    """
    p = Path(path)
    zf, names = _open(p)
    with zf:
        groups = sorted({k.split("/", 1)[0] for k in names if "/" in k})
        if "time" in names or not groups:
            if phase not in (None, ""):
                raise ResultsFileError(f"{p}: has no phase groups, cannot select phase {phase!r}")
            name, prefix = "", ""
        else:
            name = phase or ("learning" if "learning" in groups else groups[0])
            if name not in groups:
                raise ResultsFileError(f"{p}: no phase {name!r} (has {', '.join(groups)})")
            prefix = name + "/"
        where = f"{p}" + (f" [{name}]" if name else "")
        present = sorted(k[len(prefix):] for k in names if k.startswith(prefix) and "/" not in k[len(prefix):])
        arrays = {k: _read(zf, names[prefix + k], where, k) for k in _MEMBERS if k in present}
    if "time" not in arrays or "nu" not in arrays:
        missing = "time" if "time" not in arrays else "nu"
        raise ResultsFileError(f"{where}: array {missing!r} is missing (has {present})")
    out = _validate(arrays, where, scenario)
    out["phase"] = np.array(name)
    return out


def observer_decay_rate(time: np.ndarray, chi_hat: np.ndarray, chi0: np.ndarray,
                        upper: float = 1e-2, lower: float = 1e-8) -> float | None:
    """Exponential decay rate of the observer error of a run, fitted on log max_i |χ̃_i|.

    The fit (least squares on log |χ̃| against t) uses the samples after the error has fallen
    below ``upper`` × its maximum and before it reaches ``lower`` × max(1, max|χ0|) (where the
    integrator tolerance and the cancellation in χ̂ − χ0 take over).

    Parameters
    ----------
    time : (n,) array
    chi_hat : (n, N, 6) array
    chi0 : (n, 6) array
    upper, lower : float
        Relative bounds of the fitted window.

    Returns
    -------
    float or None
        The rate r of |χ̃| ∝ e^{−r t} (positive when decaying); ``None`` with fewer than 5
        samples in the window or with non-finite estimates (a diverged run).
    """
    t = np.asarray(time, float)
    chi_hat, chi0 = np.asarray(chi_hat, float), np.asarray(chi0, float)
    if not (np.all(np.isfinite(chi_hat)) and np.all(np.isfinite(chi0))):
        return None
    err = np.linalg.norm(chi_hat - chi0[:, None, :], axis=2).max(axis=1)
    peak = int(np.argmax(err))
    hi = upper * err[peak]
    lo = lower * max(1.0, float(np.abs(chi0).max()))
    after = np.arange(t.size) >= peak
    first = np.flatnonzero(after & (err <= hi))
    if first.size == 0:
        return None
    below = np.flatnonzero(after & (err <= lo))
    stop = below[0] if below.size else t.size
    sel = np.arange(first[0], stop)
    sel = sel[err[sel] > 0]
    if sel.size < 5:
        return None
    slope = np.polyfit(t[sel], np.log(err[sel]), 1)[0]
    return float(-slope)


def _window(t: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray, list[Finding]]:
    """Selected samples of the last period, their trapezoidal weights and any warning."""
    warns = []
    t1 = float(t[-1])
    t0 = t1 - T
    if t0 < t[0] - 1e-9 * max(1.0, abs(t1)):
        warns.append(Finding("partial_pe.window",
                             f"the orbit covers {t1 - t[0]:.6g} s, less than one leader period "
                             f"{T:.6g} s: the integral uses all of it"))
        t0 = float(t[0])
    sel = t >= t0 - 1e-12 * max(1.0, abs(t1))
    ts = t[sel]
    w = np.zeros(ts.size)
    if ts.size > 1:
        dt = np.diff(ts)
        w[:-1] += dt / 2
        w[1:] += dt / 2
    return sel, w, warns


def partial_pe(scenario: Scenario, time: np.ndarray, nu: np.ndarray,
               threshold: float = DEFAULT_PE_THRESHOLD, source: str = "<arrays>",
               chi_hat: np.ndarray | None = None, chi0: np.ndarray | None = None) -> PartialPEReport:
    """Partial PE level of each agent over the last leader period of an orbit.

    For agent i, ζ is the set of neurons whose largest activation s_j(ν_i(t)) over the window
    [t_end − T, t_end] is at least ``threshold``; the level is the smallest eigenvalue of
    Φ = ∫ S_ζ(ν_i) S_ζ(ν_i)ᵀ dt (trapezoidal rule on the samples).

    Parameters
    ----------
    scenario : Scenario
    time : (n,) array
    nu : (n, N, 3) array
        Body velocities = the NN input Z_i.
    threshold : float
        Activation threshold of "near the orbit".
    source : str
        Name of the orbit's origin, for the report.
    chi_hat, chi0 : arrays, optional
        If given, the observer error decay rate of the run is fitted too.

    Returns
    -------
    PartialPEReport
    """
    t = np.asarray(time, float)
    nu = np.asarray(nu, float)
    T = float(scenario.leader.period)
    sel, w, warns = _window(t, T)
    ts = t[sel]
    rbf = rbf_function(scenario.lattice).map(int(ts.size))
    agents = []
    for k, a in enumerate(scenario.agents):
        Z = nu[sel, k, :]
        if not np.all(np.isfinite(Z)):
            agents.append(AgentExcitation(a.id, 0, 0.0, 0.0, False))
            warns.append(Finding(f"partial_pe.agent[{a.id}]",
                                 f"agent {a.id}: non-finite nu in the window (a diverged run?)"))
            continue
        S = np.asarray(rbf(Z.T))  # N_n × n
        Sz = S[S.max(axis=1) >= threshold]
        if Sz.shape[0] == 0:
            agents.append(AgentExcitation(a.id, 0, 0.0, 0.0, False))
            warns.append(Finding(f"partial_pe.agent[{a.id}]",
                                 f"agent {a.id}: no neuron reaches activation {threshold:g} "
                                 "along the orbit (the orbit leaves the lattice?)"))
            continue
        lam = np.linalg.eigvalsh((Sz * w) @ Sz.T)
        floor = Sz.shape[0] * EPS * lam.max()  # numpy.linalg.matrix_rank's default
        agents.append(AgentExcitation(a.id, int(Sz.shape[0]), float(lam.min()), float(lam.max()),
                                      bool(lam.min() > floor)))
    rate = None
    if chi_hat is not None and chi0 is not None:
        rate = observer_decay_rate(t, chi_hat, chi0)
    return PartialPEReport(source=source, window=(float(ts[0]), float(t[-1])), period=T,
                           threshold=threshold, agents=tuple(agents), observer_decay_rate=rate,
                           warnings=tuple(warns))
