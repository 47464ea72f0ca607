"""Engagement limits of a friction launch, computed once from the scenario and the drive.

The optimal schedule (:mod:`dmu_control.design.ocp`), the ramp baselines
(:mod:`dmu_control.design.baselines`) and the exported documents read the
limits from here, so each has one definition:

* pressure rate: ``clutch.max_pressure_rate``, where 0 means *no valve
  limit* (:func:`pressure_rate_limit` gives ``inf``).  Where a finite rate is
  needed (the scale of the OCP's rate control, the fastest ramp of the grid,
  the rise to the hold pressure after lock-up) the valve is taken to make its
  full stroke in :data:`FULL_STROKE_TIME` (:func:`command_rate`);
* engine speed: ``engine.stall_speed + optimization.stall_margin``;
* slip energy: the lower of ``clutch.max_slip_energy`` and
  ``clutch.thermal_mass * clutch.max_temperature_rise`` (0 = not given);
* break-away pressure (the car starts to move), hold pressure (the static
  capacity after lock-up) and a lower bound on the engagement time;
* with a fill phase (``hydraulics.fill_time > 0``) the *approach* before the
  optimised part of the schedule (:class:`Approach`, :func:`approach`): the
  fill pulse strokes the empty piston to the kiss point, then the command
  rises from the kiss point until the car breaks away, simulated with the
  event-exact simulator; the OCP starts from the state it ends in.

Every pressure-dependent quantity is evaluated with the chain's own
equations (:meth:`dmu_control.model.chain.Chain.evaluate`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import brentq

from dmu_control.config.scenario import Clutch, Optimization, Scenario
from dmu_control.core.errors import InfeasibleDesign, ModelError, UndersizedClutch
from dmu_control.core.units import BAR
from dmu_control.model.chain import FORWARD, NUMPY
from dmu_control.model.powertrain import Drive, build_drive, rest_state
from dmu_control.model.schedule import PressureSchedule
from dmu_control.sim.simulate import Simulator

#: Full stroke of the valve (kiss point to ``p_max``) when the scenario gives no rate limit, s (assumption:
#: a fast proportional valve; it only scales the OCP's rate control and bounds the ramp grid).
FULL_STROKE_TIME = 0.05


def settings(sc: Scenario) -> Optimization:
    """The scenario's ``[optimization]`` section, or its defaults."""
    return sc.optimization if sc.optimization is not None else Optimization()


def launches_from_running_engine(sc: Scenario) -> bool:
    """Whether the scenario is a friction launch the schedule design applies to.

    The optimal schedule, its baselines and the closed loop design the slip
    phase of a clutch closing on a *running* engine; the paper's start-up
    (eq. 11) starts the engine and the car together from rest.
    """
    return sc.clutch is not None and sc.engine.initial_speed > 0


def _clutch(sc: Scenario) -> Clutch:
    if sc.clutch is None:
        raise ModelError(f"{sc.name}: the engagement limits need a [clutch] section")
    if not launches_from_running_engine(sc):
        raise ModelError(f"{sc.name}: engine.initial_speed = 0: the schedule design optimises a clutch closing on "
                         "a running engine, while this scenario starts engine and car together from rest (the "
                         "paper's eq. 11); its start-up runs on its own [pressure] schedule (simulate, compare)")
    return sc.clutch


def role(drive: Drive, name: str) -> str:
    """The element or input playing ``name`` in the drive (:attr:`Drive.names`), or a one-line error."""
    el = drive.names.get(name)
    if not el:
        raise ModelError(f"the {drive.variant} drive has no {name!r} (the engagement design needs the lamellar "
                         "drive with a friction clutch)")
    return el


def pressure_rate_limit(sc: Scenario) -> float:
    """The valve's ``|dp/dt|`` limit, Pa/s; ``inf`` when ``clutch.max_pressure_rate`` is 0 (no limit)."""
    r = _clutch(sc).max_pressure_rate
    return r if r > 0 else math.inf


def command_rate(sc: Scenario) -> float:
    """The fastest command rate, Pa/s (finite): the valve limit, or the full stroke in :data:`FULL_STROKE_TIME`."""
    cl = _clutch(sc)
    r = pressure_rate_limit(sc)
    return r if math.isfinite(r) else (cl.max_pressure - cl.kiss_pressure) / FULL_STROKE_TIME


def slip_energy_limit(sc: Scenario) -> float:
    """Allowed slip energy per start, J: the lower of ``max_slip_energy`` and
    ``thermal_mass * max_temperature_rise`` (inf when neither is given)."""
    cl = _clutch(sc)
    lims = []
    if cl.max_slip_energy > 0:
        lims.append(cl.max_slip_energy)
    if cl.thermal_mass > 0 and cl.max_temperature_rise > 0:
        lims.append(cl.thermal_mass * cl.max_temperature_rise)
    return min(lims) if lims else math.inf


def min_engine_speed(sc: Scenario) -> float:
    """Engine speed the schedule must keep (stall speed + margin), rad/s."""
    return sc.engine.stall_speed + settings(sc).stall_margin


def state_at_rest(drive: Drive, pressure: float | None = None) -> np.ndarray:
    """The chain's initial state without the energy quadratures; with ``pressure`` (Pa) the pressure state
    (if the drive has a hydraulic lag) at it and the engine in equilibrium on the clutch's load at it
    (:func:`dmu_control.model.powertrain.rest_state`)."""
    if pressure is None:
        chain = drive.chain
        return chain.x0()[:2 * chain.n_clusters + len(chain.aux)].copy()
    return rest_state(drive, pressure)


def evaluate_at_rest(drive: Drive, pressure: float) -> dict[str, Any]:
    """:meth:`Chain.evaluate` at t = 0 with the command (and the pressure state) at ``pressure``, every
    friction element sliding forward (the static capacities do not depend on the modes)."""
    ch = drive.chain
    return ch.evaluate(NUMPY, 0.0, list(state_at_rest(drive, pressure)),
                       {role(drive, "pressure_command"): pressure}, [FORWARD] * len(ch.clutches))


def breakaway_pressure(drive: Drive) -> float:
    """Command pressure at which the standing car starts to move, Pa.

    The root of the vehicle acceleration at rest in the sliding modes (the
    same equations as everywhere); the kiss-point pressure when the car moves
    off without any torque.

    Raises
    ------
    InfeasibleDesign
        When even ``p_max`` cannot overcome the break-away resistance.
    """
    sc = drive.scenario
    cl = _clutch(sc)

    def acc(p: float) -> float:
        return float(drive.outputs(NUMPY, evaluate_at_rest(drive, p))["a"])

    if acc(cl.kiss_pressure) >= 0.0:
        return cl.kiss_pressure
    if acc(cl.max_pressure) <= 0.0:
        raise InfeasibleDesign(f"{sc.name}: the clutch cannot move the car even at p_max = "
                               f"{cl.max_pressure / BAR:g} bar (break-away resistance too high); use a lower gear")
    return float(brentq(acc, cl.kiss_pressure, cl.max_pressure, xtol=1e-6, rtol=1e-12))


def _static_capacity(drive: Drive, p: float) -> float:
    """Static capacity of the drive's clutch at command pressure ``p``, N m (from the chain)."""
    return float(evaluate_at_rest(drive, p)["cap"][role(drive, "clutch")])


def hold_pressure(drive: Drive) -> float:
    """Command held after lock-up, Pa: static capacity ``(1 + lockup_margin)``
    times the peak full-load torque, at most ``p_max``.

    Raises
    ------
    UndersizedClutch
        When even ``p_max`` holds less than the peak full-load torque: the
        clutch would slip again whenever the engine pulls at full load after
        lock-up.  The message gives the maximum pressure and the friction
        coefficient that hold ``(1 + lockup_margin)`` times it, each checked on
        the changed design.
    """
    sc = drive.scenario
    cl = _clutch(sc)
    peak = max(sc.engine.full_load_torque)
    need = (1.0 + settings(sc).lockup_margin) * peak
    c1, c2 = _static_capacity(drive, cl.max_pressure), _static_capacity(drive, cl.kiss_pressure)
    if c1 < peak:
        raise UndersizedClutch(_undersized(drive, c1, c2, peak, need))
    if c1 <= need:
        return cl.max_pressure
    return _pressure_for(cl, need, c1, c2)


def _pressure_for(cl: Clutch, capacity: float, c1: float, c2: float) -> float:
    """Command pressure of a static ``capacity``, Pa, from the capacities ``c1`` at ``p_max`` and ``c2`` at the
    kiss point (the static capacity is linear in the pressure above the kiss point; beyond ``p_max`` too)."""
    return cl.kiss_pressure + (capacity - c2) / (c1 - c2) * (cl.max_pressure - cl.kiss_pressure)


def _undersized(drive: Drive, c1: float, c2: float, peak: float, need: float) -> str:
    """The one line of an undersized clutch: its capacity, the peak torque, and the ``clutch.max_pressure``
    and ``clutch.friction_coefficient`` that hold ``need`` (each verified on the changed design: the capacity
    is linear in the pressure above the kiss point and in the friction coefficient, to rounding)."""
    sc = drive.scenario
    cl = _clutch(sc)
    fixes = []
    p_need = _pressure_for(cl, need, c1, c2) if c1 > c2 else None
    f_need = cl.friction_coefficient * need / c1 if c1 > 0 else None
    for key, value, text in (("max_pressure", p_need, f"clutch.max_pressure >= {(p_need or 0.0) / BAR:.1f} bar"),
                             ("friction_coefficient", f_need, f"clutch.friction_coefficient >= {f_need or 0.0:.3f}")):
        if value is None:
            continue
        sc2 = dataclasses.replace(sc, clutch=dataclasses.replace(cl, **{key: value * (1 + 1e-9)}))
        d2 = build_drive(sc2, drive.variant, drive.gear)
        if _static_capacity(d2, sc2.clutch.max_pressure) >= need:
            fixes.append(text)
    remedy = " or ".join(fixes) if fixes else "a larger clutch (more plates or a larger radius)"
    return (f"{sc.name}: the clutch's static capacity at p_max = {cl.max_pressure / BAR:g} bar is {c1:.0f} N m, "
            f"below the engine's peak full-load torque of {peak:.0f} N m: it would slip again after lock-up "
            f"whenever the engine pulls at full load; holding (1 + optimization.lockup_margin) x {peak:.0f} = "
            f"{need:.0f} N m needs {remedy}")


def clutch_gain(drive: Drive, p0: float) -> float:
    """d(kinetic clutch torque)/dp at rest above ``p0``, N m/Pa (from the chain)."""
    clutch = role(drive, "clutch")
    m = [float(evaluate_at_rest(drive, p)["torque"][clutch]) for p in (p0, p0 + 1e5)]
    return (m[1] - m[0]) / 1e5


def lockup_time_bound(drive: Drive, p0: float) -> float:
    """A lower bound on the engagement time, s (a necessary condition, no optimisation).

    At lock-up the output side turns at engine speed, at least the stall
    margin ``w_min``.  The clutch can pass at most the peak full-load torque
    plus what the engine-side inertia gives up slowing from its initial speed
    to ``w_min``, less the break-away resistance:
    ``J2 w_min <= (M_max - M_ba) T + J_in (w0 - w_min)``.
    """
    sc = drive.scenario
    ch = drive.chain
    w_min = min_engine_speed(sc)
    # the engine side: the engine's and the clutch drum's clusters; the output side the whole car reduced
    # to the clutch output (eq. 2, a carbody on its traction link included)
    in_c = {ch.cluster_of[ch.inertia_index(role(drive, n))] for n in ("engine", "clutch_in")}
    J_in = float(sum(ch.cluster_mass[c] for c in in_c))
    J2 = float(drive.J2)
    m_ba = float(evaluate_at_rest(drive, p0)["torque"][role(drive, "clutch")])
    m_max = max(sc.engine.full_load_torque) - m_ba
    if m_max <= 0:
        return math.inf
    return max(0.0, (J2 * w_min - J_in * max(sc.engine.initial_speed - w_min, 0.0)) / m_max)


@dataclass(frozen=True)
class Approach:
    """What precedes the OCP's start (the break-away) when the piston starts empty (a fill phase).

    The control unit's fill pulse strokes the piston to the kiss point (the
    drive's own pulse, :attr:`~dmu_control.model.powertrain.Drive.fill_end`);
    then the command rises from the kiss point at :attr:`rate` until the
    clutch torque breaks the car away.  The car stands meanwhile while the
    clutch already slips and loads the engine, so its state at break-away is
    simulated (event-exact), not assumed.

    Attributes
    ----------
    time : float
        Break-away on the simulation's (the command's) clock, s: the OCP's t = 0.
    knots : tuple of (float, float)
        ``(t_s, p_Pa)`` of the command before the OCP's first knot (command clock).
    state : tuple of float
        The chain's state at break-away (without the energy quadratures).
    command : float
        The command the valve holds at break-away, Pa: the OCP's first value.
    rate : float
        The approach's command rate, Pa/s.
    slip_energy : float
        Slip energy dissipated before the break-away, J.
    min_engine_speed : float
        Lowest engine speed before the break-away, rad/s.
    """

    time: float
    knots: tuple[tuple[float, float], ...]
    state: tuple[float, ...]
    command: float
    rate: float
    slip_energy: float
    min_engine_speed: float


def approach_rate(drive: Drive, p0: float) -> float:
    """The approach's command rate, Pa/s: the rate at which the car's jerk at break-away is at the comfort
    limit (``jerk = k dp/dt R / (i J2)`` with the clutch gain ``k``), at most :func:`command_rate`."""
    sc = drive.scenario
    k = clutch_gain(drive, p0)
    rate = sc.comfort.jerk_limit * drive.J2 * drive.i_t / (k * sc.vehicle.wheel_radius) if k > 0 else math.inf
    return min(rate, command_rate(sc))


def approach(drive: Drive, p0: float) -> Approach | None:
    """The fill pulse and the rise to break-away (:class:`Approach`), simulated; ``None`` without a fill
    phase (the piston starts filled at the break-away pressure).

    Raises
    ------
    InfeasibleDesign
        When the car does not break away below ``p_max`` or the engine stalls before it.
    """
    sc = drive.scenario
    h, cl = sc.hydraulics, _clutch(sc)
    if h.fill_time <= 0 or not drive.names.get("pressure_state"):
        return None
    pk, pm, rate = cl.kiss_pressure, cl.max_pressure, approach_rate(drive, p0)
    t_top = h.fill_time + (pm - pk) / rate
    sched = PressureSchedule((0.0, h.fill_time, t_top), (pk, pk, pm))
    d = build_drive(sc, drive.variant, drive.gear, schedule=sched)
    t_end = h.dead_time + t_top + 5.0 * h.time_constant + 0.1
    res = Simulator(d, adaptive=False).run(t_end)
    # break-away: every static running resistance (a brake to ground, role "resistance": the rolling
    # resistance, a hill-start brake) slides; a car without one rolls as soon as the clutch carries torque,
    # at the end of the fill pulse
    held = {c.name for c in d.chain.clutches if c.b is None and c.role == "resistance"}
    first = {n: min((e.t for e in res.events if e.element == n and e.mode == "forward"), default=math.inf)
             for n in held}
    moves = ([max(first.values())] if held and max(first.values()) < math.inf
             else [] if held else [h.dead_time + h.fill_time])
    if not moves:
        raise InfeasibleDesign(f"{sc.name}, gear {drive.gear}: the car does not break away after the fill "
                               f"pulse with the command rising to p_max = {pm / BAR:g} bar")
    tb = moves[0]
    k = int(np.nonzero(res.t <= tb + 1e-12)[0][-1])  # the sample after the event (events appear twice)
    n = 2 * d.chain.n_clusters + len(d.chain.aux)
    w_e = res.y["n1"][: k + 1]
    tc = tb - h.dead_time  # the command clock
    return Approach(time=float(tb), knots=((0.0, pk), (h.fill_time, pk)) if tc > h.fill_time else ((0.0, pk),),
                    state=tuple(float(v) for v in res.x[:n, k]), command=float(pk + rate * max(tc - h.fill_time, 0.0)),
                    rate=float(rate), slip_energy=float(res.energy[f"D:{role(d, 'clutch')}"][k]),
                    min_engine_speed=float(np.min(w_e)))


@dataclass(frozen=True)
class EngagementLimits:
    """The limits of one launch (scenario, gear), SI units.

    Attributes
    ----------
    t_max : float
        Longest engagement (slip) time, s.
    settle_time : float
        Window after lock-up in the cost and the replay, s.
    kiss_pressure, max_pressure : float
        Command range, Pa.
    pressure_rate : float
        Valve rate limit, Pa/s (``inf``: none).
    command_rate : float
        The fastest command rate, Pa/s (finite, :func:`command_rate`).
    breakaway_pressure, hold_pressure : float
        Start and post-lock-up command, Pa.
    min_engine_speed : float
        Stall speed + margin, rad/s.
    slip_energy : float
        Slip-energy limit, J (``inf``: none).
    lockup_time_bound : float
        Lower bound on the slip time, s (:func:`lockup_time_bound`).
    torque_reserve : float
        Share of the combustion limit the governor keeps in reserve while the clutch slips.
    capacity_reserve : float
        Share of the static capacity kept in reserve over the stuck torque in the settle window.
    energy_reserve : float
        Share of ``slip_energy`` the OCP keeps in reserve (its bound is ``(1 - energy_reserve)
        slip_energy``; the replay is judged against ``slip_energy`` itself); 0 for an explicit
        ``energy_limit``.
    dead_time : float
        The hydraulics' dead time, s: the command reaches the valve this late, so the OCP's clock (the
        valve's) runs ``dead_time`` behind the command's, and an engagement time from the command is the
        OCP's slip time plus it (:attr:`slip_time_max`).
    approach : Approach or None
        The fill pulse and the rise to break-away before the OCP's start (a fill phase), else None.
    rising_lockup : bool
        Require the pressure to be rising at lock-up (the valve's command at or above the pressure), so
        that the slip crosses zero there instead of touching it (the bridge clutch,
        :mod:`dmu_control.design.converter_ocp`).
    """

    t_max: float
    settle_time: float
    kiss_pressure: float
    max_pressure: float
    pressure_rate: float
    command_rate: float
    breakaway_pressure: float
    hold_pressure: float
    min_engine_speed: float
    slip_energy: float
    lockup_time_bound: float
    torque_reserve: float = 0.0
    capacity_reserve: float = 0.0
    energy_reserve: float = 0.0
    speed_request: tuple[float, float, float] | None = None
    launch_speed_request: float = 0.0
    references: CostReferences | None = None
    dead_time: float = 0.0
    approach: Approach | None = None
    rising_lockup: bool = False

    @property
    def start_time(self) -> float:
        """The OCP's t = 0 on the simulation's (the command's) clock, s: the dead time (the piston starts
        filled at the break-away pressure), or the break-away at the end of the :attr:`approach`."""
        return self.approach.time if self.approach is not None else self.dead_time

    @property
    def schedule_shift(self) -> float:
        """The command-clock time of the OCP's first knot, s (0 without an approach): the command reaches
        the valve ``dead_time`` late, so the OCP's knots are the schedule's at ``start_time - dead_time``."""
        return self.start_time - self.dead_time

    @property
    def slip_time_max(self) -> float:
        """The longest slip time the OCP may use, s: ``t_max`` less :attr:`start_time` (never below 1 ms)."""
        return max(self.t_max - self.start_time, 1e-3)

    def with_approach(self, s: PressureSchedule) -> PressureSchedule:
        """A schedule on the OCP's clock as the control unit sends it: shifted by :attr:`schedule_shift`,
        after the approach's knots (unchanged without an approach); an engine-speed request is at its
        launch value before the OCP's start."""
        if self.approach is None:
            return s
        sh = self.schedule_shift
        head = [k for k in self.approach.knots if k[0] < sh - 1e-9]
        t = tuple(k[0] for k in head) + tuple(float(v) + sh for v in s.t_s)
        p = tuple(k[1] for k in head) + tuple(s.p_pa)
        w = None if s.w_set is None else (self.launch_speed_request,) * len(head) + tuple(s.w_set)
        return PressureSchedule(t, p, w)

    def continued(self, t: Sequence[float], p: Sequence[float],
                  w_set: Sequence[float] | None = None) -> PressureSchedule:
        """Command samples (slip phase and settle window) plus the continuation after them: the pressure
        rises to the hold pressure at :attr:`command_rate` (never above ``p_max``); an engine-speed request
        returns to the scenario's launch request at its rate limit."""
        ts = [float(v) for v in t]
        ps = [min(float(v), self.max_pressure) for v in p]
        ws = None if w_set is None else [float(v) for v in w_set]
        ph = min(max(self.hold_pressure, ps[-1]), self.max_pressure)
        t_p = (ph - ps[-1]) / self.command_rate if ph > ps[-1] * (1 + 1e-9) + 1.0 else 0.0
        if ws is None:
            if t_p > 0:
                ts.append(ts[-1] + t_p)
                ps.append(ph)
            return PressureSchedule(tuple(ts), tuple(ps))
        assert self.speed_request is not None
        t0, p0, w0 = ts[-1], ps[-1], ws[-1]
        t_w = abs(self.launch_speed_request - w0) / self.speed_request[2]
        for tk in sorted({t0 + t_p, t0 + t_w} - {t0}):
            ts.append(tk)
            ps.append(ph if tk >= t0 + t_p else p0 + (ph - p0) * (tk - t0) / t_p)
            ws.append(self.launch_speed_request if tk >= t0 + t_w else w0 + (self.launch_speed_request - w0)
                      * (tk - t0) / t_w)
        return PressureSchedule(tuple(ts), tuple(ps), tuple(ws))


@dataclass(frozen=True)
class CostReferences:
    """The scales that make the cost weights dimensionless (docs/ocp.md, "Normalised cost").

    A reference launch: the output side accelerated at the comfort limit
    ``a_lim`` from rest to the engine's launch speed ``w_e`` (reflected to the
    clutch output), with the jerk at its limit ``j_lim`` while the acceleration
    ramps up and down.

    Attributes
    ----------
    jerk_integral : float
        ``2 a_lim j_lim``, m^2/s^5: the integral of jerk^2 of that launch.
    slip_energy : float
        ``J2 w_e^2 / 2``, J: the slip energy of a launch at constant engine speed
        (half the output side's kinetic energy at lock-up is lost in the clutch).
    time : float
        ``v_lock / a_lim``, s: the time of the reference launch (``v_lock`` the car
        speed at lock-up).
    """

    jerk_integral: float
    slip_energy: float
    time: float

    def as_dict(self) -> dict[str, float]:
        return {"jerk_integral_m2_s5": self.jerk_integral, "slip_energy_J": self.slip_energy,
                "time_s": self.time}


def cost_references(drive: Drive) -> CostReferences:
    """:class:`CostReferences` of a drive (launch speed: the engine's speed request)."""
    sc = drive.scenario
    a_lim, j_lim = (sc.comfort.accel_limit, sc.comfort.jerk_limit) if sc.comfort is not None else (1.0, 1.0)
    w_e = sc.engine.speed_setpoint
    v_lock = sc.vehicle.wheel_radius * w_e / drive.i_t
    return CostReferences(2.0 * a_lim * j_lim, 0.5 * drive.J2 * w_e**2, v_lock / a_lim)


def engagement_limits(drive: Drive, *, t_max: float | None = None,
                      energy_limit: float | None = None) -> EngagementLimits:
    """The :class:`EngagementLimits` of a lamellar drive.

    Parameters
    ----------
    drive : Drive
        A ``lamellar`` drive (:func:`dmu_control.model.powertrain.build_drive`).
    t_max : float, optional
        Longest engagement time, s (default ``optimization.t_max``).
    energy_limit : float, optional
        Slip-energy limit, J, instead of :func:`slip_energy_limit` (e.g. a baseline's energy).

    Raises
    ------
    InfeasibleDesign
        When the clutch cannot move the car (:func:`breakaway_pressure`).
    """
    sc = drive.scenario
    o = settings(sc)
    cl = _clutch(sc)
    p0 = breakaway_pressure(drive)
    e = sc.engine
    governed = e.governor != "none" and bool(drive.names.get("speed_request"))
    request = (e.idle_speed, e.rated_speed, o.speed_request_rate) if (o.coordinate_engine and governed) else None
    lead = approach(drive, p0)
    return EngagementLimits(
        approach=lead, torque_reserve=o.torque_reserve if governed else 0.0, capacity_reserve=o.capacity_reserve,
        # the reserve is for the clutch's thermal limit; an explicit bound (a baseline's energy, a Pareto
        # front's epsilon constraint) is the trade-off's own parameter and exact
        energy_reserve=o.energy_reserve if energy_limit is None else 0.0,
        speed_request=request,
        launch_speed_request=e.speed_setpoint, references=cost_references(drive),
        t_max=float(t_max or o.t_max), settle_time=float(o.settle_time), kiss_pressure=cl.kiss_pressure,
        max_pressure=cl.max_pressure, pressure_rate=pressure_rate_limit(sc), command_rate=command_rate(sc),
        breakaway_pressure=p0, hold_pressure=hold_pressure(drive), min_engine_speed=min_engine_speed(sc),
        slip_energy=slip_energy_limit(sc) if energy_limit is None else float(energy_limit),
        lockup_time_bound=lockup_time_bound(drive, p0), dead_time=float(sc.hydraulics.dead_time))
