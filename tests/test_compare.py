"""Comfort comparison: verdicts, and the table shows exactly the JSON's numbers."""

from __future__ import annotations

import json
import re

import pytest

from dmu_control.config.scenario import load, resolve
from dmu_control.core.units import RPM
from dmu_control.model.powertrain import default_schedule
from dmu_control.studies.compare import TABLE_ROWS, compare, comparison_json, comparison_markdown, format_value, verdict


@pytest.fixture(scope="module")
def cases():
    sc = load(resolve("railcar_laden"))
    return sc, compare(sc, ramp=default_schedule(sc), t_end=5.0)


def test_cases_and_physics(cases):
    _sc, cs = cases
    by = {c.key: c for c in cs}
    assert set(by) == {"flexible", "lamellar_ramp"}
    # a flexible clutch cannot slip: no lock-up, no slip energy
    assert by["flexible"].metrics["lockup_time_s"] is None
    assert by["flexible"].metrics["slip_energy_J"] == 0.0
    lam = by["lamellar_ramp"].metrics
    assert lam["lockup_time_s"] is not None and 0 < lam["lockup_time_s"] < 5.0
    # slip energy is at least the vehicle-side kinetic energy scale (design notes: 50..165 kJ+)
    assert lam["slip_energy_J"] > 5e4
    assert lam["clutch_temperature_rise_K"] > 0
    for c in cs:
        assert c.metrics["energy_balance_rel_error"] < 1e-6
        assert c.metrics["slip_energy_J"] >= 0.0


def test_each_case_states_its_start_and_the_idealisation_is_infeasible(cases):
    """The flexible clutch starts engine and car from rest (the paper's eq. 11): on a real engine (stall
    speed 500 rpm) no railcar can make that start-up, and it says so in the label, the JSON and the table."""
    sc, cs = cases
    by = {c.key: c for c in cs}
    flex, lam = by["flexible"], by["lamellar_ramp"]
    assert "idealisation" in flex.label and "from rest" in flex.label
    assert flex.initial_conditions["engine_speed_rpm"] == 0.0
    assert lam.initial_conditions["engine_speed_rpm"] == pytest.approx(sc.engine.initial_speed / RPM)
    assert lam.initial_conditions["engine_in_equilibrium"]
    v = flex.verdict
    assert v["feasible"] is False and not v["comfortable"]
    assert any("idealisation" in r for r in v["reasons"])
    # a stall, when there is one, is a reason of its own
    assert flex.metrics["stalled"] == any("stall" in r or "backwards" in r for r in v["reasons"][1:])
    js = comparison_json(cs)["cases"]
    assert js[0]["verdict"]["feasible"] is False and js[0]["initial_conditions"]["engine_speed_rpm"] == 0.0
    md = comparison_markdown(cs, sc)
    assert "Infeasible cases" in md and "| feasible | | **no** | yes |" in md
    assert "Initial conditions" in md


def test_verdict_against_limits(cases):
    sc, cs = cases
    m = dict(cs[1].metrics)
    m["passenger_filtered_peak_abs_jerk_m_s3"] = sc.comfort.jerk_limit * 1.01
    m["passenger_peak_abs_accel_m_s2"] = sc.comfort.accel_limit * 0.5
    m["peak_abs_jerk_m_s3"] = 100.0  # the drivetrain's ringing is no verdict
    v = verdict(m, sc)
    assert v["jerk_measure"] == "passenger_filtered_peak_abs_jerk_m_s3"
    assert not v["jerk_ok"] and v["accel_ok"] and not v["comfortable"] and v["feasible"]
    m["passenger_filtered_peak_abs_jerk_m_s3"] = sc.comfort.jerk_limit * 0.99
    assert verdict(m, sc)["comfortable"]
    # a stalled case is never comfortable, however smooth
    stalled = dict(m, stalled=True, stall_time_s=1.234, stall_level_rpm=500.0)
    v = verdict(stalled, sc)
    assert v["jerk_ok"] and v["accel_ok"] and not v["feasible"] and not v["comfortable"]
    assert v["reasons"] == ["the engine stalls at t = 1.234 s (below its stall speed of 500 rpm)"]
    # wheel slip and an overheated pack too
    assert not verdict(dict(m, adhesion_utilisation=1.05), sc)["feasible"]
    hot = dict(m, peak_plate_temperature_K=sc.clutch.max_plate_temperature + 1.0)
    assert not verdict(hot, sc)["feasible"] or sc.clutch.max_plate_temperature == 0
    # a lamellar launch that does not lock up is not a launch
    assert not verdict(dict(m, lockup_time_s=None), sc, lockup_expected=True)["feasible"]


def test_markdown_numbers_equal_json(cases):
    sc, cs = cases
    js = comparison_json(cs)["cases"]
    md = comparison_markdown(cs, sc)
    lines = {ln.split("|")[1].strip(): [c.strip() for c in ln.split("|")[3:-1]] for ln in md.splitlines()
             if ln.startswith("| ") and not ln.startswith("| quantity")}
    for key, label, _unit, fmt in TABLE_ROWS:
        cells = lines[label]
        assert len(cells) == len(js)
        for cell, obj in zip(cells, js):
            assert cell == format_value(obj[key], fmt)
            if obj[key] is not None:  # the printed number is the JSON number, rounded
                digits = re.findall(r"\{:\.(\d+)f\}", fmt)
                assert float(cell) == pytest.approx(round(obj[key], int(digits[0])), abs=10 ** -int(digits[0]))


def test_compare_without_a_feasible_ramp_uses_the_scenarios_own_schedule(tmp_path, monkeypatch):
    """No linear ramp of the grid within the limits (e.g. a grade that lugs the engine under every ramp): the
    comparison still runs, the scenario's [pressure] schedule standing in for the ramp (it was an exit 3)."""
    from dmu_control.cli import main
    from dmu_control.core.errors import InfeasibleDesign
    from dmu_control.design import baselines as B

    def no_ramp(sc, gear=None, *, t_max=None):
        raise InfeasibleDesign(f"{sc.name}: no linear ramp of the grid locks up within t_max = 6 s within the limits")

    monkeypatch.setattr(B, "best_ramp", no_ramp)
    out = tmp_path / "c"
    assert main(["compare", "railcar_laden", "--no-optimal", "--no-counterpart", "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "comparison.json").read_text())
    assert "lamellar_ramp" in [c["case"] for c in doc["cases"]]
