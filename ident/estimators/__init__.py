"""Estimators of the external and the human wrench, side by side with the paper's DOB (issue 5).

Every estimator is an adapter of ours (filterpy never appears in the API): it takes :class:`FlightInputs` (a flight
log and the parameter set) and returns an :class:`EstimatorOutput` on the IMU stamps — the external wrench
``[E_f, E_t]`` (N, 6) and the human wrench ``[f_x, f_y, f_z, t_z]`` (N, 4), body FRD, N and N·m.

=================  =================================================================================  ================
name               what                                                                               needs
=================  =================================================================================  ================
``dob``            the paper's DOB, ``replay.estimate.estimate`` (Fig. 3, Eq. 8)                       imu, wrench
``kf``             = ``kf-res-dob``: per-axis KF [v, F_e] on the residual m̄ f_imu - F_p, DOB    imu, wrench
                   bandwidth, with the rotational twin [ω, τ_e] on the gyro
``kf-res-noise``   the same, tuned from the flight's own noise levels                                 imu, wrench
``kf-vel-dob``     per-axis KF [v, F_e] on the measured velocity (world), DOB bandwidth               + pose, velocity
``kf-vel-noise``   the same, tuned from the flight's noise levels                                     + pose, velocity
``ukf``            6-DoF UKF [p, v, attitude, ω, F_e, τ_e] on IMU + pose                               + pose
``ukf-dm``         the UKF augmented with Δm (cargo weight apart from the handle force)                + pose
``momentum``       momentum-based observer (Tomić et al.)                                             + pose, velocity
``dob-id``         post-flight: the DOB's Q_t on the post-flight residual (identified mass, acting    imu, wrench
                   wrench; ``postflight.py``), causal; f_z from the force channel
``zero-phase``     post-flight: the post-flight residual, zero-phase low-passed (the best estimate,   imu, wrench
                   :mod:`ident.best`)
``kf-rts``         post-flight: RTS smoother of the per-axis KF (random-walk wrench, noise tuning)    imu, wrench
                   on the post-flight residual (``smoother.py``)
=================  =================================================================================  ================

"wrench" = ``wrench_cmd`` or ``actuators`` (the applied wrench, ``replay.estimate.applied_wrench``). The post-flight
residual: each mass segment's identified mass, CoM and inertia, the measured actuators' wrench or the command through
the identified lags (:func:`ident.estimators.postflight.residual_of`). :data:`DEFAULT_ESTIMATORS`: the paper's DOB,
the residual KF, the UKF, the momentum observer and the three post-flight estimates (together ~0.6 s on a 10-minute
1 kHz flight beside the ~10 s of the others). Fast engines by default (steady-state KF with ``lfilter``, compiled
UKF and observer loops); the filterpy / Python references are selected with ``engine=``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import replace

import numpy as np

from replay.flight import FlightAnalysis

from .base import HUMAN_CHANNELS, EstimatorError, EstimatorOutput, FlightInputs, rms_diff
from .dob import dob_estimate
from .kf import kf_estimate
from .momentum import momentum_estimate
from .postflight import dob_id_estimate, zero_phase_estimate
from .smoother import kf_rts_estimate
from .ukf import ukf_estimate

__all__ = ["DEFAULT_ESTIMATORS", "ESTIMATORS", "HUMAN_CHANNELS", "EstimatorError", "EstimatorOutput",
           "FlightInputs", "is_started", "rms_diff", "run_estimator", "start_estimator", "take_started", "warm_up"]

Runner = Callable[[FlightInputs, str], EstimatorOutput]

ESTIMATORS: dict[str, Runner] = {
    "dob": lambda inp, engine: dob_estimate(inp),
    "kf": lambda inp, engine: kf_estimate(inp, "residual", "dob", engine or "fast", name="kf"),
    "kf-res-noise": lambda inp, engine: kf_estimate(inp, "residual", "noise", engine or "fast", name="kf-res-noise"),
    "kf-vel-dob": lambda inp, engine: kf_estimate(inp, "velocity", "dob", engine or "fast", name="kf-vel-dob"),
    "kf-vel-noise": lambda inp, engine: kf_estimate(inp, "velocity", "noise", engine or "fast", name="kf-vel-noise"),
    "ukf": lambda inp, engine: ukf_estimate(inp, False, engine or "numba", name="ukf"),
    "ukf-dm": lambda inp, engine: ukf_estimate(inp, True, engine or "numba", name="ukf-dm"),
    "momentum": lambda inp, engine: momentum_estimate(inp, engine or "numba", name="momentum"),
    "dob-id": lambda inp, engine: dob_id_estimate(inp),
    "zero-phase": lambda inp, engine: zero_phase_estimate(inp),
    "kf-rts": lambda inp, engine: kf_rts_estimate(inp, engine or "fast", name="kf-rts"),
}
DEFAULT_ESTIMATORS = ("dob", "kf", "ukf", "momentum", "dob-id", "zero-phase", "kf-rts")


def run_estimator(name: str, inp: FlightInputs, engine: str = "") -> EstimatorOutput:
    """Run estimator ``name`` (a key of :data:`ESTIMATORS`) on ``inp``; ``engine`` "" = its fast engine."""
    if name not in ESTIMATORS:
        raise EstimatorError(f"unknown estimator {name!r}; choose from {', '.join(ESTIMATORS)}")
    return ESTIMATORS[name](inp, engine)


def warm_up() -> None:
    """Compile (or load from numba's cache) the compiled loops, so that timings exclude compilation."""
    from . import momentum, ukf

    momentum.warm_up()
    ukf.warm_up()


class _Started:
    """The estimators started early on one flight (:func:`start_estimator`), by name: their outputs to come."""

    def __init__(self) -> None:
        self.futures: dict[str, Future[EstimatorOutput]] = {}
        self.lock = threading.Lock()


def _started(flight: FlightAnalysis) -> _Started:
    return flight.cached("ident.estimators.started", _Started)


HUMAN_ONLY: dict[str, Runner] = {
    "ukf": lambda inp, engine: ukf_estimate(inp, False, engine or "numba", name="ukf", human_only=True),
    "ukf-dm": lambda inp, engine: ukf_estimate(inp, True, engine or "numba", name="ukf-dm", human_only=True),
}
"""The estimators that can leave their external wrench out as they run (:func:`start_estimator`'s
``human_only``); the others' is dropped once they are done."""


def start_estimator(flight: FlightAnalysis, name: str, *, human_only: bool = False) -> None:
    """Start estimator ``name`` on ``flight`` now, in a thread of its own (worth it for a compiled loop that releases
    the GIL: the UKF, ~8 s on a 10-minute 1 kHz flight, runs beside the replay and the identification instead of
    after them). The next :func:`ident.compare.compare_flight` of the flight takes its output (:func:`take_started`,
    waiting for it, its error raised there) instead of running it again. Started twice, it runs once.
    ``human_only``: its output keeps the human wrench only (an empty (0, 6) external wrench, as ``compare_flight``
    keeps it with ``keep_outputs=False``; the UKF never holds it: :data:`HUMAN_ONLY`)."""
    if name not in ESTIMATORS:
        raise EstimatorError(f"unknown estimator {name!r}; choose from {', '.join(ESTIMATORS)}")
    st = _started(flight)
    with st.lock:
        if name in st.futures:
            return
        fut: Future[EstimatorOutput] = Future()
        st.futures[name] = fut

    def run() -> None:
        if not fut.set_running_or_notify_cancel():
            return
        try:
            warm_up()  # its compiled loop loaded before its clock starts (as compare_flight does)
            inp = FlightInputs.of(flight)
            if human_only and name in HUMAN_ONLY:
                out = HUMAN_ONLY[name](inp, "")
            else:
                out = run_estimator(name, inp)
                if human_only:
                    out = replace(out, wrench=np.empty((0, 6)), extra={})
            fut.set_result(out)
        except BaseException as err:  # handed to the one who takes it
            fut.set_exception(err)

    threading.Thread(target=run, name=f"palletrone-estimator-{name}", daemon=True).start()


def is_started(flight: FlightAnalysis, name: str) -> bool:
    """Whether estimator ``name`` was started on ``flight`` (:func:`start_estimator`) and not yet taken."""
    st = _started(flight)
    with st.lock:
        return name in st.futures


def take_started(flight: FlightAnalysis, name: str) -> EstimatorOutput | None:
    """The output of estimator ``name`` started on ``flight`` (waiting for it; its error raised here), handed over
    once (the flight keeps no reference to it); ``None`` when it was not started."""
    st = _started(flight)
    with st.lock:
        fut = st.futures.pop(name, None)
    return None if fut is None else fut.result()
