"""Rendered admittance: the mass and damping the operator felt (Eq. 5 fitted to force → motion), beside the design."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from ident.admittance import rendered_admittance
from palletrone_logs import FlightLog, LogMetadata, Provenance, Stream, load
from palletrone_logs.samples import sample_path
from palletrone_logs.schema import STREAMS
from replay.params import apply_overrides, load_profile
from replay.sim import simulate
from replay.simlog import to_flight_log

PAPER = load_profile("paper")
T0 = 1_700_000_000 * 10**9


def _stream(name: str, t: np.ndarray, data: np.ndarray) -> Stream:
    return Stream(name, t, data, STREAMS[name].channels, Provenance(f"/test/{name}"))


def _mass_damper_log(M: float, D: float, seed: int) -> FlightLog:
    """30 s in which the body moves *exactly* as 1/(M s² + D s) (Eq. 5) of a seeded random push f along x, yaw 0,
    written as a real vehicle logs it (no truth): the IMU's specific force (level: its x part is the acceleration,
    z is -g), the actuators' command that, with the person's push, gives that motion (``F_p = m a - f``, Eq. 1-2,
    m = the paper's 7.635 kg hovering on ``F_p,z = -m g``), and the pose at 200 Hz with 1 mm of noise: the fit must
    give back M and D from the flight's own signals."""
    rng = np.random.default_rng(seed)
    fs, n = 1000, 30_000
    t = np.arange(n) / fs
    b, a = signal.butter(2, 1.0, fs=fs)  # a person's push: below ~1 Hz
    f = signal.lfilter(b, a, rng.normal(0.0, 60.0, n))
    _, v, _ = signal.lsim(([1.0], [M, D]), f, t)  # velocity of M a + D v = f
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / fs)])
    acc = (f - D * v) / M
    m, g = 7.635, PAPER.vehicle.gravity
    t_ns = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    k = np.arange(0, n, 5)
    pose = np.zeros((k.size, 7))
    pose[:, 0] = x[k] + rng.normal(0.0, 1e-3, k.size)
    pose[:, 3] = 1.0
    imu = np.zeros((n, 6))
    imu[:, 0], imu[:, 2] = acc, -g
    cmd = np.zeros((n, 6))
    cmd[:, 0], cmd[:, 2] = m * acc - f, -m * g  # Eq. (1)-(2): m a = F_p + H
    streams = [_stream("pose", t_ns[k], pose), _stream("imu", t_ns, imu), _stream("wrench_cmd", t_ns, cmd)]
    return FlightLog(streams, LogMetadata("mass-damper", "memory", "test"))


@pytest.mark.parametrize(("M", "D", "seed"), [(3.0, 12.0, 1), (30.0, 16.0, 2), (0.5, 16.0, 3)])
def test_recovers_a_known_mass_and_damper(M: float, D: float, seed: int) -> None:
    x = rendered_admittance(_mass_damper_log(M, D, seed), PAPER)["channels"]["x"]
    assert x["identifiable"] and x["r2"] > 0.95
    # measured from the flight's own signals: (2.980, 11.97), (29.66, 16.05), (0.473, 15.79); the identified mass's
    # error enters the force estimate as (m_hat - m) a, largest where the felt mass is small (a = f / M)
    assert x["M"] == pytest.approx(M, rel=0.03, abs=0.05)
    assert x["D"] == pytest.approx(D, rel=0.025)
    assert x["M_std"] < 0.03 * M and x["D_std"] < 0.05 * D
    assert x["designed_M"] == PAPER.admittance.horizontal.M and x["D_ratio"] == pytest.approx(x["D"] / 16.0)
    # the channels nobody pushed on are named, never numbers
    for ch in ("y", "z", "yaw"):
        ent = rendered_admittance(_mass_damper_log(M, D, seed), PAPER)["channels"][ch]
        assert not ent["identifiable"] and "did not act" in ent["reason"] and "M" not in ent


@pytest.fixture(scope="module")
def tunings() -> dict[str, dict]:  # type: ignore[type-arg]
    """The closed loop under a seeded random push along x and y (below ~1 Hz, 30 s), with the paper's tuning and
    with Fig. 8's lower damping (D_a = 8); ideal sensors, because the Eq. (10) model has no pose latency."""
    rng = np.random.default_rng(7)
    n = 30_000
    b, a = signal.butter(2, 0.8, fs=1000)
    human = np.zeros((n, 6))
    human[:, 0] = signal.lfilter(b, a, rng.normal(0.0, 80.0, n))
    human[:, 1] = signal.lfilter(b, a, rng.normal(0.0, 80.0, n))
    out = {}
    for name, sets in (("paper", []), ("D8", ["admittance.horizontal.D=8"])):
        p = apply_overrides(PAPER, sets)
        log = to_flight_log(simulate(p, 30.0, human=human, seed=3, ideal_sensors=True), p, aux_rate_hz=200.0)
        out[name] = rendered_admittance(log, p, p.vehicle.mass)
    return out


def test_closed_loop_renders_what_eq10_predicts(tunings: dict) -> None:  # type: ignore[type-arg]
    # measured (paper tuning) x: M 9.9, D 10.9 against the model's 11.5, 10.0; y: 9.9, 12.6 against 11.2, 12.1
    for name, rep in tunings.items():
        for ch in ("x", "y"):
            e = rep["channels"][ch]
            assert e["identifiable"] and e["r2"] > 0.7, (name, ch, e)
            assert e["D"] == pytest.approx(e["model_D"], rel=0.15, abs=0.5), (name, ch)
            assert e["M"] == pytest.approx(e["model_M"], rel=0.2), (name, ch)
            # the tracking loop cannot render 0.5 kg: the felt mass is of the order of the vehicle's (7.6 kg)
            assert 3.0 < e["M"] < 15.0


def test_rendered_damping_follows_the_design(tunings: dict) -> None:  # type: ignore[type-arg]
    for ch in ("x", "y"):
        d16 = tunings["paper"]["channels"][ch]
        d8 = tunings["D8"]["channels"][ch]
        # Fig. 8(b): lowering D_a by 8 lowers the felt damping by about what Eq. (10) predicts (~7)
        assert d16["D"] - d8["D"] == pytest.approx(d16["model_D"] - d8["model_D"], rel=0.25)
        assert d8["D_ratio"] < d16["D_ratio"]


def test_no_push_and_no_pose_are_not_identifiable() -> None:
    rep = rendered_admittance(load(sample_path("exp2-pulley.mcap")), PAPER)  # a tether, no human
    assert "post-flight residual m f - F_p" in rep["input"]  # the flight's own signals, never truth (ident.best)
    assert all(not e["identifiable"] for e in rep["channels"].values())
    log = load(sample_path("exp1-4dof.mcap"))
    no_pose = FlightLog([log[s] for s in log if s != "pose"], log.metadata)
    rep = rendered_admittance(no_pose, PAPER)
    assert all(not e["identifiable"] and "pose" in e["reason"] for e in rep["channels"].values())
