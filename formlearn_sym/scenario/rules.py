"""The rules that span several fields of a scenario, one function per rule.

Per-field rules (types, shapes, finiteness, positivity) are declared with the fields
(:mod:`.schema`, :mod:`.sections`) and checked while reading. The functions here run on a
scenario whose fields passed them, in the order of :data:`RULES`; each raises
:class:`~formlearn_sym.errors.ScenarioError` naming the TOML path it blames. A new rule
is a function here, appended to :data:`RULES`, plus its case in tests/test_validation.py.
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING, Callable

import numpy as np

from ..comms.setup import comms_setup
from ..errors import ScenarioError
from ..linalg import expm_taylor, is_spd
from ..upper.graph import Digraph
from .expr import evaluate_expression
from .spectra import spectrum_bins

if TYPE_CHECKING:  # the rules read a Scenario; the Scenario's loader runs them
    from .model import Scenario

__all__ = [
    "MAX_NEURONS",
    "ScenarioWarning",
    "RULES",
    "check_rules",
    "agents_are_in_id_order",
    "mass_matrices_are_spd",
    "gain_matrices_are_spd",
    "graph_has_spanning_tree",
    "lattice_box_is_ordered",
    "neuron_count_is_bounded",
    "leader_period_is_finite",
    "window_lies_inside_learning",
    "chunk_covers_output_step",
    "min_step_is_below_output_step",
    "deltas_are_finite_at_start",
    "lattice_contains_leader_orbit",
    "smooth_saturation_has_limits",
    "anti_windup_has_saturation",
    "navigation_is_held",
    "navigation_rate_fits_output_step",
    "wave_filter_has_frequencies",
    "comms_is_consistent",
    "topology_is_jointly_connected",
    "fused_rhs_applies",
    "current_samples_are_bounded",
    "wave_force_is_finite",
    "MAX_CURRENT_SAMPLES",
]

#: Largest number of neurons over all agents (N × lattice size). Every neuron carries 3
#: weights per agent in the ODE state, so this caps the weight state at 300 000 numbers:
#: the integrator keeps a dozen state-sized vectors, the sparse Newton matrix grows with
#: the neurons and each right-hand side evaluates every Gaussian, so far larger states
#: exhaust memory or never finish. The shipped presets use 5 × 512 = 2 560.
MAX_NEURONS = 100_000

#: Most Gauss–Markov samples of the current (2 × the longer phase / ``current.gm_sample_s``):
#: the cubic spline through them is fitted when the network is built, measured at 1.7 s and
#: 170 MB for 100,000 samples and 4 minutes for 1,000,000 (the default is 67).
MAX_CURRENT_SAMPLES = 100_000


class ScenarioWarning(UserWarning):
    """A scenario is valid but probably not what was meant (e.g. lattice too small)."""


def _is_spd(M: np.ndarray) -> bool:
    return bool(is_spd(M))  # one SPD test for the loader and the checks


def _eigs(M: np.ndarray, symmetric: bool) -> list:
    if not np.all(np.isfinite(M)):
        return ["non-finite entries"]
    try:
        lam = np.linalg.eigvalsh(M) if symmetric else np.linalg.eigvals(M).real
    except np.linalg.LinAlgError:
        return ["not computable"]
    return np.round(lam, 6).tolist()


def agents_are_in_id_order(sc: Scenario) -> None:
    """A Python-built scenario lists agent i at position i - 1 (the loader sorts by id)."""
    for k, a in enumerate(sc.agents):
        if a.id != k + 1:
            raise ScenarioError(f"agents[{k}].id", f"agents must be in id order 1..{sc.n_agents}; "
                                f"position {k} holds id {a.id}")


def mass_matrices_are_spd(sc: Scenario) -> None:
    """Each agent's inertia matrix M of eq. (1) is symmetric positive definite."""
    for k, a in enumerate(sc.agents):
        M = a.hydro.mass_matrix()
        if not _is_spd(M):
            raise ScenarioError(
                f"agents[{k}].hydro",
                f"mass matrix M (m - X_udot, m - Y_vdot, m*x_g - Y_rdot, I_z - N_rdot) must be "
                f"symmetric positive definite; eigenvalues {_eigs(M, True)}",
            )


def gain_matrices_are_spd(sc: Scenario) -> None:
    """K1 and K2 of eqs. (10), (16) are symmetric positive definite (Theorem 2)."""
    for key in ("K1", "K2"):
        K = np.asarray(getattr(sc.gains, key), dtype=float)
        if not _is_spd(K):
            raise ScenarioError(f"gains.{key}",
                                f"must be symmetric positive definite; eigenvalues {_eigs(K, False)}")


def graph_has_spanning_tree(sc: Scenario) -> None:
    """Every agent can be reached from the leader, node 0 (Assumption 2)."""
    unreachable = Digraph(sc.n_agents, sc.edges).unreachable()
    if unreachable:
        raise ScenarioError(
            "graph.edges",
            f"no directed spanning tree rooted at the leader (Assumption 2): agents "
            f"{unreachable} cannot be reached from node 0",
        )


def lattice_box_is_ordered(sc: Scenario) -> None:
    """The lattice box is not empty: upper > lower on every axis."""
    lat = sc.lattice
    for k in range(3):
        if not lat.upper[k] > lat.lower[k]:
            raise ScenarioError(f"rbf.upper[{k}]", f"must exceed rbf.lower[{k}] ({lat.lower[k]}), "
                                                   f"got {lat.upper[k]}")


def neuron_count_is_bounded(sc: Scenario) -> None:
    """N agents × the lattice size stays within MAX_NEURONS (the ODE state holds 3 weights per
    neuron and agent)."""
    n_neurons = math.prod(sc.lattice.nodes)
    total = n_neurons * sc.n_agents
    if total > MAX_NEURONS:
        raise ScenarioError(
            "rbf.nodes", f"lattice of {n_neurons} neurons is too large for {sc.n_agents} agents "
                         f"({total} neurons in all, at most {MAX_NEURONS}; the state holds 3 weights "
                         f"per neuron and agent)")


def _period(sc: Scenario) -> float:
    try:
        return sc.leader.period
    except np.linalg.LinAlgError:
        raise ScenarioError("leader.A0", "eigenvalues cannot be computed (entries too large)") from None


def leader_period_is_finite(sc: Scenario) -> None:
    """The leader's period (given or from λ(A0)) is positive and finite."""
    T = _period(sc)
    if not (math.isfinite(T) and T > 0):
        raise ScenarioError("leader.period_s", f"the leader period must be positive and finite, got {T}")


def window_lies_inside_learning(sc: Scenario) -> None:
    """The averaging window of eq. (24) fits in the learning phase."""
    ph, T = sc.phases, _period(sc)
    if ph.window_periods * T > ph.learning_s + 1e-9:
        raise ScenarioError(
            "phases.window_periods",
            f"averaging window ({ph.window_periods} periods = {ph.window_periods * T:.6g} s) "
            f"must lie inside the learning phase ({ph.learning_s:.6g} s)",
        )


def chunk_covers_output_step(sc: Scenario) -> None:
    """An integration chunk holds at least one output step."""
    so = sc.solver
    if so.chunk_s < so.output_dt:
        raise ScenarioError("solver.chunk_s", f"must be >= solver.output_dt ({so.output_dt}), got {so.chunk_s}")


def min_step_is_below_output_step(sc: Scenario) -> None:
    """CVODES's smallest step is below the output step."""
    so = sc.solver
    if so.min_step >= so.output_dt:
        raise ScenarioError("solver.min_step", f"must be smaller than solver.output_dt ({so.output_dt}), "
                                               f"got {so.min_step}")


def deltas_are_finite_at_start(sc: Scenario) -> None:
    """Δ_i is finite at the agent's initial state (else the first right-hand side is inf/nan)."""
    for k, a in enumerate(sc.agents):
        state = dict(zip(("x", "y", "psi", "u", "v", "r"), (*a.eta0, *a.nu0)))
        for c, text in enumerate(a.delta):
            val = evaluate_expression(text, state)
            if not math.isfinite(val):
                raise ScenarioError(
                    f"agents[{k}].delta[{c}]",
                    f"{text!r} is {val} at the agent's initial state (eta0, nu0); it must be finite")


def _leader_velocity_range(A0: np.ndarray, chi0: np.ndarray, T: float):
    ts = np.linspace(0.0, T, 200)
    Phi = expm_taylor(A0 * (ts[1] - ts[0]))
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


def lattice_contains_leader_orbit(sc: Scenario) -> None:
    """Warns (never raises) when the lattice box misses the leader's velocity orbit (eq. 15
    needs a compact set containing it)."""
    lat = sc.lattice
    try:
        lo, hi = _leader_velocity_range(np.asarray(sc.leader.A0, float), np.asarray(sc.leader.chi0, float),
                                        _period(sc))
    except (ValueError, np.linalg.LinAlgError, OverflowError):  # orbit not computable: no warning
        return
    if np.any(lo < np.asarray(lat.lower)) or np.any(hi > np.asarray(lat.upper)):
        warnings.warn(
            f"rbf lattice box {list(lat.lower)}..{list(lat.upper)} does not contain the leader's "
            f"velocity orbit {np.round(lo, 4).tolist()}..{np.round(hi, 4).tolist()}",
            ScenarioWarning,
            stacklevel=3,
        )


def smooth_saturation_has_limits(sc: Scenario) -> None:
    """`actuators.smooth` needs a finite thrust limit (`actuators.tau_max` or an agent's `tau_max`)."""
    if sc.actuators.smooth and not sc.thrust_limited:
        raise ScenarioError("actuators.smooth", "needs a finite actuators.tau_max or agents[].tau_max "
                                                "(every limit is inf: nothing to smooth)")


def anti_windup_has_saturation(sc: Scenario) -> None:
    """`actuators.anti_windup` needs a finite thrust or rate limit (else Δτ = 0)."""
    if sc.actuators.anti_windup and not (sc.thrust_limited or sc.rate_limited):
        raise ScenarioError("actuators.anti_windup", "needs a finite actuators.tau_max, agents[].tau_max "
                                                     "or actuators.rate_max (nothing saturates)")


def navigation_is_held(sc: Scenario) -> None:
    """The simulation holds the navigation samples: `navigation.interpolation = "linear"` is
    a building block of `formlearn_sym.sea.navigation` only."""
    if sc.navigation.enabled and sc.navigation.interpolation != "hold":
        raise ScenarioError("navigation.interpolation", 'the simulation holds the samples between '
                            'navigation updates: only "hold" is wired (see docs/at_sea.md)')


def navigation_rate_fits_output_step(sc: Scenario) -> None:
    """`solver.output_dt` must be a whole number of navigation periods 1/`rate_hz`, or one
    period a whole number of output steps (the run stops at every hold edge)."""
    if not sc.navigation.enabled:
        return
    h, dt = 1.0 / sc.navigation.rate_hz, sc.solver.output_dt
    m = max(dt / h, h / dt)
    if abs(m - round(m)) > 1e-9 * m:
        raise ScenarioError("navigation.rate_hz", f"1/rate_hz = {h:g} s and solver.output_dt = "
                            f"{dt:g} s must be whole multiples of one another")


def wave_filter_has_frequencies(sc: Scenario) -> None:
    """`[wave_filter]` needs frequencies: its own `frequency`, or those of `[waves]`."""
    wf = sc.wave_filter
    if wf.enabled and not wf.frequencies(sc.waves):
        raise ScenarioError("wave_filter.frequency", "needs frequencies (rad/s) when [waves] gives "
                                                     "none (no [waves], or every amplitude zero)")


#: The cross-field rules in the order they are checked (the first broken one is reported).
def comms_is_consistent(sc: Scenario) -> None:
    """`[comms]` maps onto a link model (per-agent lists of length N, TDMA order, topology modes
    over edges of [graph], outages, overrides; docs/comms.md)."""
    comms_setup(sc)


def topology_is_jointly_connected(sc: Scenario) -> None:
    """A `[[comms.topology]]` schedule has a spanning tree rooted at the leader in the union of
    its modes (else no window is ever jointly connected: Assumption 2 fails for good, as for a
    `[graph]` without one); single modes may lack one (joint connectivity is the check's)."""
    if not sc.comms.topology:
        return
    edges = {(j, i) for mode in sc.comms.topology for j, i in mode.edges}
    weights = {(j, i): a for j, i, a in sc.edges}
    unreachable = Digraph(sc.n_agents, [(j, i, weights[(j, i)]) for j, i in sorted(edges)
                                         if (j, i) in weights]).unreachable()
    if unreachable:
        raise ScenarioError(
            "comms.topology",
            f"no directed spanning tree rooted at the leader in any mode nor in the union of all "
            f"{len(sc.comms.topology)} modes (the schedule is never jointly connected, "
            f"Assumption 2): agents {unreachable} cannot be reached from node 0")


def current_samples_are_bounded(sc: Scenario) -> None:
    """A current is sampled every `current.gm_sample_s` over twice the longer phase: at most
    100,000 samples (the spline through them is fitted when the network is built)."""
    cur = sc.current
    if not cur.enabled:
        return
    horizon = 2.0 * max(sc.phases.learning_s, sc.phases.experience_s)
    n = horizon / cur.sample_s  # Python floats: a huge ratio is inf, not an error
    if not n <= MAX_CURRENT_SAMPLES:
        field = "current.gm_sample_s" if cur.gm_sample_s is not None else "current.gm_correlation_s"
        raise ScenarioError(field, f"samples the current every {cur.sample_s:g} s over {horizon:g} s "
                            f"(twice the longer phase): {n:.3g} samples, at most "
                            f"{MAX_CURRENT_SAMPLES}; sample it less often")


def wave_force_is_finite(sc: Scenario) -> None:
    """The wave force amplitudes of a `[waves]` spectrum (gain × √(2 S(ω) Δω)) are finite:
    `Hs`, `Tp` or `gain` so large that they overflow are refused, not integrated as inf."""
    w = sc.waves
    if w.spectrum is None:
        return
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        _, elev = spectrum_bins(w)
        amplitude = np.asarray(w.gain, float)[:, None] * elev[None, :]
    if not np.all(np.isfinite(elev)):
        field = "waves.Hs" if not math.isfinite(w.Hs * w.Hs) else "waves.Tp"
        raise ScenarioError(field, f"the spectrum's elevation amplitudes overflow (Hs = {w.Hs:g} m, "
                                   f"Tp = {w.Tp:g} s): not a sea state")
    if not np.all(np.isfinite(amplitude)):
        raise ScenarioError("waves.gain", f"gain x elevation overflows (gain = {list(w.gain)}, "
                                          f"Hs = {w.Hs:g} m): the force would be infinite")


def fused_rhs_applies(sc: Scenario) -> None:
    """`solver.rhs = "fused"` (the hand-written weight kernel of formlearn_sym.solver.fused) is a
    right-hand side of CVODES (`bdf`, `adams`, or `auto` where it picks `bdf`) compiled to C
    (`solver.compile = true`); it carries every option of the scenario."""
    so = sc.solver
    if so.rhs != "fused":
        return
    if so.method == "lowrank":
        raise ScenarioError("solver.rhs", '"fused" is a right-hand side for CVODES (solver.method '
                            '"bdf", "adams" or "auto"); "lowrank" runs its own loop: use '
                            'rhs = "graph"')
    if not so.compile:
        raise ScenarioError("solver.rhs", '"fused" is compiled C: it needs solver.compile = true')


RULES: tuple[Callable[[Scenario], None], ...] = (
    mass_matrices_are_spd,
    gain_matrices_are_spd,
    graph_has_spanning_tree,
    lattice_box_is_ordered,
    neuron_count_is_bounded,
    leader_period_is_finite,
    window_lies_inside_learning,
    chunk_covers_output_step,
    min_step_is_below_output_step,
    deltas_are_finite_at_start,
    lattice_contains_leader_orbit,
    smooth_saturation_has_limits,
    anti_windup_has_saturation,
    navigation_is_held,
    navigation_rate_fits_output_step,
    wave_filter_has_frequencies,
    comms_is_consistent,
    topology_is_jointly_connected,
    fused_rhs_applies,
    current_samples_are_bounded,
    wave_force_is_finite,
)


def check_rules(sc: Scenario) -> None:
    """Every rule of :data:`RULES` on a scenario whose fields passed the per-field checks."""
    with np.errstate(all="ignore"):  # absurd magnitudes are reported, not warned about
        for rule in RULES:
            rule(sc)
