"""Every block's step() loop equals its vectorized run() (scipy.signal.lfilter) to 1e-12, with the same coefficients."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from scipy.signal import lfilter

from replay.blocks.admittance import AdmittanceBlock
from replay.blocks.dob import RotationalDob, TranslationalDob
from replay.blocks.lti import LinearFilter, deadzone, discretize, lowpass_tf, pid_tf
from replay.blocks.pid import RotationalCascade, TranslationalCascade
from replay.errors import ParameterError
from replay.params import Params, apply_overrides

N = 1500
TOL = 1e-12


def _loop(block: Any, u: np.ndarray, state: Any) -> np.ndarray:
    out = []
    for row in u:
        state, y = block.step(state, row)
        out.append(y)
    return np.array(out)


def _profiles(paper: Params, lab: Params) -> list[Params]:
    return [
        paper,
        lab,
        apply_overrides(paper, ["loop.discretization=zoh"]),
        apply_overrides(lab, ["loop.discretization=backward_euler"]),
    ]


def _signals(rng: np.random.Generator, k: int, scale: float = 1.0) -> np.ndarray:
    """Random-walk plus steps: rich enough to excite every mode."""
    return scale * (np.cumsum(rng.normal(size=(N, k)), axis=0) * 0.05 + rng.normal(size=(N, k)))


BUILDERS: dict[str, tuple[Callable[[Params], Any], Callable[[np.random.Generator], np.ndarray]]] = {
    "translational_dob": (
        TranslationalDob.from_params,
        lambda r: np.hstack([_signals(r, 3) + np.array([0, 0, -9.8]), _signals(r, 3, 10.0) + np.array([0, 0, -75.0])]),
    ),
    "rotational_dob": (RotationalDob.from_params, lambda r: np.hstack([_signals(r, 3, 0.1), _signals(r, 3)])),
    "admittance": (
        AdmittanceBlock.from_params,
        lambda r: np.hstack([_signals(r, 4, 8.0), np.cumsum(r.normal(size=(N, 1)), axis=0) * 0.05]),
    ),
    "translational_cascade": (
        TranslationalCascade.from_params,
        lambda r: np.hstack([_signals(r, 9, 0.3), _signals(r, 3, 0.05)]),
    ),
    "rotational_cascade": (RotationalCascade.from_params, lambda r: _signals(r, 7, 0.1)),
}


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_step_loop_equals_vectorized_run(name: str, paper: Params, lab: Params) -> None:
    build, make_input = BUILDERS[name]
    for params in _profiles(paper, lab):
        block = build(params)
        u = make_input(np.random.default_rng(7))
        y_run = block.run(u)
        y_step = _loop(block, u, block.initial_state())
        scale = max(1.0, float(np.max(np.abs(y_run))))
        assert y_run.shape == y_step.shape
        np.testing.assert_allclose(y_step, y_run, rtol=0, atol=TOL * scale, err_msg=f"{name} / {params.profile}")


def test_admittance_deadzone_and_yaw_rotation_are_in_both_paths(lab: Params) -> None:
    block = AdmittanceBlock.from_params(lab)
    u = np.zeros((400, 5))
    u[:, 0] = 3.0  # below the 4 N dead-zone: no motion (lab-controller.md)
    u[:, 2] = 10.0  # 5 N beyond the 5 N vertical dead-zone
    u[:, 4] = np.pi / 2  # heading east: body x is world y
    y = block.run(u, block.initial_state((1.0, 2.0, -1.0, 0.3)))
    np.testing.assert_allclose(y[:, 0:2], [[1.0, 2.0]] * 400, atol=1e-12)
    v_z = y[-1, 6]
    assert v_z == pytest.approx(5.0 / 30.0, rel=0.02)  # (10 - 5) N / D_z after ~2 s >> M/D = 17 ms
    assert y[0, 2] == pytest.approx(-1.0, abs=1e-3)  # starts at the origin given
    u2 = u.copy()
    u2[:, 0] = 4.0 + 2.0  # 2 N beyond the dead-zone along body x
    y2 = block.run(u2)
    assert y2[-1, 4] == pytest.approx(0.0, abs=1e-9) and y2[-1, 5] == pytest.approx(2.0 / 20.0, rel=0.02)
    np.testing.assert_allclose(_loop(block, u2, block.initial_state()), y2, atol=1e-12)


def test_pid_output_clamp_is_identical_in_both_paths(paper: Params) -> None:
    p = apply_overrides(paper, ["pid.position.horizontal.limit=0.2"])
    block = TranslationalCascade.from_params(p).position
    e = np.random.default_rng(3).normal(size=(600, 3))
    y = block.run(e)
    assert np.max(np.abs(y[:, :2])) == pytest.approx(0.2)
    # round-off only: at the 1 kHz control rate the unclamped vertical channel reaches ~70 (derivative of white
    # noise), where 1e-12 absolute is below double precision, so the tolerance is 1e-12 of the signal's scale
    np.testing.assert_allclose(_loop(block, e, block.initial_state()), y, rtol=0, atol=1e-12 * np.max(np.abs(y)))


def test_tustin_and_euler_coefficients_of_first_order_q() -> None:
    # Reference: hand discretization of Q = wc/(s + wc).
    # Tustin s = 2/T (z-1)/(z+1): b = wcT/(wcT+2) [1, 1], a = [1, (wcT-2)/(wcT+2)].
    # Forward Euler s = (z-1)/T:  b = [0, wcT],            a = [1, wcT - 1].
    wc, T = 15.0, 0.005
    b, a = discretize([lowpass_tf(wc, 1)[0]], lowpass_tf(wc, 1)[1], T, "tustin")
    np.testing.assert_allclose(b[0], [wc * T / (wc * T + 2)] * 2, rtol=1e-13)
    np.testing.assert_allclose(a, [1, (wc * T - 2) / (wc * T + 2)], rtol=1e-13)
    b, a = discretize([lowpass_tf(wc, 1)[0]], lowpass_tf(wc, 1)[1], T, "euler")
    np.testing.assert_allclose(b[0], [0, wc * T], atol=1e-15)
    np.testing.assert_allclose(a, [1, wc * T - 1], rtol=1e-13)


def test_pid_tf_is_table_one_form() -> None:
    # (D s^2 + P s + I)/s with an ideal derivative; the filtered one tends to it as wd -> inf.
    num, den = pid_tf(0.7, 4.0, 0.01, np.inf)
    np.testing.assert_allclose(num, [0.7, 4.0, 0.01])
    np.testing.assert_allclose(den, [1.0, 0.0])
    num_f, den_f = pid_tf(0.7, 4.0, 0.01, 1e6)
    s = 2j
    assert np.polyval(num_f, s) / np.polyval(den_f, s) == pytest.approx(np.polyval(num, s) / np.polyval(den, s), 1e-5)


def test_run_in_pieces_equals_whole_run(paper: Params) -> None:
    f = TranslationalDob.from_params(paper).filter
    u = np.random.default_rng(1).normal(size=(500, 6))
    y1, z1 = f.run_with_state(u[:200])
    y2 = f.run(u[200:], z1)
    np.testing.assert_allclose(np.vstack([y1, y2]), f.run(u), atol=1e-12)


def test_linear_filter_matches_plain_lfilter() -> None:
    num, den = lowpass_tf(4.7, 2)
    filt = LinearFilter.diagonal([(num, den)], 0.005, "tustin")
    b, a = discretize([num], den, 0.005, "tustin")
    x = np.random.default_rng(2).normal(size=(300, 1))
    np.testing.assert_allclose(filt.run(x)[:, 0], lfilter(b[0], a, x[:, 0]), rtol=0, atol=1e-15)


def test_unstable_discretization_and_improper_tf_are_rejected(paper: Params) -> None:
    # Forward Euler of 1/(M s + D) has its pole at 1 - D T / M = 1 - 16 * 0.005 / 0.001 = -79.
    p = apply_overrides(paper, ["loop.discretization=euler", "admittance.horizontal.M=0.001"])
    with pytest.raises(ParameterError, match="admittance channel 0: discretized filter is unstable"):
        AdmittanceBlock.from_params(p)
    with pytest.raises(ParameterError, match="improper"):
        discretize([[1.0, 0.0, 0.0]], [1.0, 1.0], 0.01, "tustin")


def test_deadzone_is_continuous() -> None:
    np.testing.assert_allclose(deadzone([-6.0, -4.0, 0.0, 3.9, 4.0, 5.5], 4.0), [-2.0, 0.0, 0.0, 0.0, 0.0, 1.5])


def test_admittance_in_pieces_equals_whole_run(paper: Params) -> None:
    adm = AdmittanceBlock.from_params(apply_overrides(paper, ["admittance.horizontal.deadzone=0.5"]))
    u = np.random.default_rng(3).normal(size=(700, 5)) * [5.0, 5.0, 5.0, 1.0, 0.5]
    s0 = adm.initial_state((1.0, -2.0, 0.5, 0.3))
    y1, s1 = adm.run_with_state(u[:333], s0)
    y2, _ = adm.run_with_state(u[333:], s1)
    np.testing.assert_allclose(np.vstack([y1, y2]), adm.run(u, s0), rtol=0, atol=1e-12)
