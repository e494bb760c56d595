"""The pHRI controller of Fig. 4, assembled from the blocks' ``step`` (:class:`Controller`), and the allocation of the
nominal hover wrench it starts from (:func:`nominal_applied_wrench`). Both simulation engines (:mod:`replay.sim`,
:mod:`replay.fastsim`) and the vectorized replay (:mod:`replay.estimate`) are built on it; it knows nothing of the
plant or of either engine."""

from __future__ import annotations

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
from replay.plant import Measurement

__all__ = ["Controller", "ControllerState", "nominal_applied_wrench"]

FloatArray = NDArray[np.float64]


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
        applied = self.allocator.applied(alloc)[0]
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


def nominal_applied_wrench(params: Params) -> FloatArray:
    """The wrench the controller assumes was applied before its first sample: the allocated nominal hover wrench
    ``(0, 0, -m_bar g, 0, 0, 0)`` through inverse and forward allocation. A replay computes it from the parameters
    alone, so an offline replay of a simulated log reproduces the on-board estimates exactly."""
    alloc = Allocator.from_geometry(params.vehicle.rotors)
    res = alloc.inverse(np.array([0.0, 0.0, -params.nominal.mass * params.vehicle.gravity, 0.0, 0.0, 0.0]))
    w: FloatArray = alloc.applied(res)[0]
    return w
