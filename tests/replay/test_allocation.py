"""Control allocation: W = A u with u_i = (F_i sin theta_i, F_i cos theta_i)."""

from __future__ import annotations

import numpy as np
import pytest

from replay.blocks.allocation import Allocator, allocation_matrix
from replay.params import Params, apply_overrides


def test_forward_of_inverse_is_identity_inside_limits(paper: Params) -> None:
    alloc = Allocator.from_geometry(paper.vehicle.rotors)
    rng = np.random.default_rng(0)
    n = 500
    W = np.column_stack(
        [
            rng.uniform(-10, 10, n),
            rng.uniform(-10, 10, n),
            -paper.nominal.mass * 9.80665 + rng.uniform(-20, 20, n),
            rng.uniform(-2, 2, (n, 3)),
        ]
    )
    res = alloc.inverse(W)
    assert res.thrust.shape == res.tilt.shape == (n, 4) and res.saturated.shape == (n,)
    assert not res.saturated.any()
    np.testing.assert_allclose(alloc.forward(res.thrust, res.tilt), W, rtol=0, atol=1e-10)


@pytest.mark.parametrize("mass", [7.635, 7.635 * 1.5, 12.0])
def test_hover_thrust_sums_to_weight(paper: Params, mass: float) -> None:
    alloc = Allocator.from_geometry(paper.vehicle.rotors)
    res = alloc.inverse([0.0, 0.0, -mass * 9.80665, 0.0, 0.0, 0.0])  # hover: F_z = -m g in FRD
    assert res.thrust.sum() == pytest.approx(mass * 9.80665, rel=1e-12)
    np.testing.assert_allclose(res.thrust, mass * 9.80665 / 4, rtol=1e-12)  # symmetric X frame
    np.testing.assert_allclose(res.tilt, 0.0, atol=1e-12)


def test_saturation_is_reported_per_sample(paper: Params) -> None:
    alloc = Allocator.from_geometry(paper.vehicle.rotors)
    W = np.array(
        [
            [0.0, 0.0, -70.0, 0.0, 0.0, 0.0],  # fine
            [0.0, 0.0, -4 * 60.0, 0.0, 0.0, 0.0],  # 60 N per rotor > 50 N
            [60.0, 0.0, -70.0, 0.0, 0.0, 0.0],  # needs tilts beyond 0.6 rad
            [0.0, 0.0, 30.0, 0.0, 0.0, 0.0],  # downward thrust: tilt beyond the limit
        ]
    )
    res = alloc.inverse(W)
    np.testing.assert_array_equal(res.saturated, [False, True, True, True])
    assert res.thrust_saturated[1].all() and not res.tilt_saturated[1].any()
    assert res.tilt_saturated[2].any() and np.max(np.abs(res.tilt)) <= paper.vehicle.rotors.servo_limit
    assert np.max(res.thrust) <= paper.vehicle.rotors.thrust_max
    assert res.thrust_raw[1] == pytest.approx([60.0] * 4)


def test_geometry_of_the_matrix(paper: Params) -> None:
    A = allocation_matrix(paper.vehicle.rotors)
    assert A.shape == (6, 8) and np.linalg.matrix_rank(A) == 6
    r = paper.vehicle.rotors
    # u_i,2 (vertical part) of rotor 1 at 45 deg: force -e_z, torque p x (-e_z) + spin xi (-e_z)
    c = r.r_arm / np.sqrt(2)
    np.testing.assert_allclose(A[:, 1], [0, 0, -1, -c, c, -r.xi], atol=1e-15)
    # drag torques of equal vertical thrusts cancel with alternating spins
    assert A[5, 1::2].sum() == pytest.approx(0.0, abs=1e-15)
    # tilting every rotor positively about its arm gives pure yaw torque r_arm per newton (plus no net force)
    W = Allocator.from_geometry(r).forward([10.0] * 4, [0.1] * 4)
    assert W[5] == pytest.approx(4 * 10 * np.sin(0.1) * r.r_arm)
    np.testing.assert_allclose(W[:2], 0.0, atol=1e-12)


def test_l_servo_does_not_change_the_map(paper: Params) -> None:
    other = apply_overrides(paper, ["vehicle.rotors.l_servo=0.2"])
    np.testing.assert_array_equal(allocation_matrix(paper.vehicle.rotors), allocation_matrix(other.vehicle.rotors))


@pytest.mark.parametrize("block_rows", [16384, 999])  # one piece, and pieces with a short last one
def test_applied_wrench_equals_forward_of_inverse_with_and_without_saturation(
    paper: Params, block_rows: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    from replay.blocks import allocation

    monkeypatch.setattr(allocation, "BLOCK_ROWS", block_rows)
    alloc = Allocator.from_geometry(paper.vehicle.rotors)
    rng = np.random.default_rng(1)
    n = 4000
    W = np.column_stack(  # wide enough that ~half the rows saturate a thrust or a tilt
        [rng.uniform(-40, 40, n), rng.uniform(-40, 40, n), rng.uniform(-220, -20, n), rng.uniform(-6, 6, (n, 3))]
    )
    W[:4] = [[0.0, 0.0, -70.0, 0.0, 0.0, 0.0], [0.0, 0.0, -240.0, 0.0, 0.0, 0.0],
             [60.0, 0.0, -70.0, 0.0, 0.0, 0.0], [0.0, 0.0, 30.0, 0.0, 0.0, 0.0]]  # fmt: skip
    res = alloc.inverse(W)
    assert 0.2 < res.saturated.mean() < 0.8  # both routes taken
    np.testing.assert_allclose(alloc.applied_wrench(W), alloc.applied(res), rtol=0, atol=1e-12)
    np.testing.assert_allclose(alloc.applied_wrench(W[0]), alloc.applied(alloc.inverse(W[0])), rtol=0, atol=1e-12)
