"""``dmu-control validate`` and ``dmu-control simulate``: outputs and bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import shipped

from dmu_control import Simulator, build_drive
from dmu_control.cli import main
from dmu_control.config.scenario import resolve
from dmu_control.core.output import MANIFEST
from dmu_control.core.units import BAR, RPM
from dmu_control.model.schedule import PressureSchedule, read_csv, to_csv_text
from dmu_control.sim.metrics import METRIC_KEYS

TIMESERIES_REQUIRED = ["t_s", "Mk_Nm", "Mr_Nm", "Mt_Nm", "Mpr_Nm", "Mc_Nm", "n1_rpm", "n2_rpm", "dphi_rad",
                       "slip_rad_s", "v_m_s", "a_m_s2", "jerk_m_s3", "p_bar", "P_slip_W"]
PAPER_KEYS = {"I1", "I2", "I3", "m_t", "R", "i_g", "i_dg", "k", "c", "b1", "b2", "S", "f", "n", "R_c", "p_max"}


def _read_csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    cols = {h: [r[i] for r in body] for i, h in enumerate(header)}
    return header, {h: np.array(v, float) for h, v in cols.items() if not h.startswith("mode_")}


# ---------------------------------------------------------------------------
# Happy paths
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "out"
    rc = main(["simulate", "railcar_laden", "--out", str(out), "--quiet"])
    return rc, out


def test_simulate_writes_timeseries_metrics_and_figure(simulated):
    rc, out = simulated
    assert rc == 0
    header, cols = _read_csv(out / "timeseries.csv")
    assert set(TIMESERIES_REQUIRED) <= set(header)
    assert header[0] == "t_s"
    m = json.loads((out / "metrics.json").read_text())
    assert set(METRIC_KEYS) <= set(m)
    png = sorted(out.glob("*.png"))
    assert png and png[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(out.glob("*.svg"))
    # nothing but the published files: no staging leftovers beside or inside --out
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]
    # the files hold the simulation's numbers (units in the column names)
    res = Simulator(build_drive(shipped("railcar_laden"), "lamellar")).run()
    np.testing.assert_allclose(cols["t_s"], res.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cols["n1_rpm"], res.y["n1"] / RPM, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(cols["p_bar"], res.y["p"] / BAR, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(cols["jerk_m_s3"], res.y["jerk"], rtol=1e-8, atol=1e-6)
    assert m["lockup_time_s"] == pytest.approx(res.lockup_time(), abs=1e-9)
    assert m["energy_balance_rel_error"] <= 1e-6
    assert m["clutch"] == "lamellar"
    # the clutch mode column: forward until the lock-up row pair, stuck after it
    with open(out / "timeseries.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    modes = [r["mode_clutch"] for r in rows]
    k = modes.index("stuck")
    assert set(modes[:k]) == {"forward"} and set(modes[k:]) == {"stuck"}
    assert float(rows[k]["t_s"]) == float(rows[k - 1]["t_s"]) == pytest.approx(m["lockup_time_s"], abs=1e-9)


def test_simulate_flexible_has_no_lockup(tmp_path):
    out = tmp_path / "flex"
    assert main(["simulate", "paper_dmmu", "--clutch", "flexible", "--t-end", "2", "--out", str(out),
                 "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["lockup_time_s"] is None
    _, cols = _read_csv(out / "timeseries.csv")
    assert cols["t_s"][-1] == pytest.approx(2.0)
    assert cols["Mk_Nm"][0] == pytest.approx(1500.0, rel=0.05)


def test_pressure_schedule_round_trips(tmp_path):
    sched = PressureSchedule((0.0, 0.5, 1.7, 3.0), (1.2e5, 3.0e5, 7.5e5, 12.0e5))
    f = tmp_path / "p.csv"
    f.write_text(to_csv_text(sched))
    back = read_csv(f)
    np.testing.assert_allclose(back.t_s, sched.t_s, rtol=1e-12)
    np.testing.assert_allclose(back.p_pa, sched.p_pa, rtol=1e-12)
    out = tmp_path / "out"
    assert main(["simulate", "railcar_laden", "--pressure", str(f), "--t-end", "3", "--out", str(out),
                 "--quiet"]) == 0
    _, cols = _read_csv(out / "timeseries.csv")
    dead = shipped("railcar_laden").hydraulics.dead_time
    np.testing.assert_allclose(cols["p_cmd_bar"], sched.sample(cols["t_s"], dead) / BAR, rtol=1e-9, atol=1e-9)
    # the actual pressure lags the command (first-order hydraulics)
    assert np.all(cols["p_bar"][cols["t_s"] > 0.6] < cols["p_cmd_bar"][cols["t_s"] > 0.6])


def test_validate_checks_a_sweep_file_and_every_point(capsys, tmp_path):
    from dmu_control.config.scenario import SCENARIO_DIR

    example = SCENARIO_DIR / "sweep_example.toml"
    assert main(["validate", str(example)]) == 0
    out = capsys.readouterr().out
    assert "ok (sweep gear_mass_mu: 18 points" in out
    assert main(["validate", str(example), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["n_points"] == 18 == len(d["points"]) and d["kinds"] == ["simulation", "modal"]
    # a bad value in one point: one line naming the file, the point, the key and the reason; exit 2
    bad = tmp_path / "bad.toml"
    bad.write_text(example.read_text().replace('"56 t"', '"56 kg*m"'))
    r = subprocess.run([sys.executable, "-m", "dmu_control", "validate", str(bad)], capture_output=True, text=True,
                       check=False)
    assert r.returncode == 2 and r.stdout == ""
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    # each listed value is checked like a scenario's when the sweep file is read: the key names the value
    assert str(bad) in err and "sweep.parameters.vehicle.mass[2]" in err and "wrong dimension" in err


def test_validate_ok_and_json(capsys):
    assert main(["validate", "railcar_laden"]) == 0
    assert "ok" in capsys.readouterr().out
    assert main(["validate", "railcar_laden", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    P = d["paper"]
    assert set(P) == PAPER_KEYS
    assert P["m_t"] == pytest.approx(48000.0)
    assert P["p_max"] == pytest.approx(16e5)
    assert P["k"] == pytest.approx(40000.0)
    assert P["R"] == pytest.approx(0.385)
    assert P["S"] == pytest.approx(0.02)
    assert P["I1"] == pytest.approx(3.0)
    assert P["i_g"] == [3.43, 2.01, 1.42, 1.0, 0.83, 0.66]
    assert P["n"] == 10
    assert d["engine"]["idle_speed"] == pytest.approx(700 * RPM)


def test_validate_loads_the_comparison_counterpart(tmp_path, capsys):
    """A counterpart that compare and the report would refuse fails validate too: one line, exit 2."""
    f = tmp_path / "laden.toml"
    text = resolve("railcar_laden").read_text()
    f.write_text(text.replace('converter = "railcar_dhmu"', 'converter = "railcar_dhmx"'))
    assert main(["validate", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "comparison.converter" in err[0] and "railcar_dhmx" in err[0]


def test_python_dash_m_help():
    r = subprocess.run([sys.executable, "-m", "dmu_control", "--help"], capture_output=True, text=True, timeout=120,
                       check=False)
    assert r.returncode == 0, r.stderr
    assert "simulate" in r.stdout and "validate" in r.stdout


_MODULES = """
import sys
from dmu_control.cli import main
code = main(sys.argv[1:])
sys.stderr.write("\\nMODULES " + " ".join(sorted(sys.modules)) + "\\n")
sys.exit(code)
"""


def _top_level_modules_after(argv: list[str]) -> set[str]:
    """Top-level packages imported by a fresh ``dmu-control ARGV`` process."""
    r = subprocess.run([sys.executable, "-c", _MODULES, *argv], capture_output=True, text=True, timeout=120,
                       check=False)
    assert r.returncode == 0, r.stderr
    return {m.split(".")[0] for m in r.stderr.rsplit("MODULES ", 1)[1].split()}


@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["report", "--help"], ["simulate", "--help"]])
def test_help_and_version_import_no_numerics(argv):
    """--help of any command stays cheap: none of the numerical libraries (nor pint) is imported."""
    mods = _top_level_modules_after(argv)
    assert "dmu_control" in mods
    assert sorted(mods & {"casadi", "control", "scipy", "matplotlib", "numpy", "pint"}) == []


def test_validate_imports_no_solver_and_no_plotting():
    # pint itself imports numpy (and scipy's top level, and dask when installed): validate needs pint
    mods = _top_level_modules_after(["validate", "railcar_laden"])
    assert "pint" in mods
    assert sorted(mods & {"casadi", "control", "matplotlib"}) == []


def test_report_help_shows_out_as_required(capsys):
    assert main(["report", "--help"]) == 0
    out = capsys.readouterr().out
    usage = out.split("\n\n")[0]
    assert "report [SCENARIO] --out DIR" in usage and "[--out DIR]" not in usage
    assert "report --all" in usage
    assert "output folder, required" in out


def test_simulate_clutch_choices_are_the_drive_variants():
    from dmu_control.cli import simulate
    from dmu_control.model.powertrain import ALL_VARIANTS

    assert simulate.CLUTCHES == tuple(ALL_VARIANTS)


def test_results_record_no_absolute_path_of_the_machine(tmp_path, monkeypatch):
    """A scenario inside the current folder is recorded relative to it, a shipped one by its name."""
    from dmu_control.config.scenario import SCENARIO_DIR

    own = tmp_path / "my_car.toml"
    own.write_text(resolve("railcar_laden").read_text(encoding="utf-8"), encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    for scenario, recorded in ((str(own), "my_car.toml"), ("railcar_laden", "railcar_laden")):
        argv = ["modal", scenario, "--gear", "1", "--out", str(tmp_path / "out"), "--quiet"]
        monkeypatch.setattr(sys, "argv", ["dmu-control", *argv])
        assert main(argv) == 0
        text = (tmp_path / "out" / "modes.json").read_text(encoding="utf-8")
        prov = json.loads(text)["provenance"]
        assert prov["scenario"] == recorded
        assert prov["command_line"] == f"dmu-control modal {recorded} --gear 1 --out out --quiet"
        for machine_path in (str(tmp_path), str(SCENARIO_DIR), str(SCENARIO_DIR.parent)):
            assert machine_path not in text


# ---------------------------------------------------------------------------
# Bad input: exit 2, one line naming file and key/line and the reason, --out untouched
# ---------------------------------------------------------------------------

BASE = resolve("railcar_laden").read_text(encoding="utf-8")


def _scenario_with(old: str, new: str) -> str:
    assert BASE.count(old) == 1, old
    return BASE.replace(old, new)


SCENARIO_CASES = {
    "unknown key": (_scenario_with('idle_speed = "700 rpm"', 'idle_sped = "700 rpm"'),
                    "engine.idle_sped", ["unknown key", "did you mean 'idle_speed'"]),
    "missing key": (_scenario_with('mass = "48 t"', ""), "vehicle.mass", ["missing"]),
    "wrong type": (_scenario_with("surfaces = 10 ", 'surfaces = "ten" '), "clutch.surfaces", ["integer"]),
    "NaN": (_scenario_with('inertia = "3.0 kg*m^2"', "inertia = nan"), "engine.inertia", ["not finite"]),
    "zero inertia": (_scenario_with('input_inertia = "0.6 kg*m^2"', "input_inertia = 0"),
                     "gearbox.input_inertia", ["positive"]),
    "negative mass": (_scenario_with('mass = "48 t"', 'mass = "-48 t"'), "vehicle.mass", ["positive"]),
    "zero stiffness": (_scenario_with('stiffness = "40 kN*m/rad"', 'stiffness = "0 kN*m/rad"'),
                       "coupling.stiffness", ["positive"]),
    "negative pressure limit": (_scenario_with('max_pressure = "16 bar"', 'max_pressure = "-16 bar"'),
                                "clutch.max_pressure", ["positive"]),
    "unknown unit": (_scenario_with('wheel_radius = "0.385 m"', 'wheel_radius = "0.385 furlongz"'),
                     "vehicle.wheel_radius", ["cannot parse"]),
    "wrong dimension": (_scenario_with('max_pressure = "16 bar"', 'max_pressure = "15 kg"'),
                        "clutch.max_pressure", ["wrong dimension"]),
    "invalid TOML": (BASE.replace("[engine]", "[engine"), None, ["invalid TOML"]),
}

CSV_CASES = {
    "missing column": ("t_s,p\n0,1\n1,2\n", "line 1", ["p_bar"]),
    "not a number": ("t_s,p_bar\n0,1\n1,two\n", "line 3", ["not a number"]),
    "ragged row": ("t_s,p_bar\n0,1\n1\n", "line 3", ["fields"]),
    "non-monotonic": ("t_s,p_bar\n0,1\n2,3\n1,5\n", "line 4", ["increasing"]),
    "repeated time": ("t_s,p_bar\n0,1\n1,3\n1,5\n", "line 4", ["increasing"]),
    "negative pressure": ("t_s,p_bar\n0,1\n1,-3\n", "line 3", ["negative"]),
    "above p_max": ("t_s,p_bar\n0,1\n1,30\n", "line 3", ["p_max"]),
    "infinite": ("t_s,p_bar\n0,1\n1,inf\n", "line 3", ["finite"]),
    "empty": ("", None, ["empty"]),
    "header only": ("t_s,p_bar\n", None, ["no data"]),
}


def _prepopulated(tmp_path):
    """An earlier run's output folder (dmu-control's: it holds the manifest) that a failed run must not touch."""
    from dmu_control.core.output import staged_output

    out = tmp_path / "out"
    with staged_output(out, "simulate") as st:
        st.write_text("keep.txt", "an earlier result\n")
    return out


def _assert_rejected(capsys, argv, out, *, where, key, reasons):
    before = sorted(p.name for p in out.parent.iterdir())
    rc = main(argv)
    cap = capsys.readouterr()
    err = cap.err
    assert rc == 2, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert "Traceback" not in err
    assert where in line
    if key is not None:
        assert key in line
    for r in reasons:
        assert r in line
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "keep.txt"]
    assert (out / "keep.txt").read_text() == "an earlier result\n"
    assert sorted(p.name for p in out.parent.iterdir()) == before


@pytest.mark.parametrize("case", list(SCENARIO_CASES))
def test_bad_scenario_is_one_line_exit_2(tmp_path, capsys, case):
    text, key, reasons = SCENARIO_CASES[case]
    f = tmp_path / "bad_scenario.toml"
    f.write_text(text, encoding="utf-8")
    out = _prepopulated(tmp_path)
    _assert_rejected(capsys, ["simulate", str(f), "--out", str(out)], out, where=str(f), key=key,
                     reasons=reasons)
    _assert_rejected(capsys, ["validate", str(f)], out, where=str(f), key=key, reasons=reasons)
    _assert_rejected(capsys, ["validate", str(f), "--json"], out, where=str(f), key=key, reasons=reasons)


@pytest.mark.parametrize("case", list(CSV_CASES))
def test_bad_pressure_csv_is_one_line_exit_2(tmp_path, capsys, case):
    text, key, reasons = CSV_CASES[case]
    f = tmp_path / "schedule.csv"
    f.write_text(text, encoding="utf-8")
    out = _prepopulated(tmp_path)
    _assert_rejected(capsys, ["simulate", "railcar_laden", "--pressure", str(f), "--out", str(out)], out,
                     where=str(f), key=key, reasons=reasons)


def test_missing_files_are_one_line_exit_2(tmp_path, capsys):
    out = _prepopulated(tmp_path)
    nope = tmp_path / "nope.toml"
    _assert_rejected(capsys, ["simulate", str(nope), "--out", str(out)], out, where=str(nope), key=None,
                     reasons=["not found"])
    nocsv = tmp_path / "nope.csv"
    _assert_rejected(capsys, ["simulate", "railcar_laden", "--pressure", str(nocsv), "--out", str(out)], out,
                     where=str(nocsv), key=None, reasons=["not found"])


def test_gear_out_of_range_is_one_line_exit_2(tmp_path, capsys):
    """A gear from the command line is the command line's fault, not the scenario file's."""
    out = _prepopulated(tmp_path)
    _assert_rejected(capsys, ["simulate", "railcar_laden", "--gear", "99", "--out", str(out)], out,
                     where="command line", key="--gear", reasons=["out of range 1..6"])


def test_variant_the_scenario_cannot_build_is_one_line_exit_2(tmp_path, capsys):
    f = tmp_path / "no_coupling.toml"
    text = BASE
    start = text.index("[coupling]")
    end = text.index("[clutch]")
    f.write_text(text[:start] + text[end:], encoding="utf-8")
    out = _prepopulated(tmp_path)
    _assert_rejected(capsys, ["simulate", str(f), "--clutch", "flexible", "--out", str(out)], out,
                     where=str(f), key="coupling", reasons=["needs a [coupling] section"])


def test_out_that_is_a_file_is_one_line_exit_2(tmp_path, capsys):
    f = tmp_path / "results"
    f.write_text("not a folder")
    assert main(["simulate", "railcar_laden", "--t-end", "0.5", "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "--out" in err and "not a folder" in err
    assert f.read_text() == "not a folder"
    assert main(["simulate", "railcar_laden", "--t-end", "0.5", "--out", str(f / "sub")]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "not a folder" in err


def test_pressure_with_the_flexible_clutch_is_rejected(tmp_path, capsys):
    f = tmp_path / "p.csv"
    f.write_text("t_s,p_bar\n0,1\n1,5\n")
    out = _prepopulated(tmp_path)
    _assert_rejected(capsys, ["simulate", "railcar_laden", "--clutch", "flexible", "--pressure", str(f), "--out",
                              str(out)], out, where="command line", key="--pressure", reasons=["flexible"])


@pytest.mark.parametrize("cmd", ["optimize", "pareto"])
def test_the_schedule_design_on_a_start_up_from_rest_is_one_line_exit_2(cmd, tmp_path, capsys):
    """paper_dmmu starts engine and car from rest: no slip phase of a clutch on a running engine to design."""
    out = tmp_path / "o"
    assert main([cmd, "paper_dmmu", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err
    assert "paper_dmmu" in err and "initial_speed = 0" in err
    assert not out.exists()


def test_compare_on_a_start_up_from_rest_runs_the_scenarios_own_schedule(tmp_path):
    out = tmp_path / "c"
    assert main(["compare", "paper_dmmu", "--t-end", "3", "--out", str(out), "--quiet"]) == 0
    cases = json.loads((out / "comparison.json").read_text())["cases"]
    assert [c["case"] for c in cases] == ["flexible", "lamellar_ramp"]  # the ramp is its [pressure] schedule
    assert all(c["slip_energy_J"] is None or c["slip_energy_J"] >= 0 for c in cases)
