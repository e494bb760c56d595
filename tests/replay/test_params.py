"""Profiles, overrides and their errors."""

from __future__ import annotations

import dataclasses
import shutil
from importlib import resources

import pytest

from replay.params import (
    ParameterError,
    Params,
    apply_overrides,
    available_profiles,
    load_profile,
    valid_keys,
)


def test_both_profiles_ship_and_load() -> None:
    assert {"paper", "lab-2024-01"} <= set(available_profiles())
    assert load_profile().profile == "paper"  # default profile
    assert load_profile("lab-2024-01").profile == "lab-2024-01"


def test_paper_profile_is_table_one(paper: Params) -> None:
    # Reference values: Table I of the paper.
    assert paper.nominal.mass == 7.635
    assert paper.nominal.max_mass_ratio == 1.5
    assert paper.vehicle.handle == (0.55, 0.13, 0.0)
    assert (paper.admittance.horizontal.M, paper.admittance.horizontal.D) == (0.5, 16.0)
    tp, tv = paper.pid.position.horizontal, paper.pid.velocity.horizontal
    assert (tp.D, tp.P, tp.I) == (0.7, 4.0, 0.01)
    assert (tv.D, tv.P, tv.I) == (0.2, 0.9, 0.2)
    q = paper.dob.translational.horizontal
    assert (q.cutoff, q.order) == (15.0, 1)
    # Table I's J = 0.002 kg m^2 is replaced: 0.6 m cube of 7.635 kg -> m a^2 / 6 = 0.458 kg m^2.
    assert paper.nominal.inertia == pytest.approx((7.635 * 0.36 / 6,) * 3, abs=1e-3)
    assert all(q.order >= 2 for q in (paper.dob.rotational.roll, paper.dob.rotational.pitch, paper.dob.rotational.yaw))


def test_lab_profile_matches_lab_notes(lab: Params) -> None:
    # Reference values: shared/notes/lab-controller.md (lab firmware, Jan 2024).
    assert (lab.loop.rate_hz, lab.loop.discretization) == (200.0, "euler")
    assert lab.dob.translational.horizontal.cutoff == 1.5
    assert lab.dob.rotational.pitch.cutoff == 4.7 and lab.dob.rotational.pitch.order == 2
    assert lab.nominal.mass == 8.0 and lab.nominal.handle_arm == 0.554
    assert lab.nominal.inertia == (0.002, 0.002, 0.02)
    a = lab.admittance
    assert (a.horizontal.M, a.horizontal.D, a.horizontal.deadzone) == (0.5, 20.0, 4.0)
    assert (a.vertical.M, a.vertical.D, a.vertical.deadzone) == (0.5, 30.0, 5.0)
    assert (a.yaw.M, a.yaw.D, a.yaw.deadzone) == (0.5, 20.0, 1.0)
    r = lab.vehicle.rotors
    assert (r.r_arm, r.l_servo, r.xi) == (0.3025, 0.035, 0.01)


def test_overrides_parse_toml_values(paper: Params) -> None:
    p = apply_overrides(
        paper,
        [
            "admittance.horizontal.M=30",
            "nominal.inertia = [0.5, 0.5, 0.6]",
            "loop.discretization=zoh",
            "vehicle.rotors.spin=[-1, 1, -1, 1]",
            "pid.velocity.vertical.limit=inf",
            "dob.translational.vertical.cutoff=2.5e1",
        ],
    )
    assert p.admittance.horizontal.M == 30.0 and isinstance(p.admittance.horizontal.M, float)
    assert p.nominal.inertia == (0.5, 0.5, 0.6)
    assert p.loop.discretization == "zoh"
    assert p.vehicle.rotors.spin == (-1, 1, -1, 1)
    assert p.dob.translational.vertical.cutoff == 25.0
    assert paper.admittance.horizontal.M == 0.5  # the input is left untouched


def test_every_valid_key_can_be_set_to_its_own_value(paper: Params) -> None:
    def get(obj: object, key: str) -> object:
        for name in key.split("."):
            obj = getattr(obj, name)
        return obj

    def toml(v: object) -> str:
        if isinstance(v, tuple):
            return "[" + ", ".join(toml(x) for x in v) + "]"
        if isinstance(v, str):
            return f'"{v}"'
        return repr(v)

    keys = valid_keys()
    assert "admittance.horizontal.M" in keys and "vehicle.rotors.thrust_max" in keys
    again = apply_overrides(paper, [f"{k}={toml(get(paper, k))}" for k in keys])
    assert again == paper


@pytest.mark.parametrize(
    ("override", "fragments"),
    [
        (
            "admittance.horizontl.M=3",
            ["admittance.horizontl", "did you mean 'horizontal'", "horizontal, vertical, yaw"],
        ),
        ("admittance.horizontal.mass=3", ["admittance.horizontal.mass", "M, D, deadzone"]),
        ("bogus=1", ["'bogus'", "vehicle", "admittance"]),
        ("admittance.horizontal=3", ["is a group", "admittance.horizontal.D"]),
        ("admittance.horizontal.M.x=3", ["admittance.horizontal.M", "no sub-key"]),
        ("vehicle.mass=heavy", ["vehicle.mass", "expected a number"]),
        ("vehicle.inertia=[1, 2]", ["vehicle.inertia", "3 values"]),
        ("dob.rotational.yaw.order=1", ["dob.rotational.yaw.order", "relative degree"]),
        ("admittance.vertical.D=0", ["admittance.vertical.D", "> 0"]),
        ("loop.discretization=rk4", ["loop.discretization", "tustin"]),
        ("no-equals-sign", ["key=value"]),
    ],
)
def test_override_errors_name_the_key(paper: Params, override: str, fragments: list[str]) -> None:
    with pytest.raises(ParameterError) as info:
        apply_overrides(paper, [override])
    assert isinstance(info.value, ValueError)
    for fragment in fragments:
        assert fragment in str(info.value)


def test_load_profile_from_path_and_errors(tmp_path) -> None:  # type: ignore[no-untyped-def]
    src = resources.files("replay").joinpath("profiles", "paper.toml")
    dst = tmp_path / "mine.toml"
    with resources.as_file(src) as f:
        shutil.copy(f, dst)
    assert load_profile(dst) == load_profile("paper")
    assert load_profile(str(dst)).nominal.mass == 7.635

    with pytest.raises(ParameterError, match=r"unknown profile 'nope'; available: .*paper"):
        load_profile("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle\nmass = 1\n")
    with pytest.raises(ParameterError, match=r"bad\.toml: invalid TOML"):
        load_profile(bad)
    typo = tmp_path / "typo.toml"
    typo.write_text(dst.read_text().replace("[admittance.yaw]", "[admittance.yawn]"))
    with pytest.raises(ParameterError, match=r"typo\.toml: unknown parameter 'admittance\.yawn'"):
        load_profile(typo)
    with pytest.raises(ParameterError, match="cannot read parameter file"):
        load_profile(tmp_path / "missing.toml")


def test_params_are_frozen(paper: Params) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper.nominal.mass = 1.0  # type: ignore[misc]
