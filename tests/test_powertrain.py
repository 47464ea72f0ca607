"""The drives built from a scenario: reduced inertias, element laws, outputs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import REQUIRED, shipped

from dmu_control.core.errors import ScenarioError
from dmu_control.core.units import BAR, RPM
from dmu_control.model.chain import BACKWARD, FORWARD, NUMPY, STUCK
from dmu_control.model.engine import drag_torque
from dmu_control.model.powertrain import DRIVE_OUTPUTS, VARIANTS, build_drive, default_schedule
from dmu_control.model.resistance import G
from dmu_control.model.schedule import PressureSchedule
from dmu_control.sim.metrics import compute_metrics
from dmu_control.sim.plant import ROLES, Plant
from dmu_control.sim.simulate import Simulator


@pytest.mark.parametrize("name", REQUIRED)
@pytest.mark.parametrize("variant", VARIANTS)
def test_clutch_output_cluster_has_the_reduced_inertia_eq2(name, variant):
    sc = shipped(name)
    for gear in range(1, len(sc.gearbox.ratios) + 1):
        d = build_drive(sc, variant, gear=gear)
        ch = d.chain
        i_t = sc.gearbox.ratios[gear - 1] * sc.gearbox.final_drive
        veh = sc.vehicle
        J2 = sc.gearbox.input_inertia + (veh.wheelset_inertia + veh.mass * veh.wheel_radius**2) / i_t**2
        assert d.i_t == pytest.approx(i_t, rel=1e-15)
        assert d.J2 == pytest.approx(J2, rel=1e-14)
        c2 = ch.cluster_of[ch.inertia_index("gearbox_in")]
        # a carbody on its traction link is a cluster of its own: rigidly joined it completes eq. 2
        body = (veh.mass - veh.bogie_mass) * veh.wheel_radius**2 / i_t**2 if d.names["carbody"] else 0.0
        assert ch.cluster_mass[c2] + body == pytest.approx(J2, rel=1e-14)
        c1 = ch.cluster_of[ch.inertia_index("engine")]
        assert ch.cluster_mass[c1] == pytest.approx(sc.engine.inertia, rel=1e-15)
        assert c1 != c2
        assert ch.ratio_of[ch.inertia_index("vehicle")] == pytest.approx(1.0 / i_t)


def test_lamellar_drive_topology():
    sc = shipped("railcar_laden")
    d = build_drive(sc, "lamellar")
    ch = d.chain
    assert [c.name for c in ch.clutches] == ["clutch", "rolling"]
    # engine, drum (behind the coupling), gearbox_in + wheelset + bogies, carbody (behind the traction link)
    assert ch.n_clusters == 4
    assert d.names["clutch_in"] == "drum"
    assert ch.cluster_mass[ch.cluster_of[ch.inertia_index("drum")]] == sc.coupling.drum_inertia
    assert [a.name for a in ch.aux] == ["p_clutch", "gov_int"]
    # the engine starts at launch speed, the car at rest
    x0 = ch.x0()
    assert x0[ch.state_names.index("omega:engine")] == pytest.approx(sc.engine.initial_speed)
    assert x0[ch.state_names.index("omega:gearbox_in")] == 0.0


def _state(ch, **kw):
    x = np.zeros(ch.nx)
    for k, v in kw.items():
        x[ch.state_names.index(k.replace("__", ":"))] = v
    return x


def test_friction_clutch_law():
    """Sliding: sign * mu(|slip|) * n R_c * S * (p - p_kiss); static: peak * f * n R_c * S * (p - p_kiss)."""
    sc = shipped("railcar_laden")
    cl = sc.clutch
    d = build_drive(sc, "lamellar")
    ch = d.chain
    mu = np.interp(12.0, cl.mu_slip_speed, np.array(cl.mu_factor) * cl.friction_coefficient)
    for p in (0.5e5, 1.0e5, 6e5):
        Fn = cl.piston_area * max(p - cl.kiss_pressure, 0.0)
        for mode in (BACKWARD, FORWARD):  # a mode's slip has the mode's sign
            x = _state(ch, omega__drum=100.0, omega__gearbox_in=100.0 - mode * 12.0, z__p_clutch=p)
            ev = ch.evaluate(NUMPY, 0.0, list(x), d.inputs(NUMPY, 0.0), [mode, FORWARD])
            assert float(ev["torque"]["clutch"]) == pytest.approx(mode * mu * cl.surfaces * cl.mean_radius * Fn,
                                                                  rel=1e-12, abs=1e-12)
        cap = float(ev["cap"]["clutch"])
        assert cap == pytest.approx(cl.static_factor * cl.friction_coefficient * cl.surfaces * cl.mean_radius * Fn,
                                    rel=1e-12, abs=1e-12)
        out = d.outputs(NUMPY, ev)
        assert float(out["slip"]) == pytest.approx(12.0)
        assert float(out["P_slip"]) == pytest.approx(float(out["Mc"]) * 12.0)
        assert float(out["p"]) == p


def test_paper_lamellar_clutch_is_eq10_as_printed():
    sc = shipped("paper_dmmu")
    cl = sc.clutch
    d = build_drive(sc, "lamellar-paper")
    ch = d.chain
    x = _state(ch, omega__engine=10.0, omega__gearbox_in=20.0)  # no sign, no stick phase: same torque
    for t in (0.0, 1.0, 3.0):
        u = d.inputs(NUMPY, t)
        ev = ch.evaluate(NUMPY, t, list(x), u, [FORWARD] * len(ch.clutches))
        assert float(ev["torque"]["clutch"]) == pytest.approx(
            cl.piston_area * float(u["p_cmd"]) * cl.friction_coefficient * cl.surfaces * cl.mean_radius, rel=1e-12)
    # and the spring k stays in the model (eq. 9/10 keep it)
    assert [s.name for s in ch.springs if s.role == "coupling"] == ["coupling"]


def test_outputs_definitions():
    sc = shipped("railcar_laden")
    d = build_drive(sc, "flexible")
    ch = d.chain
    w1, w2, ph1, ph2 = 90.0, 70.0, 1.3, 1.25
    x = _state(ch, omega__engine=w1, omega__gearbox_in=w2, phi__engine=ph1, phi__gearbox_in=ph2)
    ev = ch.evaluate(NUMPY, 0.0, list(x), {"Mk": 11.0, "Mr": 7.0}, [FORWARD])
    y = d.outputs(NUMPY, ev)
    R, i_t = sc.vehicle.wheel_radius, d.i_t
    assert float(y["n1"]) == w1 and float(y["n2"]) == w2
    assert float(y["v"]) == pytest.approx(R * w2 / i_t, rel=1e-14)  # eq. 3 corrected: v = R phi2' / i_t
    assert float(y["dphi"]) == pytest.approx(ph1 - ph2, rel=1e-14)
    drag = float(drag_torque(sc.engine, NUMPY, w1))  # the drag map (b1 = 0 with one)
    assert drag > 0
    assert float(y["Mpr"]) == pytest.approx(drag + sc.engine.damping * w1 + sc.gearbox.damping * w2, rel=1e-14)
    assert float(y["Mt"]) == pytest.approx(float(y["Mr"]) + float(y["Mpr"]), rel=1e-14)
    assert float(y["Mc"]) == pytest.approx(sc.coupling.stiffness * (ph1 - ph2) + sc.coupling.damping * (w1 - w2))
    v = R * w2 / i_t
    veh = sc.vehicle
    F = veh.davis_a + veh.davis_b * v + veh.davis_c * v * v + veh.mass * G * np.sin(np.arctan(veh.grade))
    # running resistance reflected to the clutch output shaft, plus the input Mr
    assert float(y["Mr"]) == pytest.approx(F * R / i_t + 7.0, rel=1e-12)
    assert float(y["a"]) == pytest.approx(R * float(ev["alpha"]["vehicle"]), rel=1e-14)
    # the engine torque output includes the additive input Mk
    ev0 = ch.evaluate(NUMPY, 0.0, list(x), {"Mr": 7.0}, [FORWARD])
    assert float(y["Mk"]) == pytest.approx(float(d.outputs(NUMPY, ev0)["Mk"]) + 11.0, rel=1e-12)


def test_rolling_resistance_holds_a_car_at_rest():
    """Davis A acts as static friction: it never pushes a standing car backwards."""
    sc = shipped("railcar_laden")
    d = build_drive(sc, "flexible", engine_model=False)
    ch = d.chain
    ev = ch.evaluate(NUMPY, 0.0, list(np.zeros(ch.nx)), {}, [STUCK])
    assert float(ev["alpha"]["vehicle"]) == 0.0
    assert abs(float(ev["lam"]["rolling"])) <= float(ev["cap"]["rolling"])


def test_grade_pulls_the_car_back():
    sc = shipped("railcar_laden")
    up = dataclasses.replace(sc, vehicle=dataclasses.replace(sc.vehicle, grade=0.02, davis_a=0.0, hill_hold=False))
    d = build_drive(up, "flexible", engine_model=False)
    ev = d.chain.evaluate(NUMPY, 0.0, list(np.zeros(d.chain.nx)), {}, [])
    F = float(d.outputs(NUMPY, ev)["Mr"]) * d.i_t / up.vehicle.wheel_radius
    assert F == pytest.approx(up.vehicle.mass * G * 0.02 / np.sqrt(1 + 0.02**2), rel=1e-12)


def test_schedule_drives_the_pressure_command():
    sc = shipped("railcar_laden")
    s = PressureSchedule((0.0, 1.0), (2e5, 8e5))
    d = build_drive(sc, "lamellar", schedule=s)
    dead = sc.hydraulics.dead_time  # the command reaches the valve after the dead time
    assert float(d.inputs(NUMPY, 0.5 + dead)["p_cmd"]) == pytest.approx(5e5)
    assert default_schedule(sc).p_pa == sc.pressure.p
    assert build_drive(sc, "flexible").inputs(NUMPY, 1.0) == {}


def test_variant_errors():
    sc = shipped("railcar_laden")
    with pytest.raises(ScenarioError, match="unknown clutch variant"):
        build_drive(sc, "hydraulic")
    with pytest.raises(ScenarioError, match=r"gearbox\.gear"):
        build_drive(sc, "lamellar", gear=7)
    no_cl = dataclasses.replace(sc, clutch=None, pressure=None)
    for v in ("lamellar", "lamellar-paper"):
        with pytest.raises(ScenarioError, match="clutch"):
            build_drive(no_cl, v)
    no_cp = dataclasses.replace(sc, coupling=None)
    for v in ("flexible", "lamellar-paper"):
        with pytest.raises(ScenarioError, match="coupling"):
            build_drive(no_cp, v)
    # the physical lamellar drive works without a coupling (clutch on the engine directly)
    d = build_drive(no_cp, "lamellar")
    assert d.names["clutch_in"] == "engine"
    assert d.chain.n_clusters == 3  # engine, gearbox_in + wheelset + bogies, carbody


@pytest.mark.parametrize("variant", VARIANTS)
def test_a_drive_is_a_plant_with_roles_kinks_and_its_scenarios_settings(variant):
    sc = shipped("railcar_laden")
    d = build_drive(sc, variant)
    assert isinstance(d, Plant)
    assert d.output_names == DRIVE_OUTPUTS
    assert d.derivatives == {"jerk": "a", "jerk_passenger": "a_passenger", "alpha_engine": "n1"}
    assert set(d.roles) <= set(ROLES)
    assert {v for k, v in d.roles.items() if k != "lockup_clutch"} <= {*DRIVE_OUTPUTS, *d.derivatives}
    assert ("lockup_clutch" in d.roles) == (variant == "lamellar")
    assert d.stall_speed == sc.engine.stall_speed  # stall is judged in every variant
    assert d.default_settings() is sc.simulation
    assert d.time_events() == ()  # schedules are continuous: kinks, no discontinuities
    if variant == "flexible":
        assert d.kinks() == ()
    else:
        dead = sc.hydraulics.dead_time
        assert d.kinks() == tuple(sorted(t + dead for t in d.schedule.t_s if t + dead > 0))



def test_outputs_say_what_they_measure_and_slip_is_drum_minus_gearbox_input():
    """n1 is the engine, n_drum the clutch input (drum), n2 the gearbox input; the slip is the drum's
    speed minus the gearbox input's, exactly, also after lock-up while n1 - n2 rings with the coupling."""
    sc = shipped("railcar_laden")
    d = build_drive(sc, "lamellar")
    assert d.names["clutch_in"] == "drum"
    res = Simulator(d).run()
    y = res.y
    np.testing.assert_allclose(y["slip"], y["n_drum"] - y["n2"], rtol=0, atol=1e-12)
    after = res.t > res.lockup_time() + 0.01
    assert np.max(np.abs(y["slip"][after])) < 1e-9
    assert np.max(np.abs((y["n1"] - y["n2"])[after])) > 0.05  # the coupling's ringing is not slip
    x0 = d.chain.x0()
    ev = d.chain.evaluate(NUMPY, 0.0, list(x0), d.inputs(NUMPY, 0.0))
    out = d.outputs(NUMPY, ev)
    assert out["n1"] == x0[d.chain.n_clusters + d.chain.cluster_of[d.chain.inertia_index("engine")]]
    # without a coupling the drum is the engine and dphi is the slip angle: no twist role
    flat = build_drive(dataclasses.replace(sc, coupling=None), "lamellar")
    assert flat.names["clutch_in"] == "engine" and "twist" not in flat.roles
    assert "twist" in d.roles


@pytest.mark.parametrize("variant", VARIANTS)
def test_initial_conditions_are_stated(variant):
    sc = shipped("railcar_laden")
    d = build_drive(sc, variant)
    ic = d.initial_conditions()
    if variant == "lamellar":
        assert ic["engine_speed_rpm"] == pytest.approx(sc.engine.initial_speed / RPM)
        assert d.idealisation is None and not d.starts_from_rest
        assert ic["clutch_pressure_bar"] == pytest.approx(d.schedule.p_pa[0] / 1e5)
    else:
        assert ic["engine_speed_rpm"] == 0.0 and d.starts_from_rest
        assert "idealisation" in d.idealisation and "idealisation" in ic["description"]
    assert ic["vehicle_speed_m_s"] == 0.0


def _link(sc, k=None, zeta=None, rigid=False):
    v = sc.vehicle
    if rigid:
        return dataclasses.replace(sc, vehicle=dataclasses.replace(v, bogie_mass=0.0, traction_link_stiffness=0.0,
                                                                   traction_link_damping=0.0))
    m_eff = v.bogie_mass * (v.mass - v.bogie_mass) / v.mass
    return dataclasses.replace(sc, vehicle=dataclasses.replace(v, traction_link_stiffness=k,
                                                               traction_link_damping=2 * zeta * np.sqrt(k * m_eff)))


def test_carbody_on_its_traction_link_keeps_the_energy_balance_and_the_car_mass():
    sc = shipped("railcar_laden")
    d = build_drive(sc, "lamellar")
    ch, R = d.chain, sc.vehicle.wheel_radius
    assert d.names["carbody"] == "carbody" and d.names["traction_link"] == "traction_link"
    J = {j.name: j.J for j in ch.inertias}
    assert J["vehicle"] + J["carbody"] == pytest.approx(sc.vehicle.mass * R**2, rel=1e-15)
    link = next(s for s in ch.springs if s.name == "traction_link")
    assert link.k == pytest.approx(sc.vehicle.traction_link_stiffness * R**2)
    res = Simulator(d).run()
    eb = compute_metrics(res)["energy_balance_J"]
    assert abs(eb["residual_J"]) <= 1e-6 * eb["engine_work_J"]
    assert res.energy["D:traction_link"][-1] > 0  # the link's damping is a loss of the balance
    # the carbody lags the bogies: the passengers feel less than the drivetrain's ringing
    assert np.max(np.abs(res.y["jerk_passenger"])) < 0.5 * np.max(np.abs(res.y["jerk"]))


def test_a_rigid_traction_link_makes_the_passenger_jerk_the_drivetrain_jerk():
    """The limit: as the link stiffens (critically damped) the passenger jerk converges to the jerk of the car
    with its carbody rigid on the bogies, away from the events (where the rigid car's acceleration jumps and
    the carbody follows within a few link time constants 1/omega)."""
    sc = shipped("railcar_laden")
    r0 = Simulator(build_drive(_link(sc, rigid=True), "lamellar")).run(5.0)
    keep0 = np.r_[True, np.diff(r0.t) > 0]
    t, j0 = r0.t[keep0], r0.y["jerk"][keep0]
    np.testing.assert_array_equal(r0.y["jerk_passenger"], r0.y["jerk"])  # merged carbody: the same series
    v = sc.vehicle
    m_eff = v.bogie_mass * (v.mass - v.bogie_mass) / v.mass
    errs = []
    for k in (1e9, 1e10, 1e11):
        r = Simulator(build_drive(_link(sc, k, 1.0), "lamellar")).run(5.0)
        kk = np.r_[True, np.diff(r.t) > 0]
        jp = np.interp(t, r.t[kk], r.y["jerk_passenger"][kk])
        away = np.ones(len(t), bool)
        for e in r0.events:
            away &= ~((t >= e.t - 1e-9) & (t <= e.t + 20.0 / np.sqrt(k / m_eff)))
        errs.append(np.max(np.abs(jp - j0)[away]) / np.max(np.abs(j0)))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-2


@pytest.mark.parametrize("dead", [0.0, 0.02])
def test_the_launch_starts_in_equilibrium_on_the_clutch_load(dead):
    """Held at a start pressure below break-away, nothing moves: the governor's integral and the coupling's
    twist already carry the slipping clutch's torque (and the engine's drag), whatever the dead time."""
    from dmu_control.model.powertrain import clutch_load_at_rest, rest_state

    sc = shipped("railcar_laden")
    sc = dataclasses.replace(sc, hydraulics=dataclasses.replace(sc.hydraulics, dead_time=dead))
    p = sc.clutch.kiss_pressure + 0.05 * BAR
    d = build_drive(sc, "lamellar", schedule=PressureSchedule((0.0, 1.0), (p, p)))
    load = clutch_load_at_rest(sc, p, sc.engine.initial_speed)
    assert load > 1.0
    res = Simulator(d).run(0.3)
    w0 = sc.engine.initial_speed
    np.testing.assert_allclose(res.y["n1"], w0, rtol=1e-10)
    np.testing.assert_allclose(res.y["Mk"], res.y["Mk"][0], rtol=1e-10)
    assert np.max(np.abs(res.y["v"])) < 1e-20  # the carbody's link only sees round-off
    assert float(res.y["Mc"][0]) == pytest.approx(load, rel=1e-12)
    # the OCP's start state at another pressure is the same equilibrium at that pressure
    x = rest_state(d, p)
    np.testing.assert_allclose(x, d.chain.x0()[:len(x)], rtol=1e-12, atol=1e-15)
