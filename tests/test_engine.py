"""The governed diesel engine: full-load curve and stall, drag map, governor, torque lag, equilibrium start."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import raw_toml, shipped

from dmu_control.config.scenario import from_dict
from dmu_control.core.errors import ScenarioError
from dmu_control.core.units import RPM
from dmu_control.model.chain import NUMPY
from dmu_control.model.engine import (
    combustion_limit,
    drag_torque,
    equilibrium_torque,
    full_load_table,
    governor_demand,
    governor_torque,
    pi_integrator_rate,
)
from dmu_control.model.powertrain import build_drive
from dmu_control.model.schedule import PressureSchedule
from dmu_control.sim.metrics import compute_metrics
from dmu_control.sim.simulate import Simulator


def test_governor_is_clipped_to_the_full_load_curve():
    e = shipped("railcar_laden").engine
    w = 600 * RPM
    assert governor_demand(e, w, 0.0) == pytest.approx(e.governor_gain * (e.speed_setpoint - w))
    # far below the request the demand exceeds full load: the torque is the full-load torque
    # (the combustion torque: with a drag map, full load plus the drag, so that the net is the data sheet's)
    full = float(full_load_table(e).numeric(w)) + float(drag_torque(e, NUMPY, w))
    assert float(governor_torque(e, NUMPY, w, 1e3)) == pytest.approx(full)
    # above the request the demand is negative: no torque (a diesel does not motor)
    assert float(governor_torque(e, NUMPY, 1.5 * e.speed_setpoint, 0.0)) == 0.0
    # a request given explicitly replaces the scenario's set-point
    assert governor_demand(e, w, 0.0, setpoint=w) == 0.0
    # the anti-windup integrator tracks the speed error while unsaturated
    assert float(pi_integrator_rate(e, NUMPY, w, 0.0, setpoint=w + 1.0)) == pytest.approx(1.0)


def test_a_schedule_with_the_default_request_changes_nothing():
    sc = shipped("railcar_laden")
    base = build_drive(sc, "lamellar")
    s = base.schedule
    same = PressureSchedule(s.t_s, s.p_pa, tuple(sc.engine.speed_setpoint for _ in s.t_s))
    r0 = Simulator(base).run(1.0)
    r1 = Simulator(build_drive(sc, "lamellar", schedule=same)).run(1.0)
    # the same launch; the request's knots (not delayed by the valve's dead time) end integrator calls
    # where the pressure's do not, so the two agree to the integrator's tolerance, not bit for bit
    np.testing.assert_allclose(r0.y["n1"], r1.y["n1"], rtol=1e-8)


def test_the_engine_follows_a_raised_speed_request_with_the_clutch_open():
    sc = shipped("railcar_laden")
    e = sc.engine
    w_hi = e.speed_setpoint + 100 * RPM
    # clutch at the kiss point (no torque): the PI governor brings the engine to the request
    s = PressureSchedule((0.0, 0.5, 3.0), (0.0, 0.0, 0.0), (e.speed_setpoint, w_hi, w_hi))
    r = Simulator(build_drive(sc, "lamellar", schedule=s)).run(3.0)
    assert r.y["n1"][-1] == pytest.approx(w_hi, rel=2e-3)
    assert r.y["n1"][0] == pytest.approx(e.speed_setpoint, rel=1e-12)


def test_full_load_falls_to_zero_below_the_stall_speed():
    e = shipped("railcar_laden").engine
    ws, band = e.stall_speed, e.stall_band
    full = float(full_load_table(e)(NUMPY, ws))
    assert float(combustion_limit(e, NUMPY, ws)) == pytest.approx(full + float(drag_torque(e, NUMPY, ws)))
    assert float(combustion_limit(e, NUMPY, ws - 0.5 * band)) == pytest.approx(
        0.5 * float(combustion_limit(e, NUMPY, ws - 0.5 * band, idealised=True)))
    for w in (ws - band, 0.5 * (ws - band), 0.0, -5.0):
        assert float(combustion_limit(e, NUMPY, w)) == 0.0, w  # no combustion torque at and below 0 rpm
        assert float(governor_torque(e, NUMPY, w, 1e3)) == 0.0
    # the paper's idealised torque source: the curve's lowest value down to 0 rpm
    assert float(combustion_limit(e, NUMPY, 0.0, idealised=True)) == pytest.approx(e.full_load_torque[0])


def _with_drag(e, **kw):
    return dataclasses.replace(e, damping=0.0, drag_speed=(0.0, 600 * RPM, 1800 * RPM),
                               drag_torque=(60.0, 100.0, 170.0), **kw)


def test_drag_map_replaces_b1_and_the_net_full_load_is_the_data_sheets():
    e = _with_drag(shipped("railcar_laden").engine)
    w = 900 * RPM
    drag = float(drag_torque(e, NUMPY, w))
    assert drag == pytest.approx(100.0 + 70.0 * 300 / 1200)
    # the combustion torque is limited to full load + drag: net, the data sheet's brake torque
    net = float(combustion_limit(e, NUMPY, w)) - drag
    assert net == pytest.approx(float(full_load_table(e)(NUMPY, w)))
    # the drag opposes the motion and vanishes at standstill
    assert float(drag_torque(e, NUMPY, 0.0)) == 0.0
    assert float(drag_torque(e, NUMPY, -w)) == pytest.approx(-drag)
    # the drive: the drag is a loss torque on the engine, Mpr shows it, the balance closes
    sc = dataclasses.replace(shipped("railcar_laden"), engine=e)
    d = build_drive(sc, "lamellar")
    assert d.names["engine_drag"] == "engine_drag"
    res = Simulator(d).run(2.0)
    i0 = 0
    assert res.y["Mpr"][i0] == pytest.approx(drag, rel=1e-9)
    m = compute_metrics(res)
    assert m["energy_balance_rel_error"] <= 1e-6
    assert m["energy_balance_J"]["viscous_loss_J"] > 0.9 * drag * w * 2.0 * 0.8


def test_a_b1_and_a_drag_map_together_are_refused():
    raw = raw_toml("railcar_laden")
    raw["engine"]["drag_speed"] = ["0 rpm", "2000 rpm"]
    raw["engine"]["drag_torque"] = ["50 N*m", "150 N*m"]
    raw["engine"]["damping"] = "0.3 N*m*s/rad"
    with pytest.raises(ScenarioError, match=r"engine\.damping"):
        from_dict(raw, "x.toml")


def test_the_engine_starts_in_equilibrium_at_its_launch_speed():
    """Clutch held open: the engine stays at its launch speed (it used to sag to 93.92 rad/s in 0.05 s)."""
    for eng in (shipped("railcar_laden").engine, _with_drag(shipped("railcar_laden").engine, torque_lag=0.2)):
        sc = dataclasses.replace(shipped("railcar_laden"), engine=eng)
        hold = PressureSchedule((0.0, 1.0), (sc.clutch.kiss_pressure, sc.clutch.kiss_pressure))
        d = build_drive(sc, "lamellar", schedule=hold)
        r = Simulator(d).run(1.0)
        assert np.max(np.abs(r.y["n1"] - eng.initial_speed)) <= 1e-7 * eng.initial_speed
        assert r.y["Mk"][0] == pytest.approx(equilibrium_torque(eng, eng.initial_speed), rel=1e-9)
        assert d.initial_conditions()["engine_in_equilibrium"]


def test_torque_lag_delays_the_build_up():
    """A step of the speed request: without a lag the torque jumps by Kp * dw, with tau it rises as
    1 - exp(-t / tau) at first."""
    sc = shipped("railcar_laden")
    e = sc.engine
    dw = 10 * RPM
    step = PressureSchedule((0.0, 0.5, 0.5 + 1e-9, 1.0), (1e5,) * 4,
                            (e.speed_setpoint, e.speed_setpoint, e.speed_setpoint + dw, e.speed_setpoint + dw))
    jumps = {}
    for tau in (0.0, 0.2):
        sc2 = dataclasses.replace(sc, engine=dataclasses.replace(e, torque_lag=tau))
        r = Simulator(build_drive(sc2, "lamellar", schedule=step)).run(0.6)
        i = int(np.searchsorted(r.t, 0.5 + 2e-3))
        jumps[tau] = float(r.y["Mk"][i] - r.y["Mk"][0])
    assert jumps[0.0] == pytest.approx(e.governor_gain * dw, rel=0.05)
    assert jumps[0.2] < jumps[0.0] * (1 - np.exp(-2e-3 / 0.2)) * 1.5
    assert jumps[0.2] > 0
