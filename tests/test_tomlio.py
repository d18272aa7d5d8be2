"""formlearn_sym.scenario.tomlio: file checks, key checks and value readers, message by message."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap

import pytest

from timing import HANG_S

from formlearn_sym.errors import ScenarioError
from formlearn_sym.scenario.tomlio import (
    MAX_TOML_BYTES,
    check_keys,
    did_you_mean,
    join_path,
    load_toml_file,
    read_bool,
    read_integer,
    read_matrix,
    read_number,
    read_string,
    read_vector,
    toml_key,
    type_name,
)


def _raises(fn, *args, **kw) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        fn(*args, **kw)
    assert "\n" not in str(info.value)
    return info.value


# ----------------------------------------------------------------------------- names


@pytest.mark.parametrize("name,choices,hint", [
    ("Gama", ["beta1", "Gamma", "sigma"], "; did you mean 'Gamma'?"),
    ("scalde", ("scaled", "paper"), "; did you mean 'scaled'?"),
    ("zzz", ["Gamma"], ""),
    (7, ["7a"], "; did you mean '7a'?"),
])
def test_did_you_mean(name, choices, hint):
    assert did_you_mean(name, choices) == hint


def test_did_you_mean_does_not_depend_on_order():
    choices = ["X_uu", "X_u", "Y_vv", "N_rr"]
    assert did_you_mean("X_uuu", choices) == did_you_mean("X_uuu", choices[::-1]) == "; did you mean 'X_uu'?"


@pytest.mark.parametrize("value,name", [({}, "table"), ([], "array"), ((), "array"), ("", "string"),
                                        (True, "boolean"), (1, "integer"), (1.0, "float"),
                                        (None, "None"), (1j, "complex")])
def test_type_name(value, name):
    assert type_name(value) == name


def test_toml_key_and_join_path():
    assert toml_key("Gamma") == "Gamma"
    assert toml_key("a b") == '"a b"'
    assert toml_key("") == '""'
    assert join_path("", "gains") == "gains"
    assert join_path("gains", "K1") == "gains.K1"
    assert join_path("agents[0]", "x.y") == 'agents[0]."x.y"'


def test_check_keys():
    check_keys({"Gamma": 1}, ["Gamma", "sigma"], "gains")
    exc = _raises(check_keys, {"Gamma": 1, "Gama": 2}, ["Gamma", "sigma"], "gains")
    assert (exc.path, exc.rule) == ("gains.Gama", "unknown key; did you mean 'Gamma'?")
    exc = _raises(check_keys, {"gain": {}}, ["gains", "rbf"], "")
    assert str(exc) == "gain: unknown key; did you mean 'gains'?"
    exc = _raises(check_keys, {"qqq": 1}, ["Gamma"], "gains")
    assert str(exc) == "gains.qqq: unknown key"


# ----------------------------------------------------------------------------- values


@pytest.mark.parametrize("value,expect", [(1, 1.0), (2.5, 2.5), (-3, -3.0), (0, 0.0)])
def test_read_number_accepts(value, expect):
    x = read_number(value, "p")
    assert x == expect and type(x) is float


@pytest.mark.parametrize("value,kw,rule", [
    (True, {}, "must be a number, got boolean"),
    ("1", {}, "must be a number, got string"),
    (1 + 2j, {}, "must be a number, got complex"),
    (None, {}, "must be a number, got None"),
    (float("nan"), {}, "must be finite, got nan"),
    (float("-inf"), {}, "must be finite, got -inf"),
    (10**400, {}, "must be finite, got an integer too large for a float"),
    (0, {"positive": True}, "must be positive, got 0.0"),
    (-1e-300, {"nonneg": True}, "must be non-negative, got -1e-300"),
])
def test_read_number_refuses(value, kw, rule):
    exc = _raises(read_number, value, "gains.Gamma", **kw)
    assert (exc.path, exc.rule) == ("gains.Gamma", rule)


def test_read_integer():
    assert read_integer(8, "p") == 8
    assert read_integer(1, "p", minimum=1, maximum=1) == 1
    for value, rule in [(8.9, "must be an integer, got float"), (8.0, "must be an integer, got float"),
                        (True, "must be an integer, got boolean"), (8 + 0j, "must be an integer, got complex"),
                        ("8", "must be an integer, got string")]:
        assert _raises(read_integer, value, "rbf.nodes[0]").rule == rule
    assert _raises(read_integer, 0, "p", minimum=1).rule == "must be >= 1, got 0"
    assert _raises(read_integer, 2**31, "p", maximum=2**31 - 1).rule == "must be <= 2147483647, got 2147483648"


def test_read_bool_and_string():
    assert read_bool(False, "p") is False
    assert _raises(read_bool, 1, "solver.compile").rule == "must be true or false, got integer"
    assert read_string("bdf", "p", choices=("bdf", "adams")) == "bdf"
    assert _raises(read_string, 7, "name").rule == "must be a string, got integer"
    assert _raises(read_string, "rk4", "m", choices=("bdf", "adams")).rule == \
        "must be one of 'bdf', 'adams', got 'rk4'"


def test_read_vector_and_matrix():
    assert read_vector([1, 2.5, -3], "p", 3) == (1.0, 2.5, -3.0)
    assert _raises(read_vector, 1.0, "a.offset", 3).rule == "must be an array of 3 numbers, got float"
    assert _raises(read_vector, [1, 2], "a.offset", 3).rule == "must have length 3, got 2"
    exc = _raises(read_vector, [1, 2j, 3], "a.offset", 3)
    assert (exc.path, exc.rule) == ("a.offset[1]", "must be a number, got complex")
    assert read_matrix([[1, 0], [0, 1]], "K", 2) == ((1.0, 0.0), (0.0, 1.0))
    assert _raises(read_matrix, [[1, 0]], "K", 2).rule == "must be a 2x2 array of arrays"
    assert _raises(read_matrix, [1, 0], "K", 2).rule == "must be a 2x2 array of arrays"
    exc = _raises(read_matrix, [[1, 0], [0, float("inf")]], "K", 2)
    assert (exc.path, exc.rule) == ("K[1][1]", "must be finite, got inf")


# ----------------------------------------------------------------------------- files


def test_load_toml_file_reads(tmp_path):
    p = tmp_path / "s.toml"
    p.write_bytes(b'name = "x"\r\n[gains]\r\nGamma = 2.0\r\n')
    assert load_toml_file(p, "scenario file") == {"name": "x", "gains": {"Gamma": 2.0}}


def test_load_toml_file_missing_and_directory(tmp_path):
    exc = _raises(load_toml_file, tmp_path / "nope.toml", "scenario file")
    assert exc.path == "" and exc.rule == f"cannot read scenario file {str(tmp_path / 'nope.toml')!r}: " \
                                          "No such file or directory"
    exc = _raises(load_toml_file, tmp_path, "sweep spec")
    assert exc.rule == f"cannot read sweep spec {str(tmp_path)!r}: Is a directory"


def test_load_toml_file_refuses_dev_zero_at_once():
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    exc = _raises(load_toml_file, "/dev/zero", "scenario file")
    assert exc.rule == "cannot read scenario file '/dev/zero': not a regular file (a character device)"


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_load_toml_file_refuses_fifo_without_blocking(tmp_path):
    """In a child with a timeout: a loader that opened the FIFO would block forever."""
    fifo = tmp_path / "s.toml"
    os.mkfifo(fifo)
    code = textwrap.dedent(f"""
        from formlearn_sym.scenario.tomlio import load_toml_file
        from formlearn_sym.errors import ScenarioError
        try:
            load_toml_file({str(fifo)!r}, "scenario file")
        except ScenarioError as exc:
            print(exc)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_S,
                       cwd=os.getcwd())
    assert r.stdout.strip() == f"cannot read scenario file {str(fifo)!r}: not a regular file (a FIFO)"


def test_load_toml_file_refuses_socket(tmp_path):
    path = tmp_path / "s.sock"
    if len(str(path)) > 100:
        pytest.skip("socket path too long for AF_UNIX")
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(path))
        exc = _raises(load_toml_file, path, "scenario file")
    assert exc.rule.endswith("not a regular file (a socket)")


def test_load_toml_file_size_cap(tmp_path):
    p = tmp_path / "big.toml"
    p.write_bytes(b"# " + b"x" * MAX_TOML_BYTES + b"\n")
    exc = _raises(load_toml_file, p, "scenario file")
    assert exc.rule == (f"cannot read scenario file {str(p)!r}: {MAX_TOML_BYTES + 3} bytes is larger "
                        f"than the limit of {MAX_TOML_BYTES} bytes")
    p.write_bytes(b"a = 1\n")
    assert load_toml_file(p, max_bytes=6) == {"a": 1}
    assert _raises(load_toml_file, p, max_bytes=5).rule.endswith("6 bytes is larger than the limit of 5 bytes")


def test_load_toml_file_decode_errors(tmp_path):
    p = tmp_path / "s.toml"
    p.write_bytes(b"\xff\xfe name = 1\n")
    assert str(_raises(load_toml_file, p)) == f"{p}: not valid TOML: not UTF-8 text (byte 0)"
    p.write_text("name = \n")
    assert str(_raises(load_toml_file, p)) == f"{p}: not valid TOML: Invalid value (at line 1, column 8)"


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root reads any file")
def test_load_toml_file_unreadable(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("a = 1\n")
    p.chmod(0)
    try:
        assert _raises(load_toml_file, p, "scenario file").rule == \
            f"cannot read scenario file {str(p)!r}: Permission denied"
    finally:
        p.chmod(0o600)
