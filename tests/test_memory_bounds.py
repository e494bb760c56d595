"""Memory bounds (issue 12, item 13), on a 60 s 1 kHz flight so that the test stays fast.

Each command runs in a new Python process that imports this checkout's code (``PYTHONPATH``), first imports what
the command needs and loads its compiled loops (numba's cache), then resets its peak RSS (``/proc/self/clear_refs``)
and runs the command: what is measured is the growth of the peak over that warmed-up process, so neither the
imports (~0.35 GB, LLVM among them) nor the machine's library builds are counted.

The bounds sit between today's code and the code before this work, measured on the project's 2-core VM
(2026-12-17, 60 s of ``exp3-cargo``, every stream at 1 kHz):

* ``palletrone-replay simulate exp3-cargo --duration 60 -o F.mcap``: growth 63 MiB, 279 MiB before (the MCAP writer
  held every message twice, as rows and as bytes, beside the simulation and the log) -> bound 150 MiB;
* ``palletrone-review F.mcap`` on that file (and on ``bench_review.py``'s 60 s flight): growth 144-162 MiB (8 runs),
  185-193 MiB before (the raw streams queued unflushed in Rerun, the loader's decoded parts beside the joined
  arrays, the comparison and the identification at once) -> bound 175 MiB. On the 10-minute flight the same change
  is 1916 -> ~1370 MiB (``benchmarks/bench_review.py``). 2026-12-21: the review gained the best post-flight
  estimate (``ident.best``: zero-phase, its residual and the actuators' dynamics, issue 15) and grew to 180 MiB on
  this test (the 10-minute review's peak stayed at 1205-1235 MiB, the code before this stop's 1223-1264 MiB,
  alternating) -> bound 195 MiB.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
SECONDS = 60
SIMULATE_GROWTH_MIB = 150.0
REVIEW_GROWTH_MIB = 195.0

# measures the command after its imports: the peak RSS reset once warmed up, VmHWM read at the end
_MEASURE = r"""
import json, resource, sys

def kib(key):
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux

base = kib("VmRSS")
try:
    with open("/proc/self/clear_refs", "w", encoding="ascii") as f:
        f.write("5")  # the peak RSS from here on
except OSError:
    pass  # the peak then includes the imports' (at least the base): the bound is only harder to meet
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "growth_mib": (kib("VmHWM") - base) / 1024}))
"""

_SIMULATE = r"""
from replay.cli import main
from replay import fastsim
from palletrone_logs.writers import _typestore
fastsim.warm_up()  # the compiled loop loaded
_typestore(False)  # rosbags' message types
""" + _MEASURE

_REVIEW = r"""
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot  # the FRF plot's
import ident.cli, ident.compare
from ident.estimators import warm_up
from dashboards.cli import main
warm_up()  # the comparison's compiled loops loaded
""" + _MEASURE


def _run(code: str, args: list[str], tmp: Path) -> dict[str, Any]:
    script = tmp / "measure.py"
    script.write_text(code, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # this checkout's code, ahead of the editable install
    res = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, env=env,
                         timeout=180, check=False, cwd=tmp)
    assert res.returncode == 0, res.stderr[-2000:]
    out: dict[str, Any] = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["rc"] == 0, res.stderr[-2000:]
    return out


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """``palletrone-replay simulate`` of 60 s to MCAP in a new process: the file and the measurement."""
    tmp = tmp_path_factory.mktemp("memory")
    out = tmp / "flight.mcap"
    got = _run(_SIMULATE, ["simulate", "exp3-cargo", "--duration", str(SECONDS), "-o", str(out)], tmp)
    assert out.is_file()
    return out, got


def test_simulate_to_mcap_stays_within_its_memory_bound(simulated: tuple[Path, dict[str, Any]]) -> None:
    _path, got = simulated
    assert got["growth_mib"] <= SIMULATE_GROWTH_MIB, (
        f"simulate {SECONDS} s to MCAP grew the peak RSS by {got['growth_mib']:.0f} MiB "
        f"(bound {SIMULATE_GROWTH_MIB:g})")


def test_review_stays_within_its_memory_bound(simulated: tuple[Path, dict[str, Any]]) -> None:
    path, _ = simulated
    got = _run(_REVIEW, [str(path), "-o", str(path.with_suffix(".rrd")), "--no-progress"], path.parent)
    assert path.with_suffix(".rrd").is_file()
    assert got["growth_mib"] <= REVIEW_GROWTH_MIB, (
        f"the review of {SECONDS} s grew the peak RSS by {got['growth_mib']:.0f} MiB (bound {REVIEW_GROWTH_MIB:g})")
