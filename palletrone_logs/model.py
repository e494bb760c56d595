"""The canonical flight-log model: :class:`Stream` and :class:`FlightLog`.

Loaded data is immutable: every array is made read-only when a :class:`Stream` is built, so a consumer that needs
to change numbers must copy them. Frame conversions happen in the loaders, never here.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from .errors import SchemaError
from .schema import STREAMS, check_channels

TimeSource = Literal["header", "log", "column"]
MAX_FRAME_CELLS = 1 << 27  # to_frame refuses grids larger than this many values (1 GiB of float64)


@dataclass(frozen=True)
class Provenance:
    """Where a stream came from: the source topic (or file column set), message type and which clock gave ``t_ns``."""

    topic: str
    msgtype: str = ""
    time_source: TimeSource = "log"
    frame: str = "NED/FRD"  # frame of the source before conversion


@dataclass(frozen=True)
class LogMetadata:
    """Log-level facts: the file, its format, and the topic profile used to map it.

    ``attributes``: key/value pairs the log itself carries (``(key, value)`` strings, in order): the ROS writers store
    them as one JSON ``std_msgs/String`` message on :data:`~palletrone_logs.mapping.METADATA_TOPIC` and the loaders
    read them back (a simulated flight's draw, for scoring); :meth:`attribute` reads one."""

    source_file: str = ""
    format: str = ""
    profile: str = ""
    notes: tuple[str, ...] = ()  # loader remarks, e.g. topics that could not be assigned
    attributes: tuple[tuple[str, str], ...] = ()

    def attribute(self, key: str, default: str | None = None) -> str | None:
        """The value of attribute ``key`` (the last one given), else ``default``."""
        found = [v for k, v in self.attributes if k == key]
        return found[-1] if found else default


@dataclass(frozen=True, eq=False)
class Stream:
    """One canonical stream.

    Parameters
    ----------
    name : canonical stream name (see :data:`palletrone_logs.schema.STREAMS`)
    t_ns : ndarray (N,), int64, ns since the Unix epoch (or since an arbitrary origin for simulations)
    data : ndarray (N, C), float64, SI units, world NED / body FRD as the stream's spec states
    channels : C channel names, whole groups in canonical order
    provenance : where the stream came from
    """

    name: str
    t_ns: NDArray[np.int64]
    data: NDArray[np.float64]
    channels: tuple[str, ...]
    provenance: Provenance = field(default_factory=lambda: Provenance(topic=""))

    def __post_init__(self) -> None:
        check_channels(self.name, tuple(self.channels))
        t = np.ascontiguousarray(self.t_ns, dtype=np.int64)
        d = np.ascontiguousarray(self.data, dtype=np.float64)
        if t.ndim != 1:
            raise SchemaError(f"stream {self.name!r}: t_ns must be 1-D, got shape {t.shape}")
        if d.ndim != 2 or d.shape != (t.shape[0], len(self.channels)):
            raise SchemaError(
                f"stream {self.name!r}: data shape {d.shape} does not fit {t.shape[0]} samples × "
                f"{len(self.channels)} channels"
            )
        t = t.view()
        d = d.view()
        t.flags.writeable = False
        d.flags.writeable = False
        object.__setattr__(self, "t_ns", t)
        object.__setattr__(self, "data", d)
        object.__setattr__(self, "channels", tuple(self.channels))

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def __getitem__(self, channel: str) -> NDArray[np.float64]:
        """Column ``channel`` as a read-only (N,) float64 array."""
        try:
            col: NDArray[np.float64] = self.data[:, self.channels.index(channel)]
            return col
        except ValueError:
            raise KeyError(f"stream {self.name!r} has no channel {channel!r}; it has {list(self.channels)}") from None

    def has(self, *channels: str) -> bool:
        return all(c in self.channels for c in channels)

    def columns(self, *channels: str) -> NDArray[np.float64]:
        """Channels ``channels`` as an (N, k) float64 array (a copy)."""
        idx = [self.channels.index(c) for c in channels]
        return self.data[:, idx]

    def to_pandas(self) -> pd.DataFrame:
        """A DataFrame with ``t_ns`` (int64) and one float64 column per channel (copies)."""
        df = pd.DataFrame(np.array(self.data), columns=list(self.channels))
        df.insert(0, "t_ns", np.array(self.t_ns))
        return df

    @property
    def t_s(self) -> NDArray[np.float64]:
        """Time in seconds from this stream's first sample, (N,) float64."""
        if len(self) == 0:
            return np.zeros(0)
        t: NDArray[np.float64] = (self.t_ns - self.t_ns[0]).astype(np.float64) * 1e-9
        return t

    def equals(self, other: Stream) -> bool:
        """Same name, channels, times and values (NaN equal to NaN)."""
        return (
            self.name == other.name
            and self.channels == other.channels
            and np.array_equal(self.t_ns, other.t_ns)
            and np.array_equal(self.data, other.data, equal_nan=True)
        )


class FlightLog(Mapping[str, Stream]):
    """Named canonical streams plus log metadata. A read-only mapping ``name -> Stream``."""

    def __init__(self, streams: Mapping[str, Stream] | list[Stream], metadata: LogMetadata | None = None) -> None:
        items = list(streams.values()) if isinstance(streams, Mapping) else list(streams)
        order = list(STREAMS)
        items.sort(key=lambda s: order.index(s.name) if s.name in order else len(order))
        self._streams: dict[str, Stream] = {}
        for s in items:
            if s.name in self._streams:
                raise SchemaError(f"stream {s.name!r} given twice")
            self._streams[s.name] = s
        self.metadata = metadata or LogMetadata()

    def __getitem__(self, name: str) -> Stream:
        try:
            return self._streams[name]
        except KeyError:
            where = f" ({self.metadata.source_file})" if self.metadata.source_file else ""
            raise KeyError(f"log{where} has no stream {name!r}; it has {list(self._streams)}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._streams)

    def __len__(self) -> int:
        return len(self._streams)

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}[{len(v)}]" for k, v in self._streams.items())
        return f"FlightLog({inner}; {self.metadata.format} {self.metadata.source_file})"

    @property
    def message_count(self) -> int:
        return sum(len(s) for s in self._streams.values())

    @property
    def t_start_ns(self) -> int | None:
        starts = [int(s.t_ns.min()) for s in self._streams.values() if len(s)]
        return min(starts) if starts else None

    @property
    def t_end_ns(self) -> int | None:
        ends = [int(s.t_ns.max()) for s in self._streams.values() if len(s)]
        return max(ends) if ends else None

    def with_streams(self, streams: list[Stream], metadata: LogMetadata | None = None) -> FlightLog:
        """A new log with ``streams`` added or replaced (this one is unchanged)."""
        merged = dict(self._streams)
        for s in streams:
            merged[s.name] = s
        return FlightLog(merged, metadata or self.metadata)

    def to_frame(self, rate_hz: float, streams: list[str] | None = None, *,
                 max_cells: int = MAX_FRAME_CELLS) -> pd.DataFrame:
        """One time-aligned table resampled onto a uniform grid.

        The grid runs at ``rate_hz`` from the earliest to the latest sample of the chosen streams; its ``t_ns``
        column is int64. Columns are ``"<stream>.<channel>"``. Each stream is resampled by its spec's method
        (:class:`~palletrone_logs.schema.StreamSpec.resample`): ``linear`` interpolation, ``hold`` (the last sample
        at or before the grid time), or ``nlerp`` for ``pose`` (position linear, quaternion normalised linear
        interpolation on the shorter arc). Outside a stream's own time span its columns are NaN (no extrapolation).
        Samples with non-increasing stamps are dropped before resampling.

        A grid of more than ``max_cells`` values (rows × columns; default 2**27, 1 GiB of float64) raises
        :class:`SchemaError` instead of exhausting memory: a span that long usually means a clock jump (see the
        quality report); choose a lower rate, fewer streams, or a larger ``max_cells``.
        """
        if rate_hz <= 0 or not np.isfinite(rate_hz):
            raise SchemaError(f"rate_hz must be positive, got {rate_hz}")
        names = list(self._streams) if streams is None else streams
        chosen = [self[n] for n in names]
        nonempty = [s for s in chosen if len(s)]
        out: dict[str, NDArray[np.generic]] = {}
        if not nonempty:
            return pd.DataFrame({"t_ns": np.zeros(0, dtype=np.int64)})
        t0 = min(int(s.t_ns.min()) for s in nonempty)
        t1 = max(int(s.t_ns.max()) for s in nonempty)
        step = max(1, round(1e9 / rate_hz))
        rows = (t1 - t0) // step + 1
        ncols = sum(len(s.channels) for s in chosen) + 1
        if rows * ncols > max_cells:
            raise SchemaError(f"to_frame: the streams span {(t1 - t0) * 1e-9:.6g} s; at {rate_hz:g} Hz the grid would "
                              f"hold {rows} rows × {ncols} columns, over the limit of {max_cells} values (a clock "
                              f"jump? see the quality report); choose a lower rate or fewer streams")
        grid = np.arange(t0, t1 + 1, step, dtype=np.int64)
        out["t_ns"] = grid
        for s in chosen:
            vals = resample(s, grid)
            for i, c in enumerate(s.channels):
                out[f"{s.name}.{c}"] = vals[:, i]
        return pd.DataFrame(out)


def _monotonic(s: Stream) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    t = np.asarray(s.t_ns)
    if len(t) < 2 or bool(np.all(np.diff(t) > 0)):
        return t, np.asarray(s.data)
    keep = np.ones(len(t), dtype=bool)
    keep[1:] = t[1:] > np.maximum.accumulate(t)[:-1]
    return t[keep], np.asarray(s.data)[keep]


def resample(s: Stream, grid: NDArray[np.int64]) -> NDArray[np.float64]:
    """Resample stream ``s`` onto ``grid`` (int64 ns) by its spec's method; returns (len(grid), C) float64."""
    t, d = _monotonic(s)
    out = np.full((grid.shape[0], d.shape[1]), np.nan)
    if len(t) == 0:
        return out
    inside = (grid >= t[0]) & (grid <= t[-1])
    g = grid[inside]
    method = STREAMS[s.name].resample
    if method == "hold":
        idx = np.searchsorted(t, g, side="right") - 1
        out[inside] = d[idx]
        return out
    tf = (t - t[0]).astype(np.float64)
    gf = (g - t[0]).astype(np.float64)
    res = np.empty((g.shape[0], d.shape[1]))
    for i in range(d.shape[1]):
        res[:, i] = np.interp(gf, tf, d[:, i]) if len(t) > 1 else d[0, i]
    if method == "nlerp" and "qw" in s.channels:
        qi = [s.channels.index(c) for c in ("qw", "qx", "qy", "qz")]
        q = d[:, qi].copy()
        # keep consecutive quaternions on the same hemisphere so that linear interpolation takes the short arc
        flip = np.cumsum(np.r_[0, (np.einsum("ij,ij->i", q[1:], q[:-1]) < 0).astype(int)]) % 2 == 1
        q[flip] *= -1.0
        for j, k in enumerate(qi):
            res[:, k] = np.interp(gf, tf, q[:, j]) if len(t) > 1 else q[0, j]
        n = np.linalg.norm(res[:, qi], axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            res[:, qi] = res[:, qi] / n
    out[inside] = res
    return out


def stream_from_columns(
    name: str,
    t_ns: NDArray[np.int64],
    columns: Mapping[str, NDArray[np.float64]],
    provenance: Provenance,
) -> Stream:
    """Build a :class:`Stream` from named (N,) columns in canonical order.

    A channel group of which only some channels are given (a topic map naming ``thrust_1`` and ``thrust_2`` only) is
    kept whole, its missing channels NaN.
    """
    spec = STREAMS[name]
    chans = [c for g in spec.groups if any(c in columns for c in g) for c in g]
    n = t_ns.shape[0]
    data = np.empty((n, len(chans)))
    for i, c in enumerate(chans):
        data[:, i] = columns.get(c, np.nan)
    return Stream(name, t_ns, data, tuple(chans), provenance)

