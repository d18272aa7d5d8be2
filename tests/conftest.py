"""Shared fixtures: presets are loaded once per session (scenarios are frozen)."""

import os
import warnings

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
warnings.filterwarnings("ignore", category=FutureWarning, module="casadi")

from formlearn_sym.scenario import load_preset  # noqa: E402


@pytest.fixture(scope="session")
def scaled():
    return load_preset("scaled")


@pytest.fixture(scope="session")
def paper():
    return load_preset("paper")
