"""Weights for another agent count are refused by name (issue 27, item 4): a W̄ larger than the
scenario allows was refused by its size in bytes; its header says what it is."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from formlearn_sym.errors import KnowledgeError
from formlearn_sym.learning.knowledge import Knowledge


def _save(path, sc, n_agents):
    W = np.zeros((n_agents, sc.lattice.size, 3))
    Knowledge(W, sc.lattice, (0.0, 1.0), "x", "", "").save(path)


@pytest.mark.parametrize("stored, wanted", [(5, 2), (5, 1), (4, 5), (7, 5)])
def test_another_agent_count_is_named(tmp_path, scaled, stored, wanted):
    # (5, 2): the 61,568-byte W_bar that was refused for being more than 53,248 bytes
    sc = dataclasses.replace(scaled, agents=scaled.agents[:wanted],
                             edges=tuple(e for e in scaled.edges if max(e[:2]) <= wanted))
    path = tmp_path / "w.npz"
    _save(path, scaled if stored <= scaled.n_agents else dataclasses.replace(
        scaled, agents=scaled.agents * 2), stored)
    with pytest.raises(KnowledgeError, match=rf"has weights for {stored} agents, the scenario "
                                             rf"has {wanted}$"):
        Knowledge.load(path, sc)


def test_a_large_member_that_is_no_weights_array_keeps_its_size_message(tmp_path, scaled):
    # a 1-d W_bar beyond the cap says nothing about agents: the size is what is wrong
    path = tmp_path / "w.npz"
    np.savez(path, W_bar=np.zeros(20_000))
    sc = dataclasses.replace(scaled, agents=scaled.agents[:1], edges=((0, 1, 1.0),))
    with pytest.raises(KnowledgeError, match=r"member W_bar is \d+ bytes uncompressed, more than"):
        Knowledge.load(path, sc)
