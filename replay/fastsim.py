"""The closed loop of :mod:`replay.sim` compiled with numba: same plant, controller, sensors, cargo events, external
force and pulley, at ~0.5 µs per control sample instead of ~1 ms.

Nothing here holds a gain or a coefficient. :func:`kernel_inputs` reads every number from the objects the Python
reference steps through: the discrete ``b``/``a`` arrays of each block's :class:`~replay.blocks.lti.LinearFilter`
and the initial states the blocks give, PID limits, ``Allocator.A`` / ``A_pinv`` / thrust and tilt limits of the
controller's allocator and of the plant's, the plant's mass, CoM, inertia, handle, biases and lag factors
(``Plant.lag_factors``) per cargo segment (``Plant.reloaded``), and the per-sample inputs and sensor noise of
:class:`~replay.simsetup.SimSetup`. Only the *equations* are written twice (here and in the blocks / plant), in the
same order of operations, so the two engines agree to rounding (~1e-12 relative; the tests hold them to 1e-9).

Differences that are only rounding: ``J^-1`` is applied as a precomputed inverse (the reference calls
``np.linalg.solve``), sums of products run in a fixed order (numpy may use BLAS with FMA), and ``sin``/``cos``/
``atan2`` come from libm (numpy may use SIMD versions). A branch on a compared value (saturation, the pulley
weight landing) could flip if a value sat within rounding of its threshold.

Use it through ``simulate(..., engine="numba")`` (or ``"auto"``); :func:`run_setup` is the entry point.
"""

from __future__ import annotations

import math
import mmap
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np
from numba import njit
from numba.extending import overload
from numpy.typing import NDArray

from replay.blocks.lti import LinearFilter
from replay.controller import nominal_applied_wrench
from replay.plant import Plant
from replay.simsetup import SimResult, SimSetup

__all__ = ["SIGNALS", "kernel_inputs", "run_setup", "warm_up"]

FloatArray = NDArray[np.float64]

SIGNALS: tuple[tuple[str, int], ...] = (
    ("u_tdob", 6),
    ("u_rdob", 6),
    ("e_f_hat", 3),
    ("e_t_hat", 3),
    ("w_hat", 4),
    ("u_admittance", 5),
    ("reference", 8),
    ("u_translational", 12),
    ("y_translational", 9),
    ("u_rotational", 7),
    ("y_rotational", 6),
    ("wrench_cmd", 6),
    ("wrench_applied", 6),
    ("thrust_cmd", 4),
    ("tilt_cmd", 4),
    ("saturated", 1),
    ("position", 3),
    ("velocity", 3),
    ("euler", 3),
    ("omega", 3),
    ("human", 6),
    ("external", 3),
    ("tension", 1),
    ("mass", 1),
    ("com", 3),
    ("thrust", 4),
    ("tilt", 4),
    ("f_imu", 3),
    ("gyro", 3),
    ("meas_euler", 3),
    ("meas_position", 3),
    ("meas_velocity", 3),
)
"""Names and widths of :attr:`SimResult.signals`, in the reference's order (``Controller.step``, then the plant)."""

FRAMES: tuple[tuple[str, int], ...] = (("meas_position", 3), ("meas_velocity", 3))
"""Signals that change once per motion-capture frame (the delayed pose plus that frame's noise): the loop stores
them once per frame, in a (frames, 6) buffer, and they are repeated to every sample on first access."""

DERIVED: frozenset[str] = frozenset(
    {"u_tdob", "u_rdob", "u_admittance", "u_translational", "u_rotational", "human", "mass", "com",
     "w_hat", "wrench_cmd", "external", "gyro", "meas_euler"}
)  # fmt: skip
"""Signals the loop does not store, because the stored ones give them exactly, with the same floating-point
operations in the same order: the blocks' input vectors are concatenations of logged signals (the DOBs see the
wrench applied one sample earlier); ``w_hat`` (Eq. 8) is read off ``e_f_hat`` and ``e_t_hat``, ``wrench_cmd``
(Eq. 4) is ``F* - E_f_hat`` and ``T* - E_t_hat``; ``external`` is the run's input plus the tether's tension along
its direction; ``gyro`` and ``meas_euler`` are the true rate and attitude plus bias and the run's noise; ``human``
is the run's input and ``mass``/``com`` are constant per cargo segment. :func:`run_setup` assembles them on first
access (:class:`_Signals`): a 10-minute run touches ~50 % less memory than one that stored every signal."""

LOGGED: tuple[tuple[str, int], ...] = tuple(
    (name, w) for name, w in SIGNALS if name not in DERIVED and name not in dict(FRAMES)
)



def _offsets() -> tuple[int, ...]:
    out, acc = [], 0
    for _, width in LOGGED:
        out.append(acc)
        acc += width
    return (*out, acc)


# first column of each stored signal in the (n, N_COLUMNS) log buffer (compile-time constants for numba)
(
    O_E_F, O_E_T, O_REF, O_Y_TC, O_Y_RC, O_WAPP, O_THRUST_CMD, O_TILT_CMD, O_SAT, O_POS, O_VEL, O_EULER, O_OMEGA,
    O_TENSION, O_THRUST, O_TILT, O_F_IMU, N_COLUMNS,
) = _offsets()  # fmt: skip

# -- blocks ----------------------------------------------------------------------------------------------------------


def _lf_step(bc: Any, a: Any, z: Any, idx: Any, cnt: Any, u: Any, y: Any) -> None:
    """``LinearFilter.step`` in place: DF-II-T state ``z`` (n_out, L-1), input ``u`` (n_in,), output ``y``.

    Output ``j`` has ``cnt[j]`` inputs with a nonzero numerator, ``idx[j, c]``, whose coefficients are
    ``bc[j, c]`` (= ``b[j, idx[j, c]]``): the products left out are exact zeros, so the sums equal the dense ones.

    Two layouts, told apart by ``bc``'s number of dimensions when the loop is compiled (so the loop holds only the
    code its filters need): (n_out, n_in, L) for any filter, stepped by loops over the inputs and the order; and,
    when no output has more than two nonzero numerators and the order is 1 or 2 (every filter of the controller),
    (n_out, 2 L) with ``bc[j, c L + m]``, written out for those shapes so the compiler unrolls it (a slot an output
    does not need repeats its first input with coefficients 0). Only compiled code calls this (numba overload)."""
    raise NotImplementedError("_lf_step is compiled into the closed loop; LinearFilter.step is the Python one")


@overload(_lf_step, inline="always", jit_options={"error_model": "numpy"})
def _lf_step_impl(bc: Any, a: Any, z: Any, idx: Any, cnt: Any, u: Any, y: Any) -> Any:
    if bc.ndim == 2:

        def unrolled(bc: Any, a: Any, z: Any, idx: Any, cnt: Any, u: Any, y: Any) -> None:
            n_out, L = bc.shape[0], bc.shape[1] // 2
            if L == 2:
                for j in range(n_out):
                    u0, u1 = u[idx[j, 0]], u[idx[j, 1]]
                    acc = bc[j, 0] * u0 + bc[j, 2] * u1 + z[j, 0]
                    y[j] = acc
                    z[j, 0] = bc[j, 1] * u0 + bc[j, 3] * u1 - a[j, 1] * acc
            else:  # L == 3
                for j in range(n_out):
                    u0, u1 = u[idx[j, 0]], u[idx[j, 1]]
                    acc = bc[j, 0] * u0 + bc[j, 3] * u1 + z[j, 0]
                    y[j] = acc
                    z[j, 0] = bc[j, 1] * u0 + bc[j, 4] * u1 - a[j, 1] * acc + z[j, 1]
                    z[j, 1] = bc[j, 2] * u0 + bc[j, 5] * u1 - a[j, 2] * acc

        return unrolled

    def general(bc: Any, a: Any, z: Any, idx: Any, cnt: Any, u: Any, y: Any) -> None:
        n_out, L = bc.shape[0], bc.shape[2]
        for j in range(n_out):
            nj = cnt[j]
            acc = 0.0
            for c in range(nj):
                acc += bc[j, c, 0] * u[idx[j, c]]
            if L > 1:
                acc += z[j, 0]
            y[j] = acc
            for m in range(L - 1):
                s = 0.0
                for c in range(nj):
                    s += bc[j, c, m + 1] * u[idx[j, c]]
                s = s - a[j, m + 1] * acc
                if m + 1 < L - 1:
                    s += z[j, m + 1]
                z[j, m] = s

    return general


@njit(cache=True, error_model="numpy", inline="always")
def _clip(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


@njit(cache=True, error_model="numpy", inline="always")
def _pid_step(bc: Any, a: Any, z: Any, idx: Any, cnt: Any, limit: Any, e: Any, y: Any) -> None:
    """``PidBlock.step``: filter, then clamp to ``+-limit`` (the state sees the unclamped output)."""
    _lf_step(bc, a, z, idx, cnt, e, y)
    for j in range(y.shape[0]):
        y[j] = _clip(y[j], -limit[j], limit[j])


@njit(cache=True, error_model="numpy", inline="always")
def _deadzone(x: float, width: float) -> float:
    sgn = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0 * x)
    return sgn * max(abs(x) - width, 0.0)


@njit(cache=True, error_model="numpy", inline="always")
def _wrap(a: float) -> float:
    """``wrap_angle``: ``(a + pi) % 2 pi - pi`` with numpy's remainder. Within one period either side the remainder
    is ``r`` or ``r -+ 2 pi`` exactly as numpy computes it (``fmod`` is exact there); else the general ``%``."""
    two_pi = 2.0 * np.pi
    r = a + np.pi
    if 0.0 <= r < two_pi:
        m = r
    elif two_pi <= r < 2.0 * two_pi:
        m = r - two_pi
    elif -two_pi < r < 0.0:
        m = r + two_pi
    else:
        m = r % two_pi
    return m - np.pi


@njit(cache=True, error_model="numpy", inline="always")
def _forward(A: Any, thrust: Any, tilt: Any) -> Any:
    """``Allocator.forward``: ``W = A u``, ``u = (F_i sin theta_i, F_i cos theta_i)``; returns W as a 6-tuple."""
    u0, u1 = thrust[0] * math.sin(tilt[0]), thrust[0] * math.cos(tilt[0])
    u2, u3 = thrust[1] * math.sin(tilt[1]), thrust[1] * math.cos(tilt[1])
    u4, u5 = thrust[2] * math.sin(tilt[2]), thrust[2] * math.cos(tilt[2])
    u6, u7 = thrust[3] * math.sin(tilt[3]), thrust[3] * math.cos(tilt[3])

    def row(r: int) -> Any:
        return (
            u0 * A[r, 0] + u1 * A[r, 1] + u2 * A[r, 2] + u3 * A[r, 3]
            + u4 * A[r, 4] + u5 * A[r, 5] + u6 * A[r, 6] + u7 * A[r, 7]
        )  # fmt: skip

    return row(0), row(1), row(2), row(3), row(4), row(5)


@njit(cache=True, error_model="numpy", inline="always")
def _inverse(A_pinv: Any, lims: Any, W: Any, u: Any, thrust: Any, tilt: Any) -> float:
    """``Allocator.inverse`` of one wrench: saturated thrusts and tilts; returns 1.0 if any actuator clipped.

    ``u`` (8,) is left holding ``(F_i sin theta_i, F_i cos theta_i)`` of the *saturated* commands, as
    ``Allocator.applied`` forms them (``sin theta = u_s / |u|`` where the servo was not clipped)."""
    for m in range(8):
        acc = 0.0
        for c in range(6):
            acc += W[c] * A_pinv[m, c]
        u[m] = acc
    sat = 0.0
    for i in range(4):
        us, uc = u[2 * i], u[2 * i + 1]
        t_raw = math.hypot(us, uc)
        a_raw = math.atan2(us, uc)
        thrust[i] = _clip(t_raw, lims[0], lims[1])
        tilt[i] = _clip(a_raw, -lims[2], lims[2])
        if thrust[i] != t_raw or tilt[i] != a_raw:
            sat = 1.0
        if tilt[i] == a_raw and t_raw > 0.0:
            s_t, c_t = us / t_raw, uc / t_raw
        else:
            s_t, c_t = math.sin(tilt[i]), math.cos(tilt[i])
        u[2 * i], u[2 * i + 1] = thrust[i] * s_t, thrust[i] * c_t
    return sat


@njit(cache=True, error_model="numpy", inline="always")
def _apply(A: Any, u: Any) -> Any:
    """``W = A u`` for the (8,) ``u`` :func:`_inverse` leaves; a 6-tuple."""

    def row(r: int) -> Any:
        return (
            u[0] * A[r, 0] + u[1] * A[r, 1] + u[2] * A[r, 2] + u[3] * A[r, 3]
            + u[4] * A[r, 4] + u[5] * A[r, 5] + u[6] * A[r, 6] + u[7] * A[r, 7]
        )  # fmt: skip

    return row(0), row(1), row(2), row(3), row(4), row(5)


# -- rigid body ------------------------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy", inline="always")
def _quat_R(w: float, x: float, y: float, z: float) -> Any:
    """``matrix_from_quat``, row-major 9-tuple."""
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


@njit(cache=True, error_model="numpy", inline="always")
def _rot_T(R: Any, x0: float, x1: float, x2: float) -> Any:
    """``R^T x`` (world -> body) for a row-major 9-tuple ``R``."""
    return (
        R[0] * x0 + R[3] * x1 + R[6] * x2,
        R[1] * x0 + R[4] * x1 + R[7] * x2,
        R[2] * x0 + R[5] * x1 + R[8] * x2,
    )


@njit(cache=True, error_model="numpy", inline="always")
def _rot(R: Any, x0: float, x1: float, x2: float) -> Any:
    """``R x``."""
    return (
        R[0] * x0 + R[1] * x1 + R[2] * x2,
        R[3] * x0 + R[4] * x1 + R[5] * x2,
        R[6] * x0 + R[7] * x1 + R[8] * x2,
    )


@njit(cache=True, error_model="numpy", inline="always")
def _body_wrench(W: Any, com: Any, handle: Any, hu: Any, eb: Any) -> Any:
    """``Plant.body_wrench`` from the forward-allocated wrench ``W``: ``(F, T)`` as a 6-tuple, T about the CoM."""
    c0, c1, c2 = com[0], com[1], com[2]
    fx, fy, fz = W[0], W[1], W[2]
    hx, hy, hz = hu[0], hu[1], hu[2]
    dx, dy, dz = handle[0] - c0, handle[1] - c1, handle[2] - c2
    return (
        fx + hx + eb[0],
        fy + hy + eb[1],
        fz + hz + eb[2],
        W[3] - (c1 * fz - c2 * fy) + hu[3] + (dy * hz - dz * hy),
        W[4] - (c2 * fx - c0 * fz) + hu[4] + (dz * hx - dx * hz),
        W[5] - (c0 * fy - c1 * fx) + hu[5] + (dx * hy - dy * hx),
    )


@njit(cache=True, error_model="numpy", inline="always")
def _deriv(vx: float, vy: float, vz: float, qw: float, qx: float, qy: float, qz: float, wx: float, wy: float,
           wz: float, FT: Any, mass: float, g: float, J: Any, Ji: Any) -> Any:  # fmt: skip
    """``Plant._deriv`` without ``p' = v``: ``(v', q', omega')`` as a 10-tuple."""
    R = _quat_R(qw, qx, qy, qz)
    F0, F1, F2 = FT[0], FT[1], FT[2]
    ax = (R[0] * F0 + R[1] * F1 + R[2] * F2) / mass
    ay = (R[3] * F0 + R[4] * F1 + R[5] * F2) / mass
    az = (R[6] * F0 + R[7] * F1 + R[8] * F2) / mass + g
    jx = J[0] * wx + J[1] * wy + J[2] * wz
    jy = J[3] * wx + J[4] * wy + J[5] * wz
    jz = J[6] * wx + J[7] * wy + J[8] * wz
    rx = FT[3] - (wy * jz - wz * jy)
    ry = FT[4] - (wz * jx - wx * jz)
    rz = FT[5] - (wx * jy - wy * jx)
    return (
        ax, ay, az,
        0.5 * (qw * 0.0 - qx * wx - qy * wy - qz * wz),
        0.5 * (qw * wx + qx * 0.0 + qy * wz - qz * wy),
        0.5 * (qw * wy - qx * wz + qy * 0.0 + qz * wx),
        0.5 * (qw * wz + qx * wy - qy * wx + qz * 0.0),
        Ji[0] * rx + Ji[1] * ry + Ji[2] * rz,
        Ji[3] * rx + Ji[4] * ry + Ji[5] * rz,
        Ji[6] * rx + Ji[7] * ry + Ji[8] * rz,
    )  # fmt: skip


@njit(cache=True, error_model="numpy", inline="always")
def _rk4(s: Any, FT: Any, h: float, mass: float, g: float, J: Any, Ji: Any) -> None:
    """``Plant._rk4``: one RK4 step of the state ``s`` = (p, v, q, omega) (13,) in place, ``F, T`` held."""
    v0, v1, v2 = s[3], s[4], s[5]
    q0, q1, q2, q3 = s[6], s[7], s[8], s[9]
    w0, w1, w2 = s[10], s[11], s[12]
    c = h / 2
    a = _deriv(v0, v1, v2, q0, q1, q2, q3, w0, w1, w2, FT, mass, g, J, Ji)
    b0, b1, b2 = v0 + c * a[0], v1 + c * a[1], v2 + c * a[2]  # stage 2 velocity = its p'
    b = _deriv(b0, b1, b2, q0 + c * a[3], q1 + c * a[4], q2 + c * a[5], q3 + c * a[6],
               w0 + c * a[7], w1 + c * a[8], w2 + c * a[9], FT, mass, g, J, Ji)  # fmt: skip
    d0, d1, d2 = v0 + c * b[0], v1 + c * b[1], v2 + c * b[2]
    d = _deriv(d0, d1, d2, q0 + c * b[3], q1 + c * b[4], q2 + c * b[5], q3 + c * b[6],
               w0 + c * b[7], w1 + c * b[8], w2 + c * b[9], FT, mass, g, J, Ji)  # fmt: skip
    e0, e1, e2 = v0 + h * d[0], v1 + h * d[1], v2 + h * d[2]
    e = _deriv(e0, e1, e2, q0 + h * d[3], q1 + h * d[4], q2 + h * d[5], q3 + h * d[6],
               w0 + h * d[7], w1 + h * d[8], w2 + h * d[9], FT, mass, g, J, Ji)  # fmt: skip
    h6 = h / 6
    s[0] = s[0] + h6 * (v0 + 2 * b0 + 2 * d0 + e0)
    s[1] = s[1] + h6 * (v1 + 2 * b1 + 2 * d1 + e1)
    s[2] = s[2] + h6 * (v2 + 2 * b2 + 2 * d2 + e2)
    for i in range(10):
        s[3 + i] = s[3 + i] + h6 * (a[i] + 2 * b[i] + 2 * d[i] + e[i])
    nq = math.sqrt(s[6] * s[6] + s[7] * s[7] + s[8] * s[8] + s[9] * s[9])
    for i in range(6, 10):
        s[i] = s[i] / nq


@njit(cache=True, error_model="numpy", inline="always")
def _origin_of_com(R: Any, s: Any, com: Any, sign: float) -> Any:
    """``(p + R (sign com), v + R (omega x sign com))`` as a 6-tuple: the body origin from the CoM state (``sign``
    -1) or the CoM back from the origin (``sign`` +1)."""
    cx, cy, cz = sign * com[0], sign * com[1], sign * com[2]
    wx, wy, wz = s[10], s[11], s[12]
    rp = _rot(R, cx, cy, cz)
    rv = _rot(R, wy * cz - wz * cy, wz * cx - wx * cz, wx * cy - wy * cx)
    return s[0] + rp[0], s[1] + rp[1], s[2] + rp[2], s[3] + rv[0], s[4] + rv[1], s[5] + rv[2]


# -- closed loop -----------------------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def _closed_loop(
    filters: Any,  # (bc, a, z, idx, cnt) x 8: tdob, rdob, admittance velocity, position, PID pos, vel, att, rate
    pid_limits: Any,  # (4, 3) position, velocity, attitude, rate
    ctrl_f: Any,  # handle_arm, admittance on (1/0), nominal mass, gravity
    deadzone: Any,
    rate_inertia: Any,
    A_ctrl: Any,
    A_pinv: Any,
    alloc_lims: Any,  # thrust_min, thrust_max, servo_limit
    wrench0: Any,
    seg_start: Any,  # (S-1,) sample of each applied cargo event
    seg_mass: Any,  # (S,)
    seg_com: Any,  # (S, 3)
    seg_J: Any,  # (S, 3, 3)
    seg_Jinv: Any,
    A_plant: Any,
    handle: Any,
    plant_f: Any,  # gravity, h, a_m, a_s, control period dt, c_m, c_s (mean-lag factors)
    substeps: int,
    pose_every: int,
    accel_bias: Any,
    gyro_bias: Any,
    x0: Any,  # (13,) CoM p, v, q, omega
    act0: Any,  # (8,) thrust, tilt
    pose_buf: Any,  # (latency + 1, 6), newest last; modified
    human: Any,
    external: Any,
    noise_imu: Any,  # (n, 9) float32 standard normals (SensorNoise.imu)
    noise_pose: Any,  # (ceil(n / pose_every), 6) float32 standard normals, one per pose frame (SensorNoise.pose)
    noise_std: Any,  # (15,) their standard deviations, NOISE_LAYOUT order
    pulley: Any,  # on (1/0), mass, drop, gravity, direction (3)
    out: Any,  # (n, N_COLUMNS) log: one row per sample (contiguous writes), signal columns at O_*
    frames: Any,  # (ceil(n / pose_every), 6) meas_position, meas_velocity of each pose frame
) -> None:
    (tdb, tda, tdz, tdi, tdn, rdb, rda, rdz, rdi, rdn, avb, ava, avz, avi, avn, apb, apa, apz, api, apn,
     ppb, ppa, ppz, ppi, ppn, pvb, pva, pvz, pvi, pvn, rab, raa, raz, rai, ran,
     rrb, rra, rrz, rri, rrn) = filters  # fmt: skip
    n = human.shape[0]
    if out.shape[0] != n or out.shape[1] != N_COLUMNS:  # no bounds checks below: refuse a wrong log buffer
        raise ValueError("out must be (n, N_COLUMNS)")
    if frames.shape[0] != (n + pose_every - 1) // pose_every or frames.shape[1] != 6:
        raise ValueError("frames must be (ceil(n / pose_every), 6)")
    handle_arm, adm_on, m_bar, g_ctrl = ctrl_f[0], ctrl_f[1] != 0.0, ctrl_f[2], ctrl_f[3]
    g, h, a_m, a_s, dt = plant_f[0], plant_f[1], plant_f[2], plant_f[3], plant_f[4]
    c_m, c_s = plant_f[5], plant_f[6]
    pul_on, pul_m, pul_drop, pul_g = pulley[0] != 0.0, pulley[1], pulley[2], pulley[3]
    pd0, pd1, pd2 = pulley[4], pulley[5], pulley[6]
    n_lat = pose_buf.shape[0]
    s = x0.copy()  # CoM p, v, q, omega
    thrust = act0[:4].copy()
    tilt = act0[4:].copy()
    wa = wrench0.copy()  # wrench applied at k-1
    ps0, ps1, ps2 = x0[0], x0[1], x0[2]
    vp0, vp1, vp2 = x0[3], x0[4], x0[5]
    seg = 0
    u6 = np.empty(6)
    e_f = np.empty(3)
    e_t = np.empty(3)
    w4 = np.empty(4)
    v_body = np.empty(4)
    v_w = np.empty(4)
    ref = np.empty(4)
    e3 = np.empty(3)
    v_cmd = np.empty(3)
    a_cmd = np.empty(3)
    w_cmd = np.empty(3)
    alpha = np.empty(3)
    wcmd = np.empty(6)
    u8 = np.empty(8)
    th_cmd = np.empty(4)
    ti_cmd = np.empty(4)
    th_mean = np.empty(4)
    ti_mean = np.empty(4)
    for k in range(n):
        # cargo events: the body origin and its velocity are kept, the CoM moves (Plant.transfer_state)
        while seg < seg_start.shape[0] and seg_start[seg] <= k:
            R = _quat_R(s[6], s[7], s[8], s[9])
            po = _origin_of_com(R, s, seg_com[seg], -1.0)
            for i in range(6):
                s[i] = po[i]
            po = _origin_of_com(R, s, seg_com[seg + 1], 1.0)
            for i in range(6):
                s[i] = po[i]
            seg += 1
        com = seg_com[seg]
        mass = seg_mass[seg]
        Jm, Jim = seg_J[seg], seg_Jinv[seg]
        J = (Jm[0, 0], Jm[0, 1], Jm[0, 2], Jm[1, 0], Jm[1, 1], Jm[1, 2], Jm[2, 0], Jm[2, 1], Jm[2, 2])
        Ji = (Jim[0, 0], Jim[0, 1], Jim[0, 2], Jim[1, 0], Jim[1, 1], Jim[1, 2], Jim[2, 0], Jim[2, 1], Jim[2, 2])
        hk = human[k]
        # external force at the CoM, world NED, plus the pulley tether
        tension = 0.0
        ex0, ex1, ex2 = external[k, 0], external[k, 1], external[k, 2]
        if pul_on:
            fallen = (s[0] - ps0) * pd0 + (s[1] - ps1) * pd1 + (s[2] - ps2) * pd2
            a_w = ((s[3] - vp0) * pd0 + (s[4] - vp1) * pd1 + (s[5] - vp2) * pd2) / dt if k else 0.0
            if fallen < pul_drop:
                tension = max(0.0, pul_m * (pul_g - a_w))  # m_w (g - a_w), slack at 0
            ex0, ex1, ex2 = ex0 + tension * pd0, ex1 + tension * pd1, ex2 + tension * pd2
        # sensors (Plant.measure), from the actuators' state at this sample
        R = _quat_R(s[6], s[7], s[8], s[9])
        eb = _rot_T(R, ex0, ex1, ex2)
        FT = _body_wrench(_forward(A_plant, thrust, tilt), com, handle, hk, eb)
        ni, npo, ns = noise_imu[k], noise_pose[k // pose_every], noise_std  # SensorNoise.row(k), in double
        f0 = FT[0] / mass + accel_bias[0] + ni[0] * ns[0]
        f1 = FT[1] / mass + accel_bias[1] + ni[1] * ns[1]
        f2 = FT[2] / mass + accel_bias[2] + ni[2] * ns[2]
        g0 = s[10] + gyro_bias[0] + ni[3] * ns[3]
        g1 = s[11] + gyro_bias[1] + ni[4] * ns[4]
        g2 = s[12] + gyro_bias[2] + ni[5] * ns[5]
        te0 = math.atan2(R[7], R[8])  # euler_from_matrix
        te1 = -math.asin(_clip(R[6], -1.0, 1.0))
        te2 = math.atan2(R[3], R[0])
        me0, me1, me2 = te0 + ni[6] * ns[6], te1 + ni[7] * ns[7], te2 + ni[8] * ns[8]
        mp0 = pose_buf[0, 0] + npo[0] * ns[9]
        mp1 = pose_buf[0, 1] + npo[1] * ns[10]
        mp2 = pose_buf[0, 2] + npo[2] * ns[11]
        mv0 = pose_buf[0, 3] + npo[3] * ns[12]
        mv1 = pose_buf[0, 4] + npo[4] * ns[13]
        mv2 = pose_buf[0, 5] + npo[5] * ns[14]
        # controller (Controller.step): DOBs with the wrench applied at k-1
        u6[0], u6[1], u6[2], u6[3], u6[4], u6[5] = f0, f1, f2, wa[0], wa[1], wa[2]
        _lf_step(tdb, tda, tdz, tdi, tdn, u6, e_f)
        u6[0], u6[1], u6[2], u6[3], u6[4], u6[5] = g0, g1, g2, wa[3], wa[4], wa[5]
        _lf_step(rdb, rda, rdz, rdi, rdn, u6, e_t)
        wh0, wh1, wh2, wh3 = e_f[0], e_f[1], -e_t[1] / handle_arm, e_t[2]  # Eq. (8)
        # admittance, Eq. (5)-(6)
        if adm_on:
            w4[0], w4[1], w4[2], w4[3] = wh0, wh1, wh2, wh3
        else:
            w4[0], w4[1], w4[2], w4[3] = 0.0, 0.0, 0.0, 0.0
        for i in range(4):
            w4[i] = _deadzone(w4[i], deadzone[i])
        _lf_step(avb, ava, avz, avi, avn, w4, v_body)
        cp, sp = math.cos(me2), math.sin(me2)  # measured yaw: rotate_yaw here, matrix_from_euler below
        v_w[0] = cp * v_body[0] - sp * v_body[1]
        v_w[1] = sp * v_body[0] + cp * v_body[1]
        v_w[2] = v_body[2]
        v_w[3] = v_body[3]
        _lf_step(apb, apa, apz, api, apn, v_w, ref)
        # translational cascade
        e3[0], e3[1], e3[2] = ref[0] - mp0, ref[1] - mp1, ref[2] - mp2
        _pid_step(ppb, ppa, ppz, ppi, ppn, pid_limits[0], e3, v_cmd)
        e3[0], e3[1], e3[2] = v_cmd[0] - mv0, v_cmd[1] - mv1, v_cmd[2] - mv2
        _pid_step(pvb, pva, pvz, pvi, pvn, pid_limits[1], e3, a_cmd)
        fw0, fw1, fw2 = m_bar * a_cmd[0], m_bar * a_cmd[1], m_bar * a_cmd[2]
        fw2 -= m_bar * g_ctrl
        cf, sf = math.cos(me0), math.sin(me0)
        ct, st = math.cos(me1), math.sin(me1)
        Re = (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
              sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
              -st, ct * sf, ct * cf)  # fmt: skip
        fb = _rot_T(Re, fw0, fw1, fw2)
        # rotational cascade: roll/pitch references zero, yaw wrapped
        e3[0], e3[1], e3[2] = -me0, -me1, _wrap(ref[3] - me2)
        _pid_step(rab, raa, raz, rai, ran, pid_limits[2], e3, w_cmd)
        e3[0], e3[1], e3[2] = w_cmd[0] - g0, w_cmd[1] - g1, w_cmd[2] - g2
        _pid_step(rrb, rra, rrz, rri, rrn, pid_limits[3], e3, alpha)
        tq0, tq1, tq2 = rate_inertia[0] * alpha[0], rate_inertia[1] * alpha[1], rate_inertia[2] * alpha[2]
        # Eq. (4) compensation, allocation, and the wrench it applies
        wcmd[0], wcmd[1], wcmd[2] = fb[0] - e_f[0], fb[1] - e_f[1], fb[2] - e_f[2]
        wcmd[3], wcmd[4], wcmd[5] = tq0 - e_t[0], tq1 - e_t[1], tq2 - e_t[2]
        sat = _inverse(A_pinv, alloc_lims, wcmd, u8, th_cmd, ti_cmd)
        Wa = _apply(A_ctrl, u8)  # Allocator.applied
        for i in range(6):
            wa[i] = Wa[i]
        # log sample k
        for i in range(3):
            out[k, O_E_F + i] = e_f[i]
            out[k, O_E_T + i] = e_t[i]
        for i in range(4):
            out[k, O_REF + i] = ref[i]
            out[k, O_REF + 4 + i] = v_w[i]
            out[k, O_THRUST_CMD + i] = th_cmd[i]
            out[k, O_TILT_CMD + i] = ti_cmd[i]
            out[k, O_THRUST + i] = thrust[i]
            out[k, O_TILT + i] = tilt[i]
        for i in range(3):
            out[k, O_Y_TC + i] = v_cmd[i]
            out[k, O_Y_RC + i] = w_cmd[i]
            out[k, O_POS + i] = s[i]
            out[k, O_VEL + i] = s[3 + i]
            out[k, O_OMEGA + i] = s[10 + i]
        out[k, O_Y_TC + 3], out[k, O_Y_TC + 4], out[k, O_Y_TC + 5] = fw0, fw1, fw2
        out[k, O_Y_TC + 6], out[k, O_Y_TC + 7], out[k, O_Y_TC + 8] = fb[0], fb[1], fb[2]
        out[k, O_Y_RC + 3], out[k, O_Y_RC + 4], out[k, O_Y_RC + 5] = tq0, tq1, tq2
        for i in range(6):
            out[k, O_WAPP + i] = wa[i]
        out[k, O_SAT] = sat
        out[k, O_EULER], out[k, O_EULER + 1], out[k, O_EULER + 2] = te0, te1, te2
        out[k, O_TENSION] = tension
        out[k, O_F_IMU], out[k, O_F_IMU + 1], out[k, O_F_IMU + 2] = f0, f1, f2
        if k % pose_every == 0:  # the same until the frame's last sample (pose_buf moves after it)
            fr = k // pose_every
            frames[fr, 0], frames[fr, 1], frames[fr, 2] = mp0, mp1, mp2
            frames[fr, 3], frames[fr, 4], frames[fr, 5] = mv0, mv1, mv2
        vp0, vp1, vp2 = s[3], s[4], s[5]
        # plant (Plant.step): commands held, RK4 sub-steps with the actuators' mean over each (motor, servo lags)
        for sub in range(substeps):
            if sub:
                R = _quat_R(s[6], s[7], s[8], s[9])
                eb = _rot_T(R, ex0, ex1, ex2)
            for i in range(4):
                th_mean[i] = thrust[i] + (th_cmd[i] - thrust[i]) * c_m
                ti_mean[i] = tilt[i] + (ti_cmd[i] - tilt[i]) * c_s
            FT = _body_wrench(_forward(A_plant, th_mean, ti_mean), com, handle, hk, eb)
            _rk4(s, FT, h, mass, g, J, Ji)
            for i in range(4):
                thrust[i] = thrust[i] + (th_cmd[i] - thrust[i]) * a_m
                tilt[i] = tilt[i] + (ti_cmd[i] - tilt[i]) * a_s
        if (k + 1) % pose_every == 0:
            R = _quat_R(s[6], s[7], s[8], s[9])
            po = _origin_of_com(R, s, com, -1.0)
            for r in range(n_lat - 1):
                for i in range(6):
                    pose_buf[r, i] = pose_buf[r + 1, i]
            for i in range(6):
                pose_buf[n_lat - 1, i] = po[i]


# -- Python side -----------------------------------------------------------------------------------------------------


def _filter_arrays(f: LinearFilter, z0: FloatArray) -> tuple[Any, ...]:
    """A filter's coefficients in a layout of :func:`_lf_step`, its denominators and a copy of its state."""
    b = np.asarray(f.b, dtype=float)
    n_out, n_in, L = b.shape
    nonzero = [np.flatnonzero(np.any(b[j] != 0.0, axis=1)) for j in range(n_out)]
    unrolled = max(nz.size for nz in nonzero) <= 2 and L in (2, 3)
    width = 2 if unrolled else n_in
    idx = np.zeros((n_out, width), dtype=np.int64)
    cnt = np.zeros(n_out, dtype=np.int64)
    bc = np.zeros((n_out, width, L))
    for j, nz in enumerate(nonzero):
        cnt[j] = nz.size
        idx[j, : nz.size] = nz
        idx[j, nz.size :] = nz[0] if nz.size else 0  # an unused slot: coefficients 0 on an input that is there
        bc[j, : nz.size] = b[j, nz]
    coefficients = bc.reshape(n_out, 2 * L) if unrolled else bc  # (n_out, 2 L): bc[j, c L + m]
    return coefficients, np.ascontiguousarray(f.a, dtype=float), np.array(z0, dtype=float, order="C"), idx, cnt


def _segments(setup: SimSetup) -> list[Plant]:
    """The plant of every cargo segment the run reaches (events at samples >= n never apply)."""
    plants = [setup.plant]
    for k_ev, cargo in setup.events:
        if k_ev <= setup.n - 1:
            plants.append(plants[-1].reloaded(setup.params, cargo))
    return plants


def kernel_inputs(setup: SimSetup) -> tuple[tuple[Any, ...], list[Plant]]:
    """The arguments of the compiled loop (all but ``outs``), read from the setup's blocks and plants, and the plant
    of every segment."""
    params, ctrl = setup.params, setup.controller
    cs = ctrl.initial_state(np.zeros(4), nominal_applied_wrench(params))
    filters = (
        *_filter_arrays(ctrl.tdob.filter, cs.tdob),
        *_filter_arrays(ctrl.rdob.filter, cs.rdob),
        *_filter_arrays(ctrl.admittance_block.velocity, cs.admittance.velocity),
        *_filter_arrays(ctrl.admittance_block.position, cs.admittance.position),
        *_filter_arrays(ctrl.translational.position.filter, cs.translational[0]),
        *_filter_arrays(ctrl.translational.velocity.filter, cs.translational[1]),
        *_filter_arrays(ctrl.rotational.attitude.filter, cs.rotational[0]),
        *_filter_arrays(ctrl.rotational.rate.filter, cs.rotational[1]),
    )
    pid_limits = np.array(
        [
            np.broadcast_to(ctrl.translational.position.limit, 3),
            np.broadcast_to(ctrl.translational.velocity.limit, 3),
            np.broadcast_to(ctrl.rotational.attitude.limit, 3),
            np.broadcast_to(ctrl.rotational.rate.limit, 3),
        ],
        dtype=float,
    )
    ctrl_f = np.array(
        [ctrl.handle_arm, 1.0 if ctrl.admittance else 0.0, ctrl.translational.nominal_mass, ctrl.translational.gravity]
    )
    al = ctrl.allocator
    plants = _segments(setup)
    p0 = setup.plant
    if any(p.substeps != p0.substeps or p.pose_every != p0.pose_every or p.lag_factors() != p0.lag_factors()
           or p.mean_lag_factors() != p0.mean_lag_factors() or p.gravity != p0.gravity for p in plants):  # fmt: skip
        raise ValueError("cargo segments must share the integration and sensor settings")
    seg_start = np.array([k for k, _ in setup.events if k <= setup.n - 1], dtype=np.int64)
    ps = p0.hover_state()
    h, a_m, a_s = p0.lag_factors()
    nz = setup.noise  # no bounds checks in the loop: refuse noise of another shape
    if (nz.imu.shape != (setup.n, 9) or nz.pose.shape != (-(-setup.n // p0.pose_every), 6) or nz.std.shape != (15,)
            or nz.every != p0.pose_every):  # fmt: skip
        raise ValueError(f"noise must be imu ({setup.n}, 9) and pose ({-(-setup.n // p0.pose_every)}, 6) with 15 "
                         f"stds, every {p0.pose_every}; got {nz.imu.shape}, {nz.pose.shape}, {nz.std.shape}, "
                         f"{nz.every}")
    pul = setup.pulley
    pulley = np.zeros(7)
    if pul is not None:
        pulley[:4] = (1.0, pul.mass, pul.drop, params.vehicle.gravity)
        pulley[4:] = np.asarray(pul.direction, dtype=float)
    args = (
        filters,
        pid_limits,
        ctrl_f,
        np.asarray(ctrl.admittance_block.deadzone, dtype=float),
        np.asarray(ctrl.rotational.rate_inertia, dtype=float),
        np.ascontiguousarray(al.A, dtype=float),
        np.ascontiguousarray(al.A_pinv, dtype=float),
        np.array([al.thrust_min, al.thrust_max, al.servo_limit], dtype=float),
        np.array(cs.wrench_applied, dtype=float),
        seg_start,
        np.array([p.mass for p in plants], dtype=float),
        np.array([p.com for p in plants], dtype=float),
        np.array([p.inertia for p in plants], dtype=float),
        np.array([np.linalg.inv(p.inertia) for p in plants], dtype=float),
        np.ascontiguousarray(p0.allocator.A, dtype=float),
        np.asarray(p0.handle, dtype=float),
        np.array([p0.gravity, h, a_m, a_s, setup.dt, *p0.mean_lag_factors()]),
        int(p0.substeps),
        int(p0.pose_every),
        np.asarray(p0.accel_bias, dtype=float),
        np.asarray(p0.gyro_bias, dtype=float),
        np.concatenate([ps.p, ps.v, ps.q, ps.omega]).astype(float),
        np.concatenate([ps.thrust, ps.tilt]).astype(float),
        np.array(ps.pose_buffer, dtype=float, order="C"),
        np.ascontiguousarray(setup.human, dtype=float),
        np.ascontiguousarray(setup.external, dtype=float),
        np.ascontiguousarray(nz.imu, dtype=np.float32),
        np.ascontiguousarray(nz.pose, dtype=np.float32),
        np.ascontiguousarray(nz.std, dtype=float),
        pulley,
    )
    return args, plants


Signals = Mapping[str, FloatArray]
Derivation = Callable[[Signals], FloatArray]  # a derived signal from the run's signals


class _Signals(Mapping[str, FloatArray]):
    """:attr:`SimResult.signals` of a compiled run: the stored signals as views of the log buffer, and the
    :data:`DERIVED` and :data:`FRAMES` ones assembled (and kept) on first access, in :data:`SIGNALS` order."""

    def __init__(self, stored: dict[str, FloatArray], derive: dict[str, Derivation]) -> None:
        self._values = stored
        self._derive = derive  # each is handed this mapping to read from: no reference cycle, so a released
        # result frees its log at once (a cycle would keep it until the garbage collector runs)

    def __getitem__(self, name: str) -> FloatArray:
        if name not in self._values:
            self._values[name] = self.peek(name)
        return self._values[name]

    def peek(self, name: str) -> FloatArray:
        """The signal ``name`` as ``[name]`` gives it, assembled afresh (and not kept) when it is not kept yet; the
        signals its derivation reads are kept as usual (``SimResult.signal``)."""
        if name in self._values:
            return self._values[name]
        if name not in self._derive:
            raise KeyError(name)
        return self._derive[name](self)

    def __iter__(self) -> Iterator[str]:
        return (name for name, _ in SIGNALS)

    def __len__(self) -> int:
        return len(SIGNALS)


def _derivations(setup: SimSetup, frames: FloatArray, wrench0: FloatArray, plants: list[Plant],
                 seg_start: NDArray[np.int64]) -> dict[str, Derivation]:  # fmt: skip
    """How each :data:`DERIVED` and :data:`FRAMES` signal follows from the stored ones, in the loop's operations.
    Each reads the run's signals from the mapping it is given (each assembled once, when first read)."""
    n = setup.n
    ctrl = setup.controller
    admittance = ctrl.admittance
    noise, plant = setup.noise, setup.plant
    pose_every = noise.every

    def applied_before(sig: Signals) -> FloatArray:  # the wrench applied at k-1; the first sample sees the initial one
        return np.vstack([wrench0[None, :], sig["wrench_applied"][:-1]])

    def per_segment(values: FloatArray) -> FloatArray:
        seg = np.searchsorted(seg_start, np.arange(n), side="right")
        out: FloatArray = values[seg]
        return out

    def w_hat(sig: Signals) -> FloatArray:  # Eq. (8): f_x, f_y from E_f_hat, f_z = -E_t_hat_y / arm, yaw torque
        e_f, e_t = sig["e_f_hat"], sig["e_t_hat"]
        return np.column_stack([e_f[:, 0], e_f[:, 1], -e_t[:, 1] / ctrl.handle_arm, e_t[:, 2]])

    def wrench_cmd(sig: Signals) -> FloatArray:  # Eq. (4): F_tilde = F* - E_f_hat, T_tilde = T* - E_t_hat
        force = sig["y_translational"][:, 6:9] - sig["e_f_hat"]
        return np.hstack([force, sig["y_rotational"][:, 3:6] - sig["e_t_hat"]])

    def external(sig: Signals) -> FloatArray:  # the input force plus the tether, world NED
        if setup.pulley is None:
            return np.array(setup.external, dtype=float)
        direction = np.asarray(setup.pulley.direction, dtype=float)
        out: FloatArray = np.asarray(setup.external, dtype=float) + sig["tension"] * direction
        return out

    def gyro(sig: Signals) -> FloatArray:  # Plant.measure: rate + bias + noise
        out: FloatArray = (sig["omega"] + np.asarray(plant.gyro_bias, dtype=float)) + noise.imu[:, 3:6] * noise.std[3:6]
        return out

    def meas_euler(sig: Signals) -> FloatArray:  # Plant.measure: attitude + noise
        return sig["euler"] + noise.imu[:, 6:9] * noise.std[6:9]

    def per_frame(cols: slice) -> Derivation:  # the frame's value at each of its samples
        return lambda sig: np.repeat(frames[:, cols], pose_every, axis=0)[:n]

    return {
        "w_hat": w_hat,
        "wrench_cmd": wrench_cmd,
        "external": external,
        "gyro": gyro,
        "meas_euler": meas_euler,
        "meas_position": per_frame(slice(0, 3)),
        "meas_velocity": per_frame(slice(3, 6)),
        "u_tdob": lambda sig: np.hstack([sig["f_imu"], applied_before(sig)[:, :3]]),
        "u_rdob": lambda sig: np.hstack([sig["gyro"], applied_before(sig)[:, 3:]]),
        "u_admittance": lambda sig: np.hstack([sig["w_hat"] if admittance else np.zeros((n, 4)),
                                           sig["meas_euler"][:, 2:3]]),
        "u_translational": lambda sig: np.hstack([sig["reference"][:, :3], sig["meas_position"], sig["meas_velocity"],
                                              sig["meas_euler"]]),
        "u_rotational": lambda sig: np.hstack([sig["reference"][:, 3:4], sig["meas_euler"], sig["gyro"]]),
        "human": lambda sig: np.array(setup.human, dtype=float),
        "mass": lambda sig: per_segment(np.array([[p.mass] for p in plants], dtype=float)),
        "com": lambda sig: per_segment(np.array([p.com for p in plants], dtype=float)),
    }


SMALL_PAGES_FROM = 4 << 20
"""Log buffers of at least this many bytes are mapped with small pages (:func:`empty_small_pages`): the size from
which numpy asks for huge pages."""


def empty_small_pages(shape: tuple[int, ...]) -> FloatArray:
    """``np.empty(shape)`` of float64 in anonymous memory that the kernel backs with base (4 KB) pages.

    numpy asks for transparent huge pages for every large array (``madvise(MADV_HUGEPAGE)``). On this project's
    KVM guests the first touch of huge pages in a process is slow and erratic — the guest must find or compact
    2 MB blocks that the host has to back: 0.5-1.4 s for a 10-minute log of 330 MB in a new process, 0.07 s once
    freed huge pages are recycled — while base pages cost ~0.12 s every time. The simulator writes its log once,
    in order, so it has no use for huge pages' fewer TLB misses; a predictable first call is worth more. Small
    buffers, and systems without ``MADV_NOHUGEPAGE``, get plain ``np.empty``. The memory is unmapped when the
    last array on it is released."""
    nbytes = math.prod(shape) * 8
    if nbytes < SMALL_PAGES_FROM or not hasattr(mmap, "MADV_NOHUGEPAGE"):
        return np.empty(shape)
    mm = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    mm.madvise(mmap.MADV_NOHUGEPAGE)
    out: FloatArray = np.frombuffer(mm, dtype=np.float64).reshape(shape)
    return out


def log_buffers(n: int, pose_every: int) -> tuple[FloatArray, FloatArray]:
    """Empty buffers for the compiled loop: the log (n, N_COLUMNS), a row per sample (small pages when large:
    :func:`empty_small_pages`), and the pose frames (ceil(n / pose_every), 6)."""
    return empty_small_pages((n, N_COLUMNS)), np.empty((-(-n // pose_every), 6))


def run_setup(setup: SimSetup) -> SimResult:
    """Run :class:`SimSetup` through the compiled loop; the same :class:`SimResult` as ``replay.sim.run_python``."""
    args, plants = kernel_inputs(setup)
    n = setup.n
    log, frames = log_buffers(n, setup.plant.pose_every)  # the loop writes each step's signals contiguously
    loop: Any = _closed_loop  # a numba dispatcher
    loop(*args, log, frames)
    # each stored signal a disjoint (n, width) view of the log
    bounds = _offsets()
    stored = {name: log[:, bounds[i] : bounds[i] + width] for i, (name, width) in enumerate(LOGGED)}
    signals = _Signals(dict(stored), _derivations(setup, frames, args[8], plants, args[9]))
    return SimResult(np.arange(n, dtype=float) * setup.dt, signals, plants[-1])


def warm_up() -> None:
    """Compile (or load from the cache) the loop for the argument types :func:`run_setup` passes."""
    from replay.params import load_profile
    from replay.simsetup import prepare

    run_setup(prepare(load_profile("paper"), 0.002))
