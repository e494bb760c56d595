"""Vehicle and controller parameter sets.

A parameter set is a tree of frozen dataclasses rooted at :class:`Params`. Sets ship as TOML profiles inside the
package (``replay/profiles/*.toml``): ``paper`` (default, Table I of the paper plus documented choices where the paper
is silent) and ``lab-2024-01`` (numbers of the lab's on-board controller, Jan 2024). Every value the paper does not
give carries its reason as a comment in the TOML file.

Units are SI (m, kg, s, rad, N). Frames: world NED, body FRD.

>>> p = apply_overrides(load_profile("paper"), ["admittance.horizontal.M=30"])
>>> p.admittance.horizontal.M
30.0
"""

from __future__ import annotations

import dataclasses
import difflib
import fnmatch
import math
import stat
import tomllib
import types
import typing
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from replay.blocks.lti import METHODS
from replay.errors import ParameterError

__all__ = [
    "DEFAULT_PROFILE",
    "AdmittanceAxis",
    "AdmittanceParams",
    "Loop",
    "LowPass",
    "Nominal",
    "ParameterError",
    "Params",
    "PidGains",
    "PidParams",
    "QFilters",
    "RotationalPid",
    "RotationalQ",
    "RotorGeometry",
    "Sensors",
    "TranslationalPid",
    "TranslationalQ",
    "Vehicle",
    "apply_overrides",
    "available_profiles",
    "load_params",
    "load_profile",
    "params_from_dict",
    "valid_keys",
]

DEFAULT_PROFILE = "paper"
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class RotorGeometry:
    """Four tilting rotors on an X frame.

    Rotor i sits at ``r_arm (cos a_i, sin a_i, 0)`` in body FRD, a_i = ``arm_angles_deg[i]`` measured from body x
    toward body y. Its servo tilts the thrust about the arm axis by theta_i; thrust direction
    ``d_i = -cos(theta_i) e_z + sin(theta_i) t_i`` with ``t_i = (-sin a_i, cos a_i, 0)``. The rotor's reaction (drag)
    torque on the airframe is ``spin_i * xi * F_i * d_i``.
    """

    r_arm: float
    l_servo: float
    xi: float
    arm_angles_deg: tuple[float, ...]
    spin: tuple[int, ...]
    thrust_min: float
    thrust_max: float
    servo_limit: float
    motor_time_constant: float
    servo_time_constant: float


@dataclass(frozen=True)
class Vehicle:
    """The physical vehicle (simulator truth), without cargo. ``com`` and ``handle`` in body FRD, m."""

    mass: float
    inertia: Vec3
    com: Vec3
    handle: Vec3
    gravity: float
    rotors: RotorGeometry


@dataclass(frozen=True)
class Sensors:
    """Sensor models of the simulator (IMU at the CoM; pose from a tracking camera)."""

    accel_noise_std: float
    accel_bias: Vec3
    gyro_noise_std: float
    gyro_bias: Vec3
    attitude_noise_std: float
    pose_rate_hz: float
    pose_latency_s: float
    position_noise_std: float
    velocity_noise_std: float


@dataclass(frozen=True)
class Nominal:
    """Nominal model the controller believes in: m_bar, J_bar, payload range, handle arm for Eq. (8), and the
    handle's lateral offset (``y_h - y_c``, m; 0 when a profile does not give it) for the yaw torque of a push."""

    mass: float
    max_mass_ratio: float
    inertia: Vec3
    handle_arm: float
    handle_lateral: float = 0.0

    @property
    def handle_vector(self) -> Vec3:
        """m, body FRD: the nominal ᴮp_h - ᴮp_c (Eq. 2) — ``(handle_arm, handle_lateral, 0)``; what the estimators
        and the event timeline use (never the simulator's ``vehicle.handle`` / ``vehicle.com``)."""
        return (self.handle_arm, self.handle_lateral, 0.0)


@dataclass(frozen=True)
class Loop:
    """Controller sample rate and the discretization of every continuous block."""

    rate_hz: float
    discretization: str

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class LowPass:
    """Unit-DC-gain low-pass: order 1 ``wc/(s+wc)``, order 2 ``wc^2/(s^2 + 2 zeta wc s + wc^2)``."""

    cutoff: float
    order: int
    damping: float = 0.7071067811865476


@dataclass(frozen=True)
class TranslationalQ:
    horizontal: LowPass
    vertical: LowPass


@dataclass(frozen=True)
class RotationalQ:
    roll: LowPass
    pitch: LowPass
    yaw: LowPass


@dataclass(frozen=True)
class QFilters:
    translational: TranslationalQ
    rotational: RotationalQ


@dataclass(frozen=True)
class AdmittanceAxis:
    """Eq. (5): 1/(M s^2 + D s). ``deadzone`` on the estimated force (N) or torque (N m)."""

    M: float
    D: float
    deadzone: float


@dataclass(frozen=True)
class AdmittanceParams:
    horizontal: AdmittanceAxis
    vertical: AdmittanceAxis
    yaw: AdmittanceAxis


@dataclass(frozen=True)
class PidGains:
    """Table I form (D s^2 + P s + I)/s; ``limit`` clamps the output (inf = none)."""

    D: float
    P: float
    I: float
    limit: float


@dataclass(frozen=True)
class TranslationalPid:
    horizontal: PidGains
    vertical: PidGains


@dataclass(frozen=True)
class RotationalPid:
    roll_pitch: PidGains
    yaw: PidGains


@dataclass(frozen=True)
class PidParams:
    """Cascade gains: position -> velocity (K_tp), velocity -> acceleration (K_tv), attitude -> rate (K_rp),
    rate -> angular acceleration (K_rv). ``derivative_cutoff`` (rad/s) is the pole of the derivative filter.
    ``rate_inertia`` (kg m^2, body axes) turns the rate loop's angular-acceleration command into torque,
    ``T* = rate_inertia * alpha*`` (Eq. 10 writes J_bar here)."""

    position: TranslationalPid
    velocity: TranslationalPid
    attitude: RotationalPid
    rate: RotationalPid
    derivative_cutoff: float
    rate_inertia: Vec3


@dataclass(frozen=True)
class Params:
    """A complete parameter set."""

    profile: str
    description: str
    vehicle: Vehicle
    sensors: Sensors
    nominal: Nominal
    loop: Loop
    dob: QFilters
    admittance: AdmittanceParams
    pid: PidParams


# ---------------------------------------------------------------------------------------------------------------------
# building from plain data


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _convert(value: Any, tp: Any, key: str) -> Any:
    """Convert a TOML value to the field type ``tp`` or raise ParameterError naming ``key``."""
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ParameterError(f"{key}: expected a table, got {value!r}")
        return _build(tp, value, key)  # type: ignore[arg-type]
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ParameterError(f"{key}: expected an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ParameterError(f"{key}: expected an array of {len(args)} values, got {len(value)}: {value!r}")
        return tuple(_convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParameterError(f"{key}: expected a number, got {value!r}")
        try:
            return float(value)
        except OverflowError:  # an integer beyond any float
            raise ParameterError(f"{key}: expected a number, got an integer of {int(value).bit_length()} bits, "
                                 f"beyond any float") from None
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ParameterError(f"{key}: expected a string, got {value!r}")
        return value
    if isinstance(tp, types.UnionType):  # pragma: no cover - no unions in the tree today
        raise ParameterError(f"{key}: union types are not supported")
    raise ParameterError(f"{key}: unsupported field type {tp!r}")  # pragma: no cover


def _build(cls: type, data: Mapping[str, Any], path: str) -> Any:
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ParameterError(_unknown_message(_join(path, unknown[0]), unknown[0], list(fields)))
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = _join(path, name)
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], key)
        elif f.default is dataclasses.MISSING:
            raise ParameterError(f"missing parameter {key!r}")
    return cls(**kwargs)


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _unknown_message(key: str, name: str, valid: list[str]) -> str:
    parent = key.rpartition(".")[0]
    where = f" under {parent!r}" if parent else ""
    close = difflib.get_close_matches(name, valid, n=3)
    hint = f" (did you mean {' or '.join(map(repr, close))}?)" if close else ""
    return f"unknown parameter {key!r}{hint}; valid keys{where}: {', '.join(valid)}"


def params_from_dict(data: Mapping[str, Any]) -> Params:
    """Build and validate :class:`Params` from a nested mapping (the parsed TOML)."""
    params: Params = _build(Params, data, "")
    _validate(params)
    return params


@dataclass(frozen=True)
class _Range:
    """The values a numeric parameter may take: finite (``inf`` only where ``allow_inf``), ``lo`` <= x (< x when
    ``lo_open``), x <= ``hi``; on ``|x|`` when ``magnitude``. ``unit`` is shown in the message."""

    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False
    allow_inf: bool = False
    magnitude: bool = False
    note: str = ""

    def problem(self, value: float) -> str | None:
        """Why ``value`` is out of range (``None`` when it is fine)."""
        if math.isnan(value) or (math.isinf(value) and not self.allow_inf):
            return f"must be {self.describe()}" if self.allow_inf else "must be a finite number"
        x = abs(value) if self.magnitude else value
        if (x > self.lo if self.lo_open else x >= self.lo) and x <= self.hi:
            return None
        return f"must be {self.describe()}"

    def describe(self) -> str:
        low = f"{'> ' if self.lo_open else '>= '}{self.lo:g}"
        high = "" if math.isinf(self.hi) else f" and <= {self.hi:g}"
        unit = f" {self.unit}" if self.unit else ""
        what = f"nonzero, |x| {low}{high}" if self.magnitude else f"{low}{high}"
        return f"{what}{unit}{f' ({self.note})' if self.note else ''}"


# The range of every numeric parameter, by dotted key ("*" matches one level; an array's range applies to each entry).
# Lower bounds follow the physics (masses, inertias, rates > 0; gains, noise, time constants >= 0); upper bounds are
# generous (orders of magnitude beyond any multirotor) and keep the arithmetic finite: 1e308 kg or a 1e9 s latency
# would only overflow or exhaust memory later. The first matching key wins; a key with no entry must still be finite
# (tests/replay/test_params_hardening.py checks that every key has one).
_RANGES: tuple[tuple[str, _Range], ...] = (
    ("vehicle.mass", _Range(1e-3, 1e4, "kg")),
    ("vehicle.inertia", _Range(1e-6, 1e4, "kg m^2")),
    ("vehicle.com", _Range(-100.0, 100.0, "m")),
    ("vehicle.handle", _Range(-100.0, 100.0, "m")),
    ("vehicle.gravity", _Range(0.0, 100.0, "m/s^2", lo_open=True)),
    ("vehicle.rotors.r_arm", _Range(1e-3, 100.0, "m")),
    ("vehicle.rotors.l_servo", _Range(-100.0, 100.0, "m")),
    ("vehicle.rotors.xi", _Range(0.0, 1.0, "m")),
    ("vehicle.rotors.arm_angles_deg", _Range(-360.0, 360.0, "deg")),
    ("vehicle.rotors.thrust_min", _Range(0.0, 1e6, "N")),
    ("vehicle.rotors.thrust_max", _Range(0.0, 1e6, "N", lo_open=True)),
    ("vehicle.rotors.servo_limit", _Range(0.0, math.pi, "rad", lo_open=True)),
    ("vehicle.rotors.*_time_constant", _Range(0.0, 10.0, "s")),
    ("sensors.accel_noise_std", _Range(0.0, 100.0, "m/s^2")),
    ("sensors.accel_bias", _Range(-100.0, 100.0, "m/s^2")),
    ("sensors.gyro_noise_std", _Range(0.0, 100.0, "rad/s")),
    ("sensors.gyro_bias", _Range(-100.0, 100.0, "rad/s")),
    ("sensors.attitude_noise_std", _Range(0.0, math.pi, "rad")),
    ("sensors.pose_rate_hz", _Range(0.0, 1e5, "Hz", lo_open=True)),
    ("sensors.pose_latency_s", _Range(0.0, 10.0, "s")),
    ("sensors.position_noise_std", _Range(0.0, 100.0, "m")),
    ("sensors.velocity_noise_std", _Range(0.0, 100.0, "m/s")),
    ("nominal.mass", _Range(1e-3, 1e4, "kg")),
    ("nominal.max_mass_ratio", _Range(1.0, 100.0)),
    ("nominal.inertia", _Range(1e-6, 1e4, "kg m^2")),
    ("nominal.handle_arm", _Range(1e-3, 100.0, "m", magnitude=True)),
    ("nominal.handle_lateral", _Range(-100.0, 100.0, "m")),
    ("loop.rate_hz", _Range(1.0, 1e5, "Hz")),
    ("dob.*.*.cutoff", _Range(0.0, 1e5, "rad/s", lo_open=True)),
    ("dob.*.*.damping", _Range(0.0, 100.0, lo_open=True)),
    ("admittance.*.M", _Range(0.0, 1e6)),
    ("admittance.*.D", _Range(0.0, 1e6, lo_open=True)),
    ("admittance.*.deadzone", _Range(0.0, 1e6)),
    ("pid.*.*.D", _Range(0.0, 1e6)),
    ("pid.*.*.P", _Range(0.0, 1e6)),
    ("pid.*.*.I", _Range(0.0, 1e6)),
    ("pid.*.*.limit", _Range(0.0, math.inf, lo_open=True, allow_inf=True, note="inf for none")),
    ("pid.derivative_cutoff", _Range(0.0, 1e5, "rad/s", lo_open=True)),
    ("pid.rate_inertia", _Range(1e-6, 1e4, "kg m^2")),
)


def _range_for(key: str) -> _Range | None:
    """The :data:`_RANGES` entry of ``key`` (``vehicle.inertia[2]`` -> ``vehicle.inertia``)."""
    parts = key.partition("[")[0].split(".")
    for pattern, rng in _RANGES:
        pat = pattern.split(".")
        if len(pat) == len(parts) and all(fnmatch.fnmatchcase(k, q) for k, q in zip(parts, pat, strict=True)):
            return rng
    return None


def _numeric_leaves(obj: Any, prefix: str = "") -> Iterator[tuple[str, float]]:
    """(dotted key, value) of every float in the tree under ``obj`` (array entries as ``key[i]``)."""
    for f in dataclasses.fields(obj):
        key = _join(prefix, f.name)
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            yield from _numeric_leaves(value, key)
        elif isinstance(value, tuple):
            yield from ((f"{key}[{i}]", v) for i, v in enumerate(value) if isinstance(v, float))
        elif isinstance(value, float):
            yield key, value


def _validate(p: Params) -> None:
    for key, value in _numeric_leaves(p):
        rng = _range_for(key)
        problem = rng.problem(value) if rng else (None if math.isfinite(value) else "must be a finite number")
        if problem:
            raise ParameterError(f"{key} {problem}, got {value!r}")
    # what a single range cannot say
    if p.loop.discretization not in METHODS:
        raise ParameterError(f"loop.discretization must be one of {', '.join(METHODS)}, got {p.loop.discretization!r}")
    r = p.vehicle.rotors
    if not (len(r.arm_angles_deg) == len(r.spin) == 4):
        raise ParameterError("vehicle.rotors.arm_angles_deg and vehicle.rotors.spin need 4 entries each")
    if any(s not in (-1, 1) for s in r.spin):
        raise ParameterError(f"vehicle.rotors.spin entries must be +1 or -1, got {r.spin}")
    if not r.thrust_min < r.thrust_max:
        raise ParameterError(f"need 0 <= vehicle.rotors.thrust_min < thrust_max, got {r.thrust_min}, {r.thrust_max}")
    for axis in ("horizontal", "vertical"):
        q: LowPass = getattr(p.dob.translational, axis)
        if q.order not in (1, 2):  # relative degree >= 1 (paper Sec. III-A)
            raise ParameterError(f"dob.translational.{axis}.order must be 1 or 2, got {q.order}")
    for axis in ("roll", "pitch", "yaw"):
        q = getattr(p.dob.rotational, axis)
        if q.order != 2:  # relative degree >= 2 so that Q_r * J s is proper (paper Sec. III-A)
            raise ParameterError(f"dob.rotational.{axis}.order must be 2 (relative degree >= 2), got {q.order}")


# ---------------------------------------------------------------------------------------------------------------------
# profiles and overrides


def available_profiles() -> list[str]:
    """Names of the profiles shipped in ``replay/profiles``."""
    root = resources.files("replay").joinpath("profiles")
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def load_profile(name_or_path: str | Path = DEFAULT_PROFILE) -> Params:
    """Load a shipped profile by name (``"paper"``, ``"lab-2024-01"``) or a TOML file by path."""
    text: str
    source: str
    path = Path(name_or_path)
    if isinstance(name_or_path, Path) or path.suffix == ".toml" or path.is_file():
        text = _read_parameter_file(path)
        source = str(path)
    else:
        res = resources.files("replay").joinpath("profiles", f"{name_or_path}.toml")
        if not res.is_file():
            raise ParameterError(
                f"unknown profile {str(name_or_path)!r}; available: {', '.join(available_profiles())} (or a .toml path)"
            )
        text = res.read_text(encoding="utf-8")
        source = f"profile {name_or_path!r}"
    try:
        data = tomllib.loads(text)
    except ValueError as err:  # TOMLDecodeError, or int()'s own error that tomllib lets through
        raise ParameterError(f"{source}: invalid TOML: {err}") from err
    try:
        return params_from_dict(data)
    except ParameterError as err:
        raise ParameterError(f"{source}: {err}") from err


def _read_parameter_file(path: Path) -> str:
    """The text of a TOML parameter file; :class:`ParameterError` naming the file for one we cannot read, one that is
    not a regular file (a FIFO would block for ever) or one that is not UTF-8 text (a binary file)."""
    where = f"parameter file {str(path)!r}"
    try:
        st = path.stat()
        if not stat.S_ISREG(st.st_mode):
            raise ParameterError(f"cannot read {where}: not a regular file")
        data = path.read_bytes()
    except OSError as err:
        raise ParameterError(f"cannot read {where}: {err.strerror or err}") from err
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ParameterError(f"{where} is not a TOML text file: byte 0x{data[err.start]:02x} at offset {err.start} "
                             f"is not UTF-8") from None


def _leaf_keys(cls: Any, prefix: str = "") -> list[str]:
    out: list[str] = []
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        key = _join(prefix, f.name)
        tp = hints[f.name]
        out.extend(_leaf_keys(tp, key) if dataclasses.is_dataclass(tp) else [key])
    return out


def valid_keys() -> list[str]:
    """Every dotted key accepted by :func:`apply_overrides`."""
    return _leaf_keys(Params)


def _parse_value(text: str, key: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word, accepted only where a string is expected
    except ValueError as err:  # tomllib lets int()'s own errors through (an integer of more than 4300 digits)
        raise ParameterError(f"{key}: cannot read the value: {str(err).partition(';')[0]}") from None


def _replace_path(obj: Any, names: list[str], raw: Any, done: str) -> Any:
    name = names[0]
    fields = [f.name for f in dataclasses.fields(obj)]
    key = _join(done, name)
    if name not in fields:
        raise ParameterError(_unknown_message(key, name, fields))
    tp = _hints(type(obj))[name]
    if len(names) == 1:
        if dataclasses.is_dataclass(tp):
            sub = ", ".join(_leaf_keys(tp, key))
            raise ParameterError(f"{key!r} is a group, not a value; set one of: {sub}")
        return dataclasses.replace(obj, **{name: _convert(raw, tp, key)})
    if not dataclasses.is_dataclass(tp):
        raise ParameterError(f"{key!r} is a value and has no sub-key {names[1]!r}")
    return dataclasses.replace(obj, **{name: _replace_path(getattr(obj, name), names[1:], raw, key)})


def apply_overrides(params: Params, overrides: Iterable[str]) -> Params:
    """Apply ``--set key=value`` overrides and return a new, validated :class:`Params`.

    ``key`` is a dotted path into the dataclass tree (``admittance.horizontal.M``); ``value`` is a TOML scalar or
    array (``30``, ``1.5e-2``, ``[0.5, 0.5, 0.46]``, ``"tustin"``; a bare word is accepted for string fields).
    Unknown keys raise :class:`ParameterError` naming the key and listing the valid keys at that level.
    """
    for item in overrides:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ParameterError(f"override {item!r} is not of the form key=value")
        params = _replace_path(params, key.split("."), _parse_value(value.strip(), key), "")
    _validate(params)
    return params


def load_params(profile: str | Path = DEFAULT_PROFILE, overrides: Iterable[str] | None = ()) -> Params:
    """A profile with ``--set`` overrides applied (``None``: none): ``apply_overrides(load_profile(profile),
    overrides)``, what every command's ``--profile`` / ``--set`` pair means
    (:func:`palletrone_logs.clikit.add_profile`)."""
    return apply_overrides(load_profile(profile), overrides or ())
