"""Start-up metrics: settling, acceleration step, RMS jerk, energy balance."""

from __future__ import annotations

import copy
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import rigid_carbody, shipped

from dmu_control.core.output import json_text
from dmu_control.core.units import RPM
from dmu_control.model.powertrain import build_drive
from dmu_control.sim.metrics import (
    METRIC_KEYS,
    accel_step_at,
    compute_metrics,
    energy_balance,
    filtered_jerk,
    settle_time,
)
from dmu_control.sim.simulate import Simulator


@pytest.fixture(scope="module")
def lamellar():
    res = Simulator(build_drive(shipped("railcar_laden"), "lamellar")).run()
    return res, compute_metrics(res)


def test_settle_time_of_a_first_order_step():
    tau = 0.2
    t = np.linspace(0.0, 5.0, 50001)
    y = 1.0 - np.exp(-t / tau)
    ts = settle_time(t, y)
    # |y - y_end| = exp(-t/tau) - exp(-T/tau) drops below 2 % of the range at ~ tau ln 50
    assert ts == pytest.approx(tau * math.log(1.0 / 0.02), abs=2e-4)
    assert settle_time(t, np.full_like(t, 3.0)) == 0.0


def test_settle_time_is_none_when_still_moving():
    t = np.linspace(0.0, 1.0, 1001)
    assert settle_time(t, t**2) is None
    assert settle_time(t, np.sin(40 * t)) is None


def test_accel_step_at_event():
    t = np.array([0.0, 0.5, 1.0, 1.0, 1.5])
    res = SimpleNamespace(t=t, y={"a": np.array([0.1, 0.2, 0.3, 0.45, 0.45])})
    assert accel_step_at(res, 1.0) == pytest.approx(0.15)
    assert accel_step_at(res, 0.5) == 0.0  # no duplicate sample: no event there
    assert accel_step_at(res, None) == 0.0


def test_metrics_keys_and_values(lamellar):
    res, m = lamellar
    assert set(METRIC_KEYS) <= set(m)
    y, t = res.y, res.t
    assert m["min_engine_speed_rpm"] == pytest.approx(np.min(y["n1"]) / RPM, rel=1e-12)
    assert m["max_abs_dphi_rad"] == pytest.approx(np.max(np.abs(y["dphi"])), rel=1e-12)
    assert m["peak_abs_accel_m_s2"] == pytest.approx(np.max(np.abs(y["a"])), rel=1e-12)
    # the jerk metrics' window: up to the lock-up plus the settle window (the end sample interpolated)
    t1 = m["lockup_time_s"] + res.plant.scenario.optimization.settle_time
    assert m["jerk_window_end_s"] == pytest.approx(t1) and t1 < t[-1]
    inside = t <= t1
    tw = np.append(t[inside], t1)
    jw = np.append(y["jerk"][inside], np.interp(t1, t, y["jerk"]))
    assert m["peak_abs_jerk_m_s3"] == pytest.approx(np.max(np.abs(jw)), rel=1e-12)
    rms = math.sqrt(np.trapezoid(jw**2, tw) / t1)
    assert m["rms_jerk_m_s3"] == pytest.approx(rms, rel=1e-9)
    assert 0 < m["rms_jerk_m_s3"] < m["peak_abs_jerk_m_s3"]
    assert m["slip_energy_J"] == pytest.approx(np.trapezoid(y["P_slip"], t), rel=1e-3)
    assert m["final_speed_m_s"] == y["v"][-1]
    # JSON-ready (the CLI writes it as metrics.json)
    d = json.loads(json_text(m))
    assert d["lockup_time_s"] == m["lockup_time_s"]


def test_equilibrium_is_after_lockup_when_the_run_settles(lamellar):
    """The paper's lamellar start-up settles after lock-up (the railcar still accelerates at its end: None)."""
    assert lamellar[1]["equilibrium_time_s"] is None
    res = Simulator(build_drive(shipped("paper_dmmu"), "lamellar")).run()
    m = compute_metrics(res)
    eq, lock = m["equilibrium_time_s"], m["lockup_time_s"]
    assert eq is not None and lock is not None
    assert lock < eq < res.t[-1]
    # after eq every settling signal is within 2 % of its range around its final value; at eq one is not
    outside = []
    for k in ("Mk", "Mt", "n1", "n2"):
        y = res.y[k]
        off = np.abs(y - y[-1]) > 0.02 * np.ptp(y)
        assert not np.any(off[res.t > eq]), k
        outside.append(bool(np.any(off[res.t == eq])))
    assert any(outside)


def test_energy_balance_detects_a_missing_term(lamellar):
    res, _ = lamellar
    ok = energy_balance(res)
    assert ok["rel_error"] <= 1e-6
    assert ok["residual_J"] == pytest.approx(
        ok["engine_work_J"] - ok["delta_kinetic_J"] - ok["delta_potential_J"] - ok["viscous_loss_J"]
        - ok["slip_energy_J"] - ok["resistance_work_J"], abs=1e-9 * ok["engine_work_J"])
    bad = copy.copy(res)
    bad.energy = dict(res.energy)
    bad.energy["D:clutch"] = res.energy["D:clutch"] * 1.01  # a 1 % error in the slip energy
    err = energy_balance(bad)["rel_error"]
    assert err > 1e-3
    assert err == pytest.approx(0.01 * ok["slip_energy_J"] / ok["engine_work_J"], rel=1e-3)


def test_a_stall_is_an_event_located_between_samples():
    """Gear 2 of the laden car: the clutch locks at ~4.3 s while the engine has fallen to ~220 rpm
    (stall speed 500 rpm). The stall is an event, located on the cubic through the samples."""
    sc = shipped("railcar_laden")
    res = Simulator(build_drive(sc, "lamellar", 2)).run()
    m = compute_metrics(res)
    assert m["stalled"] and m["lockup_time_s"] is not None
    ts = m["stall_time_s"]
    assert ts < m["lockup_time_s"]
    ev = [e for e in m["events"] if e["element"] == "engine"]
    assert ev == [{"t_s": ts, "element": "engine", "mode": "stalled"}]
    assert [e["t_s"] for e in m["events"]] == sorted(e["t_s"] for e in m["events"])
    k = int(np.searchsorted(res.t, ts))
    assert res.y["n1"][k - 1] >= sc.engine.stall_speed > res.y["n1"][k]
    # the crossing agrees with a re-run that samples 100 times finer there
    fine = Simulator(build_drive(sc, "lamellar", 2), output_step=1e-5).run(ts + 1e-3)
    kf = int(np.argmax(fine.y["n1"] < sc.engine.stall_speed))
    assert fine.t[kf - 1] <= ts <= fine.t[kf] + 1e-12


def test_no_stall_on_a_good_launch_and_a_start_from_rest_is_judged_once_running(lamellar):
    assert not lamellar[1]["stalled"] and lamellar[1]["stall_time_s"] is None
    # the paper's engine has no stall speed and never turns backwards: no stall
    m = compute_metrics(Simulator(build_drive(shipped("paper_dmmu"), "flexible")).run())
    assert not m["stalled"]
    # the railcar's flexible clutch from rest, carbody rigid: the coupling's ringing turns the engine backwards
    # (it reached -9 rpm with stalled = false); it is judged although it never reached its stall speed
    res = Simulator(build_drive(rigid_carbody(shipped("railcar_laden")), "flexible")).run(1.0)
    m = compute_metrics(res)
    assert m["stalled"] and m["min_engine_speed_rpm"] < 0 and m["stall_level_rpm"] < 0
    assert np.max(res.y["n1"][res.t <= m["stall_time_s"]]) < shipped("railcar_laden").engine.stall_speed


@pytest.mark.parametrize("name", ["railcar_laden", "railcar_empty", "paper_dmmu"])
def test_slip_energy_is_never_negative(name):
    """The printed clutch (a signless torque) feeds the chain where it acts with the slip; that work is its
    own term, so the slip energy (it was -39.5 J and -129 J) is the dissipated part and the balance closes."""
    res = Simulator(build_drive(shipped(name), "lamellar-paper")).run()
    eb = energy_balance(res)
    assert eb["slip_energy_J"] >= 0.0 and eb["coupling_work_J"] >= 0.0
    for key in ("D:clutch", "W:clutch"):  # cumulative integrals of non-negative powers (to the tolerance)
        e = res.energy[key]
        assert np.all(np.diff(e) >= -1e-8 * max(float(e[-1]), 1.0)), key
    assert eb["rel_error"] <= 1e-6
    P = res.y["P_slip"]
    assert eb["slip_energy_J"] == pytest.approx(np.trapezoid(np.maximum(P, 0.0), res.t), rel=2e-3, abs=1e-3)


def test_filtered_jerk_is_the_derivative_of_the_moving_average():
    t = np.linspace(0.0, 6.0, 60001)
    ramp = np.clip(t - 1.0, 0.0, 2.0) * 0.4  # a = 0.4 m/s^3 * t from 1 s to 3 s, then held
    j = filtered_jerk(t, ramp, 1.0)
    assert np.max(np.abs(j)) == pytest.approx(0.4, rel=1e-9)
    # ringing of amplitude A at 19 Hz: the unfiltered jerk is 2 pi 19 A, the filtered at most 2 A / T
    A = 0.05
    ring = ramp + A * np.sin(2 * np.pi * 19.0 * t)
    assert np.max(np.abs(filtered_jerk(t, ring, 1.0))) <= 0.4 + 2 * A / 1.0 + 1e-9
    assert np.max(np.abs(np.gradient(ring, t))) > 2 * np.pi * 19 * A * 0.99


def test_a_clutch_that_breaks_away_after_lock_up_has_a_reslip_time_and_an_infeasible_verdict():
    """A clutch of too little capacity locks up, then the governor's rising request pulls more torque than it
    holds: ``reslip_time_s`` is its break-away, and the verdict says the case is infeasible."""
    import dataclasses

    from dmu_control import Simulator, build_drive
    from dmu_control.core.units import BAR
    from dmu_control.model.schedule import PressureSchedule
    from dmu_control.sim.metrics import compute_metrics
    from dmu_control.studies.compare import verdict

    sc = shipped("railcar_laden")
    sc = dataclasses.replace(sc, clutch=dataclasses.replace(sc.clutch, friction_coefficient=0.03))
    s = PressureSchedule((0.0, 4.0, 7.0, 7.5), (1.2 * BAR, 16 * BAR, 16 * BAR, 16 * BAR),
                         (900 * RPM, 900 * RPM, 900 * RPM, 1800 * RPM))
    res = Simulator(build_drive(sc, "lamellar", 1, schedule=s)).run(9.0)
    m = compute_metrics(res)
    modes = [(e.element, e.mode) for e in res.events if e.element == "clutch"]
    assert modes[:2] == [("clutch", "stuck"), ("clutch", "forward")]
    assert m["lockup_time_s"] is not None and m["reslip_time_s"] > m["lockup_time_s"]
    v = verdict(m, sc, lockup_expected=True)
    assert not v["feasible"] and any("slips again" in r for r in v["reasons"])
    # the clutch that holds: no re-slip
    m0 = compute_metrics(Simulator(build_drive(shipped("railcar_laden"), "lamellar", 1, schedule=s)).run(9.0))
    assert m0["lockup_time_s"] is not None and m0["reslip_time_s"] is None
