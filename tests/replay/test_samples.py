"""The bundled sample flights: every scenario, small, and replayable to their own on-board numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from palletrone_logs import load
from palletrone_logs.samples import default_flight, sample_dir
from replay.estimate import estimate
from replay.params import Params
from replay.scenarios import SCENARIOS
from tests.reference import REPLAY_MATCH

SIM_FILES = sorted(p for p in sample_dir().iterdir() if p.suffix in (".mcap", ".bag", ".db3") and "lab-" not in p.name)


def test_every_scenario_has_a_small_sample() -> None:
    names = {p.name for p in SIM_FILES}
    assert {f"{s}.mcap" for s in SCENARIOS} <= names
    assert any(n.endswith(".bag") for n in names) and any(n.endswith(".db3") for n in names)
    total = sum(p.stat().st_size for p in sample_dir().iterdir() if p.is_file())
    assert total <= 15_000_000  # issue 3: all together ≤ 15 MB
    assert default_flight().name == "exp3-cargo.mcap"


@pytest.mark.parametrize("path", SIM_FILES, ids=lambda p: p.name)
def test_sample_replays_to_its_onboard_estimates(path: Path, paper: Params) -> None:
    log = load(path)
    res = estimate(log, paper)
    assert res.max_rel_deviation is not None and res.max_rel_deviation <= REPLAY_MATCH
    masses = np.unique(np.round(log["mass_truth"]["mass"], 6))
    expected = {7.635, 10.565} if path.name.startswith("ident") else ({10.565} if "exp3" in path.name else {7.635})
    assert set(masses.tolist()) == expected  # sample_logs/README.md: the true masses


def test_estimate_in_pieces_equals_one_piece(paper: Params, monkeypatch: pytest.MonkeyPatch) -> None:
    """``estimate`` runs the blocks over the flight in pieces of BLOCK_ROWS samples with their states carried: the
    same table as one piece over the whole flight (to rounding), whatever the piece size."""
    import replay.estimate as est_mod
    import replay.onboard as replay_mod  # where the replay runs (and reads BLOCK_ROWS)

    log = load(default_flight())
    monkeypatch.setattr(replay_mod, "BLOCK_ROWS", 10**9)
    whole = est_mod.estimate(log, paper).table
    monkeypatch.setattr(replay_mod, "BLOCK_ROWS", 997)  # does not divide the flight
    pieces = est_mod.estimate(log, paper)
    np.testing.assert_array_equal(pieces.table["t_ns"], whole["t_ns"])
    scale = np.max(np.abs(whole.to_numpy(dtype=float)[:, 1:]), axis=0)
    np.testing.assert_array_less(np.max(np.abs((pieces.table - whole).to_numpy(dtype=float)[:, 1:]), axis=0),
                                 1e-9 * np.maximum(scale, 1.0))
    assert pieces.max_rel_deviation is not None and pieces.max_rel_deviation <= REPLAY_MATCH
