"""Recovery where the answer is not the starting point (issue 14, item 3).

Flights simulated with a plant whose mass, CoM, inertia and handle arm differ from the profile's nominal by 25-35 %,
at 1000 / 500 / 200 Hz, are identified with the *nominal* profile and every truth stream removed; the figures are
judged against the simulated plant's own values (:class:`replay.plant.Plant`: its mass, CoM and inertia tensor with
and without the cargo, by the parallel-axis theorem) and the handle arm against the truth's own fit
(:func:`ident.score.truth_handle_arm`). The lab profile (``lab-2024-01``: 200 Hz forward Euler, slow DOBs, nominal
mass 8.0 kg against the vehicle's 7.4, nominal J 0.002 kg·m² against ~0.46) is identified the same way.

Every bound is a few times the worst figure measured over the flights it covers (given beside it), so a change that
makes the identification several times worse fails.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from ident.report import identify
from ident.score import truth_handle_arm
from palletrone_logs import FlightLog
from palletrone_logs.clikit import jsonable
from replay.params import Params, apply_overrides, load_profile
from replay.plant import Cargo, Plant
from replay.scenarios import get_scenario
from replay.simlog import run_scenario, to_flight_log

PAPER = load_profile("paper")
LAB = load_profile("lab-2024-01")
CARGO = Cargo(2.93, (0.1, 0.05, -0.25))  # replay/scenarios.py: ident-excitation's cargo, loaded at 6 s
# plants off the paper's nominal (7.635 kg, J 0.458 kg m², CoM 0, arm 0.55 m)
HEAVY = ["vehicle.mass=9.9255", "vehicle.inertia=[0.3206,0.6183,0.5725]", "vehicle.com=[0.03,-0.02,0.0]",
         "vehicle.handle=[0.76,0.1,0.0]"]  # +30 % mass; J -30 / +35 / +25 %; arm 0.73 m (+33 %)
LIGHT = ["vehicle.mass=5.726", "vehicle.inertia=[0.595,0.3435,0.298]", "vehicle.com=[-0.025,0.015,0.0]",
         "vehicle.handle=[0.40,0.13,0.0]"]  # -25 % mass; J +30 / -25 / -35 %; arm 0.425 m (-23 %)


@dataclass
class Case:
    report: dict[str, Any]
    plant: Params  # the simulated plant's parameters: judging only
    arm_truth: float | None


def _without_truth(log: FlightLog) -> FlightLog:
    return FlightLog({n: s for n, s in log.items() if not n.endswith("_truth")}, log.metadata)


def _case(nominal: Params, plant_sets: list[str], rate_hz: float | None) -> Case:
    plant = apply_overrides(nominal, plant_sets + ([f"loop.rate_hz={rate_hz}"] if rate_hz else []))
    log = to_flight_log(run_scenario(get_scenario("ident-excitation"), plant, seed=3), plant)
    # identified with the nominal profile (1 kHz for the paper's: the flight's own clock is found, issue 13)
    rep = jsonable(identify(_without_truth(log), nominal, ignore_quality=True))
    return Case(rep, plant, truth_handle_arm(log))


def _true_mass_com_inertia(p: Params, cargo: Cargo | None) -> tuple[float, np.ndarray, np.ndarray]:
    pl = Plant.from_params(p, cargo)
    return float(pl.mass), np.asarray(pl.com), np.asarray(pl.inertia)


CASES = [(name, rate) for name in ("heavy", "light") for rate in (1000.0, 500.0, 200.0)]


@pytest.fixture(scope="module")
def cases() -> dict[tuple[str, float], Case]:
    return {(n, r): _case(PAPER, HEAVY if n == "heavy" else LIGHT, r) for n, r in CASES}


@pytest.mark.parametrize(("name", "rate"), CASES, ids=[f"{n}-{r:.0f}Hz" for n, r in CASES])
def test_off_nominal_plant_is_recovered(cases: dict[tuple[str, float], Case], name: str, rate: float) -> None:
    c = cases[(name, rate)]
    rep, segs = c.report, c.report["mass_segments"]
    assert len(segs) == 2 and segs[1]["t_start_s"] == pytest.approx(6.0, abs=0.1)  # the cargo, loaded at 6.0 s
    for i, cargo in enumerate((None, CARGO)):
        m, com, J = _true_mass_com_inertia(c.plant, cargo)
        # mass: measured within 0.75 % (light, 1 kHz: 5.684 against 5.726 kg)
        assert segs[i]["mass_kg"] == pytest.approx(m, rel=0.02), (i, segs[i])
        # CoM x, y: measured within 1.2 mm before the cargo, 3.8 mm with it (light, 500 Hz)
        assert rep["com_offset_by_segment"][i] == pytest.approx(com[:2].tolist(), abs=0.003 if i == 0 else 0.008), i
        inr = rep["inertia_by_segment"][i]
        assert inr["identifiable"] == [True, True, True], inr
        assert "contact-free" in inr["torque_source"]
        # diag J: measured within 0.8 % before the cargo and 1.9 % with it (heavy, 500 Hz, J_zz); bound ~2.5x
        assert inr["J_diag"] == pytest.approx(np.diag(J).tolist(), rel=0.05), (i, inr["J_diag"])
        # products of inertia (the cargo's ~ -0.01, 0.05, 0.03 kg m²; 0 without it): measured within 0.0016
        assert inr["J_products"] == pytest.approx([J[0, 1], J[0, 2], J[1, 2]], abs=0.005)
    # the handle arm from the flight's own signals: measured within 3.2 % of the truth's fit (heavy, 200 Hz)
    assert c.arm_truth is not None and rep["handle_arm_m"] == pytest.approx(c.arm_truth, rel=0.08)
    assert rep["handle_arm_source"].startswith("pitch torque residual")
    # the nominal is not the answer: the identified figures are far from it
    assert abs(segs[0]["mass_kg"] / PAPER.nominal.mass - 1) > 0.2
    assert abs(rep["handle_arm_m"] / PAPER.nominal.handle_arm - 1) > 0.2


@pytest.fixture(scope="module")
def lab_cases() -> dict[str, Case]:
    # the lab profile's own plant is off its nominal already (7.4 kg against 8.0, J 0.458 against 0.002); its slow
    # controller does not fly HEAVY: with the cargo it tumbles (gyro to 30 rad/s, the quality gate says so)
    return {"lab": _case(LAB, [], None)}


def test_lab_profile_flight_before_the_cargo(lab_cases: dict[str, Case]) -> None:
    """The lab's controller at 200 Hz, identified with its own profile (nominal 8.0 kg, J̄ 0.002 kg·m²)."""
    c = lab_cases["lab"]
    segs = c.report["mass_segments"]
    assert len(segs) == 2 and segs[1]["t_start_s"] == pytest.approx(6.0, abs=0.1)
    m, com, J = _true_mass_com_inertia(c.plant, None)
    assert segs[0]["mass_kg"] == pytest.approx(m, rel=0.01)  # measured -0.21 %
    assert c.report["com_offset_by_segment"][0] == pytest.approx(com[:2].tolist(), abs=0.002)  # measured 0.0 mm
    inr = c.report["inertia_by_segment"][0]
    # from a nominal 200x too small (judged by the vehicle's size, ident.gate.SIZE_PLAUSIBLE): measured within 0.6 %;
    # bound ~3x
    assert inr["identifiable"] == [True, True, True] and inr["J_diag"] == pytest.approx(np.diag(J).tolist(), rel=0.02)


def test_lab_profile_cargo_segment(lab_cases: dict[str, Case]) -> None:
    c = lab_cases["lab"]
    m1, com1, J = _true_mass_com_inertia(c.plant, CARGO)
    assert c.report["mass_segments"][1]["mass_kg"] == pytest.approx(m1, rel=0.01)  # measured +0.24 %
    inr = c.report["inertia_by_segment"][1]
    # measured -0.2 / +0.9 / +0.9 % (before the static torque per axis was fitted: +16 % on J_xx, J_yy, the CoM's x
    # 3 mm off against ~100 N of thrust); bound ~3x
    assert inr["J_diag"] == pytest.approx(np.diag(J).tolist(), rel=0.03)
    assert inr["com_z_m"] == pytest.approx(com1[2], abs=0.01)  # -7.1 cm
    # measured +8.0 % (the lab's slow torque DOB and dead-zones leave more in the pitch residual); bound 2.5x
    assert c.arm_truth is not None and c.report["handle_arm_m"] == pytest.approx(c.arm_truth, rel=0.2)
