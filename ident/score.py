"""Scoring an identification against the truth a simulated flight logs — the only place identification meets it.

Truth is for judging, never an input: ``human_wrench_truth`` and ``mass_truth`` exist only in simulated logs, and no
identification, estimator or replay reads them (``tests/ident/test_truth_wall.py`` holds the wall: the same report
with and without them, and no estimation module names them). This module, the comparison's RMSE
(:mod:`ident.compare`) and the review's truth plots are the readers; what they compute is a score *beside* the
figure, never the figure.

:func:`truth_handle_arm` fits ``x_h - x_c`` from the truth's own pitch torque; :func:`score_identification` gives,
for an identification report (:meth:`ident.report.FlightReport.to_json`), the error of every figure the log's truth
can judge (``None`` where the figure was not identified or the truth cannot say).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from palletrone_logs import FlightLog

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
