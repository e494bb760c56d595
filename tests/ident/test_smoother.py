"""``kf-rts`` (issue 15, item 3): the fixed-interval RTS smoother over the per-axis KF, on the post-flight residual.

The fast (lfilter) path against filterpy's ``rts_smoother`` on a window of a sample flight, the steady-state gains
against their closed form, the noise tuning on a synthetic random walk, and the recovery of a known push (RMSE, lag)
on a seeded simulated flight with a cargo event. Truth is read here only to score (the estimator never sees it).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import uniform_filter1d
from scipy.signal import lfilter

from ident.estimators import (
    DEFAULT_ESTIMATORS,
    ESTIMATORS,
    EstimatorError,
    EstimatorOutput,
    FlightInputs,
    run_estimator,
)
from ident.estimators import kf as kfm
from ident.estimators import smoother as sm
from ident.estimators.postflight import EDGE_S, residual
from palletrone_logs import FlightLog, load
from palletrone_logs.samples import sample_path
from replay.flight import FlightAnalysis
from replay.params import load_profile
from replay.plant import Cargo
from replay.scenarios import CARGO_MASS, Push, pushes_profile
from replay.sim import simulate
from replay.simlog import to_flight_log

PAPER = load_profile("paper")
LOAD_AT = 4.5  # s, the cargo event of the simulated flight
DURATION = 9.0  # s
MAX_LAG = 50  # samples searched each way by the lag finder


def _pushes() -> list[Push]:
    # the same excitation before and after the cargo: x, y (overlapping), a vertical push and a yaw twist
    p = []
    for s in (0.8, LOAD_AT + 1.0):
        p += [Push(0, 10.0, s, s + 1.0, 0.3), Push(1, -8.0, s + 0.5, s + 1.5, 0.3),
              Push(2, 12.0, s + 1.4, s + 2.2, 0.25), Push(5, 3.0, s + 2.0, s + 2.8, 0.2)]
    return p


@pytest.fixture(scope="module")
def cargo_flight() -> FlightLog:
    """Seeded closed-loop flight: pushes at the handle (x 10 N, y -8 N, z 12 N, yaw 3 N·m) before and after 2.93 kg
    of cargo is placed off-centre at 4.5 s. Every stream at the 1 kHz loop rate (no ``aux_rate_hz``): the measured
    ``actuators`` are then sample-exact, so the residual carries the motor lag on both sides (no 200 Hz hold)."""
    n = round(DURATION * PAPER.loop.rate_hz)
    t = np.arange(n) * PAPER.loop.dt
    res = simulate(PAPER, DURATION, human=pushes_profile(_pushes())(t),
                   cargo_events=((LOAD_AT, Cargo(CARGO_MASS, (0.1, 0.05, -0.25))),), seed=5)
    return to_flight_log(res, PAPER, name="kf-rts-cargo")


@pytest.fixture(scope="module")
def run(cargo_flight: FlightLog) -> tuple[FlightInputs, EstimatorOutput, np.ndarray]:
    inp = FlightInputs(cargo_flight, PAPER)
    out = run_estimator("kf-rts", inp)
    s = cargo_flight["human_wrench_truth"]  # the scorer's truth, held onto the IMU stamps like ident.compare
    truth = np.column_stack([np.interp(inp.t_ns, s.t_ns, s[c]) for c in ("fx", "fy", "fz", "tz")])
    return inp, out, truth


def _lag(est: np.ndarray, truth: np.ndarray) -> float:
    """Samples the estimate (N,) lags the truth (N,): the peak of the cross-correlation of their rates (50 ms moving
    averages differentiated, as ident.compare's ``lag_s``) over ±MAX_LAG, c[L] = sum_k est'[k] truth'[k - L], refined
    to a fraction of a sample by a parabola through the peak."""
    a = np.gradient(uniform_filter1d(est, 51, mode="nearest"))
    b = np.gradient(uniform_filter1d(truth, 51, mode="nearest"))
    n = len(a)
    c = np.array([np.dot(a[max(0, L):n + min(0, L)], b[max(0, -L):n - max(0, L)])
                  for L in range(-MAX_LAG, MAX_LAG + 1)])
    i = int(np.clip(np.argmax(c), 1, len(c) - 2))
    y0, y1, y2 = c[i - 1], c[i], c[i + 1]
    return float(i - MAX_LAG + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2))


# -- the two engines -------------------------------------------------------------------------------------------------


def test_fast_path_equals_filterpy_rts_smoother_on_a_window() -> None:
    # ident-excitation.mcap 2-5 s (3000 samples: vertical pushes, then yaw and roll twists), all six channels of its
    # post-flight residual with the q, r the estimator tunes on the whole flight
    force, torque, _, _ = residual(FlightAnalysis(load(sample_path("ident-excitation.mcap")), PAPER))
    z = np.column_stack([force, torque])
    window = slice(2000, 5000)
    for j in range(6):
        q, r = sm.tune(z[:, j])
        w = z[window, j]
        fast = sm.rts_fast(w, q, r)
        # the same estimator: both start from the prior mean w[0] with the steady-state prior variance P⁻ (the DARE
        # solution, rts_filterpy's default P0). P⁻ is the Riccati recursion's fixed point, so filterpy's covariance
        # stays P⁻ / P⁺ at every step and its Kalman gain and smoother gain are the steady-state K and C = P⁺ / P⁻
        ref = sm.rts_filterpy(w, q, r)
        assert np.max(np.abs(fast - ref)) <= 1e-9, j  # issue 15 item 3: 1e-9 absolute (N, N·m)
        # not a tautology: from another prior (a diffuse one) filterpy's time-varying gains differ at the start
        head = w[:200]
        diffuse = sm.rts_filterpy(head, q, r, P0=1e3 * r)
        assert np.max(np.abs(diffuse[:20] - sm.rts_filterpy(head, q, r)[:20])) > 1e-6, j
        # and the backward pass does something: the smoothed estimate is not the forward filter's
        K, _, _ = sm.gains(q, r)
        forward = np.empty_like(w)
        x = w[0]
        for k, zk in enumerate(w):
            x = (1 - K) * x + K * zk
            forward[k] = x
        assert np.max(np.abs(fast - forward)) > 1e-3, j


def test_estimator_engines_agree() -> None:
    # the filterpy engine over a whole flight is slow (0.1-0.15 ms per sample and channel measured): a 1.5 s flight
    n = round(1.5 * PAPER.loop.rate_hz)
    t = np.arange(n) * PAPER.loop.dt
    short = FlightInputs(to_flight_log(simulate(PAPER, 1.5, human=pushes_profile([Push(0, 5.0, 0.5, 1.1, 0.2)])(t),
                                                seed=2), PAPER, name="short"), PAPER)
    a, b = sm.kf_rts_estimate(short, "fast"), sm.kf_rts_estimate(short, "filterpy")
    assert np.max(np.abs(a.wrench - b.wrench)) <= 1e-9
    assert a.human[700:900, 0].mean() == pytest.approx(5.0, abs=0.2)  # the 5 N push's plateau (0.7-0.9 s)
    with pytest.raises(EstimatorError, match="engine"):
        sm.kf_rts_estimate(short, "numba")


# -- gains and tuning --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("q", "r"), [(1e-4, 1e-2), (1e-8, 7e-3), (2e-3, 1e-5)])
def test_steady_state_gains_have_the_closed_form(q: float, r: float) -> None:
    # random walk + white noise: P⁻ = P⁺ + q, P⁺ = P⁻ r / (P⁻ + r) -> P⁻² = q P⁻ + q r, P⁻ = (q + √(q² + 4qr)) / 2
    gain, rts_gain, p_prior = sm.gains(q, r)
    p_ref = (q + np.sqrt(q * q + 4 * q * r)) / 2
    assert p_prior == pytest.approx(p_ref, rel=1e-9)
    assert gain == pytest.approx(p_ref / (p_ref + r), rel=1e-9)
    assert rts_gain == pytest.approx(1.0 - gain, rel=1e-9)  # the RTS gain P⁺ / P⁻ of this model


def test_noise_tuning_recovers_a_random_walk() -> None:
    # a seeded random walk (q = 1e-4 per sample) under white noise (r = 1e-2): the generating values are the reference
    rng = np.random.default_rng(11)
    q, r = 1e-4, 1e-2
    z = np.cumsum(rng.normal(0.0, np.sqrt(q), 40_000)) + rng.normal(0.0, np.sqrt(r), 40_000)
    q_hat, r_hat = sm.tune(z)
    assert r_hat == pytest.approx(r, rel=0.05)
    assert q_hat == pytest.approx(q, rel=0.3)


def test_tuning_is_kf_noise_tuning() -> None:
    # the likelihood with the closed-form Riccati solution is kf.py's (solve_discrete_are), and so is the fitted q
    rng = np.random.default_rng(4)
    z = np.cumsum(rng.normal(0.0, 0.02, 5000)) + rng.normal(0.0, 0.1, 5000)
    r = kfm.white_var(z)
    for lg in (-8.0, -3.0, 0.5):
        model = kfm.AxisModel.make(1.0, 1.0, r * 10.0**lg, r, False)
        ref = kfm.innovation_nll(model, np.zeros(len(z)), z, np.array([0.0, z[0]]))
        assert sm.innovation_nll(z, r * 10.0**lg, r) == pytest.approx(ref, rel=1e-9, abs=1e-12)
    q_ref = kfm.fit_q(kfm.AxisModel.make(1.0, 1.0, 0.0, r, False), np.zeros(len(z)), z, np.array([0.0, z[0]]), len(z))
    assert sm.tune(z) == pytest.approx((q_ref, r), rel=1e-6)


def test_edge_is_the_slowest_pole() -> None:
    # K = 0.01: pole 0.99, tau = -1 / ln 0.99 = 99.5 samples, EDGE_TAU = 5 of them -> 498
    assert sm.edge_samples([0.5, 0.01, 0.9]) == 498
    assert sm.edge_samples([0.9]) == 3  # tau = 0.434 samples


# -- the estimator on a flight with a cargo event -------------------------------------------------------------------


def test_registered_and_default(run: tuple[FlightInputs, EstimatorOutput, np.ndarray]) -> None:
    inp, out, _ = run
    assert "kf-rts" in ESTIMATORS and "kf-rts" in DEFAULT_ESTIMATORS  # issue 15 item 3: compare runs it by default
    assert out.name == "kf-rts" and out.wrench.shape == (inp.n, 6) and out.human.shape == (inp.n, 4)
    np.testing.assert_array_equal(out.human, out.wrench[:, [0, 1, 2, 5]])  # [E_f, E_t,z], like zero-phase
    edge = out.extra["edge"]
    k = int(edge[: inp.n // 2].sum())
    assert edge[0] == edge[-1] == 1 and edge[inp.n // 2] == 0 and int(edge[inp.n // 2:].sum()) == k
    assert 1 <= k <= round(EDGE_S / inp.dt)


def test_recovers_a_known_push_with_a_cargo_event(run: tuple[FlightInputs, EstimatorOutput, np.ndarray]) -> None:
    inp, out, truth = run
    keep = out.extra["edge"] == 0
    rmse = np.sqrt(np.mean((out.human[keep] - truth[keep]) ** 2, axis=0))
    # measured 0.032 / 0.030 / 0.035 N and 0.014 N·m (the raw residual: 0.093 / 0.091 / 0.091 N); issue 15 item 3
    # asks 0.1 N on the forces, tz held to zero-phase's bound of test_postflight
    assert all(rmse[:3] < 0.1), rmse
    assert rmse[3] < 0.05, rmse
    force, torque, _, _ = residual(inp.flight)
    raw = np.column_stack([force, torque[:, 2]])
    raw_rmse = np.sqrt(np.mean((raw[keep] - truth[keep]) ** 2, axis=0))
    assert all(rmse[:3] < 0.5 * raw_rmse[:3]), (rmse, raw_rmse)  # the smoother removes most of the noise
    # the cargo (2.93 kg, 28.7 N of weight) is not read as a push: after the event, before the next push (4.5-5.5 s)
    after = (inp.t_ns - inp.t_ns[0] >= 4.7e9) & (inp.t_ns - inp.t_ns[0] <= 5.5e9)
    assert np.abs(out.human[after, :3]).max() < 0.5


def test_no_lag(run: tuple[FlightInputs, EstimatorOutput, np.ndarray]) -> None:
    inp, out, truth = run
    keep = out.extra["edge"] == 0
    force, torque, _, _ = residual(inp.flight)
    raw = np.column_stack([force, torque[:, 2]])
    for j in range(4):  # every channel moves in this flight (x, y, z pushes and the yaw twist)
        est, tr = out.human[keep, j], truth[keep, j]
        lag = _lag(est, tr)
        # issue 15 item 3: 0 ± 1 sample; measured +0.32 / -0.16 / -0.09 / +0.47 samples, each the raw residual's own
        # to 0.002 (the smoother adds none; ident.compare's lag_s: 0 ms on every channel)
        assert abs(lag) <= 1.0, (j, lag)
        assert lag == pytest.approx(_lag(raw[keep, j], tr), abs=0.05), j
        # the lag finder resolves a real lag: the same estimate 3 samples late
        late = np.concatenate([np.full(3, est[0]), est[:-3]])
        assert _lag(late, tr) == pytest.approx(lag + 3.0, abs=0.05), j
        if j < 3:  # and the forward (causal) pass alone lags by (1 - K) / K samples: 1.4-2 here (K 0.33-0.42)
            K = out.notes["gain"][j]  # type: ignore[index]
            fwd = lfilter([K], [1.0, -(1.0 - K)], raw[:, j])[keep]
            assert _lag(fwd, tr) - lag > 1.0, j


def test_reads_no_truth(cargo_flight: FlightLog, run: tuple[FlightInputs, EstimatorOutput, np.ndarray]) -> None:
    _, out, _ = run
    bare = FlightLog({n: s for n, s in cargo_flight.items() if not n.endswith("_truth")}, cargo_flight.metadata)
    assert len(bare) < len(cargo_flight)
    again = run_estimator("kf-rts", FlightInputs(bare, PAPER))
    np.testing.assert_array_equal(again.wrench, out.wrench)
