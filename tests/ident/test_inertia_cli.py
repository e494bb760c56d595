"""Inertia with its identifiability report, and palletrone-ident's report (issue 4, first slice)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ident.cli import main
from ident.inertia import identify_inertia
from ident.mass import flight_signals, identify_mass
from palletrone_logs import FlightLog, load
from palletrone_logs.samples import sample_path
from replay.params import load_profile

PAPER = load_profile("paper")
J_VEHICLE = 0.458  # replay/profiles/paper.toml: a uniform 0.6 m cube of 7.635 kg


def _inertia(log: FlightLog, segment: int = 0):  # type: ignore[no-untyped-def]
    s = flight_signals(log, PAPER)
    return identify_inertia(log, PAPER, s, identify_mass(log, PAPER, s), segment)


def test_inertia_recovered_with_excitation() -> None:
    log = load(sample_path("ident-excitation.mcap"))
    res = _inertia(log, 0)
    assert res.identifiable == [True, True, True]
    # contact-free samples only (truth is never read): measured -0.1 %, -0.6 %, +0.9 %; bound ~3x the worst
    assert res.J_diag == pytest.approx([J_VEHICLE] * 3, rel=0.03)
    assert all(s is not None and s < 0.07 for s in res.J_std)  # measured 0.002, 0.061, 0.011
    assert res.J_products == pytest.approx([0.0, 0.0, 0.0], abs=0.002)  # a diagonal vehicle; measured <= 0.0006
    assert "contact-free" in res.torque_source and res.fit_s >= 1.0


def test_inertia_with_cargo_and_the_com_height() -> None:
    """The cargo segment of ident-excitation: 2.93 kg placed at body (0.1, 0.05, -0.25) m on the 7.635 kg vehicle
    (sample_logs/README.md). Truth by the parallel-axis theorem about the new CoM; the CoM height is fitted with
    J_xx, J_yy (ignoring it biased them by ~10 %)."""
    m_v, m_c, r = 7.635, 2.93, np.array([0.1, 0.05, -0.25])
    c = m_c * r / (m_v + m_c)

    def shift(d: np.ndarray) -> np.ndarray:  # parallel-axis term |d|² I - d dᵀ
        return np.dot(d, d) * np.eye(3) - np.outer(d, d)

    J_full = J_VEHICLE * np.eye(3) + m_v * shift(-c) + m_c * shift(r - c)
    J_true = np.diag(J_full)  # ~(0.596, 0.612, 0.485)
    res = _inertia(load(sample_path("ident-excitation.mcap")), 1)
    assert res.identifiable == [True, True, True]
    # from 2.4 s of contact-free samples: measured -0.1 %, 0.0 %, +0.3 %; bound ~3x the worst
    assert res.J_diag == pytest.approx(J_true, rel=0.01)
    # the cargo's products of inertia (J_xy, J_xz, J_yz) ~(-0.0106, 0.0529, 0.0265); measured within 0.0002
    assert res.J_products == pytest.approx([J_full[0, 1], J_full[0, 2], J_full[1, 2]], abs=0.001)
    assert res.com_z_m == pytest.approx(c[2], abs=0.003)  # -6.93 cm; measured -6.92 cm
    bare = _inertia(load(sample_path("ident-excitation.mcap")), 0)
    assert bare.com_z_m == pytest.approx(0.0, abs=0.006)  # measured -0.19 cm


def test_inertia_not_identifiable_without_excitation() -> None:
    res = _inertia(load(sample_path("exp2-pulley.mcap")))  # a tether pulling along x: no rotation to speak of
    assert res.identifiable == [False, False, False]
    assert res.J_diag == [None, None, None]  # reported as not identifiable, never as a number


def test_ident_cli_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(sample_path("ident-excitation.mcap")), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert set(rep) >= {"mass_segments", "mass_methods", "com_offset_m", "inertia", "handle_arm_m", "warnings"}
    assert set(rep["mass_segments"][0]) == {"t_start_s", "t_end_s", "mass_kg", "mass_std_kg"}
    assert [round(s["t_start_s"]) for s in rep["mass_segments"]] == [0, 6]
    assert set(rep["inertia"]) >= {"J_diag", "J_std", "identifiable"}
    assert rep["com_offset_m"] == pytest.approx([0.0277, 0.0139], abs=0.01)  # sample_logs/README.md
    assert set(rep["mass_methods"]) == {"force_balance", "dob_bias", "vertical_ls"}
    assert set(rep["frf"]) >= {"freq_hz", "H1", "coherence", "model", "nominal", "fidelity"}
    assert len(rep["frf"]["freq_hz"]) == len(rep["frf"]["H1"]["mag_db"]) == len(rep["frf"]["coherence"])
    adm = rep["rendered_admittance"]["channels"]
    assert set(adm) == {"x", "y", "z", "yaw"}
    assert not adm["x"]["identifiable"] and "did not act" in adm["x"]["reason"]  # only vertical and yaw pushes
    assert adm["z"]["identifiable"] and adm["z"]["designed_D"] == 30.0 and adm["z"]["M"] > 0


def test_ident_cli_text_and_errors(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main([]) == 0  # the bundled default flight (exp3-cargo)
    out = capsys.readouterr().out
    assert "exp3-cargo.mcap" in out and "mass 10.5" in out
    assert "rendered admittance x: M" in out and "designed 0.5 / 16" in out
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"nope")
    assert main([str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(bad) in err


def test_no_accelerometer_is_a_clear_error(lab_bags: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(lab_bags / "_2023-10-17-16-54-45.bag")]) == 2
    assert "imu" in capsys.readouterr().err
