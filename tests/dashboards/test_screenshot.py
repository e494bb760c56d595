"""``palletrone-review --screenshot``: the review rendered by the web viewer in a real (headless) Chromium.

Needs Debian's ``chromium`` (``.ci/run`` installs it). The PNG must show the Review blueprint drawn: the 3D pane (left
half) and the time-series panes (right half) must not be blank — a blank or still-loading page is one flat colour.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from dashboards.cli import main


def _colourful(region: np.ndarray) -> float:
    """Fraction of pixels that are clearly coloured (saturation > 0.35 and not dark): drawn lines, paths, arrows."""
    rgb = region[..., :3].astype(float)
    mx, mn = rgb.max(axis=-1), rgb.min(axis=-1)
    sat = np.where(mx > 0, (mx - mn) / np.maximum(mx, 1e-9), 0.0)
    return float(np.mean((sat > 0.35) & (mx > 0.3)))


SCREENSHOT_BOUND_S = 90.0
"""The screenshot alone (the recording written): issue 19 asks for <= 60 s on 2 cores; measured here 25-45 s on 2
cores with load ~2-3 and up to 78 s at load ~5 (other jobs' benchmarks sharing them). Before the fixed 3D eye it took
2.5-3 min."""


def test_screenshot_in_headless_chromium(sim_flight, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if shutil.which("chromium") is None and not Path("/usr/bin/chromium").is_file():
        pytest.fail("this test needs Debian's chromium at /usr/bin/chromium: .ci/run installs it "
                    "(apt-get install -y chromium)")
    import matplotlib.image as mpimg

    from dashboards import viewer

    took: list[float] = []
    real = viewer.screenshot

    def timed(*args: object, **kwargs: object) -> Path:
        t0 = time.monotonic()
        try:
            return real(*args, **kwargs)  # type: ignore[arg-type]
        finally:
            took.append(time.monotonic() - t0)

    monkeypatch.setattr(viewer, "screenshot", timed)
    path, _ = sim_flight
    png = tmp_path / "review.png"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([str(path), "-o", str(tmp_path / "r.rrd"), "--screenshot", str(png), "--no-progress",
                     "--no-compare"]) == 0
    assert len(took) == 1
    assert took[0] <= SCREENSHOT_BOUND_S, f"the screenshot took {took[0]:.0f} s (load {os.getloadavg()})"
    img = mpimg.imread(png)  # (H, W, 3|4) float in [0, 1]
    assert img.shape[:2] == (900, 1600)
    h, w = img.shape[:2]
    body = img[int(0.1 * h):int(0.9 * h)]  # below the top bar and tabs, above the time panel
    scene, plots = body[:, : int(0.48 * w)], body[:, int(0.52 * w):]
    # the 3D pane: the grid and paths give it structure, the trajectories and arrows colour
    assert float(scene[..., :3].std()) > 0.02, "3D pane is blank"
    assert _colourful(scene) > 0.002, "3D pane shows no trajectory or vehicle"
    # the time-series panes: each third of the right half has coloured curves
    for i in range(3):
        third = plots[i * plots.shape[0] // 3:(i + 1) * plots.shape[0] // 3]
        assert _colourful(third) > 0.002, f"time-series pane {i + 1} of 3 is blank"
    # and the page is not the loading screen (one flat colour with a line of text)
    assert float(img[..., :3].std()) > 0.05
