"""CLI of the linear analysis: modal --json shape, bode/campbell/design-chart files, bad-input exit codes."""

from __future__ import annotations

import csv
import json
import re

import pytest
from conftest import shipped

from dmu_control import modal_analysis
from dmu_control.cli import main
from dmu_control.config.scenario import resolve
from dmu_control.linear.design_chart import coupling_mode, design_chart
from dmu_control.linear.statespace import linear_model


def _csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_modal_json_prints_the_issue_shape(capsys):
    assert main(["modal", "railcar_laden", "--json", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out) == ["gears"] and [g["gear"] for g in out["gears"]] == [1, 2, 3, 4, 5, 6]
    sc = shipped("railcar_laden")
    for g in out["gears"]:
        assert list(g) == ["gear", "i_t", "modes"]
        assert g["i_t"] == pytest.approx(sc.i_t(g["gear"]), rel=1e-12)
        rb, cb, el = g["modes"]  # rigid body, the carbody on its traction link, the coupling
        for m in g["modes"]:
            assert list(m) == ["freq_hz", "damped_freq_hz", "damping_ratio", "rigid_body", "shape"]
        assert rb["rigid_body"] is True and rb["freq_hz"] == 0.0 and rb["damping_ratio"] is None
        assert el["rigid_body"] is False and cb["rigid_body"] is False and cb["freq_hz"] < el["freq_hz"]
        ref = modal_analysis(linear_model(sc, g["gear"]))[2]
        assert el["freq_hz"] == pytest.approx(ref["freq_hz"], rel=1e-12)
        assert el["damping_ratio"] == pytest.approx(ref["damping_ratio"], rel=1e-12)
        assert set(el["shape"]) == {"engine", "gearbox_in", "wheelset", "vehicle", "carbody"}
        assert el["shape"]["engine"] == 1.0


def test_modal_one_gear_table_and_files(tmp_path, capsys):
    assert main(["modal", "paper_dmmu", "--gear", "2", "--out", str(tmp_path / "m"), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert re.search(r"^\s+2\s+17\.5\s+1\s+14\.39", text, re.MULTILINE), text
    rows = _csv(tmp_path / "m" / "modal_table.csv")
    assert list(rows[0]) == ["gear", "i_t", "mode", "rigid_body", "freq_hz", "damped_freq_hz", "damping_ratio",
                             "node", "name"]
    assert [r["name"] for r in rows] == ["rigid body", "drivetrain torsion (coupling)"]
    assert [r["rigid_body"] for r in rows] == ["true", "false"]
    assert rows[1]["node"].startswith("coupling@")
    js = json.loads((tmp_path / "m" / "modes.json").read_text())
    assert js["gears"][0]["modes"][1]["nodes"][0]["element"] == "coupling"
    assert (tmp_path / "m" / "modes_vs_gear.png").stat().st_size > 0


def test_bode_writes_frequency_response_and_peaks(tmp_path):
    out = tmp_path / "b"
    assert main(["bode", "railcar_laden", "--out", str(out), "--quiet"]) == 0
    with open(out / "frequency_response.csv") as fh:
        assert fh.readline().strip() == "f_hz,input,output,mag_db,phase_deg"
    rows = _csv(out / "frequency_response.csv")
    pairs = [("Mk", "dphi"), ("Mk", "n2"), ("Mk", "a"), ("Mr", "dphi")]
    assert len(rows) == 4 * 2000
    assert {(r["input"], r["output"]) for r in rows} == set(pairs)
    peaks = json.loads((out / "resonance_peaks.json").read_text())["peaks"]
    f1 = coupling_mode(modal_analysis(linear_model(shipped("railcar_laden"), 1)))["freq_hz"]
    pk = {(p["input"], p["output"]): p for p in peaks}
    assert set(pk) == set(pairs)
    # the twist peak sits at the coupling's mode (damping ~10 % shifts it by ~1 %) and is the CSV's maximum
    assert pk[("Mk", "dphi")]["f_hz"] == pytest.approx(f1, rel=0.02)
    dphi = [float(r["mag_db"]) for r in rows if (r["input"], r["output"]) == ("Mk", "dphi")]
    assert pk[("Mk", "dphi")]["mag_db"] >= max(dphi) - 1e-9
    assert pk[("Mk", "dphi")]["mag_db"] - max(dphi) < 1e-3  # the grid is dense at the peak
    for a, b in pairs:
        assert (out / f"bode_{a}_{b}.png").stat().st_size > 0 and (out / f"bode_{a}_{b}.svg").exists()
    assert _csv(out / "resonance_peaks.csv")[0].keys() == {"input", "output", "f_hz", "gain", "mag_db", "mode"}
    # every peak is a resonance near an elastic mode, not a rounding-size bump at the grid's lowest frequency
    # (Mk -> a and Mr -> dphi have one of 1e-5 dB at 0.049 Hz)
    f_lo = min(float(r["f_hz"]) for r in rows)
    assert all(p["f_hz"] > 10 * f_lo for p in peaks)
    assert sorted(len([p for p in peaks if (p["input"], p["output"]) == pr]) for pr in pairs) == [2, 2, 2, 2]


def test_campbell_writes_critical_speeds(tmp_path):
    out = tmp_path / "c"
    assert main(["campbell", "railcar_laden", "--out", str(out), "--quiet"]) == 0
    rows = _csv(out / "critical_speeds.csv")
    assert list(rows[0]) == ["gear", "mode", "freq_hz", "order", "critical_speed_rpm", "main_order"]
    for r in rows:
        n = float(r["critical_speed_rpm"])
        assert n == pytest.approx(60 * float(r["freq_hz"]) / float(r["order"]), rel=1e-9)
        assert 700 <= n <= 1800
    assert {r["gear"] for r in rows} == {str(g) for g in range(1, 7)}
    js = json.loads((out / "campbell.json").read_text())
    assert js["main_order"] == 3.0 and js["orders"] == [0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    assert (out / "campbell.png").exists() and (out / "campbell.svg").exists()
    # a 4-cylinder engine with orders up to 4: the main order is 2
    # (beside the first run's folder: a run replaces its output folder as a whole, so none is nested in another)
    z4 = out.parent / f"{out.name}_z4"
    assert main(["campbell", "railcar_laden", "--out", str(z4), "--cylinders", "4", "--max-order", "4",
                 "--quiet"]) == 0
    js = json.loads((z4 / "campbell.json").read_text())
    assert js["main_order"] == 2.0 and js["orders"][-1] == 4.0
    assert all(c["main_order"] == (c["order"] == 2.0) for c in js["crossings"])


def test_design_chart_cli(tmp_path):
    out = tmp_path / "d"
    assert main(["design-chart", "railcar_laden", "--out", str(out), "--n-k", "3", "--damping", "0,70",
                 "--quiet"]) == 0
    rows = _csv(out / "design_chart.csv")
    assert len(rows) == 6
    f = [float(r["freq_hz"]) for r in rows if r["c_Nms_rad"] == "70"]
    sc = shipped("railcar_laden")
    k0 = sc.coupling.stiffness
    ref = design_chart(sc, [k0 / 10, k0, 10 * k0], [70.0])["rows"]
    assert f == pytest.approx([r["freq_hz"] for r in ref], rel=1e-9)  # the library's chart
    assert 8.0 < f[2] / f[0] < 10.0  # k from k/10 to 10 k: ~x 10, less where the carbody mode pulls it
    assert (out / "design_chart.png").exists()


def test_modal_with_slopes_at_an_operating_point(capsys):
    assert main(["modal", "railcar_laden", "--gear", "2", "--slopes", "--speed", "1200", "--load", "50",
                 "--json", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    (g,) = out["gears"]
    assert g["modes"][0]["rigid_body"] and not g["modes"][1]["rigid_body"]
    assert 3 < g["modes"][1]["freq_hz"] < 8  # the carbody on its traction link
    assert 15 < g["modes"][2]["freq_hz"] < 25  # the coupling


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("[dmu-control]")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("argv, cause", [
    (["modal", "railcar_laden", "--gear", "9", "--json"], "gear 9 out of range 1..6"),
    (["bode", "railcar_laden", "--gear", "0", "--out", "{tmp}/x"], "gear 0 out of range 1..6"),
    (["modal", "railcar_laden", "--slopes", "--speed", "1800", "--load", "20000"], "no equilibrium"),
    (["campbell", "railcar_laden", "--slopes", "--speed", "1800", "--load", "20000", "--out", "{tmp}/c"],
     "no equilibrium"),
    (["modal", "{singular}"], "singular mass matrix"),
    (["bode", "railcar_laden", "--f-min", "10", "--f-max", "1", "--out", "{tmp}/x"], "--f-min: 10 Hz must be below"),
])
def test_bad_input_exit_2_with_one_line(argv, cause, tmp_path, capsys):
    text = resolve("paper_dmmu").read_text()
    sing = tmp_path / "singular.toml"
    sing.write_text(re.sub(r'(?m)^inertia = "3\.0 kg\*m\^2".*$', 'inertia = "1e-14 kg*m^2"', text, count=1))
    argv = [a.format(tmp=tmp_path, singular=sing) for a in argv]
    assert main(argv) == 2
    cap = capsys.readouterr()
    line = _one_error_line(cap.err)
    assert line.startswith("dmu-control: error:") and cause in line
    assert not (tmp_path / "x").exists() and not (tmp_path / "c").exists()  # nothing half-written
