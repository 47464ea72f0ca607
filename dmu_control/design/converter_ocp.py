"""The bridge (lock-up) clutch of a torque-converter drive as the OCP's device (``device="converter"``).

The launch OCP (:mod:`dmu_control.design.problem`) optimises the slip phase of
the drive's friction element of role ``"clutch"`` up to its no-lurch lock-up
and the settle window after it.  In the ``converter`` drive
(:func:`dmu_control.model.powertrain.build_drive`) that element is the bridge
clutch between pump and turbine, so the same problem applies once its start
is right: the car does not stand at break-away, it is already moving on the
converter.  This module supplies that start and nothing else:

* the **bridge start** ``t_b`` (command clock): given, or where the scenario's
  ``[pressure]`` schedule leaves its initial value (:func:`bridge_start`);
* the **approach** (:func:`bridge_approach`, an
  :class:`~dmu_control.design.limits.Approach`): the converter launch with the
  bridge open, simulated event-exactly up to ``t_b`` (the OCP's t = 0 is
  ``t_b`` plus the dead time, on the valve's clock).  The command is raised to
  the kiss point :data:`PREFILL_TIME_CONSTANTS` hydraulic time constants
  before ``t_b`` (below the kiss point the plates carry no torque, so the
  motion is the open bridge's), so that the OCP starts with the chamber at the
  kiss point and no kink of the torque law in its first intervals;
* the **limits** (:func:`converter_limits`): those of the lamellar device
  without break-away (the start pressure is the kiss point) and with the cost
  references of a *reference bridge engagement* (:func:`bridge_references`);
* a **guess** (:func:`converter_guess`): a simulated pressure ramp from the
  kiss point with the engine-speed request lowered towards the turbine speed.

Everything dynamic is the chain's (``drive.chain.evaluate``); the converter's
torques enter the phase model like any other element.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from dmu_control.config.scenario import Scenario
from dmu_control.core.errors import InfeasibleDesign, InputError, ModelError
from dmu_control.core.limits import MAX_ENGAGEMENT_TIME_S
from dmu_control.design.baselines import GUESS_SIMULATION
from dmu_control.design.limits import (
    Approach,
    CostReferences,
    EngagementLimits,
    command_rate,
    engagement_limits,
    hold_pressure,
    min_engine_speed,
    pressure_rate_limit,
    role,
    settings,
    slip_energy_limit,
)
from dmu_control.design.problem import Objective
from dmu_control.design.results import ReplayMismatch
from dmu_control.model.powertrain import Drive, build_drive
from dmu_control.model.schedule import PressureSchedule
from dmu_control.sim.simulate import SimulationResult, Simulator

#: The devices the OCP designs: the lamellar launch clutch, or the converter drive's bridge clutch.
DEVICES: tuple[str, ...] = ("lamellar", "converter")

#: Hydraulic time constants the bridge command waits at the kiss point before the OCP starts: the chamber
#: is then within ``exp(-15) = 3e-7`` of the kiss point (0.03 Pa at 1 bar).
PREFILL_TIME_CONSTANTS = 15.0


def check_device(sc: Scenario, device: str) -> None:
    """One-line input error unless ``device`` is known and the scenario has what it needs."""
    if device not in DEVICES:
        raise InputError(sc.source, "device", f"unknown device {device!r} (use {', '.join(DEVICES)})")
    if device == "lamellar" and sc.converter is not None:
        raise InputError(sc.source, "converter", "this scenario launches through its torque converter: its "
                         "[clutch] is the bridge clutch (--device converter); a friction launch is designed on a "
                         "scenario without a [converter]" + (f" (comparison.mechanical: {sc.comparison.mechanical})"
                                                              if sc.comparison and sc.comparison.mechanical else ""))
    if device == "converter" and sc.converter is None:
        raise InputError(sc.source, "converter", "--device converter needs a [converter] section (the "
                         "scenario has no torque converter)")
    if device == "converter" and sc.hydraulics.fill_time > 0:
        raise InputError(sc.source, "hydraulics.fill_time", "the bridge-clutch OCP starts from a filled "
                         "piston (fill_time = 0); a fill pulse at the launch start is not a bridge fill")


def bridge_start(sc: Scenario, value: float | None = None) -> float:
    """The bridge engagement's start on the command clock, s: ``value``, or where the scenario's
    ``[pressure]`` schedule (the bridge command) leaves its initial value (its open-bridge part ends)."""
    if value is not None:
        t_b = float(value)
    else:
        if sc.pressure is None:
            raise InputError(sc.source, "pressure", "the bridge start is where the [pressure] schedule leaves "
                             "its initial value: give the schedule or --bridge-start")
        t, p = list(sc.pressure.t), list(sc.pressure.p)
        k = next((i for i in range(1, len(p)) if p[i] != p[0]), None)
        if k is None:
            raise InputError(sc.source, "pressure", "the [pressure] schedule never leaves its initial value: "
                             "no bridge engagement to start from (give --bridge-start)")
        t_b = float(t[k - 1])
    if not t_b > 0:
        raise InputError(sc.source, "bridge_start", f"{t_b:g} s: the bridge engagement starts after the "
                         "converter launch has begun (> 0 s)")
    return t_b


def prefill_time(sc: Scenario) -> float:
    """How long before the bridge start the command sits at the kiss point, s (:data:`PREFILL_TIME_CONSTANTS`
    time constants, and the rise to it at the valve's rate)."""
    h, cl = sc.hydraulics, sc.clutch
    assert cl is not None
    return PREFILL_TIME_CONSTANTS * h.time_constant + cl.kiss_pressure / command_rate(sc)


def bridge_approach(drive: Drive, t_b: float) -> Approach:
    """The converter launch with the bridge open up to the bridge start ``t_b`` (command clock), simulated.

    The command is 0 until :func:`prefill_time` before ``t_b``, then rises at the valve's rate to the kiss
    point and stays there; the OCP starts where the valve receives the command of ``t_b`` (``t_b`` plus the
    dead time on the simulation's clock) with the chamber at the kiss point.

    Raises
    ------
    InputError
        When the bridge start leaves no room for the prefill.
    ModelError
        When the converter launch stalls the engine or the car is not moving at the bridge start.
    """
    sc = drive.scenario
    cl, h = sc.clutch, sc.hydraulics
    assert cl is not None
    pk = cl.kiss_pressure
    t_a = t_b - prefill_time(sc)
    if t_a <= 0:
        raise InputError(sc.source, "bridge_start", f"{t_b:g} s leaves no room for the bridge's prefill "
                         f"({prefill_time(sc):.3f} s at the kiss point before it)")
    knots = ((0.0, 0.0), (t_a, 0.0), (t_a + pk / command_rate(sc), pk))
    sched = PressureSchedule(tuple(k[0] for k in knots), tuple(k[1] for k in knots))
    d = build_drive(sc, drive.variant, drive.gear, schedule=sched)
    t0 = t_b + h.dead_time
    res = Simulator(d, adaptive=False).run(t0)
    if abs(float(res.t[-1]) - t0) > 1e-9:  # pragma: no cover - the simulator ends on t_end
        raise ModelError(f"the approach simulation ended at {res.t[-1]:.6f} s instead of {t0:.6f} s")
    if float(res.y["v"][-1]) <= 0.0:
        raise ModelError(f"{sc.name}: the car is not moving at the bridge start {t_b:g} s")
    w_min = min_engine_speed(sc)
    if float(np.min(res.y["n1"])) < w_min:
        raise ModelError(f"{sc.name}: the engine falls below stall + margin during the converter launch")
    n = 2 * d.chain.n_clusters + len(d.chain.aux)
    return Approach(time=float(t0), knots=knots, state=tuple(float(v) for v in res.x[:n, -1]), command=float(pk),
                    rate=float(command_rate(sc)), slip_energy=float(res.energy[f"D:{role(d, 'clutch')}"][-1]),
                    min_engine_speed=float(np.min(res.y["n1"])))


def start_speeds(drive: Drive, ap: Approach) -> tuple[float, float]:
    """``(pump, turbine)`` speed at the OCP's start, rad/s."""
    ch = drive.chain
    w = ap.state[ch.n_clusters:2 * ch.n_clusters]
    return (float(w[ch.cluster_of[ch.inertia_index(role(drive, "clutch_in"))]]),
            float(w[ch.cluster_of[ch.inertia_index(role(drive, "clutch_out"))]]))


def bridge_references(drive: Drive, ap: Approach) -> CostReferences:
    """The cost references of a *reference bridge engagement*: the output side (``J2``) accelerated at the
    comfort limit from the turbine to the pump speed of the start, the pump held at its speed.

    The lamellar references (a launch from rest to the engine's speed) would make the bridge's slip energy
    and time look negligible (the whole converter launch is their scale); these measure the engagement the
    bridge makes: slip energy ``J2 s0^2 / 2`` and time ``R s0 / (i_t a_lim)`` for the start slip ``s0``.
    """
    sc = drive.scenario
    a_lim, j_lim = (sc.comfort.accel_limit, sc.comfort.jerk_limit) if sc.comfort is not None else (1.0, 1.0)
    w_p, w_t = start_speeds(drive, ap)
    s0 = max(w_p - w_t, 1e-3)
    return CostReferences(2.0 * a_lim * j_lim, 0.5 * drive.J2 * s0**2,
                          sc.vehicle.wheel_radius * s0 / (drive.i_t * a_lim))


def converter_limits(drive: Drive, *, t_b: float, t_max: float | None = None,
                     energy_limit: float | None = None) -> EngagementLimits:
    """The :class:`EngagementLimits` of the bridge engagement from ``t_b`` (command clock).

    ``t_max`` (default ``optimization.t_max``) bounds the engagement *from the bridge start*: the
    limits' ``t_max`` (on the command clock, as for the lamellar device) is ``t_b + t_max``.  No
    break-away: the start command is the kiss point (``breakaway_pressure`` records it), and the
    lower bound on the engagement time is 0.
    """
    sc = drive.scenario
    o, e, cl = settings(sc), sc.engine, sc.clutch
    assert cl is not None
    ap = bridge_approach(drive, t_b)
    governed = e.governor != "none" and bool(drive.names.get("speed_request"))
    request = (e.idle_speed, e.rated_speed, o.speed_request_rate) if (o.coordinate_engine and governed) else None
    return EngagementLimits(
        approach=ap, torque_reserve=o.torque_reserve if governed else 0.0, capacity_reserve=o.capacity_reserve,
        energy_reserve=o.energy_reserve, speed_request=request, launch_speed_request=e.speed_setpoint,
        references=bridge_references(drive, ap), t_max=t_b + float(t_max or o.t_max),
        settle_time=float(o.settle_time), kiss_pressure=cl.kiss_pressure, max_pressure=cl.max_pressure,
        pressure_rate=pressure_rate_limit(sc), command_rate=command_rate(sc), breakaway_pressure=cl.kiss_pressure,
        hold_pressure=hold_pressure(drive), min_engine_speed=min_engine_speed(sc),
        slip_energy=slip_energy_limit(sc) if energy_limit is None else float(energy_limit),
        lockup_time_bound=0.0, dead_time=float(sc.hydraulics.dead_time), rising_lockup=True)


def device_drive(sc: Scenario, device: str, gear: int | None, *, t_max: float | None,
                 energy_limit: float | None, t_b: float | None) -> tuple[Drive, EngagementLimits]:
    """The drive and the limits of a device: ``lamellar`` (the launch clutch from break-away) or
    ``converter`` (the bridge clutch from its start ``t_b``, default :func:`bridge_start`)."""
    check_device(sc, device)
    drive = build_drive(sc, device, gear)
    if device == "lamellar":
        return drive, engagement_limits(drive, t_max=t_max, energy_limit=energy_limit)
    return drive, converter_limits(drive, t_b=bridge_start(sc, t_b), t_max=t_max, energy_limit=energy_limit)


# --------------------------------------------------------------------------
# The guess
# --------------------------------------------------------------------------


def _with_request(res: SimulationResult, s: PressureSchedule) -> SimulationResult:
    """``res`` with the engine-speed request as a series (the guess reads the commands from ``res.y``)."""
    if s.w_set is not None:
        res.y["w_set"] = np.interp(res.t, s.t_s, s.w_set)
    return res


def converter_guess(drive: Drive, limits: EngagementLimits) -> tuple[PressureSchedule, SimulationResult, float]:
    """A simulated bridge engagement that locks up within ``t_max`` (the OCP's cold-start guess).

    A pressure ramp from the kiss point; with a coordinated engine the speed request falls at its rate limit
    from the launch request to the turbine speed at the start, so that the governor lets the engine come
    down to the car instead of fighting the bridge on its full-load curve.  The ramp's rate starts at a
    tenth of the valve's and is raised until the bridge locks up within the window.

    Returns
    -------
    schedule, result, t_lock
        As :func:`dmu_control.design.baselines.guess_ramp` (``t_lock`` = ``t_max`` when none).
    """
    ap = limits.approach
    assert ap is not None
    _w_p, w_t = start_speeds(drive, ap)
    pk, ph = ap.command, max(limits.hold_pressure, ap.command)
    t_span = limits.slip_time_max
    rate = max(0.1 * limits.command_rate, 1.5 * (ph - pk) / t_span)
    last = None
    for _ in range(8):
        t_top = (ph - pk) / rate
        ts: tuple[float, ...] = (0.0, t_top)
        ps: tuple[float, ...] = (pk, ph)
        ws = None
        if limits.speed_request is not None:
            lo, _hi, r_w = limits.speed_request
            w0 = limits.launch_speed_request
            w1 = min(max(w_t, lo), w0)
            t_w = (w0 - w1) / r_w
            grid = sorted({0.0, t_top, t_w})
            ts = tuple(grid)
            ps = tuple(float(np.interp(t, (0.0, t_top), (pk, ph))) for t in grid)
            ws = tuple(float(np.interp(t, (0.0, max(t_w, 1e-9)), (w0, w1))) for t in grid)
        s = limits.with_approach(PressureSchedule(ts, ps, ws))
        d = build_drive(drive.scenario, drive.variant, drive.gear, schedule=s)
        res = _with_request(Simulator(d, adaptive=False, **GUESS_SIMULATION).run(limits.t_max + limits.settle_time),
                            s)
        lk = res.lockup_time(role(drive, "clutch"))
        last = (s, res, lk if lk is not None else limits.t_max)
        if lk is not None and lk <= limits.t_max and float(np.min(res.y["n1"])) >= limits.min_engine_speed:
            return last
        rate = min(1.5 * rate, limits.command_rate)
    assert last is not None
    return last


# --------------------------------------------------------------------------
# Infeasible designs: verified advice
# --------------------------------------------------------------------------

#: Longest bridge engagement (from the bridge start) the advice looks at, s.
ADVICE_T_MAX = 20.0


class AdviceSolvers(NamedTuple):
    """The optimiser's entry points the advice solves with (handed over by :mod:`dmu_control.design.ocp`,
    which imports this module: no import cycle)."""

    problem: Callable[..., Any]  # PressureOCP
    solve_with_fallbacks: Callable[..., Any]
    weights_of: Callable[[Scenario], Any]
    optimize_schedule: Callable[..., Any]
    primal_seed: Callable[[Any], Any]


def converter_advice(ocp: Any, weights: Any, N: int | None, solver_options: Any,
                     energy_limit: float | None, core: AdviceSolvers) -> str:
    """One line for a bridge engagement without a schedule: the shortest engagement the limits allow (a
    time-optimal solve) and a ``t_max`` just above it that an optimisation the replay confirms solves
    (``verified:``), each from the bridge start as the user gives ``t_max``; without such a ``t_max``, that
    no remedy was verified.  ``ocp`` is the failed :class:`~dmu_control.design.ocp.PressureOCP`, ``core``
    the optimiser's entry points."""

    sc, gear, lim = ocp.sc, ocp.gear, ocp.limits
    t_b = lim.schedule_shift
    t_user = lim.t_max - t_b
    where = (f"{sc.name}, gear {gear}: no bridge schedule locks up within t_max = {t_user:g} s (from the bridge "
             f"start at {t_b:g} s) within the limits")
    t_hi = min(max(ADVICE_T_MAX, 2.0 * t_user), MAX_ENGAGEMENT_TIME_S)
    kw: dict[str, Any] = {"N": N, "solver_options": solver_options, "energy_limit": energy_limit,
                          "device": "converter", "bridge_start": t_b}
    try:
        fastest = core.problem(sc, gear, t_max=t_hi, objective="time", **kw)
    except InfeasibleDesign:
        return f"{where} (no verified remedy within t_max <= {t_hi:g} s)"
    # the cold start only: a minimum-time engagement rides several limits at once (the lamellar advice's
    # measurement: its fallbacks took minutes)
    sol = core.solve_with_fallbacks(fastest, core.weights_of(sc), None, [], homotopy=False)
    if not sol.usable:
        return f"{where} (no bridge engagement found within t_max <= {t_hi:g} s: no verified remedy)"
    t_min = float(fastest.unpack(sol.w)["T"]) + lim.dead_time  # the OCP's clock starts a dead time late
    if t_min <= t_user:  # the limits allow the engagement: the weighted solve did not converge
        where = (f"{sc.name}, gear {gear}: the solver found no bridge schedule within t_max = {t_user:g} s (from "
                 f"the bridge start at {t_b:g} s), though the limits allow one")
    base = max(t_min, t_user)
    for t_try in sorted({math.ceil(f * base * 10.0) / 10.0 for f in (1.02, 1.1, 1.25)}):
        if not t_user < t_try <= t_hi:
            continue
        try:  # from the time optimum's primal point: feasible for any t_max >= t_min
            core.optimize_schedule(sc, gear, weights=weights, t_max=t_try, advise=False, fallbacks=False,
                                   warm=core.primal_seed(sol), **kw)
        except (InfeasibleDesign, ReplayMismatch, ModelError):
            continue
        return (f"{where} (the shortest engagement is {t_min:.2f} s); verified: t_max = {t_try:g} s solves "
                f"(--t-max {t_try:g})")
    return f"{where} (the shortest engagement is {t_min:.2f} s; no verified remedy up to t_max = {t_hi:g} s)"


# --------------------------------------------------------------------------
# A schedule's cost, measured on its replay
# --------------------------------------------------------------------------


def replay_cost(limits: EngagementLimits, res: SimulationResult, weights: Any) -> dict[str, float]:
    """The OCP's cost terms of a simulated engagement, from the OCP's start to lock-up plus the settle
    window (the passengers' jerk^2 integral, the bridge's slip energy at lock-up, the slip time), and their
    weighted sum with the OCP's references (the rate regularisation left out), so that a schedule and the
    optimum are compared on the same footing: both replayed event-exactly.

    Returns ``{"jerk_integral_m2_s5", "slip_energy_J", "engagement_time_s", "cost", "lockup_time_s"}``
    (``cost`` is ``inf`` without a lock-up).
    """
    drive = res.drive
    lk = res.lockup_time(role(drive, "clutch"))
    t0 = limits.start_time
    if lk is None:
        return {"jerk_integral_m2_s5": math.inf, "slip_energy_J": math.inf, "engagement_time_s": math.inf,
                "cost": math.inf, "lockup_time_s": math.nan}
    m = (res.t >= t0) & (res.t <= lk + limits.settle_time)
    jerk = float(np.trapezoid(res.y["jerk_passenger"][m] ** 2, res.t[m]))
    e_slip = float(np.interp(lk, res.t, res.energy[f"D:{role(drive, 'clutch')}"]))
    T = lk - t0
    assert limits.references is not None
    cost = float(Objective("weighted", limits.references).cost((weights.w_jerk, weights.w_energy, weights.w_time),
                                                               jerk, e_slip, T))
    return {"jerk_integral_m2_s5": jerk, "slip_energy_J": e_slip, "engagement_time_s": T, "cost": cost,
            "lockup_time_s": float(lk)}


def engagement_jerk(limits: EngagementLimits, res: SimulationResult) -> dict[str, float]:
    """The passengers' jerk of a simulated bridge engagement, m/s^3: its peak over the OCP's window (start
    to lock-up plus the settle window), and its step and the acceleration's (m/s^2) across the lock-up
    (a lurch is a step; ``nan`` without a lock-up)."""
    lk = res.lockup_time(role(res.drive, "clutch"))
    if lk is None:
        return {"peak_abs_jerk_m_s3": math.nan, "jerk_step_at_lockup_m_s3": math.nan,
                "accel_step_at_lockup_m_s2": math.nan}
    t, j, a = res.t, res.y["jerk_passenger"], res.y["a_passenger"]
    m = (t >= limits.start_time) & (t <= lk + limits.settle_time)
    before, after = t < lk - 1e-9, t > lk + 1e-9  # the samples on either side of the event
    kb, ka = int(np.nonzero(before)[0][-1]), int(np.nonzero(after)[0][0])
    return {"peak_abs_jerk_m_s3": float(np.max(np.abs(j[m]))),
            "jerk_step_at_lockup_m_s3": abs(float(j[ka] - j[kb])),
            "accel_step_at_lockup_m_s2": abs(float(a[ka] - a[kb]) - float(j[kb]) * float(t[ka] - t[kb]))}


def scenario_schedule_replay(opt: Any) -> SimulationResult:
    """The scenario's own ``[pressure]`` (bridge) schedule simulated on the converter drive over the optimum's
    window and up to ``t_max`` plus the settle window (it may lock up later)."""
    lim = opt.limits
    drive = opt.result.drive
    return Simulator(build_drive(drive.scenario, drive.variant, drive.gear)).run(lim.t_max + lim.settle_time)


def bridge_comparison(opt: Any, base: SimulationResult | None = None) -> dict[str, Any]:
    """``schedule.json["bridge"]``: the bridge start (command clock) and, measured alike on the event-exact
    replays (:func:`replay_cost`, :func:`engagement_jerk`), the optimum's and the scenario's own
    ``[pressure]`` schedule's cost terms and jerk over the bridge engagement (``base``: that schedule's
    replay when the caller has it, :func:`scenario_schedule_replay`)."""
    lim = opt.limits
    base = scenario_schedule_replay(opt) if base is None else base
    out: dict[str, Any] = {"bridge_start_s": lim.schedule_shift, "ocp_start_s": lim.start_time}
    for key, res in (("optimum", opt.result), ("scenario_schedule", base)):
        out[key] = {**replay_cost(lim, res, opt.weights), **engagement_jerk(lim, res)}
    c0, c1 = out["scenario_schedule"]["cost"], out["optimum"]["cost"]
    out["cost_ratio"] = c1 / c0 if math.isfinite(c0) and c0 > 0 else None
    return out


__all__ = ["ADVICE_T_MAX", "DEVICES", "PREFILL_TIME_CONSTANTS", "bridge_approach", "bridge_comparison",
           "bridge_references", "bridge_start", "check_device", "converter_advice", "converter_guess",
           "converter_limits", "device_drive", "engagement_jerk", "prefill_time", "replay_cost",
           "scenario_schedule_replay"]
