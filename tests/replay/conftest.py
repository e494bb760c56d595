"""Fixtures for the replay tests.

The repository root is put on ``sys.path`` when the package is not installed (e.g. ``.venv/bin/pytest`` run from a
clone without ``pip install -e .``), so ``import replay`` resolves to this checkout.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

if importlib.util.find_spec("replay") is None:  # pragma: no cover - depends on how pytest is started
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from replay.params import Params, load_profile


@pytest.fixture(scope="session")
def paper() -> Params:
    return load_profile("paper")


@pytest.fixture(scope="session")
def lab() -> Params:
    return load_profile("lab-2024-01")
