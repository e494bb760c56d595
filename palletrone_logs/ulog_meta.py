"""A ULog's metadata as a log keeps it (JSON attributes ``ulog.*``, so that it survives a conversion to MCAP or a bag),
decoded: :func:`ulog_metadata` (the info messages, the parameters and their changes, the logger's dropouts, the
wall-clock start)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from .model import LogMetadata


@dataclass(frozen=True)
class UlogMetadata:
    """A ULog's metadata as kept in a log's attributes: info messages, parameters (initial values and their changes
    ``(t_ns, name, value)``), logger dropouts ``(t_ns, seconds)``, the wall-clock start (ISO 8601 UTC) if known."""

    info: dict[str, Any]
    parameters: dict[str, Any]
    parameter_changes: list[tuple[int, str, Any]]
    dropouts: list[tuple[int, float]]
    start_utc: str | None

    @property
    def vehicle(self) -> str:
        """One line: system, hardware, software (``PX4 on AUAV_X21, software fd483321``)."""
        i = self.info
        sw = str(i.get("ver_sw", ""))[:8]
        rel = i.get("ver_sw_release")
        if isinstance(rel, int) and (rel & 0xFF) >= 64:
            sw = f"v{(rel >> 24) & 0xFF}.{(rel >> 16) & 0xFF}.{(rel >> 8) & 0xFF} ({sw})" if sw else \
                f"v{(rel >> 24) & 0xFF}.{(rel >> 16) & 0xFF}.{(rel >> 8) & 0xFF}"
        parts = [str(i.get("sys_name", "?"))]
        if "ver_hw" in i:
            parts.append(f"on {i['ver_hw']}")
        if sw:
            parts.append(f"software {sw}")
        return " ".join(parts)


def ulog_metadata(meta: LogMetadata) -> UlogMetadata | None:
    """The ULog metadata of a log read from ULog (or converted from one), ``None`` for any other log."""
    def get(key: str, default: Any) -> Any:
        raw = meta.attribute(key)
        if raw is None:
            return default
        try:
            return json.loads(raw)
        except ValueError:
            return default

    if not any(k.startswith("ulog.") for k, _v in meta.attributes):
        return None
    info = get("ulog.info", {})
    params = get("ulog.parameters", {})
    changes = [(int(c[0]), str(c[1]), c[2]) for c in get("ulog.parameter_changes", [])
               if isinstance(c, list) and len(c) == 3]
    drops = [(int(d[0]), float(d[1])) for d in get("ulog.dropouts", []) if isinstance(d, list) and len(d) == 2]
    return UlogMetadata(info if isinstance(info, dict) else {}, params if isinstance(params, dict) else {},
                        changes, drops, meta.attribute("ulog.start_utc"))
