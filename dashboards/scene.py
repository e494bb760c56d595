"""The 3D scene of a review (entity tree: see :mod:`dashboards.entities`): world NED frame, actual and reference paths,
the vehicle body with its handle at ᴮp_h, the four rotors tilted by their servo angles with their thrust arrows, the
human force at the handle, and the cargo box while cargo is on board.

Geometry is drawn from the parameter profile (rotor arm positions, handle position, limits); the body and cargo boxes
are schematic sizes. Rotor i sits at ``r_arm (cos a_i, sin a_i, 0)`` (body FRD) and its thrust direction is
``d_i = -cos(theta_i) e_z + sin(theta_i) t_i`` with ``t_i = (-sin a_i, cos a_i, 0)`` (``replay.params.RotorGeometry``):
the rotation by ``theta_i`` about the arm axis ``u_i = (cos a_i, sin a_i, 0)`` takes ``-e_z`` to ``d_i``, so each rotor
frame is that rotation and its thrust arrow points along its local ``-z``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from replay.blocks.allocation import Allocator

from .data import truth_series
from .entities import SCENE_RATE_HZ, TRUTH_COLOR, Clock, Paths, saturation

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BODY_HALF = (0.35, 0.35, 0.08)  # m, schematic enclosure (body FRD)
CARGO_HALF = (0.15, 0.15, 0.1)  # m, schematic cargo box
PROP_RADIUS = 0.197  # m, a 15.5" propeller
THRUST_SCALE = 0.01  # m of arrow per N of thrust
HUMAN_SCALE = 0.02  # m of arrow per N of human force
MAX_PATH_POINTS = 20_000
ACTUAL_RGB = (52, 120, 219)  # the pose's path
REFERENCE_RGB = (39, 174, 96)  # the reference path


def thin(t_ns: IntArray, rate_hz: float = SCENE_RATE_HZ) -> NDArray[np.intp]:
    """Indices of ``t_ns`` (N,) ns keeping at most ``rate_hz`` samples per second (every k-th sample)."""
    n = len(t_ns)
    if n < 2:
        return np.arange(n)
    dt = float(np.median(np.diff(t_ns))) * 1e-9
    k = max(1, int(np.ceil(1.0 / (rate_hz * dt)))) if dt > 0 else 1
    return np.arange(0, n, k)


def xyzw(q_wxyz: FloatArray) -> FloatArray:
    """Quaternions (N, 4) scalar-first → Rerun's (N, 4) scalar-last, normalised."""
    q = np.asarray(q_wxyz, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return np.ascontiguousarray(q[:, [1, 2, 3, 0]])


def tilt_quaternions(arm_angle_rad: float, theta: FloatArray) -> FloatArray:
    """(N, 4) xyzw: rotation by ``theta`` (N,) rad about the arm axis ``(cos a, sin a, 0)`` (body FRD)."""
    h = 0.5 * np.asarray(theta, dtype=float)
    s = np.sin(h)
    return np.column_stack([np.cos(arm_angle_rad) * s, np.sin(arm_angle_rad) * s, np.zeros_like(s), np.cos(h)])


def log_static_scene(rec: rr.RecordingStream, paths: Paths, params: Any) -> None:
    """World frame, axes, body, arms, handle, rotor discs (all static)."""
    rec.log(paths("world"), rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)  # world NED
    rec.log(paths("world", "axes"), rr.Arrows3D(vectors=np.eye(3) * 0.5, colors=[(231, 76, 60), (39, 174, 96),
                                                                                  (52, 120, 219)],
                                               labels=["N", "E", "D"]), static=True)
    v = paths("world", "vehicle")
    rec.log(f"{v}/body", rr.Boxes3D(half_sizes=[BODY_HALF], colors=[(150, 160, 170)],
                                    fill_mode=rr.components.FillMode.Solid), static=True)
    rot = params.vehicle.rotors
    angles = np.deg2rad(np.asarray(rot.arm_angles_deg, dtype=float))
    arm_pos = rot.r_arm * np.column_stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)])
    rec.log(f"{v}/arms", rr.LineStrips3D([[[0.0, 0.0, 0.0], list(p)] for p in arm_pos], colors=[(80, 80, 80)],
                                          radii=0.01), static=True)
    handle = np.asarray(params.vehicle.handle, dtype=float)
    rec.log(f"{v}/handle", rr.Boxes3D(centers=[handle], half_sizes=[(0.03, 0.12, 0.03)], colors=[(241, 196, 15)],
                                      fill_mode=rr.components.FillMode.Solid, labels=["handle"]), static=True)
    for i in range(len(angles)):
        rec.log(f"{v}/rotor_{i + 1}/disc", rr.Ellipsoids3D(half_sizes=[(PROP_RADIUS, PROP_RADIUS, 0.004)],
                                                            colors=[(90, 90, 110, 120)]), static=True)


def _rotor_commands(data: Any) -> tuple[IntArray, FloatArray, FloatArray, str] | None:
    """The samples the scene shows (:func:`thin`): stamps (M,) ns, thrust (M, 4) N and servo angle (M, 4) rad,
    measured ``actuators`` (only those rows read), else ``wrench_cmd`` through the inverse allocation (the same
    allocation the controller runs); ``None`` without either."""
    log = data.log
    if "actuators" in log and log["actuators"].has("thrust_1", "servo_1") and len(log["actuators"]):
        a = log["actuators"]
        t = np.asarray(a.t_ns)
        k = thin(t)
        rows = np.asarray(a.data)[k]
        thrust = [a.channels.index(f"thrust_{i}") for i in range(1, 5)]
        servo = [a.channels.index(f"servo_{i}") for i in range(1, 5)]
        return t[k], rows[:, thrust], rows[:, servo], "actuators"
    if "wrench_cmd" in log and len(log["wrench_cmd"]):
        w = log["wrench_cmd"]
        res = Allocator.from_geometry(data.params.vehicle.rotors).inverse(w.columns("fx", "fy", "fz", "tx", "ty",
                                                                                     "tz"))
        k = thin(np.asarray(w.t_ns))
        return np.asarray(w.t_ns)[k], res.thrust[k], res.tilt[k], "wrench_cmd (inverse allocation)"
    return None


def cargo_intervals(data: Any) -> list[tuple[int, bool, float]]:
    """(t_ns, loaded, cargo mass kg) at every change of the cargo state: from ``mass_truth`` (more than 0.3 kg above
    the vehicle's mass) when logged, else from the identified mass segments (above the nominal mass)."""
    log, params = data.log, data.params
    out: list[tuple[int, bool, float]] = []
    if "mass_truth" in log and len(log["mass_truth"]):
        m = log["mass_truth"]
        extra = m["mass"] - params.vehicle.mass
        loaded = extra > 0.3
        t = np.asarray(m.t_ns)
        change = np.flatnonzero(np.r_[True, loaded[1:] != loaded[:-1]])
        return [(int(t[i]), bool(loaded[i]), float(extra[i])) for i in change]
    if data.ident is not None and len(data.ident.rls_t_ns):
        t0 = int(data.ident.rls_t_ns[0])
        prev: bool | None = None
        for seg in data.ident.report.get("mass_segments", []):
            mk = seg.get("mass_kg")
            extra = (float(mk) if mk is not None else np.nan) - params.nominal.mass
            now = bool(np.isfinite(extra) and extra > 0.3)
            if now != prev:
                out.append((t0 + round(float(seg["t_start_s"]) * 1e9), now, extra))
                prev = now
    return out


def _label_path(rec: rr.RecordingStream, path: str, points: FloatArray, at: float, label: str,
                color: tuple[int, int, int]) -> None:
    """A path's name at the point a fraction ``at`` of the way along it (static): the actual and the reference paths
    nearly coincide, so their names go at different places along them (on the strips, Rerun puts both at the same
    place, one over the other)."""
    finite = points[np.isfinite(points).all(axis=1)]
    if not len(finite):
        return
    p = finite[min(len(finite) - 1, int(at * len(finite)))]
    rec.log(path, rr.Points3D([p], radii=0.03, colors=[color], labels=[label], show_labels=True), static=True)


def log_scene(rec: rr.RecordingStream, clock: Clock, paths: Paths, data: Any) -> dict[str, int]:
    """The whole 3D scene; returns samples per time-varying entity."""
    log, params = data.log, data.params
    counts: dict[str, int] = {}
    log_static_scene(rec, paths, params)
    v = paths("world", "vehicle")
    if "pose" in log and log["pose"].has("qw") and len(log["pose"]):
        p = log["pose"]
        pos = p.columns("x", "y", "z")
        step = max(1, len(pos) // MAX_PATH_POINTS)
        rec.log(paths("world", "trajectory", "actual"), rr.LineStrips3D([pos[::step]], colors=[ACTUAL_RGB],
                                                                         radii=0.01), static=True)
        _label_path(rec, paths("world", "trajectory", "actual", "label"), pos, 1 / 3, "actual", ACTUAL_RGB)
        k = thin(np.asarray(p.t_ns))
        rec.send_columns(v, indexes=clock.indexes(np.asarray(p.t_ns)[k]),
                         columns=rr.Transform3D.columns(translation=pos[k],
                                                        quaternion=xyzw(p.columns("qw", "qx", "qy", "qz")[k])))
        counts[v] = len(k)
    ref = None
    if "reference" in log and len(log["reference"]):
        ref = log["reference"].columns("x", "y", "z")
    elif data.estimate is not None:
        ref = data.estimate.table[["ref_x", "ref_y", "ref_z"]].to_numpy(dtype=float)
    if ref is not None and len(ref):
        step = max(1, len(ref) // MAX_PATH_POINTS)
        rec.log(paths("world", "trajectory", "reference"),
                rr.LineStrips3D([ref[::step]], colors=[REFERENCE_RGB], radii=0.006), static=True)
        _label_path(rec, paths("world", "trajectory", "reference", "label"), ref, 2 / 3, "reference", REFERENCE_RGB)
    cmd = _rotor_commands(data)
    if cmd is not None:
        t, thrust, servo, _src = cmd  # already thinned
        rot = params.vehicle.rotors
        angles = np.deg2rad(np.asarray(rot.arm_angles_deg, dtype=float))
        sat = saturation(thrust, servo, rot)
        idx = clock.indexes(t)
        for i, a in enumerate(angles):
            path = f"{v}/rotor_{i + 1}"
            trans = np.tile(rot.r_arm * np.array([np.cos(a), np.sin(a), 0.0]), (len(t), 1))
            rec.send_columns(path, indexes=idx, columns=rr.Transform3D.columns(
                translation=trans, quaternion=tilt_quaternions(float(a), servo[:, i])))
            vec = np.zeros((len(t), 3))
            vec[:, 2] = -THRUST_SCALE * np.nan_to_num(thrust[:, i])  # along the rotor's -z: d_i
            bad = sat[:, i] | sat[:, 4 + i]
            col = np.where(bad[:, None], np.array([[231, 76, 60, 255]]), np.array([[243, 156, 18, 255]]))
            rec.send_columns(f"{path}/thrust", indexes=idx,
                             columns=rr.Arrows3D.columns(vectors=vec, colors=col.astype(np.uint8)))
            counts[path] = counts[f"{path}/thrust"] = len(t)
    handle = np.asarray(params.vehicle.handle, dtype=float)
    forces: list[tuple[str, IntArray, FloatArray, tuple[int, int, int]]] = []
    tr = truth_series(data.log)  # the log's own truth: the scene need not wait for the comparison
    if tr is not None:
        forces.append(("truth", tr.t_ns, tr.values[:, :3], TRUTH_COLOR))
    if data.estimate is not None:
        tab = data.estimate.table
        forces.append(("estimate", tab["t_ns"].to_numpy(dtype=np.int64),
                       tab[["human_fx", "human_fy", "human_fz"]].to_numpy(dtype=float), (231, 76, 60)))
    for name, t, f, c in forces:
        k = thin(t)
        path = f"{v}/human_force/{name}"
        rec.log(path, rr.Arrows3D.from_fields(origins=[handle], colors=[c], radii=0.012), static=True)
        rec.send_columns(path, indexes=clock.indexes(t[k]),
                         columns=rr.Arrows3D.columns(vectors=HUMAN_SCALE * np.nan_to_num(f[k])))
        counts[path] = len(k)
    counts.update(_log_cargo(rec, clock, v, data))
    return counts


def _log_cargo(rec: rr.RecordingStream, clock: Clock, v: str, data: Any) -> dict[str, int]:
    changes = cargo_intervals(data)
    if not changes:
        return {}
    m_total = data.params.vehicle.mass
    coms = data.ident.report.get("com_offset_by_segment", []) if data.ident is not None else []
    centers, lengths = [], []
    for j, (_t, loaded, extra) in enumerate(changes):
        if not loaded:
            lengths.append(0)
            continue
        # the cargo's own position from the identified CoM offset: p_c (m_vehicle + m_cargo) = p_cargo m_cargo
        com = coms[min(j, len(coms) - 1)] if coms else None
        xy = (np.zeros(2) if not com or any(c is None for c in com)
              else np.clip(np.asarray(com, dtype=float) * (m_total + extra) / max(extra, 1e-3), -0.3, 0.3))
        centers.append((float(xy[0]), float(xy[1]), -(BODY_HALF[2] + CARGO_HALF[2])))
        lengths.append(1)
    t = np.asarray([c[0] for c in changes], dtype=np.int64)
    path = f"{v}/cargo"
    rec.log(path, rr.Boxes3D.from_fields(colors=[(160, 110, 60)], fill_mode=rr.components.FillMode.Solid,
                                         labels=["cargo"]), static=True)
    if centers:
        cols = rr.Boxes3D.columns(half_sizes=[CARGO_HALF] * len(centers), centers=centers).partition(lengths)
    else:
        cols = rr.Boxes3D.columns(half_sizes=np.zeros((0, 3)), centers=np.zeros((0, 3))).partition(lengths)
    rec.send_columns(path, indexes=clock.indexes(t), columns=cols)
    return {path: len(t)}
