"""The actuators' effective dynamics from a flight: command to wrench, per channel (issue 15, item 2).

The controller commands a wrench (``wrench_cmd`` through the allocation: :attr:`ident.mass.FlightSignals.applied`,
the wrench of the command that drove each IMU sample); the rotors' thrusts and the servos' angles follow it through
their own lags, so the wrench that acts (``F_p``, ``T_o`` of Eq. 1-2) is the command delayed and smoothed. Per
channel (``fx fy fz tx ty tz``, body FRD, the torques about the body origin) this module fits the effective
first-order lag with dead time::

    tau w'(t) + w(t) = u(t - d)          (u: the commanded wrench channel, w: the one that acts)

from what the flight logged, never from the profile (its rotor time constants are the simulated plant's, which
identification does not read):

* ``actuators`` — where the log has the measured thrusts and servo angles: ``w`` is their wrench through the forward
  allocation (:func:`ident.mass.actuator_wrench`), fitted over the whole flight (a person's push does not enter it);
* ``imu`` — otherwise, ``w`` is what the rigid body says acted: ``m f_imu`` for the forces (Eq. 1-2, each mass
  segment's identified mass) and ``J W' + W x J W + p_c x w_F`` for the torques about the body origin (Eq. 1-2, each
  segment's identified J and CoM, ``w_F`` the forces through their own fitted lags), fitted only on blocks without
  human contact: where the response less the lagged command, low-passed zero-phase, stays at its static level
  (:func:`ident.actuators_imu._contact_free`, :mod:`ident.inertia`'s test on the block grid; the static level taken
  where the DOBs saw no contact, :func:`ident.mass.quiet_mask`), away from cargo events. The mask is judged first with
  the raw command, then with the command through the force channels' lags (a lag left in the residual reads every fast
  command change as contact: 14 % of ident-excitation's blocks pass the first mask, 17 % the second), and each channel
  is refitted once without the blocks its fit leaves unexplained by more than :data:`TRIM_SIGMA` robust standard
  deviations. A torque is fitted with its share of the other axes' acceleration (products of inertia) and, for roll
  and pitch, of the horizontal force across (the CoM's height, which :mod:`ident.inertia` may not resolve when the
  actuators are not logged: a horizontal force 7 cm below the origin is a roll or pitch torque with the servos' lag),
  each per segment.

The fit (:func:`fit_lag`) runs on block means at :data:`FIT_RATE_HZ` (``B`` IMU samples a block). The model is exact
for the sample-by-sample lag (:func:`block_model`: each block's samples weighted per ``tau``; holding the command at
its block mean instead read the 100-200 Hz jitter of the command as model error, excitation SNR 2.5 in a hover with
exact actuators, and biased a band-limited command's lag by -1.3 ms of 33), the dead time a cubic interpolation
between blocks (so ``d`` is not quantised to a block). A gain and an offset per mass segment (and the nuisance
regressors above) are projected out (variable projection); ``(tau, d)`` by Levenberg–Marquardt from the best of a
coarse grid of ``tau``, on a stretch of :data:`GRID_BLOCKS` fitted blocks first, then on all (at most
:data:`MAX_FIT_S` of them, whole :data:`TILE_S` tiles spread over the flight, each run from :data:`WARMUP_S` before
it). The gyro's derivative is the difference of block means, ``(W_(K+1) - W_K) / h``: a triangle of width 2h over
``W'``, matched on the model's side by a four-point stencil of its block means (equal to second order in ``f h``).
Uncertainty: the sandwich covariance with the scores summed over :data:`CHUNK_S` chunks (the residuals are
correlated in time; the analytic counterpart of a block bootstrap). It is the statistical error only: a wrench
channel's effective lag is its actuator's only to within the other actuator's share at the operating point (a
tilted rotor's thrust moves ``fx`` too), a few ms between flights and between the whole flight and its
contact-free part.

A channel is *identifiable* only when at least :data:`MIN_FIT_S` of samples were fitted, the command moved by at
least :data:`MIN_COMMAND_STD`, the lagged command moves :data:`MIN_SNR` times more than the residual, ``tau`` and
``d`` have standard errors within :data:`MAX_STD_S` (``tau``'s also within :data:`MAX_REL_STD` of itself) and ``tau``
is inside its bounds; otherwise its figures are ``None`` with the reason, never numbers.

Measured (``tests/ident/test_actuators.py``; the plant's lags 25 ms motor / 70 ms servo, not the profile's 40 / 50):
from the measured actuators fx / fy / fz / tx / ty / tz 70.2 / 68.6 / 26.0 / 24.9 / 25.7 / 69.8 ms, dead times <= 0.9
ms; from the IMU alone fx / fy / fz 69.4 / 69.1 / 25.9 ms, tx 24.1 ± 4.7, ty 26.4 ± 3.0 (+ 2.9) ms, tz not
identifiable (1.8 s of contact-free samples). On the sample flights (40 / 50 ms) the actuators route gives 48.5-50.5
ms on fx, fy, tz and 38.8-42.1 on fz, tx, ty (wind-gust's fz 35.8 ± 2.1: five seconds of a vertical command that
barely moves); the IMU route every force channel within 12 % (exp1-4dof's fz 35.4 ± 2.3, the others within 3 %), the
torques mostly not identifiable on 12 s flights, all six on 10-minute ones (ident-excitation repeated: 50.1 / 49.9 /
38.4 / 40.0 / 39.5 / 50.4 ms). Cost on a 10-minute 1 kHz flight, inside the identification: 0.08-0.15 s (actuators),
0.2-0.3 s (IMU), measured on a shared two-core machine.

Where: this module, the flight (which route, the measured actuators' route, the measured actuators between their
samples, the lags shared by channels of the same actuators); :mod:`ident.actuators_imu`, the IMU route;
:mod:`ident.lagfit`, the fit; :mod:`ident.lags`, the model and its results (:class:`ActuatorDynamics`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.flight import FlightAnalysis

from .actuators_imu import imu_route
from .lagfit import (
    CHUNK_S,
    DEAD_TIME_BOUNDS_S,
    GRID_BLOCKS,
    MAX_FIT_S,
    MAX_ITER,
    MAX_REL_STD,
    MAX_STD_S,
    MIN_COMMAND_STD,
    MIN_FIT_S,
    MIN_SNR,
    STEP_CHI2,
    STEP_REL,
    STEP_TOL_S,
    TAU_BOUNDS_S,
    TAU_GRID_S,
    TILE_S,
    WARMUP_S,
    WINDOWS_WORTH,
    LagData,
    block_means,
    block_model,
    fit_lag,
)
from .lags import CHANNELS, ActuatorDynamics, ChannelLag, lag_response

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

__all__ = [  # the lags (ident.lags) and their fit (ident.lagfit) are importable from here as before
    "CHANNELS", "CHUNK_S", "DEAD_TIME_BOUNDS_S", "FIT_RATE_HZ", "GRID_BLOCKS", "MAX_FIT_S", "MAX_ITER", "MAX_REL_STD",
    "MAX_STD_S", "MIN_COMMAND_STD", "MIN_FIT_S", "MIN_SNR", "STEP_CHI2", "STEP_REL", "STEP_TOL_S", "TAU_BOUNDS_S",
    "TAU_GRID_S", "TILE_S", "WARMUP_S", "WINDOWS_WORTH", "ActuatorDynamics", "ChannelLag", "LagData", "block_model",
    "fit_lag", "flight_actuator_dynamics", "identify_actuator_dynamics", "lag_response", "measured_between_samples",
    "measured_samples", "servo_share", "with_shared_lags",
]

FIT_RATE_HZ = 100.0
"""Hz: the rate of the block means the lags are fitted on (10 ms blocks at 1 kHz: the lags' corners, 2-7 Hz for 25-70
ms, well inside the 50 Hz Nyquist band; ``d`` is interpolated within a block)."""
START_S = 0.25
"""s: the first and last of the flight are not fitted (the lag model starts from the first command held)."""


# -- the flight ----------------------------------------------------------------------------------------------------


def flight_actuator_dynamics(flight: FlightAnalysis) -> ActuatorDynamics:
    """:func:`identify_actuator_dynamics` of the flight, once per flight (the report and the post-flight estimates
    share it)."""
    return flight.cached("ident.actuator_dynamics", lambda: identify_actuator_dynamics(flight))


def identify_actuator_dynamics(flight: FlightAnalysis) -> ActuatorDynamics:
    """The flight's command-to-wrench lag and dead time per channel (see the module docstring). Reads only what a
    vehicle logs (the identified mass, CoM and inertia for the IMU route); never truth or the plant's parameters.
    Runs with one BLAS thread: its products are thin (a few thousand rows by a few columns), where more threads only
    spin (measured: twice the CPU time for the same wall time on two cores)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _identify(flight)


def _identify(flight: FlightAnalysis) -> ActuatorDynamics:
    from ident.mass import actuator_wrench, flight_signals

    s = flight_signals(flight)
    n = len(s.t_ns)
    B = max(1, round(1.0 / (FIT_RATE_HZ * s.dt)))
    M = max(0, (n - 1) // B - 1)  # the gyro's difference needs one block beyond the last
    rate = 1.0 / (B * s.dt)
    measured = actuator_wrench(flight.log, flight.params, s)
    source = "actuators" if measured is not None else "imu"
    why = ("flight too short" if M < 8 else None) if s.wrench_source == "wrench_cmd" else \
        f"no command logged (wrench_cmd): the applied wrench is the {s.wrench_source}' own"
    if why is not None:
        chans = {ch: ChannelLag(False, None, None, None, None, float("nan"), float("nan"), 0.0, float("nan"), why)
                 for ch in CHANNELS}
        return ActuatorDynamics(source, chans, rate)
    cmd = [_blocks(s.applied[:, k], B, M) for k in range(6)]  # (M, B) each: the command's samples per block
    t_blk = (np.arange(M) * B + 0.5 * (B + 1)) * s.dt  # s from the first IMU sample: each block's centre
    edge = (t_blk >= START_S) & (t_blk <= t_blk[-1] - START_S)
    if measured is not None:
        y = block_means(measured, B, M)
        idx = np.flatnonzero(edge)
        group = np.zeros(len(idx), dtype=np.intp)
        chans = {ch: fit_lag(LagData(y[:, k], cmd[k], idx, group, s.dt)) for k, ch in enumerate(CHANNELS)}
        return ActuatorDynamics("actuators", chans, rate,
                                {"response": "measured thrusts and servo angles through the forward allocation"})
    return imu_route(flight, cmd, edge, B, M)


def _blocks(x: FloatArray, B: int, M: int) -> FloatArray:
    """(M, B): the samples ``K B + 1 … (K + 1) B`` of ``x`` (N,) per block (a view when ``x`` is contiguous)."""
    out: FloatArray = np.ascontiguousarray(x[1 : 1 + M * B]).reshape(M, B)
    return out


# -- the measured actuators between their samples --------------------------------------------------------------------

FILL_RATIO = 1.5
"""The measured actuators are filled between their samples (:func:`measured_between_samples`) when their median
interval is at least this many IMU intervals."""


def measured_samples(flight: FlightAnalysis) -> tuple[NDArray[np.int64], FloatArray] | None:
    """The logged actuators' wrench at their own stamps: ``t_ns`` (M,) and (M, 6) N, N·m body FRD about the body
    origin (the thrusts and servo angles through the forward allocation, :func:`ident.mass.actuator_wrench`'s before
    its interpolation onto the IMU stamps); ``None`` without them."""
    log = flight.log
    if "actuators" not in log or not log["actuators"].has("thrust_1", "servo_1") or len(log["actuators"]) < 2:
        return None
    from replay.blocks.allocation import Allocator

    act = log["actuators"]
    w = Allocator.from_geometry(flight.params.vehicle.rotors).forward(
        act.columns(*(f"thrust_{i}" for i in range(1, 5))), act.columns(*(f"servo_{i}" for i in range(1, 5))))
    return np.asarray(act.t_ns, dtype=np.int64), np.asarray(w, dtype=float)


def measured_between_samples(flight: FlightAnalysis, measured: FloatArray) -> tuple[FloatArray, str | None]:
    """The measured actuators' wrench on the IMU stamps, filled between its samples by the identified dynamics when
    the actuators are logged slower than the IMU (:data:`FILL_RATIO`): ``measured`` (N, 6) N, N·m body FRD, their
    linear interpolation onto the IMU stamps (:func:`ident.mass.actuator_wrench`). Returns the wrench (N, 6) and
    what was done (``None``: ``measured`` as given).

    Per identifiable channel, ``M + interp(W - M)``: ``M`` the command through the channel's identified lag and dead
    time at the IMU rate (:meth:`ActuatorDynamics.apply`), ``W`` the measured samples, the difference (the model's
    gain and offset errors, slow) interpolated linearly between them; at every measured sample it is the
    measurement. Why: the measured thrusts follow the 1 kHz command's jitter, which a 200 Hz log aliases and a
    linear interpolation cannot restore — on exp3-cargo (actuators at 200 Hz) 0.085 / 0.037 / 0.033 N RMS on fx /
    fy / fz against the 1 kHz actuators, 0.018 / 0.010 / 0.017 N filled; the post-flight estimates' human force
    error 0.070 / 0.028 / 0.031 N with a 1-4 ms lead on the truth before, 0.010 / 0.008 / 0.009 N with the
    1 kHz actuators. A channel that is not identifiable keeps the linear interpolation."""
    got = measured_samples(flight)
    dt = flight.clock.dt_s
    if got is None:
        return measured, None
    t_m, w_m = got
    if len(t_m) < 2 or float(np.median(np.diff(t_m))) * 1e-9 < FILL_RATIO * dt:
        return measured, None
    dyn = flight_actuator_dynamics(flight)
    if dyn.source != "actuators" or not dyn.identified:
        return measured, None
    from ident.mass import flight_signals

    s = flight_signals(flight)
    model = dyn.apply(s.applied, dt)
    x_i = (s.t_ns - s.t_ns[0]).astype(float)
    x_m = (t_m - s.t_ns[0]).astype(float)
    out = np.array(measured, dtype=float)
    filled = []
    for k, ch in enumerate(CHANNELS):
        if not dyn.channels[ch].identifiable:
            continue
        d = w_m[:, k] - np.interp(x_m, x_i, model[:, k])  # the model's error at the measured samples
        out[:, k] = model[:, k] + np.interp(x_i, x_m, d)
        filled.append(ch)
    if not filled:
        return measured, None
    rate = 1e9 / float(np.median(np.diff(t_m)))
    return out, (f"measured at {rate:.0f} Hz, filled between the samples by the identified lag and dead time of "
                 f"{', '.join(filled)}")


# -- a lag the flight cannot tell, from the channels driven by the same actuators ------------------------------------

SHARED_SHARE = 0.9
"""A channel is driven by one kind of actuator (the servos or the motors) when at least this share of its command's
variance goes through it (:func:`servo_share`)."""


def servo_share(command: FloatArray, rotors: Any) -> FloatArray:
    """Per wrench channel (6,), the share of the command's variance that goes through the servos: the allocation's
    linear variables ``u_i = (F_i sin θ_i, F_i cos θ_i)`` (:mod:`replay.blocks.allocation`, ``W = A u``) of the
    command ``command`` (N, 6) N, N·m body FRD; near hover ``F_i sin θ_i`` moves with the tilt θ_i (the servo's lag)
    and ``F_i cos θ_i`` with the thrust F_i (the motor's). ``rotors``: the design geometry (``vehicle.rotors``, which
    the controller is built with). NaN for a channel whose command does not move."""
    from replay.blocks.allocation import allocation_matrix

    A = allocation_matrix(rotors)
    u = np.asarray(command, dtype=float) @ np.linalg.pinv(A).T  # (N, 8): u = pinv(A) W
    out = np.full(6, np.nan)
    for c in range(6):
        servo = u[:, 0::2] @ A[c, 0::2]  # the F sin θ columns
        motor = u[:, 1::2] @ A[c, 1::2]  # the F cos θ columns
        vs, vm = float(np.var(servo)), float(np.var(motor))
        if vs + vm > 0:
            out[c] = vs / (vs + vm)
    return out


def with_shared_lags(dyn: ActuatorDynamics, command: FloatArray, rotors: Any) -> tuple[ActuatorDynamics, list[str]]:
    """``dyn`` with each channel that is not identifiable given the lag and dead time of the identifiable channels
    driven by the same actuators (:func:`servo_share` at least :data:`SHARED_SHARE`, or at most 1 - it, for both;
    their inverse-variance mean), for the post-flight residual only (the report's ``actuator_dynamics`` keep their
    ``None``), and one note per channel so given. ``command`` (N, 6) N, N·m body FRD. Why: on exp3-cargo without
    its actuators the IMU route cannot tell tz's lag (0.95 s contact-free, excitation SNR 0.8), its command then
    leads the yaw torque that acted by the servos' 50 ms and the post-flight tz led the truth by 53 ms; fx and fy,
    identified, are 99.9 % servo-driven, as is tz."""
    share = servo_share(command, rotors)
    chans = dict(dyn.channels)
    notes: list[str] = []

    def kind(k: int) -> str | None:
        if not np.isfinite(share[k]):
            return None
        return "servo" if share[k] >= SHARED_SHARE else "motor" if share[k] <= 1.0 - SHARED_SHARE else None

    for k, ch in enumerate(CHANNELS):
        lag = dyn.channels[ch]
        if lag.identifiable or kind(k) is None:
            continue
        donors = [(j, d) for j, (c, d) in enumerate(dyn.channels.items()) if c != ch and d.identifiable
                  and kind(j) == kind(k) and d.tau_s is not None and d.dead_time_s is not None]
        if not donors:
            continue
        wts = np.array([1.0 / max(d.tau_std_s or 1e-4, 1e-4) ** 2 for _, d in donors])
        tau = float(np.average([d.tau_s for _, d in donors], weights=wts))
        dead = float(np.average([d.dead_time_s for _, d in donors], weights=wts))
        names = ", ".join(CHANNELS[j] for j, _ in donors)
        why = (f"not identifiable ({lag.reason}): the lag of {names} used ({tau * 1e3:.1f} ms, dead time "
               f"{dead * 1e3:.1f} ms), the same {kind(k)}s ({100 * share[k]:.1f} % of its command through the servos)")
        chans[ch] = ChannelLag(True, tau, dead, None, None, lag.gain, lag.excitation_snr, lag.fit_s, lag.r2, why)
        notes.append(f"{ch}: {why}")
    return ActuatorDynamics(dyn.source, chans, dyn.rate_hz, dict(dyn.notes)), notes
