"""Where each quantity sits in the network's state vector x and its parameter vector p.

    x = [ vec Ŵ_1 … vec Ŵ_N | agent_1 … agent_N | extra_1 … extra_N | χ0 | hold ]
          N·N_n·3 weights      48 each            0 by default          6    0 by default

    agent_i = [ η_i (3), ν_i (3), χ̂_0^i (6), vec Â_0^i (36, column-major) ]

``extra_i`` holds the actuator states τ_act (3, with ``actuators.rate_max``) and the
anti-windup states ξ1, ξ2 (6, with ``actuators.anti_windup``) of agent i; ``hold`` the
propagating hold's estimates of the held messages (12 per sampled link, with
``comms.hold = "propagate"``). Both are empty unless those options are on, so the default
layout is the paper's.

The weights come **first** on purpose: CasADi's ``csparse`` factorizes in the given
order, and the Newton matrix of a BDF step is an arrowhead (weights couple only to
their own agent's ν). Weights first, the LU has 78 k nonzeros; weights last, 59 M.
The experience network (27) has no weight states; W̄ is the first block of its ``p``.

p is a sequence of named blocks (:class:`ParamLayout`): W̄ in experience mode, the scenario's
numbers (:data:`NUMBER_BLOCKS`), then the held inputs (:data:`HELD_BLOCKS`); which blocks a
scenario has, and their values, come from :mod:`formlearn_sym.network.params`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

__all__ = ["AGENT_FIELDS", "AGENT_BLOCK", "MODES", "StateLayout", "NUMBER_BLOCKS", "HELD_BLOCKS",
           "ParamLayout", "pack_weights", "unpack_weights"]

#: Per-agent physical/observer states, in order, with their sizes.
AGENT_FIELDS = (("eta", 3), ("nu", 3), ("chi_hat", 6), ("A_hat", 36))
AGENT_BLOCK = sum(n for _, n in AGENT_FIELDS)
#: Network modes: adaptive learning (16)(17), constant weights (27), or the true F (oracle).
MODES = ("learning", "experience", "oracle")

_COMPONENT_NAMES = {
    "eta": ("x", "y", "psi"),
    "nu": ("u", "v", "r"),
    "chi_hat": ("x0", "y0", "psi0", "u0", "v0", "r0"),
}


@dataclass(frozen=True)
class StateLayout:
    """Where each quantity sits in the network state vector.

    Attributes
    ----------
    n_agents : int
    n_neurons : int
    with_weights : bool
        True for the learning network (weights are states), False otherwise.
    extra_fields : tuple of (str, int)
        The extra lower-layer states per agent (``tau_act``, ``xi1``, ``xi2``), in order.
    n_hold : int
        States of the propagating hold after χ0 (12 per sampled link); default 0.
    """

    n_agents: int
    n_neurons: int
    with_weights: bool = True
    extra_fields: tuple = ()
    n_hold: int = 0

    # the sizes and slices are cached (the layout is frozen): the engine reads them at
    # every event of a run
    @cached_property
    def n_extra(self) -> int:
        """Extra lower-layer states per agent (``extra_fields``: τ_act, ξ1, ξ2; 0 by default)."""
        return sum(n for _, n in self.extra_fields)

    @cached_property
    def agents_stop(self) -> int:
        """End of the agents' 48-state blocks (the extra blocks, then χ0, follow)."""
        return self.n_weights + self.n_agents * AGENT_BLOCK

    def extra(self, i: int, name: str | None = None) -> slice:
        """The extra states of agent i (1-based), or only the field ``name`` of them."""
        s = self.agents_stop + (i - 1) * self.n_extra
        if name is None:
            return slice(s, s + self.n_extra)
        for fname, n in self.extra_fields:
            if fname == name:
                return slice(s, s + n)
            s += n
        raise KeyError(name)

    @cached_property
    def n_weights(self) -> int:
        """Weight states (0 without weights)."""
        return self.n_agents * self.n_neurons * 3 if self.with_weights else 0

    @cached_property
    def base_size(self) -> int:
        """States up to and including χ0 (the network without the hold states)."""
        return self.n_weights + self.n_agents * (AGENT_BLOCK + self.n_extra) + 6

    @cached_property
    def size(self) -> int:
        """Total number of states."""
        return self.base_size + self.n_hold

    @cached_property
    def hold(self) -> slice:
        """The propagating hold's states (12 per sampled link: held χ̂, then χ̂̇)."""
        return slice(self.base_size, self.size)

    def weights(self, i: int) -> slice:
        """vec Ŵ_i (column-major N_n×3) of agent i (1-based)."""
        if not self.with_weights:
            raise ValueError("this network has no weight states")
        n = self.n_neurons * 3
        return slice((i - 1) * n, i * n)

    def agent(self, i: int) -> slice:
        """The 48 agent states of agent i (1-based)."""
        s = self.n_weights + (i - 1) * AGENT_BLOCK
        return slice(s, s + AGENT_BLOCK)

    def field(self, i: int, name: str) -> slice:
        """``eta``, ``nu``, ``chi_hat`` or ``A_hat`` of agent i."""
        off = self.agent(i).start
        for fname, n in AGENT_FIELDS:
            if fname == name:
                return slice(off, off + n)
            off += n
        raise KeyError(name)

    @cached_property
    def leader(self) -> slice:
        """χ0."""
        return slice(self.base_size - 6, self.base_size)

    def describe(self, k: int) -> tuple[int | None, str]:
        """(agent id or None for the leader, readable state name) of state index k."""
        if k >= self.base_size:
            link, r = divmod(k - self.base_size, 12)
            return None, f"held message {link} " + (f"chi_hat[{r}]" if r < 6 else f"chi_hat_dot[{r - 6}]")
        if k >= self.leader.start:
            return None, f"leader chi0[{k - self.leader.start}]"
        if k >= self.agents_stop:
            i, r = divmod(k - self.agents_stop, self.n_extra)
            for fname, n in self.extra_fields:
                if r < n:
                    return i + 1, f"{fname}[{r}]"
                r -= n
        if k < self.n_weights:
            nn3 = self.n_neurons * 3
            i, r = divmod(k, nn3)
            col, j = divmod(r, self.n_neurons)
            return i + 1, f"W[{j},{col}] (neuron {j}, output {col + 1})"
        i, r = divmod(k - self.n_weights, AGENT_BLOCK)
        off = 0
        for fname, n in AGENT_FIELDS:
            if r < off + n:
                c = r - off
                comp = _COMPONENT_NAMES.get(fname)
                label = f"{fname}[{c}]" + (f" ({comp[c]})" if comp else "")
                return i + 1, label
            off += n
        raise IndexError(k)


#: Names of the number blocks, in p order.
NUMBER_BLOCKS = ("beta", "A0", "K1", "K2", "adapt", "offset", "M", "Minv", "hydro", "tau_max",
                 "rate", "current", "waves", "wave_filter")
#: Names of the held-input blocks, in p order.
HELD_BLOCKS = ("t0", "nav", "gm", "a", "held")


@dataclass(frozen=True)
class ParamLayout:
    """Named blocks of the parameter vector p, in order (which blocks a scenario has, and
    what each holds: :mod:`formlearn_sym.network.params`).

    Attributes
    ----------
    blocks : tuple of (str, int)
        Every block's name and length.
    """

    blocks: tuple[tuple[str, int], ...]

    @cached_property
    def size(self) -> int:
        """len(p)."""
        return sum(n for _, n in self.blocks)

    @cached_property
    def _slices(self) -> dict[str, slice]:
        out, off = {}, 0
        for bname, n in self.blocks:
            out.setdefault(bname, slice(off, off + n))
            off += n
        return out

    def has(self, name: str) -> bool:
        """True when p holds the block ``name``."""
        return name in self._slices

    def slice(self, name: str) -> slice:
        """Where the block ``name`` sits in p."""
        try:
            return self._slices[name]
        except KeyError:
            raise KeyError(name) from None

    @property
    def n_weights(self) -> int:
        """Length of the W̄ block (0 outside experience mode)."""
        return self.blocks[0][1] if self.blocks and self.blocks[0][0] == "W" else 0

    @property
    def rest(self) -> "ParamLayout":
        """The layout of p without W̄: what the block Functions receive (``pn``)."""
        return ParamLayout(tuple(b for b in self.blocks if b[0] != "W"))

    @property
    def held_names(self) -> tuple[str, ...]:
        """The held-input blocks this network has."""
        return tuple(b for b, _ in self.blocks if b in HELD_BLOCKS)

    def split(self, p) -> dict:
        """The blocks of ``p`` (MX, DM or NumPy) by name."""
        out, off = {}, 0
        for name, n in self.blocks:
            out[name] = p[off: off + n]
            off += n
        return out


def pack_weights(weights: np.ndarray) -> np.ndarray:
    """(N, N_n, 3) weights to the state/parameter layout (column-major per agent)."""
    w = np.asarray(weights, float)
    return np.concatenate([w[i].ravel(order="F") for i in range(w.shape[0])])


def unpack_weights(vec: np.ndarray, n_agents: int, n_neurons: int) -> np.ndarray:
    """Inverse of :func:`pack_weights`; works on (n,) or (n, samples) arrays."""
    v = np.asarray(vec)
    if v.ndim == 1:
        return v.reshape(n_agents, 3, n_neurons).transpose(0, 2, 1)
    return v.reshape(n_agents, 3, n_neurons, v.shape[1]).transpose(0, 2, 1, 3)


