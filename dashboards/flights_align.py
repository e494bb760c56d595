"""The multi-flight review's names and clocks: each flight's entity-path-safe unique name (:func:`flight_names`) and
colour, and its ``flight_time`` zero (``--align``: :class:`Align`, :func:`parse_align`, :func:`flight_zero`; the
modes are described in :mod:`dashboards.flights`)."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .data import ReviewData
from .entities import FLIGHT_COLORS
from .entities import OVERLAYS as OVERLAYS  # the overlays' vocabulary lives in entities (re-exported here)
from .errors import AlignError, FlightNameError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

ALIGN_MODES = ("start", "takeoff", "push", "cargo", "offset")
TAKEOFF_THRUST_FRACTION = 0.8
TAKEOFF_RISE_M = 0.05
TAKEOFF_GROUND_M = 0.01


def safe_name(text: str) -> str:
    """``text`` as one entity-path part: letters, digits, ``_`` and ``-`` (anything else ``_``)."""
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_")
    return name or "flight"


def flight_names(paths: Sequence[str | Path]) -> list[str]:
    """One name per path, from its stem (a directory: its name), entity-path safe (:func:`safe_name`) and unique:
    a name seen already gets ``-2``, ``-3`` … in the order given."""
    out: list[str] = []
    seen: set[str] = set()
    for p in paths:
        q = Path(p)
        base = safe_name(q.name if q.is_dir() else q.stem)
        name, k = base, 2
        while name in seen:
            name, k = f"{base}-{k}", k + 1
        seen.add(name)
        out.append(name)
    return out


def flight_colors(n: int) -> list[tuple[int, int, int]]:
    return [FLIGHT_COLORS[i % len(FLIGHT_COLORS)] for i in range(n)]


@dataclass(frozen=True)
class Align:
    """``--align``: ``mode`` one of :data:`ALIGN_MODES`; ``offsets`` s per flight name (``offset`` only)."""

    mode: str = "start"
    offsets: dict[str, float] = field(default_factory=dict)

    def check_names(self, names: Sequence[str]) -> None:
        unknown = [n for n in self.offsets if n not in names]
        if unknown:
            raise FlightNameError(f"--align offset: no flight named {', '.join(map(repr, unknown))}; the flights "
                                  f"are {', '.join(names)}")


def parse_align(text: str) -> Align:
    """``start``, ``takeoff``, ``push``, ``cargo`` or ``offset:NAME=SECONDS[,NAME=SECONDS…]``."""
    t = text.strip()
    mode, sep, rest = t.partition(":")
    mode = mode.strip().lower()
    if mode in ("start", "takeoff", "push", "cargo") and not sep:
        return Align(mode)
    if mode != "offset":
        raise AlignError(f"--align {text!r}: expected start, takeoff, push, cargo or offset:NAME=SECONDS[,...]")
    offsets: dict[str, float] = {}
    for item in rest.split(","):
        name, eq, value = item.partition("=")
        name = name.strip()
        try:
            seconds = float(value)
        except ValueError:
            seconds = math.nan
        if not eq or not name or not math.isfinite(seconds):
            raise AlignError(f"--align {text!r}: {item.strip()!r} is not NAME=SECONDS (e.g. offset:flight2=12.5)")
        if name in offsets:
            raise AlignError(f"--align {text!r}: flight {name!r} is given twice")
        offsets[name] = seconds
    return Align("offset", offsets)


def total_thrust(data: ReviewData) -> tuple[IntArray, FloatArray] | None:
    """Stamps (ns) and total thrust (N): the sum of the rotors' measured thrusts, else the norm of the commanded
    force (``wrench_cmd``); ``None`` without either."""
    log = data.log
    act = log.get("actuators")
    if act is not None and len(act) and act.has("thrust_1", "thrust_2", "thrust_3", "thrust_4"):
        thrust = act.columns("thrust_1", "thrust_2", "thrust_3", "thrust_4").sum(axis=1)
        return np.asarray(act.t_ns, dtype=np.int64), np.asarray(thrust, dtype=float)
    w = log.get("wrench_cmd")
    if w is not None and len(w) and w.has("fx", "fy", "fz"):
        return np.asarray(w.t_ns, dtype=np.int64), np.asarray(np.linalg.norm(w.columns("fx", "fy", "fz"), axis=1))
    return None


def takeoff_ns(data: ReviewData) -> tuple[int | None, str]:
    """The first time the vehicle leaves the ground (the rule in the module docstring), on the log's clock, or
    ``None`` and why not."""
    log = data.log
    pose = log.get("pose")
    if pose is None or not len(pose) or not pose.has("z"):
        return None, "the log has no pose (takeoff is found from the height and the thrust)"
    thrust = total_thrust(data)
    if thrust is None:
        return None, "the log has no thrust (actuators thrust_* or wrench_cmd)"
    t_th, th = thrust
    weight = data.params.nominal.mass * data.params.vehicle.gravity
    if th[0] >= TAKEOFF_THRUST_FRACTION * weight:
        return None, (f"it starts in the air (thrust {th[0]:.1f} N at its first sample, >= "
                      f"{TAKEOFF_THRUST_FRACTION:.0%} of the nominal weight {weight:.1f} N): no takeoff in the log")
    t = np.asarray(pose.t_ns, dtype=np.int64)
    height = -(np.asarray(pose["z"], dtype=float) - float(pose["z"][0]))  # NED: up is -z; the ground at the start
    carried = np.interp((t - t_th[0]).astype(float), (t_th - t_th[0]).astype(float), th) >= (
        TAKEOFF_THRUST_FRACTION * weight)
    up = np.flatnonzero((height >= TAKEOFF_RISE_M) & carried)
    if not up.size:
        return None, (f"it never rises {TAKEOFF_RISE_M * 100:.0f} cm above its starting height with the thrust "
                      f"carrying {TAKEOFF_THRUST_FRACTION:.0%} of the nominal weight")
    on_ground = np.flatnonzero(height[: up[0]] <= TAKEOFF_GROUND_M)
    k = int(on_ground[-1]) if on_ground.size else int(up[0])
    return int(t[k]), ""


def flight_zero(data: ReviewData, align: Align, name: str) -> tuple[int, str | None]:
    """``flight_time`` zero of flight ``name`` on its log's clock (ns) and, when the event asked for is not in it,
    the warning (its start is then used)."""
    start = data.log.t_start_ns or 0
    if align.mode == "start":
        return start, None
    if align.mode == "offset":
        return start + round(align.offsets.get(name, 0.0) * 1e9), None
    if align.mode == "takeoff":
        t, why = takeoff_ns(data)
    else:
        ev = data.events
        if ev is None:
            t, why = None, "it has no event timeline (" + ("; ".join(data.missing) or "not analysed") + ")"
        else:
            key, what = ("contacts", "human push") if align.mode == "push" else ("cargo_events", "cargo event")
            items = ev.get(key) or []
            if items:
                first = min(float(e["t_start_s"] if align.mode == "push" else e["t_s"]) for e in items)
                t, why = data.t0_ns + round(first * 1e9), ""
            else:
                t, why = None, f"its event timeline has no {what}"
    if t is None:
        return start, f"flight {name}: no {align.mode} to align on: {why}; its start is used"
    return t, None
