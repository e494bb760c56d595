"""What-if: re-simulate a recorded flight closed loop, driven by its human wrench, with changed parameters.

The human wrench at the handle comes from the estimate (Eq. 8: the log's ``onboard_estimate``, or the replayed one;
never from truth): ``H_f = (f_x, f_y, f_z)`` and a yaw torque such that the lumped yaw torque
``e_t,z`` is reproduced (Eq. 3). Cargo, and any slow force that is not the person's, enters as the vertical force
the DOB saw beyond the Eq. (8) estimate, at the CoM (:func:`non_human_force`; truth is never read).

Both the original and the changed parameters are simulated with the same wrenches and seed, so the report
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
from replay.sim import SimResult, simulate

FloatArray = NDArray[np.float64]
OUTPUT_SUFFIXES = (".mcap", ".db3", ".bag", ".parquet", ".csv")


def check_output_suffix(path: Path) -> None:
    """Raise :class:`OutputError` unless ``path`` ends in a suffix :meth:`WhatIfResult.write` writes."""
    if path.suffix.lower() not in OUTPUT_SUFFIXES:
        raise OutputError(path, "whatif writes .mcap/.db3/.bag (the new flight) or .parquet/.csv (trajectories)")


def human_wrench(log: FlightLog, params: Params, t: NDArray[np.int64]) -> tuple[FloatArray, str]:
    """(N, 6) ``(H_f, H_t)`` N, N·m body FRD at the handle on stamps ``t``, and its source: the estimate (truth is
    never read: a real flight has none)."""
    arm = np.asarray(params.nominal.handle_vector, dtype=float)  # what the estimate's lumped yaw torque assumed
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


NON_HUMAN_MEDIAN_S = 1.0
"""s: the running median that keeps the slow part (cargo, a steady pull) of the non-human vertical force."""


def non_human_force(log: FlightLog, params: Params, t: NDArray[np.int64]) -> tuple[FloatArray, str]:
    """(N, 3) N world NED at the CoM on stamps ``t``: the vertical force the force DOB saw that the Eq. (8) estimate
    does not give the person, ``e_f,z - f_ho,z`` (Eq. 7-8: cargo adds force without torque), its 1 s running median
    (:data:`NON_HUMAN_MEDIAN_S`; level flight, body z = world z), and its source. This is how the what-if carries a
    cargo (as its weight, not its inertia) without reading truth."""
    from scipy.ndimage import median_filter

    if "onboard_estimate" in log and log["onboard_estimate"].has("dob_fz", "human_fz"):
        s = log["onboard_estimate"]
        d = hold(np.asarray(s.t_ns), (s["dob_fz"] - s["human_fz"])[:, None], t)[:, 0]
        src = "onboard_estimate"
    else:
        tab = estimate(log, params).table
        d = hold(tab["t_ns"].to_numpy(), (tab["dob_fz"] - tab["human_fz"]).to_numpy()[:, None], t)[:, 0]
        src = "replayed estimate"
    width = max(1, round(NON_HUMAN_MEDIAN_S / params.loop.dt))
    out = np.zeros((len(t), 3))
    out[:, 2] = median_filter(d, size=width, mode="nearest")
    return out, f"{src}: e_f,z - f_ho,z, {NON_HUMAN_MEDIAN_S:g} s median"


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
            from palletrone_logs.atomic import atomic_path
            from palletrone_logs.tabular import write_parquet

            with atomic_path(path, inputs=inputs) as tmp:
                if suffix == ".parquet":
                    write_parquet(self.table(), tmp)
                else:
                    self.table().to_csv(tmp, index=False)

    def format(self) -> str:
        r = self.report
        lines = [f"whatif: {r['samples']} steps ({r['duration_s']:.1f} s), human wrench from {r['human_source']}, "
                 f"non-human vertical force mean {r['non_human_force_N']['mean']:.1f} N ({r['non_human_source']})",
                 f"  changes: {', '.join(r['changes'])}"]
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
    """Re-simulate ``log`` with ``base`` and ``changed`` parameters (same wrenches and seed) and compare."""
    if base.loop.rate_hz != changed.loop.rate_hz:
        raise MissingStreamError("whatif compares runs at one control rate; do not change loop.rate_hz")
    ref = next((log[n] for n in ("imu", "onboard_estimate", "wrench_cmd") if n in log), None)
    if ref is None or len(ref) < 2:
        raise MissingStreamError(f"{log.metadata.source_file}: whatif needs a timed stream (imu, onboard_estimate or "
                                 f"wrench_cmd); the log has {list(log)}")
    t0, t1 = int(ref.t_ns[0]), int(ref.t_ns[-1])
    dt_ns = round(1e9 * base.loop.dt)
    t = t0 + np.arange((t1 - t0) // dt_ns + 1, dtype=np.int64) * dt_ns
    h, src = human_wrench(log, base, t)
    ext, ext_src = non_human_force(log, base, t)
    duration = len(t) * base.loop.dt
    runs = [simulate(p, duration, human=h, external=ext, seed=seed) for p in (base, changed)]
    pb, pn = runs[0].signals["position"], runs[1].signals["position"]
    dp = np.linalg.norm(pn - pb, axis=1)
    report: dict[str, Any] = {
        "samples": len(t),
        "duration_s": duration,
        "human_source": src,
        "non_human_source": ext_src,
        "non_human_force_N": {"mean": float(np.mean(ext[:, 2])), "max": float(np.max(np.abs(ext[:, 2])))},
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
