"""A co-simulation master for the formlearn FMUs (fmpy), the check against the SIL.

:func:`cosimulate` runs the N agent FMUs and the N plant FMUs of ``DIR/fmu`` with the
virtual leader computed by the master (:class:`~formlearn_sym.deploy.reference.LeaderReference`)
in either mode of the agents:

``latched`` (parameter ``feedthrough = false``)
    At each communication point t_k the master sets every agent's inputs (its neighbours'
    ``msg`` outputs, which describe t_k, and the plant's η, ν), steps the agents, reads
    τ_k, sets it on the plants and steps the plants: controllers first.
``feedthrough`` (``feedthrough = true``)
    The master sets the agents' inputs, reads τ_k at once (it follows the inputs), sets it
    on the plants, then steps the plants and the agents (here the plants first).

Both reproduce :func:`~formlearn_sym.export.sil.run_sil`'s sample loop; the only
difference from the SIL is the plant's integrator (RK4 substeps in the plant FMU against
CVODES). :func:`replay` removes that too: the plant states come from a SIL run, so every
output of every agent FMU must equal the SIL's bit for bit.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..scenario import Scenario
from ..upper.observer import MESSAGE_SIZE
from .reference import LeaderReference, slot_matrix, slot_nodes

__all__ = ["FmuUnit", "CosimResult", "cosimulate", "replay", "MODES"]

#: The agents' modes: parameter ``feedthrough`` false / true.
MODES = ("latched", "feedthrough")


class FmuUnit:
    """One FMU instance through fmpy, its variables addressed by block name.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    name : str
        Instance name.
    resources : dict, optional
        Files to put in the extracted ``resources/`` before instantiation (``{"W0.bin":
        bytes}``: a different Ŵ at the start).
    """

    def __init__(self, path: str | Path, name: str, resources: dict[str, bytes] | None = None):
        from fmpy import extract, read_model_description

        self.path = Path(path)
        self.md = read_model_description(str(self.path))
        self.version = self.md.fmiVersion[0]
        self._dir = extract(str(self.path))
        for fname, data in (resources or {}).items():
            (Path(self._dir) / "resources" / fname).write_bytes(data)
        # block name -> value references (FMI 2.0: one per entry; FMI 3.0: the array's),
        # its type and its number of entries
        self._vrs: dict[str, list[int]] = {}
        self._types: dict[str, str] = {}
        self._sizes: dict[str, int] = {}
        for v in self.md.modelVariables:
            if v.causality == "independent":
                continue
            base = v.name.split("[", 1)[0]
            self._types[base] = v.type
            if self.version == "2":
                self._vrs.setdefault(base, []).append(v.valueReference)
                self._sizes[base] = len(self._vrs[base])
            else:
                self._vrs[base] = [v.valueReference]
                self._sizes[base] = int(np.prod([int(d.start) for d in v.dimensions])) if v.dimensions else 1
        if self.version == "2":
            from fmpy.fmi2 import FMU2Slave as Slave
        else:
            from fmpy.fmi3 import FMU3Slave as Slave
        self.fmu = Slave(guid=self.md.guid if self.version == "2" else self.md.instantiationToken,
                         unzipDirectory=self._dir,
                         modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate()

    def set(self, name: str, values) -> None:
        """Set a block (column-major values, or a scalar)."""
        vals = np.atleast_1d(np.asarray(values)).ravel(order="F")
        # fmpy's methods are named after the FMI types: setReal, setFloat64, setBoolean, ...
        getattr(self.fmu, "set" + self._types[name])(self._vrs[name], [v.item() for v in vals])

    def get(self, name: str) -> np.ndarray:
        """A block's values (column-major, as a float array)."""
        getter = getattr(self.fmu, "get" + self._types[name])
        if self.version == "2":
            return np.asarray(getter(self._vrs[name]), float)
        return np.asarray(getter(self._vrs[name], nValues=self._sizes[name]), float)

    def setup(self) -> None:
        """Into initialization mode at t = 0."""
        if self.version == "2":
            self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()

    def close(self) -> None:
        """Terminate, free, remove the extracted files."""
        try:
            self.fmu.terminate()
        except Exception:  # already in the error state: free it all the same
            pass
        self.fmu.freeInstance()
        shutil.rmtree(self._dir, ignore_errors=True)


@dataclass
class CosimResult:
    """Samples at t_k = k h, laid out as :class:`~formlearn_sym.export.sil.SilResult`.

    Attributes
    ----------
    time : (n,) array
    eta, nu, tau, z1 : (n, N, 3) arrays
    messages : (n, N, 48) array
        Each agent's ``msg`` output after its step at t_k (its broadcast for t_k+1).
    h : float
    mode : str
    info : dict
        ``agent_step_us``: wall time of one agent step through fmpy (inputs set, doStep,
        outputs read), µs: the median over the sample instants of the N agents' time / N.
    """

    time: np.ndarray
    eta: np.ndarray
    nu: np.ndarray
    tau: np.ndarray
    z1: np.ndarray
    messages: np.ndarray
    h: float
    mode: str
    info: dict = field(default_factory=dict)


def _fmu_path(folder: Path, kind: str, agent_id: int) -> Path:
    p = Path(folder) / f"{kind}_{agent_id}.fmu"
    if not p.is_file():
        raise FileNotFoundError(f"{p} is missing (formlearn codegen ... --fmu builds it)")
    return p


def _agents(folder, scenario, mode, firmware, initial):
    """Instantiated agent units in initialization mode, parameters set."""
    units = []
    for a in scenario.agents:
        st = (initial or {}).get(a.id, {})
        res = {"W0.bin": np.asarray(st["W"], "<f8").ravel(order="F").tobytes()} if "W" in st else None
        u = FmuUnit(_fmu_path(folder, "agent", a.id), f"agent_{a.id}", res)
        u.set("feedthrough", mode == "feedthrough")
        if firmware == "experience":
            u.set("experience", True)
        for key, par in (("chi_hat", "chi_hat0"), ("A_hat", "A_hat0")):
            if key in st:
                u.set(par, np.asarray(st[key], float))
        u.setup()
        units.append(u)
    return units


def _boot(agents, nodes, leader) -> None:
    """One exchange in initialization mode: the boot messages of every agent exact."""
    msgs = {0: leader.message()}
    msgs.update({u_id: u.get("msg") for u_id, u in agents.items()})
    for aid, u in agents.items():
        u.set("nbr_msgs", slot_matrix(nodes[aid], msgs))
    for u in agents.values():
        u.fmu.exitInitializationMode()


def _run_loop(scenario, agents, nodes, h, steps, mode, measure, advance_plants):
    """The master's loop over the sample instants; ``measure(k) -> {id: (eta, nu)}``."""
    N = scenario.n_agents
    out = {k: np.zeros((steps + 1, N, 3)) for k in ("eta", "nu", "tau", "z1")}
    msgs_out = np.zeros((steps + 1, N, MESSAGE_SIZE))
    leader = LeaderReference(scenario, h)
    ids = [a.id for a in scenario.agents]
    spent = np.zeros(steps + 1)
    for k in range(steps + 1):
        meas = measure(k)
        bus = {0: leader.message(), **{aid: agents[aid].get("msg") for aid in ids}}
        t0 = time.perf_counter()
        for n, aid in enumerate(ids):
            u = agents[aid]
            u.set("nbr_msgs", slot_matrix(nodes[aid], bus))
            u.set("eta", meas[aid][0])
            u.set("nu", meas[aid][1])
            out["eta"][k, n], out["nu"][k, n] = meas[aid]
            if mode == "latched":
                u.fmu.doStep(k * h, h)
            out["tau"][k, n], out["z1"][k, n] = u.get("tau"), u.get("z1")
        if mode == "feedthrough" and k < steps:
            tp = time.perf_counter()
            advance_plants(k, out["tau"][k])  # the plants first: tau_k is already known
            t0 += time.perf_counter() - tp
        for n, aid in enumerate(ids):
            if mode == "feedthrough":
                agents[aid].fmu.doStep(k * h, h)
            msgs_out[k, n] = agents[aid].get("msg")
        spent[k] = time.perf_counter() - t0
        if k == steps:
            break
        if mode == "latched":
            advance_plants(k, out["tau"][k])
        leader.advance()
    t = h * np.arange(steps + 1)
    # the median over the sample instants: robust to a busy machine's occasional stalls
    return out, msgs_out, t, 1e6 * float(np.median(spent)) / N


def cosimulate(folder: str | Path, scenario: Scenario, h: float, duration: float,
               mode: str = "latched", firmware: str = "learning",
               initial: dict[int, dict] | None = None) -> CosimResult:
    """The 2N FMUs of ``folder`` in closed loop, the leader from the master.

    Parameters
    ----------
    folder : str or Path
        ``DIR/fmu`` (FMI 2.0) or ``DIR/fmu/fmi3``.
    scenario : Scenario
        The generation's scenario (calm sea, no navigation noise).
    h, duration : float
        Sample period (must equal the agents' parameter ``h``) and length; ``round(duration /
        h)`` steps, as :func:`~formlearn_sym.export.sil.run_sil`.
    mode : {"latched", "feedthrough"}
    firmware : {"learning", "experience"}
    initial : dict, optional
        As for :func:`~formlearn_sym.export.sil.run_sil` (``eta``, ``nu``, ``chi_hat``,
        ``A_hat``, ``W``): parameters of the units, ``W`` written as their resource.

    Returns
    -------
    CosimResult
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if scenario.navigation.enabled:
        raise ValueError("the co-simulation master adds no navigation noise; use a scenario without it")
    folder = Path(folder)
    nodes = {a.id: slot_nodes(scenario, a.id) for a in scenario.agents}
    steps = int(round(duration / h))
    units = []
    try:
        agents = dict(zip([a.id for a in scenario.agents], _agents(folder, scenario, mode, firmware, initial)))
        units += list(agents.values())
        plants = {}
        for a in scenario.agents:
            st = (initial or {}).get(a.id, {})
            p = FmuUnit(_fmu_path(folder, "plant", a.id), f"plant_{a.id}")
            units.append(p)
            for key, par in (("eta", "eta0"), ("nu", "nu0")):
                if key in st:
                    p.set(par, np.asarray(st[key], float))
            p.setup()
            p.fmu.exitInitializationMode()
            plants[a.id] = p
        _boot(agents, nodes, LeaderReference(scenario, h))

        def measure(k):
            return {aid: (p.get("eta"), p.get("nu")) for aid, p in plants.items()}

        def advance(k, tau):
            for n, (aid, p) in enumerate(plants.items()):
                p.set("tau", tau[n])
                p.fmu.doStep(k * h, h)

        out, msgs, t, us = _run_loop(scenario, agents, nodes, h, steps, mode, measure, advance)
    finally:
        for u in units:
            u.close()
    return CosimResult(t, out["eta"], out["nu"], out["tau"], out["z1"], msgs, h, mode,
                       {"agent_step_us": us})


def replay(folder: str | Path, scenario: Scenario, sil, mode: str = "latched",
           firmware: str = "learning", initial: dict[int, dict] | None = None) -> CosimResult:
    """The N agent FMUs driven by a SIL run's plant states: the FMUs' own messages, the
    SIL's η(t_k), ν(t_k). Every output must equal ``sil``'s bit for bit.

    Parameters
    ----------
    sil : SilResult
        A :func:`~formlearn_sym.export.sil.run_sil` result with the same ``h``, ``initial``
        and firmware mode.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    nodes = {a.id: slot_nodes(scenario, a.id) for a in scenario.agents}
    steps = len(sil.time) - 1
    ids = [a.id for a in scenario.agents]
    agents = {}
    try:
        agents.update(zip(ids, _agents(folder, scenario, mode, firmware, initial)))
        _boot(agents, nodes, LeaderReference(scenario, sil.h))

        def measure(k):
            return {aid: (sil.eta[k, n], sil.nu[k, n]) for n, aid in enumerate(ids)}

        out, msgs, t, us = _run_loop(scenario, agents, nodes, sil.h, steps, mode, measure,
                                     lambda k, tau: None)
    finally:
        for u in agents.values():
            u.close()
    return CosimResult(t, out["eta"], out["nu"], out["tau"], out["z1"], msgs, sil.h, mode,
                       {"agent_step_us": us})
