"""Closed-loop step-by-step simulation: the controller of Fig. 4 (built from the blocks' ``step``) on the plant.

Per control sample k (rate ``params.loop.rate_hz``):

1. DOBs (Fig. 3) with the IMU sample and the wrench *applied* at k-1 (allocation forward map of the saturated
   command): ``E_f_hat``, ``E_t_hat``;
2. pHRI wrench (Eq. 8), admittance (Eq. 5-6) -> world reference position and yaw;
3. PID cascades -> ``F*`` (body) and ``T*``; compensation (Eq. 4) ``F_tilde = F* - E_f_hat``,
   ``T_tilde = T* - E_t_hat``;
4. allocation -> rotor thrusts and tilts, held for one period by the plant.

Everything logged is a time series with rows = samples, so every block can be re-run vectorized on the log.

Two engines run this loop (``simulate(..., engine=)``): :func:`run_python`, the reference, steps the blocks and
:class:`~replay.plant.Plant` in Python (~1 ms per sample); :mod:`replay.fastsim` is the same loop compiled with numba
(~0.5 µs per sample), its coefficients read from the same block objects. Both consume one :class:`SimSetup` (inputs as
arrays, sensor noise drawn up front), so they agree to rounding, noise included.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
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
from replay.plant import Cargo, Measurement, Plant, PlantState, SensorNoise
from replay.rotations import euler_from_matrix, matrix_from_quat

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


@dataclass(frozen=True)
class SimResult:
    """Simulation log. ``t`` (N,) s; ``signals[name]`` (N, k) per controller signal (see ``Controller.step``), plus
    ``"position"``/``"velocity"`` (N, 3) true CoM, world NED; ``"euler"`` (N, 3) rad true; ``"omega"`` (N, 3) rad/s;
    ``"human"`` (N, 6) N, N m body FRD; ``"external"`` (N, 3) N world NED at the CoM (wind, tether);
    ``"tension"`` (N, 1) N; ``"mass"`` (N, 1) kg and ``"com"`` (N, 3) m body FRD (truth, cargo included); actual
    rotor ``"thrust"`` (N, 4) N and ``"tilt"`` (N, 4) rad; measured ``"f_imu"``, ``"gyro"``, ``"meas_euler"``,
    ``"meas_position"``, ``"meas_velocity"``. Row k holds the signals computed at ``t[k]``. The numba engine returns
    the signals it stores as disjoint views of one row-per-step buffer and assembles the others — the blocks' packed
    inputs, what follows exactly from stored signals (``w_hat``, ``wrench_cmd``, ``external``, ``gyro``,
    ``meas_euler``), the pose-frame signals and ``human``, ``mass``, ``com`` — on first access
    (``replay.fastsim.DERIVED``, ``FRAMES``), equal bit for bit: a read-only mapping either way."""

    t: FloatArray
    signals: Mapping[str, FloatArray]
    plant: Plant

    def signal(self, name: str) -> FloatArray:
        """``signals[name]`` for a caller that reads it once: a signal the numba engine assembles on first access is
        returned without being kept in the result (the same numbers), so a whole flight log built from the result
        does not hold ~150 MB of such signals twice on a 10-minute run."""
        peek = getattr(self.signals, "peek", None)
        out: FloatArray = peek(name) if peek is not None else self.signals[name]
        return out


def input_array(signal: HumanInput, n: int, dt: float, width: int, name: str = "input") -> FloatArray:
    """``signal`` (``None``, a function ``t -> (width,)`` evaluated at ``t = k dt``, or an array with at least ``n``
    rows) as an (n, width) array: the per-sample values both engines consume."""
    if signal is None:
        return np.zeros((n, width))
    if callable(signal):
        rows = [np.asarray(signal(k * dt), dtype=float) for k in range(n)]
        out = np.array(rows, dtype=float).reshape(n, width) if n else np.zeros((0, width))
    else:
        arr = np.asarray(signal, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != width or arr.shape[0] < n:
            raise ValueError(f"{name}: expected an array of shape ({n}, {width}) (one row per sample), got {arr.shape}")
        out = arr[:n]
    return np.ascontiguousarray(out, dtype=float)


@dataclass(frozen=True)
class Pulley:
    """A weight on a tether over a pulley (experiment 2, Fig. 8a): the tether pulls the CoM along ``direction``
    (world NED unit vector) with tension ``T = m_w (g - a_w)`` while the weight, released from ``drop`` m, falls
    (its fall ``a_w`` is the vehicle's acceleration along ``direction``); once it has fallen ``drop`` m it rests on
    the ground and the tether goes slack (``T = 0``). The acceleration is the previous step's (explicit coupling)."""

    mass: float = 1.0
    drop: float = 0.73
    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)


def nominal_applied_wrench(params: Params) -> FloatArray:
    """The wrench the controller assumes was applied before its first sample: the allocated nominal hover wrench
    ``(0, 0, -m_bar g, 0, 0, 0)`` through inverse and forward allocation. A replay computes it from the parameters
    alone, so an offline replay of a simulated log reproduces the on-board estimates exactly."""
    alloc = Allocator.from_geometry(params.vehicle.rotors)
    res = alloc.inverse(np.array([0.0, 0.0, -params.nominal.mass * params.vehicle.gravity, 0.0, 0.0, 0.0]))
    w: FloatArray = alloc.applied(res)[0]
    return w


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


@dataclass(frozen=True)
class SimSetup:
    """Everything a closed-loop run consumes, prepared once for both engines: the initial plant and controller
    (the single source of every coefficient), per-sample inputs ``human`` (n, 6) and ``external`` (n, 3), cargo
    events as (sample, cargo) sorted by sample, and the sensor noise drawn up front (``Plant.sample_noise``)."""

    params: Params
    plant: Plant
    controller: Controller
    n: int
    dt: float
    human: FloatArray
    external: FloatArray
    events: tuple[tuple[int, Cargo | None], ...]
    pulley: Pulley | None
    noise: SensorNoise


def prepare(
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
) -> SimSetup:
    """The :class:`SimSetup` of :func:`simulate`'s arguments."""
    plant = Plant.from_params(params, cargo, ideal_sensors=ideal_sensors)
    ctrl = Controller.from_params(params, admittance=admittance)
    n = round(duration * params.loop.rate_hz)
    dt = params.loop.dt
    events = tuple(sorted(((round(t / dt), c) for t, c in cargo_events), key=lambda e: e[0]))
    return SimSetup(
        params,
        plant,
        ctrl,
        n,
        dt,
        input_array(human, n, dt, 6, "human"),
        input_array(external, n, dt, 3, "external"),
        events,
        pulley,
        plant.sample_noise(np.random.default_rng(seed), n),
    )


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
