"""NaN, inf and out-of-range parameters, unreadable profiles and bad numeric options (issue 12, items 4 and 11).

Every numeric parameter, from a profile file or ``--set``, is finite and in its range (``replay.params._RANGES``);
every CLI that takes ``--set`` refuses a bad one with exit 2 and one line naming the key and the value received.
A binary ``--profile`` is our error naming the file; ``--duration nan`` and friends are usage errors naming the option.
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import pytest

from palletrone_logs.writers import write
from replay import params as params_module
from replay.params import ParameterError, Params, apply_overrides, load_profile, valid_keys
from replay.scenarios import get_scenario
from replay.simlog import run_scenario, to_flight_log

HUGE_INT = "1" + "0" * 400  # an integer beyond any float

BAD_VALUES = [  # (--set, what the one line says)
    ("admittance.horizontal.M=nan", "admittance.horizontal.M must be a finite number, got nan"),
    ("nominal.mass=inf", "nominal.mass must be a finite number, got inf"),
    ("vehicle.inertia=[0.458, -inf, 0.458]", "vehicle.inertia[1] must be a finite number, got -inf"),
    ("pid.position.horizontal.limit=nan", "pid.position.horizontal.limit must be > 0 (inf for none), got nan"),
    ("nominal.mass=1e308", "nominal.mass must be >= 0.001 and <= 10000 kg, got 1e+308"),
    ("vehicle.mass=0", "vehicle.mass must be >= 0.001 and <= 10000 kg, got 0.0"),
    ("nominal.inertia=[0.458, 0.458, -0.1]", "nominal.inertia[2] must be >= 1e-06 and <= 10000 kg m^2, got -0.1"),
    ("pid.velocity.horizontal.P=-0.9", "pid.velocity.horizontal.P must be >= 0 and <= 1e+06, got -0.9"),
    ("loop.rate_hz=0", "loop.rate_hz must be >= 1 and <= 100000 Hz, got 0.0"),
    ("vehicle.rotors.motor_time_constant=-0.04",
     "vehicle.rotors.motor_time_constant must be >= 0 and <= 10 s, got -0.04"),
    ("sensors.pose_latency_s=1e9", "sensors.pose_latency_s must be >= 0 and <= 10 s, got 1000000000.0"),
    (f"vehicle.mass={HUGE_INT}", "vehicle.mass: expected a number, got an integer of 1329 bits, beyond any float"),
]


@pytest.fixture(scope="module")
def tiny_flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """exp3-cargo, 0.5 s, simulated and written by the project's MCAP writer."""
    p = load_profile("paper")
    log = to_flight_log(run_scenario(get_scenario("exp3-cargo"), p, duration=0.5), p, name="tiny", aux_rate_hz=200.0)
    return write(log, tmp_path_factory.mktemp("tiny") / "tiny.mcap")


def _replay(argv: list[str]) -> int:
    from replay.cli import main

    return main(argv)


def _ident(argv: list[str]) -> int:
    from ident.cli import main

    return main(argv)


def _review(argv: list[str]) -> int:
    from dashboards.cli import main

    return main(argv)


# (prog, main, argv before --set) for every CLI that takes --set; {log} is a small flight, {out} a fresh output name
CLIS: dict[str, tuple[str, Callable[[list[str]], int], list[str]]] = {
    "replay-simulate": ("palletrone-replay", _replay, ["simulate", "exp3-cargo", "-o", "{out}.mcap", "--duration",
                                                       "0.1"]),
    "replay-estimate": ("palletrone-replay", _replay, ["estimate", "{log}"]),
    "replay-whatif": ("palletrone-replay", _replay, ["whatif", "{log}"]),
    "replay-analyze": ("palletrone-replay", _replay, ["analyze"]),
    "ident-regress": ("palletrone-ident regress", _ident, ["regress", "{log}", "--baselines", "{out}-baselines"]),
    "ident": ("palletrone-ident", _ident, ["{log}"]),
    "ident-compare": ("palletrone-ident compare", _ident, ["compare", "{log}"]),
    "ident-batch": ("palletrone-ident batch", _ident, ["batch", "{log}", "-o", "{out}.parquet"]),
    "review": ("palletrone-review", _review, ["{log}", "-o", "{out}.rrd", "--no-progress"]),
}


def _argv(template: list[str], log: Path, out: Path) -> list[str]:
    return [a.replace("{log}", str(log)).replace("{out}", str(out)) for a in template]


@pytest.mark.parametrize("cli", list(CLIS))
@pytest.mark.parametrize(("override", "message"), BAD_VALUES, ids=[b[0][:40] for b in BAD_VALUES])
def test_every_cli_refuses_a_bad_value_naming_the_key(cli: str, override: str, message: str, tiny_flight: Path,
                                                      tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    prog, main, template = CLIS[cli]
    before = set(tmp_path.iterdir())
    rc = main([*_argv(template, tiny_flight, tmp_path / "out"), "--set", override])
    err = capsys.readouterr().err.strip()
    assert (rc, err) == (2, f"{prog}: error: {message}")
    assert set(tmp_path.iterdir()) == before  # nothing written


def test_every_numeric_key_has_a_range_and_refuses_nan(paper: Params) -> None:
    leaves = dict(params_module._numeric_leaves(paper))
    assert len(leaves) > 80 and "vehicle.inertia[2]" in leaves and "pid.rate.yaw.limit" in leaves
    assert [k for k in leaves if params_module._range_for(k) is None] == []
    for key in valid_keys():
        value: object = paper
        for name in key.split("."):
            value = getattr(value, name)
        if isinstance(value, float):
            bad = ["nan", "-inf"] + ([] if key.endswith(".limit") else ["inf"])
            for text in bad:
                with pytest.raises(ParameterError, match=rf"^{key.replace('.', '[.]')} must be .*, got {text}$"):
                    apply_overrides(paper, [f"{key}={text}"])
        elif isinstance(value, tuple) and all(isinstance(v, float) for v in value):
            entries = ", ".join(["nan", *map(repr, value[1:])])
            with pytest.raises(ParameterError, match=rf"^{key.replace('.', '[.]')}\[0\] must be a finite number"):
                apply_overrides(paper, [f"{key}=[{entries}]"])


def test_ranges_keep_what_the_physics_allows(paper: Params) -> None:
    ok = apply_overrides(paper, ["pid.rate.yaw.limit=inf", "vehicle.rotors.motor_time_constant=0",
                                 "admittance.horizontal.M=0", "admittance.yaw.deadzone=0",
                                 "pid.position.horizontal.I=0", "nominal.handle_arm=-0.55",
                                 "vehicle.com=[-0.01, 0.0, 0.02]"])
    assert math.isinf(ok.pid.rate.yaw.limit) and ok.admittance.horizontal.M == 0.0
    for bad, key in [("admittance.vertical.D=0", "admittance.vertical.D must be > 0"),
                     ("vehicle.gravity=0", "vehicle.gravity must be > 0"),
                     ("nominal.handle_arm=0", "nominal.handle_arm must be nonzero"),
                     ("sensors.gyro_noise_std=-1e-3", "sensors.gyro_noise_std must be >= 0"),
                     ("dob.rotational.roll.cutoff=0", "dob.rotational.roll.cutoff must be > 0"),
                     ("nominal.max_mass_ratio=0.5", "nominal.max_mass_ratio must be >= 1")]:
        with pytest.raises(ParameterError, match=f"^{key}"):
            apply_overrides(paper, [bad])
    for name in ("paper", "lab-2024-01"):  # the shipped profiles are inside every range
        assert load_profile(name).profile == name


def _paper_text() -> str:
    return resources.files("replay").joinpath("profiles", "paper.toml").read_text(encoding="utf-8")


def test_profile_file_values_are_checked_naming_file_and_key(tmp_path: Path) -> None:
    nan = tmp_path / "nan.toml"
    nan.write_text(_paper_text().replace("mass = 7.635              # Table I m_bar\n", "mass = nan\n", 1))
    with pytest.raises(ParameterError, match=rf"^{nan}: nominal\.mass must be a finite number, got nan$"):
        load_profile(nan)
    huge = tmp_path / "huge.toml"
    huge.write_text(_paper_text().replace("rate_hz = 1000.0", "rate_hz = " + "9" * 5000, 1))
    with pytest.raises(ParameterError, match=rf"^{huge}: invalid TOML"):
        load_profile(huge)


def test_binary_profile_is_our_error_naming_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "profile.toml"
    png.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256)))
    expected = f"parameter file {str(png)!r} is not a TOML text file: byte 0x89 at offset 0 is not UTF-8"
    with pytest.raises(ParameterError, match="^" + expected.replace(".", "[.]") + "$"):
        load_profile(png)
    for prog, main, argv in [("palletrone-replay", _replay, ["analyze"]), ("palletrone-ident", _ident, ["{log}"])]:
        assert main([*argv, "--profile", str(png)]) == 2
        assert capsys.readouterr().err.strip() == f"{prog}: error: {expected}"
    zeros = tmp_path / "zeros"  # no .toml suffix: a file all the same
    zeros.write_bytes(b"\x00" * 64)
    with pytest.raises(ParameterError, match="zeros"):
        load_profile(str(zeros))


def test_fifo_profile_is_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    outcome: list[BaseException | Params] = []

    def target() -> None:
        try:
            outcome.append(load_profile(fifo))
        except BaseException as err:  # handed to the test thread
            outcome.append(err)

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(timeout=10)
    if t.is_alive():  # release the reader blocked in open(): a writer comes and goes
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        t.join(timeout=10)
        pytest.fail("load_profile blocked on a FIFO")
    assert isinstance(outcome[0], ParameterError)
    assert str(outcome[0]) == f"cannot read parameter file {str(fifo)!r}: not a regular file"


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "-1", "0", "1e300", "abc"])
def test_simulate_duration_must_be_finite_and_positive(value: str, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "d.mcap"
    with pytest.raises(SystemExit) as info:
        _replay(["simulate", "exp3-cargo", "-o", str(out), f"--duration={value}"])
    assert info.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("palletrone-replay simulate: error: argument --duration: ")
    assert f"a finite number of seconds > 0 and <= 3600, got {value!r}" in last
    assert not out.exists()


def test_simulate_duration_of_less_than_one_step(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "d.mcap"
    assert _replay(["simulate", "exp3-cargo", "-o", str(out), "--duration", "1e-9"]) == 2
    assert capsys.readouterr().err.strip() == ("palletrone-replay: error: --duration 1e-09 s is shorter than one "
                                               "control step (0.001 s at loop.rate_hz = 1000 Hz)")
    assert not out.exists()


@pytest.mark.parametrize(("argv", "option"), [
    (["simulate", "exp3-cargo", "-o", "{out}", "--duration", "0.1", "--seed=-1"], "--seed"),
    (["simulate", "exp3-cargo", "-o", "{out}", "--duration", "0.1", "--log-rate=nan"], "--log-rate"),
    (["simulate", "exp3-cargo", "-o", "{out}", "--duration", "0.1", "--log-rate=0"], "--log-rate"),
    (["whatif", "{log}", "--set", "admittance.horizontal.D=8", "--seed=-3"], "--seed"),
])
def test_other_numeric_options_are_usage_errors(argv: list[str], option: str, tiny_flight: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        _replay(_argv(argv, tiny_flight, tmp_path / "o.mcap"))
    assert info.value.code == 2
    assert f"error: argument {option}: must be" in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "o.mcap").exists()


def test_log_rate_above_the_control_rate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _replay(["simulate", "exp3-cargo", "-o", str(tmp_path / "o.mcap"), "--duration", "0.1",
                    "--log-rate", "5000"]) == 2
    assert capsys.readouterr().err.strip() == ("palletrone-replay: error: --log-rate must be in (0, 1000] Hz "
                                               "(loop.rate_hz), got 5000")


def test_range_table_is_frozen_data() -> None:
    rng = params_module._range_for("vehicle.inertia[1]")
    assert rng is not None and dataclasses.is_dataclass(rng) and rng.problem(0.4) is None
    assert rng.problem(float("nan")) == "must be a finite number"
