"""Post-flight estimates of the human wrench (issue 15): ``dob-id`` and ``zero-phase`` in ``compare``.

Reference figures are the comparison's own RMSE against the simulated flights' ``human_wrench_truth`` (the scorer;
the estimators never read it), measured on the sample flights (sample_logs/README.md for what each flight does).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from ident.compare import compare_flight
from ident.estimators.postflight import CUTOFF_HZ, noise_cutoff_hz
from palletrone_logs import load
from palletrone_logs.samples import sample_path
from replay.params import load_profile

PAPER = load_profile("paper")
FORCES = ("fx", "fy", "fz")


@pytest.fixture(scope="module")
def reports() -> dict[str, Any]:
    out = {}
    for name in ("exp3-cargo.mcap", "ident-excitation.mcap", "exp1-4dof.mcap", "wind-gust.mcap"):
        out[name] = compare_flight(load(sample_path(name)), PAPER, ("dob", "dob-id", "zero-phase"))
    return out


def _rmse(rep: Any, est: str) -> dict[str, float]:
    e = rep.report["estimators"][est]
    assert not e.get("error"), e
    return {**e["rmse_N"], "tz": e["rmse_Nm"]["tz"]}


# (flight, the least improvement of zero-phase over the on-board DOB per force channel): measured 93 / 95 / 94 %
# (exp3-cargo, cargo from the start) and 99 / 99 / 99 % (ident-excitation, cargo loaded at 6 s)
@pytest.mark.parametrize("name", ["exp3-cargo.mcap", "ident-excitation.mcap"])
def test_zero_phase_beats_the_dob_by_60_percent_with_cargo(reports: dict[str, Any], name: str) -> None:
    dob, zp = _rmse(reports[name], "dob"), _rmse(reports[name], "zero-phase")
    for c in FORCES:
        assert zp[c] <= 0.4 * dob[c], (c, zp[c], dob[c])


def test_dob_id_takes_the_cargo_out_of_the_push(reports: dict[str, Any]) -> None:
    # the causal DOB on the post-flight residual (identified mass, measured actuators, static offsets removed):
    # measured on exp3-cargo 0.376 / 0.226 / 0.211 N against the DOB's 0.979 / 0.587 / 0.559 (-62 / -61 / -62 %;
    # the same Q_t on the exact truth: 0.379 / 0.230 / 0.214, its own lag), on ident-excitation 0.008 / 0.008 / 1.26
    # against 1.46 / 0.73 / 4.49
    for name in ("exp3-cargo.mcap", "ident-excitation.mcap"):
        dob, di = _rmse(reports[name], "dob"), _rmse(reports[name], "dob-id")
        assert all(di[c] <= 0.4 * dob[c] for c in FORCES), (name, di, dob)
    lags = reports["exp3-cargo.mcap"].report["estimators"]["dob-id"]["lag_s"]
    assert all(0.04 < lags[c] < 0.08 for c in FORCES), lags  # causal: Q_t's lag stays (measured 61-63 ms)


@pytest.mark.parametrize("name", ["exp1-4dof.mcap", "wind-gust.mcap"])
def test_no_worse_without_cargo(reports: dict[str, Any], name: str) -> None:
    dob = _rmse(reports[name], "dob")
    # dob-id: measured 1.000 / 1.006 / 1.008 N on exp1-4dof (DOB 1.29 / 1.00 / 1.82: f_z from the force channel, not
    # Eq. 8's pitch torque, the actuators' wrench not the command); tz the replay's (equal). On wind-gust f_z has no
    # push: the force channel's noise floor, 0.007 against Eq. (8)'s 0.005 N
    di = _rmse(reports[name], "dob-id")
    assert all(di[c] <= dob[c] * 1.01 + 1e-3 for c in ("fx", "fy", "tz")), (di, dob)
    assert di["fz"] <= dob["fz"] + 0.01, (di, dob)
    # zero-phase: measured 0.025 / 0.019 / 0.021 N (exp1-4dof, DOB 1.29 / 1.00 / 1.82); on wind-gust the gust at the
    # CoM goes to the external wrench (ident.events' disturbance: 0.043 N on fx, the DOB 4.69), fz 0.006 against 0.005
    zp = _rmse(reports[name], "zero-phase")
    assert all(zp[c] <= dob[c] + 0.01 for c in (*FORCES, "tz")), (zp, dob)


def test_zero_phase_recovers_a_known_push_with_a_cargo_event(reports: dict[str, Any]) -> None:
    """ident-excitation: vertical pushes of 12 N, roll and yaw twists, 2.93 kg loaded at 6 s; the estimate against
    the truth outside the filter's flagged start-up: measured 0.009 / 0.009 / 0.052 N, 0.010 N·m."""
    res = reports["ident-excitation.mcap"]
    df = res.series
    keep = res.outputs["zero-phase"].extra["edge"] == 0
    assert keep.sum() < len(keep) and not keep[0] and not keep[-1]  # both ends flagged
    for c, bound in (("fx", 0.1), ("fy", 0.1), ("fz", 0.1), ("tz", 0.05)):
        err = df[f"zero-phase_{c}"].to_numpy()[keep] - df[f"truth_{c}"].to_numpy()[keep]
        assert float(np.sqrt(np.mean(err**2))) < bound, c


@pytest.mark.parametrize("name", ["exp3-cargo.mcap", "exp1-4dof.mcap"])
def test_zero_phase_has_no_lag(reports: dict[str, Any], name: str) -> None:
    # the DOB lags 57-150 ms; the forward-backward filter measured within 3 ms (the lag estimate's resolution)
    lags = reports[name].report["estimators"]["zero-phase"]["lag_s"]
    assert all(v is None or abs(v) <= 0.004 for v in lags.values()), lags
    assert all(v is None or v > 0.05 for v in reports[name].report["estimators"]["dob"]["lag_s"].values())


def test_the_cut_off_follows_the_flight_noise() -> None:
    rng = np.random.default_rng(3)
    fs, n = 1000.0, 20_000
    t = np.arange(n) / fs
    push = 10.0 * np.sin(2 * np.pi * 1.5 * t)[:, None]  # a 1.5 Hz push, 10 N
    fc = noise_cutoff_hz(push + rng.normal(0.0, 0.5, (n, 1)), fs)
    assert 1.5 <= fc <= CUTOFF_HZ[1]  # the push passes
    assert noise_cutoff_hz(rng.normal(0.0, 0.5, (n, 3)), fs) == CUTOFF_HZ[0]  # noise alone: the lowest cut-off
    # a noisier flight gets a lower cut-off for the same push (its spectrum meets the floor sooner)
    broad = np.cumsum(rng.normal(0.0, 1.0, (n, 1)), axis=0) * 0.02  # a push with power spread to higher frequencies
    assert noise_cutoff_hz(broad + rng.normal(0.0, 2.0, (n, 1)), fs) < noise_cutoff_hz(
        broad + rng.normal(0.0, 0.05, (n, 1)), fs)
