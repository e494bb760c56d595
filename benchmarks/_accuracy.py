"""The accuracy of the whole analysis on random flights (issue 16, section 3): what ``bench_accuracy.py`` and
``tests/ident/test_accuracy.py`` share — the flight run, the scoring against the flight's truth, the targets and
the tables.

One flight (:func:`run_flight`): :func:`replay.randomflight.write_spec` writes the random flight of a seed (its
layout, frames and container as drawn) into a temporary directory, ``palletrone_logs.load`` reads it back (with the
topic map beside it in the generic layout), and the library calls ``palletrone-ident`` and ``palletrone-ident
compare`` make run on its one :class:`replay.flight.FlightAnalysis`: :func:`ident.report.identify_flight` and
:func:`ident.compare.compare_flight` (every default estimator). The flight's truth — its
:class:`~replay.randomflight.FlightSpec` (the log attribute ``random_flight``), ``human_wrench_truth`` and
``external_wrench_truth`` — is read here, after the analysis, for scoring only.

The figures (:data:`FIGURES`; per flight in :class:`FlightScore`, over flights in :func:`summarize`):

* ``phantom``: mass segment boundaries with no true cargo event within :data:`PHANTOM_S` (0.5 s);
* ``gust_as_cargo``: those of them within :data:`PHANTOM_S` of a gust or a pull (start to end);
* ``cargo_missed``: true cargo events with no reported boundary within :data:`CARGO_OFF_S` (0.3 s); an event in
  the filters' start-up (the first :data:`SETTLE_S`, 0.5 s: the draw allows a first event at 0-0.3 s) is not
  scored, nor the true segment that ends there — the flight starts in the state after it;
* ``mass_err``: per true segment, |m - m_true| / m_true of the reported segment overlapping it most (a withheld
  mass is counted apart, ``mass_withheld``: it is no number);
* ``com_err``: per true segment, the horizontal CoM offset error |(x, y) - (x, y)_true| (mm) of that segment;
* ``inertia_wrong``: per reported segment and axis reported identifiable, ``|J - J_true| / J_true > 10 %`` (the
  truth: the true segment overlapping it most);
* ``disturbances``: the compare report's ``disturbance_score`` (:func:`ident.score.disturbance_score`), pooled over
  flights: precision = true positives / flagged, recall = hits / true spans;
* ``dob_ratio``: the human-force RMSE (fx, fy, fz together, after 0.5 s, against ``human_wrench_truth``) of the
  product's DOB (compare's ``dob``) over that of :func:`textbook_dob`, written here from the paper alone at the
  same bandwidths on the same samples;
* ``best_ratio``: the same RMSE of the best post-flight estimate (``ident.best.BEST_ESTIMATOR``) over the DOB's;
* ``onboard``: the replay's largest relative deviation from the log's ``onboard_estimate`` (DOB and Eq. 8 channels;
  :attr:`replay.estimate.EstimateResult.max_rel_deviation`).

A miss is *warned* when the product's warnings on that flight name it (:func:`warned_items`): the phantom boundary,
the segment whose mass (and CoM) is off, the stretch where a disturbance was missed or the flagged span that was a
false alarm; the replay's limits are said for the whole flight (:data:`WARNS`). Else it is *silent* (unwarned): a
confident wrong number. Per figure the summary counts both, and the mass p95 of the segments reported with no warning.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FIGURES = ("phantom", "gust_as_cargo", "cargo_missed", "mass_err", "com_err", "inertia_wrong", "disturbances",
           "dob_ratio", "best_ratio", "onboard")
PHANTOM_S = 0.5
CARGO_OFF_S = 0.3
MASS_REL = 0.005  # p95 target
COM_MM = 3.0  # p95 target
INERTIA_REL = 0.10
DIST_PR = 0.95
DOB_RATIO = 1.02
ONBOARD_REL = 1e-6
SETTLE_S = 0.5  # s: compare's settle time, the RMSE's start
DURATION_S = 30.0
"""s: every benchmark flight's length (the draw's U(20, 60) s replaced): 200 flights in ~10 minutes on 2 cores."""

WARNS: dict[str, re.Pattern[str]] = {
    "onboard": re.compile(r"cannot reproduce the on-board"),
}
"""Per figure family, the warnings that say a figure of it is not to be trusted on the whole flight: the replay's
limits (:func:`replay.estimate.onboard_limits`) for ``onboard``. The other figures are judged per item — a boundary,
a segment, a span — by what the warnings name (:func:`warned_items`)."""
BOUNDARY_WARN = re.compile(r"mass segment boundary at (-?[\d.]+) s not confirmed")
"""A mass segment boundary the product does not confirm as cargo (:data:`ident.mass.BOUNDARY_UNCONFIRMED`; times
from the first IMU sample): a phantom there is warned, and so is the mass of the segments either side."""
SEGMENT_WARN = (re.compile(r"segment (\d+) \((-?[\d.]+)-(-?[\d.]+) s\)"), re.compile(r"mass of segment (\d+) "),
                re.compile(r"^segment (-?[\d.]+)-(-?[\d.]+) s: only"))
"""How a mass warning names its segment: by index and span, by index, or by span (the vertical least squares')."""
MASS_WORDS = re.compile(r"mass", re.IGNORECASE)
SPAN_WARN = (re.compile(r"^disturbances not judged at (-?[\d.]+)-(-?[\d.]+) s"),
             re.compile(r"^disturbances in segment \d+ \((-?[\d.]+)-(-?[\d.]+) s\) judged against"))
"""The stretches where the product says its disturbance rule cannot judge (:mod:`ident.events`): a miss overlapping
one is warned, and a false alarm inside a segment it says has no static level (the second pattern)."""
UNCONFIRMED_WARN = re.compile(r"^disturbance at (-?[\d.]+)-(-?[\d.]+) s unconfirmed")
"""A flagged disturbance the product itself does not confirm (:mod:`ident.events`): a false alarm it names is
warned."""


@dataclass(frozen=True)
class Warned:
    """What a flight's warnings name (times in s from the first IMU sample): unconfirmed boundaries, segments whose
    mass is uncertain (indices), and stretches where disturbances are not judged."""

    boundaries: tuple[float, ...]
    segments: frozenset[int]
    spans: tuple[tuple[float, float], ...]
    unconfirmed: tuple[tuple[float, float], ...] = ()
    unlevelled: tuple[tuple[float, float], ...] = ()  # segments with no static level: their flags are unconfirmed


def warned_items(warnings: Sequence[str], segments: Sequence[dict[str, Any]]) -> Warned:
    """The boundaries, segments and spans ``warnings`` name, for a report's ``mass_segments``."""
    bounds: list[float] = []
    segs: set[int] = set()
    spans: list[tuple[float, float]] = []
    unconfirmed: list[tuple[float, float]] = []
    unlevelled: list[tuple[float, float]] = []
    for w in warnings:
        bounds += [float(t) for t in BOUNDARY_WARN.findall(w)]
        unconfirmed += [(float(a), float(b)) for a, b in UNCONFIRMED_WARN.findall(w)]
        for a, b in (m for r in SPAN_WARN for m in r.findall(w)):
            spans.append((float(a), float(b)))
        unlevelled += [(float(a), float(b)) for a, b in SPAN_WARN[1].findall(w)]
        if not MASS_WORDS.search(w):
            continue
        segs.update(int(i) for i, _, _ in SEGMENT_WARN[0].findall(w))
        segs.update(int(i) for i in SEGMENT_WARN[1].findall(w))
        for a, b in SEGMENT_WARN[2].findall(w):
            segs.update(i for i, s in enumerate(segments)
                        if abs(s["t_start_s"] - float(a)) <= 0.051 and abs(s["t_end_s"] - float(b)) <= 0.051)
    return Warned(tuple(bounds), frozenset(segs), tuple(spans), tuple(unconfirmed), tuple(unlevelled))


# -- flight classes ----------------------------------------------------------------------------------------------------


def flight_classes(spec: Any) -> list[str]:
    """The classes a flight belongs to (what it contains, how it was timed and written), for the breakdown."""
    kinds = {e.kind for e in spec.events}
    tm = spec.timing
    out = []
    if spec.initial_cargo is not None or kinds & {"load", "unload"}:
        out.append("cargo")
    if spec.initial_cargo is not None:
        out.append("cargo from the start")
    for k, name in (("push", "push"), ("twist", "yaw twist"), ("pull", "pull (tether)"), ("gust", "gust")):
        if k in kinds:
            out.append(name)
    if not spec.events:
        out.append("hover only")
    elif spec.events[0].start_s < 0.5:
        out.append("no quiet start")
    if tm.imu_every > 1:
        out.append("IMU at a divisor")
    if tm.drop is not None:
        out.append("logger stall" if tm.drop.streams == "all" else "tracking lost")
    if tm.jitter > 0.1:
        out.append("jitter > 10 %")
    out.append(f"loop {tm.loop_rate_hz:g} Hz")
    out.append("generic ROS 2 (ENU/FLU)" if spec.output.layout == "generic" else "project topics (NED/FRD)")
    out.append({"mcap": "MCAP", "db3": "rosbag2 sqlite3", "bag": "ROS 1 bag"}[spec.output.container])
    return out


# -- the textbook DOB --------------------------------------------------------------------------------------------------


def textbook_dob(f_imu: np.ndarray, gyro: np.ndarray, applied: np.ndarray, dt: float, params: Any) -> np.ndarray:
    """The paper's DOB written from the paper alone (Fig. 3, Eq. 7, Eq. 8), for the benchmark's comparison.

    ``f_imu`` (N, 3) m/s² specific force, body FRD; ``gyro`` (N, 3) rad/s body FRD; ``applied`` (N, 6) N, N·m body
    FRD, the wrench that produced each sample; ``dt`` s, the sample period. Translational: ``E_f = Q_t (m̄ f - F)``
    with ``Q_t = wc / (s + wc)`` (Table I); rotational: ``E_t = Q_r (J̄ s ω - T)`` with ``Q_r = wc² / (s² + 2 ζ wc s +
    wc²)``; both bilinear (Tustin) at ``dt``, started at rest (zero state). Returns the human force (N, 3) N body
    FRD of Eq. (8): ``(e_f,x, e_f,y, -e_t,y / (x_h - x_c))``."""
    from scipy.signal import bilinear, lfilter

    fs = 1.0 / dt
    nom = params.nominal
    th, tv = params.dob.translational.horizontal, params.dob.translational.vertical
    out = np.empty((len(f_imu), 3))
    for j, q in enumerate((th, th, tv)):
        if q.order != 1:
            raise ValueError("the textbook DOB is first order in translation (Table I)")
        b, a = bilinear([q.cutoff], [1.0, q.cutoff], fs)  # Q_t(s) = wc / (s + wc)
        if j < 2:
            out[:, j] = lfilter(b, a, nom.mass * f_imu[:, j] - applied[:, j])  # Eq. (7) structure, Fig. 3(a)
    qp = params.dob.rotational.pitch
    wc, zeta = qp.cutoff, qp.damping
    den = [1.0, 2.0 * zeta * wc, wc * wc]
    b_w, a_w = bilinear([nom.inertia[1] * wc * wc, 0.0], den, fs)  # Q_r J̄ s, Fig. 3(b)
    b_t, a_t = bilinear([wc * wc], den, fs)  # Q_r
    e_ty = lfilter(b_w, a_w, gyro[:, 1]) - lfilter(b_t, a_t, applied[:, 4])
    out[:, 2] = -e_ty / nom.handle_arm  # Eq. (8)
    return out


# -- one flight --------------------------------------------------------------------------------------------------------


@dataclass
class FlightScore:
    """One flight's figures (see the module docstring); times in s from the flight's start."""

    seed: int
    classes: list[str]
    describe: str = ""
    error: str | None = None
    seconds: float = 0.0
    phantom: list[float] = field(default_factory=list)  # boundary times
    phantom_warned: list[bool] = field(default_factory=list)  # per phantom boundary: the product warns of it
    gust_as_cargo: list[float] = field(default_factory=list)
    gust_as_cargo_warned: list[bool] = field(default_factory=list)
    cargo_missed: list[float] = field(default_factory=list)  # true event times
    cargo_events: int = 0
    cargo_events_unscored: int = 0  # in the first SETTLE_S
    mass_err: list[float] = field(default_factory=list)  # relative, per true segment
    mass_warned: list[bool] = field(default_factory=list)  # per true segment: its reported segment's mass is warned
    mass_withheld: int = 0
    com_err_mm: list[float] = field(default_factory=list)
    com_warned: list[bool] = field(default_factory=list)
    inertia_wrong: list[str] = field(default_factory=list)  # "segment axis: J vs J_true"
    inertia_checked: int = 0
    dist_flagged: int = 0
    dist_tp: int = 0
    dist_true: int = 0
    dist_hits: int = 0
    dist_fa_warned: int = 0  # false alarms in a stretch the product says it cannot judge
    dist_miss_warned: int = 0  # misses in such a stretch
    dob_ratio: float | None = None
    dob_rmse: float | None = None
    textbook_rmse: float | None = None
    rmse: dict[str, float | None] = field(default_factory=dict)  # per estimator, fx fy fz together (N)
    onboard: float | None = None
    warnings: list[str] = field(default_factory=list)

    def warned(self, family: str) -> bool:
        return any(WARNS[family].search(w) for w in self.warnings)

    def fails(self) -> dict[str, str]:
        """Figure -> what missed its target on this flight (none when every target is met)."""
        out: dict[str, str] = {}
        if self.phantom:
            out["phantom"] = ", ".join(f"{t:.2f}" for t in self.phantom)
        if self.gust_as_cargo:
            out["gust_as_cargo"] = ", ".join(f"{t:.2f}" for t in self.gust_as_cargo)
        if self.cargo_missed:
            out["cargo_missed"] = ", ".join(f"{t:.2f}" for t in self.cargo_missed)
        if any(e > MASS_REL for e in self.mass_err):
            out["mass_err"] = f"{max(self.mass_err):.2%}"
        if any(e > COM_MM for e in self.com_err_mm):
            out["com_err"] = f"{max(self.com_err_mm):.1f} mm"
        if self.inertia_wrong:
            out["inertia_wrong"] = "; ".join(self.inertia_wrong)
        if self.dist_flagged > self.dist_tp or self.dist_hits < self.dist_true:
            out["disturbances"] = (f"{self.dist_flagged - self.dist_tp} false alarm(s), "
                                   f"{self.dist_true - self.dist_hits} miss(es)")
        if self.dob_ratio is not None and self.dob_ratio > DOB_RATIO:
            out["dob_ratio"] = f"{self.dob_ratio:.3f}"
        if self.onboard is not None and self.onboard > ONBOARD_REL:
            out["onboard"] = f"{self.onboard:.2g}"
        return out

    def silent_fails(self) -> dict[str, str]:
        """:meth:`fails` less those the product's warnings on this flight own up to: the replay's limits for the whole
        flight (:data:`WARNS`); per boundary, segment or span for the others (:func:`warned_items`)."""
        out = {}
        for k, v in self.fails().items():
            if k == "onboard" and self.warned("onboard"):
                continue
            if k == "phantom" and all(self.phantom_warned):
                continue
            if k == "gust_as_cargo" and all(self.gust_as_cargo_warned):
                continue
            if k == "mass_err" and all(w for e, w in zip(self.mass_err, self.mass_warned, strict=True)
                                       if e > MASS_REL):
                continue
            if k == "com_err" and all(w for e, w in zip(self.com_err_mm, self.com_warned, strict=True) if e > COM_MM):
                continue
            if k == "disturbances" and self.dist_fa_warned == self.dist_flagged - self.dist_tp \
                    and self.dist_miss_warned == self.dist_true - self.dist_hits:
                continue
            out[k] = v
        return out

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _overlap(a0: float, a1: float, b0: float, b1: float) -> float:
    return max(0.0, min(a1, b1) - max(a0, b0))


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(x**2, axis=1)))) if len(x) else float("nan")


def score_flight(spec: Any, log: Any, report: dict[str, Any], cmp: Any, fa: Any) -> FlightScore:
    """Score one analysed flight against its truth (``spec``, the log's truth streams): the figures of the module
    docstring. ``report``: :meth:`ident.report.FlightReport.to_json`; ``cmp``: the
    :class:`ident.compare.CompareResult`; ``fa``: the flight's :class:`replay.flight.FlightAnalysis`."""
    from ident.best import BEST_ESTIMATOR
    from replay.simlog import T0_NS

    sc = FlightScore(spec.seed, flight_classes(spec))
    sc.warnings = list(dict.fromkeys([*report["warnings"], *cmp.summary.warnings]))
    t0 = (int(fa.t_ns[0]) - T0_NS) * 1e-9  # the report's times are from the first IMU sample
    segs = report["mass_segments"]
    bounds = [s["t_start_s"] + t0 for s in segs[1:]]
    # a cargo event in the filters' start-up (SETTLE_S) is not scored: the flight starts in the state after it
    # (the draw allows a first event at 0-0.3 s), and the stretch before it is no segment anyone can identify
    all_events = [e.start_s for e in spec.events if e.kind in ("load", "unload")]
    true_events = [t for t in all_events if t >= SETTLE_S]
    sc.cargo_events, sc.cargo_events_unscored = len(true_events), len(all_events) - len(true_events)
    windy = [(e.start_s, e.end_s) for e in spec.events if e.kind in ("gust", "pull")]
    said = warned_items(sc.warnings, segs)
    for b in bounds:
        if not any(abs(b - e) <= PHANTOM_S for e in true_events):
            warned = any(abs(b - t0 - w) <= 0.011 for w in said.boundaries)
            sc.phantom.append(b)
            sc.phantom_warned.append(warned)
            if any(s - PHANTOM_S <= b <= e + PHANTOM_S for s, e in windy):
                sc.gust_as_cargo.append(b)
                sc.gust_as_cargo_warned.append(warned)
    sc.cargo_missed = [e for e in true_events if not any(abs(b - e) <= CARGO_OFF_S for b in bounds)]

    def best_segment(a: float, b: float) -> int | None:
        ov = [_overlap(a, b, s["t_start_s"] + t0, s["t_end_s"] + t0) for s in segs]
        return int(np.argmax(ov)) if ov and max(ov) > 0 else None

    coms = report.get("com_offset_by_segment") or []
    for ts in spec.segments:
        if ts.end_s <= SETTLE_S:
            continue  # ended in the filters' start-up (above)
        i = best_segment(max(ts.start_s, SETTLE_S), ts.end_s)
        m = None if i is None else segs[i]["mass_kg"]
        # its mass is warned when a warning names the segment, or an unconfirmed boundary of it
        seg_warned = i is not None and (i in said.segments or any(
            abs(segs[i][edge] - w) <= 0.011 for w in said.boundaries for edge in ("t_start_s", "t_end_s")))
        if m is None or not math.isfinite(m):
            sc.mass_withheld += 1
        else:
            sc.mass_err.append(abs(m - ts.mass_kg) / ts.mass_kg)
            sc.mass_warned.append(bool(seg_warned))
        com = coms[i] if i is not None and i < len(coms) else None
        if com is not None and len(com) >= 2 and all(c is not None and math.isfinite(c) for c in com[:2]):
            sc.com_err_mm.append(1e3 * math.hypot(com[0] - ts.com_m[0], com[1] - ts.com_m[1]))
            sc.com_warned.append(bool(seg_warned))  # the CoM is the segment's static torque over its mass
    for i, inr in enumerate(report.get("inertia_by_segment") or []):
        s = segs[i] if i < len(segs) else None
        if s is None:
            continue
        ov = [_overlap(s["t_start_s"] + t0, s["t_end_s"] + t0, ts.start_s, ts.end_s) for ts in spec.segments]
        truth = spec.segments[int(np.argmax(ov))].inertia_kgm2
        for j, axis in enumerate("xyz"):
            J = (inr.get("J_diag") or [None] * 3)[j]
            if not (inr.get("identifiable") or [False] * 3)[j] or J is None or not math.isfinite(J):
                continue
            sc.inertia_checked += 1
            jt = truth[j][j]
            if abs(J - jt) / jt > INERTIA_REL:
                sc.inertia_wrong.append(f"segment {i} J_{axis}{axis} {J:.3f} vs {jt:.3f}")
    ds = cmp.summary.disturbance_score
    if ds is not None:
        from ident.score import MATCH_SLACK_S

        sc.dist_flagged, sc.dist_tp, sc.dist_true, sc.dist_hits = ds.flagged, ds.true_positives, \
            len(ds.truth_spans), ds.hits
        flagged = cmp.summary.disturbances

        def near(a: float, b: float) -> bool:  # a span (s from the first IMU sample) in a stretch said not judged
            return any(a <= w1 + MATCH_SLACK_S and w0 <= b + MATCH_SLACK_S for w0, w1 in said.spans)

        def match(d: Any, t: Any) -> bool:
            return bool(d.t_start_s <= t.t_end_s + MATCH_SLACK_S and t.t_start_s <= d.t_end_s + MATCH_SLACK_S)

        sc.dist_fa_warned = sum(any(abs(d.t_start_s - a) <= 0.011 and abs(d.t_end_s - b) <= 0.011
                                    for a, b in said.unconfirmed)
                                or any(min(d.t_end_s, b) - max(d.t_start_s, a) >= 0.5 * (d.t_end_s - d.t_start_s)
                                       for a, b in said.unlevelled)
                                for d in flagged if not any(match(d, t) for t in ds.truth_spans))
        sc.dist_miss_warned = sum(near(t.t_start_s, t.t_end_s) for t in ds.truth_spans
                                  if not any(match(d, t) for d in flagged))
    # the human force: the product's estimators and the textbook DOB on the same samples
    series = cmp.series
    t_s = (series["t_ns"].to_numpy() - int(series["t_ns"].iloc[0])) * 1e-9
    keep = t_s >= SETTLE_S
    if "truth_fx" in series:
        truth = series[["truth_fx", "truth_fy", "truth_fz"]].to_numpy()[keep]
        for name in cmp.summary.estimators:
            cols = [f"{name}_{c}" for c in ("fx", "fy", "fz")]
            est = series[cols].to_numpy()[keep]
            sc.rmse[name] = _rms(est - truth) if np.all(np.isfinite(est)) else None
        book = textbook_dob(fa.f_imu, fa.gyro, fa.applied[0], fa.clock.dt_s, fa.params)[keep]
        sc.textbook_rmse = _rms(book - truth)
        sc.dob_rmse = sc.rmse.get("dob")
        if sc.dob_rmse is not None and sc.textbook_rmse > 0:
            sc.dob_ratio = sc.dob_rmse / sc.textbook_rmse
        if BEST_ESTIMATOR in sc.rmse and sc.rmse[BEST_ESTIMATOR] is not None and sc.dob_rmse:
            sc.rmse["best"] = sc.rmse[BEST_ESTIMATOR]
    sc.onboard = fa.replay.max_rel_deviation
    return sc


def run_flight(seed: int, duration: float = DURATION_S, workdir: str | None = None) -> FlightScore:
    """Draw, write, load and analyse the random flight of ``seed`` (``duration`` s), and score it."""
    from ident.compare import compare_flight
    from ident.report import identify_flight
    from palletrone_logs import load
    from replay.flight import FlightAnalysis
    from replay.params import load_profile
    from replay.randomflight import RandomFlightError, describe, draw, write_spec

    t = time.perf_counter()
    spec = draw(seed, duration=duration)
    with tempfile.TemporaryDirectory(dir=workdir, prefix=f"accuracy-{seed}-") as tmp:
        try:
            files = write_spec(spec, Path(tmp) / f"random-{seed}")
        except RandomFlightError as err:  # the simulated vehicle lost control: no flight to analyse
            return FlightScore(seed, flight_classes(spec), describe(spec), error=str(err))
        log = load(files.log, topics=files.topics) if files.topics is not None else load(files.log)
    fa = FlightAnalysis(log, load_profile("paper"))
    report = identify_flight(fa).to_json()
    cmp = compare_flight(fa, None, keep_outputs=False)
    sc = score_flight(spec, log, report, cmp, fa)
    sc.describe = describe(spec)
    sc.seconds = time.perf_counter() - t
    return sc


def _run_one(args: tuple[int, float]) -> FlightScore:
    return run_flight(*args)


def run_flights(seeds: Sequence[int], duration: float = DURATION_S, jobs: int = 2,
                progress: bool = False) -> list[FlightScore]:
    """:func:`run_flight` of every seed, over ``jobs`` processes (spawned, one BLAS thread each), in seed order."""
    todo = [(int(s), float(duration)) for s in seeds]
    out: list[FlightScore] = []
    if jobs <= 1:
        for a in todo:
            out.append(_run_one(a))
            if progress:
                print(f"flight {a[0]}: {out[-1].seconds:.1f} s {out[-1].fails() or 'ok'}", flush=True)
        return out
    import multiprocessing as mp

    from ident.batch import one_blas_thread

    with one_blas_thread(), mp.get_context("spawn").Pool(jobs) as pool:  # the workers inherit one BLAS thread each
        for sc in pool.imap_unordered(_run_one, todo):
            out.append(sc)
            if progress:
                print(f"flight {sc.seed}: {sc.seconds:.1f} s {sc.error or sc.fails() or 'ok'}", flush=True)
    return sorted(out, key=lambda s: s.seed)


# -- over flights ------------------------------------------------------------------------------------------------------


def _pct(x: Sequence[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(x, dtype=float), q)) if len(x) else None


@dataclass
class Summary:
    """The figures over a set of flights (``ok``: every target met; ``silent``: flights missing a target with no
    warning saying so, per figure)."""

    flights: int
    refused: int
    values: dict[str, dict[str, Any]]
    ok: dict[str, bool]
    failing: dict[str, list[int]]
    silent: dict[str, list[int]]


def summarize(scores: Iterable[FlightScore]) -> Summary:
    """The figures of :data:`FIGURES` over ``scores`` (flights refused by the simulator left out and counted)."""
    all_scores = list(scores)
    sc = [s for s in all_scores if s.error is None]
    mass = [e for s in sc for e in s.mass_err]
    com = [e for s in sc for e in s.com_err_mm]
    dob = [s.dob_ratio for s in sc if s.dob_ratio is not None]
    best = [s.rmse["best"] / s.dob_rmse for s in sc if s.rmse.get("best") is not None and s.dob_rmse]
    onb = [s.onboard for s in sc if s.onboard is not None]
    flagged, tp = sum(s.dist_flagged for s in sc), sum(s.dist_tp for s in sc)
    true, hits = sum(s.dist_true for s in sc), sum(s.dist_hits for s in sc)
    prec = tp / flagged if flagged else None
    rec = hits / true if true else None
    mass_w = [(e, w) for s in sc for e, w in zip(s.mass_err, s.mass_warned, strict=True)]
    com_w = [(e, w) for s in sc for e, w in zip(s.com_err_mm, s.com_warned, strict=True)]
    confident = [e for e, w in mass_w if not w]
    fa, miss = flagged - tp, true - hits
    fa_w, miss_w = sum(s.dist_fa_warned for s in sc), sum(s.dist_miss_warned for s in sc)
    values: dict[str, dict[str, Any]] = {
        "phantom": {"count": sum(len(s.phantom) for s in sc), "boundaries": sum(len(s.phantom) for s in sc),
                    "unwarned": sum(not w for s in sc for w in s.phantom_warned)},
        "gust_as_cargo": {"count": sum(len(s.gust_as_cargo) for s in sc),
                          "unwarned": sum(not w for s in sc for w in s.gust_as_cargo_warned)},
        "cargo_missed": {"count": sum(len(s.cargo_missed) for s in sc), "of": sum(s.cargo_events for s in sc),
                         "unscored": sum(s.cargo_events_unscored for s in sc)},
        "mass_err": {"p50": _pct(mass, 50), "p95": _pct(mass, 95), "max": _pct(mass, 100), "n": len(mass),
                     "withheld": sum(s.mass_withheld for s in sc), "over": sum(e > MASS_REL for e, _ in mass_w),
                     "over_unwarned": sum(e > MASS_REL and not w for e, w in mass_w),
                     "confident_n": len(confident), "confident_p95": _pct(confident, 95),
                     "confident_max": _pct(confident, 100)},
        "com_err": {"p50": _pct(com, 50), "p95": _pct(com, 95), "max": _pct(com, 100), "n": len(com),
                    "over": sum(e > COM_MM for e, _ in com_w),
                    "over_unwarned": sum(e > COM_MM and not w for e, w in com_w)},
        "inertia_wrong": {"count": sum(len(s.inertia_wrong) for s in sc),
                          "of": sum(s.inertia_checked for s in sc)},
        "disturbances": {"precision": prec, "recall": rec, "flagged": flagged, "true_positives": tp,
                         "true_spans": true, "hits": hits, "false_alarms": fa, "false_alarms_unwarned": fa - fa_w,
                         "misses": miss, "misses_unwarned": miss - miss_w},
        "dob_ratio": {"p50": _pct(dob, 50), "p95": _pct(dob, 95), "max": _pct(dob, 100), "n": len(dob)},
        "best_ratio": {"p50": _pct(best, 50), "p95": _pct(best, 95), "max": _pct(best, 100), "n": len(best)},
        "onboard": {"p50": _pct(onb, 50), "p95": _pct(onb, 95), "max": _pct(onb, 100), "n": len(onb),
                    "over": sum(o > ONBOARD_REL for o in onb)},
    }
    v = values
    ok = {
        "phantom": v["phantom"]["count"] == 0,
        "gust_as_cargo": v["gust_as_cargo"]["count"] == 0,
        "cargo_missed": v["cargo_missed"]["count"] == 0,
        "mass_err": v["mass_err"]["p95"] is None or v["mass_err"]["p95"] <= MASS_REL,
        "com_err": v["com_err"]["p95"] is None or v["com_err"]["p95"] <= COM_MM,
        "inertia_wrong": v["inertia_wrong"]["count"] == 0,
        "disturbances": (prec is None or prec >= DIST_PR) and (rec is None or rec >= DIST_PR),
        "dob_ratio": v["dob_ratio"]["max"] is None or v["dob_ratio"]["max"] <= DOB_RATIO,
        "best_ratio": True,  # reported, no target
        "onboard": v["onboard"]["over"] == 0,
    }
    failing = {f: [s.seed for s in sc if f in s.fails()] for f in FIGURES}
    silent = {f: [s.seed for s in sc if f in s.silent_fails()] for f in FIGURES}
    return Summary(len(sc), len(all_scores) - len(sc), values, ok, failing, silent)


def _f(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def _seeds(seeds: list[int], n: int = 12) -> str:
    if not seeds:
        return "-"
    return ", ".join(map(str, seeds[:n])) + (f" … (+{len(seeds) - n})" if len(seeds) > n else "")


def markdown(scores: Sequence[FlightScore], header: str = "", compact: bool = False) -> str:
    """The tables: one row per figure over every flight, the per-class breakdown, the human-force RMSE per estimator
    and class with the winners, then (unless ``compact``: the README's) the failing flights."""
    s = summarize(scores)
    v = s.values
    pr = v["disturbances"]
    mark = {True: "met", False: "**not met**"}
    rows = [
        ("phantom mass segments (boundary with no true event within 0.5 s)", "0",
         f"{v['phantom']['count']} boundaries ({v['phantom']['unwarned']} unwarned)", "phantom"),
        ("gusts or pulls reported as cargo", "0",
         f"{v['gust_as_cargo']['count']} ({v['gust_as_cargo']['unwarned']} unwarned)", "gust_as_cargo"),
        ("cargo events missed, or placed > 0.3 s off", "0",
         f"{v['cargo_missed']['count']} of {v['cargo_missed']['of']} ({v['cargo_missed']['unscored']} more in the "
         f"first {SETTLE_S:g} s, not scored)", "cargo_missed"),
        ("mass error per true segment (p50 / p95 / max)", "p95 ≤ 0.5 %",
         f"{_f(_m(v['mass_err']['p50']), '.2f')} / {_f(_m(v['mass_err']['p95']), '.2f')} / "
         f"{_f(_m(v['mass_err']['max']), '.2f')} % ({v['mass_err']['n']} segments, {v['mass_err']['withheld']} "
         f"withheld; {v['mass_err']['over']} over 0.5 %, {v['mass_err']['over_unwarned']} of them unwarned; the "
         f"{v['mass_err']['confident_n']} segments with no warning: p95 {_f(_m(v['mass_err']['confident_p95']), '.2f')}"
         f" / max {_f(_m(v['mass_err']['confident_max']), '.2f')} %)", "mass_err"),
        ("CoM offset error, horizontal (p50 / p95 / max)", "p95 ≤ 3 mm",
         f"{_f(v['com_err']['p50'], '.1f')} / {_f(v['com_err']['p95'], '.1f')} / {_f(v['com_err']['max'], '.1f')} mm"
         f" ({v['com_err']['over']} over 3 mm, {v['com_err']['over_unwarned']} unwarned)", "com_err"),
        ("inertia wrong by > 10 % yet reported identifiable", "0",
         f"{v['inertia_wrong']['count']} of {v['inertia_wrong']['of']} identifiable axes", "inertia_wrong"),
        ("disturbance spans vs external_wrench_truth (precision / recall)", "≥ 0.95 each",
         f"{_f(pr['precision'], '.2f')} / {_f(pr['recall'], '.2f')} ({pr['true_positives']} of {pr['flagged']} "
         f"flagged; {pr['hits']} of {pr['true_spans']} true spans; false alarms {pr['false_alarms']} "
         f"({pr['false_alarms_unwarned']} unwarned), misses {pr['misses']} ({pr['misses_unwarned']} unwarned))",
         "disturbances"),
        ("DOB human-force RMSE / textbook DOB's (p50 / p95 / max)", "≤ 1.02 ×",
         f"{_f(v['dob_ratio']['p50'], '.4f')} / {_f(v['dob_ratio']['p95'], '.4f')} / "
         f"{_f(v['dob_ratio']['max'], '.4f')}", "dob_ratio"),
        ("best estimator's human-force RMSE / the DOB's (p50 / p95 / max)", "reported per class",
         f"{_f(v['best_ratio']['p50'], '.2f')} / {_f(v['best_ratio']['p95'], '.2f')} / "
         f"{_f(v['best_ratio']['max'], '.2f')}", "best_ratio"),
        ("replay vs onboard_estimate, max relative deviation (p50 / p95 / max)", "≤ 1e-6 every flight",
         f"{_f(v['onboard']['p50'], '.1e')} / {_f(v['onboard']['p95'], '.1e')} / {_f(v['onboard']['max'], '.1e')}; "
         f"{v['onboard']['over']} flights over", "onboard"),
    ]
    out = [header.rstrip(), ""] if header else []
    out += [f"{s.flights} flights scored ({s.refused} refused by the simulator: lost control).", "",
            "| figure | target | measured | status | failing flights (seeds) | of them with a miss the product "
            "does not warn of |",
            "| --- | --- | --- | --- | --- | --- |"]
    for name, target, measured, key in rows:
        status = "reported" if key == "best_ratio" else mark[s.ok[key]]
        out.append(f"| {name} | {target} | {measured} | {status} | {_seeds(s.failing[key])} | "
                   f"{_seeds(s.silent[key])} |")
    out += ["", "Per flight class (a flight is in every class it fits; counts are flights missing the figure's "
            "target):", "",
            "| class | flights | phantom | gust as cargo | cargo missed | mass p95 % | CoM p95 mm | inertia wrong "
            "| dist. P / R | DOB / textbook max | best / DOB p50 | onboard over 1e-6 |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    ok_scores = [x for x in scores if x.error is None]
    classes = sorted({c for x in ok_scores for c in x.classes}, key=lambda c: (_class_order(c), c))
    for c in ["all flights", *classes]:
        sub = ok_scores if c == "all flights" else [x for x in ok_scores if c in x.classes]
        cs = summarize(sub)
        cv = cs.values
        out.append(
            f"| {c} | {cs.flights} | {len(cs.failing['phantom'])} | {len(cs.failing['gust_as_cargo'])} | "
            f"{len(cs.failing['cargo_missed'])} | {_f(_m(cv['mass_err']['p95']), '.2f')} | "
            f"{_f(cv['com_err']['p95'], '.1f')} | {len(cs.failing['inertia_wrong'])} | "
            f"{_f(cv['disturbances']['precision'], '.2f')} / {_f(cv['disturbances']['recall'], '.2f')} | "
            f"{_f(cv['dob_ratio']['max'], '.3f')} | {_f(cv['best_ratio']['p50'], '.2f')} | "
            f"{cv['onboard']['over']} |")
    out += ["", "Human-force RMSE (fx, fy, fz together, N, after 0.5 s, against `human_wrench_truth`) per estimator, "
            "median over the flights of each class (the lowest in bold), which estimator wins (lowest median), the "
            "causal one that wins (what runs on board), and on how many of the class's flights the winner is the "
            "lowest:", ""]
    names = sorted({n for x in ok_scores for n in x.rmse if n != "best"}, key=_est_order)
    out += ["| class | flights | " + " | ".join(names) + " | wins | causal wins | winner lowest on |",
            "| --- | --- |" + " --- |" * (len(names) + 3)]
    for c in ["all flights", *classes]:
        sub = ok_scores if c == "all flights" else [x for x in ok_scores if c in x.classes]
        med = {n: _pct([x.rmse[n] for x in sub if x.rmse.get(n) is not None], 50) for n in names}
        have = {n: m for n, m in med.items() if m is not None}
        lo = min(have.values(), default=None)
        cells = [("**" + _f(m, ".2f") + "**") if m is not None and m == lo else _f(m, ".2f") for m in med.values()]
        win = min(have, key=lambda n: have[n]) if have else "-"
        causal = {n: m for n, m in have.items() if n in CAUSAL}
        cwin = min(causal, key=lambda n: causal[n]) if causal else "-"
        lowest = sum(1 for x in sub if x.rmse.get(win) is not None and all(
            x.rmse[win] <= (v if v is not None else math.inf) for n, v in x.rmse.items() if n != "best"))
        out.append(f"| {c} | {len(sub)} | " + " | ".join(cells) + f" | {win} | {cwin} | {lowest} of {len(sub)} |")
    if compact:
        return "\n".join(out) + "\n"
    bad = [x for x in ok_scores if x.fails()]
    if bad:
        out += ["", "Flights missing a target (warned: the product's warnings on the flight say so):", "",
                "| seed | classes | missed | warned |", "| --- | --- | --- | --- |"]
        for x in bad:
            f, silent = x.fails(), x.silent_fails()
            missed = "; ".join(f"{k}: {v}" for k, v in f.items())
            out.append(f"| {x.seed} | {', '.join(x.classes)} | {missed} | "
                       f"{', '.join(k for k in f if k not in silent) or '-'} |")
    refused = [x for x in scores if x.error is not None]
    if refused:
        out += ["", "Refused flights: " + "; ".join(f"{x.seed}: {x.error}" for x in refused)]
    return "\n".join(out) + "\n"


def _m(x: float | None) -> float | None:
    return None if x is None else 100.0 * x


_CLASS_ORDER = ("cargo", "cargo from the start", "push", "yaw twist", "pull (tether)", "gust", "hover only",
                "no quiet start", "IMU at a divisor", "logger stall", "tracking lost", "jitter > 10 %")


def _class_order(c: str) -> int:
    if c in _CLASS_ORDER:
        return _CLASS_ORDER.index(c)
    return 100 if c.startswith("loop") else 200


_EST_ORDER = ("dob", "kf", "ukf", "momentum", "dob-id", "zero-phase", "kf-rts")
CAUSAL = ("dob", "kf", "ukf", "momentum")
"""The estimators that could run on board (each sample from the past only); the others are post-flight."""


def _est_order(n: str) -> tuple[int, str]:
    return (_EST_ORDER.index(n) if n in _EST_ORDER else 99, n)
