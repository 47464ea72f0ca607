"""Pareto fronts: the epsilon-constraint front over jerk, slip energy and engagement time (every point
replay-validated, bounds held, an efficient front over its real range), the weight sweep, and the CLI."""

from __future__ import annotations

import itertools
import json

import pytest

from dmu_control.cli import main
from dmu_control.config.scenario import load, resolve
from dmu_control.core.errors import InputError
from dmu_control.design.pareto import MEASURES, pareto_front, pareto_study, parse_objectives


@pytest.fixture(scope="module")
def laden():
    return load(resolve("railcar_laden"))


@pytest.fixture(scope="module")
def jerk_time(laden):
    return pareto_study(laden, "jerk,time", n_points=4, N=40)


def test_objectives_are_parsed_in_their_canonical_order():
    assert parse_objectives("time,jerk") == ("jerk", "time")
    assert parse_objectives(["energy", "time", "jerk"]) == ("jerk", "energy", "time")
    for bad, why in (("jerk", "two or three"), ("jerk,jerk", "two or three"), ("jerk,speed", "unknown objective"),
                     ("", "two or three")):
        with pytest.raises(InputError, match=why):
            parse_objectives(bad)


def test_jerk_time_front_holds_its_bounds_and_trades(jerk_time):
    f = jerk_time
    assert f.objectives == ("jerk", "time") and not f.rejected
    assert len(f.points) + len(f.dominated) == 4
    for p in f.points:
        assert p.schedule.validation["ok"]
        # the replayed lock-up keeps the bound (within one interval, the replay check's tolerance)
        assert p.value("time") <= p.bounds["time"] + p.schedule.metrics["max_interval_s"]
    # a tighter time bound costs jerk: sorted by time, the jerk falls
    pts = sorted(f.points, key=lambda p: p.value("time"))
    assert all(b.value("jerk") < a.value("jerk") for a, b in itertools.pairwise(pts))
    sp = f.spans()
    # the least engagement time anchors the sweep; the front spans well over 10 % of it
    assert f.anchors["time"]["least"] < min(p.value("time") for p in f.points)
    assert sp["time"].span_rel > 0.10 and sp["jerk"].span_rel > 0.10
    assert sp["time"].key == MEASURES["time"][0]


def test_three_objective_front_is_efficient(laden):
    f = pareto_study(laden, "jerk,energy,time", n_points=4, N=30)
    assert f.objectives == ("jerk", "energy", "time")
    assert len(f.points) >= 3
    vals = [[p.value(o) for o in f.objectives] for p in f.points]
    for i, a in enumerate(vals):  # no point dominates another
        for j, b in enumerate(vals):
            if i != j:
                assert not (all(x <= y for x, y in zip(b, a)) and any(x < y * (1 - 1e-3) for x, y in zip(b, a)))
    for p in f.points:
        assert p.value("energy") <= p.bounds["energy"] * (1 + 2e-2)  # the replay's energy tolerance


def test_weight_sweep_trades_jerk_for_slip_energy(laden):
    front = pareto_front(laden, N=40, w_energy=[0.005, 0.03, 0.1])
    assert len(front) == 3 and all(o.validation["ok"] for o in front)
    assert [o.weights.w_energy for o in front] == [0.005, 0.03, 0.1]
    E = [o.stats["cost_terms"]["slip_energy_J"] for o in front]
    J = [o.stats["cost_terms"]["jerk_integral_m2_s5"] for o in front]
    # a heavier energy weight buys less slip energy with more jerk (optimality, up to the solver tolerance)
    assert all(b <= a * (1 + 1e-6) for a, b in itertools.pairwise(E))
    assert all(b >= a * (1 - 1e-6) for a, b in itertools.pairwise(J))


def test_cli_pareto_objectives_writes_spans(tmp_path):
    out = tmp_path / "par"
    assert main(["pareto", "railcar_laden", "--objectives", "jerk,time", "--points", "4", "--N", "40",
                 "--no-baseline", "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "pareto.json").read_text())
    assert doc["objectives"] == ["jerk", "time"] and doc["method"] == "epsilon"
    assert set(doc["spans"]) == {"jerk", "energy", "time"}
    lines = (out / "pareto.csv").read_text().strip().splitlines()
    assert len(lines) - 1 == len(doc["points"]) >= 4 - len(doc["dominated"])
    times = [r["replay_engagement_time_s"] for r in doc["points"]]
    assert doc["spans"]["time"]["min"] == pytest.approx(min(times))
    assert doc["spans"]["time"]["span_rel"] > 0.1
    assert (out / "pareto.png").is_file()


def test_cli_pareto_rejects_bad_objectives(tmp_path, capsys):
    assert main(["pareto", "railcar_laden", "--objectives", "jerk,comfort", "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--objectives" in err[0] and "comfort" in err[0]
    assert not (tmp_path / "p").exists()


def test_cli_pareto_weight_sweep_keeps_its_columns(tmp_path):
    out = tmp_path / "par"
    assert main(["pareto", "railcar_laden", "--method", "weights", "--points", "3", "--N", "40", "--no-baseline",
                 "--out", str(out), "--quiet"]) == 0
    header = (out / "pareto.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["point", "w_jerk", "w_energy"] and "replay_passenger_rms_jerk_m_s3" in header
    assert json.loads((out / "pareto.json").read_text())["method"] == "weights"


def test_cli_pareto_without_a_feasible_ramp_writes_the_front(tmp_path, monkeypatch):
    """When no linear ramp of the grid meets the limits the front is still written, its reference point null
    with the reason (it was an exit 3 after a validated front)."""
    from dmu_control.core.errors import InfeasibleDesign
    from dmu_control.design import baselines as B

    def no_ramp(sc, gear=None, *, t_max=None):
        raise InfeasibleDesign(f"{sc.name}: no linear ramp of the grid locks up within t_max = 6 s within the limits")

    monkeypatch.setattr(B, "best_ramp", no_ramp)
    out = tmp_path / "par"
    assert main(["pareto", "railcar_laden", "--objectives", "jerk,time", "--points", "3", "--N", "40",
                 "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "pareto.json").read_text())
    assert doc["baseline_ramp"] is None and "no linear ramp of the grid" in doc["baseline_ramp_note"]
    assert doc["points"] and (out / "pareto.png").is_file()
