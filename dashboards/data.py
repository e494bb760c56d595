"""What the review shows besides the raw streams: the replayed estimators and the identification results.

Everything here is computed from a :class:`~palletrone_logs.FlightLog` by the layers below (``replay``, ``ident``);
nothing is logged to Rerun here. A part that cannot be computed on a log (a stream it needs is missing) is left out and
named in :attr:`ReviewData.missing`, so a review of a partial log still shows what it can.

Estimators are kept as a generic mapping ``name -> EstimatorSeries`` (the human wrench ``fx fy fz tz`` at the handle,
body FRD), whatever produced them: ``ident.compare.compare_flight`` when that module exists (its ``series`` table has
``t_ns`` and ``<name>_fx``, ``<name>_fy``, ``<name>_fz``, ``<name>_tz``), else the DOB replay of
``replay.estimate.estimate`` alone.

The review's comparison runs :data:`REVIEW_ESTIMATORS`: the paper's DOB, the residual KF, the UKF, the momentum
observer and the **best post-flight estimate** (:mod:`ident.best`, ``zero-phase``), kept apart as
:class:`BestEstimate` — the human wrench and the external one, labelled "post-flight best (zero-phase)" — not as one
more series. The other post-flight estimates (``dob-id``, ``kf-rts``) are ``palletrone-ident compare``'s: on a
10-minute 1 kHz flight each costs ~0.3 s more to log at the IMU's rate, and both ~0.3 s more to compute, beyond the
~1 s the review may grow by; the best one is the residual the identification computes anyway, low-passed, and is
logged at :data:`BEST_RATE_HZ` (it has nothing above its ≤ 10 Hz cut-off).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ident.best import BEST_ESTIMATOR, best_estimate, best_label
from ident.compare import compare_flight
from ident.estimators.postflight import keep_human_only, release_estimates, release_residual
from palletrone_logs import FlightLog
from palletrone_logs.errors import PalletroneError
from palletrone_logs.memory import release_free_memory
from palletrone_logs.quality import quality_report
from replay.estimate import EstimateResult
from replay.flight import FlightAnalysis
from replay.params import Params

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
T = TypeVar("T")
CHANNELS = ("fx", "fy", "fz", "tz")  # the human wrench at the handle: force N (body FRD), yaw torque N·m
REVIEW_ESTIMATORS = ("dob", "kf", "ukf", "momentum", "zero-phase")
EARLY_ESTIMATORS = ("ukf",)
"""Of :data:`REVIEW_ESTIMATORS`, those started as soon as the log passed its quality checks, each in a thread of its
own (the UKF: ~8 s of a 10-minute 1 kHz flight, the comparison's critical path; issue 13)."""
"""The estimators the review compares (see the module docstring); the last is :data:`ident.best.BEST_ESTIMATOR`."""
BEST_RATE_HZ = 100.0
"""Hz: the best post-flight estimate is logged at most this often (every k-th IMU sample): it is low-passed at 10 Hz
or below (``ident.estimators.postflight.CUTOFF_HZ``), 4th-order both ways, so nothing above 50 Hz is lost."""


@dataclass(frozen=True)
class EstimatorSeries:
    """One estimator's human-wrench estimate.

    t_ns : ndarray (N,), int64 ns, the log's clock
    values : ndarray (N, 4), ``fx fy fz`` N and ``tz`` N·m, body FRD (NaN where the estimator has no value)
    """

    t_ns: IntArray
    values: FloatArray


@dataclass(frozen=True)
class BestEstimate:
    """The best post-flight estimate (:mod:`ident.best`), thinned to :data:`BEST_RATE_HZ`.

    estimator : the estimator it is (``zero-phase``); label : how the review names it ("post-flight best (…)")
    human : the human wrench ``fx fy fz`` N, ``tz`` N·m, body FRD (N, 4)
    external : the external wrench ``[E_f, E_t]`` (N, 6), N and N·m about the CoM, body FRD: what the identified
        dynamics leave unexplained (the cargo is in the mass, not in it)
    """

    estimator: str
    label: str
    human: EstimatorSeries
    external: EstimatorSeries


@dataclass
class Estimators:
    """``series``: name -> estimate (``dob`` first); ``truth``: the logged ``human_wrench_truth`` on its own stamps, or
    ``None``; ``report``: ``compare_flight``'s report when it ran; ``source``: what produced the series; ``best``: the
    best post-flight estimate (``None`` when it could not be computed: ``notes`` say why)."""

    series: dict[str, EstimatorSeries]
    truth: EstimatorSeries | None
    report: dict[str, Any] | None
    source: str
    notes: list[str] = field(default_factory=list)
    rows: list[dict[str, Any]] | None = field(default=None, repr=False)  # comparison_rows(), once computed
    best: BestEstimate | None = None


@dataclass
class Identification:
    """``report``: ``ident.cli.identify``'s report; ``rls_t_ns``/``rls_kg``: the recursive mass estimate (N,) on the
    IMU stamps, kg; ``bins_t_ns``/``bins_kg``: the 50 ms means of the per-sample mass (M,), kg."""

    report: dict[str, Any]
    rls_t_ns: IntArray
    rls_kg: FloatArray
    bins_t_ns: IntArray
    bins_kg: FloatArray


@dataclass
class ReviewData:
    """Everything a review logs and summarises, beside the log itself.

    ``estimators`` may still be computing when :func:`prepare` returns (the comparison runs beside the rest of the
    review, see :func:`prepare`): reading :attr:`estimators` waits for it (and raises what it raised)."""

    log: FlightLog
    params: Params
    estimate: EstimateResult | None
    pending_estimators: Estimators | Future[Estimators] | None
    ident: Identification | None
    quality_warnings: list[str]
    missing: list[str]  # one line per part that cannot be shown, naming the stream(s) it needs
    events: dict[str, Any] | None = None  # the flight's one event timeline (ident.events), as ident/compare report it
    t0_ns: int = 0  # the first IMU sample: the events' times are s from it

    @property
    def estimators(self) -> Estimators | None:
        if isinstance(self.pending_estimators, Future):
            self.pending_estimators = self.pending_estimators.result()
        return self.pending_estimators


def in_background(fn: Callable[[], T], name: str = "palletrone-review-compare") -> Future[T]:
    """``fn()`` in a daemon thread (an interrupted review does not wait for it); its result or exception in the
    future. Worth it for work that releases the GIL: the compiled estimator loops (``nogil``) and numpy."""
    fut: Future[T] = Future()

    def run() -> None:
        if not fut.set_running_or_notify_cancel():
            return
        try:
            fut.set_result(fn())
        except BaseException as err:  # handed to the reader of the future
            fut.set_exception(err)

    threading.Thread(target=run, name=name, daemon=True).start()
    return fut


def series_from_frame(frame: pd.DataFrame) -> dict[str, EstimatorSeries]:
    """Split a wide table (``t_ns``, ``<name>_fx`` … ``<name>_tz``; ``compare_flight``'s ``series``) into one
    :class:`EstimatorSeries` per name; a channel missing from the table is NaN; ``truth_*`` columns are skipped (the
    truth comes from the log's own ``human_wrench_truth``)."""
    if "t_ns" not in frame.columns:
        raise ValueError(f"estimator table needs a t_ns column; it has {list(frame.columns)}")
    t = frame["t_ns"].to_numpy(dtype=np.int64)
    names = [str(c)[: -len("_fx")] for c in frame.columns if str(c).endswith("_fx")]
    names = [n for n in names if n != "truth"]  # compare_flight's truth_* columns: the truth is kept apart
    out: dict[str, EstimatorSeries] = {}
    for name in names:
        cols = [frame[f"{name}_{c}"].to_numpy(dtype=float) if f"{name}_{c}" in frame.columns
                else np.full(len(t), np.nan) for c in CHANNELS]
        out[name] = EstimatorSeries(t, np.column_stack(cols))
    return out


def dob_series(est: EstimateResult) -> EstimatorSeries:
    """The DOB replay's Eq. (8) wrench (``human_fx human_fy human_fz human_tz``, body FRD) as an estimator."""
    tab = est.table
    return EstimatorSeries(tab["t_ns"].to_numpy(dtype=np.int64),
                           tab[["human_fx", "human_fy", "human_fz", "human_tz"]].to_numpy(dtype=float))


def truth_series(log: FlightLog) -> EstimatorSeries | None:
    """``human_wrench_truth`` as ``fx fy fz tz`` (tz NaN when the log has no torque channels), or ``None``."""
    if "human_wrench_truth" not in log or len(log["human_wrench_truth"]) == 0:
        return None
    s = log["human_wrench_truth"]
    tz = s["tz"] if s.has("tz") else np.full(len(s), np.nan)
    return EstimatorSeries(np.asarray(s.t_ns), np.column_stack([s.columns("fx", "fy", "fz"), tz]))


def _compare_flight() -> Any:
    """The comparison the review runs: ``ident.compare.compare_flight`` (a function, so that a test can stand in
    another, or none)."""
    return compare_flight


def compute_estimators(log: FlightLog | FlightAnalysis, params: Params | None, est: EstimateResult, *,
                       compare: bool = True, strict: bool = False) -> Estimators:
    """The estimators to show: ``compare_flight``'s (when available and ``compare``), else the DOB replay alone.
    ``log``: the flight's analysis (its one replay is the DOB's series), or a loaded flight.

    Memory: the comparison keeps only each estimator's human wrench (``keep_outputs=False``), which is shown as it
    is (no copy), and the truth's series is taken only after it (~20 MB on a 10-minute flight)."""
    flight = FlightAnalysis.of(log, params)
    log = flight.raw
    fn = _compare_flight() if compare else None
    if fn is None:
        why = ("the comparison was not requested (--no-compare)" if not compare else
               "the estimator comparison is not available (ident.compare.compare_flight not found)")
        return Estimators({"dob": dob_series(est)}, truth_series(log), None, "DOB replay only",
                          [f"{why}: DOB replay only"])
    import inspect

    # prepare() has gated the log: the comparison need not run the quality checks again (when it takes the flag),
    # only the estimators' human wrenches are shown, and not the mass what-if (compare's report)
    accepted = inspect.signature(fn).parameters
    kwargs = {k: v for k, v in (("quality_checked", True), ("keep_outputs", False),
                                ("estimators", REVIEW_ESTIMATORS), ("what_if", False)) if k in accepted}
    notes: list[str] = []
    # the best post-flight estimate taken first (thinned), so that the comparison holds only its human wrench
    best = best_of(flight, notes, strict)
    keep_human_only(flight, BEST_ESTIMATOR)
    try:
        result = fn(flight, None, **kwargs)
        report = dict(result.report)
        outputs = getattr(result, "outputs", None) or {}
        if outputs:  # the estimators' human wrenches themselves (N, 4): no copy of the series table
            series = {name: EstimatorSeries(np.asarray(o.t_ns), np.asarray(o.human)) for name, o in outputs.items()}
            del result, outputs
        else:  # a comparison that gives only its table
            frame = result.series
            del result
            series = series_from_frame(frame)
            del frame
    except PalletroneError as err:
        if strict:
            raise
        return Estimators({"dob": dob_series(est)}, truth_series(log), None, "DOB replay only",
                          [f"estimator comparison failed ({err}): DOB replay only"])
    first = {"dob": series.pop("dob")} if "dob" in series else {"dob": dob_series(est)}  # the paper's DOB first
    series = {**first, **series}
    series.pop(BEST_ESTIMATOR, None)  # shown as the best, not twice
    release_free_memory()
    return Estimators(series, truth_series(log), report, "ident.compare.compare_flight", notes, best=best)


def best_of(flight: FlightAnalysis, notes: list[str], strict: bool = False) -> BestEstimate | None:
    """The best post-flight estimate of ``flight`` (:func:`ident.best.best_estimate`, computed once per flight: the
    identification's and the comparison's), thinned to :data:`BEST_RATE_HZ`. ``None`` (with a note) when it cannot
    be computed."""
    try:
        out = best_estimate(flight)
    except (PalletroneError, ValueError, np.linalg.LinAlgError) as err:
        if strict:
            raise
        notes.append(f"no best post-flight estimate: {err}")
        return None
    k = max(1, int(np.floor(flight.clock.rate_hz / BEST_RATE_HZ)))
    t = np.ascontiguousarray(out.t_ns[::k])
    # copies, not strided views: the full-rate estimate is then free to go (ident.estimators.release_estimates)
    return BestEstimate(BEST_ESTIMATOR, best_label(BEST_ESTIMATOR),
                        EstimatorSeries(t, np.ascontiguousarray(out.human[::k])),
                        EstimatorSeries(t, np.ascontiguousarray(out.wrench[::k])))


def compute_identification(log: FlightLog | FlightAnalysis, params: Params | None) -> Identification:
    """Mass segments, methods, CoM, inertia, FRF (``ident.cli.identify_details``) and the recursive mass estimate.
    ``log``: the flight's analysis (shared with the estimators), or a loaded flight."""
    from ident.report import identify_details

    report, sig, mass = identify_details(FlightAnalysis.of(log, params), None,
                                         quality_checked=True)  # prepare() has gated the log
    # a CoM withheld (None: its segment's mass is implausible) is shown as none, not as a number
    report["com_offset_by_segment"] = [c if c and all(x is not None for x in c) else []
                                       for c in report.get("com_offset_by_segment", [])]
    t0 = int(sig.t_ns[0]) if len(sig.t_ns) else 0
    bins_t = t0 + np.round(np.asarray(mass.bin_t_s) * 1e9).astype(np.int64)
    return Identification(report, np.asarray(sig.t_ns, dtype=np.int64), np.asarray(mass.rls, dtype=float), bins_t,
                          np.asarray(mass.per_sample_bins, dtype=float))


def _needs_estimate(log: FlightLog) -> str | None:
    """Why the estimators cannot run on ``log`` (naming the streams), or ``None``."""
    has_imu = "imu" in log and log["imu"].has("accel_x", "gyro_x") and len(log["imu"]) > 1
    has_wrench = ("wrench_cmd" in log and len(log["wrench_cmd"]) > 0) or (
        "actuators" in log and log["actuators"].has("thrust_1", "servo_1") and len(log["actuators"]) > 0)
    lacks = ([] if has_imu else ["imu (accel and gyro)"]) + ([] if has_wrench else ["wrench_cmd or actuators"])
    return " and ".join(lacks) if lacks else None


def prepare(log: FlightLog, params: Params, *, compare: bool = True, identification: bool = True,
            strict: bool = False, progress: Any = None) -> ReviewData:
    """Compute everything the review shows. ``strict``: let errors of the analysis layers propagate (``--debug``)
    instead of naming the part as missing. ``progress``: a tqdm-like object (``set_postfix_str``, ``update``).

    A log that fails a unit/frame quality check (:func:`palletrone_logs.quality.frame_checks`: g units, FLU, deg/s,
    a quaternion stored xyzw, an ENU pose, thrust in grams …) is not analysed — no estimators, no identification,
    both named in :attr:`ReviewData.missing` with the failed checks, which are also quality warnings of the summary —
    as ``palletrone-ident`` refuses it: their figures would be wrong. Its raw streams are still shown."""
    missing: list[str] = []

    def step(label: str) -> None:
        if progress is not None:
            progress.set_postfix_str(label)

    def done() -> None:
        if progress is not None:
            progress.update(1)

    est: EstimateResult | None = None
    ests: Estimators | Future[Estimators] | None = None
    ident: Identification | None = None
    flight = FlightAnalysis(log, params)  # the flight analysed once: one cleaning, one replay, shared by every part
    identified = threading.Event()  # the comparison (but for the estimators started early) waits for it
    lacks = _needs_estimate(log)
    q = quality_report(log, nominal_mass_kg=params.nominal.mass)  # first: its unit/frame checks gate the analyses
    refused = ""
    if q.frame_checks:
        names = ", ".join(dict.fromkeys(c["name"] for c in q.frame_checks))
        refused = f"refused: the log fails the quality check(s) {names} (see the warnings): its figures would be wrong"
    if compare and not lacks and not refused:
        # the comparison's longest estimator (the compiled UKF, which releases the GIL) starts now, beside the
        # replay and the identification; the comparison takes its output (ident.estimators.start_estimator)
        from ident.estimators import start_estimator

        for name in EARLY_ESTIMATORS:
            start_estimator(flight, name, human_only=True)  # as the comparison keeps it (keep_outputs=False)
    if identification and not lacks and not refused:  # the admittance fit's compiled loop, loaded beside the replay
        from replay.lsim import warm_up

        in_background(warm_up, name="palletrone-review-warm-up")
    step("estimators")
    if lacks:
        missing.append(f"estimators (DOB replay, comparison): the log lacks {lacks}")
    elif refused:
        missing.append(f"estimators (DOB replay, comparison): {refused}")
    else:
        try:
            est = flight.replay
        except PalletroneError as err:
            if strict:
                raise
            missing.append(f"estimators: {err}")
        release_free_memory()
    if est is not None:
        # the comparison runs in the background on the same analysis (one replay; what both need, e.g. the mass
        # segments, computed once: FlightAnalysis is thread-safe): its UKF (EARLY_ESTIMATORS, a compiled loop that
        # releases the GIL) from now on, beside the identification; the rest once the identification is done, beside
        # the logging of the raw streams; the estimators are logged once it is done (ReviewData.estimators)
        dob_est = est

        def comparison() -> Estimators:
            identified.wait()  # not beside the identification: both at their largest at once (issue 12's peak)
            out = compute_estimators(flight, None, dob_est, compare=compare, strict=strict)
            # what is shown is taken (the estimators' human wrenches, the best thinned): the full-rate estimates
            # and their inputs go (issue 12's peak: the review logs beside this)
            release_estimates(flight)
            release_free_memory()
            return out

        ests = in_background(comparison)
    done()
    step("quality report")
    qwarn = list(q.warnings) + [f"{name}: {w}" for name, sq in q.streams.items() for w in sq.warnings]
    qwarn += [f"note: {n}" for n in q.notes]
    done()
    step("identification")
    if lacks:
        missing.append(f"identification (mass, inertia, FRF): the log lacks {lacks}")
    elif refused and identification:
        missing.append(f"identification (mass, inertia, FRF): {refused}")
    elif identification:
        try:
            ident = compute_identification(flight, None)
            release_residual(flight)  # the identification and the best estimate are done with it
        except Exception as err:  # a failure of one analysis must not lose the rest of the review
            if strict:
                raise
            missing.append(f"identification failed: {type(err).__name__}: {err}")
        finally:
            identified.set()
        release_free_memory()
    identified.set()
    done()
    events: dict[str, Any] | None = None
    if est is not None and ident is not None:  # the same timeline as palletrone-ident's and compare's
        events = ident.report.get("events")
    elif est is not None and not refused:
        try:
            from ident.events import flight_events

            events = flight_events(flight).to_json()
        except Exception as err:  # one part of the review lost, not the rest
            if strict:
                raise
            missing.append(f"event timeline failed: {type(err).__name__}: {err}")
    if "human_wrench_truth" not in log:
        missing.append("truth beside the estimators: the log has no human_wrench_truth")
    if "pose" not in log or not log["pose"].has("qw"):
        missing.append("3D trajectory and attitude: the log has no pose; the vehicle is drawn at the origin")
    if "actuators" not in log:
        missing.append("actuators (thrust arrows, servo angles, saturation): the log has no actuators")
    if "reference" not in log:
        missing.append("reference trajectory: the log has no reference" +
                       ("; the replayed admittance reference is shown instead" if est is not None else ""))
    t0 = int(est.table["t_ns"].iloc[0]) if est is not None and len(est.table) else 0
    return ReviewData(log, params, est, ests, ident, qwarn, missing, events, t0)


def comparison_rows(ests: Estimators) -> list[dict[str, Any]]:
    """One row per estimator: RMSE per channel against the truth (interpolated onto the estimator's stamps; the
    comparison report's ``rmse_N``/``rmse_Nm`` instead when it ran), or, on a log without truth, the RMS difference
    from the DOB; lag and µs/sample from the comparison report when it ran."""
    if ests.rows is not None:  # the summary's text and markdown both show them: computed once
        return ests.rows
    rows: list[dict[str, Any]] = []
    ref = ests.truth
    against = "truth" if ref is not None else "dob"
    if ref is None:
        ref = ests.series.get("dob")
    items = [(name, s, name) for name, s in ests.series.items()]
    if ests.best is not None:  # named "best" in the table; its figures are its estimator's in the report
        items.append(("best", ests.best.human, ests.best.estimator))
    for name, s, reported_as in items:
        row: dict[str, Any] = {"name": name, "against": against}
        errs: dict[str, float | None] = {}
        for i, ch in enumerate(CHANNELS):
            if ref is None or (against == "dob" and name == "dob"):
                errs[ch] = None
                continue
            r = _interp(ref.t_ns, ref.values[:, i], s.t_ns)
            d = s.values[:, i] - r
            fin = np.isfinite(d)
            errs[ch] = float(np.sqrt(np.mean(d[fin] ** 2))) if fin.any() else None
        rep = (ests.report or {}).get("estimators", {}).get(reported_as, {}) if ests.report else {}
        if against == "truth":  # the comparison's own figures (after its settling time) when it ran
            reported = {**(rep.get("rmse_N") or {}), **(rep.get("rmse_Nm") or {})}
            errs.update({ch: _scalar(reported[ch]) for ch in CHANNELS if ch in reported})
        row["rmse"] = errs
        row["lag_s"] = _scalar(rep.get("lag_s"))
        row["us_per_sample"] = _scalar(rep.get("us_per_sample"))
        rows.append(row)
    ests.rows = rows
    return rows


def _scalar(v: Any) -> float | None:
    """A number from a report value: itself, or the largest magnitude of a per-channel mapping."""
    if isinstance(v, Mapping):
        vals = [float(x) for x in v.values() if isinstance(x, int | float) and np.isfinite(x)]
        return max(vals, key=abs) if vals else None
    if isinstance(v, int | float) and np.isfinite(v):
        return float(v)
    return None


def _interp(t_src: IntArray, y: FloatArray, t: IntArray) -> FloatArray:
    """Linear interpolation of ``y`` (M,) stamped ``t_src`` (M,) ns onto ``t`` (N,) ns; NaN outside ``t_src``."""
    if len(t_src) == 0:
        return np.full(len(t), np.nan)
    base = int(t_src[0])
    ts = (t_src - base).astype(float)
    tt = (t - base).astype(float)
    out = np.interp(tt, ts, y)
    out[(tt < ts[0]) | (tt > ts[-1])] = np.nan
    return np.asarray(out, dtype=float)
