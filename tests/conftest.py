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


def pushes_around_cargo(rate_hz: int, load_at: float, again_after: float, duration: float, seed: int, name: str,
                        engine: str = "auto") -> FlightLog:
    """A seeded closed-loop flight at a ``rate_hz`` loop, every stream at it: pushes at the handle (x 10 N, y -8 N,
    z 12 N, yaw 3 N·m) from 0.6 s and again ``again_after`` s after 2.93 kg of cargo (``replay.scenarios.CARGO_MASS``)
    is placed off-centre (0.1, 0.05, -0.25) m body FRD at ``load_at`` s."""
    from replay.params import apply_overrides, load_profile
    from replay.plant import Cargo
    from replay.scenarios import CARGO_MASS, Push, pushes_profile
    from replay.sim import simulate
    from replay.simlog import to_flight_log

    params = apply_overrides(load_profile("paper"), [f"loop.rate_hz={rate_hz}"])
    p = []
    for s in (0.6, load_at + again_after):
        p += [Push(0, 10.0, s, s + 0.9, 0.25), Push(1, -8.0, s + 0.4, s + 1.3, 0.25),
              Push(2, 12.0, s + 1.2, s + 1.9, 0.2), Push(5, 3.0, s + 1.7, s + 2.4, 0.2)]
    t = np.arange(round(duration * params.loop.rate_hz)) * params.loop.dt
    res = simulate(params, duration, human=pushes_profile(p)(t),
                   cargo_events=((load_at, Cargo(CARGO_MASS, (0.1, 0.05, -0.25))),), seed=seed, engine=engine)
    return to_flight_log(res, params, name=name)
