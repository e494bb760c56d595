"""Closed-loop step-by-step simulation: the controller of Fig. 4 (built from the blocks' ``step``) on the plant.

Per control sample k (rate ``params.loop.rate_hz``):

1. DOBs (Fig. 3) with the IMU sample and the wrench *applied* at k-1 (allocation forward map of the saturated
   command): ``E_f_hat``, ``E_t_hat``;
2. pHRI wrench (Eq. 8), admittance (Eq. 5-6) -> world reference position and yaw;
3. PID cascades -> ``F*`` (body) and ``T*``; compensation (Eq. 4) ``F_tilde = F* - E_f_hat``,
   ``T_tilde = T* - E_t_hat``;
4. allocation -> rotor thrusts and tilts, held for one period by the plant.

Everything logged is a time series with rows = samples, so every block can be re-run vectorized on the log.

Two engines run this loop (``simulate(..., engine=)``): :func:`run_python`, the reference, steps the blocks
(:class:`~replay.controller.Controller`) and :class:`~replay.plant.Plant` in Python (~1 ms per sample);
:mod:`replay.fastsim` is the same loop compiled with numba (~0.5 µs per sample), its coefficients read from the same
block objects. Both consume one :class:`~replay.simsetup.SimSetup` (inputs as arrays, sensor noise drawn up front), so
they agree to rounding, noise included. This module is the dispatcher and the reference engine; the compiled engine
imports only :mod:`replay.controller` and :mod:`replay.simsetup`, never this module.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from replay.controller import Controller, ControllerState, nominal_applied_wrench
from replay.params import Params
from replay.plant import Cargo, PlantState
from replay.rotations import euler_from_matrix, matrix_from_quat
from replay.simsetup import HumanInput, Pulley, SimResult, SimSetup, input_array, prepare

__all__ = [
    "ENGINES",
    "Controller",
    "ControllerState",
    "Pulley",
    "SimResult",
    "SimSetup",
    "input_array",
    "nominal_applied_wrench",
    "prepare",
    "resolve_engine",
    "run_python",
    "simulate",
]

FloatArray = NDArray[np.float64]


ENGINES = ("auto", "python", "numba")


def resolve_engine(engine: str) -> str:
    """``"python"`` or ``"numba"``; ``"auto"`` is numba when :mod:`replay.fastsim` (numba) imports, else python."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    if engine == "auto":
        try:
            import replay.fastsim  # noqa: F401
        except ImportError:
            return "python"
        return "numba"
    return engine


def simulate(
    params: Params,
    duration: float,
    *,
    human: HumanInput = None,
    cargo: Cargo | None = None,
    cargo_events: Sequence[tuple[float, Cargo | None]] = (),
    external: HumanInput = None,
    pulley: Pulley | None = None,
    seed: int = 0,
    ideal_sensors: bool = False,
    admittance: bool = True,
    engine: str = "auto",
) -> SimResult:
    """Run the closed loop for ``duration`` s from hover at the origin.

    ``human``: ``None``, a function ``t -> (6,)`` or an array (N, 6) of ``(H_f, H_t)`` N, N m body FRD at the handle.
    ``cargo``: loaded from the start; ``cargo_events``: ``(t_s, cargo)`` from that time on (``None`` unloads).
    ``external``: a force at the CoM, not at the handle — ``None``, ``t -> (3,)`` or (N, 3), N world NED (wind).
    ``pulley``: a tethered weight (:class:`Pulley`), a force at the CoM as well.
    ``seed``: the sensor noise, drawn up front (:meth:`Plant.sample_noise`), so both engines see the same noise.
    ``engine``: ``"python"`` (this module, the reference), ``"numba"`` (:mod:`replay.fastsim`, the same loop
    compiled; agrees with the reference to rounding) or ``"auto"`` (numba when importable).
    """
    resolved = resolve_engine(engine)
    setup = prepare(
        params,
        duration,
        human=human,
        cargo=cargo,
        cargo_events=cargo_events,
        external=external,
        pulley=pulley,
        seed=seed,
        ideal_sensors=ideal_sensors,
        admittance=admittance,
    )
    if resolved == "numba" and setup.n > 0:
        from replay.fastsim import run_setup

        return run_setup(setup)
    return run_python(setup)


def run_python(setup: SimSetup) -> SimResult:
    """The reference closed loop: the blocks' ``step`` and :class:`Plant`, one sample at a time."""
    params, plant, ctrl, n, dt, pulley = setup.params, setup.plant, setup.controller, setup.n, setup.dt, setup.pulley
    events = list(setup.events)
    ps: PlantState = plant.hover_state()
    cs = ctrl.initial_state(np.zeros(4), nominal_applied_wrench(params))
    logs: dict[str, list[FloatArray]] = {}
    v_prev = ps.v.copy()
    fallen = 0.0
    p_start = ps.p.copy()
    for k in range(n):
        while events and events[0][0] <= k:
            plant, ps = plant.with_cargo(params, events.pop(0)[1], ps)
        h = setup.human[k]
        ext = setup.external[k]
        tension = 0.0
        if pulley is not None:
            d = np.asarray(pulley.direction, dtype=float)
            fallen = float((ps.p - p_start) @ d)
            a_w = float((ps.v - v_prev) @ d) / dt if k else 0.0
            if fallen < pulley.drop:
                tension = max(0.0, pulley.mass * (params.vehicle.gravity - a_w))  # m_w (g - a_w), slack at 0
            ext = ext + tension * d
        meas = plant.measure(ps, h, None, ext, noise=setup.noise.row(k))
        cs, sig = ctrl.step(cs, meas)
        sig = dict(sig)
        sig.update(
            position=ps.p,
            velocity=ps.v,
            euler=euler_from_matrix(matrix_from_quat(ps.q)),
            omega=ps.omega,
            human=h,
            external=ext,
            tension=np.array([tension]),
            mass=np.array([plant.mass]),
            com=plant.com,
            thrust=ps.thrust,
            tilt=ps.tilt,
            f_imu=meas.f_imu,
            gyro=meas.gyro,
            meas_euler=meas.euler,
            meas_position=meas.position,
            meas_velocity=meas.velocity,
        )
        for key, val in sig.items():
            logs.setdefault(key, []).append(np.atleast_1d(val))
        v_prev = ps.v.copy()
        ps = plant.step(ps, sig["thrust_cmd"], sig["tilt_cmd"], h, ext)
    times: FloatArray = np.arange(n, dtype=float) * dt
    return SimResult(times, {k: np.array(v, dtype=float).reshape(n, -1) for k, v in logs.items()}, plant)
