"""Repeated launches: the duty cycle's temperatures, its files and its command."""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json

import numpy as np
import pytest
from conftest import shipped

from dmu_control.cli import main
from dmu_control.core.errors import InputError
from dmu_control.studies.duty import DUTY_COLUMNS, duty_cycle, simulate_launch


@pytest.fixture(scope="module")
def launch():
    return simulate_launch(shipped("railcar_laden"))


def test_launches_heat_up_and_cool_in_between(launch):
    sc = shipped("railcar_laden")
    res, m = launch
    dc = duty_cycle(sc, 6, 60.0, launch=launch)
    rows = dc.rows
    assert [r["launch"] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert [r["t_start_s"] for r in rows] == [0.0, 60.0, 120.0, 180.0, 240.0, 300.0]
    assert all(r["slip_energy_J"] == m["slip_energy_J"] for r in rows)
    # the first launch is the launch's own metric (same model), the later ones start warmer
    assert rows[0]["plate_temperature_K"] == pytest.approx(m["peak_plate_temperature_K"], rel=1e-12)
    T = [r["plate_temperature_K"] for r in rows]
    assert all(b > a for a, b in itertools.pairwise(T))
    assert all(r["oil_temperature_K"] > sc.clutch.oil_temperature for r in rows)
    # cooling in between: the next launch starts from the exact exponential relaxation of the last
    model, lock_end = dc.model, float(res.t[res.t <= 60.0][-1])
    i_end = np.searchsorted(dc.t, lock_end, side="right") - 1
    start_2 = model.cool(np.array([dc.plate[i_end], dc.oil[i_end]]), 60.0 - lock_end)
    k2 = int(np.searchsorted(dc.t, 60.0))
    assert dc.plate[k2] == pytest.approx(start_2[0], rel=1e-12)
    # a long rest brings everything back to the cooled oil temperature: the launches become equal
    rested = duty_cycle(sc, 3, 3600.0, launch=launch)
    assert rested.rows[2]["plate_temperature_K"] == pytest.approx(rested.rows[0]["plate_temperature_K"], abs=0.05)
    assert dc.to_json()["peak_plate_temperature_K"] == max(T)


def test_the_plate_limit_and_bad_intervals(launch):
    sc = shipped("railcar_laden")
    lock = launch[1]["lockup_time_s"]
    low = dataclasses.replace(sc, clutch=dataclasses.replace(sc.clutch, max_plate_temperature=380.0))
    dc = duty_cycle(low, 3, 30.0, launch=launch)
    assert dc.limit_exceeded and dc.to_json()["first_launch_over_limit"] == 1
    ok = duty_cycle(sc, 1, 30.0, launch=launch)
    assert not ok.limit_exceeded and ok.to_json()["max_plate_temperature_K"] == sc.clutch.max_plate_temperature
    with pytest.raises(InputError, match="--interval"):
        duty_cycle(sc, 3, 0.5 * lock, launch=launch)
    with pytest.raises(InputError, match="--launches"):
        duty_cycle(sc, 0, 30.0, launch=launch)


def test_duty_command_writes_the_csv_and_the_json(tmp_path):
    out = tmp_path / "duty"
    assert main(["duty", "railcar_laden", "--launches", "4", "--interval", "45", "--out", str(out), "--quiet"]) == 0
    with open(out / "duty.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(DUTY_COLUMNS)
    assert [int(r["launch"]) for r in rows] == [1, 2, 3, 4]
    assert float(rows[3]["t_start_s"]) == 135.0
    doc = json.loads((out / "duty.json").read_text())
    assert doc["peak_plate_temperature_K"] == pytest.approx(max(float(r["plate_temperature_K"]) for r in rows),
                                                            rel=1e-9)
    assert doc["limit_exceeded"] is False and doc["launches"] == 4 and doc["interval_s"] == 45.0
    assert (out / "duty.png").is_file()


def test_duty_command_errors_are_one_line(tmp_path, capsys):
    assert main(["duty", "railcar_laden", "--launches", "2", "--interval", "1", "--out", str(tmp_path / "a"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--interval" in err[0] and "slip phase" in err[0]
    assert main(["duty", "railcar_laden", "--launches", "0", "--interval", "60", "--out", str(tmp_path / "b")]) == 2
    assert main(["duty", "paper_dmmu", "--launches", "2", "--interval", "60", "--out", str(tmp_path / "c"),
                 "--quiet"]) == 2  # no plate heat capacity given
    # a launch that stalls is no duty cycle: infeasible
    capsys.readouterr()
    assert main(["duty", "railcar_laden", "--gear", "2", "--launches", "2", "--interval", "60",
                 "--out", str(tmp_path / "d"), "--quiet"]) == 3
    assert not (tmp_path / "d").exists()
    assert "a lower gear than 2" in capsys.readouterr().err  # (in gear 1 there is none to advise)


def test_duty_over_the_plate_limit_warns_on_stderr(tmp_path, capsys):
    assert main(["duty", "railcar_laden", "--launches", "10", "--interval", "10", "--out", str(tmp_path / "a"),
                 "--quiet"]) == 0
    doc = json.loads((tmp_path / "a" / "duty.json").read_text())
    err = capsys.readouterr().err.strip().splitlines()
    assert doc["limit_exceeded"] and len(err) == 1
    assert err[0].startswith("dmu-control: warning: plate temperature")
    assert f"launch {doc['first_launch_over_limit']}" in err[0]
