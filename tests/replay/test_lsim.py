"""replay.lsim.lsim_foh against scipy.signal.lsim (the reference: the same method in scipy's own Python loop)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from replay.analysis import horizontal_loop
from replay.lsim import lsim_foh
from replay.params import load_profile


def _scipy(num: np.ndarray, den: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    _, y, _ = signal.lsim((num, den), u, np.arange(len(u)) * dt)
    return np.asarray(y, dtype=float)


@pytest.mark.parametrize("mass_ratio", [0.9, 1.0, 1.3])
def test_eq10_loop_matches_scipy(mass_ratio: float) -> None:
    # the 20-state G_h of Eq. (10) (the model ident.admittance drives with the measured force), 100 Hz, a random walk
    p = load_profile("paper")
    loop = horizontal_loop(p, m=p.nominal.mass * mass_ratio, derivative_cutoff=p.pid.derivative_cutoff)
    u = np.cumsum(np.random.default_rng(1).normal(size=3000)) * 0.1
    ref = _scipy(loop.G_h.num, loop.G_h.den, u, 0.01)
    got = lsim_foh(loop.G_h.num, loop.G_h.den, u, 0.01)
    assert np.max(np.abs(got - ref)) <= 1e-9 * np.max(np.abs(ref))


def test_first_order_lag_by_hand() -> None:
    # 1/(tau s + 1) driven by a ramp u = t from rest: y(t) = t - tau (1 - exp(-t/tau)) exactly (linear input is exact)
    tau, dt = 0.2, 0.01
    t = np.arange(500) * dt
    got = lsim_foh([1.0], [tau, 1.0], t, dt)
    np.testing.assert_allclose(got, t - tau * (1.0 - np.exp(-t / tau)), atol=1e-12)


def test_direct_feedthrough_and_static_gain() -> None:
    u = np.sin(np.arange(200) * 0.05)
    np.testing.assert_allclose(lsim_foh([2.0], [1.0], u, 0.01), 2.0 * u)
    num, den = [1.0, 3.0], [1.0, 5.0]  # (s + 3)/(s + 5): a feed-through of 1
    np.testing.assert_allclose(lsim_foh(num, den, u, 0.01), _scipy(np.array(num), np.array(den), u, 0.01),
                               atol=1e-12)
