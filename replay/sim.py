"""Closed-loop step-by-step simulation: the controller of Fig. 4 (built from the blocks' ``step``) on the plant.

Per control sample k (rate ``params.loop.rate_hz``):

1. DOBs (Fig. 3) with the IMU sample and the wrench *applied* at k-1 (allocation forward map of the saturated
   command): ``E_f_hat``, ``E_t_hat``;
2. pHRI wrench (Eq. 8), admittance (Eq. 5-6) -> world reference position and yaw;
3. PID cascades -> ``F*`` (body) and ``T*``; compensation (Eq. 4) ``F_tilde = F* - E_f_hat``,
   ``T_tilde = T* - E_t_hat``;
4. allocation -> rotor thrusts and tilts, held for one period by the plant.

Everything logged is a time series with rows = samples, so every block can be re-run vectorized on the log.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from replay.blocks.admittance import AdmittanceBlock, AdmittanceState
from replay.blocks.allocation import Allocator
from replay.blocks.dob import RotationalDob, TranslationalDob, compensate
from replay.blocks.pid import CascadeState, RotationalCascade, TranslationalCascade
from replay.blocks.wrench import phri_wrench
from replay.params import Params
from replay.plant import Cargo, Measurement, Plant, PlantState
from replay.rotations import euler_from_matrix, matrix_from_quat

__all__ = ["Controller", "ControllerState", "SimResult", "simulate"]

FloatArray = NDArray[np.float64]
HumanInput = Callable[[float], ArrayLike] | ArrayLike | None


class ControllerState(NamedTuple):
    tdob: FloatArray
    rdob: FloatArray
    admittance: AdmittanceState
    translational: CascadeState
    rotational: CascadeState
    wrench_applied: FloatArray  # (6,) N, N m body FRD: wrench of the previous (saturated) command


@dataclass(frozen=True)
class Controller:
    """The pHRI controller of Fig. 4 assembled from the blocks. ``admittance=False`` holds the reference."""

    tdob: TranslationalDob
    rdob: RotationalDob
    admittance_block: AdmittanceBlock
    translational: TranslationalCascade
    rotational: RotationalCascade
    allocator: Allocator
    handle_arm: float
    admittance: bool = True

    @classmethod
    def from_params(cls, params: Params, *, admittance: bool = True) -> Controller:
        return cls(
            TranslationalDob.from_params(params),
            RotationalDob.from_params(params),
            AdmittanceBlock.from_params(params),
            TranslationalCascade.from_params(params),
            RotationalCascade.from_params(params),
            Allocator.from_geometry(params.vehicle.rotors),
            params.nominal.handle_arm,
            admittance,
        )

    def initial_state(self, origin: ArrayLike, wrench_applied: ArrayLike) -> ControllerState:
        """``origin`` (4,) = reference (x, y, z) m world NED and yaw rad; ``wrench_applied`` (6,) at start."""
        return ControllerState(
            self.tdob.initial_state(),
            self.rdob.initial_state(),
            self.admittance_block.initial_state(origin),
            self.translational.initial_state(),
            self.rotational.initial_state(),
            np.asarray(wrench_applied, dtype=float),
        )

    def step(self, state: ControllerState, meas: Measurement) -> tuple[ControllerState, dict[str, FloatArray]]:
        """One control sample; returns the new state and the named signals of this sample (see :class:`SimResult`)."""
        u_tdob = TranslationalDob.inputs(meas.f_imu, state.wrench_applied[:3])
        u_rdob = RotationalDob.inputs(meas.gyro, state.wrench_applied[3:])
        s_t, e_f = self.tdob.step(state.tdob, u_tdob)
        s_r, e_t = self.rdob.step(state.rdob, u_rdob)
        w_hat = phri_wrench(e_f, e_t, self.handle_arm)  # Eq. (8)
        u_adm = np.concatenate([w_hat if self.admittance else np.zeros(4), meas.euler[2:3]])
        s_a, ref = self.admittance_block.step(state.admittance, u_adm)
        u_tc = np.concatenate([ref[:3], meas.position, meas.velocity, meas.euler])
        s_tc, y_tc = self.translational.step(state.translational, u_tc)
        u_rc = np.concatenate([ref[3:4], meas.euler, meas.gyro])
        s_rc, y_rc = self.rotational.step(state.rotational, u_rc)
        wrench_cmd = np.concatenate([compensate(y_tc[6:9], e_f), compensate(y_rc[3:6], e_t)])  # Eq. (4)
        alloc = self.allocator.inverse(wrench_cmd)
        applied = self.allocator.forward(alloc.thrust[0], alloc.tilt[0])
        signals = {
            "u_tdob": u_tdob,
            "u_rdob": u_rdob,
            "e_f_hat": e_f,
            "e_t_hat": e_t,
            "w_hat": w_hat,
            "u_admittance": u_adm,
            "reference": ref,
            "u_translational": u_tc,
            "y_translational": y_tc,
            "u_rotational": u_rc,
            "y_rotational": y_rc,
            "wrench_cmd": wrench_cmd,
            "wrench_applied": applied,
            "thrust_cmd": alloc.thrust[0],
            "tilt_cmd": alloc.tilt[0],
            "saturated": alloc.saturated.astype(float),
        }
        return ControllerState(s_t, s_r, s_a, s_tc, s_rc, applied), signals


@dataclass(frozen=True)
class SimResult:
    """Simulation log. ``t`` (N,) s; ``signals[name]`` (N, k) per controller signal (see ``Controller.step``), plus
    ``"position"``/``"velocity"`` (N, 3) true CoM, world NED; ``"euler"`` (N, 3) rad true; ``"omega"`` (N, 3) rad/s;
    ``"human"`` (N, 6) N, N m body FRD; measured ``"f_imu"``, ``"gyro"``, ``"meas_euler"``, ``"meas_position"``,
    ``"meas_velocity"``. Row k holds the signals computed at ``t[k]``."""

    t: FloatArray
    signals: dict[str, FloatArray]
    plant: Plant


def _human_at(human: HumanInput, k: int, t: float) -> FloatArray:
    if human is None:
        return np.zeros(6)
    if callable(human):
        return np.asarray(human(t), dtype=float)
    row: FloatArray = np.asarray(human, dtype=float)[k]
    return row


def simulate(
    params: Params,
    duration: float,
    *,
    human: HumanInput = None,
    cargo: Cargo | None = None,
    seed: int = 0,
    ideal_sensors: bool = False,
    admittance: bool = True,
) -> SimResult:
    """Run the closed loop for ``duration`` s from hover at the origin.

    ``human``: ``None``, a function ``t -> (6,)`` or an array (N, 6) of ``(H_f, H_t)`` N, N m body FRD at the handle.
    """
    plant = Plant.from_params(params, cargo, ideal_sensors=ideal_sensors)
    ctrl = Controller.from_params(params, admittance=admittance)
    rng = np.random.default_rng(seed)
    n = round(duration * params.loop.rate_hz)
    ps: PlantState = plant.hover_state()
    cs = ctrl.initial_state(np.zeros(4), plant.allocator.forward(ps.thrust, ps.tilt))
    logs: dict[str, list[FloatArray]] = {}
    for k in range(n):
        t = k * params.loop.dt
        h = _human_at(human, k, t)
        meas = plant.measure(ps, h, rng)
        cs, sig = ctrl.step(cs, meas)
        sig = dict(sig)
        sig.update(
            position=ps.p,
            velocity=ps.v,
            euler=euler_from_matrix(matrix_from_quat(ps.q)),
            omega=ps.omega,
            human=h,
            f_imu=meas.f_imu,
            gyro=meas.gyro,
            meas_euler=meas.euler,
            meas_position=meas.position,
            meas_velocity=meas.velocity,
        )
        for key, val in sig.items():
            logs.setdefault(key, []).append(np.atleast_1d(val))
        ps = plant.step(ps, sig["thrust_cmd"], sig["tilt_cmd"], h)
    times: FloatArray = np.arange(n, dtype=float) * params.loop.dt
    return SimResult(times, {k: np.array(v, dtype=float) for k, v in logs.items()}, plant)
