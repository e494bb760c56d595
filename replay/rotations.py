"""Rotation helpers. World NED, body FRD, ZYX Euler angles (roll phi, pitch theta, yaw psi).

``R`` always denotes G_R_B: it maps body-frame vectors into the world frame (Eq. 1).
Quaternions are scalar-first ``(w, x, y, z)`` and represent the same rotation.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "cross_rows",
    "euler_from_matrix",
    "matrix_from_euler",
    "matrix_from_quat",
    "quat_multiply",
    "rotate_yaw",
    "wrap_angle",
]

FloatArray = NDArray[np.float64]


def cross_rows(a: FloatArray, b: FloatArray, out: FloatArray | None = None,
               components: tuple[int, ...] = (0, 1, 2)) -> FloatArray:
    """``np.cross(a, b)[:, components]`` of (n, 3) rows (or one (3,) against (n, 3)), in their one frame and the
    product of their units, to the bit (its products and differences, in its order), with (n,) temporaries instead
    of its (n, 3) ones; into ``out`` (n, len(components)) when given."""
    shape = np.broadcast_shapes(np.shape(a), np.shape(b))[:-1]
    res = np.empty((*shape, len(components))) if out is None else out
    for i, c in enumerate(components):  # cp_c = a_p b_q - a_q b_p
        p, q = (c + 1) % 3, (c + 2) % 3
        np.multiply(a[..., p], b[..., q], out=res[..., i])
        res[..., i] -= a[..., q] * b[..., p]
    return res


def wrap_angle(a: ArrayLike) -> FloatArray:
    """Wrap angles (rad) to [-pi, pi)."""
    out: FloatArray = (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi
    return out


def matrix_from_quat(q: ArrayLike) -> FloatArray:
    """G_R_B from a unit quaternion ``q`` (..., 4) scalar-first; returns (..., 3, 3)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_from_euler(euler: ArrayLike) -> FloatArray:
    """G_R_B = Rz(psi) Ry(theta) Rx(phi) from ``euler`` (..., 3) = (phi, theta, psi) rad; returns (..., 3, 3)."""
    phi, th, psi = np.moveaxis(np.asarray(euler, dtype=float), -1, 0)
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    return np.stack(
        [
            np.stack([cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf], -1),
            np.stack([sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf], -1),
            np.stack([-st, ct * sf, ct * cf], -1),
        ],
        -2,
    )


def euler_from_matrix(R: ArrayLike) -> FloatArray:
    """(phi, theta, psi) rad, shape (..., 3), from G_R_B (..., 3, 3)."""
    Ra = np.asarray(R, dtype=float)
    phi = np.arctan2(Ra[..., 2, 1], Ra[..., 2, 2])
    th = -np.arcsin(np.clip(Ra[..., 2, 0], -1.0, 1.0))
    psi = np.arctan2(Ra[..., 1, 0], Ra[..., 0, 0])
    return np.stack([phi, th, psi], -1)


def quat_multiply(p: ArrayLike, q: ArrayLike) -> FloatArray:
    """Hamilton product p * q of scalar-first quaternions (..., 4)."""
    pw, px, py, pz = np.moveaxis(np.asarray(p, dtype=float), -1, 0)
    qw, qx, qy, qz = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        -1,
    )


def rotate_yaw(v_xy: ArrayLike, psi: ArrayLike) -> FloatArray:
    """Rotate horizontal body components ``v_xy`` (..., 2) into the world by yaw ``psi`` (...,) rad: Rz(psi) v."""
    v = np.asarray(v_xy, dtype=float)
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)
