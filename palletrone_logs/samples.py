"""The sample flights bundled inside the package (``sample_logs/``), found without ../shared."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

DEFAULT_SAMPLE = "exp3-cargo.mcap"  # the paper's experiment 3 (Fig. 9), simulated; see sample_logs/README.md


def sample_dir() -> Path:
    return Path(str(resources.files("sample_logs")))


def sample_path(name: str) -> Path:
    p = sample_dir() / name
    if not p.exists():
        from .errors import LogNotFoundError

        raise LogNotFoundError(p, f"no bundled sample {name!r}; have {sorted(x.name for x in sample_dir().iterdir())}")
    return p


def default_flight() -> Path:
    """The bundled default flight used by commands run without a LOG argument."""
    return sample_path(DEFAULT_SAMPLE)
