"""Knowledge-file provenance cannot be stripped (issue 24, item 4).

A format-2 file whose ``plant_hash`` was blanked was read as format 1 (a warning) and
``formlearn codegen --scenario other.toml --weights blank.npz`` exited 0 with another
plant's weights; ``format = 99`` was read without a word. Both are refused now, naming the
format and the plant hash.
"""

from __future__ import annotations

import io
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from timing import HANG_S

from formlearn_sym.errors import ExitCode, KnowledgeError
from formlearn_sym.learning.phases import Knowledge, plant_hash

REPO = Path(__file__).resolve().parents[1]


def _npy(a: np.ndarray) -> bytes:
    b = io.BytesIO()
    np.lib.format.write_array(b, a, allow_pickle=False)
    return b.getvalue()


def write_altered(path: Path, sc, **members) -> Path:
    """A knowledge file of ``sc``'s plants (format 2) with ``members`` replaced (None removes)."""
    Knowledge(np.zeros((sc.n_agents, sc.lattice.size, 3)), sc.lattice, (0.0, 1.0), sc.name,
              sc.structure_hash(), plant_hash(sc), "test").save(path)
    with zipfile.ZipFile(path) as z:
        data = {i.filename: z.read(i) for i in z.infolist()}
    for key, value in members.items():
        if value is None:
            data.pop(f"{key}.npy", None)
        else:
            data[f"{key}.npy"] = _npy(np.asarray(value))
    with zipfile.ZipFile(path, "w") as z:
        for name, blob in sorted(data.items()):
            z.writestr(name, blob)
    return path


@pytest.mark.parametrize("members, fragment", [
    ({"plant_hash": ""}, "knowledge format 2 needs its plant_hash"),
    ({"plant_hash": None}, "knowledge format 2 needs its plant_hash"),
    ({"plant_hash": "   "}, "knowledge format 2 needs its plant_hash"),
    ({"plant_hash": "not-a-hash-at-all"}, "knowledge format 2 needs its plant_hash"),
    ({"format": 99}, "knowledge format 99 is not one this version reads (1, 2)"),
    ({"format": 0}, "knowledge format 0 is not one this version reads"),
    ({"format": -2}, "knowledge format -2 is not one this version reads"),
    ({"format": 2.0}, "format must be an integer"),
    ({"format": "2"}, "format must be an integer"),
    ({"format": [2, 2]}, "format must be an integer"),
])
def test_unknown_formats_and_stripped_provenance_are_refused(tmp_path, scaled, members, fragment):
    path = write_altered(tmp_path / "w.npz", scaled, **members)
    with pytest.raises(KnowledgeError, match=re.escape(fragment)):
        Knowledge.load(path, scaled)
    with pytest.raises(KnowledgeError, match=re.escape(fragment)):
        Knowledge.load(path)  # without a scenario too: the file itself is malformed


def test_the_formats_read_are_1_and_2(tmp_path, scaled):
    from formlearn_sym.learning.knowledge import KNOWLEDGE_FORMATS

    assert KNOWLEDGE_FORMATS == (1, 2)
    k = Knowledge.load(write_altered(tmp_path / "w.npz", scaled), scaled)
    assert k.plant_hash == plant_hash(scaled)
    # a format-1 file (no plant hash, like the committed generated/weights.npz) is still read
    old = write_altered(tmp_path / "old.npz", scaled, format=1, plant_hash=None, source=None)
    assert Knowledge.load(old, scaled).plant_hash == ""
    # knowledge without provenance is written as format 1: it never claims to be checkable
    Knowledge(np.zeros((5, 512, 3)), scaled.lattice, (0.0, 1.0)).save(tmp_path / "bare.npz")
    with np.load(tmp_path / "bare.npz") as z:
        assert int(z["format"]) == 1


def test_codegen_with_a_blanked_plant_hash_exits_2_naming_both(tmp_path, scaled):
    # weights learned on the scaled plants, offered to a heavier vehicle (vehicle.m = 30)
    blank = write_altered(tmp_path / "blank.npz", scaled, plant_hash="")
    (tmp_path / "other.toml").write_text('preset = "scaled"\n[vehicle]\nm = 30.0\nI_z = 1.76\n'
                                         'x_g = 0.05\n')
    r = subprocess.run([sys.executable, "-m", "formlearn_sym.cli", "codegen", "--scenario",
                        str(tmp_path / "other.toml"), "--weights", str(blank), "--out",
                        str(tmp_path / "gen")], cwd=REPO, capture_output=True, text=True,
                       timeout=HANG_S)
    assert r.returncode == ExitCode.BAD_INPUT, r.stderr
    assert "format 2" in r.stderr and "plant_hash" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "gen").exists()
