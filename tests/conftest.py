"""Shared fixtures and the test run's environment.

The run never touches the user's library cache: before collection, ``FORMLEARN_CACHE``
is set to a temporary folder of this run (removed at its end), so every library the
tests build, in this process or in a subprocess (which inherits the environment), lands
there. ``FORMLEARN_TEST_CACHE=<folder>`` keeps the libraries in that folder instead, for
a developer who re-runs the tests often and wants the second run warm; the user's own
``FORMLEARN_CACHE`` is ignored either way.

Presets are loaded once per session (scenarios are frozen).
"""

import os
import shutil
import tempfile
import warnings

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
warnings.filterwarnings("ignore", category=FutureWarning, module="casadi")

from formlearn_sym.scenario import load_preset  # noqa: E402

#: set by the process that chose the run's cache; pytest-xdist workers inherit it and keep
#: the controller's folder, so the workers share one cache
_OWNER = "FORMLEARN_TEST_CACHE_OWNER"
_made: list[str] = []


def pytest_configure(config):
    if os.environ.get(_OWNER):
        return
    chosen = os.environ.get("FORMLEARN_TEST_CACHE")
    if chosen:
        os.makedirs(chosen, exist_ok=True)
    else:
        chosen = tempfile.mkdtemp(prefix="formlearn-test-cache-")
        _made.append(chosen)
    os.environ["FORMLEARN_CACHE"] = chosen
    os.environ[_OWNER] = str(os.getpid())


def pytest_unconfigure(config):
    for folder in _made:
        shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(scope="session")
def test_cache() -> str:
    """The library cache of this test run (``FORMLEARN_CACHE`` as set before collection)."""
    return os.environ["FORMLEARN_CACHE"]


@pytest.fixture(scope="session")
def scaled():
    return load_preset("scaled")


@pytest.fixture(scope="session")
def paper():
    return load_preset("paper")
