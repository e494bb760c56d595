"""The five real lab bags (../shared/data/lab_bags): counts and layouts from their README."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from palletrone_logs import load
from palletrone_logs.quality import quality_report

# (file, columns, messages) from ../shared/data/lab_bags/README.md
BAGS = [
    ("_2023-09-07-17-29-41.bag", 64, 6415),
    ("_2023-10-11-14-35-54.bag", 93, 3079),
    ("_2023-10-09-15-47-39.bag", 93, 793),
    ("_2023-10-17-16-54-45.bag", 93, 213),
]


@pytest.mark.parametrize(("name", "cols", "count"), BAGS)
def test_lab_bag(lab_bags: Path, name: str, cols: int, count: int) -> None:
    log = load(lab_bags / name)
    assert log.metadata.profile == f"lab-{cols}"
    assert len(log["actuators"]) == count
    assert ("onboard_estimate" in log) == (cols == 93)
    rep = quality_report(log)
    assert rep.streams["actuators"].rate_hz == pytest.approx(200.0, rel=0.01)  # the logger's own time step
    assert log["pose"].provenance.time_source == "column"


def test_motor_run_up_values(lab_bags: Path) -> None:
    # README: thrust columns 34–37 up to ~15 N each (sum ~39 N), battery ~22.7 V, ~6 % NaN in columns 2, 5, 49, 50
    log = load(lab_bags / "_2023-10-11-14-35-54.bag")
    thrust = log["actuators"].columns("thrust_1", "thrust_2", "thrust_3", "thrust_4")
    assert 12 < thrust.max() < 18 and 35 < thrust.sum(axis=1).max() < 43
    assert np.nanmedian(log["battery"]["voltage"]) == pytest.approx(22.7, abs=0.5)
    assert 0.03 < np.isnan(log["velocity"]["vx"]).mean() < 0.09
    assert np.isnan(log["reference"]["yaw"]).mean() > 0.03  # column 5 carries the NaNs
