"""Inertia diag(J) from torque against angular acceleration (Eq. 1, rotational part), with an identifiability report.

``J dW/dt + W x J W = T`` with ``T`` the torque about the CoM: the actuators' (forward allocation of the measured
``actuators``, else of ``wrench_cmd``), moved from the body origin to the CoM (``T_o - p_c x F_p``), plus the human's
when the log has ``human_wrench_truth`` (its torque is about the CoM). Without truth only contact-free samples are
used. The angular acceleration is a Savitzky–Golay derivative of the gyro; the gyroscopic term uses the previous
estimate (one refinement). Per axis: ``J_i = sum(T_i a_i) / sum(a_i^2)`` with a block-bootstrap standard error; J_xx
and J_yy are fitted together with the CoM height when the actuators' horizontal force makes it identifiable (the
static torques give only the CoM's x and y).

An axis is *identifiable* only when its angular acceleration stands clearly above the derivative's noise
(``excitation_snr >= 5``), the three regressors are not nearly collinear (condition number of their Gram matrix
``<= 1e3``) and at least :data:`MIN_FIT_S` of samples were fitted (a short segment is not enough, whatever its
SNR); otherwise its value is reported as ``None``, never as a number.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from palletrone_logs import FlightLog
from replay.estimate import hold
from replay.flight import FlightAnalysis
from replay.params import Params

from .mass import FlightSignals, MassResult, actuator_wrench

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
SNR_MIN = 5.0
COND_MAX = 1e3
MIN_FIT_S = 1.0
"""s: an axis fitted on less than this of samples (a short segment, or few contact-free samples) is not
identifiable, whatever its SNR."""


@dataclass
class InertiaResult:
    J_diag: list[float | None]  # kg m^2 per axis, None where not identifiable
    J_std: list[float | None]
    identifiable: list[bool]
    excitation_snr: list[float]
    condition_number: float
    torque_source: str
    segment: tuple[float, float]  # s, the mass segment used
    com_z_m: float | None = None  # m body FRD, the CoM height fitted with J_xx, J_yy (None: not identifiable)
    fit_s: float = 0.0  # s of samples fitted (identifiable needs >= MIN_FIT_S)

    def to_json(self) -> dict[str, Any]:
        return {"J_diag": self.J_diag, "J_std": self.J_std, "identifiable": self.identifiable,
                "excitation_snr": self.excitation_snr, "condition_number": self.condition_number,
                "torque_source": self.torque_source, "segment_s": list(self.segment), "com_z_m": self.com_z_m,
                "fit_s": self.fit_s}


def _torque(log: FlightLog, params: Params, s: FlightSignals, com: FloatArray) -> tuple[FloatArray, str]:
    """Torque about the CoM (N, 3) N·m body FRD: the actuators' (measured when logged), plus the human's if logged."""
    w, human, src = s.cached(("inertia_torque_sources", id(log), id(params)), lambda: _torque_sources(log, params, s))
    t = w[:, 3:] - np.cross(com, w[:, :3])  # about the CoM: T_o - p_c x F_p
    if human is not None:
        t = t + human
    return t, src


def _torque_sources(log: FlightLog, params: Params, s: FlightSignals) -> tuple[FloatArray, FloatArray | None, str]:
    """The wrench (N, 6) about the body origin, the human torque (N, 3) about the CoM (or None), and their source;
    the same for every mass segment."""
    measured = actuator_wrench(log, params, s)
    if measured is not None:
        w = measured
        src = "actuators"
    else:
        w = s.applied
        src = s.wrench_source
    human = None
    if "human_wrench_truth" in log and log["human_wrench_truth"].has("tx"):
        h = log["human_wrench_truth"]
        human = hold(np.asarray(h.t_ns), h.columns("tx", "ty", "tz"), s.t_ns)
        src += " + human_wrench_truth"
    return w, human, src


def identify_inertia(log: FlightLog, params: Params, s: FlightSignals, mass: MassResult,
                     segment: int = 0, window_s: float = 0.051) -> InertiaResult:
    """diag(J) of mass segment ``segment`` (see the module docstring)."""
    seg = mass.segments[segment]
    a = int(np.searchsorted(s.t_s, seg.t_start_s))
    b = int(np.searchsorted(s.t_s, seg.t_end_s, side="right"))
    com = np.array([*seg.com_offset_m, 0.0]) if all(np.isfinite(seg.com_offset_m)) else np.zeros(3)
    torque, src = _torque(log, params, s, com)
    win = max(5, round(window_s / s.dt) | 1)
    alpha, noise = s.cached(("inertia_alpha", win), lambda: _angular_acceleration(s, win))
    idx = np.arange(a, b)
    if "human_wrench_truth" not in log:  # unknown human torque: contact-free samples only
        from .mass import quiet_mask

        idx = idx[quiet_mask(s, params.nominal.handle_arm, 1.5, 0.5)[idx]]
    idx = idx[(idx > win) & (idx < len(s.t_s) - win)]
    # a run of consecutive samples (the usual case: a segment with truth) is taken as views, not copies (~56 MB on
    # a 10-minute 1 kHz segment)
    rows: slice | IntArray = (slice(int(idx[0]), int(idx[-1]) + 1)
                              if len(idx) and int(idx[-1]) - int(idx[0]) + 1 == len(idx) else idx)
    A = alpha[rows]
    T = torque[rows]
    F = _force_sources(log, params, s)[rows]  # actuators' force, body FRD: what a CoM height turns into roll/pitch
    J0 = np.asarray(params.nominal.inertia, dtype=float)
    block = round(0.5 / s.dt)
    com_z: float | None = None
    for _ in range(2):  # gyroscopic term W x J W with the current estimate
        w = s.gyro[rows]
        T_eff = T - np.cross(w, w * J0)
        J_est = np.array([float(A[:, i] @ T_eff[:, i] / max(float(A[:, i] @ A[:, i]), 1e-30)) for i in range(3)])
        std = _bootstrap_std(A, T_eff, block)
        joint = _with_com_height(A, T_eff, F, block)
        if joint is not None:  # the CoM height is identifiable: J_xx, J_yy fitted with it
            (J_est[0], J_est[1], com_z), std_xy = joint
            std[:2] = std_xy
        J0 = np.where(np.isfinite(J_est) & (J_est > 0), J_est, J0)
    snr = (np.sqrt(np.mean(A**2, axis=0)) / noise).tolist() if len(idx) else [0.0, 0.0, 0.0]
    G = A.T @ A if len(idx) else np.eye(3)
    cond = float(np.linalg.cond(G / np.maximum(np.diag(G), 1e-30)[:, None])) if len(idx) else float("inf")
    enough = len(idx) * s.dt >= MIN_FIT_S
    ident = [bool(enough and snr[i] >= SNR_MIN and cond <= COND_MAX and np.isfinite(J_est[i]) and J_est[i] > 0)
             for i in range(3)]
    return InertiaResult(
        [float(J_est[i]) if ident[i] else None for i in range(3)],
        [float(std[i]) if ident[i] else None for i in range(3)],
        ident, [float(x) for x in snr], cond, src, (seg.t_start_s, seg.t_end_s), com_z, float(len(idx) * s.dt),
    )


def flight_inertia(flight: FlightAnalysis, segment: int) -> InertiaResult:
    """:func:`identify_inertia` of mass segment ``segment`` of the flight's own mass segments, once per flight
    (the report and the event timeline, which corrects the IMU to the CoM height it fits, share it)."""
    from .mass import flight_mass, flight_signals

    return flight.cached(("ident.inertia", segment), lambda: identify_inertia(
        flight.log, flight.params, flight_signals(flight), flight_mass(flight), segment))


def _force_sources(log: FlightLog, params: Params, s: FlightSignals) -> FloatArray:
    """The actuators' force (N, 3) N body FRD on the IMU stamps (of the same wrench as :func:`_torque`)."""
    w, _, _ = s.cached(("inertia_torque_sources", id(log), id(params)), lambda: _torque_sources(log, params, s))
    out: FloatArray = w[:, :3]
    return out


def _with_com_height(A: FloatArray, T: FloatArray, F: FloatArray, block: int,
                     draws: int = 200) -> tuple[tuple[float, float, float], FloatArray] | None:
    """J_xx, J_yy and the CoM height c_z fitted together, or None when c_z is not identifiable.

    The torque about the CoM is ``T_o - p_c x F_p``, Eq. (2); with the CoM's x, y known (static torques) and its
    height c_z not, the roll and pitch torques miss ``+c_z F_y`` and ``-c_z F_x``:
    ``J_xx a_x = T_x + c_z F_y``, ``J_yy a_y = T_y - c_z F_x`` (Eq. 1). Cargo on the top surface raises the CoM by
    several cm; ignoring it biased J_xx, J_yy by ~10 %. ``A``, ``T``: (N, 3) rad/s², N·m body FRD (T about the
    assumed CoM, gyroscopic term removed); ``F``: (N, 3) N body FRD. Standard errors by block bootstrap."""
    n = len(A)
    if n < 4 * block or block < 1:
        return None
    # the stacked rows X = [[a_x, 0, -F_y], [0, a_y, F_x]], y = [T_x, T_y] enter only through their products: the
    # normal equations are built from the products' sums (whole flight) and block sums (bootstrap), without
    # stacking copies of the segment (~150 MB less on a 10-minute 1 kHz segment)
    nb = n // block
    ax, ay, fx, fy, tx, ty = A[:, 0], A[:, 1], F[:, 0], F[:, 1], T[:, 0], T[:, 1]
    products: dict[str, Callable[[], FloatArray]] = {  # (G or r entry) -> the per-row product
        "g00": lambda: ax * ax, "g11": lambda: ay * ay, "g22": lambda: fy * fy + fx * fx,
        "g02": lambda: -(ax * fy), "g12": lambda: ay * fx,
        "r0": lambda: ax * tx, "r1": lambda: ay * ty, "r2": lambda: fx * ty - fy * tx,
    }
    tot: dict[str, float] = {}
    blk: dict[str, FloatArray] = {}
    for key, fn in products.items():
        p = fn()
        tot[key] = float(p.sum())
        blk[key] = p[: nb * block].reshape(nb, block).sum(axis=1)
        del p

    def normal(v: Any, zero: Any) -> tuple[Any, Any]:
        G_ = np.array([[v["g00"], zero, v["g02"]], [zero, v["g11"], v["g12"]], [v["g02"], v["g12"], v["g22"]]])
        return G_, np.array([v["r0"], v["r1"], v["r2"]])

    G, rhs = normal(tot, 0.0)
    scale = np.sqrt(np.maximum(np.diag(G), 1e-30))
    if not np.linalg.cond(G / np.outer(scale, scale)) <= COND_MAX:
        return None
    theta = np.linalg.solve(G, rhs)
    # block bootstrap of the normal equations (both axes' rows of a block travel together)
    Gb, rb = normal(blk, np.zeros(nb))  # (3, 3, nb), (3, nb)
    Gb, rb = np.moveaxis(Gb, -1, 0), np.moveaxis(rb, -1, 0)
    picks = np.random.default_rng(0).integers(0, nb, (draws, nb))  # deterministic report
    est = np.linalg.solve(Gb[picks].sum(axis=1), rb[picks].sum(axis=1)[..., None])[..., 0]
    std: FloatArray = np.std(est, axis=0)[:2]
    # c_z must be resolved well enough to be worth it: else the plain per-axis fit
    if not (np.isfinite(theta).all() and np.std(est[:, 2]) < 0.05):
        return None
    return (float(theta[0]), float(theta[1]), float(theta[2])), std


def _angular_acceleration(s: FlightSignals, win: int) -> tuple[FloatArray, FloatArray]:
    """Angular acceleration (N, 3) rad/s² body FRD, a Savitzky–Golay derivative of the gyro over ``win`` samples,
    and its noise floor per axis (3,) rad/s²; the same for every mass segment."""
    alpha = savgol_filter(s.gyro, win, 3, deriv=1, delta=s.dt, axis=0)  # angular acceleration, rad/s^2
    # the derivative's noise floor: high-pass residual of the gyro through the same derivative
    resid = s.gyro - savgol_filter(s.gyro, win, 3, axis=0)
    noise = np.std(savgol_filter(resid, win, 3, deriv=1, delta=s.dt, axis=0), axis=0) + 1e-12
    return alpha, noise


def _bootstrap_std(A: FloatArray, T: FloatArray, block: int, draws: int = 200) -> FloatArray:
    n = len(A)
    if n < 4 * block or block < 1:
        return np.full(3, np.nan)
    rng = np.random.default_rng(0)  # deterministic report
    nb = n // block
    Ab = A[: nb * block].reshape(nb, block, 3)
    Tb = T[: nb * block].reshape(nb, block, 3)
    num = np.einsum("bki,bki->bi", Ab, Tb)
    den = np.einsum("bki,bki->bi", Ab, Ab)
    picks = rng.integers(0, nb, (draws, nb))
    est = num[picks].sum(axis=1) / np.maximum(den[picks].sum(axis=1), 1e-30)
    out: FloatArray = np.std(est, axis=0)
    return out
