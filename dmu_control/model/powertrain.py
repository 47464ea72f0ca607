"""Builds the paper's and the railcar's drives from a scenario.

Three clutch variants share one set of inertias (Fig. 2 / Fig. 3 of the paper)::

    flexible        engine =k,c= gearbox_in -[i_t]- wheelset -[1]- vehicle [=traction link= carbody]
    lamellar        engine [=k,c= drum] =|clutch|= gearbox_in -[i_t]- ...
    lamellar-paper  engine =k,c= gearbox_in, plus the signless torque
                    M_c = S p f n R_c from engine to gearbox_in (eq. 9/10)
    converter       engine [=k,c=] pump =<converter>= turbine -[1]- gearbox_in -[i_t]- ...,
                    with the bridge clutch =|clutch|= between pump and turbine

``vehicle`` is the car's translational mass seen at the wheel (``m R^2``);
the ideal "gear" ``wheel_rail`` (ratio 1) is rolling without slip, so the
clutch-output cluster has exactly the paper's reduced inertia
``J2 = I2 + I3/i_t^2 + m_t R^2/i_t^2`` (eq. 2).  With ``vehicle.bogie_mass``
the carbody is a mass of its own: ``vehicle`` is then the bogies (frames,
wheelsets, drive units) and ``carbody`` the rest of the car, joined by the
longitudinal traction link (stiffness and damping, both reflected to the
wheel as ``k R^2``, ``d R^2``).  The passengers ride on the carbody.

The ``converter`` drive (a diesel-hydraulic railcar's launch): the engine idles at
``engine.initial_speed`` in equilibrium on the converter's stall load (the car held by its brakes
until t = 0), the governor asks for ``engine.speed_setpoint`` from t = 0 on, the converter launches
the car, and the bridge clutch ([clutch], commanded by the [pressure] schedule through the same
hydraulics) locks pump and turbine together; its lock-up is the drive's ``lockup_clutch`` event.
Besides the outputs below it has ``n_pump``, ``n_turbine`` (rad/s), ``T_pump``, ``T_turbine``
(N m), ``nu`` (the regularised speed ratio) and ``P_converter`` (its heat, W); ``Mc``, ``slip``
and ``P_slip`` are the bridge clutch's, ``n_drum`` the pump's speed.

The two start-ups: the ``lamellar`` drive closes its clutch on an engine that
runs at its launch speed, in equilibrium (the governor's integral and the
torque lag start where they hold that speed); ``flexible`` and
``lamellar-paper`` are the paper's idealisation (eq. 11): engine and car
start together from rest, the engine a torque source that delivers its
full-load torque from 0 rpm -- a start-up no diesel railcar can make
(:attr:`Drive.idealisation` says so).

Output quantities (paper Fig. 4/5, SI inside; names say what they measure):

* ``Mk`` engine (combustion) torque, ``Mr`` running resistance *reflected to the
  clutch output shaft* (``F R / i_t``), ``Mpr`` passive resistances (engine
  drag map or ``b1 w1``, plus ``b2 w2``), ``Mt = Mr + Mpr`` the total load
  moment (the paper does not define it; this is our definition), ``Mc``
  clutch torque (coupling torque for the flexible clutch);
* ``n1`` the **engine** speed, ``n_drum`` the clutch input (drum) speed (the
  engine's when the drive has no drum), ``n2`` the **gearbox input** (clutch
  output) speed; ``slip = n_drum - n2`` for the lamellar clutch;
* ``dphi`` coupling twist (engine against drum or gearbox input; the
  accumulated slip angle when the drive has no coupling), ``v``, ``a`` the
  drivetrain (wheel, bogie) speed and acceleration, ``a_passenger`` the
  carbody's acceleration (``a`` when the carbody is rigid);
* ``p`` chamber and ``p_cmd`` commanded pressure, ``P_slip`` slip power,
  ``F_traction`` the force at the rails.

A simulation adds ``jerk`` and ``jerk_passenger``, the exact time derivatives
of ``a`` and ``a_passenger`` (:attr:`Drive.derivatives`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from dmu_control.config.scenario import Scenario, check_gear
from dmu_control.core.errors import ScenarioError
from dmu_control.core.units import BAR, RPM
from dmu_control.model.chain import NUMPY as _NUM
from dmu_control.model.chain import Backend, Chain, ChainBuilder, Env, Table1D
from dmu_control.model.engine import (
    SPEED_REQUEST,
    drag_fn,
    engine_torque_fn,
    equilibrium_integral,
    equilibrium_torque,
    pi_integrator_rate,
    torque_lag_rate,
)
from dmu_control.model.hydraulics import (
    actual_kiss_pressure,
    chamber_pressure,
    empty_state,
    fill_volume,
    pressure_lag_fn,
)
from dmu_control.model.resistance import grade_force, smooth_resistance_force
from dmu_control.model.schedule import PressureSchedule

Variant = Literal["flexible", "lamellar", "lamellar-paper", "converter"]
#: The friction-launch drives of the paper: every scenario with a [clutch] (and, for two of them, a
#: [coupling]) section builds them.
VARIANTS: tuple[str, ...] = ("flexible", "lamellar", "lamellar-paper")
#: The hydrodynamic launch: needs a [converter] section besides the bridge clutch's [clutch].
CONVERTER_VARIANTS: tuple[str, ...] = ("converter",)
#: Every drive :func:`build_drive` builds.
ALL_VARIANTS: tuple[str, ...] = (*VARIANTS, *CONVERTER_VARIANTS)
#: The variants that start engine and car together from rest (the paper's eq. 11).
FROM_REST: tuple[str, ...] = ("flexible", "lamellar-paper")

#: Output names of a drive (:meth:`Drive.outputs`); a simulation adds ``jerk`` and ``jerk_passenger``,
#: the derivatives of ``a`` and ``a_passenger``.
DRIVE_OUTPUTS: tuple[str, ...] = (
    "Mk", "Mr", "Mpr", "Mt", "Mc", "n1", "n2", "dphi", "slip", "v", "a", "p", "p_cmd", "P_slip", "F_traction",
    "n_drum", "a_passenger",
)
#: The converter drive's outputs besides :data:`DRIVE_OUTPUTS`.
CONVERTER_OUTPUTS: tuple[str, ...] = ("n_pump", "n_turbine", "T_pump", "T_turbine", "nu", "P_converter")


@dataclass
class Drive:
    """A chain built from a scenario, with its inputs and output definitions.

    Attributes
    ----------
    scenario : Scenario
    variant : str
        ``flexible``, ``lamellar``, ``lamellar-paper`` or ``converter``.
    gear : int
    chain : Chain
    schedule : PressureSchedule or None
        Commanded pressure (lamellar variants).
    names : dict
        Roles -> element/inertia names (``engine``, ``clutch_in``, ``clutch_out``, ``clutch`` (the
        friction element), ``pressure_state``, ``pressure_command`` (the input), ``carbody``,
        ``traction_link``, ``engine_drag``, ``torque_lag``, ``governor_integrator``, ...).
    """

    scenario: Scenario
    variant: str
    gear: int
    chain: Chain
    schedule: PressureSchedule | None
    names: dict[str, str | None] = field(default_factory=dict)

    @property
    def i_t(self) -> float:
        return self.scenario.i_t(self.gear)

    @property
    def J2(self) -> float:
        """Reduced inertia of the clutch output side, eq. 2, kg m^2 (carbody included, rigidly)."""
        sc = self.scenario
        return (sc.gearbox.input_inertia + sc.vehicle.wheelset_inertia / self.i_t**2
                + sc.vehicle.mass * sc.vehicle.wheel_radius**2 / self.i_t**2)

    @property
    def idealisation(self) -> str | None:
        """Why this start-up is the paper's idealisation and not one a railcar can make (None for the
        ``lamellar`` drive, which launches from a running engine)."""
        if self.variant in FROM_REST:
            m0 = self.scenario.engine.full_load_torque[0]
            return ("the paper's idealisation (eq. 11): engine and car start together from rest, the engine a "
                    f"torque source delivering {m0:.0f} N m from 0 rpm")
        if self.scenario.engine.initial_speed <= 0:
            return "the paper's idealisation (eq. 11): engine and car start together from rest"
        return None

    # -- the pressure command -------------------------------------------------------------------

    @property
    def fill_end(self) -> float:
        """Time at which the schedule takes over from the fill pulse at the valve, s (the dead time when
        the scenario has no fill phase)."""
        h = self.scenario.hydraulics
        return h.dead_time + (h.fill_time if self.names.get("pressure_state") else 0.0)

    def pressure_command(self, bk: Backend, t: Any) -> Any:
        """The command at the valve at time ``t``, Pa: the control unit's command delayed by the dead time;
        with a fill phase, nothing before the dead time, the fill pulse, then the schedule."""
        assert self.schedule is not None
        h = self.scenario.hydraulics
        p = self.schedule(bk, t, h.dead_time)
        if h.fill_time <= 0 or not self.names.get("pressure_state"):
            return p
        t0 = h.dead_time
        pulse = bk.if_else(t < t0 + h.fill_time, h.fill_pressure + 0.0 * t, p)
        return bk.if_else(t < t0, 0.0 * t, pulse) if t0 > 0 else pulse

    def inputs(self, bk: Backend, t: Any) -> dict[str, Any]:
        """Input values at time ``t`` for a simulation: the pressure command and, when the schedule
        carries one and the drive has a governed engine, the engine-speed request."""
        if self.schedule is None:
            return {}
        u = {"p_cmd": self.pressure_command(bk, t)}
        request = self.names.get("speed_request")
        if request and self.schedule.w_set is not None:
            u[request] = self.schedule.speed_request(bk, t)
        return u

    # -- what the simulator (a plant, dmu_control.sim.plant) and the metrics read ------------------

    @property
    def output_names(self) -> tuple[str, ...]:
        """Names of :meth:`outputs` (:data:`DRIVE_OUTPUTS`, and :data:`CONVERTER_OUTPUTS` for the converter)."""
        return (*DRIVE_OUTPUTS, *CONVERTER_OUTPUTS) if self.variant in CONVERTER_VARIANTS else DRIVE_OUTPUTS

    @property
    def derivatives(self) -> dict[str, str]:
        """Series a simulation derives exactly from an output: ``jerk`` = d ``a`` / dt,
        ``jerk_passenger`` = d ``a_passenger`` / dt and ``alpha_engine`` = d ``n1`` / dt (rad/s^2, for
        locating a stall between samples)."""
        return {"jerk": "a", "jerk_passenger": "a_passenger", "alpha_engine": "n1"}

    @property
    def roles(self) -> dict[str, str]:
        """Output (and element) names of the quantities the start-up metrics need.

        ``lockup_clutch`` only for the stick-slip (``lamellar``) clutch: the
        paper's printed clutch is a signless torque and never locks; ``twist``
        only for a drive with a coupling.
        """
        r = {"engine_speed": "n1", "clutch_output_speed": "n2", "vehicle_speed": "v", "acceleration": "a",
             "jerk": "jerk", "engine_torque": "Mk", "load_torque": "Mt", "clutch_torque": "Mc",
             "traction_force": "F_traction", "passenger_acceleration": "a_passenger",
             "passenger_jerk": "jerk_passenger", "slip_power": "P_slip", "engine_acceleration": "alpha_engine"}
        if self.variant in ("lamellar", *CONVERTER_VARIANTS):
            r["lockup_clutch"] = "clutch"
        if self.names.get("coupling_to"):  # without a coupling dphi is the slip angle, no twist
            r["twist"] = "dphi"
        return r

    @property
    def stall_speed(self) -> float:
        """Engine speed below which the engine stalls, rad/s, in every variant (the metrics judge a
        from-rest start once its engine has reached it, and any backwards turn)."""
        return self.scenario.engine.stall_speed

    @property
    def starts_from_rest(self) -> bool:
        """Whether the engine starts at rest together with the car (eq. 11)."""
        return self.variant in FROM_REST or self.scenario.engine.initial_speed <= 0

    def default_settings(self) -> Any:
        """The scenario's ``[simulation]`` (end time, output step, tolerance)."""
        return self.scenario.simulation

    def time_events(self) -> tuple[float, ...]:
        """Discontinuities of the inputs, s: the start and the end of the fill pulse (the schedules are
        piecewise linear, continuous)."""
        h = self.scenario.hydraulics
        if self.schedule is None or h.fill_time <= 0 or not self.names.get("pressure_state"):
            return ()
        return tuple(t for t in (h.dead_time, h.dead_time + h.fill_time) if t > 0)

    def kinks(self) -> tuple[float, ...]:
        """Times at which the inputs have a kink, s: the schedule's knots (delayed by the dead time for
        the pressure command, those the fill pulse hides left out)."""
        if self.schedule is None:
            return ()
        d = self.scenario.hydraulics.dead_time
        t_on = self.fill_end if self.time_events() else 0.0  # knots the fill pulse hides are no kinks
        out = {t + d for t in self.schedule.t_s if t + d > t_on}
        if self.schedule.w_set is not None and self.names.get("speed_request"):
            out |= {t for t in self.schedule.t_s if t > 0}
        return tuple(sorted(out))

    def initial_conditions(self) -> dict[str, Any]:
        """The state the start-up begins in, in the units of the reports (for every table and caption)."""
        ch = self.chain
        ev = ch.evaluate(_NUM, 0.0, list(ch.x0()), self.inputs(_NUM, 0.0))
        y = self.outputs(_NUM, ev)
        idea = self.idealisation
        return {
            "engine_speed_rpm": float(y["n1"]) / RPM,
            "drum_speed_rpm": float(y["n_drum"]) / RPM,
            "gearbox_input_speed_rpm": float(y["n2"]) / RPM,
            "vehicle_speed_m_s": float(y["v"]),
            "clutch_pressure_bar": None if self.variant == "flexible" else float(y["p"]) / BAR,
            "engine_torque_Nm": float(y["Mk"]),
            "engine_in_equilibrium": not self.starts_from_rest,
            "description": idea if idea is not None else (
                "engine running at its launch speed in equilibrium (governor and torque lag at the engine's "
                "drag), car at rest, clutch open"),
        }

    def outputs(self, bk: Backend, ev: dict[str, Any]) -> dict[str, Any]:
        """Named output quantities from a :meth:`Chain.evaluate` result (SI)."""
        sc, n = self.scenario, self.names
        env, tq, alpha = ev["env"], ev["torque"], ev["alpha"]
        R = sc.vehicle.wheel_radius
        # Resistance torque at the wheel: smooth part plus rolling (static) part.
        m_wheel = -tq.get("resistance", 0.0) + tq.get("rolling", 0.0)
        mr = m_wheel / self.i_t + env.u("Mr")
        mpr = tq["b1"] + tq["b2"] - tq.get("engine_drag", 0.0)
        w_in, w2 = env.omega(n["clutch_in"]), env.omega("gearbox_in")
        if self.variant == "flexible":
            mc = tq["coupling"]
            slip = env.omega("engine") - w2
            p = p_cmd = 0.0 * env.t
            p_slip = 0.0 * env.t
        else:
            mc = tq["clutch"]
            slip = w_in - w2
            p_cmd = env.u("p_cmd")
            p = (chamber_pressure(bk, env.aux(n["pressure_state"]), self._kiss(), self._fill())
                 if n.get("pressure_state") else p_cmd)
            p_slip = mc * slip
        twist_to = n["coupling_to"] or "gearbox_in"
        a = R * alpha["vehicle"]
        body = n.get("carbody")
        a_p = R * alpha[body] if body else a
        m_bogie = sc.vehicle.bogie_mass if body else sc.vehicle.mass
        out = {
            "Mk": tq["engine_torque"],
            "Mr": mr,
            "Mpr": mpr,
            "Mt": mr + mpr,
            "Mc": mc,
            "n1": env.omega("engine"),
            "n2": w2,
            "dphi": env.phi("engine") - env.phi(twist_to),
            "slip": slip,
            "v": R * env.omega("vehicle"),
            "a": a,
            "p": p,
            "p_cmd": p_cmd,
            "P_slip": p_slip,
            "F_traction": m_bogie * a + (sc.vehicle.mass - m_bogie) * a_p + m_wheel / R,
            "n_drum": w_in + 0.0 * env.t,
            "a_passenger": a_p,
        }
        cv = n.get("converter")
        if cv:
            w_p, w_t = env.omega("pump"), env.omega("turbine")
            t_p, t_t = tq[f"{cv}:pump"], tq[cv]
            law = self.chain.converters[0]
            out.update(n_pump=w_p + 0.0 * env.t, n_turbine=w_t + 0.0 * env.t, T_pump=t_p, T_turbine=t_t,
                       nu=law.speed_ratio(w_p, w_t), P_converter=law.heat(t_p, t_t, w_p, w_t))
        return out

    def _kiss(self) -> float:
        cl = self.scenario.clutch
        return actual_kiss_pressure(cl) if cl is not None else 0.0

    def _fill(self) -> float:
        cl = self.scenario.clutch
        return fill_volume(self.scenario.hydraulics, cl.kiss_pressure) if cl is not None else 0.0


def default_schedule(sc: Scenario) -> PressureSchedule:
    """The scenario's ``[pressure]`` table, or a ramp to p_max in 2 s after fill."""
    if sc.pressure is not None:
        return PressureSchedule(tuple(sc.pressure.t), tuple(sc.pressure.p))
    if sc.clutch is None:
        raise ScenarioError(sc.source, "clutch", "the lamellar drive needs a [clutch] section")
    cl = sc.clutch
    return PressureSchedule.ramp(0.0, cl.kiss_pressure, (cl.max_pressure - cl.kiss_pressure) / 2.0,
                                 cl.max_pressure)


def clutch_load_at_rest(sc: Scenario, pressure: float, omega: float) -> float:
    """Torque the slipping lamellar clutch takes from the engine at ``omega`` while the car stands, with the
    chamber at ``pressure`` (kinetic friction at slip = ``omega``), N m: the load of the engine's start
    equilibrium (the governor has settled on it while the control unit held that pressure)."""
    cl = sc.clutch
    if cl is None or omega <= 0:
        return 0.0
    normal = cl.piston_area * max(pressure - actual_kiss_pressure(cl), 0.0)
    return float(mu_table(sc)(_NUM, omega)) * normal * cl.surfaces * cl.mean_radius


def converter_stall_torque(sc: Scenario, omega: float) -> float:
    """Torque the converter's pump takes at ``omega`` with the turbine at rest, N m: ``lambda(0) rho D^5
    omega^2`` (0 without a converter)."""
    cv = sc.converter
    if cv is None:
        return 0.0
    return cv.capacity[0] * cv.oil_density * cv.diameter**5 * omega * omega


def start_load(sc: Scenario, variant: str, pressure: float, omega: float) -> float:
    """The load of the engine's start equilibrium, N m: :func:`clutch_load_at_rest` for the physical lamellar
    drive on a running engine with the piston filled (no fill phase), the converter's stall torque (plus
    the bridge clutch's drag at that pressure) for the converter drive, else 0."""
    if variant in CONVERTER_VARIANTS and omega > 0:
        return converter_stall_torque(sc, omega) + (clutch_load_at_rest(sc, pressure, omega)
                                                    if sc.hydraulics.fill_time <= 0 else 0.0)
    if variant != "lamellar" or omega <= 0 or sc.hydraulics.fill_time > 0:
        return 0.0
    return clutch_load_at_rest(sc, pressure, omega)


def _start_equilibrium(sc: Scenario, omega: float, w_set: float, load: float) -> tuple[float, float, float]:
    """``(governor integral, lagged engine torque, drum angle)`` of the engine in equilibrium at ``omega``
    on ``load``: the governor and the torque lag deliver it, the coupling's twist carries it."""
    e, cp = sc.engine, sc.coupling
    drum = -load / cp.stiffness if cp is not None and cp.stiffness > 0 else 0.0
    return equilibrium_integral(e, omega, w_set, load), equilibrium_torque(e, omega, load), drum


def rest_state(drive: Drive, pressure: float) -> np.ndarray:
    """The drive's initial state (without the energy quadratures) with the pressure state at ``pressure``
    and the engine in equilibrium on the clutch's load at that pressure (:func:`clutch_load_at_rest`)."""
    chain, sc = drive.chain, drive.scenario
    nd = 2 * chain.n_clusters + len(chain.aux)
    x = np.array(chain.x0()[:nd], float)
    aux = [a.name for a in chain.aux]
    i0 = 2 * chain.n_clusters
    lag = drive.names.get("pressure_state")
    if lag:
        x[i0 + aux.index(lag)] = pressure
    e = sc.engine
    w0 = 0.0 if drive.starts_from_rest else e.initial_speed
    load = start_load(sc, drive.variant, pressure, w0)
    if load == 0.0:
        return x
    w_set0 = drive.schedule.w_set[0] if drive.schedule is not None and drive.schedule.w_set is not None \
        else e.speed_setpoint
    integral, torque, drum = _start_equilibrium(sc, w0, w_set0, load)
    integ, tlag = drive.names.get("governor_integrator"), drive.names.get("torque_lag")
    if integ:
        x[i0 + aux.index(integ)] = integral
    if tlag:
        x[i0 + aux.index(tlag)] = torque
    if drive.names.get("hill_hold"):
        x[i0 + aux.index("hill_release")] = hill_release_at_rest(sc, torque, drive.i_t)
    if drive.names.get("coupling_to") in ("drum", "pump"):
        x[chain.cluster_of[chain.inertia_index(drive.names["coupling_to"])]] = drum
    return x


def mu_table(sc: Scenario) -> Table1D:
    """Kinetic friction coefficient vs slip speed (rad/s)."""
    cl = sc.clutch
    assert cl is not None
    if not cl.mu_slip_speed:
        return Table1D.constant(cl.friction_coefficient)
    return Table1D(tuple(cl.mu_slip_speed), tuple(cl.friction_coefficient * m for m in cl.mu_factor))


def _check_variant(sc: Scenario, variant: str) -> None:
    if variant not in ALL_VARIANTS:
        raise ScenarioError(sc.source, "clutch", f"unknown clutch variant {variant!r} (use "
                            f"{', '.join(ALL_VARIANTS)})")
    if variant in CONVERTER_VARIANTS and sc.converter is None:
        raise ScenarioError(sc.source, "converter", f"the {variant} drive needs a [converter] section")
    if variant in FROM_REST and sc.coupling is None:
        raise ScenarioError(sc.source, "coupling", f"the {variant} drive needs a [coupling] section")
    if variant != "flexible" and sc.clutch is None:
        raise ScenarioError(sc.source, "clutch", f"the {variant} drive needs a [clutch] section")


def _vehicle(b: ChainBuilder, sc: Scenario, i_t: float, names: dict[str, str | None]) -> None:
    """Gearbox output, wheelsets, bogies and (with a traction link) the carbody."""
    veh = sc.vehicle
    R = veh.wheel_radius
    body = veh.mass - veh.bogie_mass if veh.bogie_mass > 0 else 0.0
    m_vehicle = veh.bogie_mass if body > 0 else veh.mass
    if veh.wheelset_inertia > 0:
        b.inertia("wheelset", veh.wheelset_inertia)
        b.gear("gearbox", "gearbox_in", "wheelset", i_t)
        b.inertia("vehicle", m_vehicle * R**2)
        b.gear("wheel_rail", "wheelset", "vehicle", 1.0)
    else:
        b.inertia("vehicle", m_vehicle * R**2)
        b.gear("gearbox", "gearbox_in", "vehicle", i_t)
    if body > 0:
        # The link starts unloaded: on a grade the carbody's share of the gravity force, applied here
        # at the bogies, only shifts the linear link's equilibrium deflection, not the motion.
        b.inertia("carbody", body * R**2)
        b.spring_damper("traction_link", "vehicle", "carbody", veh.traction_link_stiffness * R**2,
                        veh.traction_link_damping * R**2)
        names["carbody"], names["traction_link"] = "carbody", "traction_link"


def _resistance(b: ChainBuilder, sc: Scenario) -> None:
    veh = sc.vehicle
    R = veh.wheel_radius
    b.torque("resistance", "vehicle", lambda bk, env: -R * smooth_resistance_force(veh, bk, R * env.omega("vehicle")),
             role="resistance")
    if veh.davis_a > 0:
        a_force = veh.davis_a
        b.brake("rolling", "vehicle", normal_force=lambda bk, env: a_force + 0.0 * env.t,
                mu=Table1D.constant(1.0), cgeo=R, peak=1.0, role="resistance")


#: Largest drive demand (wheel force over the hill-start brake's capacity) its release state follows.
_RELEASE_CAP = 2.0


def hill_release_at_rest(sc: Scenario, torque: float, i_t: float) -> float:
    """The hill-start brake's released share with the car at rest and the engine delivering ``torque`` (N m)
    for long enough: its release state's equilibrium (0 without a hill-start brake)."""
    if _hold_capacity(sc) <= 0.0:
        return 0.0
    return float(_release_demand(_NUM, torque, sc, i_t))


def _hold_capacity(sc: Scenario) -> float:
    """The hill-start brake's holding force at rest, N (0 on level track or downhill)."""
    return sc.vehicle.hill_hold_margin * grade_force(sc.vehicle)


def _release_demand(bk: Backend, torque: Any, sc: Scenario, i_t: float) -> Any:
    """The released share the engine torque ``torque`` (N m) asks for: its wheel force through the gear over
    the brake's capacity, at most :data:`_RELEASE_CAP`."""
    return bk.fmin(bk.fmax(torque, 0.0) * (i_t / sc.vehicle.wheel_radius) / _hold_capacity(sc), _RELEASE_CAP)


def _hill_hold(b: ChainBuilder, sc: Scenario, signal: Callable[[Backend, Env], Any], i_t: float,
               torque0: float, names: dict[str, str | None]) -> None:
    """The hill-start brake ``hill_hold`` and its release state ``hill_release`` (``vehicle.hill_hold``,
    uphill grades only).

    At rest the brake can hold ``hill_hold_margin`` x the grade force (the
    control unit knows the grade and, from the load weighing of the
    suspension, the mass).  It is released as the drive force builds up: the
    released share ``r`` follows the wheel force the engine's torque signal
    would give through the gear (``M_e i_t / R``, relative to that capacity,
    at most :data:`_RELEASE_CAP`, so that a drive force above the capacity
    vents the cylinder completely in finite time) with the brake cylinder's
    time constant, and never decreases
    (the brake is not applied again once it has let go, whatever the
    governor does later).  The brake's normal force is the capacity times
    ``max(1 - r, 0)``; ``r`` starts at its equilibrium on the engine's start torque
    ``torque0``.  While the clutch force is below the grade force the brake
    holds the car; the car moves off when the clutch force exceeds the grade
    force by what is left of the brake, so that its acceleration starts from
    zero (no roll-back, no step).
    """
    veh = sc.vehicle
    f_hold = _hold_capacity(sc)
    if not veh.hill_hold or f_hold <= 0.0:
        return
    R, tau = veh.wheel_radius, veh.hill_hold_release_time
    names["hill_hold"] = "hill_hold"

    def release_rate(bk: Backend, env: Env) -> Any:
        return bk.fmax(_release_demand(bk, signal(bk, env), sc, i_t) - env.aux("hill_release"), 0.0) / tau

    b.aux_state("hill_release", hill_release_at_rest(sc, torque0, i_t), release_rate)
    b.brake("hill_hold", "vehicle", normal_force=lambda bk, env: f_hold * bk.fmax(1.0 - env.aux("hill_release"), 0.0),
            mu=Table1D.constant(1.0), cgeo=R, peak=1.0, role="resistance")


def _lamellar_clutch(b: ChainBuilder, sc: Scenario, schedule: PressureSchedule, names: dict[str, str | None],
                     w0: float, drum0: float) -> str:
    """Coupling, drum, hydraulics and the friction clutch of the ``lamellar`` drive; returns the clutch's input."""
    cp = sc.coupling
    clutch_in = "engine"
    if cp is not None and cp.drum_inertia > 0:
        # the coupling already carries the clutch's load at the start pressure (the start equilibrium)
        b.inertia("drum", cp.drum_inertia, phi0=drum0, omega0=w0)
        b.spring_damper("coupling", "engine", "drum", cp.stiffness, cp.damping)
        clutch_in = "drum"
        names["coupling_to"] = "drum"
    _friction_clutch(b, sc, schedule, names, clutch_in, "gearbox_in")
    return clutch_in


def _friction_clutch(b: ChainBuilder, sc: Scenario, schedule: PressureSchedule, names: dict[str, str | None],
                     side_a: str, side_b: str) -> None:
    """The hydraulics (fill, lag) and the friction clutch ``clutch`` of [clutch] from ``side_a`` to ``side_b``
    (the lamellar launch clutch, or the converter's bridge clutch)."""
    cl, h = sc.clutch, sc.hydraulics
    assert cl is not None
    kiss = actual_kiss_pressure(cl)
    if h.time_constant > 0:
        fill = fill_volume(h, cl.kiss_pressure)
        s0 = empty_state(kiss, fill) if fill > 0 else float(schedule(_NUM, 0.0, h.dead_time))
        b.aux_state("p_clutch", s0, pressure_lag_fn(h, "p_clutch", "p_cmd", kiss, fill))
        names["pressure_state"] = "p_clutch"
        pressure = lambda bk, env: env.aux("p_clutch")  # noqa: E731 - above the kiss point the state is the pressure
    else:
        pressure = lambda bk, env: env.u("p_cmd")  # noqa: E731
    area = cl.piston_area
    names["clutch"] = "clutch"  # the friction element (lamellar-paper's "clutch" is a torque coupling)
    b.clutch("clutch", side_a, side_b,
             normal_force=lambda bk, env: area * bk.fmax(pressure(bk, env) - kiss, 0.0),
             mu=mu_table(sc), cgeo=cl.surfaces * cl.mean_radius, peak=cl.static_factor)


def _converter_launch(b: ChainBuilder, sc: Scenario, schedule: PressureSchedule, names: dict[str, str | None],
                      w0: float, pump0: float) -> str:
    """Coupling, pump, converter, turbine and bridge clutch of the ``converter`` drive; returns ``"pump"``.

    The engine drives the pump through the coupling (rigidly without one); the turbine is rigid with the
    gearbox input.  The pump starts at the engine's speed with the coupling's twist carrying the stall
    load (``pump0``, its angle), the turbine at rest.
    """
    cv, cp = sc.converter, sc.coupling
    assert cv is not None
    if cp is not None:
        b.inertia("pump", cv.pump_inertia, phi0=pump0, omega0=w0)
        b.spring_damper("coupling", "engine", "pump", cp.stiffness, cp.damping)
        names["coupling_to"] = "pump"
    else:
        b.inertia("pump", cv.pump_inertia, omega0=w0)
        b.gear("input_shaft", "engine", "pump", 1.0)
    b.inertia("turbine", cv.turbine_inertia)
    b.gear("turbine_shaft", "turbine", "gearbox_in", 1.0)
    nu = tuple(cv.speed_ratio)
    b.converter("converter", "pump", "turbine", capacity=Table1D(nu, tuple(cv.capacity)),
                torque_ratio=Table1D(nu, tuple(cv.torque_ratio)), rho_d5=cv.oil_density * cv.diameter**5,
                stator_freewheel=cv.stator_freewheel)
    names["converter"] = "converter"
    _friction_clutch(b, sc, schedule, names, "pump", "turbine")
    return "pump"


def _engine(b: ChainBuilder, sc: Scenario, variant: str, schedule: PressureSchedule | None,
            names: dict[str, str | None], engine_model: bool, load0: float = 0.0
            ) -> tuple[Callable[[Backend, Env], Any], float]:
    """Governor, torque lag, drag map and the engine's torque source (the paper's torque source from rest);
    returns the source's torque law (the engine's torque signal) and its start-equilibrium torque, N m."""
    e = sc.engine
    idealised = variant in FROM_REST
    w0 = 0.0 if idealised else e.initial_speed
    if e.drag_speed:
        b.torque("engine_drag", "engine", drag_fn(e, "engine"), role="loss")
        names["engine_drag"] = "engine_drag"
    if not engine_model:
        names["engine_model"] = "input"

        def signal(bk: Backend, env: Env) -> Any:
            return env.u("Mk")
        b.torque("engine_torque", "engine", signal, role="engine")
        return signal, 0.0
    names["engine_model"] = "governed"
    w_set0 = schedule.w_set[0] if schedule is not None and schedule.w_set is not None else e.speed_setpoint
    integral0, torque0, _ = _start_equilibrium(sc, w0, w_set0, load0)
    integ = None
    if e.governor == "pi":
        integ = "gov_int"
        names["governor_integrator"] = integ
        b.aux_state(integ, 0.0 if idealised else integral0,
                    lambda bk, env: pi_integrator_rate(e, bk, env.omega("engine"), env.aux(integ),
                                                       env.u(SPEED_REQUEST), idealised))
    lag = None
    if e.torque_lag > 0:
        lag = "engine_torque_lag"
        names["torque_lag"] = lag
        b.aux_state(lag, 0.0 if idealised else torque0,
                    torque_lag_rate(e, "engine", integ, lag, idealised=idealised))
    b.input(SPEED_REQUEST, e.speed_setpoint)
    names["speed_request"] = SPEED_REQUEST
    base = engine_torque_fn(e, "engine", integ, lag_state=lag, idealised=idealised)

    def torque(bk: Backend, env: Env) -> Any:
        return base(bk, env) + env.u("Mk")
    b.torque("engine_torque", "engine", torque, role="engine")
    return torque, torque0


def build_drive(
    sc: Scenario,
    variant: str = "lamellar",
    gear: int | None = None,
    schedule: PressureSchedule | None = None,
    *,
    engine_model: bool = True,
    resistance_model: bool = True,
) -> Drive:
    """Build the drive of a scenario.

    Parameters
    ----------
    sc : Scenario
    variant : {"flexible", "lamellar", "lamellar-paper", "converter"}
    gear : int, optional
        1-based gear; default the scenario's start-up gear.
    schedule : PressureSchedule, optional
        Commanded pressure; default :func:`default_schedule`.
    engine_model : bool
        Include the governed engine torque (``False``: the engine torque is
        only the input ``Mk``, as in eq. 7).
    resistance_model : bool
        Include running resistance and grade (``False``: only the input ``Mr``).

    Returns
    -------
    Drive

    Raises
    ------
    ScenarioError
        When the scenario lacks what the variant needs.
    """
    _check_variant(sc, variant)
    g = sc.gearbox.gear if gear is None else gear
    check_gear(sc, g)
    e, gb = sc.engine, sc.gearbox
    b = ChainBuilder()
    names: dict[str, str | None] = {"engine": "engine", "clutch_out": "gearbox_in", "coupling_to": None,
                                    "pressure_state": None, "clutch": None, "pressure_command": None,
                                    "carbody": None, "traction_link": None}
    b.input("Mk", 0.0)
    b.input("Mr", 0.0)
    # Drives with a spring between engine and gearbox cannot slip: they start
    # from rest as in eq. 11, whatever the engine's initial speed.
    w0 = e.initial_speed if variant in ("lamellar", *CONVERTER_VARIANTS) else 0.0
    b.inertia("engine", e.inertia, omega0=w0)
    b.inertia("gearbox_in", gb.input_inertia)
    _vehicle(b, sc, sc.i_t(g), names)
    b.damper("b1", "engine", e.damping)
    b.damper("b2", "gearbox_in", gb.damping)

    clutch_in = "engine"
    cp = sc.coupling
    load0 = 0.0
    if variant == "flexible":
        assert cp is not None
        b.spring_damper("coupling", "engine", "gearbox_in", cp.stiffness, cp.damping)
        names["coupling_to"] = "gearbox_in"
    else:
        cl = sc.clutch
        assert cl is not None
        schedule = schedule or default_schedule(sc)
        b.input("p_cmd", float(schedule.p_pa[0]))
        names["pressure_command"] = "p_cmd"
        if variant == "lamellar-paper":
            assert cp is not None
            b.spring_damper("coupling", "engine", "gearbox_in", cp.stiffness, cp.damping)
            names["coupling_to"] = "gearbox_in"
            s_fnr = cl.piston_area * cl.friction_coefficient * cl.surfaces * cl.mean_radius
            b.coupling("clutch", "engine", "gearbox_in", lambda bk, env: s_fnr * env.u("p_cmd"))
        elif variant in CONVERTER_VARIANTS:
            load0 = start_load(sc, variant, float(schedule.p_pa[0]), w0)
            clutch_in = _converter_launch(b, sc, schedule, names, w0, _start_equilibrium(sc, w0, 0.0, load0)[2])
        else:
            load0 = start_load(sc, variant, float(schedule.p_pa[0]), w0)
            clutch_in = _lamellar_clutch(b, sc, schedule, names, w0, _start_equilibrium(sc, w0, 0.0, load0)[2])
    names["clutch_in"] = clutch_in
    signal, torque0 = _engine(b, sc, variant, schedule if variant != "flexible" else None, names, engine_model,
                              load0)
    # Mr is defined on the clutch output shaft (paper: converted to shaft 3a).
    b.torque("Mr_input", "gearbox_in", lambda bk, env: -env.u("Mr"), role="resistance")
    if resistance_model:
        _resistance(b, sc)
        _hill_hold(b, sc, signal, sc.i_t(g), torque0 if w0 > 0 else 0.0, names)
    chain = b.build()
    return Drive(sc, variant, g, chain, schedule if variant != "flexible" else None, names)
