"""palletrone_logs: every flight-log format into one canonical, validated flight-log model.

>>> from palletrone_logs import load
>>> log = load("flight.mcap")          # doctest: +SKIP
>>> log["imu"]["accel_z"]              # doctest: +SKIP
"""

from .errors import (
    CorruptLogError,
    LogError,
    LogNotFoundError,
    MappingError,
    OutputError,
    PalletroneError,
    SchemaError,
    TruncatedLogError,
    UnknownFormatError,
    UnknownMessageTypeError,
)
from .model import FlightLog, LogMetadata, Provenance, Stream
from .readers import detect, load
from .schema import STREAMS

__all__ = [
    "STREAMS",
    "CorruptLogError",
    "FlightLog",
    "LogError",
    "LogMetadata",
    "LogNotFoundError",
    "MappingError",
    "OutputError",
    "PalletroneError",
    "Provenance",
    "SchemaError",
    "Stream",
    "TruncatedLogError",
    "UnknownFormatError",
    "UnknownMessageTypeError",
    "detect",
    "load",
]
