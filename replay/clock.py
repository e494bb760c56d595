"""The flight's own clock (:func:`flight_clock`): the rate the ``imu`` was recorded at, which every block of a replay
is discretized at, and its gaps — the clock rule of :mod:`replay.flight`, where it is explained. :func:`at_rate`: a
profile at that rate."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.params import Params

IntArray = NDArray[np.int64]

GAP_FACTOR = 5.0
"""An IMU interval longer than this many median intervals is a gap (not part of the rate)."""
SAME_RATE = 1e-3
"""Relative difference below which the flight's rate is the profile's (the profile's value is kept exactly)."""


@dataclass(frozen=True)
class FlightClock:
    """The flight's own clock, read off the stamps of ``stream`` (``imu``).

    ``rate_hz``: what the replay discretizes at (the profile's when within :data:`SAME_RATE` of it);
    ``measured_hz``: 1 / mean interval without gaps; ``median_dt_s``; ``jitter``: std / mean of those intervals;
    ``gaps``: how many intervals are longer than :data:`GAP_FACTOR` median intervals, ``largest_gap_s`` the longest
    (0 without); ``profile_hz``: the profile's ``loop.rate_hz``; ``warnings``: what a user must know (another rate
    used, gaps)."""

    stream: str
    rate_hz: float
    measured_hz: float
    median_dt_s: float
    jitter: float
    gaps: int
    largest_gap_s: float
    profile_hz: float
    warnings: tuple[str, ...] = ()

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def from_log(self) -> bool:
        """Whether the replay runs at the log's rate rather than the profile's."""
        return self.rate_hz != self.profile_hz

    def to_json(self) -> dict[str, Any]:
        return {"stream": self.stream, "rate_hz": self.rate_hz, "measured_hz": self.measured_hz,
                "median_dt_s": self.median_dt_s, "jitter": self.jitter, "gaps": self.gaps,
                "largest_gap_s": self.largest_gap_s, "profile_hz": self.profile_hz, "from_log": self.from_log}


def flight_clock(t_ns: IntArray, profile_hz: float, stream: str = "imu") -> FlightClock:
    """The clock of stamps ``t_ns`` (N,) int64 ns (strictly increasing: :func:`clean` has dropped the others)
    against the profile's ``loop.rate_hz`` ``profile_hz`` (see the module docstring for the rule)."""
    t = np.asarray(t_ns, dtype=np.int64)
    if len(t) < 3:  # too few intervals to tell: the profile's rate
        return FlightClock(stream, profile_hz, profile_hz, 1.0 / profile_hz, 0.0, 0, 0.0, profile_hz)
    dt = np.diff(t).astype(np.float64)
    med = float(np.median(dt))
    gap = dt > GAP_FACTOR * med if med > 0 else np.zeros(len(dt), dtype=bool)
    regular = dt[~gap] if (~gap).any() else dt
    mean = float(np.mean(regular))
    measured = 1e9 / mean if mean > 0 else profile_hz
    jitter = float(np.std(regular) / mean) if mean > 0 else 0.0
    warnings: list[str] = []
    whole = float(round(measured))
    if abs(measured / profile_hz - 1.0) <= SAME_RATE:
        rate = float(profile_hz)
    else:
        rate = whole if whole >= 1.0 and abs(measured / whole - 1.0) <= SAME_RATE else float(measured)
        warnings.append(f"{stream} recorded at {measured:.4g} Hz, not the profile's loop.rate_hz {profile_hz:g} Hz: "
                        f"the replay's filters are discretized at the log's {rate:.6g} Hz")
    n_gaps = int(gap.sum())
    largest = float(dt[gap].max()) * 1e-9 if n_gaps else 0.0
    if n_gaps:
        worst = int(np.flatnonzero(gap)[np.argmax(dt[gap])])
        warnings.append(f"{stream}: {n_gaps} gap(s) of more than {GAP_FACTOR:g} sample periods (the largest "
                        f"{largest:.3f} s, {(int(t[worst]) - int(t[0])) * 1e-9:.3f} s after the start); the filters "
                        f"step through each as one sample")
    return FlightClock(stream, rate, measured, med * 1e-9, jitter, n_gaps, largest, float(profile_hz),
                       tuple(warnings))


def at_rate(params: Params, rate_hz: float) -> Params:
    """``params`` with ``loop.rate_hz`` = ``rate_hz`` (the same object when it already is)."""
    if params.loop.rate_hz == rate_hz:
        return params
    return dataclasses.replace(params, loop=dataclasses.replace(params.loop, rate_hz=float(rate_hz)))
