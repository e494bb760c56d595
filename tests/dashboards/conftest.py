"""Fixtures for the review tests: a short simulated flight written by the project's MCAP writer, its review read back
with ``rerun.chunk.RrdReader``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun.chunk as rc

from palletrone_logs import FlightLog, load
from palletrone_logs.writers import write
from replay.params import load_profile
from replay.scenarios import get_scenario
from replay.simlog import run_scenario, to_flight_log

SECONDS = 3.0  # short: the first 3 s of exp3-cargo (a push forward with 2.93 kg cargo on board)


@dataclass
class Entity:
    """What an entity holds in a recording: its time-series samples (sorted by flight_time) and static components."""

    flight_time_ns: list[int] = field(default_factory=list)
    log_time_ns: list[int] = field(default_factory=list)
    components: dict[str, list[Any]] = field(default_factory=dict)
    static: dict[str, Any] = field(default_factory=dict)

    def column(self, name: str) -> list[Any]:
        return self.components.get(name, [])

    def scalars(self) -> np.ndarray:
        """(N, k) float64 of the Scalars component, in flight_time order."""
        rows = self.column("Scalars:scalars")
        order = np.argsort(np.asarray(self.flight_time_ns), kind="stable")
        return np.asarray([rows[i] for i in order], dtype=float)

    @property
    def times(self) -> np.ndarray:
        return np.sort(np.asarray(self.flight_time_ns, dtype=np.int64))

    @property
    def log_times(self) -> np.ndarray:
        return np.sort(np.asarray(self.log_time_ns, dtype=np.int64))


def read_rrd(path: Path, store: Any = None) -> dict[str, Entity]:
    """Every entity of the (first) recording of ``path``."""
    out: dict[str, Entity] = {}
    for ch in rc.RrdReader(path).stream(store=store):
        e = out.setdefault(ch.entity_path, Entity())
        rb = ch.to_record_batch()
        names = [n for n in rb.schema.names if n not in ("rerun.controls.RowId", "flight_time", "log_time")]
        if ch.is_static:
            for n in names:
                e.static[n] = rb.column(n).to_pylist()[-1]
            continue
        if "flight_time" in rb.schema.names:
            e.flight_time_ns += rb.column("flight_time").cast("int64").to_pylist()
            e.log_time_ns += rb.column("log_time").cast("int64").to_pylist()
        for n in names:
            e.components.setdefault(n, []).extend(rb.column(n).to_pylist())
    return out


@pytest.fixture(scope="session")
def sim_flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, FlightLog]:
    """exp3-cargo, 3 s, simulated (paper profile, seed 0), streams other than imu/wrench_cmd at 200 Hz, written as
    MCAP by palletrone_logs.writers.write and loaded back."""
    params = load_profile("paper")
    res = run_scenario(get_scenario("exp3-cargo"), params, seed=0, duration=SECONDS)
    log = to_flight_log(res, params, name="exp3-cargo-3s", aux_rate_hz=200.0)
    path = write(log, tmp_path_factory.mktemp("flight") / "exp3-cargo-3s.mcap")
    return path, load(path)


@pytest.fixture(scope="session")
def reviewed(sim_flight: tuple[Path, FlightLog], tmp_path_factory: pytest.TempPathFactory
             ) -> tuple[Path, FlightLog, dict[str, Entity], str]:
    """``palletrone-review`` run on the simulated flight: (rrd, log, entities, stdout)."""
    import contextlib
    import io

    from dashboards.cli import main

    path, log = sim_flight
    out = tmp_path_factory.mktemp("review") / "review.rrd"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc_ = main([str(path), "-o", str(out), "--no-progress"])
    assert rc_ == 0, buf.getvalue()
    return out, log, read_rrd(out), buf.getvalue()
