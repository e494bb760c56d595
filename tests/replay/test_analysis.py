"""Eq. (10)-(14), Fig. 5 and the exact closed-loop pole check."""

from __future__ import annotations

import numpy as np
import pytest

from replay.analysis import (
    Tf,
    analyze,
    closed_loop_polynomial,
    closed_loop_stable,
    horizontal_loop,
    plot_figure5,
)
from replay.params import Params

W = np.logspace(-3, 3, 4001)


@pytest.fixture(scope="module")
def result(paper: Params) -> dict:  # type: ignore[type-arg]
    return analyze(paper, omega=W)


def test_small_gain_holds_up_to_m_max_with_table_one(result: dict) -> None:  # type: ignore[type-arg]
    # Paper Sec. III-C: "Under the conditions outlined in Table I, the inequality condition is ensured for all
    # possible mass variations until m_max". Eq. (12): 1/||Delta|| = 1/(1 - 1/1.5) = 3.
    sg = result["small_gain"]
    assert sg["inv_delta_inf"] == pytest.approx(3.0)
    assert sg["stable"] and sg["S_inf"] < sg["inv_delta_inf"]
    # "... the maximum weight can even be extended significantly": ||S_h|| does not exceed 1 (the limit for
    # m -> infinity, Sec. III-C), up to the grid's rounding
    assert sg["S_inf"] < 1.0 + 1e-6
    assert result["poles_stable_m_max"]
    assert result["poles_capped"] and result["poles_stable_up_to_kg"] == pytest.approx(99 * 7.635)


def test_thrust_limited_payload(result: dict, paper: Params) -> None:  # type: ignore[type-arg]
    # 4 rotors x 50 N (profile) / g - m_bar
    assert result["thrust_limited_payload_kg"] == pytest.approx(4 * 50.0 / 9.80665 - 7.635)


def test_nominal_poles_are_loop_q_and_admittance_poles(paper: Params) -> None:
    # With m = m_bar the DOB loop separates: roots of m_bar s^2 + m_bar K_tv (K_tp + s) (the nominal loop of
    # Eq. 11), the Q pole -15, the admittance pole -D/M = -32, and the free admittance position mode at s = 0.
    loop = horizontal_loop(paper)
    stable, poles, n0 = closed_loop_stable(loop)
    assert stable and n0 == 1
    s = Tf.s()
    nominal = s * s + loop.K_tv * (loop.K_tp + s)
    expected = np.concatenate([np.roots(nominal.num), [-15.0, -32.0]])
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(expected), rtol=1e-6)


@pytest.mark.parametrize("ratio", [1.0, 1.5, 10.0])
def test_eq10_matches_the_block_diagram(paper: Params, ratio: float) -> None:
    """G_h of Eq. (10) equals x/f_h solved from the loop's polynomial matrix (Cramer's rule)."""
    loop = horizontal_loop(paper, ratio * paper.nominal.mass)
    det = closed_loop_polynomial(loop)
    nq, dq = loop.Q.num, loop.Q.den
    ntp, dtp, ntv, dtv = loop.K_tp.num, loop.K_tp.den, loop.K_tv.num, loop.K_tv.den
    na, da = loop.K_adm.num, loop.K_adm.den
    mb = loop.m_bar
    # cofactor of the plant row / x column: (dq - nq) dtv dtp da - nq mb (-ntv ntp na)
    cof = np.polysub(
        np.polymul(np.polysub(dq, nq), np.polymul(np.polymul(dtv, dtp), da)),
        np.polymul(mb * nq, -np.polymul(np.polymul(ntv, ntp), na)),
    )
    s = 1j * np.array([0.05, 0.7, 3.0, 40.0])
    np.testing.assert_allclose(loop.G_h(s), np.polyval(cof, s) / np.polyval(det, s), rtol=1e-8)


def test_small_gain_loop_reproduces_the_characteristic_equation(paper: Params) -> None:
    # Eq. (12)-(13): the closed loop with m is 1 - Delta S_h = 0 with Delta = m_bar/m - 1.
    m = 2.0 * paper.nominal.mass
    delta = paper.nominal.mass / m - 1.0
    loop_m = horizontal_loop(paper, m)
    S = horizontal_loop(paper).S_h
    _, poles, _ = closed_loop_stable(loop_m)
    poles = poles[np.abs(poles) > 1e-6]
    residual = np.abs(1.0 - delta * S(poles))
    assert len(poles) == 6 and residual.max() < 1e-7


def test_higher_q_cutoff_brings_a_h_closer_to_nominal(result: dict) -> None:  # type: ignore[type-arg]
    # Fig. 5: "a higher cutoff frequency brings the system response closer to the nominal" at low frequency.
    low = W < 1.0
    spread = []
    for case in result["bode"]["cases"]:
        nominal = case["nominal"]["mag_db"][low]
        spread.append(max(np.max(np.abs(r["mag_db"][low] - nominal)) for r in case["by_mass"]))
    assert [c["q_cutoff"] for c in result["bode"]["cases"]] == [1.0, 10.0, 100.0]
    assert spread[0] > spread[1] > spread[2]


def test_result_is_a_plain_dict(result: dict, tmp_path) -> None:  # type: ignore[type-arg, no-untyped-def]
    assert {"small_gain", "poles_stable_up_to_kg", "thrust_limited_payload_kg", "bode"} <= set(result)
    assert set(result["small_gain"]) >= {"S_inf", "inv_delta_inf", "stable"}
    paths = plot_figure5(result, tmp_path / "plots")
    assert paths and paths[0].stat().st_size > 10_000
