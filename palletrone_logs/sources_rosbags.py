"""Compressed or multi-file rosbag2 sqlite3 bags (and ROS 1, as the tests' independent reference) through rosbags'
readers: their raw bytes batched into the same vectorized decoder as the other sources (:class:`RosbagsSource`)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import CorruptLogError, LogError, TruncatedLogError
from .rawsource import BATCH, RawSource, TopicData, TopicInfo, _finish_all, _typestore_from_defs
from .rosmsg import LayoutError


class RosbagsSource(RawSource):
    """ROS 1 ``.bag``, rosbag2 ``.db3`` or a rosbag2 directory, through rosbags' readers."""

    def __init__(self, path: Path, kind: str) -> None:
        super().__init__(path)
        self.kind = kind
        self.format = kind
        self._reader_cls: Any
        if kind == "rosbag1":
            from rosbags.rosbag1 import Reader as Reader1

            self._reader_cls = Reader1
            self.encoding = "ros1"
        else:
            from rosbags.rosbag2 import Reader as Reader2

            self._reader_cls = Reader2
            self.encoding = "cdr"
        with self._open() as reader:
            defs = []
            for c in reader.connections:
                fmt = getattr(c.msgdef, "format", None)
                fmtname = getattr(fmt, "name", "MSG")
                if fmtname == "NONE" or not c.msgdef.data:
                    continue
                defs.append((c.msgtype, "idl" if fmtname == "IDL" else "msg", c.msgdef.data))
                info = self.topics.setdefault(c.topic, TopicInfo(c.topic, c.msgtype, self.encoding))
                info.count += int(c.msgcount)
            missing = [c for c in reader.connections if c.topic not in self.topics]
            if missing and not defs:
                self.typestore = self._default_store()
            elif defs:
                self.typestore = _typestore_from_defs(defs, path)
            for c in missing:
                info = self.topics.setdefault(c.topic, TopicInfo(c.topic, c.msgtype, self.encoding))
                info.count += int(c.msgcount)

    def _default_store(self) -> Any:
        from rosbags.typesys import Stores, get_typestore

        return get_typestore(Stores.ROS2_HUMBLE if self.encoding == "cdr" else Stores.ROS1_NOETIC)

    def _open(self) -> Any:
        from contextlib import contextmanager

        @contextmanager
        def ctx() -> Iterator[Any]:
            try:
                reader = self._reader_cls(self.path)
                reader.open()
            except FileNotFoundError as err:
                raise CorruptLogError(self.path, f"incomplete bag ({err})") from err
            except Exception as err:
                raise _bag_error(self.path, err) from err
            try:
                yield reader
            finally:
                reader.close()

        return ctx()

    def first_message(self, topic: str) -> bytes | None:
        with self._open() as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            try:
                for _c, _t, raw in reader.messages(connections=conns):
                    return bytes(raw)
            except LogError:
                raise
            except Exception as err:
                raise _bag_error(self.path, err) from err
        return None

    def read(self, wanted: dict[str, list[str]], force_fallback: bool = False) -> dict[str, TopicData]:
        decs = {t: self._decoder(t, paths, force_fallback) for t, paths in wanted.items()}
        times: dict[str, list[NDArray[np.int64]]] = {t: [] for t in wanted}
        pending: dict[str, list[bytes]] = defaultdict(list)
        ptimes: dict[str, list[int]] = defaultdict(list)
        with self._open() as reader:
            conns = [c for c in reader.connections if c.topic in wanted]
            try:
                for c, t, raw in reader.messages(connections=conns):
                    lst = pending[c.topic]
                    lst.append(raw)
                    ptimes[c.topic].append(t)
                    if len(lst) >= BATCH:
                        decs[c.topic].add_raw(pending.pop(c.topic))
                        times[c.topic].append(np.array(ptimes.pop(c.topic), np.int64))
                for topic, raws in pending.items():
                    decs[topic].add_raw(raws)
                    times[topic].append(np.array(ptimes[topic], np.int64))
            except LayoutError as err:
                raise CorruptLogError(self.path, str(err)) from err
            except LogError:
                raise
            except Exception as err:
                raise _bag_error(self.path, err) from err
        return _finish_all(self.path, decs, times)


def _bag_error(path: Path, err: Exception) -> LogError:
    text = str(err) or type(err).__name__
    low = text.lower()
    if any(k in low for k in ("truncat", "unexpected end", "eof", "short read", "could not read")):
        return TruncatedLogError(path, f"the file ends early ({text})")
    return CorruptLogError(path, f"cannot read the bag ({text})")
