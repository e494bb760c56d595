"""Shared fixtures: a seeded synthetic flight with every canonical stream, and the lab bags in ../shared."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from palletrone_logs import FlightLog, LogMetadata, Provenance, Stream
from palletrone_logs.schema import STREAMS

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
LAB_BAGS = SHARED / "data" / "lab_bags"


def synthetic_flight(seconds: float = 2.0, rate: int = 1000, seed: int = 7, t0_ns: int = 1_700_000_000 * 10**9,
                     streams: list[str] | None = None) -> FlightLog:
    """Every canonical stream (all channel groups), pose at rate/5; hovering vehicle with noise, NED/FRD."""
    rng = np.random.default_rng(seed)
    out = []
    for name, spec in STREAMS.items():
        if streams is not None and name not in streams:
            continue
        r = rate // 5 if name == "pose" else rate
        n = int(seconds * r)
        t = t0_ns + np.arange(n, dtype=np.int64) * (1_000_000_000 // r)
        data = rng.normal(size=(n, len(spec.channels)))
        if name == "imu":
            data[:, 2] += -9.81
            data[:, 3:] *= 0.01
        if name == "pose":
            q = rng.normal(size=(n, 4))
            data[:, 3:] = q / np.linalg.norm(q, axis=1, keepdims=True)
        out.append(Stream(name, t, data, spec.channels, Provenance(f"/synthetic/{name}")))
    return FlightLog(out, LogMetadata("synthetic", "memory", "test"))


@pytest.fixture
def flight() -> FlightLog:
    return synthetic_flight()


@pytest.fixture
def lab_bags() -> Path:
    if not LAB_BAGS.is_dir():
        pytest.fail(f"the lab bags are expected at {LAB_BAGS} (../shared beside the repository)")
    return LAB_BAGS
