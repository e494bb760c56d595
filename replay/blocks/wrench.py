"""pHRI wrench estimator, Eq. (8): the human wrench from the two DOB estimates."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["phri_wrench"]


def phri_wrench(e_f_hat: ArrayLike, e_t_hat: ArrayLike, handle_arm: float) -> NDArray[np.float64]:
    """Estimated pHRI wrench ``W_hat = (f_ho,x, f_ho,y, f_ho,z, e_t,z)`` (Eq. 8).

    Parameters
    ----------
    e_f_hat : ndarray (..., 3), N, body FRD
        Translational DOB estimate.
    e_t_hat : ndarray (..., 3), N m, body FRD
        Rotational DOB estimate.
    handle_arm : float, m
        ``x_h - x_c``: body-x distance from the CoM to the handle.

    Returns
    -------
    ndarray (..., 4): forces in N (body FRD, +z = pushing down) and the lumped yaw torque in N m.
    The vertical force comes from the pitch torque (Eq. 3: ``e_t,y ~ -(x_h - x_c) f_ho,z``), which is blind to the
    static cargo weight that biases ``e_f,z`` (Eq. 7).
    """
    ef = np.asarray(e_f_hat, dtype=float)
    et = np.asarray(e_t_hat, dtype=float)
    return np.stack(
        [
            ef[..., 0],  # Eq. (8) f_x = e_f,x
            ef[..., 1],  # Eq. (8) f_y = e_f,y
            -et[..., 1] / handle_arm,  # Eq. (8) f_z = -e_t,y / (x_h - x_c)
            et[..., 2],  # Eq. (8) yaw = e_t,z
        ],
        axis=-1,
    )
