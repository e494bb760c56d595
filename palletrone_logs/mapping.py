"""From topics to canonical streams: topic maps (``--topics FILE``), built-in profiles, field extraction, frames.

A topic map is TOML::

    [streams.imu]
    topic = "/imu/data"
    frame = "FLU"          # body frame of the source: FRD or FLU (FLU implies an ENU world)
    [streams.pose]
    topic = "/vrpn/pose"
    frame = "ENU"          # world frame of the source: NED or ENU (ENU implies an FLU body)
    [streams.actuators]
    topic = "/data_log"
    columns = { thrust_1 = 34, thrust_2 = 35 }   # array messages: channel = index
    fields = { servo_1 = "servo[0]" }            # any message: channel = field path
    time = "log"                                 # "header" (default when the type has one) or "log"

Without a map a profile applies: ``project`` (the topic layout our own writers and simulator use), ``lab`` (the
Palletrone lab logger's ``/data_log`` Float64MultiArray, 64 or 93 columns) or ``generic-ros`` (unambiguous standard
types, REP-103 frames: ENU world, FLU body).
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import frames
from .errors import MappingError
from .model import Provenance, Stream, stream_from_columns
from .rawsource import RawSource, TopicData
from .schema import STREAMS

PROJECT_PREFIX = "/palletrone/"

# the project's own topic layout: stream -> (topic, message type)
PROJECT_TOPICS: dict[str, tuple[str, str]] = {
    "imu": ("/palletrone/imu", "sensor_msgs/msg/Imu"),
    "pose": ("/palletrone/pose", "geometry_msgs/msg/PoseStamped"),
    "velocity": ("/palletrone/velocity", "geometry_msgs/msg/Vector3Stamped"),
    "actuators": ("/palletrone/actuators", "palletrone_msgs/msg/Actuators"),
    "wrench_cmd": ("/palletrone/wrench_cmd", "geometry_msgs/msg/WrenchStamped"),
    "wrench_cmd_raw": ("/palletrone/wrench_cmd_raw", "geometry_msgs/msg/WrenchStamped"),
    "onboard_estimate": ("/palletrone/onboard_estimate", "palletrone_msgs/msg/WrenchEstimate"),
    "reference": ("/palletrone/reference", "palletrone_msgs/msg/Reference"),
    "human_wrench_truth": ("/palletrone/truth/human_wrench", "geometry_msgs/msg/WrenchStamped"),
    "external_wrench_truth": ("/palletrone/truth/external_wrench", "geometry_msgs/msg/WrenchStamped"),
    "mass_truth": ("/palletrone/truth/mass", "palletrone_msgs/msg/Mass"),
    "battery": ("/palletrone/battery", "palletrone_msgs/msg/Battery"),
}
METADATA_TOPIC = "/palletrone/metadata"
"""The log's own key/value attributes (:attr:`~palletrone_logs.model.LogMetadata.attributes`): one
``std_msgs/msg/String`` message holding a JSON object of strings, in any topic layout; not a stream."""
METADATA_TYPE = "std_msgs/msg/String"


def _v(prefix: str, names: tuple[str, ...] = ("x", "y", "z")) -> list[str]:
    return [f"{prefix}{n}" for n in names]


# default field paths per (stream, message type): channel -> field path
_WRENCH = dict(zip(("fx", "fy", "fz", "tx", "ty", "tz"), _v("wrench.force.") + _v("wrench.torque."), strict=True))
_POSE = dict(zip(("x", "y", "z", "qw", "qx", "qy", "qz"),
                 _v("pose.position.") + _v("pose.orientation.", ("w", "x", "y", "z")), strict=True))
_POSE2 = {k: "pose." + v for k, v in _POSE.items()}  # Odometry / PoseWithCovarianceStamped
DEFAULT_FIELDS: dict[str, dict[str, dict[str, str]]] = {
    "imu": {"sensor_msgs/msg/Imu": dict(zip(
        ("accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z"),
        _v("linear_acceleration.") + _v("angular_velocity."), strict=True))},
    "pose": {
        "geometry_msgs/msg/PoseStamped": _POSE,
        "nav_msgs/msg/Odometry": _POSE2,
        "geometry_msgs/msg/PoseWithCovarianceStamped": _POSE2,
        "geometry_msgs/msg/TransformStamped": dict(zip(
            ("x", "y", "z", "qw", "qx", "qy", "qz"),
            _v("transform.translation.") + _v("transform.rotation.", ("w", "x", "y", "z")), strict=True)),
        "foxglove.PoseInFrame": _POSE,
    },
    "velocity": {
        "geometry_msgs/msg/Vector3Stamped": dict(zip(("vx", "vy", "vz"), _v("vector."), strict=True)),
        "geometry_msgs/msg/TwistStamped": dict(zip(("vx", "vy", "vz"), _v("twist.linear."), strict=True)),
        "nav_msgs/msg/Odometry": dict(zip(("vx", "vy", "vz"), _v("twist.twist.linear."), strict=True)),
    },
    "actuators": {"palletrone_msgs/msg/Actuators": {
        **{f"thrust_{i + 1}": f"thrust[{i}]" for i in range(4)},
        **{f"servo_{i + 1}": f"servo[{i}]" for i in range(4)},
        **{f"servo_cmd_{i + 1}": f"servo_cmd[{i}]" for i in range(4)},
        **{f"pwm_{i + 1}": f"pwm[{i}]" for i in range(8)},
    }},
    "wrench_cmd": {"geometry_msgs/msg/WrenchStamped": _WRENCH},
    "wrench_cmd_raw": {"geometry_msgs/msg/WrenchStamped": _WRENCH},
    "human_wrench_truth": {"geometry_msgs/msg/WrenchStamped": _WRENCH},
    "external_wrench_truth": {"geometry_msgs/msg/WrenchStamped": _WRENCH},
    "onboard_estimate": {"palletrone_msgs/msg/WrenchEstimate": {
        **dict(zip(("dob_fx", "dob_fy", "dob_fz", "dob_tx", "dob_ty", "dob_tz"),
                   _v("dob.force.") + _v("dob.torque."), strict=True)),
        **{c: c for c in ("human_fx", "human_fy", "human_fz", "human_tz")},
    }},
    "reference": {"palletrone_msgs/msg/Reference": {c: c for c in ("x", "y", "z", "yaw")}},
    "mass_truth": {"palletrone_msgs/msg/Mass": {"mass": "mass"}, "std_msgs/msg/Float64": {"mass": "data"}},
    "battery": {"palletrone_msgs/msg/Battery": {"voltage": "voltage"},
                "sensor_msgs/msg/BatteryState": {"voltage": "voltage"}},
}
for _s in ("wrench_cmd", "wrench_cmd_raw", "human_wrench_truth", "external_wrench_truth"):
    DEFAULT_FIELDS[_s]["geometry_msgs/msg/Wrench"] = {k: v.removeprefix("wrench.") for k, v in _WRENCH.items()}

# vector groups per stream for frame conversion: (kind, channels)
VECTORS: dict[str, list[tuple[str, tuple[str, ...]]]] = {
    "imu": [("body", ("accel_x", "accel_y", "accel_z")), ("body", ("gyro_x", "gyro_y", "gyro_z"))],
    "pose": [("world", ("x", "y", "z"))],
    "velocity": [("world", ("vx", "vy", "vz"))],
    "wrench_cmd": [("body", ("fx", "fy", "fz")), ("body", ("tx", "ty", "tz"))],
    "wrench_cmd_raw": [("body", ("fx", "fy", "fz")), ("body", ("tx", "ty", "tz"))],
    "human_wrench_truth": [("body", ("fx", "fy", "fz")), ("body", ("tx", "ty", "tz"))],
    "external_wrench_truth": [("body", ("fx", "fy", "fz")), ("body", ("tx", "ty", "tz"))],
    "onboard_estimate": [("body", ("dob_fx", "dob_fy", "dob_fz")), ("body", ("dob_tx", "dob_ty", "dob_tz")),
                         ("body", ("human_fx", "human_fy", "human_fz")), ("bodyz", ("human_tz",))],
    "reference": [("world", ("x", "y", "z")), ("yaw", ("yaw",))],
}

ODOMETRY = "nav_msgs/msg/Odometry"
ODOM_QUAT = tuple(f"pose.pose.orientation.{c}" for c in ("w", "x", "y", "z"))
LAB_TOPIC = "/data_log"
LAB_TYPE = "std_msgs/msg/Float64MultiArray"


@dataclass
class StreamMap:
    """How one canonical stream comes from one topic (or, for tables, from columns)."""

    stream: str
    topic: str
    world: frames.WorldFrame = "NED"
    body: frames.BodyFrame = "FRD"
    columns: dict[str, int] = field(default_factory=dict)
    fields: dict[str, str] = field(default_factory=dict)
    time: str = "auto"  # auto | header | log
    euler: tuple[int, int, int] | None = None  # lab layout: roll, pitch, yaw columns → quaternion
    extra: dict[str, Any] = field(default_factory=dict)  # table options (time_column, time_unit)
    delta_column: int | None = None  # lab layout: time = first log time + cumulative control time step (s)
    drop_nan_groups: bool = False  # project layout: a group written as all-NaN was absent from the stream


@dataclass
class TopicMap:
    """A set of stream maps with the profile name they came from, and notes on what could not be assigned."""

    profile: str
    streams: dict[str, StreamMap]
    notes: list[str] = field(default_factory=list)


TIME_UNITS = ("ns", "us", "ms", "s")  # a table's time_unit (see palletrone_logs.tabular)


def _typed(value: Any) -> str:
    """A TOML value as shown in a message: ``5 (an integer)``, ``true (a boolean)``…"""
    kinds = ((bool, "a boolean"), (int, "an integer"), (float, "a number"), (str, "a string"), (list, "an array"),
             (dict, "a table"))
    kind = next((k for t, k in kinds if isinstance(value, t)), f"a {type(value).__name__}")
    shown = str(value).lower() if isinstance(value, bool) else json.dumps(value, ensure_ascii=False, default=str)
    return f"{shown} ({kind})"


def _frames(value: Any, p: Path, key: str) -> tuple[frames.WorldFrame, frames.BodyFrame]:
    v = value.upper() if isinstance(value, str) else None
    if v in ("NED", "FRD"):
        return "NED", "FRD"
    if v in ("ENU", "FLU"):
        return "ENU", "FLU"
    raise MappingError(p, f"{key} must be one of \"NED\", \"ENU\", \"FRD\", \"FLU\", got {_typed(value)}")


def _is_index(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def load_topic_map(path: str | Path) -> TopicMap:
    """Parse a ``--topics`` TOML file into a :class:`TopicMap` (errors name the file and the key)."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise MappingError(p, "topic map not found") from err
    except (OSError, UnicodeDecodeError) as err:
        raise MappingError(p, f"cannot read topic map ({err})") from err
    except tomllib.TOMLDecodeError as err:
        raise MappingError(p, f"not valid TOML ({err})") from err
    streams = raw.get("streams")
    if not isinstance(streams, dict) or not streams:
        raise MappingError(p, "expected a [streams.NAME] table for at least one stream")
    out: dict[str, StreamMap] = {}
    known_keys = {"topic", "frame", "world_frame", "body_frame", "columns", "fields", "time", "time_column",
                  "time_unit"}
    for name, spec in streams.items():
        where = f"[streams.{name}]"
        if name not in STREAMS:
            raise MappingError(p, f"{where}: unknown stream {name!r}; known: {', '.join(STREAMS)}")
        if not isinstance(spec, dict):
            raise MappingError(p, f"{where} must be a table")
        unknown = set(spec) - known_keys
        if unknown:
            raise MappingError(p, f"{where}: unknown key(s) {sorted(unknown)}; known: {sorted(known_keys)}")
        topic = spec.get("topic", "")
        if not isinstance(topic, str):
            raise MappingError(p, f"{where}: 'topic' must be a string, got {_typed(topic)}")
        if not topic and "time_column" not in spec:
            raise MappingError(p, f"{where}: 'topic' (a string) is required")
        world, body = _frames(spec.get("frame", "NED"), p, f"{where}: frame")
        if "world_frame" in spec:
            world = _frames(spec["world_frame"], p, f"{where}: world_frame")[0]
        if "body_frame" in spec:
            body = _frames(spec["body_frame"], p, f"{where}: body_frame")[1]
        channels = set(STREAMS[name].channels)
        cols = spec.get("columns", {})
        flds = spec.get("fields", {})
        if not isinstance(cols, dict):
            raise MappingError(p, f"{where}: 'columns' must be a table {{channel = column index}}, got {_typed(cols)}")
        for ch, v in cols.items():
            if not _is_index(v):
                raise MappingError(p, f"{where}: columns.{ch} must be a non-negative integer (a column index), got "
                                      f"{_typed(v)}")
        if not isinstance(flds, dict):
            raise MappingError(p, f"{where}: 'fields' must be a table {{channel = \"field.path\"}}, got {_typed(flds)}")
        for ch, v in flds.items():
            if not isinstance(v, str) or not v:
                raise MappingError(p, f"{where}: fields.{ch} must be a field path or column name (a string), got "
                                      f"{_typed(v)}")
        bad = (set(cols) | set(flds)) - channels
        if bad:
            raise MappingError(p, f"{where}: unknown channel(s) {sorted(bad)} for stream {name!r}; "
                                  f"known: {list(STREAMS[name].channels)}")
        time = spec.get("time", "auto")
        if not isinstance(time, str) or time not in ("auto", "header", "log"):
            raise MappingError(p, f"{where}: 'time' must be \"header\" or \"log\", got {_typed(time)}")
        tcol = spec.get("time_column", "t_ns")
        if not isinstance(tcol, str) or not tcol:
            raise MappingError(p, f"{where}: 'time_column' must be a column name (a string), got {_typed(tcol)}")
        unit = spec.get("time_unit", "ns")
        if not isinstance(unit, str) or unit not in TIME_UNITS:
            raise MappingError(p, f"{where}: 'time_unit' must be one of {', '.join(map(json.dumps, TIME_UNITS))}, got "
                                  f"{_typed(unit)}")
        extra = {k: spec[k] for k in ("time_column", "time_unit") if k in spec}
        out[name] = StreamMap(name, topic, world, body, dict(cols), dict(flds), time, extra=extra)
    return TopicMap(f"custom:{p.name}", out)


def lab_map(ncols: int) -> TopicMap:
    """The lab logger's ``/data_log`` layout (../shared/data/lab_bags/README.md), frames already NED/FRD."""
    def m(stream: str, cols: dict[str, int], euler: tuple[int, int, int] | None = None) -> StreamMap:
        # the logger's messages arrive in bursts (log-time steps of ~0.02 ms, then ~45 ms): its own control time
        # step, column 47, gives the sample times
        return StreamMap(stream, LAB_TOPIC, columns=cols, euler=euler, time="log", delta_column=47)

    act = {**{f"thrust_{i + 1}": 34 + i for i in range(4)}, **{f"servo_{i + 1}": 12 + i for i in range(4)},
           **{f"servo_cmd_{i + 1}": 16 + i for i in range(4)}, **{f"pwm_{i + 1}": 20 + i for i in range(8)}}
    s = {
        "pose": m("pose", {"x": 6, "y": 7, "z": 8}, euler=(0, 1, 2)),
        "velocity": m("velocity", {"vx": 49, "vy": 50, "vz": 51}),
        "actuators": m("actuators", act),
        # desired force/torque: what the controller sent to allocation (the lab logs it after DOB compensation)
        "wrench_cmd": m("wrench_cmd", {"fx": 31, "fy": 32, "fz": 33, "tx": 28, "ty": 29, "tz": 30}),
        "battery": m("battery", {"voltage": 48}),
    }
    notes = ["lab layout: no accelerometer is logged, so 'imu' has gyro only" if ncols >= 93 else
             "lab layout (64 columns): no IMU, no on-board estimates"]
    if ncols >= 93:
        s["imu"] = m("imu", {"gyro_x": 64, "gyro_y": 65, "gyro_z": 66})
        s["reference"] = m("reference", {"x": 77, "y": 78, "z": 79, "yaw": 5})
        s["onboard_estimate"] = m("onboard_estimate", {
            "dob_fx": 87, "dob_fy": 88, "dob_fz": 89, "dob_tx": 90, "dob_ty": 91, "dob_tz": 92,
            "human_fx": 70, "human_fy": 71, "human_fz": 72, "human_tz": 75})
    else:
        s["reference"] = m("reference", {"x": 9, "y": 10, "z": 11, "yaw": 5})
    return TopicMap(f"lab-{ncols}", s, notes)


def project_map(src: RawSource) -> TopicMap:
    s = {name: StreamMap(name, topic, drop_nan_groups=True)
         for name, (topic, _t) in PROJECT_TOPICS.items() if topic in src.topics}
    return TopicMap("project", s)


def generic_map(src: RawSource) -> TopicMap:
    """Assign unambiguous standard types (REP-103: ENU world, FLU body) and say what could not be assigned."""
    by_type: dict[str, list[str]] = {}
    for t, info in src.topics.items():
        by_type.setdefault(info.msgtype, []).append(t)
    s: dict[str, StreamMap] = {}
    notes: list[str] = []
    for stream in ("imu", "pose", "velocity"):
        cands = [(t, mt) for mt in DEFAULT_FIELDS[stream] for t in by_type.get(mt, [])]
        if stream == "velocity" and "pose" in s and s["pose"].topic in [c[0] for c in cands]:
            cands = [c for c in cands if c[0] == s["pose"].topic]  # odometry gives both
        if len(cands) == 1:
            s[stream] = StreamMap(stream, cands[0][0], "ENU", "FLU")
        elif len(cands) > 1:
            notes.append(f"{stream}: ambiguous, several candidate topics {sorted(c[0] for c in cands)} "
                         f"(choose one with --topics)")
    missing = [n for n in STREAMS if n not in s]
    if missing:
        notes.append(f"no source assigned for: {', '.join(missing)} (map them with --topics)")
    return TopicMap("generic-ros", s, notes)


def auto_map(src: RawSource) -> TopicMap:
    """Pick the built-in profile that fits the file's topics."""
    if any(t.startswith(PROJECT_PREFIX) and t != METADATA_TOPIC for t in src.topics):
        return project_map(src)
    info = src.topics.get(LAB_TOPIC)
    if info is not None and info.msgtype == LAB_TYPE:
        if info.count == 0:
            return TopicMap("lab", {}, ["lab layout: /data_log has no messages"])
        leaves = src.field_leaves(LAB_TOPIC)
        ncols = leaves["data"].count if "data" in leaves else 0
        if ncols in (64, 93):
            return lab_map(ncols)
    return generic_map(src)


# ---------------------------------------------------------------------------------------------------------------------
# extraction


def required_paths(sm: StreamMap, msgtype: str, leaves: dict[str, Any], json_keys: Any, path: Path) -> dict[str, str]:
    """channel → field path for ``sm`` on a topic of ``msgtype`` (``columns`` read ``data[i]``)."""
    out: dict[str, str] = {}
    if sm.columns:
        for ch, i in sm.columns.items():
            out[ch] = f"data[{i}]"
    if sm.fields:
        out.update(sm.fields)
    if out and leaves:
        for ch, p in out.items():
            if _leaf_ok(leaves, p):
                continue
            base = p[:-1].rsplit("[", 1)[0] if p.endswith("]") else p
            if ch in sm.columns and base in leaves:
                raise MappingError(path, f"stream {sm.stream!r}: column {sm.columns[ch]} is out of range; topic "
                                         f"{sm.topic} has {leaves[base].count} columns")
            raise MappingError(path, f"stream {sm.stream!r}: topic {sm.topic} ({msgtype}) has no numeric field {p!r}")
    if not out:
        defaults = DEFAULT_FIELDS.get(sm.stream, {}).get(msgtype)
        if defaults is None and json_keys is not None:
            # a JSON channel: try the ROS field names of any type we know for this stream
            for cand in DEFAULT_FIELDS.get(sm.stream, {}).values():
                if all(_has_json(json_keys, p) for p in cand.values()):
                    defaults = cand
                    break
                if all(_has_json(json_keys, p) for g in _groups_first(sm.stream, cand) for p in g):
                    defaults = {k: v for k, v in cand.items() if _has_json(json_keys, v)}
                    break
        if defaults is None:
            raise MappingError(path, f"stream {sm.stream!r}: topic {sm.topic} has type {msgtype or '?'}, which has "
                                     f"no standard mapping; give 'fields' or 'columns' in --topics")
        out = dict(defaults)
        if leaves:
            out = {k: v for k, v in out.items() if _leaf_ok(leaves, v)}
    return out


def _groups_first(stream: str, cand: dict[str, str]) -> list[list[str]]:
    spec = STREAMS[stream]
    return [[cand[c] for c in spec.groups[i]] for i in spec.required if all(c in cand for c in spec.groups[i])]


def _has_json(obj: Any, path: str) -> bool:
    from .rawsource import _json_get

    try:
        _json_get(obj, path)
    except (KeyError, IndexError, TypeError, ValueError):  # ValueError: a malformed index such as "data[x]"
        return False
    return True


def _leaf_ok(leaves: dict[str, Any], path: str) -> bool:
    if path in leaves:
        return True
    if path.endswith("]"):
        base, _, idx = path[:-1].rpartition("[")
        leaf = leaves.get(base)
        return leaf is not None and leaf.is_array and idx.isdigit() and int(idx) < leaf.count
    return False


def split_paths(paths: dict[str, str]) -> list[str]:
    """The field paths to decode: ``name[i]`` of a numeric array decodes the whole array ``name``."""
    out: list[str] = []
    for p in paths.values():
        base = p
        if p.endswith("]") and "." not in p.rsplit("[", 1)[1]:
            base = p.rsplit("[", 1)[0]
        if base not in out:
            out.append(base)
    return out


def column(data: TopicData, path: str, leaves: dict[str, Any]) -> NDArray[np.float64]:
    """The (N,) float64 column for ``path`` from decoded topic data (array element or scalar)."""
    if path in data.fields and (data.fields[path].ndim == 1):
        return data.fields[path].astype(np.float64)
    base, idx = path[:-1].rsplit("[", 1)
    arr = data.fields[base]
    i = int(idx)
    if arr.ndim != 2 or arr.shape[1] <= i:
        n = arr.shape[0]
        return np.full(n, np.nan)
    return arr[:, i].astype(np.float64)


def header_time(data: TopicData) -> NDArray[np.int64] | None:
    """Header stamps in ns, when decoded and not all zero."""
    for sec, nsec in (("header.stamp.sec", "header.stamp.nanosec"), ("timestamp.sec", "timestamp.nsec"),
                      ("header.stamp.sec", "header.stamp.nsec")):
        if sec in data.fields and nsec in data.fields:
            s = data.fields[sec]
            n = data.fields[nsec]
            if np.issubdtype(s.dtype, np.floating) and not np.all(np.isfinite(s) & np.isfinite(n)):
                return None
            t = s.astype(np.int64) * 1_000_000_000 + n.astype(np.int64)
            if t.size and np.all(t == 0):
                return None
            return t
    return None


def decode_list(sm: StreamMap, msgtype: str, paths: dict[str, str]) -> list[str]:
    """Every field path to decode for ``sm`` (channels, header stamps, odometry attitude)."""
    out = split_paths(paths)
    if sm.stream == "velocity" and msgtype == ODOMETRY and not (sm.fields or sm.columns):
        out += [p for p in ODOM_QUAT if p not in out]
    return out


def build_stream(sm: StreamMap, msgtype: str, data: TopicData, paths: dict[str, str],
                 leaves: dict[str, Any]) -> Stream:
    """Turn decoded topic columns into a canonical stream: pick time, extract channels, convert frames."""
    hdr = header_time(data)
    if sm.time == "header" and hdr is None:
        raise MappingError(None, f"stream {sm.stream!r}: topic {sm.topic} has no header stamps (use time = 'log')")
    use_header = hdr is not None and sm.time != "log"
    t = hdr if use_header and hdr is not None else data.log_time_ns
    time_source = "header" if use_header else "log"
    if sm.delta_column is not None and len(t):
        dt = column(data, f"data[{sm.delta_column}]", leaves)
        if bool(np.all(np.isfinite(dt[1:]) & (dt[1:] >= 0) & (dt[1:] < 10.0))):
            t = t[0] + np.concatenate([[0], np.round(np.cumsum(dt[1:]) * 1e9).astype(np.int64)])
            time_source = "column"
    cols = {ch: column(data, p, leaves) for ch, p in paths.items()}
    if sm.stream == "velocity" and msgtype == ODOMETRY and not (sm.fields or sm.columns):
        # Odometry's twist is in the child (body) frame: rotate it into the source's world frame first
        q = np.stack([data.fields[p] for p in ODOM_QUAT], axis=1).astype(np.float64)
        v = frames.rotate(q, np.stack([cols["vx"], cols["vy"], cols["vz"]], axis=1))
        cols = {"vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2]}
    if sm.euler is not None:
        r, p_, y = (column(data, f"data[{i}]", leaves) for i in sm.euler)
        q = frames.euler_zyx_to_quat(r, p_, y)
        for i, c in enumerate(("qw", "qx", "qy", "qz")):
            cols[c] = q[:, i]
    cols = convert_frames(sm.stream, cols, sm.world, sm.body)
    if sm.drop_nan_groups and len(t):
        for group in STREAMS[sm.stream].groups:
            if all(c in cols and bool(np.all(np.isnan(cols[c]))) for c in group):
                for c in group:
                    del cols[c]
    prov = Provenance(sm.topic, msgtype, time_source, f"{sm.world}/{sm.body}")  # type: ignore[arg-type]
    return stream_from_columns(sm.stream, t, cols, prov)


def convert_frames(stream: str, cols: dict[str, NDArray[np.float64]], world: frames.WorldFrame,
                   body: frames.BodyFrame) -> dict[str, NDArray[np.float64]]:
    """Convert named columns of ``stream`` from (world, body) source frames to NED/FRD (new arrays)."""
    out = dict(cols)
    if world == "NED" and body == "FRD":
        return out
    for kind, chans in VECTORS.get(stream, []):
        if not all(c in out for c in chans):
            continue
        if kind in ("body", "world"):
            v = np.stack([out[c] for c in chans], axis=1)
            v = frames.body_vec(v, body) if kind == "body" else frames.world_vec(v, world)
            for i, c in enumerate(chans):
                out[c] = v[:, i]
        elif kind == "bodyz" and body == "FLU":
            out[chans[0]] = -out[chans[0]]
        elif kind == "yaw" and world == "ENU":
            out[chans[0]] = np.pi / 2 - out[chans[0]]
    if all(c in out for c in ("qw", "qx", "qy", "qz")):
        q = np.stack([out[c] for c in ("qw", "qx", "qy", "qz")], axis=1)
        q = frames.attitude(q, world, body)
        for i, c in enumerate(("qw", "qx", "qy", "qz")):
            out[c] = q[:, i]
    return out
