"""PX4 ULog in: read through ``pyulog`` (PX4's own parser; no hand-written one here), mapped to canonical streams.

``pyulog.ULog`` gives one numpy array per field of every logged topic instance (appended data sections and a
truncated last message are its business, and it handles both; a file that ends inside a message gets a note here,
from a walk of the message headers after the last data message pyulog kept). This module picks topics and fields
by a profile, joins a stream's topics onto one time base, and keeps the log's parameters, info messages and dropouts
in the metadata. Topics are named ``name`` (instance 0) or ``name/N`` (instance ``N``): a ``--topics`` map may name
either.

Profiles (chosen automatically; ``px4-palletrone`` when any of the lab's own topics :data:`LAB_TOPICS` is logged):

=====================  ===========================================================  ===============================
stream / group         topic (fields; the first candidate present wins)            old names also read
=====================  ===========================================================  ===============================
``imu`` accel, gyro    ``sensor_combined`` (``accelerometer_m_s2[i]``, ``gyro_rad``)  ``gyro_rad_s`` (PX4 < 1.7)
``pose`` x y z         ``vehicle_local_position`` (``x y z``), else                 ``control_state`` (``x_pos``…,
                       ``vehicle_odometry`` (``position[i]`` / ``x y z``)             2017)
``pose`` quaternion    ``vehicle_attitude`` (``q[i]``), else ``vehicle_odometry``    ``control_state`` (``q[i]``)
``velocity``           ``vehicle_local_position`` (``vx vy vz``), else odometry      odometry ``vx``…; body-frame
                       (``velocity[i]``; ``velocity_frame`` 3 = body FRD: rotated    velocities rotated by its ``q``
                       into NED by the odometry's own attitude)
``actuators`` pwm      ``actuator_outputs`` (``output[0..7]``)                      —
``battery``            ``battery_status`` (``voltage_v``)                           ``voltage_filtered_v``
px4-palletrone only:
``actuators`` thrust   ``thrust_command`` (``thrust_command[0..3]``, N)
``actuators`` servo    ``servo_angle`` (``servo_angle[0..3]``, rad); cmd: ``servo_command``
``wrench_cmd``         ``wrench_command`` (``fx_d fy_d fz_d`` N, ``tr_d tp_d ty_d`` N·m, body FRD)
``onboard_estimate``   ``torque_dhat`` (``xyz[0..2]`` → ``dob_tx..tz``)
every other channel    ``palletrone_<stream>`` (fields named as the channels; what our writer adds,
                       :mod:`palletrone_logs.ulog_writer`)
=====================  ===========================================================  ===============================

PX4 is NED world / FRD body, the canonical frames: nothing is converted but an odometry velocity given in the body.

*Instances.* Each topic is read at instance 0; other instances (a second ``actuator_outputs``, two
``battery_status``) are never merged into it: a note lists them and a topic map picks one
(``topic = "battery_status/1"``; without ``fields`` the profile's fields for that topic apply).

*Time.* ``t_ns`` = the topic's ``timestamp`` (µs since boot) × 1000, plus the sub-µs remainder our writer stores in a
``palletrone_ns`` field when the source had one. The wall-clock start (attribute ``ulog.start_utc``) comes from GPS
(``vehicle_gps_position`` / ``sensor_gps``: the median of ``time_utc_usec - timestamp``) when a fix is logged; the
info message ``time_ref_utc`` is PX4's local-time offset from UTC in seconds (``SDLOG_UTC_OFFSET``), kept and
shown beside it. Stream times stay on the boot clock, the one the parameter changes and dropouts are stamped on.

*Joining* (one stream from several topics: attitude and position, or thrust, servo and PWM topics): when every topic
has the same stamps the columns are joined as they are. Otherwise the topic with the most samples gives the time base
(ties: the first in the table above) and the others are resampled onto it by the stream's own method
(:attr:`~palletrone_logs.schema.StreamSpec.resample`: linear, zero-order hold for commands, the quaternion by
normalised linear interpolation on the short arc); time-base samples outside another topic's span are dropped, so a
joined stream covers only the time all its topics do. Samples out of time order are dropped from the topics being
resampled (never from the time base).

*Metadata* (:attr:`~palletrone_logs.model.LogMetadata.attributes`, JSON strings, so they survive a conversion to
MCAP or a bag; :func:`ulog_metadata` decodes them): ``ulog.info`` (every scalar info message: ``sys_name``,
``ver_hw``, ``ver_sw``, ``time_ref_utc``…), ``ulog.parameters`` (initial values), ``ulog.parameter_changes``
(``[t_ns, name, value]`` during the flight), ``ulog.dropouts`` (``[t_ns, seconds]``: the logger lost data; the
quality report warns), ``ulog.start_utc``. The attributes a ULog written by us carries (a simulated flight's draw)
come back from its ``palletrone_attributes`` info message.
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import frames
from .errors import CorruptLogError, MappingError
from .mapping import StreamMap, TopicMap, convert_frames
from .model import FlightLog, LogMetadata, Provenance, Stream, stream_from_columns
from .schema import STREAMS
from .ulog_meta import UlogMetadata, ulog_metadata
from .ulog_profiles import (
    _Q,
    _V,
    ATTRIBUTES_INFO,
    CLOCK_TOPIC,
    GPS_TOPICS,
    GROUPS,
    LAB_TOPICS,
    NS_FIELD,
    OWN_PREFIX,
    ULOG_MAGIC,
    Candidate,
    _lab_candidate,
    profile_topics,
)

__all__ = [  # the profiles and the metadata are importable from here as before
    "ATTRIBUTES_INFO", "CLOCK_TOPIC", "GPS_TOPICS", "GROUPS", "LAB_TOPICS", "NS_FIELD", "OWN_PREFIX", "ULOG_MAGIC",
    "Candidate", "UTopic", "UlogFile", "UlogMetadata", "choose_profile", "load_ulog", "parse", "profile_topics",
    "ulog_metadata",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


# ---------------------------------------------------------------------------------------------------------------------
# reading the file


@dataclass
class UTopic:
    """One topic instance of the file: ``t_ns`` (N,) int64 ns on the boot clock, ``fields`` name → (N,) array."""

    name: str
    instance: int
    t_ns: IntArray
    fields: dict[str, NDArray[Any]]

    @property
    def label(self) -> str:
        return self.name if self.instance == 0 else f"{self.name}/{self.instance}"


@dataclass
class UlogFile:
    """What we keep of a parsed ULog: topics by ``(name, instance)`` and the metadata attributes."""

    path: Path
    topics: dict[tuple[str, int], UTopic]
    attributes: list[tuple[str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def get(self, label: str) -> UTopic | None:
        name, _, inst = label.partition("/")
        if inst and not inst.isdigit():
            return None
        return self.topics.get((name, int(inst) if inst else 0))

    def instances(self, name: str) -> list[int]:
        return sorted(i for (n, i) in self.topics if n == name)


def _json(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=True)


def _scalar(v: Any) -> str | int | float | None:
    if isinstance(v, bool | np.bool_):
        return int(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        return float(v)
    if isinstance(v, str):
        return v
    return None


def parse(path: Path, names: Iterable[str] | None = None) -> UlogFile:
    """Parse ``path`` with ``pyulog`` (only the topics ``names``, all when ``None``) into a :class:`UlogFile`.

    pyulog's own console remarks (a corrupt byte skipped, an unknown flag) are swallowed: a file it cannot read at
    all is a :class:`CorruptLogError` naming ``path``; one it read past a corrupt stretch carries a note."""
    from pyulog import ULog

    wanted = None if names is None else sorted({*names, *GPS_TOPICS})
    chatter = io.StringIO()
    try:
        with contextlib.redirect_stdout(chatter):
            u = ULog(str(path), wanted, True)
    except MemoryError:
        raise
    except RecursionError as err:
        raise CorruptLogError(path, "not a readable ULog (its message formats nest without end)") from err
    except Exception as err:  # pyulog raises ULogException and, on some corrupt definitions, plain built-ins
        raise CorruptLogError(path, f"not a readable ULog ({type(err).__name__}: {err})") from err
    topics: dict[tuple[str, int], UTopic] = {}
    for d in u.data_list:
        data = d.data
        if "timestamp" not in data:
            continue
        t = data["timestamp"].astype(np.int64) * 1000
        if NS_FIELD in data:
            t = t + data[NS_FIELD].astype(np.int64)
        topics[(d.name, int(d.multi_id))] = UTopic(d.name, int(d.multi_id), t, data)
    notes: list[str] = []
    cut = _cut_tail(path, u)
    if cut:
        notes.append(f"the file ends inside a message ({cut}); the samples before it are read")
    if u.file_corruption:
        notes.append("pyulog skipped corrupt bytes while reading (the samples it kept are whole messages)")
    attrs: list[tuple[str, str]] = []
    multi = u.msg_info_multiple_dict
    if ATTRIBUTES_INFO in multi:
        try:
            text = "".join(str(v) for part in multi[ATTRIBUTES_INFO] for v in part)
            own = json.loads(text)
            if isinstance(own, list) and all(isinstance(kv, list) and len(kv) == 2 and
                                             all(isinstance(x, str) for x in kv) for kv in own):
                attrs.extend((k, v) for k, v in own)
            else:
                raise ValueError("not a list of [key, value] strings")
        except (ValueError, TypeError) as err:
            notes.append(f"info message {ATTRIBUTES_INFO}: cannot read its attributes ({err})")
    info = {k: s for k, v in u.msg_info_dict.items() if (s := _scalar(v)) is not None}
    if info:
        attrs.append(("ulog.info", _json(info)))
    params = {k: s for k, v in u.initial_parameters.items() if (s := _scalar(v)) is not None}
    if params:
        attrs.append(("ulog.parameters", _json(params)))
    changes = [[int(ts) * 1000, str(k), _scalar(v)] for ts, k, v in u.changed_parameters]
    if changes:
        attrs.append(("ulog.parameter_changes", _json(changes)))
    drops = [[int(d.timestamp) * 1000, int(d.duration) * 1e-3] for d in u.dropouts]
    if drops:
        attrs.append(("ulog.dropouts", _json(drops)))
    start = _start_utc(topics)
    if start is not None and not any(k == "ulog.start_utc" for k, _v in attrs):
        attrs.append(("ulog.start_utc", start))
    return UlogFile(path, topics, attrs, notes)


TAIL_BYTES = 1 << 20


def _cut_tail(path: Path, u: Any) -> str:
    """Whether the file ends inside a message, which pyulog drops without a word: from the last data message it
    kept (found in the file's last MiB by its bytes) the message headers are walked to the end. ``""`` when the file
    ends on a message boundary, or when that cannot be told (the last message kept lies further back)."""
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            f.seek(max(0, size - TAIL_BYTES))
            tail = f.read()
        start = -1
        for d in u.data_list:
            col = next(iter(d.data.values()))
            rows = col.base if isinstance(col.base, np.ndarray) and col.base.dtype.names else None
            if rows is None or not len(rows):
                continue
            at = tail.rfind(b"D" + int(d.msg_id).to_bytes(2, "little") + rows[-1].tobytes())
            if at >= 2:
                start = max(start, at - 2)
        if start < 0:
            return ""
        p = start
        while p + 3 <= len(tail):
            n = int.from_bytes(tail[p:p + 2], "little")
            if p + 3 + n > len(tail):
                return f"its last {len(tail) - p} bytes are a message of {3 + n} bytes cut short"
            p += 3 + n
        return f"{len(tail) - p} bytes of a message header at the end" if p < len(tail) else ""
    except (OSError, AttributeError, TypeError, ValueError, StopIteration):
        return ""


def _start_utc(topics: dict[tuple[str, int], UTopic]) -> str | None:
    """The wall-clock time of the first sample (ISO 8601, UTC) from a GPS topic's ``time_utc_usec``, if any."""
    for name in GPS_TOPICS:
        tp = topics.get((name, 0))
        if tp is None or "time_utc_usec" not in tp.fields:
            continue
        utc = tp.fields["time_utc_usec"].astype(np.int64)
        ok = utc > 0
        if not ok.any():
            continue
        offset_ns = int(np.median(utc[ok] * 1000 - tp.t_ns[ok]))
        first = min(int(x.t_ns[0]) for x in topics.values() if len(x.t_ns))
        t = (first + offset_ns) / 1e9
        if not 0 < t < 4e9:
            continue
        return datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
    return None


# ---------------------------------------------------------------------------------------------------------------------
# mapping


@dataclass
class _Piece:
    """The channels of one stream that one topic gives, with their times."""

    label: str
    t: IntArray
    cols: dict[str, FloatArray]


def _field(tp: UTopic, names: tuple[str, ...]) -> str | None:
    return next((n for n in names if n in tp.fields), None)


def _odometry_velocity(tp: UTopic, cols: dict[str, FloatArray], notes: list[str]) -> dict[str, FloatArray]:
    """Odometry velocities given in the body (``velocity_frame`` 3, old and new PX4) rotated into the world."""
    vf = tp.fields.get("velocity_frame")
    qn = [_field(tp, (f"q[{i}]",)) for i in range(4)]
    if vf is None or not bool(np.any(vf == 3)):
        return cols
    if any(n is None for n in qn):
        notes.append(f"velocity: {tp.label} gives a body-frame velocity without an attitude; not used")
        return {}
    q = np.stack([tp.fields[n].astype(np.float64) for n in qn if n is not None], axis=1)
    v = np.stack([cols[c] for c in _V], axis=1)
    body = vf == 3
    v[body] = frames.rotate(q[body], v[body])
    return {c: v[:, i] for i, c in enumerate(_V)}


def _join(stream: str, pieces: list[_Piece]) -> tuple[IntArray, dict[str, FloatArray], str]:
    """One time base and the columns of every piece on it (module docstring: *Joining*)."""
    if len(pieces) == 1 or all(np.array_equal(p.t, pieces[0].t) for p in pieces[1:]):
        cols: dict[str, FloatArray] = {}
        for p in pieces:
            cols.update(p.cols)
        return pieces[0].t, cols, pieces[0].label
    base = max(pieces, key=lambda p: len(p.t))  # max keeps the first of equals
    t = base.t
    keep = np.ones(len(t), dtype=bool)
    for p in pieces:
        if p is not base and len(p.t):
            keep &= (t >= p.t.min()) & (t <= p.t.max())
        elif p is not base:
            keep[:] = False
    t = t[keep]
    cols = {c: v[keep] for c, v in base.cols.items()}
    method = STREAMS[stream].resample
    for p in pieces:
        if p is base:
            continue
        pt, order = p.t, np.arange(len(p.t))
        if len(pt) > 1 and not bool(np.all(np.diff(pt) > 0)):
            ok = np.ones(len(pt), dtype=bool)
            ok[1:] = pt[1:] > np.maximum.accumulate(pt)[:-1]
            pt, order = pt[ok], order[ok]
        if method == "hold":
            idx = np.clip(np.searchsorted(pt, t, side="right") - 1, 0, len(pt) - 1)
            for c, v in p.cols.items():
                cols[c] = v[order][idx]
            continue
        tf = (pt - t[0]).astype(np.float64) if len(t) else pt.astype(np.float64)
        gf = (t - t[0]).astype(np.float64) if len(t) else t.astype(np.float64)
        quat = all(c in p.cols for c in _Q)
        if quat:
            q = np.stack([p.cols[c][order] for c in _Q], axis=1)
            flip = np.cumsum(np.r_[0, (np.einsum("ij,ij->i", q[1:], q[:-1]) < 0).astype(int)]) % 2 == 1
            q[flip] *= -1.0
            qi = np.stack([np.interp(gf, tf, q[:, j]) for j in range(4)], axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                qi /= np.linalg.norm(qi, axis=1, keepdims=True)
            for j, c in enumerate(_Q):
                cols[c] = qi[:, j]
        for c, v in p.cols.items():
            if not (quat and c in _Q):
                cols[c] = np.interp(gf, tf, v[order])
    return t, cols, base.label


def _profile_stream(uf: UlogFile, stream: str, profile: str, notes: list[str]) -> Stream | None:
    pieces: dict[str, _Piece] = {}
    used: list[str] = []
    for cands in GROUPS[stream]:
        for c in cands:
            if _lab_candidate(c) and profile != "px4-palletrone":
                continue
            tp = uf.get(c.topic)
            if tp is None or len(tp.t_ns) == 0:
                continue
            names = {ch: _field(tp, alias) for ch, alias in c.fields.items()}
            if any(n is None for n in names.values()):
                continue
            cols = {ch: tp.fields[n].astype(np.float64) for ch, n in names.items() if n is not None}
            if stream == "velocity" and c.topic == "vehicle_odometry":
                cols = _odometry_velocity(tp, cols, notes)
                if not cols:
                    continue
            piece = pieces.setdefault(tp.label, _Piece(tp.label, tp.t_ns, {}))
            piece.cols.update(cols)
            if tp.label not in used:
                used.append(tp.label)
            break
    if not pieces:
        return None
    spec = STREAMS[stream]
    have = {c for p in pieces.values() for c in p.cols}
    if any(not all(ch in have for ch in spec.groups[i]) for i in spec.required):
        notes.append(f"{stream}: {', '.join(used)} lack(s) its required channels; not read")
        return None
    t, cols, base = _join(stream, list(pieces.values()))
    exact = all(np.array_equal(p.t, pieces[base].t) for p in pieces.values())
    if not exact:
        others = [lb for lb in used if lb != base]
        notes.append(f"{stream}: {', '.join(others)} resampled onto {base}'s time base"
                     + ("" if len(t) == len(pieces[base].t) else
                        f" ({len(pieces[base].t) - len(t)} samples outside their span dropped)"))
    topic = "+".join(used)
    return stream_from_columns(stream, t, cols, Provenance(topic, "ulog", "log", "NED/FRD"))


def choose_profile(uf: UlogFile) -> str:
    """``px4-palletrone`` when the lab's topics (or ours) are logged, else ``px4``."""
    lab = any(n in LAB_TOPICS or (n.startswith(OWN_PREFIX) and n != CLOCK_TOPIC) for (n, _i) in uf.topics)
    return "px4-palletrone" if lab else "px4"


def _instance_notes(uf: UlogFile, read: Iterable[str]) -> list[str]:
    out = []
    for name in dict.fromkeys(read):
        inst = uf.instances(name)
        if len(inst) > 1:
            out.append(f"{name}: instances {', '.join(map(str, inst))} logged; instance 0 read, the others kept "
                       f"apart, not merged (pick one with --topics: topic = \"{name}/{inst[1]}\")")
    return out


def _custom_stream(uf: UlogFile, sm: StreamMap) -> Stream:
    tp = uf.get(sm.topic)
    if tp is None:
        have = sorted({t.label for t in uf.topics.values()})
        raise MappingError(uf.path, f"stream {sm.stream!r}: topic {sm.topic!r} is not in the log; it has "
                                    f"{', '.join(have[:20]) or 'no topics'}{' …' if len(have) > 20 else ''}")
    if sm.columns:
        raise MappingError(uf.path, f"stream {sm.stream!r}: a ULog topic has named fields; give 'fields' "
                                    f"(e.g. {{ {next(iter(sm.columns))} = \"output[0]\" }}), not 'columns'")
    fields = dict(sm.fields)
    if not fields:  # the profile's fields for this topic name
        for cands in GROUPS[sm.stream]:
            for c in cands:
                if c.topic == tp.name:
                    found = {ch: _field(tp, alias) for ch, alias in c.fields.items()}
                    if all(found.values()):
                        fields.update({ch: n for ch, n in found.items() if n is not None})
                    break
    if not fields:
        raise MappingError(uf.path, f"stream {sm.stream!r}: topic {sm.topic} has no standard mapping; give "
                                    f"'fields' in --topics (its fields: {', '.join(list(tp.fields)[:16])})")
    missing = [f for f in fields.values() if f not in tp.fields]
    if missing:
        raise MappingError(uf.path, f"stream {sm.stream!r}: topic {sm.topic} has no field {missing[0]!r}")
    cols = {ch: tp.fields[f].astype(np.float64) for ch, f in fields.items()}
    cols = convert_frames(sm.stream, cols, sm.world, sm.body)
    try:
        return stream_from_columns(sm.stream, tp.t_ns, cols,
                                   Provenance(tp.label, "ulog", "log", f"{sm.world}/{sm.body}"))
    except Exception as err:
        raise MappingError(uf.path, f"stream {sm.stream!r}: {err}") from err


def load_ulog(path: Path, topic_map: TopicMap | None = None) -> FlightLog:
    """Read a ULog file into a :class:`FlightLog` (module docstring); ``topic_map`` replaces the profiles."""
    if topic_map is not None:
        names = {sm.topic.partition("/")[0] for sm in topic_map.streams.values()}
        uf = parse(path, names)
        streams = [_custom_stream(uf, sm) for sm in topic_map.streams.values()]
        return FlightLog(streams, LogMetadata(str(path), "ulog", topic_map.profile, tuple(uf.notes),
                                              tuple(uf.attributes)))
    uf = parse(path)
    profile = choose_profile(uf)
    notes = list(uf.notes)
    streams = []
    for name in STREAMS:
        s = _profile_stream(uf, name, profile, notes)
        if s is not None:
            streams.append(s)
    read = [lb.partition("/")[0] for s in streams for lb in s.provenance.topic.split("+")]
    notes.extend(_instance_notes(uf, read))
    if not any(len(t.t_ns) for t in uf.topics.values()):
        notes = ["no messages", *notes]
    return FlightLog(streams, LogMetadata(str(path), "ulog", profile, tuple(notes), tuple(uf.attributes)))
