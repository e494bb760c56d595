"""Empirical FRF (H1, Welch, coherence) beside the Eq. (10)-(11) model, and the pHRI fidelity figure."""

from __future__ import annotations

import numpy as np
import pytest

from ident.frf import frequency_response
from palletrone_logs import load
from palletrone_logs.samples import sample_path
from replay.params import load_profile
from replay.sim import simulate
from replay.simlog import to_flight_log

PAPER = load_profile("paper")


@pytest.fixture(scope="module")
def multisine_log():  # type: ignore[no-untyped-def]
    """40 s of a seeded multisine push along x (0.05-3 Hz) on the closed loop, ideal sensors (no pose latency)."""
    rng = np.random.default_rng(4)
    n = 40_000
    t = np.arange(n) * PAPER.loop.dt
    freqs, phases = np.linspace(0.05, 3.0, 40), rng.uniform(0, 2 * np.pi, 40)
    human = np.zeros((n, 6))
    human[:, 0] = np.sum(0.6 * np.sin(2 * np.pi * freqs[:, None] * t[None, :] + phases[:, None]), axis=0)
    return to_flight_log(simulate(PAPER, 40.0, human=human, ideal_sensors=True, seed=1), PAPER)


def test_frf_matches_the_model_where_coherent(multisine_log) -> None:  # type: ignore[no-untyped-def]
    out = frequency_response(multisine_log, PAPER, 7.635)
    fid = out["fidelity"]
    assert fid["band_hz"][0] < 0.2 and fid["band_hz"][1] > 2.5 and fid["points"] >= 15
    # the model A_h(s) of Eq. (10) has no actuator lags: within ~1 dB and ~6 degrees RMS of the simulated loop
    assert fid["model_mag_dev_db_rms"] < 1.5 and fid["model_phase_dev_deg_rms"] < 10.0
    # the flight's own signals, not truth: the best post-flight estimate before its low-pass (ident.best.best_input)
    assert "post-flight residual m f - F_p" in out["input"] and "position" in out


def test_fidelity_needs_excitation() -> None:
    # a quiet hover (nobody pushes, nothing pulls): no input to measure a response to
    hover = to_flight_log(simulate(PAPER, 20.0, human=np.zeros((20_000, 6)), seed=2), PAPER)
    out = frequency_response(hover, PAPER, 7.635)
    assert out["fidelity"]["points"] == 0 and "not enough excitation" in out["fidelity"]["note"]


def test_the_input_is_whatever_force_the_dynamics_reveal() -> None:
    # exp2-pulley: no person, a 1 kg weight on a tether pulls along +x (9.4 N while it hangs). Without truth, nothing
    # tells a pull at the CoM from a push at the handle along x (the DOB cannot either): the tether is the input
    out = frequency_response(load(sample_path("exp2-pulley.mcap")), PAPER, 7.635)
    assert "post-flight residual m f - F_p" in out["input"] and out["fidelity"]["points"] > 0
