"""``palletrone-ident compare``: the paper's DOB against the estimators a reviewer would name, on the same flight.

    palletrone-ident compare [LOG] [--topics F] [--profile P] [--set K=V ...]
                             [--estimators dob,kf,ukf,momentum,dob-id,zero-phase,kf-rts]
                             [--json] [-o OUT.parquet] [--ignore-quality] [--debug]

Without LOG the bundled default flight is compared. Estimators: see :mod:`ident.estimators` (``dob``, ``kf``,
``kf-res-noise``, ``kf-vel-dob``, ``kf-vel-noise``, ``ukf``, ``ukf-dm``, ``momentum``, and the post-flight ``dob-id``,
``zero-phase``, ``kf-rts``; the default set is :data:`ident.estimators.DEFAULT_ESTIMATORS`). An estimator whose input
stream is missing gets an ``error`` naming the stream; the others still run. An ``imu`` with a degenerate time base (one
sample, every stamp equal, reversed, under 1 s) and a log failing a unit/frame quality check are refused with our
error, as ``palletrone-ident`` does (:mod:`ident.gate`; ``--ignore-quality`` runs the latter anyway).

Per estimator and channel (``fx``, ``fy``, ``fz`` N, ``tz`` N·m; body FRD; the human wrench of Eq. 8) the report
gives, over the flight after ``settle_s`` (0.5 s, the filters' start-up):

* ``rmse_N`` / ``rmse_Nm`` against ``human_wrench_truth`` (held onto the IMU stamps by linear interpolation), when
  the log has it (``"truth": true``);
* ``lag_s``: the delay of the estimate behind the truth at the cross-correlation peak (±0.5 s) of their rates
  (50 ms moving averages differentiated), for channels the truth moves (std >= 0.5 N / 0.1 N·m);
* ``bias_N`` / ``bias_Nm``: the mean estimate with cargo on board and no contact (``None`` when the flight has no
  such stretch); ``bias_no_contact_N`` / ``_Nm``: the same over every contact-free stretch;
* ``noise_N`` / ``noise_Nm``: the std of the estimate above 5 Hz (4th-order Butterworth, zero-phase) in the
  contact-free stretches;
* ``false_force_loading_N`` / ``_Nm``: the largest |estimate - truth| (|estimate| without truth) within 2 s after
  a cargo loading event;
* ``us_per_sample``: the estimator's own wall time per IMU sample (numba loops compiled before timing);
* ``flagged``: the fractions of those samples the estimator flags itself (the post-flight estimates:
  ``extra['edge']``, a smoother's start-up at either end; ``extra['cargo_event']``, within 0.5 s of a mass segment
  boundary, where the mass is changing; ``any``: either), ``None`` for one that flags nothing; ``rmse_unflagged_N`` /
  ``_Nm``: the RMSE over the samples it does not flag. ``rmse_N`` / ``_Nm`` are over *every* sample after
  ``settle_s``, flagged ones included, the same samples for every estimator.

``mass_what_if``: how much of the on-board estimate's error the mass mismatch explains
(:func:`ident.estimators.postflight.mass_what_if`, its ``definition`` in the key): the ``dob`` estimate against the
same DOB with each mass segment's identified mass, CoM and inertia, nothing else changed — ``rms_N`` / ``_Nm`` their
RMS difference (no truth needed), with truth ``rmse_onboard_*``, ``rmse_corrected_*`` and ``explained`` = 1 -
rmse_corrected² / rmse_onboard² per channel; the same per mass segment (``segments``). ``None`` without ``dob``.

``best``: the best post-flight estimate (:mod:`ident.best`: ``estimator``, ``label``, ``rule``), the one the review
shows beside the DOB and ``palletrone-ident`` takes its push statistics from. ``warnings`` include what the
post-flight estimates say about their limits (a segment whose identified mass was uncertain and fell back to the
nominal, static offsets that could not be removed), once for every estimator saying it.

No contact: the truth's force < 0.3 N and torque < 0.1 N·m, 0.5 s away from any contact; without truth,
``ident.mass.quiet_mask`` on the DOB. Cargo: ``mass_truth`` (> m̄ + 0.1 kg; loading = a step up of >= 0.3 kg); without
it, the mass segments of ``ident.mass.identify_mass``. ``agreement``: every estimator's RMS difference from the
DOB (the reference) per channel — the comparison that remains when the log has no truth.

``events``: the flight's one event timeline (:mod:`ident.events`: contacts, cargo events, disturbances), the same
object ``palletrone-ident`` reports and the review shows; ``disturbances`` is its list of stretches where the
external wrench is not one a person at the handle makes — a force without the moment about the CoM that ᴮp_h would
give it (Eq. 2), e.g. a gust at the CoM, a tether, a cargo weight being set down, or a vertical force at the CoM that
reverted within a few seconds (see :mod:`ident.events` for the rules).

``disturbance_score``: when the log has ``external_wrench_truth`` (a simulated flight: every force the simulator
applies apart from the person's at the handle, cargo excluded), the disturbance list scored against it
(:func:`ident.score.score_disturbances`): a *true span* is a stretch where the external force is at least 3 N for at
least 0.3 s (from 0.5 s on, the detector's thresholds); a flagged span matching a true span (overlapping it widened by
0.2 s) is a true positive, else a false alarm; ``precision`` = true positives / flagged spans (``None`` when none was
flagged), ``recall`` = true spans hit / true spans (``None`` when the truth has none), with the counts
(``true_spans``, ``flagged``, ``true_positives``, ``false_alarms``, ``hits``, ``misses``), the true spans and the rule.
``None`` when the log has no such truth.

The result is typed: :class:`ComparisonReport` (one :class:`EstimatorFigures` per estimator); its
:meth:`~ComparisonReport.to_json` is the ``--json`` object, made strict JSON only at the command line's edge
(:func:`palletrone_logs.clikit.jsonable`).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy import fft as sp_fft
from scipy import signal
from scipy.ndimage import uniform_filter1d

from palletrone_logs import FlightLog, clikit, load
from palletrone_logs.clikit import jsonable as jsonable  # re-exported: the one JSON-safety function
from palletrone_logs.errors import PalletroneError
from palletrone_logs.samples import default_flight
from replay.flight import FlightAnalysis
from replay.params import Params, load_params

from .best import BEST_ESTIMATOR, best_label
from .estimators import (
    DEFAULT_ESTIMATORS,
    ESTIMATORS,
    HUMAN_CHANNELS,
    EstimatorError,
    EstimatorOutput,
    FlightInputs,
    is_started,
    rms_diff,
    run_estimator,
    take_started,
    warm_up,
)
from .estimators.postflight import MassWhatIf, mass_what_if
from .events import Disturbance, EventTimeline, flight_events
from .events import dilate as _dilate
from .score import DisturbanceScore, disturbance_score

PROG = "palletrone-ident compare"
FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
FORCES = ("fx", "fy", "fz")
SETTLE_S = 0.5
CONTACT_FORCE_N, CONTACT_TORQUE_NM, CONTACT_GUARD_S = 0.3, 0.1, 0.5
LAG_MAX_S, LAG_SMOOTH_S = 0.5, 0.05
NOISE_HZ = 5.0
LOADING_WINDOW_S = 2.0
FLAGS = ("edge", "cargo_event")
"""The per-sample flags an estimator's ``extra`` may carry (1 = flagged): the figures count them (``flagged``)."""
BEST_RULE = ("the zero-phase post-flight estimate for every flight (ident.best): the better smoother on most flights "
             "measured, no lag, a third of kf-rts's cost")

Channels = dict[str, float | None]
"""A figure per channel: ``fx``, ``fy``, ``fz`` (N) or ``tz`` (N·m), body FRD; ``None`` where not computed."""


def _none(channels: Sequence[str]) -> Channels:
    return dict.fromkeys(channels)


@dataclass
class EstimatorFigures:
    """One estimator's figures (see the module docstring; each per channel, ``None`` where not computed). ``error``:
    why the estimator could not run (then only ``rmse_*``, ``lag_s``, ``bias_N``/``_Nm``, ``noise_*`` and
    ``us_per_sample`` are reported, all ``None``). ``false_force_loading_*``: ``None`` when the flight has no cargo
    loading; ``seconds``: the estimator's wall time; ``notes``: how it was set up."""

    error: str | None = None
    rmse_N: Channels = field(default_factory=lambda: _none(FORCES))
    rmse_Nm: Channels = field(default_factory=lambda: _none(("tz",)))
    lag_s: Channels = field(default_factory=lambda: _none(HUMAN_CHANNELS))
    bias_N: Channels = field(default_factory=lambda: _none(FORCES))
    bias_Nm: Channels = field(default_factory=lambda: _none(("tz",)))
    bias_no_contact_N: Channels = field(default_factory=lambda: _none(FORCES))
    bias_no_contact_Nm: Channels = field(default_factory=lambda: _none(("tz",)))
    noise_N: Channels = field(default_factory=lambda: _none(FORCES))
    noise_Nm: Channels = field(default_factory=lambda: _none(("tz",)))
    false_force_loading_N: Channels | None = None
    false_force_loading_Nm: Channels | None = None
    us_per_sample: float | None = None
    seconds: float | None = None
    notes: dict[str, object] = field(default_factory=dict)
    flagged: dict[str, float] | None = None
    rmse_unflagged_N: Channels | None = None
    rmse_unflagged_Nm: Channels | None = None

    def to_json(self) -> dict[str, Any]:
        """The estimator's object in ``estimators`` of ``compare --json``."""
        out: dict[str, Any] = {"error": self.error, "rmse_N": dict(self.rmse_N), "rmse_Nm": dict(self.rmse_Nm),
                               "lag_s": dict(self.lag_s), "bias_N": dict(self.bias_N), "bias_Nm": dict(self.bias_Nm)}
        if self.error is not None:
            out.update(noise_N=dict(self.noise_N), noise_Nm=dict(self.noise_Nm), us_per_sample=self.us_per_sample)
            return out
        ffl_n, ffl_nm = self.false_force_loading_N, self.false_force_loading_Nm
        out.update(bias_no_contact_N=dict(self.bias_no_contact_N), bias_no_contact_Nm=dict(self.bias_no_contact_Nm),
                   noise_N=dict(self.noise_N), noise_Nm=dict(self.noise_Nm),
                   false_force_loading_N=None if ffl_n is None else dict(ffl_n),
                   false_force_loading_Nm=None if ffl_nm is None else dict(ffl_nm),
                   us_per_sample=self.us_per_sample, seconds=self.seconds, notes=dict(self.notes),
                   flagged=None if self.flagged is None else dict(self.flagged),
                   rmse_unflagged_N=None if self.rmse_unflagged_N is None else dict(self.rmse_unflagged_N),
                   rmse_unflagged_Nm=None if self.rmse_unflagged_Nm is None else dict(self.rmse_unflagged_Nm))
        return out


@dataclass
class Agreement:
    """Every estimator's RMS difference from the ``reference`` (the DOB when it ran): name -> (forces N, torque N·m)."""

    reference: str
    rms_diff: dict[str, tuple[Channels, Channels]] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        per = {n: {"rms_diff_N": dict(f), "rms_diff_Nm": dict(t)} for n, (f, t) in self.rms_diff.items()}
        return {"reference": self.reference, "estimators": per}


@dataclass
class CargoSummary:
    """Where the cargo was known from (``mass_truth``, ``identified`` or ``none``), the seconds it was on board and
    its loading events (s from the first IMU sample)."""

    source: str
    on_board_s: float
    loading_events_s: list[float]

    def to_json(self) -> dict[str, Any]:
        return {"source": self.source, "on_board_s": self.on_board_s, "loading_events_s": list(self.loading_events_s)}


@dataclass
class ComparisonReport:
    """The comparison of one flight (see the module docstring). ``events`` is ``None`` when no estimator could run:
    then only ``file``, ``estimators`` (their errors), ``compile_s``, ``settle_s`` and ``warnings`` are reported."""

    file: str
    estimators: dict[str, EstimatorFigures]
    compile_s: float
    settle_s: float
    warnings: list[str]
    truth: bool = False
    events: EventTimeline | None = None
    agreement: Agreement | None = None
    samples: int | None = None
    duration_s: float | None = None
    wrench_source: str | None = None
    contact_source: str | None = None
    no_contact_s: float | None = None
    cargo: CargoSummary | None = None
    disturbance_score: DisturbanceScore | None = None
    best: dict[str, str] | None = None
    mass_what_if: MassWhatIf | None = None

    @property
    def disturbances(self) -> list[Disturbance]:
        """The event timeline's disturbances (none when nothing ran)."""
        return [] if self.events is None else list(self.events.disturbances)

    def to_json(self) -> dict[str, Any]:
        """The ``compare --json`` object (README: ``truth``, ``estimators``, ``disturbances``, ``events``, …)."""
        out: dict[str, Any] = {"file": self.file, "truth": self.truth,
                               "estimators": {n: e.to_json() for n, e in self.estimators.items()},
                               "disturbances": [], "disturbance_score": None, "compile_s": self.compile_s,
                               "settle_s": self.settle_s}
        if self.events is None:
            out["warnings"] = list(self.warnings)
            return out
        if self.agreement is not None:
            out["agreement"] = self.agreement.to_json()
        timeline = self.events.to_json()
        out["events"] = timeline
        out["disturbances"] = timeline["disturbances"]
        out["disturbance_score"] = None if self.disturbance_score is None else self.disturbance_score.to_json()
        out.update({"samples": self.samples, "duration_s": self.duration_s, "wrench_source": self.wrench_source,
                    "contact_source": self.contact_source, "no_contact_s": self.no_contact_s,
                    "cargo": None if self.cargo is None else self.cargo.to_json(),
                    "best": None if self.best is None else dict(self.best),
                    "mass_what_if": None if self.mass_what_if is None else self.mass_what_if.to_json(),
                    "warnings": list(self.warnings)})
        return out


@dataclass
class CompareResult:
    """``summary``: the typed report; ``report``: its ``--json`` dict (see the module docstring). ``series``: one row
    per IMU sample, ``t_ns`` and ``<name>_fx``, ``<name>_fy``, ``<name>_fz`` (N), ``<name>_tz`` (N·m) per requested
    estimator (NaN for one that could not run), ``truth_*`` when the log has the truth; body FRD. ``outputs``: the
    estimators' own outputs."""

    summary: ComparisonReport
    series: pd.DataFrame
    outputs: dict[str, EstimatorOutput] = field(default_factory=dict)

    @property
    def report(self) -> dict[str, Any]:
        """``summary.to_json()`` (a new dict at each access)."""
        return self.summary.to_json()


# -- helpers -----------------------------------------------------------------------------------------------------------


def _f(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _per_channel(values: FloatArray, channels: Sequence[str]) -> dict[str, float | None]:
    return {c: _f(v) for c, v in zip(channels, values, strict=True)}


def _split(values: FloatArray) -> tuple[dict[str, float | None], dict[str, float | None]]:
    """(4,) fx fy fz tz -> ({fx, fy, fz}, {tz})."""
    return _per_channel(values[:3], FORCES), _per_channel(values[3:], ("tz",))


def _masked_mean(x: FloatArray, mask: BoolArray, min_n: int) -> FloatArray:
    if mask.sum() < min_n:
        return np.full(x.shape[1], np.nan)
    # a column at a time: no (N, k) gather beside the estimators' outputs (the review's peak memory, issue 12)
    out: FloatArray = np.array([x[:, j][mask].mean() for j in range(x.shape[1])])
    return out


def _lag_rates(x: FloatArray, dt: float) -> FloatArray:
    """The rate of ``x`` (N,) smoothed over LAG_SMOOTH_S: what :class:`_Lags` correlates (the peak is not a slow
    pulse's)."""
    k = max(1, round(LAG_SMOOTH_S / dt))
    out: FloatArray = np.gradient(uniform_filter1d(x, k, mode="nearest"))
    return out


class _Lags:
    """The lag of each estimate behind one truth channel (N,): the cross-correlation of the smoothed rates at its peak
    within ±LAG_MAX_S. The truth's transform is taken once for every estimator, and the correlation only for the
    lags searched: a circular correlation of length >= N + L has no wrap-around at |lag| <= L, so it equals
    ``scipy.signal.correlate(a, b, "full")`` there (the test compares the two)."""

    def __init__(self, truth: FloatArray, dt: float) -> None:
        self.dt, self.max_lag = dt, round(LAG_MAX_S / dt)
        b = _lag_rates(truth, dt)
        self.n = len(b)
        self.nfft = sp_fft.next_fast_len(self.n + self.max_lag + 1, real=True)
        ok = bool(np.all(np.isfinite(b))) and self.n >= 10
        self.B = np.conj(sp_fft.rfft(b, self.nfft)) if ok else None

    def lag(self, est: FloatArray) -> float:
        """s, the shift of ``est`` (N,) behind the truth."""
        a = _lag_rates(est, self.dt)
        if self.B is None or not np.all(np.isfinite(a)) or len(a) != self.n:
            return float("nan")
        c = sp_fft.irfft(sp_fft.rfft(a, self.nfft) * self.B, self.nfft)
        L = min(self.max_lag, self.n - 1)
        window = np.concatenate([c[self.nfft - L :], c[: L + 1]])  # lags -L … L, ascending (scipy's order)
        return float((int(np.argmax(window)) - L) * self.dt)


def _highpass_std(x: FloatArray, mask: BoolArray, fs: float, min_n: int) -> FloatArray:
    if mask.sum() < min_n or fs <= 4 * NOISE_HZ or len(x) < 64:
        return np.full(x.shape[1], np.nan)
    sos = signal.butter(4, NOISE_HZ, "highpass", fs=fs, output="sos")
    out: FloatArray = np.empty(x.shape[1])
    for j in range(x.shape[1]):  # a column at a time: the filter's padded copies are of one channel (~4x less memory)
        out[j] = signal.sosfiltfilt(sos, np.nan_to_num(x[:, j]))[mask].std()
    return out


# -- contact, cargo ----------------------------------------------------------------------------------------------------


def _truth(log: FlightLog, t: NDArray[np.int64]) -> FloatArray | None:
    if "human_wrench_truth" not in log:
        return None
    s = log["human_wrench_truth"]
    if not s.has(*HUMAN_CHANNELS) or len(s) < 2:
        return None
    st = np.asarray(s.t_ns)
    return np.column_stack([np.interp(t, st, s[c]) for c in HUMAN_CHANNELS])


def _cargo(log: FlightLog, params: Params, inp: FlightInputs, t_s: FloatArray,
           warnings: list[str]) -> tuple[BoolArray, list[float], str]:
    """(cargo on board (N,), loading event times s, source)."""
    m_bar = params.nominal.mass
    if "mass_truth" in log and log["mass_truth"].has("mass") and len(log["mass_truth"]):
        s = log["mass_truth"]
        st, m = np.asarray(s.t_ns), s["mass"]
        idx = np.clip(np.searchsorted(st, inp.t_ns, side="right") - 1, 0, len(st) - 1)
        steps = np.flatnonzero(np.diff(m) >= 0.3)
        loads = [float((st[i + 1] - inp.t_ns[0]) * 1e-9) for i in steps]
        return m[idx] > m_bar + 0.1, loads, "mass_truth"
    try:
        from .mass import flight_mass

        res = flight_mass(inp.flight)  # the identification's own segments (computed once per flight)
    except (PalletroneError, ValueError, np.linalg.LinAlgError) as err:
        warnings.append(f"cargo unknown (mass identification failed: {err})")
        return np.zeros(len(t_s), dtype=bool), [], "none"
    cargo = np.zeros(len(t_s), dtype=bool)
    events: list[float] = []
    prev = None
    for seg in res.segments:
        inside = (t_s >= seg.t_start_s) & (t_s <= seg.t_end_s)
        cargo |= inside & (seg.mass_kg > m_bar + 0.3)
        if prev is not None and seg.mass_kg - prev >= 0.3:
            events.append(float(seg.t_start_s))
        prev = seg.mass_kg
    return cargo, events, "identified"


def _no_contact(truth: FloatArray | None, dob: EstimatorOutput | None, inp: FlightInputs) -> tuple[BoolArray, str]:
    guard = round(CONTACT_GUARD_S / inp.dt)
    if truth is not None:
        busy = (np.linalg.norm(truth[:, :3], axis=1) > CONTACT_FORCE_N) | (np.abs(truth[:, 3]) > CONTACT_TORQUE_NM)
        return ~_dilate(busy, guard), "truth"
    if dob is None:
        return np.zeros(inp.n, dtype=bool), "none"
    from .mass import flight_signals, quiet_mask

    # the flight's own DOB signals (the same mask as the identification's and the event timeline's, computed once)
    return quiet_mask(flight_signals(inp.flight), inp.handle_arm, 1.5, 0.5), "dob"


# -- the comparison ----------------------------------------------------------------------------------------------------


def compare_flight(log: FlightLog | FlightAnalysis, params: Params | None,
                   estimators: Sequence[str] = DEFAULT_ESTIMATORS, *,
                   settle_s: float = SETTLE_S, ignore_quality: bool = False,
                   quality_checked: bool = False, keep_outputs: bool = True,
                   what_if: bool = True) -> CompareResult:
    """Run ``estimators`` on ``log`` and compare them (see the module docstring for every figure).

    ``what_if=False``: without the :attr:`ComparisonReport.mass_what_if` figure (``null``; the review does not show it:
    ~0.8 s and ~90 MB less on a 10-minute 1 kHz flight).

    ``keep_outputs=False``: of each estimator's output keep only its human wrench (what the figures and the series
    need), its external wrench and extra series freed before the next estimator runs (the review's memory).

    A degenerate ``imu`` time base, or a log failing a unit/frame quality check (unless ``ignore_quality``: then the
    failed checks are warnings of the report), is refused with our error (:func:`ident.gate.check_inputs`;
    ``quality_checked``: the caller has gated the log already). ``log`` may be the flight's
    :class:`~replay.flight.FlightAnalysis` (its one replay, cleaning and mass segments are then shared)."""
    from .gate import check_inputs

    names = list(dict.fromkeys(estimators))
    unknown = [e for e in names if e not in ESTIMATORS]
    if unknown or not names:
        raise EstimatorError(f"unknown estimator(s) {', '.join(map(repr, unknown)) or '(none given)'}; choose from "
                             f"{', '.join(ESTIMATORS)}")
    flight = FlightAnalysis.of(log, params)
    warnings: list[str] = check_inputs(flight.raw, flight.profile, "the estimator comparison",
                                       ignore_quality=ignore_quality, quality_checked=quality_checked)
    # the flight's one cleaning (a stream whose stamps are all equal or reversed is left out, and the estimators
    # needing it say so) and its clock, each with a warning
    warnings += flight.warnings
    log, params = flight.log, flight.params
    inp = FlightInputs.of(flight)  # shared with an estimator started early (start_estimator)
    t0 = time.perf_counter()
    warm_up()
    compile_s = time.perf_counter() - t0
    outputs: dict[str, EstimatorOutput] = {}
    errors: dict[str, str] = {}
    flags: dict[str, dict[str, BoolArray]] = {}  # per estimator, its own flags (kept when its extras are not)
    said: dict[str, list[str]] = {}  # warning -> the estimators saying it
    # an estimator started early (the review's UKF) is taken last: the others run while it finishes
    order = sorted(names, key=lambda n: is_started(flight, n))
    for name in order:
        try:
            taken = take_started(flight, name)
            out = taken if taken is not None else run_estimator(name, inp)
            flags[name] = {k: np.asarray(out.extra[k]) > 0 for k in FLAGS
                           if k in out.extra and len(out.extra[k]) == len(out.t_ns)}
            w = out.notes.get("warnings")
            for msg in (w if isinstance(w, list) else []):
                said.setdefault(str(msg), []).append(name)
            if not keep_outputs:
                out = EstimatorOutput(out.name, out.t_ns, np.empty((0, 6)), out.human, out.seconds, {}, out.notes)
            outputs[name] = out
            del out
        except (PalletroneError, ValueError, np.linalg.LinAlgError) as err:
            errors[name] = str(err) if isinstance(err, PalletroneError) else f"{name} failed: {err}"
    outputs = {n: outputs[n] for n in names if n in outputs}  # in the order asked for, whatever the order run
    if not outputs:  # nothing ran (e.g. no usable imu): the errors are the report
        failed = ComparisonReport(inp.source, {n: EstimatorFigures(error=errors[n]) for n in names}, compile_s,
                                  settle_s, warnings)
        return CompareResult(failed, pd.DataFrame({"t_ns": np.zeros(0, dtype=np.int64)}), outputs)

    inp.release_pose()  # every estimator has run: the figures below need none of the pose inputs
    warnings += [f"{msg} ({', '.join(who)})" for msg, who in said.items()]
    t = inp.t_ns
    t_s = (t - t[0]) * 1e-9
    dt, fs = inp.dt, 1.0 / inp.dt
    truth = _truth(log, t)
    dob = outputs.get("dob")
    if dob is None and truth is None:
        try:
            dob = run_estimator("dob", inp)
        except (PalletroneError, ValueError) as err:
            warnings.append(f"no DOB for the contact-free stretches: {err}")
    quiet, contact_source = _no_contact(truth, dob, inp)
    cargo, events, cargo_source = _cargo(log, params, inp, t_s, warnings)
    valid = t_s >= settle_s
    nc = quiet & valid
    min_n = max(2, round(0.2 / dt))

    # each estimator's lag behind the truth, a channel at a time: one truth transform held at once (4 would be
    # ~35 MB more for 10 minutes at 1 kHz, beside every estimate: the review's peak memory, issue 12)
    lags: dict[str, list[float]] = {name: [] for name in names if name not in errors}
    if truth is not None:
        for j in range(4):
            moving = np.std(truth[valid, j]) >= (0.5 if j < 3 else 0.1)
            finder = _Lags(np.ascontiguousarray(truth[valid, j]), dt) if moving else None
            for name, got in lags.items():
                got.append(finder.lag(np.ascontiguousarray(outputs[name].human[valid, j])) if finder is not None
                           else float("nan"))
            del finder
    per: dict[str, EstimatorFigures] = {}
    for name in names:
        if name in errors:
            per[name] = EstimatorFigures(error=errors[name])
            continue
        o = outputs[name]
        h = o.human
        fig = EstimatorFigures(us_per_sample=o.us_per_sample, seconds=o.seconds, notes=o.notes)
        if truth is not None:
            fig.rmse_N, fig.rmse_Nm = _split(rms_diff(h, truth, valid))
            fig.lag_s = _per_channel(np.array(lags[name]), HUMAN_CHANNELS)
        fig.bias_N, fig.bias_Nm = _split(_masked_mean(h, nc & cargo, min_n))
        fig.bias_no_contact_N, fig.bias_no_contact_Nm = _split(_masked_mean(h, nc, min_n))
        fig.noise_N, fig.noise_Nm = _split(_highpass_std(h, nc, fs, min_n))
        own = flags.get(name, {})
        if own:
            fig.flagged = {k: float(np.mean(m[valid])) for k, m in own.items()}
            anyf = np.logical_or.reduce(list(own.values()))
            fig.flagged["any"] = float(np.mean(anyf[valid]))
            if truth is not None:
                keep = valid & ~anyf
                fig.rmse_unflagged_N, fig.rmse_unflagged_Nm = _split(rms_diff(h, truth, keep))
        if events:
            peaks = np.zeros(4)
            for e in events:  # each loading window's rows only: no (N, 4) difference of the whole flight
                a, b = np.searchsorted(t_s, e, side="left"), np.searchsorted(t_s, e + LOADING_WINDOW_S, side="right")
                if b > a:
                    ref = h[a:b] - truth[a:b] if truth is not None else h[a:b]
                    peaks = np.maximum(peaks, np.abs(ref).max(axis=0))
            fig.false_force_loading_N, fig.false_force_loading_Nm = _split(peaks)
        per[name] = fig

    ref_name = "dob" if "dob" in outputs else next(iter(outputs))
    agreement = Agreement(ref_name)
    for name, o in outputs.items():
        if name == ref_name:
            continue
        agreement.rms_diff[name] = _split(rms_diff(o.human, outputs[ref_name].human, valid))
    # the flight's one event timeline (ident.events): the same contacts, cargo events and disturbances as
    # palletrone-ident's and the review's; its disturbances scored against the external wrench's truth, if any
    timeline = flight_events(flight)
    mass_fig: MassWhatIf | None = None
    if dob is not None and what_if:  # the on-board DOB with the identified model (ident.estimators.postflight)
        try:
            mass_fig = mass_what_if(flight, dob.human, truth, valid)
        except (PalletroneError, ValueError, np.linalg.LinAlgError) as err:
            warnings.append(f"no mass what-if: {err}")
    summary = ComparisonReport(
        inp.source, per, compile_s, settle_s, warnings, truth=truth is not None, events=timeline,
        agreement=agreement, samples=len(t), duration_s=float(t_s[-1]), wrench_source=inp.wrench_source,
        contact_source=contact_source, no_contact_s=float(nc.sum() * dt),
        cargo=CargoSummary(cargo_source, float(cargo.sum() * dt), events),
        disturbance_score=disturbance_score(log, t, timeline.disturbances),
        best={"estimator": BEST_ESTIMATOR, "label": best_label(), "rule": BEST_RULE},
        mass_what_if=mass_fig)

    del inp  # its signals on the IMU stamps (~0.15 GB on a 10-minute 1 kHz flight) are not needed any more
    cols: dict[str, Any] = {"t_ns": t}
    for name in names:
        h = outputs[name].human if name in outputs else np.full((len(t), 4), np.nan)
        for j, c in enumerate(HUMAN_CHANNELS):
            cols[f"{name}_{c}"] = h[:, j]
    if truth is not None:
        for j, c in enumerate(HUMAN_CHANNELS):
            cols[f"truth_{c}"] = truth[:, j]
    # the table's columns are the estimates themselves (views): not a second copy of every estimate
    return CompareResult(summary, pd.DataFrame(cols, copy=False), outputs)


# -- command line ------------------------------------------------------------------------------------------------------


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def format_report(rep: dict[str, Any]) -> str:
    """The text report: one line per estimator, then the disturbances and their score against the truth."""
    lines = [f"{rep['file']}: {rep.get('samples', 0)} samples, {_fmt(rep.get('duration_s'), '.1f')} s, truth "
             f"{'yes' if rep['truth'] else 'no'}, applied wrench from {rep.get('wrench_source', '-')}"]
    head = "  {:<13} {:>22} {:>8} {:>22} {:>22} {:>8}".format(
        "estimator", "RMSE fx/fy/fz N", "tz N·m", "lag fx/fy/fz/tz ms", "bias cargo fx/fy/fz N", "µs/samp")
    lines.append(head)
    agree = rep.get("agreement", {}).get("estimators", {})
    for name, e in rep["estimators"].items():
        if e.get("error"):
            lines.append(f"  {name:<13} error: {e['error']}")
            continue
        rm = "/".join(_fmt(e["rmse_N"][c]) for c in FORCES)
        lag = "/".join(_fmt(None if e["lag_s"][c] is None else 1e3 * e["lag_s"][c], ".0f") for c in HUMAN_CHANNELS)
        bias = "/".join(_fmt(e["bias_N"][c]) for c in FORCES)
        line = f"  {name:<13} {rm:>22} {_fmt(e['rmse_Nm']['tz']):>8} {lag:>22} {bias:>22} " \
               f"{_fmt(e['us_per_sample'], '.2f'):>8}"
        if not rep["truth"] and name in agree:
            line += "  vs " + rep["agreement"]["reference"] + " " + "/".join(
                _fmt(agree[name]["rms_diff_N"][c]) for c in FORCES) + " N"
        lines.append(line)
    flagged = [f"{name} {100 * e['flagged']['any']:.1f} %" for name, e in rep["estimators"].items()
               if not e.get("error") and e.get("flagged")]
    if flagged:
        lines.append("  flagged by the estimator itself (edges, cargo events; in the RMSE, rmse_unflagged_* without): "
                     + ", ".join(flagged))
    best = rep.get("best")
    if best and best["estimator"] in rep["estimators"]:
        lines.append(f"  best post-flight estimate: {best['estimator']} (the review's and palletrone-ident's)")
    wi = rep.get("mass_what_if")
    if wi:
        line = ("  mass mismatch (the on-board DOB with the identified mass, CoM, inertia): changes it by "
                + "/".join(_fmt(wi["rms_N"][c]) for c in FORCES) + f" N, {_fmt(wi['rms_Nm']['tz'])} N·m RMS")
        if wi["explained"] is not None:
            line += ("; explains " + "/".join(_fmt(None if wi["explained"][c] is None else 100 * wi["explained"][c],
                                                   ".0f") for c in HUMAN_CHANNELS)
                     + " % of its squared error (fx/fy/fz/tz)")
        lines.append(line)
        for sg in wi["segments"] if len(wi["segments"]) > 1 else []:
            lines.append(f"    segment {sg['t_start_s']:.1f}-{sg['t_end_s']:.1f} s ({sg['mass_kg']:.2f} kg): "
                         + "/".join(_fmt(sg["rms_N"][c]) for c in FORCES) + " N" + (
                             "" if sg["explained"] is None else ", explains " + "/".join(
                                 _fmt(None if sg["explained"][c] is None else 100 * sg["explained"][c], ".0f")
                                 for c in HUMAN_CHANNELS) + " %"))
    for d in rep["disturbances"]:
        lines.append(f"  disturbance {d['t_start_s']:.2f}-{d['t_end_s']:.2f} s: {d['peak_force_N']:.1f} N, torque "
                     f"seen {100 * d['torque_seen_fraction']:.0f} % of the handle moment ({d['reason']})")
    score = rep.get("disturbance_score")
    if score is not None:
        flags = (f"{score['true_positives']} of {score['flagged']} flagged spans true, {score['false_alarms']} false "
                 f"alarms" if score["flagged"] else "nothing flagged")
        found = (f"{score['hits']} of {score['true_spans']} true spans found, {score['misses']} missed"
                 if score["true_spans"] else "no true span")
        lines.append(f"  disturbances vs external_wrench_truth: precision {_fmt(score['precision'])} ({flags}), "
                     f"recall {_fmt(score['recall'])} ({found})")
    ev = rep.get("cargo", {}).get("loading_events_s") or []
    if ev:
        lines.append("  cargo loading at " + ", ".join(f"{e:.2f} s" for e in ev) + f" ({rep['cargo']['source']})")
    for w in rep.get("warnings", []):
        lines.append(f"  warning: {w}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Compare the DOB with Kalman, UKF and momentum estimators.")
    p.add_argument("log", nargs="?", help="flight log (default: the bundled sample flight)")
    p.add_argument("--topics", metavar="FILE", help="TOML topic map")
    p.add_argument("--profile", default="paper", help="parameter profile (the controller's nominal values)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--estimators", default=",".join(DEFAULT_ESTIMATORS),
                   help=f"comma-separated, from {', '.join(ESTIMATORS)} (default {','.join(DEFAULT_ESTIMATORS)})")
    p.add_argument("--json", action="store_true", help="the report as JSON")
    p.add_argument("-o", "--output", metavar="OUT.parquet", help="every estimator's time series")

    clikit.add_ignore_quality(p)
    clikit.add_debug(p)
    return p


def handle(args: argparse.Namespace) -> int:
    from palletrone_logs.errors import OutputError
    from palletrone_logs.outputs import check_output
    from palletrone_logs.tabular import write_parquet
    from palletrone_logs.writers import atomic_path

    names = [s.strip() for s in args.estimators.split(",") if s.strip()]
    target = Path(args.output) if args.output else None
    if target is not None and target.suffix.lower() != ".parquet":
        raise OutputError(target, "compare writes .parquet")
    path = Path(args.log) if args.log else default_flight()
    inputs = [path, args.topics, args.profile]
    if target is not None:  # before the work: never a directory, never the input itself
        check_output(target, inputs=inputs)
    params = load_params(args.profile, args.set)
    res = compare_flight(load(path, args.topics), params, names, ignore_quality=args.ignore_quality)
    rep = clikit.jsonable(res.summary.to_json())  # NaN (not computed) as None: "-" in text, null in JSON
    if target is not None:
        with atomic_path(target, inputs=inputs) as tmp:
            write_parquet(res.series, tmp)
        print(f"wrote {target}: {len(res.series)} rows, {len(res.series.columns)} columns",
              file=sys.stderr if args.json else sys.stdout)
    print(clikit.dumps(rep) if args.json else format_report(rep))
    return clikit.EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    return clikit.run(PROG, build_parser(), handle, argv)


if __name__ == "__main__":
    sys.exit(main())
