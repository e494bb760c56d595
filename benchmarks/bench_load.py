"""Benchmark: ``palletrone_logs.load`` against a plain rosbags (ROS formats) or pyulog (PX4 ULog) read of the same
flight, per log format.

What is measured
----------------
A synthetic flight (``--minutes``, default 10; seeded) in the project's topic layout: 1 kHz ``imu``, ``actuators``,
``wrench_cmd`` and ``onboard_estimate`` and 200 Hz ``pose`` (about 2.5 M messages for 10 minutes). It is written once
per format with :func:`palletrone_logs.writers.write` (``.mcap`` ROS 2 bare MCAP, ``.db3`` rosbag2 sqlite3, ``.bag``
ROS 1, ``.ulg`` PX4 ULog in the px4-palletrone layout) and cached in ``--out-dir``.

For every format, in the same run and alternating, each of ``--repeat`` times in a fresh Python subprocess:

* **ours**: ``load(path)`` to canonical streams (``t_ns`` int64 and ``data`` float64 arrays);
* **baseline**: ``rosbags.highlevel.AnyReader([path])``, and for every message ``reader.deserialize(raw, msgtype)``,
  the same numeric fields (header stamp and the stream's channels) appended to Python lists, then ``np.array``.
  ``AnyReader`` opens all three files as they are (a bare ``.db3`` goes through ``rosbags.rosbag2.Reader``'s sqlite3
  storage, a bare ``.mcap`` through its MCAP storage). For ULog the baseline is ``pyulog.ULog(path)`` (the parser
  ours uses too) and the same arrays extracted by hand from its per-topic numpy fields (stamps ``timestamp * 1000 +
  palletrone_ns``, ``np.column_stack`` of the fields, the topics of one stream side by side): what ours adds over
  pyulog is the overhead measured (target ≤ 1.5×).

Each child imports the same modules first (numpy, palletrone_logs and the mcap/rosbags/compression modules either
path uses) and then times only the load call with ``time.perf_counter``; the table shows medians. Peak RSS is the
child's own high-water mark after the load (``VmHWM`` of /proc/self/status; :func:`peak_rss` says why not
``ru_maxrss``); the *increment* subtracts the median peak of a child that only does those imports. The decoded-array
size is the sum of ``t_ns.nbytes + data.nbytes`` over all streams.

The files are read once before timing, so every run reads from a warm page cache. On the first repeat each child also
saves its arrays (after its peak RSS has been taken) and the parent checks that ours equal the baseline's: imu accel
is asserted with ``np.array_equal``, every other stream is compared and reported.

Targets shown beside the numbers: baseline/ours >= 5x and >= 1 M messages/s on ROS 2 MCAP; ours/pyulog <= 1.5x on
ULog; peak RSS increment <= 3x the decoded arrays (all formats).

Usage::

    .venv/bin/python benchmarks/bench_load.py --minutes 10 --repeat 3 --markdown benchmarks/out/bench_load.md
    .venv/bin/python benchmarks/bench_load.py --readme                        # rewrite the README's bench-load block
    .venv/bin/python benchmarks/bench_load.py --minutes 1 --profile mcap      # cProfile of one load, in-process
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks._common import Provenance, file_note, fingerprint, load_average, output_options, write_readme  # noqa: E402

PACKAGES = ("palletrone_logs",)  # what the benchmark exercises (the code fingerprint covers these)
README_BLOCK = "bench-load"
SUFFIXES = {"mcap": ".mcap", "db3": ".db3", "bag": ".bag", "ulog": ".ulg"}
FORMAT_NAMES = {"mcap": "ROS 2 MCAP", "db3": "rosbag2 sqlite3", "bag": "ROS 1 bag", "ulog": "PX4 ULog (pyulog)"}
T0_NS = 1_700_000_000 * 10**9
MIB = 2**20

TARGET_SPEEDUP = 5.0
TARGET_RATE = 1_000_000.0
TARGET_RSS_RATIO = 3.0
TARGET_ULOG_OVERHEAD = 1.5  # ours / (pyulog + extraction by hand)

Arrays = dict[str, tuple[NDArray[np.int64], NDArray[np.float64]]]


# ---------------------------------------------------------------------------------------------------------------------
# imports shared by every child (so that peak RSS differences come from the load only)


SHARED_IMPORTS = (
    "palletrone_logs", "palletrone_logs.sources", "mcap.reader", "mcap.stream_reader", "zstandard", "lz4.frame",
    "rosbags.highlevel", "rosbags.rosbag1", "rosbags.rosbag2", "rosbags.typesys", "pyulog",
    "palletrone_logs.ulog",
)


def code_fingerprint() -> str:
    """The fingerprint of the code a process imports (:func:`benchmarks._common.fingerprint` of :data:`PACKAGES`)."""
    return fingerprint(PACKAGES)


def import_all() -> None:
    """Import every module either load path needs (the import-only child does just this)."""
    for name in SHARED_IMPORTS:
        importlib.import_module(name)


# ---------------------------------------------------------------------------------------------------------------------
# synthetic flight


def _lowpass(rng: np.random.Generator, n: int, scale: float, tau_samples: float) -> NDArray[np.float64]:
    """Coloured noise: white noise through a first-order low-pass, scaled to std ``scale``."""
    from scipy.signal import lfilter

    a = float(np.exp(-1.0 / tau_samples))
    y = lfilter([1.0 - a], [1.0, -a], rng.standard_normal(n))
    return np.asarray(y * (scale / max(float(np.std(y)), 1e-12)))


def make_flight(minutes: float, seed: int) -> Any:
    """A seeded hover-and-wander flight of ``minutes`` in the canonical streams (world NED, body FRD)."""
    from palletrone_logs import FlightLog, Stream
    from palletrone_logs.frames import euler_zyx_to_quat
    from palletrone_logs.schema import STREAMS

    rng = np.random.default_rng(seed)
    g = 9.81
    thrust_hover = 18.7  # N per rotor
    mass = 4 * thrust_hover / g  # ~7.6 kg
    n = round(minutes * 60 * 1000)  # 1 kHz samples
    k = np.arange(n, dtype=np.int64)

    def stamps(step_ns: int, count: int) -> NDArray[np.int64]:
        jitter = rng.integers(-20_000, 20_001, count)  # ±20 µs, far below the period: strictly increasing
        return T0_NS + np.arange(count, dtype=np.int64) * step_ns + jitter

    t = k * 1e-3  # s
    w = 2 * np.pi
    # slow attitude wander (a fully actuated platform stays nearly level) and a slow lissajous in x, y
    roll = 0.03 * np.sin(w * 0.05 * t) + _lowpass(rng, n, 0.005, 200)
    pitch = 0.03 * np.sin(w * 0.07 * t + 1.0) + _lowpass(rng, n, 0.005, 200)
    yaw = 0.3 * np.sin(w * 0.01 * t)
    rates = np.gradient(np.stack([roll, pitch, yaw], axis=1), 1e-3, axis=0)
    gyro = rates + rng.normal(0.0, 0.003, (n, 3)) + np.array([0.001, -0.002, 0.0005])
    ax = -1.0 * (w * 0.02) ** 2 * np.sin(w * 0.02 * t)
    ay = -0.5 * (w * 0.04) ** 2 * np.sin(w * 0.04 * t)
    vib = 0.15 * np.sin(w * 117.0 * t)  # rotor vibration
    accel = np.stack([ax + g * pitch, ay - g * roll, np.full(n, -g)], axis=1)
    accel += rng.normal(0.0, 0.05, (n, 3)) + vib[:, None]
    imu = np.concatenate([accel, gyro], axis=1)

    thrust = thrust_hover + np.stack([_lowpass(rng, n, 0.3, 50) for _ in range(4)], axis=1)
    thrust += rng.normal(0.0, 0.05, (n, 4))
    servo = np.stack([0.05 * np.sin(w * 0.03 * t + i) + _lowpass(rng, n, 0.01, 100) for i in range(4)], axis=1)
    actuators = np.concatenate([thrust, servo], axis=1)

    wrench = np.stack([
        mass * ax + _lowpass(rng, n, 0.2, 20),
        mass * ay + _lowpass(rng, n, 0.2, 20),
        -thrust.sum(axis=1),
        _lowpass(rng, n, 0.05, 20),
        _lowpass(rng, n, 0.05, 20),
        _lowpass(rng, n, 0.02, 20),
    ], axis=1)

    dob = np.stack([_lowpass(rng, n, s, 2000) for s in (1.0, 1.0, 1.5, 0.1, 0.1, 0.05)], axis=1)
    pushes = np.zeros(n)
    for start in rng.integers(0, max(n - 3000, 1), max(n // 60_000, 1)):  # a push of 3 s every minute or so
        pushes[start:start + 3000] = np.hanning(min(3000, n - start))
    human = np.stack([8.0 * pushes, 3.0 * pushes, -2.0 * pushes, 0.5 * pushes], axis=1)
    human += rng.normal(0.0, 0.1, (n, 4))
    estimate = np.concatenate([dob, human], axis=1)

    m = n // 5  # 200 Hz pose
    tp = t[::5][:m]
    pos = np.stack([np.sin(w * 0.02 * tp), 0.5 * np.sin(w * 0.04 * tp), -1.5 + 0.05 * np.sin(w * 0.1 * tp)], axis=1)
    pos += rng.normal(0.0, 0.001, (m, 3))
    q = euler_zyx_to_quat(roll[::5][:m], pitch[::5][:m], yaw[::5][:m])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    pose = np.concatenate([pos, q], axis=1)

    ch = {name: spec.channels for name, spec in STREAMS.items()}
    return FlightLog([
        Stream("imu", stamps(1_000_000, n), imu, ch["imu"]),
        Stream("actuators", stamps(1_000_000, n), actuators, ch["actuators"][:8]),
        Stream("wrench_cmd", stamps(1_000_000, n), wrench, ch["wrench_cmd"]),
        Stream("onboard_estimate", stamps(1_000_000, n), estimate, ch["onboard_estimate"]),
        Stream("pose", stamps(5_000_000, m), pose, ch["pose"]),
    ])


def ensure_files(out_dir: Path, minutes: float, seed: int, formats: list[str], regenerate: bool) -> dict[str, Path]:
    """The flight in each format, written (once) into ``out_dir`` under a name keyed by minutes and seed (the
    formats written by this call are kept in :data:`GENERATED`)."""
    from palletrone_logs.writers import write

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {f: out_dir / f"flight_{minutes:g}min_seed{seed}{SUFFIXES[f]}" for f in formats}
    todo = [f for f in formats if regenerate or not paths[f].exists()]
    if todo:
        t = time.perf_counter()
        log = make_flight(minutes, seed)
        print(f"generated {log.message_count:,} messages in {time.perf_counter() - t:.1f} s", flush=True)
        for f in todo:
            t = time.perf_counter()
            write(log, paths[f])
            GENERATED.add(f)
            print(f"wrote {paths[f]} ({paths[f].stat().st_size / MIB:.0f} MiB) in {time.perf_counter() - t:.1f} s",
                  flush=True)
    return paths


GENERATED: set[str] = set()


# ---------------------------------------------------------------------------------------------------------------------
# the two loaders


def load_ours(path: Path) -> Arrays:
    from palletrone_logs import load

    log = load(path)
    return {name: (s.t_ns, s.data) for name, s in log.items()}


def _vec(v: Any) -> tuple[float, float, float]:
    return (v.x, v.y, v.z)


# topic -> (stream, numbers of one message in canonical channel order); written out by hand from the message types
BASELINE_FIELDS: dict[str, tuple[str, Callable[[Any], tuple[float, ...]]]] = {
    "/palletrone/imu": ("imu", lambda m: (*_vec(m.linear_acceleration), *_vec(m.angular_velocity))),
    "/palletrone/pose": ("pose", lambda m: (*_vec(m.pose.position), m.pose.orientation.w, *_vec(m.pose.orientation))),
    "/palletrone/actuators": ("actuators", lambda m: (*m.thrust.tolist(), *m.servo.tolist())),
    "/palletrone/wrench_cmd": ("wrench_cmd", lambda m: (*_vec(m.wrench.force), *_vec(m.wrench.torque))),
    "/palletrone/onboard_estimate": ("onboard_estimate", lambda m: (
        *_vec(m.dob.force), *_vec(m.dob.torque), m.human_fx, m.human_fy, m.human_fz, m.human_tz)),
}


# stream -> the ULog topics and fields (canonical channel order) of the px4-palletrone layout, written out by hand
ULOG_FIELDS: dict[str, list[tuple[str, list[str]]]] = {
    "imu": [("sensor_combined", [f"accelerometer_m_s2[{i}]" for i in range(3)] + [f"gyro_rad[{i}]" for i in range(3)])],
    "pose": [("vehicle_local_position", ["x", "y", "z"]), ("vehicle_attitude", [f"q[{i}]" for i in range(4)])],
    "actuators": [("thrust_command", [f"thrust_command[{i}]" for i in range(4)]),
                  ("servo_angle", [f"servo_angle[{i}]" for i in range(4)])],
    "wrench_cmd": [("wrench_command", ["fx_d", "fy_d", "fz_d", "tr_d", "tp_d", "ty_d"])],
    "onboard_estimate": [("palletrone_onboard_estimate", ["dob_fx", "dob_fy", "dob_fz"]),
                         ("torque_dhat", ["xyz[0]", "xyz[1]", "xyz[2]"]),
                         ("palletrone_onboard_estimate", ["human_fx", "human_fy", "human_fz", "human_tz"])],
}


def load_baseline_ulog(path: Path) -> Arrays:
    """pyulog.ULog + the same arrays by hand: stamps from ``timestamp`` (+ ``palletrone_ns``), fields stacked."""
    import pyulog

    u = pyulog.ULog(str(path))
    data = {d.name: d.data for d in u.data_list if d.multi_id == 0}
    out: Arrays = {}
    for stream, parts in ULOG_FIELDS.items():
        first = data[parts[0][0]]
        t = first["timestamp"].astype(np.int64) * 1000 + first["palletrone_ns"].astype(np.int64)
        out[stream] = (t, np.column_stack([data[topic][f] for topic, fields in parts for f in fields]))
    return out


def load_baseline(path: Path) -> Arrays:
    """rosbags AnyReader + per-message deserialize + Python lists + np.array (pyulog for a ULog)."""
    from rosbags.highlevel import AnyReader

    if path.suffix == ".ulg":
        return load_baseline_ulog(path)
    stamps: dict[str, list[int]] = {}
    rows: dict[str, list[tuple[float, ...]]] = {}
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic in BASELINE_FIELDS]
        for c in conns:
            stamps[c.topic] = []
            rows[c.topic] = []
        for conn, _t, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            st = msg.header.stamp
            stamps[conn.topic].append(st.sec * 1_000_000_000 + st.nanosec)
            rows[conn.topic].append(BASELINE_FIELDS[conn.topic][1](msg))
    return {BASELINE_FIELDS[topic][0]: (np.array(stamps[topic], dtype=np.int64),
                                        np.array(rows[topic], dtype=np.float64)) for topic in stamps}


# ---------------------------------------------------------------------------------------------------------------------
# child process


def peak_rss() -> int:
    """This process's peak RSS in bytes: ``VmHWM`` of /proc/self/status (``ru_maxrss`` where there is no /proc).

    ``ru_maxrss`` is not used on Linux because it survives ``execve``: a child started by ``subprocess`` reports at
    least the RSS its parent had when it forked, so a parent that generated the flight would inflate every child.
    ``VmHWM`` belongs to the new process image only.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def child(mode: str, path: Path | None, dump: Path | None) -> None:
    """Import, run one load, print one JSON line: seconds, peak RSS, messages, decoded-array bytes."""
    result: dict[str, Any] = {"mode": mode, "code": code_fingerprint()}
    import_all()
    if mode != "imports":
        assert path is not None
        fn = load_ours if mode == "ours" else load_baseline
        t = time.perf_counter()
        arrays = fn(path)
        result["seconds"] = time.perf_counter() - t
        result["messages"] = sum(int(ts.shape[0]) for ts, _d in arrays.values())
        result["array_bytes"] = sum(int(ts.nbytes + d.nbytes) for ts, d in arrays.values())
    result["maxrss_bytes"] = peak_rss()
    result["ru_maxrss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux reports KiB
    if mode != "imports" and dump is not None:
        np.savez(dump, **{f"{k}.t": ts for k, (ts, _d) in arrays.items()},
                 **{f"{k}.d": d for k, (_ts, d) in arrays.items()})
    print(json.dumps(result), flush=True)


def run_child(mode: str, path: Path | None = None, dump: Path | None = None) -> dict[str, Any]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", mode]
    if path is not None:
        cmd += ["--path", str(path)]
    if dump is not None:
        cmd += ["--dump", str(dump)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"child {mode} {path} failed (exit {proc.returncode}):\n{proc.stderr}")
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


# ---------------------------------------------------------------------------------------------------------------------
# comparison and report


def compare(ours_npz: Path, base_npz: Path) -> tuple[bool, list[str]]:
    """Assert imu accel equal; return (all streams equal, names of streams that differ)."""
    with np.load(ours_npz) as a, np.load(base_npz) as b:
        assert set(a.files) == set(b.files), f"streams differ: {sorted(a.files)} vs {sorted(b.files)}"
        assert np.array_equal(a["imu.d"][:, 0:3], b["imu.d"][:, 0:3]), "imu accel differs from the baseline"
        differ = sorted({k.rsplit(".", 1)[0] for k in a.files if not np.array_equal(a[k], b[k])})
    return not differ, differ


def _mark(ok: bool) -> str:
    return "✓" if ok else "✗"


def report(results: list[dict[str, Any]], imports_rss: float, args: argparse.Namespace, prov: Provenance,
           paths: dict[str, Path]) -> str:
    import rosbags

    title = (f"#### Load benchmark: {args.minutes:g}-minute synthetic flight (seed {args.seed}), "
             f"{', '.join(FORMAT_NAMES[f] for f in paths)}; medians of {args.repeat}, each run in a fresh process")
    files = "; ".join(f"{p.name} ({p.stat().st_size / MIB:.0f} MiB, {file_note(p, f in GENERATED)})"
                      for f, p in paths.items())
    head = ("| format | messages | ours (s) | baseline (s) | baseline/ours | ours msg/s | ours peak RSS (MiB) "
            "| ours RSS increment (MiB) | decoded arrays (MiB) | increment/arrays | baseline peak RSS (MiB) "
            "| equal to baseline |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in results:
        mcap = r["format"] == "mcap"
        speed = r["baseline_s"] / r["ours_s"]
        rate = r["messages"] / r["ours_s"]
        inc = r["ours_rss"] - imports_rss
        ratio = inc / r["array_bytes"]
        speed_s = f"{speed:.1f}×" + (f" {_mark(speed >= TARGET_SPEEDUP)}" if mcap else "")
        if r["format"] == "ulog":  # the overhead of ours over pyulog + extraction by hand
            speed_s = f"{speed:.2f}× (ours {1 / speed:.2f}× pyulog) {_mark(1 / speed <= TARGET_ULOG_OVERHEAD)}"
        rate_s = f"{rate / 1e6:.2f} M" + (f" {_mark(rate >= TARGET_RATE)}" if mcap else "")
        eq = "imu accel ✓, all streams ✓" if r["all_equal"] else f"imu accel ✓; differ: {', '.join(r['differ'])}"
        lines.append(
            f"| {FORMAT_NAMES[r['format']]} | {r['messages']:,} | {r['ours_s']:.2f} | {r['baseline_s']:.1f} "
            f"| {speed_s} | {rate_s} | {r['ours_rss'] / MIB:.0f} | {inc / MIB:.0f} | {r['array_bytes'] / MIB:.0f} "
            f"| {ratio:.2f}× {_mark(ratio <= TARGET_RSS_RATIO)} | {r['baseline_rss'] / MIB:.0f} | {eq} |")
    meta = (f"Import-only child peak RSS {imports_rss / MIB:.0f} MiB (subtracted for the increment). "
            f"Python {platform.python_version()}, numpy {np.__version__}, rosbags {_version('rosbags', rosbags)}, "
            f"pyulog {_version('pyulog', None)}, "
            f"{_ncpu()} CPUs, load average at the end {load_average():.2f}. Files: {files}; read once before timing "
            "(warm page cache); ours and the baseline alternate.")
    every = "; ".join(f"{FORMAT_NAMES[r['format']]} ours {', '.join(f'{x:.2f}' for x in r['ours_all'])}, baseline "
                      f"{', '.join(f'{x:.1f}' for x in r['baseline_all'])}" for r in results)
    meta += f" Every run (s, in order): {every}."
    targets = (f"Targets: baseline/ours ≥ {TARGET_SPEEDUP:g}× and ≥ {TARGET_RATE / 1e6:g} M msg/s on ROS 2 MCAP "
               f"(✓/✗ shown there only); on ULog ours ≤ {TARGET_ULOG_OVERHEAD:g}× pyulog + extraction by hand; RSS "
               f"increment ≤ {TARGET_RSS_RATIO:g}× the decoded arrays (all formats).")
    return "\n".join([title, "", prov.line(), "", *lines, "", meta, targets]) + "\n"


def _version(dist: str, module: Any) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return str(getattr(module, "__version__", "?"))


def _ncpu() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _warm(path: Path) -> None:
    with path.open("rb") as f:
        while f.read(1 << 24):
            pass


def profile(path: Path, top: int = 30) -> None:
    """cProfile one ``load(path)`` in this process and print the most expensive functions."""
    import cProfile
    import pstats

    import_all()
    load_ours(path)  # warm: caches, page cache
    prof = cProfile.Profile()
    prof.enable()
    load_ours(path)
    prof.disable()
    stats = pstats.Stats(prof).strip_dirs()
    stats.sort_stats("tottime").print_stats(top)
    stats.sort_stats("cumulative").print_stats(top)


@contextlib.contextmanager
def exclusive(out_dir: Path) -> Iterator[None]:
    """Hold a lock in ``out_dir`` so that two benchmark runs on this machine never overlap (or share files)."""
    import fcntl

    out_dir.mkdir(parents=True, exist_ok=True)
    with (out_dir / ".bench_load.lock").open("a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print("another bench_load run holds the lock; waiting for it to finish", flush=True)
            fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def measure(paths: dict[str, Path], repeat: int, out_dir: Path,
            prov: Provenance) -> tuple[list[dict[str, Any]], float]:
    """Run the import-only, ours and baseline children; return per-format results and the import-only RSS (the
    fingerprint each child computed of the code it imported goes to ``prov``)."""
    for p in paths.values():
        _warm(p)
    imports = [run_child("imports") for _ in range(repeat)]
    for r in imports:
        prov.observe(r["code"])
    imports_rss = statistics.median(r["maxrss_bytes"] for r in imports)
    print(f"import-only child: peak RSS {imports_rss / MIB:.0f} MiB", flush=True)

    results: list[dict[str, Any]] = []
    for fmt, path in paths.items():
        runs: dict[str, list[dict[str, Any]]] = {"ours": [], "baseline": []}
        with tempfile.TemporaryDirectory(prefix=".bench_load_dumps_", dir=out_dir) as tmp:
            dumps = {m: Path(tmp) / f"{fmt}_{m}.npz" for m in runs}
            for i in range(repeat):
                for mode in ("ours", "baseline"):  # alternate, so drifting machine load hits both alike
                    r = run_child(mode, path, dumps[mode] if i == 0 else None)
                    runs[mode].append(r)
                    prov.observe(r["code"])
                    print(f"{fmt:5s} {mode:8s} run {i + 1}: {r['seconds']:7.2f} s, {r['messages']:,} messages, "
                          f"peak RSS {r['maxrss_bytes'] / MIB:.0f} MiB", flush=True)
            all_equal, differ = compare(dumps["ours"], dumps["baseline"])
        ours, base = runs["ours"], runs["baseline"]
        assert ours[0]["messages"] == base[0]["messages"], "ours and the baseline decoded different message counts"
        results.append({
            "format": fmt,
            "messages": ours[0]["messages"],
            "array_bytes": ours[0]["array_bytes"],
            "ours_s": statistics.median(r["seconds"] for r in ours),
            "baseline_s": statistics.median(r["seconds"] for r in base),
            "ours_all": [r["seconds"] for r in ours],
            "baseline_all": [r["seconds"] for r in base],
            "ours_rss": statistics.median(r["maxrss_bytes"] for r in ours),
            "baseline_rss": statistics.median(r["maxrss_bytes"] for r in base),
            "all_equal": all_equal,
            "differ": differ,
        })
    return results, imports_rss


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the synthetic flight (default 10)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per loader and format (default 3)")
    ap.add_argument("--formats", default="mcap,db3,bag,ulog", help="comma-separated subset of mcap,db3,bag,ulog")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "benchmarks" / "out", help="where the logs are cached")
    output_options(ap, "also write the result table to this file")
    ap.add_argument("--seed", type=int, default=0, help="seed of the synthetic flight (default 0)")
    ap.add_argument("--regenerate", action="store_true", help="rewrite the cached logs")
    ap.add_argument("--profile", choices=list(SUFFIXES), default=None,
                    help="instead of benchmarking, cProfile one of our loads of this format, print the top functions")
    ap.add_argument("--child", choices=["imports", "ours", "baseline"], help=argparse.SUPPRESS)
    ap.add_argument("--path", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--dump", type=Path, help=argparse.SUPPRESS)
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)

    if args.child:
        child(args.child, args.path, args.dump)
        return 0
    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    bad = [f for f in formats if f not in SUFFIXES]
    if bad or not formats:
        ap.error(f"unknown format(s) {bad}; choose from {', '.join(SUFFIXES)}")
    if args.repeat < 1:
        ap.error("--repeat must be at least 1")
    if args.profile:
        with exclusive(args.out_dir):
            paths = ensure_files(args.out_dir, args.minutes, args.seed, [args.profile], args.regenerate)
            profile(paths[args.profile])
        return 0

    prov = Provenance.start(__file__, argv, PACKAGES)
    with exclusive(args.out_dir):
        paths = ensure_files(args.out_dir, args.minutes, args.seed, formats, args.regenerate)
        results, imports_rss = measure(paths, args.repeat, args.out_dir, prov)
    prov.finish()
    if prov.changed:
        print(f"WARNING: palletrone_logs changed during the run (fingerprints {prov.seen})", flush=True)
    table = report(results, imports_rss, args, prov, paths)
    print()
    print(table)
    if args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(table, encoding="utf-8")
        print(f"wrote {args.markdown}")
    if args.readme is not None:
        write_readme(args.readme, README_BLOCK, table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
