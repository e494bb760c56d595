"""What-if: re-simulate a recorded flight closed loop, driven by its human wrench, with changed parameters.

The human wrench at the handle comes from ``human_wrench_truth`` when the log has it (its torque about the CoM is
turned back into a handle torque with the profile's CoM), else from the estimate (Eq. 8: the log's
``onboard_estimate``, or the replayed one): ``H_f = (f_x, f_y, f_z)`` and a yaw torque such that the lumped yaw torque
``e_t,z`` is reproduced (Eq. 3). Cargo follows ``mass_truth`` when logged (mass above the vehicle's, at its CoM).

Both the original and the changed parameters are simulated with the same wrench, seed and cargo, so the report
isolates the effect of the change; the recorded trajectory (``pose``) is compared with the original re-simulation
as a check of how well the simulator reproduces the flight.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from palletrone_logs import FlightLog
from palletrone_logs.errors import OutputError
from replay.errors import MissingStreamError
from replay.estimate import estimate, hold
from replay.params import Params
from replay.plant import Cargo
from replay.sim import SimResult, simulate

FloatArray = NDArray[np.float64]
OUTPUT_SUFFIXES = (".mcap", ".db3", ".bag", ".parquet", ".csv")


def check_output_suffix(path: Path) -> None:
    """Raise :class:`OutputError` unless ``path`` ends in a suffix :meth:`WhatIfResult.write` writes."""
    if path.suffix.lower() not in OUTPUT_SUFFIXES:
        raise OutputError(path, "whatif writes .mcap/.db3/.bag (the new flight) or .parquet/.csv (trajectories)")


def human_wrench(log: FlightLog, params: Params, t: NDArray[np.int64]) -> tuple[FloatArray, str]:
    """(N, 6) ``(H_f, H_t)`` N, N·m body FRD at the handle on stamps ``t``, and its source."""
    handle = np.asarray(params.vehicle.handle, dtype=float)
    arm = handle - np.asarray(params.vehicle.com, dtype=float)
    if "human_wrench_truth" in log and log["human_wrench_truth"].has("fx", "tx"):
        s = log["human_wrench_truth"]
        v = hold(np.asarray(s.t_ns), s.columns("fx", "fy", "fz", "tx", "ty", "tz"), t)
        h_t = v[:, 3:] - np.cross(arm, v[:, :3])  # Eq. (2) inverted: H_t = E_t - (p_h - p_c) x H_f
        return np.column_stack([v[:, :3], h_t]), "human_wrench_truth"
    if "onboard_estimate" in log and log["onboard_estimate"].has("human_fx"):
        s = log["onboard_estimate"]
        w = hold(np.asarray(s.t_ns), s.columns("human_fx", "human_fy", "human_fz", "human_tz"), t)
        src = "onboard_estimate"
    else:
        tab = estimate(log, params).table
        w = hold(tab["t_ns"].to_numpy(), tab[["human_fx", "human_fy", "human_fz", "human_tz"]].to_numpy(), t)
        src = "replayed estimate"
    out = np.zeros((len(t), 6))
    out[:, :3] = w[:, :3]
    out[:, 5] = w[:, 3] - (arm[0] * w[:, 1] - arm[1] * w[:, 0])  # Eq. (3): e_t,z = tau_z + (p_h - p_c) x H_f |z
    return out, src


def cargo_events(log: FlightLog, params: Params, t0: int) -> list[tuple[float, Cargo | None]]:
    if "mass_truth" not in log or len(log["mass_truth"]) == 0:
        return []
    s = log["mass_truth"]
    m = s["mass"]
    ts = (np.asarray(s.t_ns) - t0) * 1e-9
    events: list[tuple[float, Cargo | None]] = []
    last = None
    for ti, mi in zip(ts.tolist(), m.tolist(), strict=True):
        extra = round(mi - params.vehicle.mass, 6)
        if extra != last:
            events.append((max(ti, 0.0), Cargo(extra) if extra > 1e-9 else None))
            last = extra
    return events


@dataclass
class WhatIfResult:
    t_ns: NDArray[np.int64]
    base: SimResult
    changed: SimResult
    recorded: FloatArray | None
    report: dict[str, Any]
    params: Params

    def table(self) -> pd.DataFrame:
        d: dict[str, Any] = {"t_ns": self.t_ns}
        for tag, res in (("base", self.base), ("new", self.changed)):
            for i, c in enumerate("xyz"):
                d[f"{c}_{tag}"] = res.signals["position"][:, i]
            d[f"yaw_{tag}"] = res.signals["euler"][:, 2]
        if self.recorded is not None:
            for i, c in enumerate("xyz"):
                d[f"{c}_recorded"] = self.recorded[:, i]
        return pd.DataFrame(d)

    def write(self, path: Path, inputs: Iterable[str | Path | None] = ()) -> None:
        """Write the new flight (``.mcap``/``.db3``/``.bag``) or the trajectories (``.parquet``/``.csv``) to ``path``
        (atomically; an existing directory or one of ``inputs`` is refused)."""
        check_output_suffix(path)
        suffix = path.suffix.lower()
        if suffix in (".mcap", ".db3", ".bag"):
            from palletrone_logs.writers import write
            from replay.simlog import to_flight_log

            write(to_flight_log(self.changed, self.params, name="whatif", t0_ns=int(self.t_ns[0])), path,
                  inputs=inputs)
        else:
            from palletrone_logs.tabular import write_parquet
            from palletrone_logs.writers import atomic_path

            with atomic_path(path, inputs=inputs) as tmp:
                if suffix == ".parquet":
                    write_parquet(self.table(), tmp)
                else:
                    self.table().to_csv(tmp, index=False)

    def format(self) -> str:
        r = self.report
        lines = [f"whatif: {r['samples']} steps ({r['duration_s']:.1f} s), human wrench from {r['human_source']}, "
                 f"{len(r['cargo_events'])} cargo event(s)", f"  changes: {', '.join(r['changes'])}"]
        for tag in ("base", "new"):
            q = r[tag]
            lines.append(f"  {tag:<5} final position {np.round(q['final_position_m'], 3).tolist()} m, "
                         f"path {q['path_length_m']:.2f} m, peak speed {q['peak_speed_m_s']:.2f} m/s, "
                         f"saturated {100 * q['saturated_fraction']:.1f} %")
        d = r["difference"]
        lines.append(f"  new - base: position RMS {d['position_rms_m']:.4f} m, max {d['position_max_m']:.4f} m, "
                     f"yaw max {d['yaw_max_rad']:.4f} rad")
        if r.get("recorded_vs_base"):
            rb = r["recorded_vs_base"]
            lines.append(f"  recorded vs base re-simulation: position RMS {rb['position_rms_m']:.4f} m, "
                         f"max {rb['position_max_m']:.4f} m")
        return "\n".join(lines)


def _summary(res: SimResult) -> dict[str, Any]:
    p = res.signals["position"]
    v = res.signals["velocity"]
    return {
        "final_position_m": p[-1].tolist(),
        "path_length_m": float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))),
        "peak_speed_m_s": float(np.max(np.linalg.norm(v, axis=1))),
        "saturated_fraction": float(np.mean(res.signals["saturated"])),
    }


def whatif(log: FlightLog, base: Params, changed: Params, *, seed: int = 0) -> WhatIfResult:
    """Re-simulate ``log`` with ``base`` and ``changed`` parameters (same wrench, cargo and seed) and compare."""
    if base.loop.rate_hz != changed.loop.rate_hz:
        raise MissingStreamError("whatif compares runs at one control rate; do not change loop.rate_hz")
    ref = next((log[n] for n in ("imu", "human_wrench_truth", "onboard_estimate", "wrench_cmd") if n in log), None)
    if ref is None or len(ref) < 2:
        raise MissingStreamError(f"{log.metadata.source_file}: whatif needs a timed stream (imu, human_wrench_truth, "
                                 f"onboard_estimate or wrench_cmd); the log has {list(log)}")
    t0, t1 = int(ref.t_ns[0]), int(ref.t_ns[-1])
    dt_ns = round(1e9 * base.loop.dt)
    t = t0 + np.arange((t1 - t0) // dt_ns + 1, dtype=np.int64) * dt_ns
    h, src = human_wrench(log, base, t)
    events = cargo_events(log, base, t0)
    duration = len(t) * base.loop.dt
    runs = [simulate(p, duration, human=h, cargo_events=events, seed=seed) for p in (base, changed)]
    pb, pn = runs[0].signals["position"], runs[1].signals["position"]
    dp = np.linalg.norm(pn - pb, axis=1)
    report: dict[str, Any] = {
        "samples": len(t),
        "duration_s": duration,
        "human_source": src,
        "cargo_events": [[tt, None if c is None else c.mass] for tt, c in events],
        "changes": _changes(base, changed),
        "base": _summary(runs[0]),
        "new": _summary(runs[1]),
        "difference": {
            "position_rms_m": float(np.sqrt(np.mean(dp**2))),
            "position_max_m": float(np.max(dp)),
            "final_position_m": (pn[-1] - pb[-1]).tolist(),
            "yaw_max_rad": float(np.max(np.abs(runs[1].signals["euler"][:, 2] - runs[0].signals["euler"][:, 2]))),
        },
    }
    recorded = None
    if "pose" in log and len(log["pose"]):
        pose = log["pose"]
        recorded = hold(np.asarray(pose.t_ns), pose.columns("x", "y", "z"), t)
        body_origin = pb - np.asarray(base.vehicle.com, dtype=float)  # level flight: the CoM offset is not rotated
        e = np.linalg.norm(recorded - body_origin, axis=1)
        report["recorded_vs_base"] = {"position_rms_m": float(np.sqrt(np.mean(e**2))), "position_max_m": float(e.max())}
    return WhatIfResult(t, runs[0], runs[1], recorded, report, changed)


def _changes(a: Params, b: Params) -> list[str]:
    from dataclasses import fields, is_dataclass

    out: list[str] = []

    def walk(x: Any, y: Any, path: str) -> None:
        if is_dataclass(x) and not isinstance(x, type):
            for f in fields(x):
                walk(getattr(x, f.name), getattr(y, f.name), f"{path}.{f.name}" if path else f.name)
        elif x != y:
            out.append(f"{path}: {x} -> {y}")

    walk(a, b, "")
    return out or ["(none)"]
