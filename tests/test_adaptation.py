"""Adaptation across launches: the kiss-point offset learnt in one launch is the next launch's prior."""

from __future__ import annotations

import csv

import pytest

from dmu_control.cli import main
from dmu_control.closedloop.nmpc import make_nmpc, nominal_reference
from dmu_control.config.scenario import load, resolve
from dmu_control.studies.adaptation import LEARNING_GAIN, adapt_launches, next_prior
from dmu_control.studies.robustness import apply_sample

HIGH_KISS = {"mass_kg": 48000.0, "mu_factor": 1.0, "mu_slope_factor": 1.0, "engine_torque_factor": 1.0,
             "lag_factor": 1.0, "grade": 0.0, "kiss_error_bar": 0.3, "dead_time_s": 0.02}


def test_next_prior_moves_by_the_gain():
    assert next_prior(0.0, -0.3) == pytest.approx(-0.3 * LEARNING_GAIN)
    assert next_prior(-0.2, -0.2) == -0.2


def test_a_car_with_a_high_kiss_point_is_learnt_over_launches():
    sc = load(resolve("railcar_laden"))
    ref, _ = nominal_reference(sc)
    ctrl = make_nmpc(sc, reference=ref)
    run = adapt_launches(apply_sample(sc, HIGH_KISS), ctrl, 3, ref.lockup_time + 0.5)
    seq = run.launches
    assert run.last.estimates["pressure_offset_bar"] == seq[-1].estimated_offset_bar
    assert [L.launch for L in seq] == [1, 2, 3] and seq[0].prior_offset_bar == 0.0
    est = [L.estimated_offset_bar for L in seq]
    assert all(-0.4 < e < -0.15 for e in est)  # the kiss point is 0.3 bar high: less torque per bar
    gaps = [abs(L.prior_offset_bar - L.estimated_offset_bar) for L in seq]
    assert gaps[2] < 0.5 * gaps[0]  # the prior converges on what the launches find
    assert all(L.success and L.lockup_time_s is not None for L in seq)


def test_cli_launches_writes_the_sequence(tmp_path):
    out = tmp_path / "s"
    assert main(["mpc", "railcar_laden", "--launches", "2", "--quiet", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "launches.csv").read_text().splitlines()))
    assert [r["launch"] for r in rows] == ["1", "2"]
    assert list(rows[0]) == ["launch", "prior_offset_bar", "estimated_offset_bar", "estimated_load_Nm",
                             "lockup_time_s", "passenger_filtered_peak_abs_jerk_m_s3", "slip_energy_J", "success"]
    assert float(rows[1]["prior_offset_bar"]) == pytest.approx(
        next_prior(float(rows[0]["prior_offset_bar"]), float(rows[0]["estimated_offset_bar"])), abs=1e-9)
