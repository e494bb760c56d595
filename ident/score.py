"""Scoring an identification against the truth a simulated flight logs — the only place identification meets it.

Truth is for judging, never an input: ``human_wrench_truth``, ``external_wrench_truth`` and ``mass_truth`` exist only
in simulated logs, and no identification, estimator or replay reads them (``tests/ident/test_truth_wall.py`` holds
the wall: the same report with and without them, and no estimation module names them). This module, the
comparison's RMSE and disturbance score (:mod:`ident.compare`) and the review's truth plots are the readers; what
they compute is a score *beside* the figure, never the figure.

:func:`truth_handle_arm` fits ``x_h - x_c`` from the truth's own pitch torque; :func:`score_identification` gives,
for an identification report (:meth:`ident.report.FlightReport.to_json`), the error of every figure the log's truth
can judge (``None`` where the figure was not identified or the truth cannot say). :func:`score_disturbances` scores
the event timeline's disturbance spans against ``external_wrench_truth`` (precision and recall; the matching rule
is in its docstring).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from palletrone_logs import FlightLog
from replay.sanitize import increasing

from .events import DIST_FORCE_N, DIST_MERGE_S, DIST_MIN_S, SETTLE_S, Span, dilate, runs

FloatArray = NDArray[np.float64]

PUSH_N = 3.0
"""N: the truth's vertical force above which a sample is a vertical push (what the arm is fitted on)."""


def truth_handle_arm(log: FlightLog) -> float | None:
    """``x_h - x_c`` (m) from ``human_wrench_truth``: its pitch torque about the CoM fitted on its vertical and forward
    force over the vertical pushes (Eq. 2: ``t_y = (z_h - z_c) f_x - (x_h - x_c) f_z``); ``None`` without truth or
    without a vertical push of more than :data:`PUSH_N` on at least 10 samples."""
    if "human_wrench_truth" not in log or not log["human_wrench_truth"].has("fx", "fz", "ty"):
        return None
    hw = log["human_wrench_truth"]
    f, ty = hw.columns("fz", "fx"), hw["ty"]
    push = np.abs(f[:, 0]) > PUSH_N
    if push.sum() < 10:
        return None
    coef, *_ = np.linalg.lstsq(f[push], ty[push], rcond=None)
    return -float(coef[0])


def truth_segment_masses(log: FlightLog, segments: list[dict[str, Any]]) -> list[float | None]:
    """The median of ``mass_truth`` (kg) over each mass segment of a report (``t_start_s``/``t_end_s``: s from the
    first IMU sample), ``None`` without that truth."""
    if "mass_truth" not in log or not log["mass_truth"].has("mass") or len(log["mass_truth"]) == 0 or "imu" not in log:
        return [None] * len(segments)
    m = log["mass_truth"]
    t = (np.asarray(m.t_ns) - int(log["imu"].t_ns[0])) * 1e-9
    out: list[float | None] = []
    for seg in segments:
        inside = (t >= seg["t_start_s"]) & (t <= seg["t_end_s"])
        out.append(float(np.median(m["mass"][inside])) if inside.any() else None)
    return out


def score_identification(log: FlightLog, report: dict[str, Any]) -> dict[str, Any]:
    """The errors (identified - truth) of a report's figures that the log's truth can judge: per mass segment
    ``mass_error_kg`` (against the median ``mass_truth`` over the segment) and ``handle_arm_error_m`` (against
    :func:`truth_handle_arm`), with the truth values beside them. ``None`` where either side is missing."""
    segs = report.get("mass_segments") or []
    truths = truth_segment_masses(log, segs)
    per_seg = []
    for seg, mt in zip(segs, truths, strict=True):
        m = seg.get("mass_kg")
        ok = m is not None and mt is not None and np.isfinite(m)
        per_seg.append({"mass_truth_kg": mt, "mass_error_kg": float(m - mt) if ok else None})
    arm_t = truth_handle_arm(log)
    arm = report.get("handle_arm_m")
    arm_ok = arm is not None and arm_t is not None and np.isfinite(arm)
    return {"segments": per_seg, "handle_arm_truth_m": arm_t,
            "handle_arm_error_m": float(arm - arm_t) if arm_ok else None}  # type: ignore[operator]


# -- disturbances against external_wrench_truth -------------------------------------------------------------------

TRUE_FORCE_N = DIST_FORCE_N
"""N: the external force above which the truth has a disturbance — the detector's own force threshold
(:data:`ident.events.DIST_FORCE_N`): a weaker force is one it does not claim to see."""
TRUE_MIN_S, TRUE_MERGE_S = DIST_MIN_S, DIST_MERGE_S
"""s: a true span lasts at least :data:`TRUE_MIN_S` (gaps shorter than :data:`TRUE_MERGE_S` closed), the detector's
own minimum duration and gap (:data:`ident.events.DIST_MIN_S`, :data:`~ident.events.DIST_MERGE_S`)."""
MATCH_SLACK_S = 0.2
"""s: how far apart a flagged and a true span may be and still match — the detector's delay behind the force (the
DOB's Q_t at 15 rad/s and its 0.1 s moving average: ~0.15 s) with a margin."""


class TimedSpan(Protocol):
    """Anything with a start and an end in s from the first IMU sample (:class:`~ident.events.Span`,
    :class:`~ident.events.Disturbance`)."""

    @property
    def t_start_s(self) -> float: ...

    @property
    def t_end_s(self) -> float: ...


@dataclass(frozen=True)
class DisturbanceScore:
    """The disturbance spans of a flight scored against its ``external_wrench_truth`` (:func:`score_disturbances`).

    ``truth_spans``: the true spans; ``flagged``: how many spans the detector flagged; ``true_positives``: the
    flagged spans that match a true span (the others are false alarms); ``hits``: the true spans matched by a flagged
    one (the others are misses). ``precision = true_positives / flagged`` (``None`` when nothing was flagged),
    ``recall = hits / len(truth_spans)`` (``None`` when the truth has no span)."""

    truth_spans: tuple[Span, ...]
    flagged: int
    true_positives: int
    hits: int

    @property
    def false_alarms(self) -> int:
        return self.flagged - self.true_positives

    @property
    def misses(self) -> int:
        return len(self.truth_spans) - self.hits

    @property
    def precision(self) -> float | None:
        return self.true_positives / self.flagged if self.flagged else None

    @property
    def recall(self) -> float | None:
        return self.hits / len(self.truth_spans) if self.truth_spans else None

    def to_json(self) -> dict[str, Any]:
        """The ``disturbance_score`` object of ``palletrone-ident compare --json``."""
        return {"precision": self.precision, "recall": self.recall, "true_spans": len(self.truth_spans),
                "flagged": self.flagged, "true_positives": self.true_positives, "false_alarms": self.false_alarms,
                "hits": self.hits, "misses": self.misses, "truth": [s.to_json() for s in self.truth_spans],
                "rule": {"force_N": TRUE_FORCE_N, "min_duration_s": TRUE_MIN_S, "merge_s": TRUE_MERGE_S,
                         "slack_s": MATCH_SLACK_S, "settle_s": SETTLE_S}}


def external_force_spans(t_s: FloatArray, force: FloatArray, dt: float, *,
                         settle_s: float = SETTLE_S) -> list[Span]:
    """The true disturbance spans of an external force: where ``|force| >= TRUE_FORCE_N`` for at least
    :data:`TRUE_MIN_S` (gaps shorter than :data:`TRUE_MERGE_S` closed), counted from ``settle_s`` on (the detector
    flags nothing before it: a span that starts earlier is cut there, then its duration checked).

    ``t_s`` (N,) s from the first IMU sample, a uniform grid of step ``dt`` s; ``force`` (N, 3) N, body FRD (the
    ``fx fy fz`` of ``external_wrench_truth`` on that grid). The moment (``tx ty tz``) makes no span of its own: a
    torque without a force is what a person's twist at the handle is, which no rule can tell from a disturbance.
    A span is ``[t_s[a], t_s[b - 1]]`` over its samples ``a … b - 1``, as the detector's are."""
    on = (np.linalg.norm(force, axis=1) >= TRUE_FORCE_N) & (t_s >= settle_s)
    gap = round(TRUE_MERGE_S / dt)
    on = ~dilate(~dilate(on, gap // 2), gap // 2) & (t_s >= settle_s)  # close short gaps (never before settle_s)
    return [Span(float(t_s[a]), float(t_s[b - 1])) for a, b in runs(on) if (b - a) * dt >= TRUE_MIN_S - 1e-9]


def _matches(a: TimedSpan, b: TimedSpan, slack_s: float) -> bool:
    return a.t_start_s <= b.t_end_s + slack_s and b.t_start_s <= a.t_end_s + slack_s


def score_disturbances(flagged: Sequence[TimedSpan], truth: Sequence[Span], *,
                       slack_s: float = MATCH_SLACK_S) -> DisturbanceScore:
    """Precision and recall of ``flagged`` spans (the event timeline's disturbances) against the ``truth`` spans
    (:func:`external_force_spans`). Times are s from the first IMU sample.

    The matching rule: a flagged span and a true span *match* when they overlap once the true span is widened by
    ``slack_s`` on each side (:data:`MATCH_SLACK_S`, the detector's delay), i.e. ``flag.start <= true.end + slack``
    and ``true.start <= flag.end + slack``. A flagged span that matches some true span is a true positive, else a
    false alarm; a true span that some flagged span matches is a hit, else a miss. ``precision = true positives /
    flagged``, ``recall = hits / true spans``; one flagged span may hit two true spans (and two flags one true span)
    — precision counts flags, recall true spans, so neither is counted twice."""
    tp = sum(any(_matches(f, t, slack_s) for t in truth) for f in flagged)
    hits = sum(any(_matches(f, t, slack_s) for f in flagged) for t in truth)
    return DisturbanceScore(tuple(truth), len(flagged), tp, hits)


def disturbance_score(log: FlightLog, t_ns: NDArray[np.int64],
                      flagged: Sequence[TimedSpan]) -> DisturbanceScore | None:
    """``flagged`` (the event timeline's disturbances, s from ``t_ns[0]``) scored against the log's
    ``external_wrench_truth`` (:func:`score_disturbances`), the truth's force (N, body FRD) held onto ``t_ns`` (N,)
    int64 ns, the IMU stamps, by linear interpolation of its finite samples with increasing stamps (the edge values
    held beyond them). ``None`` when the log has no such stream (a real flight), it lacks ``fx fy fz``, or fewer than
    two of its samples or of the IMU stamps are usable."""
    if "external_wrench_truth" not in log or len(t_ns) < 2:
        return None
    s = log["external_wrench_truth"]
    if not s.has("fx", "fy", "fz"):
        return None
    st = np.asarray(s.t_ns)
    f = s.columns("fx", "fy", "fz")
    keep = np.all(np.isfinite(f), axis=1)
    st, f = st[keep], f[keep]
    later = increasing(st)
    st, f = st[later], f[later]
    if len(st) < 2:
        return None
    t0 = int(t_ns[0])
    t_s = (np.asarray(t_ns) - t0).astype(np.float64) * 1e-9
    x = (st - t0) * 1e-9
    force = np.column_stack([np.interp(t_s, x, f[:, j]) for j in range(3)])
    dt = float(np.median(np.diff(t_s)))
    return score_disturbances(flagged, external_force_spans(t_s, force, dt))
