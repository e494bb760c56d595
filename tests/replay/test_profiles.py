"""The shipped parameter profiles are package data (the layering test is tests/test_layers.py)."""

from __future__ import annotations

from pathlib import Path

import replay


def test_profiles_ship_inside_the_package() -> None:
    root = Path(replay.__file__).parent / "profiles"
    assert {"paper.toml", "lab-2024-01.toml"} <= {p.name for p in root.iterdir()}
