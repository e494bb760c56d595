"""Open-loop replay of the on-board estimators over a recorded flight: :func:`estimate` (the DOBs, the Eq. (8) wrench
and the admittance reference, once per flight, on the flight's own clock) and :func:`summary` (``estimate --json``).
The replay itself, its result and the applied wrench are :mod:`replay.onboard` (importable from here too).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from palletrone_logs import FlightLog
from replay.flight import FlightAnalysis
from replay.onboard import (
    BLOCK_ROWS,
    COLUMNS,
    DIVISOR_RATIO,
    DOB_CHANNELS,
    HUMAN_CHANNELS,
    INPUT_STREAMS,
    ONBOARD_LIMIT,
    REF_CHANNELS,
    EstimateResult,
    applied_wrench,
    deviation,
    hold,
    onboard_limits,
    replay_flight,
)
from replay.params import Params

__all__ = [
    "BLOCK_ROWS", "COLUMNS", "DIVISOR_RATIO", "DOB_CHANNELS", "HUMAN_CHANNELS", "INPUT_STREAMS", "ONBOARD_LIMIT",
    "REF_CHANNELS", "EstimateResult", "applied_wrench", "deviation", "estimate", "hold", "onboard_limits",
    "replay_flight", "summary",
]


def estimate(log: FlightLog | FlightAnalysis, params: Params | None = None, *,
             compare: bool = True) -> EstimateResult:
    """Recompute the DOB estimates, the Eq. (8) wrench and the admittance reference over ``log``, on the flight's own
    clock (:mod:`replay.flight`: the filters discretized at the rate the IMU was recorded at).

    ``log``: a loaded flight (with ``params``, the profile), or a :class:`~replay.flight.FlightAnalysis` (whose replay
    is then computed once and shared). ``compare``: also compute the deviation from the log's own
    ``onboard_estimate`` / ``reference``.
    """
    res = FlightAnalysis.of(log, params).replay  # once per flight
    return res if compare else replace(res, deviation={})


def summary(result: EstimateResult) -> dict[str, Any]:
    """The ``estimate --json`` object."""
    tab = result.table
    t = tab["t_ns"].to_numpy()
    stats = {c: {"mean": float(tab[c].mean()), "std": float(tab[c].std()), "min": float(tab[c].min()),
                 "max": float(tab[c].max())} for c in COLUMNS[1:]}
    return {
        "samples": len(tab),
        "t_start_ns": int(t[0]) if len(t) else None,
        "t_end_ns": int(t[-1]) if len(t) else None,
        "wrench_source": result.wrench_source,
        "channels": stats,
        "deviation": result.deviation,
        "max_rel_deviation": result.max_rel_deviation,
        "warnings": result.warnings,
    }
