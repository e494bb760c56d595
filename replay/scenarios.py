"""The simulator's scenarios: the paper's experiments (Sec. IV) and two for identification and disturbances.

Every scenario gives the human wrench at the handle as a function of time (body FRD: ``H_f`` N, ``H_t`` N m), plus
cargo events, forces that do not act at the handle (wind, a tether), and the parameter overrides it needs. Pushes are
raised-cosine pulses (smooth, like a person's push) so the closed loop stays inside the actuator limits.

=====================  ==============================================================================================
``exp1-4dof``          Fig. 7: sequential pushes along x, y and z, then a yaw twist (each out and back).
``exp2-pulley``        Fig. 8: no human; a 1 kg weight on a pulley dropped from 0.73 m pulls the vehicle along +x
                       until it lands and the tether goes slack. The three tunings of Fig. 8(b) are ``--set``
                       overrides of ``admittance.horizontal.M`` / ``.D`` (defaults: Table I).
``exp3-cargo``         Fig. 9: 2.93 kg cargo on board from the start, a person walking an arbitrary path: forward,
                       a turn, sideways and up and down, all mixed.
``ident-excitation``   hover, 2.93 kg cargo placed at t = 6 s, 0.1 m off-centre, vertical pushes (for the
                       handle arm) and yaw and roll/pitch torque excitation (for inertia) in both mass segments.
``wind-gust``          a gust at the CoM (not at the handle: force without the matching torque), then a real push.
=====================  ==============================================================================================
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from replay.errors import ReplayError
from replay.plant import Cargo
from replay.simsetup import Pulley

FloatArray = NDArray[np.float64]
Profile = Callable[[FloatArray], FloatArray]  # t (N,) s -> (N, k)

CARGO_MASS = 2.93  # kg, Sec. IV-C


class ScenarioError(ReplayError, ValueError):
    """Unknown scenario name or bad scenario option."""


def pulse(t: FloatArray, start: float, end: float, ramp: float = 0.3) -> FloatArray:
    """A raised-cosine pulse of height 1 on [start, end] with ``ramp`` s smooth edges; ``t`` (N,) s -> (N,)."""
    t = np.asarray(t, dtype=float)
    up = np.clip((t - start) / ramp, 0.0, 1.0)
    down = np.clip((end - t) / ramp, 0.0, 1.0)
    out: FloatArray = 0.5 * (1 - np.cos(np.pi * np.minimum(up, down)))
    return out


@dataclass(frozen=True)
class Push:
    """One pulse of the human wrench: ``amplitude`` on channel ``axis`` (0-2 force N, 3-5 torque N m, body FRD)."""

    axis: int
    amplitude: float
    start: float
    end: float
    ramp: float = 0.3


def pushes_profile(pushes: Sequence[Push]) -> Profile:
    def profile(t: FloatArray) -> FloatArray:
        out = np.zeros((np.asarray(t).shape[0], 6))
        for p in pushes:
            out[:, p.axis] += p.amplitude * pulse(t, p.start, p.end, p.ramp)
        return out

    return profile


@dataclass(frozen=True)
class Scenario:
    """What a scenario applies. ``human`` and ``external`` are profiles ``t (N,) -> (N, 6)`` / ``(N, 3)``."""

    name: str
    description: str
    duration: float
    human: Profile
    cargo: Cargo | None = None
    cargo_events: tuple[tuple[float, Cargo | None], ...] = ()
    external: Profile | None = None
    pulley: Pulley | None = None
    overrides: tuple[str, ...] = ()
    notes: dict[str, str] = field(default_factory=dict)


def _exp1() -> Scenario:
    f, tq = 15.0, 3.0
    p = []
    for i, (axis, amp) in enumerate([(0, f), (1, f), (2, f), (5, tq)]):  # x, y, z (+z = pushing down), yaw
        t0 = 0.8 + 3.0 * i
        p += [Push(axis, amp, t0, t0 + 1.2), Push(axis, -amp, t0 + 1.5, t0 + 2.7)]  # out and back
    return Scenario("exp1-4dof", "Fig. 7: sequential x, y, z pushes (15 N) and a yaw twist (3 N m)", 13.0,
                    pushes_profile(p), notes={"pushes": "x 0.8-3.5 s, y 3.8-6.5 s, z 6.8-9.5 s, yaw 9.8-12.5 s"})


def _exp2() -> Scenario:
    return Scenario("exp2-pulley", "Fig. 8: a 1 kg weight on a pulley, dropped from 0.73 m, pulls along +x", 5.0,
                    pushes_profile([]), pulley=Pulley(1.0, 0.73, (1.0, 0.0, 0.0)),
                    notes={"tunings": "Fig. 8(b): --set admittance.horizontal.D=8 / admittance.horizontal.M=30"})


def _exp3() -> Scenario:
    cargo = Cargo(CARGO_MASS, (0.0, 0.0, -0.25))  # on the top surface (z up is negative in FRD)

    def human(t: FloatArray) -> FloatArray:
        out = np.zeros((t.shape[0], 6))
        walk = pulse(t, 0.8, 11.0, 1.0)
        out[:, 0] = 12.0 * walk * (0.7 + 0.3 * np.sin(0.8 * t))  # pushing forward while walking
        out[:, 1] = 6.0 * np.sin(0.7 * t) * walk  # steering sideways
        out[:, 2] = 8.0 * np.sin(0.5 * t + 1.0) * pulse(t, 2.0, 10.0, 1.0)  # lifting over / down
        out[:, 5] = 2.0 * np.sin(0.6 * t) * pulse(t, 1.5, 9.5, 1.0)  # turning the cart
        return out

    return Scenario("exp3-cargo", "Fig. 9: 2.93 kg cargo, a person walking an arbitrary path", 12.0, human,
                    cargo=cargo, notes={"cargo": f"{CARGO_MASS} kg at body (0, 0, -0.25) m from the start"})


def _ident(load_at: float = 6.0) -> Scenario:
    cargo = Cargo(CARGO_MASS, (0.1, 0.05, -0.25))  # off-centre: moves the CoM by ~2.5 cm in x
    p = []
    for t0 in (0.8, load_at + 1.2):  # excitation, then a second of quiet hover before and after the cargo
        p += [Push(2, 12.0, t0, t0 + 0.8, 0.25), Push(2, -12.0, t0 + 1.0, t0 + 1.8, 0.25),  # vertical
              Push(5, 4.0, t0 + 2.0, t0 + 2.5, 0.2), Push(5, -4.0, t0 + 2.7, t0 + 3.2, 0.2),  # yaw
              Push(3, 2.0, t0 + 3.4, t0 + 3.8, 0.15), Push(3, -2.0, t0 + 3.9, t0 + 4.3, 0.15)]  # roll
    return Scenario("ident-excitation", f"hover, {CARGO_MASS} kg cargo loaded at {load_at} s off-centre, vertical "
                    "pushes, yaw and roll excitation in both mass segments", 2 * load_at, pushes_profile(p),
                    cargo_events=((load_at, cargo),),
                    notes={"cargo": f"{CARGO_MASS} kg at body (0.1, 0.05, -0.25) m from t = {load_at} s"})


def _gust() -> Scenario:
    def gust(t: FloatArray) -> FloatArray:
        out = np.zeros((t.shape[0], 3))
        out[:, 0] = 10.0 * pulse(t, 0.8, 2.3, 0.4)  # 10 N from the south, at the CoM
        out[:, 1] = -6.0 * pulse(t, 1.3, 2.8, 0.4)
        return out

    return Scenario("wind-gust", "a 10 N gust at the CoM (0.8-2.8 s), then a real 10 N push at the handle "
                    "(3.5-5 s)", 5.5, pushes_profile([Push(0, 10.0, 3.5, 5.0)]), external=gust,
                    notes={"gust": "world NED force at the CoM, 0.8-2.8 s", "push": "x 10 N at the handle, 3.5-5 s"})


SCENARIOS: dict[str, Callable[[], Scenario]] = {
    "exp1-4dof": _exp1,
    "exp2-pulley": _exp2,
    "exp3-cargo": _exp3,
    "ident-excitation": _ident,
    "wind-gust": _gust,
}


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]()
    except KeyError:
        raise ScenarioError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}") from None
