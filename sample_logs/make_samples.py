"""Regenerate the bundled sample flights (run from the repository root: ``python sample_logs/make_samples.py``).

Every scenario of ``palletrone-replay simulate`` with the ``paper`` profile and seed 0, written as compressed ROS 2
MCAP; ``exp2-pulley`` also as ROS 1 ``.bag`` and a 2 s clip of ``wind-gust`` as rosbag2 sqlite3 ``.db3``. The flights
are deterministic: the same code gives the same numbers. ``sample_logs/README.md`` describes each one.
"""

from __future__ import annotations

import sys
from pathlib import Path

from replay.cli import main as replay

HERE = Path(__file__).resolve().parent

# (scenario, output file, extra arguments). imu and wrench_cmd stay at the 1 kHz control rate (what a replay needs);
# the other streams are logged at 200 Hz and the chunks compressed, so that all of them together stay under 15 MB.
SMALL = ["--log-rate", "200"]
SAMPLES: list[tuple[str, str, list[str]]] = [
    ("exp1-4dof", "exp1-4dof.mcap", [*SMALL, "--compress"]),
    ("exp2-pulley", "exp2-pulley.mcap", [*SMALL, "--compress"]),
    ("exp3-cargo", "exp3-cargo.mcap", [*SMALL, "--compress"]),
    ("ident-excitation", "ident-excitation.mcap", [*SMALL, "--compress"]),
    ("wind-gust", "wind-gust.mcap", [*SMALL, "--compress"]),
    ("exp2-pulley", "exp2-pulley.bag", [*SMALL, "--compress"]),  # ROS 1, lz4 chunks
    ("wind-gust", "wind-gust-2s.db3", [*SMALL, "--duration", "2"]),  # rosbag2 sqlite3 (uncompressed): a 2 s clip
]


def make(directory: Path = HERE) -> list[Path]:
    out = []
    for scenario, name, extra in SAMPLES:
        path = directory / name
        args = ["simulate", scenario, "-o", str(path), "--seed", "0", *extra]
        if replay(args) != 0:
            raise SystemExit(f"failed: palletrone-replay {' '.join(args)}")
        out.append(path)
    return out


if __name__ == "__main__":
    paths = make(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)
    total = sum(p.stat().st_size for p in paths)
    print(f"{len(paths)} files, {total / 1e6:.1f} MB")
