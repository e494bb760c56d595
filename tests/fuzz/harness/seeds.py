"""The fuzz seeds: small real files written by real writers — our own (:mod:`palletrone_logs.writers`), rosbags'
ROS 1 writer and the ``mcap`` library's writer — for every reader (:func:`build_seeds`, :data:`SEED_NAMES`): ROS 2
MCAP (uncompressed, zstd, lz4, and one without a chunk index, which takes the record-scan path), ROS 1 MCAP, JSON
MCAP, rosbag2 sqlite3, ROS 1 bags (uncompressed, bz2 and lz4 chunks), the long CSV and Parquet tables, a ULog of our
writer, the real lab bags (a 93-column one, the empty one, and the first messages of the 64-column one), the lab's
MATLAB-style CSV of one, and a real PX4 ULog with appended data (``../shared/data/px4``). Bombs are valid files whose
one compressed chunk inflates to ``bomb_mib`` MiB of zeros (zstd and lz4 MCAP, bz2 and lz4 ROS 1)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[3]
LAB_BAGS = ROOT.parent / "shared" / "data" / "lab_bags"
PX4_LOGS = ROOT.parent / "shared" / "data" / "px4"
MIB = 1 << 20


def _rewrite_mcap(src: Path, dst: Path, **writer_kw: Any) -> Path:
    """Copy every schema, channel and message of ``src`` into a new MCAP written by the ``mcap`` library."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with src.open("rb") as fi, dst.open("wb") as fo:
        w = Writer(fo, **writer_kw)
        w.start("ros2", "fuzz-seed")
        sids: dict[int, int] = {}
        cids: dict[int, int] = {}
        for schema, channel, msg in make_reader(fi).iter_messages():
            if schema is not None and schema.id not in sids:
                sids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in cids:
                cids[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                      sids.get(channel.schema_id, 0))
            w.add_message(cids[channel.id], log_time=msg.log_time, publish_time=msg.publish_time, data=msg.data)
        w.finish()
    return dst


def _rewrite_bag(src: Path, dst: Path, compression: str | None, limit: int | None = None) -> Path:
    """Copy a ROS 1 bag with rosbags (optionally only the first ``limit`` messages), chunks bz2/lz4 compressed."""
    from rosbags.rosbag1 import Reader, Writer

    w = Writer(dst)
    if compression:
        w.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    w.open()
    try:
        with Reader(src) as r:
            conns = {c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
                     for c in r.connections}
            for i, (c, t, raw) in enumerate(r.messages()):
                if limit is not None and i >= limit:
                    break
                w.write(conns[c.id], t, raw)
    finally:
        w.close()
    return dst


def _ros1_mcap(bag: Path, dst: Path) -> Path:
    """The messages of a ROS 1 bag as ROS 1-encoded MCAP channels (schemas ``ros1msg``)."""
    from mcap.writer import Writer
    from rosbags.rosbag1 import Reader

    with dst.open("wb") as fo, Reader(bag) as r:
        w = Writer(fo)
        w.start("ros1", "fuzz-seed")
        cids = {}
        for c in r.connections:
            sid = w.register_schema(c.msgtype, "ros1msg", c.msgdef.data.encode())
            cids[c.id] = w.register_channel(c.topic, "ros1", sid)
        for c, t, raw in r.messages():
            w.add_message(cids[c.id], log_time=t, publish_time=t, data=bytes(raw))
        w.finish()
    return dst


def _json_mcap(dst: Path, n: int = 40) -> Path:
    from mcap.writer import Writer

    with dst.open("wb") as fh:
        w = Writer(fh)
        w.start("", "fuzz-seed")
        sid = w.register_schema("sensor_msgs/msg/Imu", "jsonschema", b"{}")
        cid = w.register_channel("/imu", "json", sid)
        sid2 = w.register_schema("foxglove.PoseInFrame", "jsonschema", b"{}")
        cid2 = w.register_channel("/pose", "json", sid2)
        for i in range(n):
            msg = {"header": {"stamp": {"sec": 5, "nanosec": i * 1000}, "frame_id": "x"},
                   "linear_acceleration": {"x": 0.1, "y": 0.0, "z": 9.8},
                   "angular_velocity": {"x": 0.01 * i, "y": 0, "z": 0}}
            w.add_message(cid, log_time=i, publish_time=i, data=json.dumps(msg).encode())
            pose = {"timestamp": {"sec": 6, "nsec": i}, "frame_id": "map",
                    "pose": {"position": {"x": 1, "y": 2, "z": 3}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}}
            w.add_message(cid2, log_time=i, publish_time=i, data=json.dumps(pose).encode())
        w.finish()
    return dst


def _bomb_mcap(src: Path, dst: Path, compression: str, mib: int) -> Path:
    """A valid MCAP whose one chunk holds ``mib`` MiB of zero-filled 64 KiB messages on the imu topic."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with src.open("rb") as fi:
        summary = make_reader(fi).get_summary()
    assert summary is not None
    schema = next(s for s in summary.schemas.values() if s.name == "sensor_msgs/msg/Imu")
    zeros = bytes(64 * 1024)
    with dst.open("wb") as fo:
        w = Writer(fo, chunk_size=(mib + 8) * MIB, compression=getattr(CompressionType, compression.upper()))
        w.start("ros2", "fuzz-bomb")
        cid = w.register_channel("/palletrone/imu", "cdr", w.register_schema(schema.name, schema.encoding,
                                                                              schema.data))
        for i in range(mib * 16):
            w.add_message(cid, log_time=i, publish_time=i, data=zeros)
        w.finish()
    return dst


def _bomb_bag(dst: Path, compression: str, mib: int) -> Path:
    """A valid ROS 1 bag whose one chunk holds ``mib`` MiB of zero-filled 64 KiB Float64MultiArray messages."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    w = Writer(dst)
    w.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    w.chunk_threshold = (mib + 8) * MIB
    w.open()
    try:
        c = w.add_connection("/data_log", "std_msgs/msg/Float64MultiArray", typestore=store)
        zeros = bytes(64 * 1024)
        for i in range(mib * 16):
            w.write(c, 1_000_000 + i, zeros)
    finally:
        w.close()
    return dst


SEED_NAMES = ("ros2.mcap", "ros2-zstd.mcap", "ros2-lz4.mcap", "ros2-noindex.mcap", "json.mcap", "ros2.db3",
              "ros1.bag", "ros1-lz4.bag", "ros1-bz2.bag", "ros1.mcap", "long.csv", "long.parquet", "lab-93.bag",
              "lab-empty.bag", "lab-64.bag", "bomb-zstd.mcap", "bomb-lz4.mcap", "bomb-bz2.bag", "bomb-lz4.bag",
              "ulog.ulg", "px4-appended.ulg", "lab-matlab.csv")


def _lab_csv(bag: Path, dst: Path, limit: int) -> Path:
    """The lab's MATLAB-style CSV (time, layout.data_offset, data[0] …) of the first ``limit`` rows of a lab bag."""
    import numpy as np
    import pandas as pd

    from palletrone_logs.sources_native import Ros1BagSource

    d = Ros1BagSource(bag).read({"/data_log": ["data"]})["/data_log"]
    m = d.fields["data"][:limit]
    t = (d.log_time_ns - d.log_time_ns[0])[:limit]
    cols: dict[str, Any] = {"time": t, "layout.data_offset": np.zeros(len(t), np.int64)}
    cols.update({f"data[{i}]": m[:, i] for i in range(m.shape[1])})
    pd.DataFrame(cols).to_csv(dst, index=False)
    return dst


def build_seeds(directory: Path, *, bomb_mib: int = 128, lab: bool = True) -> dict[str, Path]:
    """Write the seed files into ``directory`` (name → path). Takes a few seconds, most of it the bombs."""
    from palletrone_logs.writers import write
    from tests.conftest import synthetic_flight

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for old in SEED_NAMES:  # rebuilt every time (rosbags' writer refuses to overwrite)
        (d / old).unlink(missing_ok=True)
    log = synthetic_flight(seconds=0.05, seed=11)
    s: dict[str, Path] = {}
    s["ros2.mcap"] = write(log, d / "ros2.mcap")
    s["ros2-zstd.mcap"] = write(log, d / "ros2-zstd.mcap", compress=True)
    from mcap.writer import CompressionType, IndexType

    s["ros2-lz4.mcap"] = _rewrite_mcap(s["ros2.mcap"], d / "ros2-lz4.mcap", compression=CompressionType.LZ4)
    s["ros2-noindex.mcap"] = _rewrite_mcap(s["ros2.mcap"], d / "ros2-noindex.mcap", index_types=IndexType.NONE,
                                           use_summary_offsets=False, use_statistics=False)
    s["json.mcap"] = _json_mcap(d / "json.mcap")
    s["ros2.db3"] = write(log, d / "ros2.db3")
    s["ros1.bag"] = write(log, d / "ros1.bag")
    s["ros1-lz4.bag"] = write(log, d / "ros1-lz4.bag", compress=True)
    s["ros1-bz2.bag"] = _rewrite_bag(s["ros1.bag"], d / "ros1-bz2.bag", "bz2")
    s["ros1.mcap"] = _ros1_mcap(s["ros1.bag"], d / "ros1.mcap")
    s["long.csv"] = write(log, d / "long.csv")
    s["long.parquet"] = write(log, d / "long.parquet")
    s["ulog.ulg"] = write(log, d / "ulog.ulg")  # our ULog writer (px4-palletrone layout, every stream)
    if lab:
        shutil.copyfile(PX4_LOGS / "sample_appended_multiple.ulg", d / "px4-appended.ulg")  # real PX4, appended data
        s["px4-appended.ulg"] = d / "px4-appended.ulg"
        s["lab-matlab.csv"] = _lab_csv(LAB_BAGS / "_2023-10-17-16-54-45.bag", d / "lab-matlab.csv", limit=60)
        for name, src in (("lab-93.bag", "_2023-10-17-16-54-45.bag"), ("lab-empty.bag", "_2023-10-09-15-26-22.bag")):
            shutil.copyfile(LAB_BAGS / src, d / name)
            s[name] = d / name
        s["lab-64.bag"] = _rewrite_bag(LAB_BAGS / "_2023-09-07-17-29-41.bag", d / "lab-64.bag", "lz4", limit=150)
    if bomb_mib:
        s["bomb-zstd.mcap"] = _bomb_mcap(s["ros2.mcap"], d / "bomb-zstd.mcap", "zstd", bomb_mib)
        s["bomb-lz4.mcap"] = _bomb_mcap(s["ros2.mcap"], d / "bomb-lz4.mcap", "lz4", bomb_mib)
        s["bomb-bz2.bag"] = _bomb_bag(d / "bomb-bz2.bag", "bz2", bomb_mib)
        s["bomb-lz4.bag"] = _bomb_bag(d / "bomb-lz4.bag", "lz4", bomb_mib)
    assert set(s) <= set(SEED_NAMES)
    return s
