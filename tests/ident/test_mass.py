"""Mass identification (issue 4, first slice): the three routes on simulated flights with known mass."""

from __future__ import annotations

import numpy as np
import pytest

from ident.mass import change_points, identify_mass, rls_mass
from palletrone_logs import FlightLog, load
from palletrone_logs.samples import sample_path
from replay.params import load_profile

PAPER = load_profile("paper")


def test_change_points_find_a_step() -> None:
    rng = np.random.default_rng(1)
    y = np.r_[np.full(200, 7.6), np.full(150, 10.5)] + rng.normal(0, 0.05, 350)  # a 2.9 kg step at bin 200
    assert change_points(y, min_size=10) == [200]
    assert change_points(rng.normal(0, 0.05, 400), min_size=10) == []  # noise alone: no event


def test_rls_tracks_a_mass_change() -> None:
    rng = np.random.default_rng(2)
    phi = -9.81 + rng.normal(0, 0.01, 9000)  # specific force z, FRD
    m = np.r_[np.full(3000, 7.635), np.full(6000, 10.565)]
    # forgetting 1 - 1e-3: a 1000-sample memory, so 6 memories after the change the step has converged (e^-6)
    est = rls_mass(phi, m * phi + rng.normal(0, 0.5, 9000), lam=1 - 1e-3, m0=7.635)
    assert est[2900] == pytest.approx(7.635, rel=0.01) and est[-1] == pytest.approx(10.565, rel=0.01)


@pytest.mark.parametrize(("name", "mass"), [("exp3-cargo.mcap", 7.635 + 2.93), ("exp1-4dof.mcap", 7.635),
                                            ("wind-gust.mcap", 7.635)])  # true masses: sample_logs/README.md
def test_mass_within_one_percent(name: str, mass: float) -> None:
    res = identify_mass(load(sample_path(name)), PAPER)
    assert len(res.segments) == 1  # no cargo event in these flights
    seg = res.segments[0]
    assert seg.mass_kg == pytest.approx(mass, rel=0.01)
    assert seg.methods["force_balance"]["mass_kg"] == pytest.approx(mass, rel=0.01)
    assert seg.methods["dob_bias"]["mass_kg"] == pytest.approx(mass, rel=0.03)
    assert np.isfinite(seg.mass_std_kg) and seg.mass_std_kg < 0.2


def test_cargo_event_segments_and_com() -> None:
    # sample_logs/README.md: 7.635 kg, 2.93 kg cargo placed at 6.0 s at body (0.1, 0.05, -0.25) m, which moves the
    # CoM to (2.77, 1.39, -6.93) cm (mass-weighted: 2.93 * (0.1, 0.05) / 10.565)
    res = identify_mass(load(sample_path("ident-excitation.mcap")), PAPER)
    assert len(res.segments) == 2
    first, second = res.segments
    assert second.t_start_s == pytest.approx(6.0, abs=0.5)  # issue 4: cargo event time within 0.5 s
    assert first.mass_kg == pytest.approx(7.635, rel=0.01) and second.mass_kg == pytest.approx(10.565, rel=0.01)
    # measured within 0.01 mm and 0.27 mm; bound ~4x the worst (issue 4 asked for 1 cm)
    assert first.com_offset_m == pytest.approx([0.0, 0.0], abs=0.001)
    assert second.com_offset_m == pytest.approx([2.93 * 0.1 / 10.565, 2.93 * 0.05 / 10.565], abs=0.001)
    assert np.isfinite(res.rls).all() and res.rls[-1] == pytest.approx(10.565, rel=0.03)


@pytest.mark.parametrize("seed", [5, 11])
def test_cargo_event_on_other_noise_draws(seed: int) -> None:
    from replay.scenarios import get_scenario
    from replay.simlog import run_scenario, to_flight_log

    log = to_flight_log(run_scenario(get_scenario("ident-excitation"), PAPER, seed=seed), PAPER)
    res = identify_mass(log, PAPER)
    assert [round(s.t_start_s) for s in res.segments] == [0, 6]
    assert [s.mass_kg for s in res.segments] == pytest.approx([7.635, 10.565], rel=0.01)


# (flight, bound on |identified - truth| m): measured errors 0.0032 (exp1-4dof), 0.027 (exp3-cargo: its cargo raises
# the CoM 6.9 cm and its J is not identifiable, so the nominal J and a CoM height of 0 stay in the fit), 0.010
# (ident-excitation, against the truth's fit over both segments, 0.550 and 0.522 m); bounds ~2.5x those
@pytest.mark.parametrize(("name", "bound"), [("exp1-4dof.mcap", 0.008), ("exp3-cargo.mcap", 0.07),
                                             ("ident-excitation.mcap", 0.025)])
def test_handle_arm(name: str, bound: float) -> None:
    """x_h - x_c from the flight's own signals only (the pitch torque the actuators leave unexplained against the
    human force the identified mass leaves unexplained, Eq. 1-2), judged against the truth's own fit
    (:func:`ident.score.truth_handle_arm`; paper Table I: 0.55 m with the CoM at the origin). The same with the
    truth removed: it is never read."""
    from ident.score import truth_handle_arm

    log = load(sample_path(name))
    truth = truth_handle_arm(log)
    assert truth is not None
    rep = identify_mass(log, PAPER)
    assert rep.handle_arm_m is not None and abs(rep.handle_arm_m - truth) < bound
    assert "pitch torque residual" in rep.handle_arm_source and rep.handle_arm_dob_m == rep.handle_arm_m
    no_truth = FlightLog([log[s] for s in log if not s.endswith("_truth")], log.metadata)
    assert identify_mass(no_truth, PAPER).handle_arm_m == rep.handle_arm_m


def test_handle_arm_without_vertical_pushes_is_not_identifiable() -> None:
    """exp2-pulley has no person at all: the arm is not identifiable — never the profile's 0.55 m echoed."""
    rep = identify_mass(load(sample_path("exp2-pulley.mcap")), PAPER)
    assert rep.handle_arm_m is None and rep.handle_arm_source.startswith("not identifiable")
