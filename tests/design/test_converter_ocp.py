"""The bridge clutch of the converter drive as the OCP's device: replay, no lurch, cost against the scenario's
own bridge schedule, the CLI contract and ``simulate --pressure`` of its schedule, the missing converter."""

from __future__ import annotations

import csv
import dataclasses
import functools
import json

import numpy as np
import pytest
from conftest import shipped

from dmu_control.cli import main
from dmu_control.design.converter_ocp import bridge_comparison, bridge_start, prefill_time
from dmu_control.design.ocp import Weights, optimize_schedule
from dmu_control.design.results import SUMMARY_KEYS

SCENARIO = "railcar_dhmu"
N = 40  # the tests' mesh (the default is 100): the same formulation, a few times faster


@functools.cache
def optimum():
    """The converter device's optimum of the shipped scenario (one solve per session; read-only)."""
    return optimize_schedule(shipped(SCENARIO), N=N, device="converter")


@functools.cache
def comparison():
    return bridge_comparison(optimum())


def test_the_optimum_replays_within_the_check():
    opt = optimum()
    val = opt.validation
    assert val["ok"], val["failures"]
    assert val["slip_energy_rel_error"] < 1e-3
    assert abs(val["lockup_time_error_s"]) <= val["interval_s"]
    assert opt.stats["device"] == "converter" and opt.stats["bridge_start_s"] == pytest.approx(14.0)
    # the bridge is open (command 0) during the converter launch, until the prefill to the kiss point
    s, kiss = opt.schedule, shipped(SCENARIO).clutch.kiss_pressure
    t_b = bridge_start(shipped(SCENARIO))
    t = np.asarray(s.t_s)
    p = np.asarray(s.p_pa)
    assert np.all(p[t <= t_b - prefill_time(shipped(SCENARIO)) + 1e-9] == 0.0)
    assert np.all(p[t >= t_b] >= kiss - 1e-6)
    # the lock-up is the bridge's, after its start and within t_max from it
    lk = opt.replay_full["lockup_time_s"]
    assert t_b < lk <= opt.limits.t_max


def test_the_bridge_locks_up_without_a_lurch_and_with_less_jerk_than_the_scenario_schedule():
    c = comparison()
    o, base = c["optimum"], c["scenario_schedule"]
    # no lurch: neither the passengers' acceleration nor their jerk steps at the lock-up
    assert o["accel_step_at_lockup_m_s2"] < 1e-3
    assert o["jerk_step_at_lockup_m_s3"] < 0.05
    # over the bridge engagement the passengers feel less jerk than with the scenario's ramp
    assert o["peak_abs_jerk_m_s3"] < base["peak_abs_jerk_m_s3"]
    assert o["jerk_integral_m2_s5"] < base["jerk_integral_m2_s5"]


def test_the_optimum_costs_less_than_the_scenario_schedule_measured_alike():
    c = comparison()
    assert c["optimum"]["cost"] <= c["scenario_schedule"]["cost"]
    assert c["cost_ratio"] < 0.6  # measured 0.38
    # the replay's cost is the OCP's (less its rate regularisation) to the replay's accuracy
    opt = optimum()
    ocp_cost = opt.stats["cost"] - opt.stats["cost_terms"]["rate_regularisation"]
    assert c["optimum"]["cost"] == pytest.approx(ocp_cost, rel=0.02)


def _csv_columns(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], float)


def test_cli_writes_the_contract_files_and_simulate_replays_the_lockup(tmp_path):
    out = tmp_path / "opt"
    # (the converter scenario's default device: its [clutch] is the bridge clutch)
    assert main(["optimize", SCENARIO, "--N", str(N), "--out", str(out), "--quiet"]) == 0
    for name in ("schedule.csv", "schedule.json", "trajectory.csv", "pressure.png", "speeds.png", "jerk.png",
                 "slip_power.png"):
        assert (out / name).is_file(), name
    header, body = _csv_columns(out / "schedule.csv")
    assert header == ["t_s", "p_bar", "n_set_rpm"]
    assert body[0, 0] == 0.0 and body[0, 1] == 0.0  # the whole launch, the open bridge included
    doc = json.loads((out / "schedule.json").read_text())
    assert doc["device"] == "converter" and doc["validation"]["ok"]
    assert set(SUMMARY_KEYS) <= set(doc) and {"replay", "limits", "cost", "cost_terms", "weights"} <= set(doc)
    assert doc["bridge"]["cost_ratio"] < 1.0
    sim = tmp_path / "sim"
    assert main(["simulate", SCENARIO, "--clutch", "converter", "--pressure", str(out / "schedule.csv"),
                 "--out", str(sim), "--quiet"]) == 0
    m = json.loads((sim / "metrics.json").read_text())
    assert m["lockup_time_s"] == pytest.approx(doc["replay"]["engagement_time_s"], abs=2e-3)


def test_device_converter_without_a_converter_is_one_line_exit_2(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["optimize", "railcar_laden", "--device", "converter", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "[converter]" in err and "Traceback" not in err, err
    # and no friction launch through the bridge clutch of a converter scenario
    assert main(["optimize", SCENARIO, "--device", "lamellar", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "bridge clutch" in err and "railcar_laden" in err, err
    assert not out.exists()


def test_a_fast_time_weighted_bridge_engagement_replays_its_lockup():
    """A heavy time weight pushes the pressure up to lock-up and back: the no-lurch lock-up must still be a
    crossing of zero slip, not a touch the replay misses (it then locked up one pressure dip, ~50 ms, late)."""
    sc = shipped(SCENARIO)
    sc = dataclasses.replace(sc, vehicle=dataclasses.replace(sc.vehicle, mass=44.43e3),
                             clutch=dataclasses.replace(sc.clutch, friction_coefficient=0.0864))
    opt = optimize_schedule(sc, N=N, weights=Weights(1.08, 0.022, 7.77), t_max=9.7, device="converter")
    val = opt.validation
    assert val["ok"], val["failures"]
    assert abs(val["lockup_time_error_s"]) <= val["interval_s"]
    assert "slip crosses zero at lock-up: d2slip/dt2(T) <= 0" in opt.active_constraints
