"""``kf-rts``: a fixed-interval Rauch–Tung–Striebel smoother over the per-axis Kalman filter of the external wrench,
run on the post-flight residual (issue 15, item 3).

Input: the residual of :func:`ident.estimators.postflight.residual` — each mass segment's identified mass, CoM and
inertia, ``H_f = m f - F_p`` and ``E_t = J a + W x J W - T`` (Eq. 1-2, about the identified CoM; F_p, T from the
measured ``actuators`` when logged), static offsets removed — six channels, body FRD, N and N·m, on the IMU stamps.

Model of one channel: the residual form of :mod:`ident.estimators.kf` (``z`` measures the wrench directly)::

    w_k = w_{k-1} + e_k,   e ~ N(0, q)        (random walk: kf.py's F_e / tau_e state)
    z_k = w_k + n_k,       n ~ N(0, r)

kf.py's residual form also carries ``v``; it is not observed and does not enter ``w``'s estimate (kf.steady_state
drops it too), so the state here is the wrench channel alone (dim 1), for the filter and for the smoother.

* Forward pass, the steady-state Kalman filter: ``x_k = (1 - K) x_{k-1} + K z_k`` with ``K = P⁻ / (P⁻ + r)``, ``P⁻``
  the solution of the discrete algebraic Riccati equation (``scipy.linalg.solve_discrete_are``, through
  :func:`ident.estimators.kf.steady_state`), ``x_{-1} = z_0``.
* Backward pass, the RTS smoother at steady state: ``s_k = x_k + C (s_{k+1} - x_k)`` with ``C = P⁺ / P⁻``
  (``P⁺ = (1 - K) P⁻``, so ``C = 1 - K`` for this model) and ``s_{N-1} = x_{N-1}``.

Both are first-order constant-coefficient recursions: ``scipy.signal.lfilter`` forward, then over the reversed
sequence — no Python loop over samples. (With ``C = 1 - K`` the steady-state smoother is the forward filter run
forward and then backward: a zero-phase first-order pair, like ``zero-phase``'s Butterworth pair, with its pole from
the flight's own noise.)

Tuning (per channel; kf.py's ``noise`` tuning, post-flight on the whole flight, or on :data:`FIT_S` of it spread
over a longer one in :data:`FIT_TILES` tiles, :func:`tiles`): ``r`` the residual's white-noise variance from its
first differences (robust MAD, :func:`ident.estimators.kf.white_var`), then ``q`` by maximum likelihood of the
steady-state filter's innovations, ``r`` held (kf.py's search, a bounded one over log10(q/r) in [-14, 2]; its
likelihood with the scalar Riccati solution in closed form, :func:`innovation_nll`). The
force residual's noise is white (the accelerometer's times m); the torque residual's is not (the Savitzky–Golay
derivative of the gyro, :func:`ident.mass.angular_acceleration`, has coloured it), so there the likelihood picks a
wide band (``K`` ≈ 0.9) and the torques are essentially the residual's.

Output: the external wrench ``[E_f, E_t]`` (N, 6) smoothed, and the human wrench ``[f_x, f_y, f_z, t_z]`` (N, 4) =
``[E_f, E_t,z]`` like ``zero-phase`` (Eq. 8's rows 1, 2, 4; ``f_z`` from the force channel: the cargo is in the
identified mass). ``extra['edge']`` (N,) is 1 within :data:`EDGE_TAU` time constants of the slowest channel's pole of
either end of the flight, where the smoother has one side only (the last sample is the causal filter's), at most
``zero-phase``'s :data:`~ident.estimators.postflight.EDGE_S` (a channel without any push gets a pole near 1 and would
otherwise flag a short flight whole).

Engines: ``fast`` (the lfilter passes above, the default) and ``filterpy`` (``filterpy.kalman.KalmanFilter`` stepped
per sample, then ``filterpy.kalman.rts_smoother``: the reference, slow — for windows). They are the same estimator
when filterpy's prior covariance is the steady state ``P⁻`` (which the ``filterpy`` engine uses): ``P⁻`` is the
Riccati recursion's fixed point, so filterpy's covariance, gain and smoother gain stay the steady-state ones at every
sample (tests: <= 1e-9 N on a window of a sample flight).

Measured (ident-excitation.mcap, 12 000 samples, the six channels, a shared 2-core machine under load, best of
several runs): the fast path 5-7 ms (0.4-0.6 µs per sample, the DARE included), filterpy 5.7-7.9 s (480-660 µs per
sample): ~1100x; the whole estimator with its tuning 25-77 ms against ~6-8 s with the filterpy engine (100-230x);
both engines agree to 4e-15 N over the flight. A 10-minute flight (600 000 samples): 0.16-0.24 s with its tuning on
60 s of tiles (1.2 s on the whole flight), smoothing 0.09 s.
Human force RMSE against the truth (ident.compare; the sample flights' 200 Hz actuators filled between their samples
by the identified lags, :func:`ident.actuators.measured_between_samples`): ident-excitation 0.005 / 0.005 / 0.037 N,
tz 0.015 N·m (zero-phase 0.009 / 0.009 / 0.052, 0.010); exp1-4dof 0.035 / 0.029 / 0.029, 0.013 (zero-phase 0.025 /
0.019 / 0.021, 0.007); exp3-cargo 0.027 / 0.021 / 0.021, 0.011 (zero-phase 0.013 / 0.008 / 0.010, 0.002); lag 0 ms
on every moving channel but exp3-cargo's 0 / -1 / -2 ms (the same on a 1 kHz log of that flight; interpolated
linearly, its 200 Hz actuators had given -1 / -2 / -3 ms and 0.074 / 0.034 / 0.037 N). Like ``zero-phase``, the
event timeline's isolated disturbances are not the person's (:func:`ident.estimators.postflight.disturbance_split`).
The simulated flight of tests/ident/test_smoother.py (pushes in x, y, z and yaw, a 2.93 kg cargo event): 0.032 /
0.029 / 0.035 N, 0.013 N·m, lag within 0.5 sample (the raw residual's own).

Reads no truth; does not run on the vehicle.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from .base import EstimatorError, EstimatorOutput, FlightInputs
from .kf import AxisModel, steady_state, white_var
from .postflight import EDGE_S, human_without_disturbances, residual_of

FloatArray = NDArray[np.float64]
ENGINES = ("fast", "filterpy")
EDGE_TAU = 5.0
"""Time constants of the slowest channel's pole flagged at each end (``extra['edge']``): beyond them the missing
other side weighs below e^-5 (0.7 %)."""
MIN_R = 1e-18
"""Floor of the measurement variance (a noiseless residual, e.g. ideal sensors)."""
FIT_S = 60.0
"""s: the noise tuning's ``r`` and ``q`` are fitted on at most this much of the flight, :data:`FIT_TILES` tiles spread
evenly over it (a 10-minute flight's tuning on all of it cost 1.2 s; kf.py's FIT_S, spread instead of the first
minute so that a flight's later pushes count)."""
FIT_TILES = 12
"""Tiles of ``FIT_S / FIT_TILES`` (5 s) the tuning runs on, each from its own first sample: the likelihood is the
mean over every tile's innovations (the filter's start-up of a few samples at each tile's start is kept: the same for
every candidate q)."""


def gains(q: float, r: float) -> tuple[float, float, float]:
    """``(K, C, P⁻)`` of the steady-state filter and smoother of the random walk + white noise model: ``q``, ``r``
    (unit² per sample, the unit of the channel: N² or (N·m)²) the process and measurement variances."""
    model = AxisModel.make(1.0, 1.0, q, r, False)  # residual form: dt and inertia only touch the unobserved v
    K_vec, S = steady_state(model)  # K = P⁻ / (P⁻ + r), S = P⁻ + r, P⁻ from solve_discrete_are
    K = float(K_vec[1])
    P_prior = S - r
    P_post = (1.0 - K) * P_prior  # P⁺ = (1 - K) P⁻
    C = P_post / P_prior if P_prior > 0 else 0.0  # RTS gain C = P⁺ Aᵀ (P⁻)⁻¹, A = 1
    return K, C, P_prior


def rts_fast(z: FloatArray, q: float, r: float, x0: float | None = None) -> FloatArray:
    """The steady-state RTS smoother of one channel: ``z`` (N,) the residual (N or N·m, body FRD) -> (N,) smoothed,
    same unit and frame. ``x0``: the prior mean of the first sample (default ``z[0]``), with covariance ``P⁻``."""
    K, C, _ = gains(q, r)
    return _passes(np.asarray(z, dtype=float), K, C, x0)


def _passes(z: FloatArray, K: float, C: float, x0: float | None) -> FloatArray:
    """The forward and backward recursions over ``z`` (N,) with the steady-state gains ``K`` and ``C``."""
    prior = float(z[0]) if x0 is None else float(x0)
    # forward: x_k = (1 - K) x_{k-1} + K z_k, x_{-1} = x0
    xf, _ = signal.lfilter([K], [1.0, -(1.0 - K)], z, zi=[(1.0 - K) * prior])
    # backward, on the reversed sequence y_j = s_{N-1-j}: y_j = (1 - C) xf_{N-1-j} + C y_{j-1}, y_0 = xf_{N-1}
    xr = np.asarray(xf)[::-1]
    ys, _ = signal.lfilter([1.0 - C], [1.0, -C], xr, zi=[C * float(xr[0])])
    out: FloatArray = np.ascontiguousarray(np.asarray(ys)[::-1])
    return out


def rts_filterpy(z: FloatArray, q: float, r: float, x0: float | None = None,
                 P0: float | None = None) -> FloatArray:
    """The reference: ``filterpy.kalman.KalmanFilter`` stepped per sample over ``z`` (N,) (N or N·m, body FRD), then
    ``filterpy.kalman.rts_smoother``; returns (N,) smoothed, same unit and frame. Step k: predict (none at k = 0),
    update with ``z[k]``. ``x0`` the first sample's prior mean (default ``z[0]``), ``P0`` its variance (default the
    steady-state ``P⁻``: then this is :func:`rts_fast`'s estimator, see the module docstring)."""
    from filterpy.kalman import KalmanFilter, rts_smoother

    z = np.asarray(z, dtype=float)
    n = len(z)
    _, _, P_prior = gains(q, r)
    kf = KalmanFilter(dim_x=1, dim_z=1)
    kf.F = np.eye(1)
    kf.H = np.eye(1)
    kf.Q = np.array([[q]])
    kf.R = np.array([[r]])
    kf.x = np.array([[float(z[0]) if x0 is None else float(x0)]])
    kf.P = np.array([[P_prior if P0 is None else float(P0)]])
    xs = np.empty((n, 1))
    Ps = np.empty((n, 1, 1))
    for k in range(n):
        if k:
            kf.predict()
        kf.update(np.array([[z[k]]]))
        xs[k] = kf.x[:, 0]
        Ps[k] = kf.P
    x, _, _, _ = rts_smoother(xs, Ps, [kf.F] * n, [kf.Q] * n)
    out: FloatArray = np.asarray(x[:, 0], dtype=float)
    return out


def innovation_nll(z: FloatArray, q: float, r: float) -> float:
    """Mean negative log-likelihood of the steady-state filter's innovations ``z_k - x_{k-1}`` over ``z`` (N,) (N or
    N·m, body FRD), ``x_{-1} = z_0``: :func:`ident.estimators.kf.innovation_nll` of the residual form, with the
    scalar Riccati equation solved in closed form (``P⁻² = q P⁻ + q r``) instead of by ``solve_discrete_are`` — the
    tuning's search calls it ~50 times per channel, and the DARE solver was 85 % of the estimator's time."""
    P = 0.5 * (q + math.sqrt(q * q + 4.0 * q * r))  # P⁻ = P⁺ + q, P⁺ = P⁻ r / (P⁻ + r)
    S = P + r  # innovation variance
    K = P / S
    xf, _ = signal.lfilter([K], [1.0, -(1.0 - K)], z, zi=[(1.0 - K) * float(z[0])])
    e = z[1:] - np.asarray(xf)[:-1]
    return float(np.dot(e, e) / len(e) / S + math.log(S))


def tiles(n: int, dt: float, fit_s: float = FIT_S, count: int = FIT_TILES) -> list[slice]:
    """The sample ranges the tuning fits on, for a flight of ``n`` samples every ``dt`` s: all of it when it is at
    most ``fit_s`` long, else ``count`` tiles of ``fit_s / count`` spread evenly from its start to its end."""
    length = max(3, round(fit_s / count / dt))
    if n * dt <= fit_s or n < count * length:
        return [slice(0, n)]
    starts = np.linspace(0, n - length, count).round().astype(int)
    return [slice(int(a), int(a) + length) for a in starts]


def _nll(parts: list[FloatArray], q: float, r: float) -> float:
    """:func:`innovation_nll` averaged over ``parts`` (each (M,), N or N·m) weighted by their innovations."""
    if len(parts) == 1:
        return innovation_nll(parts[0], q, r)
    return float(sum((len(p) - 1) * innovation_nll(p, q, r) for p in parts) / sum(len(p) - 1 for p in parts))


def tune(z: FloatArray, parts: list[slice] | None = None) -> tuple[float, float]:
    """``(q, r)`` of one channel from the residual ``z`` (N,) itself (N or N·m, body FRD): ``r`` from its first
    differences, ``q`` by maximum likelihood of the innovations, ``r`` held — the search of
    :func:`ident.estimators.kf.fit_q` (bounded, log10(q/r) in [-14, 2], to 0.05) on :func:`innovation_nll`; both on
    the samples of ``parts`` (default all of ``z``; :func:`tiles`)."""
    from scipy.optimize import minimize_scalar

    z = np.asarray(z, dtype=float)
    pieces = [z] if parts is None else [np.ascontiguousarray(z[p]) for p in parts]
    r = max(white_var(np.concatenate(pieces)), MIN_R)  # a MAD: the joins' few differences do not move it
    if not math.isfinite(r) or min(len(p) for p in pieces) < 3:
        raise EstimatorError("kf-rts: the residual has fewer than 3 finite samples; no noise level to tune from")
    res = minimize_scalar(lambda lg: _nll(pieces, r * 10.0**lg, r), bounds=(-14.0, 2.0), method="bounded",
                          options={"xatol": 0.05})
    return float(r * 10.0 ** float(res.x)), r


def edge_samples(Ks: list[float]) -> int:
    """Samples at each end flagged in ``extra['edge']``: :data:`EDGE_TAU` time constants of the slowest pole
    ``1 - K`` of the forward gains ``Ks`` (the smoother's pole is the same, C = 1 - K)."""
    a = max(1.0 - K for K in Ks)
    if a <= 0.0:
        return 1
    if a >= 1.0:
        return 1 << 62
    return max(1, math.ceil(EDGE_TAU / -math.log(a)))  # tau = -1 / ln(a) samples


def kf_rts_estimate(inp: FlightInputs, engine: str = "fast", name: str = "kf-rts") -> EstimatorOutput:
    """``[E_f, E_t]`` (N, 6) and the human ``[f_x, f_y, f_z, t_z]`` (N, 4), body FRD, N and N·m, on the IMU stamps:
    the RTS-smoothed post-flight residual (see the module docstring). ``engine``: ``fast`` or ``filterpy``."""
    if engine not in ENGINES:
        raise EstimatorError(f"kf-rts: engine must be one of {', '.join(ENGINES)}; got {engine!r}")
    inp.f_imu  # noqa: B018 - the same input check (and message) as the other estimators
    t0 = time.perf_counter()  # the residual (when not cached yet) and the tuning are part of the estimator's cost
    res = residual_of(inp.flight)  # Eq. (1)-(2) with the identified mass, CoM and J
    z = np.column_stack([res.force, res.torque])  # (N, 6): H_f (N) and E_t (N·m), body FRD
    parts = tiles(len(z), inp.dt)
    wrench = np.empty_like(z)
    qs, rs, Ks = [], [], []
    for j in range(6):
        q, r = tune(z[:, j], parts)
        K, C, _ = gains(q, r)
        wrench[:, j] = _passes(z[:, j], K, C, None) if engine == "fast" else rts_filterpy(z[:, j], q, r)
        qs.append(q)
        rs.append(r)
        Ks.append(K)
    # Eq. (8) rows 1, 2, 4 with E_f = H_f (Eq. 2); f_z from the force channel; a gust or a tether is not the push
    human, split = human_without_disturbances(wrench, inp.flight)
    n = len(inp.t_ns)
    k = min(n, edge_samples(Ks), max(1, round(EDGE_S / inp.dt)))
    edge = np.zeros(n)
    edge[:k] = 1.0
    edge[n - k:] = 1.0
    seconds = time.perf_counter() - t0
    fitted = sum(p.stop - p.start for p in parts) * inp.dt
    tuning = ("noise (r: white_var, q: innovation ML, " +
              ("whole flight)" if len(parts) == 1 else f"{len(parts)} tiles, {fitted:.0f} s spread over the flight)"))
    return EstimatorOutput(name, inp.t_ns, wrench, human, seconds,
                           extra={"edge": edge, **res.flags(), **split.flags()},
                           notes={"engine": engine, "tuning": tuning, "q": qs, "r": rs, "gain": Ks,
                                  "edge_s": k * inp.dt, "disturbances": split.spans, **res.notes()})
