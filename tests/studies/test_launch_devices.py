"""The launch devices of one car on one demand: the counterpart, the same-car check, the energy split,
the CLI's comparison.json and the report's section."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from dmu_control.cli import main
from dmu_control.config.counterpart import SAME_CAR_KEYS, demand_speed, load_counterpart
from dmu_control.config.scenario import SCENARIO_DIR
from dmu_control.core.errors import ScenarioError
from dmu_control.core.output import staged_output
from dmu_control.core.units import KMH
from dmu_control.model.powertrain import default_schedule
from dmu_control.studies.compare import TABLE_ROWS, compare, format_value
from dmu_control.studies.device_metrics import DEVICE_KEYS, energy_split
from tests.conftest import shipped


@pytest.fixture(scope="module")
def pair():
    """railcar_laden with its converter counterpart, the friction launch on its [pressure] ramp (no search,
    no optimisation: the test's time goes into the simulations)."""
    laden, dhmu = shipped("railcar_laden"), shipped("railcar_dhmu")
    ramp = default_schedule(laden)
    from_laden = compare(laden, ramp=ramp, counterpart=load_counterpart(laden))
    from_dhmu = compare(dhmu, ramp=ramp, counterpart=load_counterpart(dhmu))
    return laden, dhmu, from_laden, from_dhmu


def test_the_shipped_pair_names_each_other_and_one_demand():
    laden, dhmu = shipped("railcar_laden"), shipped("railcar_dhmu")
    assert load_counterpart(laden).name == "railcar_dhmu"
    assert load_counterpart(dhmu).name == "railcar_laden"
    assert demand_speed(laden) == demand_speed(dhmu) == pytest.approx(10 * KMH)
    assert load_counterpart(shipped("railcar_empty")) is None


def test_cases_and_every_device_reaches_the_demand(pair):
    _laden, _dhmu, cases, _ = pair
    by = {c.key: c for c in cases}
    assert list(by) == ["flexible", "lamellar_ramp", "converter"]
    assert by["converter"].result.drive.scenario.name == "railcar_dhmu"
    assert by["lamellar_ramp"].result.drive.scenario.name == "railcar_laden"
    for c in cases:
        m = c.metrics
        assert set(DEVICE_KEYS) <= set(m)
        t = m["time_to_demand_speed_s"]
        assert t is not None and t + 1.0 <= c.result.t[-1] + 1e-9  # the run goes on beyond the demand
        assert m["launch_window_end_s"] >= t
        assert not any("demand" in r for r in c.verdict["reasons"])
    # the friction launch keeps its default window (the demand is reached inside it): 7.5 s
    assert by["lamellar_ramp"].result.t[-1] == pytest.approx(7.5)
    assert by["converter"].metrics["launch_converter_heat_J"] > 1e5
    assert by["lamellar_ramp"].metrics["launch_converter_heat_J"] is None
    assert by["lamellar_ramp"].metrics["launch_slip_energy_J"] > 5e4


@pytest.mark.parametrize("key", ["converter", "lamellar_ramp", "flexible"])
def test_energy_split_closes_against_the_engine_work(pair, key):
    c = next(c for c in pair[2] if c.key == key)
    m = c.metrics
    parts = energy_split(m)
    assert sum(parts.values()) == pytest.approx(m["engine_work_J"], rel=1e-6)
    assert abs(m["launch_energy_residual_J"]) <= 1e-6 * m["engine_work_J"]
    assert m["launch_device_loss_J"] == m["launch_slip_energy_J"] + (m["launch_converter_heat_J"] or 0.0)
    # the car's kinetic energy at the demand: 1/2 m v^2 within the output step's overshoot
    k = int(np.nonzero(c.result.t == m["launch_window_end_s"])[0][0])
    v = c.result.y["v"][k]
    assert v >= m["demand_speed_m_s"] > c.result.y["v"][k - 1]
    assert m["launch_vehicle_kinetic_J"] == pytest.approx(0.5 * 48e3 * v**2, rel=2e-2)
    for p in parts.values():
        assert p >= -1e-6 * m["engine_work_J"]


def test_either_scenario_gives_the_same_cases_and_numbers(pair):
    _laden, _dhmu, a, b = pair
    assert [c.key for c in a] == [c.key for c in b]
    keys = [k for k, *_ in TABLE_ROWS] + list(DEVICE_KEYS)
    for ca, cb in zip(a, b):
        assert ca.result.drive.scenario.name == cb.result.drive.scenario.name
        for k in keys:
            va, vb = ca.metrics.get(k), cb.metrics.get(k)
            assert (va is None) == (vb is None), (ca.key, k)
            if va is not None:
                assert va == pytest.approx(vb, rel=1e-12, abs=1e-12), (ca.key, k)
        assert ca.verdict == cb.verdict


def _pair_files(tmp_path: Path, mass: str = "48 t") -> Path:
    """railcar_laden naming a converter counterpart (a path relative to it) of the given mass."""
    dhmu = (SCENARIO_DIR / "railcar_dhmu.toml").read_text()
    assert 'mass = "48 t"' in dhmu
    (tmp_path / "dhmu_other.toml").write_text(dhmu.replace('mass = "48 t"', f'mass = "{mass}"', 1))
    laden = (SCENARIO_DIR / "railcar_laden.toml").read_text().replace('converter = "railcar_dhmu"',
                                                                       'converter = "dhmu_other.toml"')
    path = tmp_path / "laden.toml"
    path.write_text(laden)
    return path


def test_same_car_check_rejects_another_mass(tmp_path):
    from dmu_control.config.scenario import load

    assert load_counterpart(load(_pair_files(tmp_path))).name == "railcar_dhmu"  # the same car: accepted
    other = tmp_path / "other"
    other.mkdir()
    sc = load(_pair_files(other, mass="50 t"))
    with pytest.raises(ScenarioError) as ei:
        load_counterpart(sc)
    msg = str(ei.value)
    assert "\n" not in msg and ei.value.key == "comparison.converter" and sc.source in msg
    assert "vehicle.mass = 50000 there, 48000 here" in msg and "dhmu_other.toml" in msg
    assert "vehicle.mass" in SAME_CAR_KEYS


def test_cli_exits_2_on_another_car_and_writes_nothing(tmp_path, capsys):
    path = _pair_files(tmp_path, mass="50 t")
    out = tmp_path / "out"
    assert main(["compare", str(path), "--no-optimal", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "comparison.converter" in err[0] and "vehicle.mass" in err[0]
    assert not out.exists()


def test_scenario_names_the_transmission_it_has_not(tmp_path):
    from dmu_control.config.scenario import load

    p = tmp_path / "bad.toml"
    p.write_text((SCENARIO_DIR / "railcar_dhmu.toml").read_text().replace('mechanical = "railcar_laden"',
                                                                         'converter = "railcar_laden"'))
    with pytest.raises(ScenarioError, match=r"comparison.converter: this scenario has a \[converter\]"):
        load(p)


def test_cli_writes_the_converter_case_and_the_new_keys(tmp_path, monkeypatch):
    import dmu_control.report.build as build

    # the friction launch's schedule search is tested elsewhere; here the scenario's own ramp
    monkeypatch.setattr(build, "comparison_schedules",
                        lambda sc, gear, **kw: (default_schedule(sc), None, None))
    out = tmp_path / "c"
    assert main(["compare", "railcar_dhmu", "--out", str(out), "--quiet"]) == 0
    data = json.loads((out / "comparison.json").read_text())
    assert data["counterpart"] == "railcar_laden" and data["demand_speed_m_s"] == pytest.approx(10 * KMH)
    cases = {c["case"]: c for c in data["cases"]}
    assert list(cases) == ["flexible", "lamellar_ramp", "converter", "converter_optimal"]
    for c in cases.values():
        assert set(DEVICE_KEYS) <= set(c) and "verdict" in c and "feasible" in c["verdict"]
    assert cases["converter"]["converter_heat_J"] > 0 and cases["converter"]["launch_device_loss_J"] > 0
    for name in ("comparison.md", "comparison.png", "devices.png", "devices.svg"):
        assert (out / name).is_file(), name
    md = (out / "comparison.md").read_text()
    assert "time to the demand speed" in md and "torque converter" in md


def test_report_section_has_its_table_figure_and_verdict(pair, tmp_path):
    from dmu_control.report.build import _fig
    from dmu_control.report.sections_devices import DEVICE_ROWS, DEVICES_JSON, devices_section

    laden, dhmu, cases, _ = pair
    out = tmp_path / "r"
    with staged_output(str(out), "report") as st:
        sec = devices_section(st, laden, cases, _fig, dhmu)
    assert sec.title == "Launch devices compared"
    assert (out / "figures" / "devices.png").is_file()
    data = json.loads((out / DEVICES_JSON).read_text())
    assert [c["case"] for c in data["cases"]] == ["flexible", "lamellar_ramp", "converter"]
    table = next(b for b in sec.blocks if hasattr(b, "rows"))
    rows = {r[0]: r[2:] for r in table.rows}
    fmt = {k: f for k, _l, _u, f in TABLE_ROWS}
    label = {k: lab for k, lab, _u, _f in TABLE_ROWS}
    for key in DEVICE_ROWS:
        if key in label:
            assert rows[label[key]] == [format_value(c[key], fmt[key]) for c in data["cases"]], key
    text = " ".join(b.text for b in sec.blocks if hasattr(b, "text") and not hasattr(b, "rows"))
    conv = next(c for c in data["cases"] if c["case"] == "converter")
    assert f"{conv['time_to_demand_speed_s']:.2f} s" in text  # the paragraph's numbers are the JSON's
    assert "Infeasible: flexible clutch" in text
    assert not math.isnan(conv["engine_work_J"])


def test_converter_optimal_is_the_converter_launch_on_the_bridge_clutchs_optimum(pair):
    """The ``converter_optimal`` case plays the optimiser's bridge schedule: the same hydraulic launch up
    to the bridge engagement (the demand is reached before it, with the same numbers), then a shorter,
    less dissipative bridge engagement than the scenario's own ramp."""
    from dmu_control.report.build import converter_schedule

    laden, dhmu, _, _ = pair
    sched = converter_schedule(dhmu)
    assert sched is not None and converter_schedule(dhmu, optimal=False) is None
    assert converter_schedule(laden) is None  # no converter: no bridge to optimise
    with_opt = compare(laden, ramp=default_schedule(laden), counterpart=dhmu, converter_schedule=sched)
    by = {c.key: c for c in with_opt}
    assert list(by)[-2:] == ["converter", "converter_optimal"]
    base, opt = by["converter"], by["converter_optimal"]
    assert opt.metrics["time_to_demand_speed_s"] == pytest.approx(base.metrics["time_to_demand_speed_s"], rel=1e-6)
    lock = {k: c.result.lockup_time("clutch") for k, c in (("base", base), ("opt", opt))}
    assert lock["opt"] is not None and lock["base"] is not None and lock["opt"] < lock["base"]
    slip = {k: float(c.result.energy["D:clutch"][-1]) for k, c in (("base", base), ("opt", opt))}
    assert slip["opt"] < slip["base"]


def test_a_converter_scenario_alone_has_no_friction_launch_and_its_bridge_must_lock_up():
    """Without its counterpart, a converter scenario's cases are the flexible idealisation and the converter: its
    [clutch] is the bridge clutch, not a launch clutch.  A bridge that has not locked up by the end of the run
    makes the converter case infeasible, as in ``simulate``."""
    dhmu = shipped("railcar_dhmu")
    cases = compare(dhmu)
    assert [c.key for c in cases] == ["flexible", "converter"]
    conv = cases[1]
    assert conv.metrics["lockup_time_s"] is not None and conv.verdict["feasible"], conv.verdict
    short = compare(dhmu, t_end=10.0)[1]  # the bridge starts at 14 s
    assert short.metrics["lockup_time_s"] is None and not short.verdict["feasible"]
    assert "does not lock up" in " ".join(short.verdict["reasons"])
