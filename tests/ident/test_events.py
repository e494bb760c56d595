"""One event timeline (issue 13 item 3): contacts, cargo events and disturbances found once and shared by
``palletrone-ident``, ``compare`` and the review; the rules tested on seeded simulations at 500 Hz (not our 1 kHz).

Reference values: the simulated scenario's own events (cargo placed / removed at known times, forces at the CoM over
known spans), never the log's truth streams as an input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from palletrone_logs import FlightLog, load
from replay.cli import main as replay_main
from replay.flight import FlightAnalysis
from replay.params import Params, apply_overrides, load_profile
from replay.plant import Cargo
from replay.scenarios import pulse
from replay.sim import simulate
from replay.simlog import to_flight_log

RATE = 500  # Hz: not the simulator's habitual 1 kHz


def _params() -> Params:
    return apply_overrides(load_profile("paper"), [f"loop.rate_hz={RATE}"])


def _flight(seconds: float, *, cargo_events=(), external=None, human=None) -> FlightLog:  # type: ignore[no-untyped-def]
    p = _params()
    t = np.arange(round(seconds * RATE)) / RATE  # the profiles as arrays, one row per control step
    res = simulate(p, seconds, human=None if human is None else human(t), cargo_events=cargo_events,
                   external=None if external is None else external(t), seed=1, engine="numba")
    return to_flight_log(res, p, name="events-test")


def _identify(log: FlightLog):  # type: ignore[no-untyped-def]
    from ident.cli import identify
    from ident.compare import compare_flight

    flight = FlightAnalysis(log, load_profile("paper"))  # the 1 kHz profile: the replay takes the log's 500 Hz
    return identify(flight), compare_flight(flight, None, ["dob", "kf"]).report


def _push_z(t: np.ndarray) -> np.ndarray:  # type: ignore[type-arg]
    """Vertical pushes of 12 N at the handle, on and off (what made the phantom segments at push releases)."""
    out = np.zeros((len(t), 6))
    out[:, 2] = 12.0 * (pulse(t, 1.0, 2.5) - pulse(t, 4.0, 5.5) + pulse(t, 11.0, 12.5))
    return out


def test_a_cargo_load_and_unload_are_both_found_and_pushes_make_no_segment() -> None:
    """2 kg placed at 3 s and taken off at 9 s, with vertical pushes before, between and after: exactly three
    segments (7.6, 9.6, 7.6 kg), a load and an unload, no disturbance; ident and compare report the same events."""
    log = _flight(14.0, cargo_events=[(3.0, Cargo(2.0)), (9.0, None)], human=_push_z)
    rep, cmp = _identify(log)
    segs = rep["mass_segments"]
    assert len(segs) == 3, segs
    m_bar = 7.635  # Table I, the simulated vehicle (paper profile)
    assert [s["mass_kg"] for s in segs] == pytest.approx([m_bar, m_bar + 2.0, m_bar], abs=0.1)
    ev = rep["events"]["cargo_events"]
    assert [e["kind"] for e in ev] == ["load", "unload"]
    assert [e["t_s"] for e in ev] == pytest.approx([3.0, 9.0], abs=0.2)
    assert rep["events"] == cmp["events"]  # one timeline: the comparison and the identification never disagree
    assert cmp["disturbances"] == rep["events"]["disturbances"] == []


def test_a_downdraft_that_reverts_is_a_disturbance_not_a_cargo_segment() -> None:
    """A 4 s downdraft of 25 N at the CoM (world down) is a vertical force without the handle's pitch torque that
    comes back: one mass segment, and a disturbance over the downdraft in both reports (before: a 10.65 kg
    segment in palletrone-ident while compare listed a disturbance)."""
    def down(t: np.ndarray) -> np.ndarray:  # type: ignore[type-arg]
        out = np.zeros((len(t), 3))
        out[:, 2] = 25.0 * pulse(t, 3.0, 7.0, 0.3)
        return out

    log = _flight(11.0, external=down)
    rep, cmp = _identify(log)
    assert len(rep["mass_segments"]) == 1, rep["mass_segments"]
    assert rep["mass_segments"][0]["mass_kg"] == pytest.approx(7.635, abs=0.1)
    dist = rep["events"]["disturbances"]
    assert dist and all(d["t_start_s"] >= 2.5 and d["t_end_s"] <= 7.6 for d in dist), dist
    assert max(d["t_end_s"] for d in dist) - min(d["t_start_s"] for d in dist) >= 3.0  # the downdraft's span
    assert cmp["disturbances"] == dist


def test_a_step_too_short_to_estimate_is_not_a_segment() -> None:
    """Cargo placed 0.6 s before the end: too short a segment to estimate a mass with its std (MIN_SEGMENT_S), so
    it is merged; every reported segment has a finite mass std."""
    from ident.mass import MIN_SEGMENT_S

    log = _flight(8.0, cargo_events=[(7.4, Cargo(2.0))], human=_push_z)
    rep, _ = _identify(log)
    for s in rep["mass_segments"]:
        assert s["t_end_s"] - s["t_start_s"] >= MIN_SEGMENT_S
        assert s["mass_std_kg"] is not None and np.isfinite(s["mass_std_kg"])
    assert len(rep["mass_segments"]) == 1


@pytest.mark.parametrize("scenario", ["ident-excitation", "wind-gust"])
def test_the_sample_scenarios_at_500hz_give_their_true_events(tmp_path: Path, scenario: str) -> None:
    """Re-simulated at 500 Hz and analysed with the 1 kHz profile: exactly the true mass segments (ident-excitation:
    7.635 kg, then 10.565 kg from 6.0 s; wind-gust: one) and only the gust as a disturbance (0.8-2.8 s)."""
    out = tmp_path / f"{scenario}.mcap"
    assert replay_main(["simulate", scenario, "-o", str(out), "--set", f"loop.rate_hz={RATE}"]) == 0
    rep, cmp = _identify(load(out))
    segs = rep["mass_segments"]
    if scenario == "ident-excitation":
        assert [s["mass_kg"] for s in segs] == pytest.approx([7.635, 10.565], abs=0.1)
        assert segs[1]["t_start_s"] == pytest.approx(6.0, abs=0.2)
        assert rep["events"]["disturbances"] == []
    else:
        assert len(segs) == 1
        dist = rep["events"]["disturbances"]
        assert len(dist) == 1 and dist[0]["t_start_s"] >= 0.8 and dist[0]["t_end_s"] <= 3.0, dist
    assert rep["events"] == cmp["events"]


def test_inertia_of_a_short_segment_is_not_a_number() -> None:
    """A segment of about 1.5 s cannot give J: every axis not identifiable (None), whatever the SNR."""
    from ident.inertia import MIN_FIT_S, InertiaResult, identify_inertia
    from ident.mass import Segment, flight_mass, flight_signals

    log = _flight(6.0, human=_push_z)
    flight = FlightAnalysis(log, load_profile("paper"))
    mass = flight_mass(flight)
    sig = flight_signals(flight)
    short = Segment(1.0, 1.0 + 0.8 * MIN_FIT_S, mass.segments[0].mass_kg, 0.01, {}, [0.0, 0.0])
    res: InertiaResult = identify_inertia(flight.log, flight.params, sig,
                                          type(mass)([short], None, "", mass.rls, mass.per_sample_bins,
                                                     mass.bin_t_s, []), 0)
    assert res.J_diag == [None, None, None] and res.identifiable == [False, False, False]


def test_the_review_shows_the_same_events(tmp_path: Path) -> None:
    """The review of the 500 Hz wind-gust flight: its summary, ``events/log`` and ``events/disturbances`` carry the
    identification's one disturbance, at the same times."""
    from dashboards.data import prepare
    from dashboards.review import write_review
    from tests.dashboards.conftest import read_rrd

    out = tmp_path / "wind-gust.mcap"
    assert replay_main(["simulate", "wind-gust", "-o", str(out), "--set", f"loop.rate_hz={RATE}"]) == 0
    log = load(out)
    rep, _ = _identify(log)
    data = prepare(log, load_profile("paper"))
    assert data.events == rep["events"]
    rrd = tmp_path / "review.rrd"
    write_review(data, rrd)
    ents = read_rrd(rrd)
    (d,) = rep["events"]["disturbances"]
    steps = ents["/events/disturbances"]
    t_on = (steps.times[steps.scalars()[:, 0] == 1.0] + log.t_start_ns - data.t0_ns) * 1e-9
    assert t_on.min() == pytest.approx(d["t_start_s"], abs=1e-6) and t_on.max() == pytest.approx(d["t_end_s"], abs=1e-6)
    texts = ents["/events/log"].column("TextLog:text")
    assert len(texts) == 1 and "disturbance" in str(texts[0])
