"""Model-predictive clutch control: the prediction model is the chain's, the estimator finds what the car
hides, the closed loop matches the offline optimum on the nominal car and never ends on a failed QP."""

from __future__ import annotations

import csv
import dataclasses as dc
import json

import numpy as np
import pytest

from dmu_control.cli import main
from dmu_control.closedloop.control_loop import closed_loop_simulator
from dmu_control.closedloop.nmpc import (
    NmpcSettings,
    Sensors,
    launch_cost,
    make_nmpc,
    nominal_reference,
    run_nmpc,
)
from dmu_control.config.scenario import load, resolve
from dmu_control.core.units import BAR, RPM
from dmu_control.model.engine import SPEED_REQUEST
from dmu_control.studies.robustness import apply_sample, draw_samples, engagement_metrics

NOMINAL = {"mass_kg": 48000.0, "mu_factor": 1.0, "mu_slope_factor": 1.0, "engine_torque_factor": 1.0,
           "lag_factor": 1.0, "grade": 0.0, "kiss_error_bar": 0.0, "dead_time_s": 0.02}


@pytest.fixture(scope="module")
def laden():
    return load(resolve("railcar_laden"))


@pytest.fixture(scope="module")
def optimum(laden):
    """The nominal engine-clutch optimum (t_max of the scenario) and its replay as the reference."""
    return nominal_reference(laden)


@pytest.fixture(scope="module")
def nominal_run(laden, optimum):
    ref, _ = optimum
    ctrl = make_nmpc(laden, reference=ref)
    return run_nmpc(laden, ctrl, ref.lockup_time + 1.0), ctrl


def test_the_prediction_model_is_the_plant_on_the_nominal_car(laden, optimum):
    """Open loop, the reference's own command and engine-speed request, no sensor noise: the controller's RK4
    model of the chain and the event-exact plant agree on the slip and the speeds while it slides (one
    definition, two evaluations)."""
    ref, _ = optimum
    assert ref.request is not None and ref.request.min() < 0.8 * ref.request[0]  # the request is lowered
    ctrl = make_nmpc(laden, reference=ref)
    m = ctrl.estimator.model
    z, d = m.scaled_start(), np.zeros(2)
    ts = ctrl.sample_time
    sim = closed_loop_simulator(dc.replace(laden, hydraulics=dc.replace(laden.hydraulics, dead_time=0.0)))
    log, sent = [], []

    class Probe:
        sample_time = ts

        def reset(self):
            pass

        def __call__(self, t, y):
            nonlocal z
            if sent:
                z = m.step(ts, z, sent[-1][0], d, sent[-1][1])[0]
            r = float(ref.request_at(t, m.setpoint))
            log.append((t, y["slip"], m.outputs(z, d, r)[0][1], y["n1"], m.outputs(z, d, r)[0][0]))
            sent.append((float(np.interp(t, ref.t, ref.command)) / BAR, r))
            return {"p_cmd": sent[-1][0] * BAR, SPEED_REQUEST: r}

    sim.run(ref.lockup_time - 0.5, controller=Probe())
    L = np.array(log)
    assert np.max(np.abs(L[:, 1] - L[:, 2])) < 0.05  # rad/s of slip (94 rad/s at the start)
    assert np.max(np.abs(L[:, 3] - L[:, 4])) < 0.3 * RPM * 10


def test_nominal_launch_matches_the_offline_optimum(laden, optimum, nominal_run):
    """On the nominal car the closed loop locks up with the reference and its cost (the optimum's weighted
    jerk, slip energy and time, evaluated on both launches alike) is within 5 % of the optimum's."""
    ref, opt = optimum
    run, _ = nominal_run
    t_lock = run.result.lockup_time()
    assert t_lock is not None and abs(t_lock - ref.lockup_time) < 0.15
    c_opt, c_mpc = launch_cost(opt.result, laden), launch_cost(run.result, laden)
    assert c_mpc == pytest.approx(c_opt, rel=0.05)
    assert run.fallbacks == 0 and len(run.steps) > 100
    assert all(s.iterations == 1 for s in run.steps)  # the real-time iteration
    # the ECU plays the optimum's engine-speed request too (no stall-guard offset on the nominal car)
    w = run.result.stats["held_inputs"][SPEED_REQUEST]
    slip = run.result.t < t_lock - 0.2
    assert np.max(np.abs(w[slip] - ref.request_at(run.result.t[slip], 0.0))) < 5.0 * RPM
    # the estimator finds nothing to correct on the nominal car
    assert abs(run.estimates["pressure_offset_bar"]) < 0.15 and abs(run.estimates["load_torque_Nm"]) < 150.0


def test_estimator_finds_the_kiss_point_error_and_the_grade(laden, optimum):
    """A car whose kiss point is 0.3 bar higher needs 0.3 bar more command for the same torque: the estimated
    offset is about -0.3 bar.  On a 2 % grade the load on the clutch output shaft is m g grade R / i_t."""
    ref, _ = optimum
    ctrl = make_nmpc(laden, reference=ref, settings=NmpcSettings(known_load=False))  # the grade is found
    kiss = run_nmpc(apply_sample(laden, {**NOMINAL, "kiss_error_bar": 0.3}), ctrl, ref.lockup_time + 0.5)
    assert kiss.estimates["pressure_offset_bar"] == pytest.approx(-0.3, abs=0.12)
    grade = run_nmpc(apply_sample(laden, {**NOMINAL, "grade": 0.02}), ctrl, ref.lockup_time + 0.5)
    v = laden.vehicle
    expected = v.mass * 9.81 * 0.02 * v.wheel_radius / laden.i_t()
    assert grade.estimates["load_torque_Nm"] == pytest.approx(expected, rel=0.25)
    assert abs(grade.estimates["pressure_offset_bar"]) < 0.15


def test_pressure_only_nmpc_keeps_the_request(laden):
    """Without engine coordination the reference is the pressure-only optimum and the request stays at the
    set-point; its slip energy is higher than the coordinated launch's (the lever the request has)."""
    st = NmpcSettings(coordinate_engine=False)
    ref, _ = nominal_reference(laden, coordinate_engine=False)
    assert ref.request is None
    ctrl = make_nmpc(laden, settings=st, reference=ref)
    run = run_nmpc(laden, ctrl, ref.lockup_time + 0.5)
    assert not ctrl.nmpc.coordinated and run.result.lockup_time() is not None
    w = run.result.stats["held_inputs"][SPEED_REQUEST]
    assert np.all(w == laden.engine.speed_setpoint)
    coordinated = nominal_reference(laden)[1].result.energy["D:clutch"][-1]
    assert run.result.energy["D:clutch"][-1] > 1.3 * coordinated


def test_a_weak_engine_on_a_grade_gets_a_higher_request(laden, optimum):
    """A heavy car with a 10 % weaker engine on 36 per mille: the engine sinks towards its stall margin at the
    reference's low request, and the NMPC raises the request above the reference's (its stall guard)."""
    ref, _ = optimum
    ctrl = make_nmpc(laden, reference=ref)
    car = apply_sample(laden, {**NOMINAL, "mass_kg": 50200.0, "grade": 0.0365, "engine_torque_factor": 0.9})
    run = run_nmpc(car, ctrl, ref.lockup_time + 0.5)
    res = run.result
    w = res.stats["held_inputs"][SPEED_REQUEST]
    raised = w - ref.request_at(res.t, 0.0)
    assert raised.max() > 20.0 * RPM
    assert res.y["n1"].min() > laden.engine.stall_speed


def test_a_guard_the_engine_cannot_hold_is_soft(laden, optimum):
    """Sample 39 of the study (51 t on 39 per mille, a kiss point 0.28 bar high): at full load the engine
    cannot hold the guard 30 rpm below the reference's engine speed.  A guard as stiff as the stall
    margin swings the command into a surge the passengers feel (filtered jerk over its limit); the
    default, softer guard launches the car within every limit."""
    ref, _ = optimum
    car = apply_sample(laden, draw_samples(laden, 40, 0)[39])
    verdicts = {}
    for weight in (NmpcSettings().guard_weight, NmpcSettings().slack_weight):
        ctrl = make_nmpc(laden, reference=ref, settings=NmpcSettings(guard_weight=weight))
        ctrl.know_car(car)
        verdicts[weight] = engagement_metrics(run_nmpc(car, ctrl, 6.25).result, car)
    soft, stiff = verdicts.values()
    assert NmpcSettings().guard_weight < NmpcSettings().slack_weight
    assert soft["success"], soft["failure"]
    assert stiff["failure"] == "jerk"
    assert stiff["passenger_filtered_peak_abs_jerk_m_s3"] > 1.5 * laden.comfort.jerk_limit
    assert soft["min_engine_speed_rpm"] * RPM > laden.engine.stall_speed


def test_the_known_mass_and_grade_start_the_load_term(laden, optimum):
    """Told the car's mass and the grade, the estimator starts from the load they imply beyond the nominal
    car's (grade force and rolling resistance on the clutch output shaft); told nothing, from zero."""
    ref, _ = optimum
    ctrl = make_nmpc(laden, reference=ref)
    v = laden.vehicle
    ctrl.know_load(52000.0, 0.03)
    ctrl.reset()
    expected = (52000.0 * 9.80665 * np.sin(np.arctan(0.03)) + v.davis_a * (52000.0 / v.mass - 1.0)) \
        * v.wheel_radius / laden.i_t()
    assert ctrl.estimates["load_torque_Nm"] == pytest.approx(expected, rel=1e-9)
    ctrl.know_load(None)
    ctrl.reset()
    assert ctrl.estimates["load_torque_Nm"] == 0.0


def test_a_failed_qp_keeps_the_shifted_plan_and_the_launch_goes_on(laden, optimum, monkeypatch):
    ref, _ = optimum
    ctrl = make_nmpc(laden, reference=ref)
    qp = ctrl.nmpc.qp
    calls = {"n": 0}

    def flaky(**kw):
        calls["n"] += 1
        if calls["n"] % 7 == 0:
            raise RuntimeError("simulated QP failure")
        return qp(**kw)

    flaky.stats = qp.stats  # type: ignore[attr-defined]
    monkeypatch.setattr(ctrl.nmpc, "_new_qp", lambda: flaky)  # each launch gets its QP from here
    run = run_nmpc(laden, ctrl, ref.lockup_time + 1.0)
    assert run.fallbacks > 10
    assert all(s.status.startswith("qp failed") for s in run.steps if s.status != "success")
    assert run.result.lockup_time() is not None


def test_sensors_are_seeded_and_quantised():
    s = Sensors(seed=3)
    y = {"n1": 94.2, "slip": 50.0, "v": 1.0, "p": 3e5}
    a = s.measure(np.random.default_rng(3), y)
    b = s.measure(np.random.default_rng(3), y)
    assert np.array_equal(a, b) and a.size == 3
    q = a[:2] / s.speed_resolution
    assert np.allclose(q, np.round(q))
    assert Sensors(pressure_sensor=True).measure(np.random.default_rng(0), y).size == 4
    assert np.all(Sensors().sigma() > 0)


def test_cli_mpc_writes_its_contract(tmp_path):
    out = tmp_path / "m"
    assert main(["mpc", "railcar_laden", "--sample", "2", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    for f in ("timeseries.csv", "mpc_steps.csv", "metrics.json", "mpc.png", "mpc.svg"):
        assert (out / f).is_file(), f
    rows = list(csv.DictReader((out / "mpc_steps.csv").read_text().splitlines()))
    assert list(rows[0]) == ["t_s", "solve_s", "iterations", "status"] and len(rows) > 100
    m = json.loads((out / "metrics.json").read_text())
    assert m["sample"] == 2 and m["sample_parameters"]["dead_time_s"] >= 0.0
    assert m["nmpc"]["fallbacks"] == sum(r["status"] != "success" for r in rows)
    assert set(m["estimates"]) == {"pressure_offset_bar", "load_torque_Nm"}


def test_cli_mpc_bad_sample_is_one_line(capsys, tmp_path):
    assert main(["mpc", "railcar_laden", "--sample", "-1", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "--sample" in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "x").exists()
