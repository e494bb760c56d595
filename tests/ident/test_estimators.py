"""Estimators of issue 5: the fast paths against filterpy / Python references, the tunings' bandwidths, and the
recovery of a known push from seeded simulations."""

from __future__ import annotations

import numpy as np
import pytest

from ident.estimators import ESTIMATORS, EstimatorError, FlightInputs, momentum, run_estimator, ukf
from ident.estimators import kf as kfm
from palletrone_logs import FlightLog
from replay.errors import MissingStreamError
from replay.params import load_profile
from replay.scenarios import get_scenario
from replay.simlog import run_scenario, to_flight_log

PAPER = load_profile("paper")


def _sim(name: str, duration: float, seed: int = 3) -> FlightLog:
    return to_flight_log(run_scenario(get_scenario(name), PAPER, seed=seed, duration=duration), PAPER, name=name)


@pytest.fixture(scope="module")
def cargo4() -> FlightInputs:
    return FlightInputs(_sim("exp3-cargo", 4.0), PAPER)


@pytest.fixture(scope="module")
def pushes() -> FlightInputs:
    # exp1-4dof: +15 N along body x at the handle, 0.8-2.0 s with 0.3 s ramps (replay/scenarios.py _exp1)
    return FlightInputs(_sim("exp1-4dof", 2.2), PAPER)


@pytest.mark.parametrize(("form", "tuning"), [("residual", "dob"), ("residual", "noise"), ("velocity", "dob"),
                                              ("velocity", "noise")])
def test_steady_state_kf_matches_filterpy(cargo4: FlightInputs, form: str, tuning: str) -> None:
    fast = kfm.kf_estimate(cargo4, form, tuning, "fast")
    ref = kfm.kf_estimate(cargo4, form, tuning, "filterpy")
    start = round(3.0 / cargo4.dt)  # issue 5: <= 1e-9 after convergence (the filterpy covariance settles in ~3 s)
    assert np.max(np.abs(fast.wrench[start:] - ref.wrench[start:])) <= 1e-9
    assert np.max(np.abs(fast.wrench[:50] - ref.wrench[:50])) > 1e-6  # before convergence they differ: a real check


def test_kf_dob_tuning_has_the_dob_bandwidth(cargo4: FlightInputs) -> None:
    dt = cargo4.dt
    models, _, _ = kfm._translational(cargo4, "residual", "dob")
    wc = PAPER.dob.translational.horizontal.cutoff
    # residual form: a first-order low-pass F_k = (1 - K) F_{k-1} + K z_k with pole exp(-wc dt), like Q_t^h (15 rad/s)
    assert 1.0 - kfm.steady_state_gain(models[0])[1] == pytest.approx(np.exp(-wc * dt), rel=1e-3)
    # velocity form / rotational twin: the closed-loop poles are a Butterworth pair at wc (like the 2nd-order Q_r)
    for model, cutoff in ((kfm._translational(cargo4, "velocity", "dob")[0][0], wc),
                          (kfm._rotational(cargo4, "dob")[0][2], PAPER.dob.rotational.yaw.cutoff)):
        K = kfm.steady_state_gain(model)
        poles = np.log(np.linalg.eigvals((np.eye(2) - np.outer(K, model.H)) @ model.A).astype(complex)) / dt
        assert np.abs(poles) == pytest.approx([cutoff, cutoff], rel=0.02)
        assert np.abs(np.angle(poles)) == pytest.approx([3 * np.pi / 4] * 2, abs=0.02)


@pytest.mark.parametrize("augmented", [False, True])
def test_compiled_ukf_matches_filterpy(cargo4: FlightInputs, augmented: bool) -> None:
    su = ukf.setup(cargo4, augmented).window(250)  # 250 steps, 50 of them with a pose update
    ref = ukf.run_filterpy(su)
    fast = ukf.run_numba(su)
    scale = np.maximum(np.abs(ref).max(axis=0), 1e-3)
    assert np.max(np.abs(fast - ref) / scale) <= 1e-6  # issue 5: UKF <= 1e-6 relative
    assert np.ptp(ref[:, 12:15], axis=0).max() > 0.1  # the force states did move over the window


@pytest.mark.parametrize("augmented", [False, True])
def test_ukf_windows_are_the_whole_flight(cargo4: FlightInputs, augmented: bool) -> None:
    # run_numba packs its inputs a window at a time (memory, issue 12), the state and covariance carried over: the
    # same filter to the bit as one window over the whole flight, whatever the window (one sample, uneven, longer)
    su = ukf.setup(cargo4, augmented).window(700)
    whole = ukf.run_numba(su, window=10**6)
    for window in (1, 97, 256, 699):
        assert np.array_equal(ukf.run_numba(su, window=window), whole), window
    assert np.ptp(whole[:, 12:15], axis=0).max() > 0.1  # the force states moved: the comparison is not of constants


@pytest.mark.parametrize("augmented", [False, True])
def test_ukf_output_made_a_window_at_a_time_is_the_whole_flights(cargo4: FlightInputs, augmented: bool,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    # ukf_estimate turns the loop's states into its output a window at a time (no state history of the whole flight:
    # the review's memory, issue 12): the same output to the bit as from_states on the whole history
    monkeypatch.setattr(ukf, "WINDOW", 97)  # many uneven windows on this short flight
    out = ukf.ukf_estimate(cargo4, augmented)
    keep = ukf.OUTPUT_STATES + ((18,) if augmented else ())
    ref = ukf.from_states(cargo4, ukf.run_numba(ukf.setup(cargo4, augmented), keep, window=10**7), augmented, 0.0,
                          "ukf", "numba", 19 if augmented else 18)
    assert len(out.t_ns) > 10 * 97
    assert np.array_equal(out.wrench, ref.wrench) and np.array_equal(out.human, ref.human)
    assert set(out.extra) == set(ref.extra)
    for k in ref.extra:
        assert np.array_equal(out.extra[k], ref.extra[k])
    assert np.ptp(out.human[:, :2], axis=0).max() > 0.5  # the push moved the estimate: not a check of constants


def test_ukf_human_only_is_the_same_human_wrench(cargo4: FlightInputs, monkeypatch: pytest.MonkeyPatch) -> None:
    # the review's UKF keeps no external wrench (issue 12): the same human wrench to the bit, an empty wrench; the
    # prior's first velocity without holding the whole flight's is the held velocity's first row
    monkeypatch.setattr(ukf, "WINDOW", 97)
    full = ukf.ukf_estimate(cargo4)
    lean = ukf.ukf_estimate(cargo4, human_only=True)
    assert lean.wrench.shape == (0, 6) and np.array_equal(lean.human, full.human)
    fresh = FlightInputs(cargo4.flight)
    assert np.array_equal(fresh.first_velocity, cargo4.velocity[0]) and "velocity" not in fresh.__dict__


def test_an_estimator_started_early_is_taken_by_the_comparison() -> None:
    # start_estimator (the review's UKF, beside the replay): compare_flight takes its output instead of running it
    # again, with the same figures as a comparison that ran it itself; taken once
    from ident.compare import compare_flight
    from ident.estimators import is_started, start_estimator, take_started
    from replay.flight import FlightAnalysis

    log = _sim("exp3-cargo", 3.0)
    ref = compare_flight(FlightAnalysis(log, PAPER), None, ("dob", "ukf"), keep_outputs=False)
    flight = FlightAnalysis(log, PAPER)
    start_estimator(flight, "ukf", human_only=True)
    start_estimator(flight, "ukf", human_only=True)  # twice: once
    assert is_started(flight, "ukf")
    got = compare_flight(flight, None, ("dob", "ukf"), keep_outputs=False)
    assert not is_started(flight, "ukf") and take_started(flight, "ukf") is None
    assert list(got.outputs) == ["dob", "ukf"]  # the order asked for, though the UKF was taken last
    assert np.array_equal(got.outputs["ukf"].human, ref.outputs["ukf"].human)
    a, b = got.summary.estimators["ukf"], ref.summary.estimators["ukf"]
    assert a.rmse_N == b.rmse_N and a.lag_s == b.lag_s and a.error is None
    with pytest.raises(EstimatorError, match="unknown estimator"):
        start_estimator(flight, "nope")


def test_compiled_momentum_matches_python(cargo4: FlightInputs) -> None:
    a = momentum.momentum_estimate(cargo4, "numba")
    b = momentum.momentum_estimate(cargo4, "python")
    assert np.max(np.abs(a.wrench - b.wrench)) <= 1e-9
    assert np.max(np.abs(a.wrench[:, :2])) > 1.0


@pytest.mark.parametrize("name", ["dob", "kf", "kf-vel-dob", "ukf", "momentum"])
def test_estimators_recover_a_known_push(pushes: FlightInputs, name: str) -> None:
    out = run_estimator(name, pushes)
    plateau = (pushes.t_ns - pushes.t_ns[0] >= 1.3e9) & (pushes.t_ns - pushes.t_ns[0] <= 1.7e9)
    fx, fy = out.human[plateau, 0].mean(), out.human[plateau, 1].mean()
    assert fx == pytest.approx(15.0, abs=1.0)  # the 15 N push of exp1-4dof
    assert abs(fy) < 1.0
    quiet = (pushes.t_ns - pushes.t_ns[0] >= 0.3e9) & (pushes.t_ns - pushes.t_ns[0] <= 0.6e9)
    assert np.abs(out.human[quiet, :3].mean(axis=0)).max() < 1.0  # before the push: no force


def test_missing_stream_is_named(cargo4: FlightInputs) -> None:
    # without velocity the momentum observer derives it from the pose (replay.flight); without either it names them
    log = FlightLog({n: s for n, s in cargo4.log.items() if n not in ("velocity", "pose")}, cargo4.log.metadata)
    inp = FlightInputs(log, PAPER)
    with pytest.raises(MissingStreamError, match=r"'velocity'.*'pose'"):
        run_estimator("momentum", inp)
    assert run_estimator("kf", inp).human.shape == (inp.n, 4)  # the residual KF needs no velocity
    assert set(ESTIMATORS) >= {"dob", "kf", "ukf", "momentum"}


def test_the_ukf_takes_the_pose_a_window_at_a_time_to_the_bit() -> None:
    """Issue 12: the UKF makes the pose's rows a window at a time (``FlightInputs.position_rows`` / ``euler_rows``),
    without holding the whole flight's; its output is the one with the whole flight's pose held, to the bit (the rows
    are computed row by row, the yaw unwrapped over the whole flight either way)."""
    log = _sim("exp3-cargo", 4.0)
    lazy = FlightInputs(log, PAPER)
    out = ukf.ukf_estimate(lazy, human_only=True)
    assert "_pose" not in lazy.__dict__ and "euler" not in lazy.__dict__  # never held whole
    held = FlightInputs(log, PAPER)
    np.testing.assert_array_equal(held.position_rows(5, 900), held.position[5:900])  # whole flight held from here
    np.testing.assert_array_equal(FlightInputs(log, PAPER).euler_rows(5, 900), held.euler[5:900])
    ref = ukf.ukf_estimate(held, human_only=True)
    np.testing.assert_array_equal(out.human, ref.human)
    rows = ukf.setup(lazy).position
    assert len(rows) == lazy.n and rows.shape == (lazy.n, 3)
    np.testing.assert_array_equal(np.asarray(rows), held.position)
    np.testing.assert_array_equal(rows[-1], held.position[-1])
    with pytest.raises(IndexError):
        rows[lazy.n]
