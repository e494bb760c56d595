"""What every analysis of this package checks before it starts, and the figures it never reports.

Before (:func:`check_inputs`, called by :func:`ident.cli.identify_details` and :func:`ident.compare.compare_flight`,
so also by ``palletrone-ident batch``, ``palletrone-ident regress`` and the review):

* the time base of ``imu`` (:func:`time_base_problem`): no samples, one sample, every stamp the same, stamps running
  backwards (more steps down than up: a reversed log), or less than :data:`MIN_SECONDS` of increasing stamps. Each
  is a :class:`FlightDataError` naming the file, the stream and the problem (exit 2), never an internal error.
* the quality gate (:func:`palletrone_logs.quality.gate`): a log that fails a check catching wrong units or frames
  (g units, an FLU IMU, non-unit quaternions, a gyro in deg/s, a quaternion stored xyzw, an ENU pose declared NED,
  thrust in grams or kgf) is refused with a :class:`~palletrone_logs.quality.QualityGateError` naming the file and
  the failed check, unless the caller asks to ignore it (``--ignore-quality``): then the analysis runs and every
  failed check is a warning of its report.

The warnings include, whatever the quality gate says, why the replay cannot reproduce the vehicle's own
``onboard_estimate`` on this log (:func:`replay.estimate.onboard_limits`: the IMU logged at a divisor of the loop
rate, a logger stall).

After (:func:`withhold_implausible`, on the identification's report): a figure no vehicle of this kind can have is
replaced by ``None`` (JSON ``null``, ``-`` in text) with a warning saying why, never reported as a number:

* a mass (every segment's, and every route's) that is infinite or outside :data:`PLAUSIBLE` × the nominal mass
  m̄ (0.2-5 ×: the paper's payload limit is 1.5 m̄); the CoM offset of that segment too (it is a torque divided by that
  mass);
* an inertia J_ii that is not positive or outside :data:`PLAUSIBLE` × the nominal J_ii (it is then also not
  ``identifiable``, and ``implausible`` says why; its products of inertia are withheld with it). A nominal J_ii that
  is itself no such vehicle's — outside :data:`SIZE_PLAUSIBLE` × ``m̄ r_arm²``, the inertia of the nominal mass on the
  rotors' ring (the lab profile's 0.002 kg·m² against ~0.46) — is not a reference: J_ii is then judged against
  ``m̄ r_arm²`` with the same :data:`SIZE_PLAUSIBLE`;
* a handle arm ``x_h - x_c`` of the other sign than the nominal one, or outside :data:`ARM_PLAUSIBLE` × its
  magnitude (0.2-3 ×).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from palletrone_logs import FlightLog, Stream
from palletrone_logs.errors import LogError
from palletrone_logs.quality import gate
from replay.estimate import onboard_limits
from replay.flight import drop_degenerate as drop_degenerate  # re-exported: the flight's one cleaning uses it
from replay.flight import time_base_problem as _time_base_problem
from replay.params import Params

MIN_SECONDS = 1.0
"""Seconds of IMU samples with increasing stamps an analysis needs (the mass routes look for 0.5 s without contact
and cargo steps of 1 s; the comparison settles for 0.5 s)."""
PLAUSIBLE = (0.2, 5.0)
ARM_PLAUSIBLE = (0.2, 3.0)
SIZE_PLAUSIBLE = (0.1, 5.0)
"""× ``m̄ r_arm²``: the inertia a vehicle of the nominal mass and the rotors' arm can have (a radius of gyration from
~0.32 to ~2.2 arm lengths; the paper's 0.458 kg·m² is 0.66 × on its 7.635 kg and 0.3025 m arm)."""


class FlightDataError(LogError, ValueError):
    """A flight's data cannot be analysed (a degenerate time base); the message names the file and the stream."""


def time_base_problem(s: Stream, min_seconds: float = MIN_SECONDS) -> str | None:
    """What is wrong with the stamps of ``s`` for an analysis (a phrase after the stream's name), or ``None``
    (:func:`replay.flight.time_base_problem`, with this module's :data:`MIN_SECONDS` by default)."""
    return _time_base_problem(s, min_seconds)


def check_time_base(log: FlightLog, purpose: str, streams: Sequence[str] = ("imu",),
                    min_seconds: float = MIN_SECONDS) -> None:
    """Raise :class:`FlightDataError` when one of ``streams`` (those the log has; a missing stream is the analysis'
    own error) has a degenerate time base; ``purpose`` names the analysis in the message."""
    for name in streams:
        if name not in log:
            continue
        problem = time_base_problem(log[name], min_seconds)
        if problem is not None:
            raise FlightDataError(log.metadata.source_file or None,
                                  f"{name} {problem}; {purpose} needs at least {min_seconds:g} s of {name} samples "
                                  f"with increasing stamps")


def check_inputs(log: FlightLog, params: Params, purpose: str, *, ignore_quality: bool = False,
                 quality_checked: bool = False) -> list[str]:
    """The time base, then the quality gate (see the module docstring); returns the warnings for the report (the
    failed checks when ``ignore_quality``). ``quality_checked``: the caller has gated the log already (the review)."""
    check_time_base(log, purpose)
    limits = onboard_limits(log)  # what no replay of this log can reproduce (the on-board estimate)
    if quality_checked:
        return limits
    return [*gate(log, nominal_mass_kg=params.nominal.mass, ignore=ignore_quality), *limits]


def _outside(x: Any, nominal: float, bounds: tuple[float, float]) -> bool:
    """``x`` is a number outside ``bounds`` × ``nominal`` (nominal > 0; an infinity is outside). ``None`` and NaN (not
    computed: already ``null`` in the report) are not."""
    if x is None or np.isnan(float(x)):
        return False
    v = float(x)
    return not bounds[0] * nominal <= v <= bounds[1] * nominal


def _why(x: Any, nominal: float, bounds: tuple[float, float], unit: str) -> str:
    """Why ``x`` is outside ``bounds`` × ``nominal``, in words (the value itself is not repeated: it is withheld)."""
    v = float(x)
    if v <= 0:
        return "zero or negative"
    side = f"above {bounds[1]:g}" if v > bounds[1] * nominal else f"below {bounds[0]:g}"
    return f"{side} × the nominal {nominal:g} {unit}"


def withhold_implausible(rep: dict[str, Any], params: Params) -> list[str]:
    """Replace the implausible figures of an identification report ``rep`` (changed in place) by ``None``; returns
    one warning per figure withheld (see the module docstring)."""
    warnings: list[str] = []
    m_bar = float(params.nominal.mass)
    lo, hi = PLAUSIBLE
    span = f"{lo:g}-{hi:g} × the nominal"
    segs = rep.get("mass_segments", [])
    coms = rep.get("com_offset_by_segment", [])
    for i, seg in enumerate(segs if m_bar > 0 else []):
        if _outside(seg.get("mass_kg"), m_bar, PLAUSIBLE):
            warnings.append(f"mass of segment {i} is implausible ({_why(seg['mass_kg'], m_bar, PLAUSIBLE, 'kg')}; "
                            f"plausible: {span}): withheld, and its CoM offset")
            seg["mass_kg"], seg["mass_std_kg"] = None, None
            if i < len(coms):
                coms[i] = [None, None]
                if i == len(segs) - 1:
                    rep["com_offset_m"] = [None, None]
        for route, per_seg in rep.get("mass_methods", {}).items():
            entry = per_seg[i] if i < len(per_seg) else {}
            if _outside(entry.get("mass_kg"), m_bar, PLAUSIBLE):
                warnings.append(f"mass of segment {i} by {route} is implausible "
                                f"({_why(entry['mass_kg'], m_bar, PLAUSIBLE, 'kg')}): withheld")
                entry["mass_kg"], entry["mass_std_kg"] = None, None
    j_size = m_bar * float(params.vehicle.rotors.r_arm) ** 2  # kg m^2, the nominal mass on the rotors' ring
    refs: list[tuple[float, tuple[float, float], str]] = []
    for k, j in enumerate(float(j) for j in params.nominal.inertia):
        if j > 0 and not _outside(j, j_size, SIZE_PLAUSIBLE):
            refs.append((j, PLAUSIBLE, span))
        else:  # the nominal itself is no such vehicle's: judged by the vehicle's size instead
            refs.append((j_size, SIZE_PLAUSIBLE, f"{SIZE_PLAUSIBLE[0]:g}-{SIZE_PLAUSIBLE[1]:g} × m̄ r_arm² = "
                                                 f"{j_size:.3g} kg·m², the nominal J_{'xyz'[k] * 2} {j:g} being no "
                                                 "such vehicle's"))
    for i, inr in enumerate(rep.get("inertia_by_segment", [])):
        implausible = [False, False, False]
        for k, axis in enumerate("xyz"):
            j = inr["J_diag"][k]
            ref, bounds, said = refs[k]
            if j is not None and (float(j) <= 0 or (ref > 0 and _outside(j, ref, bounds))):
                warnings.append(f"inertia J_{axis}{axis} of segment {i} is implausible "
                                f"({_why(j, ref, bounds, 'kg·m²')}; plausible: {said}): withheld")
                inr["J_diag"][k], inr["J_std"][k], inr["identifiable"][k] = None, None, False
                implausible[k] = True
        inr["implausible"] = implausible
        if any(implausible):
            inr["J_products"] = None
    if rep.get("inertia_by_segment"):
        rep["inertia"] = rep["inertia_by_segment"][0]
    arm_bar = float(params.nominal.handle_arm)
    for key, what in (("handle_arm_m", "handle arm x_h - x_c"), ("handle_arm_dob_m", "handle arm from the DOB")):
        arm = rep.get(key)
        if arm is None or arm_bar == 0:
            continue
        signed = float(arm) * np.sign(arm_bar)
        if _outside(signed, abs(arm_bar), ARM_PLAUSIBLE):
            why = ("of the other sign than the nominal" if signed <= 0 else
                   _why(signed, abs(arm_bar), ARM_PLAUSIBLE, "m"))
            warnings.append(f"{what} is implausible ({why}; plausible: {ARM_PLAUSIBLE[0]:g}-{ARM_PLAUSIBLE[1]:g} × "
                            f"the nominal {arm_bar:g} m): withheld")
            rep[key] = None
    return warnings
