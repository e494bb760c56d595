"""What a closed-loop run consumes and returns, shared by both engines (:func:`replay.sim.run_python`, the
reference, and :mod:`replay.fastsim`, compiled): :class:`SimSetup` (prepared once by :func:`prepare`: the initial
plant and controller, the per-sample inputs, cargo events and the sensor noise drawn up front) and
:class:`SimResult`. Neither engine imports the other; :func:`replay.sim.simulate` chooses between them."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from replay.controller import Controller
from replay.params import Params
from replay.plant import Cargo, Plant, SensorNoise

__all__ = ["HumanInput", "Pulley", "SimResult", "SimSetup", "input_array", "prepare"]

FloatArray = NDArray[np.float64]
HumanInput = Callable[[float], ArrayLike] | ArrayLike | None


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
