"""Comfort comparison: flexible clutch vs lamellar clutch (ramp, optimal), each on its own start-up.

Every case is simulated by the same event-exact simulator and measured by
the same :func:`dmu_control.sim.metrics.compute_metrics`.  Each case states
its initial conditions: the lamellar cases close the clutch on an engine
running at its launch speed in equilibrium; the flexible clutch (a coupling
that cannot slip) can only start engine and car *together from rest* -- the
paper's idealisation (eq. 11), with the engine a torque source from 0 rpm.
No diesel railcar can make that start-up, so on a scenario whose engine has a
stall speed the flexible case is marked infeasible, with the reason, in
every table, figure and verdict.

The verdict (``verdict`` of each case in ``comparison.json``):

* ``feasible`` and ``reasons``: the start-up is one the car can make -- not
  the idealisation of a real engine, no stall (detected in every variant), a
  lamellar clutch that locks up, the traction within the adhesion of the rail
  condition, the clutch within its thermal and specific-load limits;
* ``jerk_ok`` / ``accel_ok``: the *passenger* quantities against the comfort
  limits (``[comfort]``, default 1.0 m/s^3 and 1.0 m/s^2) -- the filtered
  passenger jerk (``passenger_filtered_peak_abs_jerk_m_s3``, see
  :mod:`dmu_control.sim.metrics`) and the carbody's peak acceleration;
* ``comfortable``: both, and feasible (a stalled case is never comfortable).

The launch devices (``converter`` and, given a bridge schedule, ``converter_optimal``): a scenario
that names the other transmission of the same car (``[comparison]``,
:mod:`dmu_control.config.counterpart`) lines up the friction launch of the mechanical scenario and the
converter launch of the converter scenario, whichever of the two is given.  Every case then runs until
the car reaches the launch demand (``comparison.demand_speed``; at least its own default window, at
most :data:`DEMAND_T_MAX_S`), and gains the keys of :mod:`dmu_control.studies.device_metrics` (time to
the demand, the energy split up to it, peak torques).  A case that does not reach the demand within
that bound is infeasible (it does not make the launch asked of it).

Neither comfort limit comes from a standard: 1.0 m/s^3 is a configurable
assumption (no standard gives a launch jerk limit; EN 12299 excludes
accelerating and braking) and 1.0 m/s^2 is the comfortable acceleration for
standing passengers after Krašna (2021).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dmu_control.config.counterpart import demand_speed
from dmu_control.config.scenario import Scenario
from dmu_control.core import limits
from dmu_control.core.units import KMH, RPM
from dmu_control.model.powertrain import build_drive
from dmu_control.model.schedule import PressureSchedule
from dmu_control.sim.metrics import compute_metrics
from dmu_control.sim.simulate import SimulationResult, Simulator
from dmu_control.studies.device_metrics import device_metrics

CASE_LABELS = {
    "flexible": "flexible clutch",
    "lamellar_ramp": "lamellar clutch, baseline ramp",
    "lamellar_optimal": "lamellar clutch, optimal schedule",
    "converter": "torque converter, bridge clutch on its schedule",
    "converter_optimal": "torque converter, optimal bridge schedule",
}
#: The ``lamellar_ramp`` label of the command line and the report, whose ramp is the best linear ramp of
#: :func:`dmu_control.design.baselines.best_ramp`.
BEST_RAMP_LABEL = "lamellar clutch, best linear ramp"
#: The cases of the converter scenario (the others run on the friction-launch one).
CONVERTER_CASES: tuple[str, ...] = ("converter", "converter_optimal")
#: Longest run a case may take to reach the launch demand, s.
DEMAND_T_MAX_S = 60.0
#: Time a case runs on after reaching the demand, s (the arrival's transient in the figures).
DEMAND_MARGIN_S = 1.0
#: Appended to the label of a case that starts engine and car from rest.
IDEALISATION_LABEL = " (paper's idealisation: engine and car from rest)"

#: Rows of the comparison table: (metric key, label, unit, format).
TABLE_ROWS: tuple[tuple[str, str, str, str], ...] = (
    ("lockup_time_s", "time to lock-up", "s", "{:.3f}"),
    ("equilibrium_time_s", "time to equilibrium", "s", "{:.3f}"),
    ("stall_time_s", "engine stall at", "s", "{:.3f}"),
    ("passenger_filtered_peak_abs_jerk_m_s3", "passenger peak jerk, 1 s filter (verdict)", "m/s³", "{:.3f}"),
    ("passenger_peak_abs_jerk_m_s3", "passenger peak jerk, unfiltered", "m/s³", "{:.3f}"),
    ("passenger_peak_abs_accel_m_s2", "passenger peak acceleration (verdict)", "m/s²", "{:.3f}"),
    ("peak_abs_jerk_m_s3", "drivetrain peak jerk (at the wheel)", "m/s³", "{:.3f}"),
    ("rms_jerk_m_s3", "drivetrain RMS jerk", "m/s³", "{:.3f}"),
    ("peak_abs_accel_m_s2", "drivetrain peak acceleration", "m/s²", "{:.3f}"),
    ("accel_step_at_lockup_m_s2", "acceleration step at lock-up", "m/s²", "{:.4f}"),
    ("max_abs_dphi_rad", "peak coupling twist", "rad", "{:.4f}"),
    ("peak_abs_clutch_torque_Nm", "peak clutch / shaft torque", "N m", "{:.0f}"),
    ("slip_energy_J", "slip energy", "J", "{:.0f}"),
    ("specific_energy_J_mm2", "specific slip energy", "J/mm²", "{:.3f}"),
    ("peak_specific_power_W_mm2", "peak specific slip power", "W/mm²", "{:.3f}"),
    ("clutch_temperature_rise_K", "plate temperature rise", "K", "{:.1f}"),
    ("adhesion_utilisation", "adhesion utilisation", "1", "{:.3f}"),
    ("min_engine_speed_rpm", "minimum engine speed", "rpm", "{:.0f}"),
    # the launch devices on one demand (dmu_control.studies.device_metrics)
    ("time_to_demand_speed_s", "time to the demand speed", "s", "{:.3f}"),
    ("engine_work_J", "engine work to the demand (fuel proxy)", "J", "{:.0f}"),
    ("launch_vehicle_kinetic_J", "vehicle kinetic energy at the demand", "J", "{:.0f}"),
    ("launch_resistance_work_J", "running resistance to the demand", "J", "{:.0f}"),
    ("launch_drivetrain_loss_J", "engine drag and viscous losses to the demand", "J", "{:.0f}"),
    ("launch_device_loss_J", "launch device loss to the demand", "J", "{:.0f}"),
    ("launch_slip_energy_J", "of it clutch slip", "J", "{:.0f}"),
    ("launch_converter_heat_J", "of it converter heat", "J", "{:.0f}"),
    ("peak_engine_torque_Nm", "peak engine torque", "N m", "{:.0f}"),
    ("peak_clutch_torque_Nm", "peak clutch torque (launch or bridge clutch)", "N m", "{:.0f}"),
    ("peak_coupling_torque_Nm", "peak torsional-coupling torque", "N m", "{:.0f}"),
    ("peak_gearbox_input_torque_Nm", "peak gearbox input torque", "N m", "{:.0f}"),
    ("peak_wheel_torque_Nm", "peak wheel torque", "N m", "{:.0f}"),
)


def format_value(v: Any, fmt: str) -> str:
    """Format a metric for the tables ("—" for None)."""
    return "—" if v is None else fmt.format(v)


@dataclass
class ComfortCase:
    """One start-up of the comparison."""

    key: str
    label: str
    result: SimulationResult
    metrics: dict[str, Any]
    verdict: dict[str, Any] = field(default_factory=dict)
    initial_conditions: dict[str, Any] = field(default_factory=dict)


def limit_reasons(metrics: dict[str, Any], sc: Scenario) -> dict[str, list[str]]:
    """Why a start-up is not one the car can make, by category (``stall``, ``adhesion``, ``thermal``;
    empty lists when it is).  The robustness study counts the same categories as failures."""
    out: dict[str, list[str]] = {"stall": [], "adhesion": [], "thermal": []}
    if metrics.get("stalled"):
        t, lvl = metrics.get("stall_time_s"), metrics.get("stall_level_rpm")
        out["stall"].append("the engine turns backwards" + (f" at t = {t:.3f} s" if t is not None else "")
                            if lvl is not None and lvl <= 0 else
                            f"the engine stalls at t = {t:.3f} s (below its stall speed of {lvl:.0f} rpm)")
    u = metrics.get("adhesion_utilisation")
    if u is not None and u > 1.0:
        out["adhesion"].append(f"the traction force needs {u:.3f} x the adhesion of the "
                               f"{sc.vehicle.adhesion_condition} rail (the wheels would spin)")
    cl = sc.clutch
    if cl is not None:
        checks = (("peak_plate_temperature_K", cl.max_plate_temperature, "plate temperature", "K", "{:.1f}"),
                  ("clutch_temperature_rise_K", cl.max_temperature_rise, "plate temperature rise", "K", "{:.1f}"),
                  ("slip_energy_J", cl.max_slip_energy, "slip energy", "J", "{:.0f}"),
                  ("specific_energy_J_mm2", cl.max_specific_energy / 1e6, "specific slip energy", "J/mm²", "{:.3f}"),
                  ("peak_specific_power_W_mm2", cl.max_specific_power / 1e6, "specific slip power", "W/mm²",
                   "{:.3f}"))
        for key, limit, what, unit, fmt in checks:
            v = metrics.get(key)
            if limit > 0 and v is not None and v > limit:
                out["thermal"].append(f"{what} {fmt.format(v)} {unit} above the clutch's limit "
                                      f"{fmt.format(limit)} {unit}")
    return out


#: Backward speed above which a start-up counts as rolling back, m/s (integrator noise stays far below).
ROLLBACK_M_S = 0.01


def verdict(metrics: dict[str, Any], sc: Scenario, idealisation: str | None = None,
            lockup_expected: bool = False, demand_expected: bool = False) -> dict[str, Any]:
    """Feasibility and comfort verdict of one case against the scenario's limits.

    Parameters
    ----------
    metrics : dict
        :func:`~dmu_control.sim.metrics.compute_metrics` of the case.
    sc : Scenario
    idealisation : str, optional
        The drive's :attr:`~dmu_control.model.powertrain.Drive.idealisation`: on an engine with a stall
        speed, a start from rest is not one the car can make.
    lockup_expected : bool
        A friction clutch that has not locked up by the end of the run makes the case infeasible.
    demand_expected : bool
        A case that has not reached its launch demand (``demand_speed_m_s``) by the end of the run is
        infeasible (its run was allowed to last until it did, :data:`DEMAND_T_MAX_S` at most).
    """
    jl, al = sc.comfort.jerk_limit, sc.comfort.accel_limit
    jerk = metrics.get("passenger_filtered_peak_abs_jerk_m_s3")
    acc = metrics.get("passenger_peak_abs_accel_m_s2")
    jerk = metrics["peak_abs_jerk_m_s3"] if jerk is None else jerk
    acc = metrics["peak_abs_accel_m_s2"] if acc is None else acc
    jerk_ok, acc_ok = jerk <= jl, acc <= al
    reasons: list[str] = []
    stall = sc.engine.stall_speed
    if idealisation is not None and stall > 0:
        reasons.append(f"{idealisation}; this engine delivers no torque below its stall speed of "
                       f"{stall / RPM:.0f} rpm, so a railcar cannot make this start-up")
    if lockup_expected and metrics.get("lockup_time_s") is None:
        reasons.append("the clutch does not lock up within the simulated time")
    if metrics.get("reslip_time_s") is not None:
        reasons.append(f"the clutch slips again at {metrics['reslip_time_s']:.3f} s after its lock-up at "
                       f"{metrics['lockup_time_s']:.3f} s")
    demand = metrics.get("demand_speed_m_s")
    if demand_expected and demand and metrics.get("time_to_demand_speed_s") is None:
        reasons.append(f"the car does not reach the launch demand of {demand / KMH:.1f} km/h within "
                       f"{metrics.get('launch_window_end_s') or 0.0:.1f} s")
    v_min = metrics.get("min_vehicle_speed_m_s")
    if v_min is not None and v_min < -ROLLBACK_M_S:
        reasons.append(f"the car rolls backwards (down to {v_min:.2f} m/s)")
    for rs in limit_reasons(metrics, sc).values():
        reasons += rs
    feasible = not reasons
    return {
        "jerk_limit_m_s3": jl,
        "accel_limit_m_s2": al,
        "jerk_measure": "passenger_filtered_peak_abs_jerk_m_s3",
        "accel_measure": "passenger_peak_abs_accel_m_s2",
        "jerk_ok": bool(jerk_ok),
        "accel_ok": bool(acc_ok),
        "feasible": feasible,
        "reasons": reasons,
        "comfortable": bool(jerk_ok and acc_ok and feasible),
    }


def verdict_text(v: dict[str, Any]) -> str:
    """One cell: ``comfortable``, ``not comfortable (jerk, acceleration)`` or ``infeasible: ...``."""
    if not v["feasible"]:
        return "infeasible (" + "; ".join(v["reasons"]) + ")"
    if v["comfortable"]:
        return "comfortable"
    return "not comfortable (" + ", ".join(w for w, ok in (("jerk", v["jerk_ok"]), ("acceleration", v["accel_ok"]))
                                           if not ok) + ")"


def warn(metrics: dict[str, Any]) -> None:
    """One line on stderr for every reason the start-up is infeasible and every warning of the metrics
    (the mu-slope check), whatever ``--quiet`` says: a stalled launch must not pass for a lock-up."""
    v = metrics.get("verdict") or {}
    for line in [*v.get("reasons", []), *metrics.get("warnings", [])]:
        print(f"dmu-control: warning: {line}", file=sys.stderr)


def _default_t_end(sc: Scenario) -> float:
    """A case's window without a demand: the scenario's ``t_end``, or ``optimization.t_max`` + 1.5 s when
    that is longer (so that a schedule designed for t_max shows its lock-up)."""
    opt = getattr(sc, "optimization", None)
    return max(sc.simulation.t_end, (opt.t_max + 1.5) if opt is not None else 0.0)


def _run_to_demand(drive: Any, t_end: float, demand: float, extend: bool) -> SimulationResult:
    """Run ``drive`` for ``t_end``; when ``extend``, longer (doubling, at most :data:`DEMAND_T_MAX_S`)
    until the car reaches ``demand`` and runs :data:`DEMAND_MARGIN_S` beyond it.  A run that already
    covers the demand is the one kept, so a case's default window is never cut short."""
    # one simulator for the longer runs too (its integrators built once); never compiled: a one-off case
    sim = Simulator(drive, compiled=False)
    res = sim.run(t_end)
    if not extend or demand <= 0:
        return res
    bound = min(DEMAND_T_MAX_S, limits.MAX_T_END_S)
    while True:
        hit = np.nonzero(res.y["v"] >= demand)[0]
        need = float(res.t[hit[0]]) + DEMAND_MARGIN_S if hit.size else 2.0 * t_end
        if need <= t_end or t_end >= bound:
            return res
        t_end = min(bound, need)
        res = sim.run(t_end)


def run_case(sc: Scenario, key: str, gear: int, schedule: PressureSchedule | None,
             t_end: float | None = None, demand: float | None = None) -> ComfortCase:
    """Simulate and measure one case (``flexible``, a lamellar schedule or, for the keys in
    :data:`CONVERTER_CASES`, the converter launch with its bridge schedule).

    ``t_end`` None: the case's default window, lengthened until it reaches the launch demand
    (``demand``, m/s; default the scenario's, :func:`~dmu_control.config.counterpart.demand_speed`).
    An explicit ``t_end`` is the window, demand reached or not.
    """
    variant = "converter" if key in CONVERTER_CASES else "flexible" if key == "flexible" else "lamellar"
    drive = build_drive(sc, variant, gear, schedule=schedule)
    d = demand_speed(sc) if demand is None else demand
    base = (sc.simulation.t_end if variant == "converter" else _default_t_end(sc)) if t_end is None else t_end
    res = _run_to_demand(drive, base, d, extend=t_end is None)
    m = compute_metrics(res)
    m.update(device_metrics(res, d))
    label = CASE_LABELS.get(key, key) + (IDEALISATION_LABEL if drive.starts_from_rest else "")
    v = verdict(m, sc, drive.idealisation, lockup_expected=variant != "flexible",
                demand_expected=t_end is None)
    return ComfortCase(key, label, res, m, v, drive.initial_conditions())


def compare(sc: Scenario, gear: int | None = None, *, ramp: PressureSchedule | None = None,
            optimal: PressureSchedule | None = None, t_end: float | None = None,
            counterpart: Scenario | None = None,
            converter_schedule: PressureSchedule | None = None,
            ramp_label: str | None = None) -> list[ComfortCase]:
    """The cases of the comparison, each on its own start-up (see the module docstring).

    Parameters
    ----------
    sc : Scenario
    gear : int, optional
        The friction launch's gear (default the mechanical scenario's); the converter launches in its
        scenario's ``gearbox.gear``.
    ramp : PressureSchedule, optional
        The baseline ramp (default the mechanical scenario's ``[pressure]`` schedule).
    optimal : PressureSchedule, optional
        The optimal schedule; the case is left out when None.
    t_end : float, optional
        Simulated time of every case, s.  Default: each case's own window (the scenario's, or
        ``optimization.t_max`` + 1.5 s when that is longer, so that every case shows its lock-up),
        lengthened until the car reaches the launch demand.
    counterpart : Scenario, optional
        The other transmission of the same car
        (:func:`dmu_control.config.counterpart.load_counterpart`): with it, the friction cases run on
        whichever of the two has no ``[converter]`` and the ``converter`` case on the other.  Without
        it, the cases of ``sc`` alone: ``flexible`` and the lamellar cases, or for a converter scenario
        ``flexible`` and the converter cases (its ``[clutch]`` is the bridge clutch, not a launch clutch).
    converter_schedule : PressureSchedule, optional
        The bridge clutch's optimal schedule (``optimize_schedule(conv, device="converter")``, as
        :func:`dmu_control.report.build.converter_schedule` computes it): adds the ``converter_optimal``
        case, the converter launch with that schedule.  Left out when None.
    ramp_label : str, optional
        The ``lamellar_ramp`` case's label (default "lamellar clutch, baseline ramp"; without ``ramp``
        "lamellar clutch, the scenario's [pressure] schedule").
    """
    mech, conv = sc, (sc if sc.converter is not None else None)
    if counterpart is not None:
        mech, conv = (counterpart, sc) if sc.converter is not None else (sc, counterpart)
    demand = demand_speed(sc)  # the counterpart's is the same (checked when it was loaded)
    g = mech.gearbox.gear if gear is None else gear
    cases = [run_case(mech, "flexible", g, None, t_end, demand)]
    # a converter scenario on its own has no friction launch: its [clutch] is the bridge clutch, and its
    # [pressure] schedule the bridge's (the friction launch is its counterpart's, comparison.mechanical)
    if mech is not conv:
        ramp_case = run_case(mech, "lamellar_ramp", g, ramp, t_end, demand)
        if ramp is None:
            ramp_case.label = "lamellar clutch, the scenario's [pressure] schedule"
        elif ramp_label is not None:
            ramp_case.label = ramp_label
        cases.append(ramp_case)
        if optimal is not None:
            cases.append(run_case(mech, "lamellar_optimal", g, optimal, t_end, demand))
    if conv is not None:
        cases.append(run_case(conv, "converter", conv.gearbox.gear, None, t_end, demand))
        if converter_schedule is not None:
            cases.append(run_case(conv, "converter_optimal", conv.gearbox.gear, converter_schedule, t_end, demand))
    return cases


def comparison_json(cases: list[ComfortCase]) -> dict[str, Any]:
    """``comparison.json`` content: ``{"cases": [...]}``, one object per case.

    Each object has ``case`` (``flexible``, ``lamellar_ramp``,
    ``lamellar_optimal``), ``label``, ``initial_conditions``, every metric key
    of ``metrics.json`` and ``verdict`` (with ``feasible`` and ``reasons``).
    """
    return {"cases": [{"case": c.key, "label": c.label, "initial_conditions": c.initial_conditions, **c.metrics,
                       "verdict": c.verdict} for c in cases]}


def initial_conditions_text(ic: dict[str, Any]) -> str:
    """The initial conditions of a case in one line."""
    if not ic:
        return "—"
    p = ic.get("clutch_pressure_bar")
    return (f"engine {ic['engine_speed_rpm']:.0f} rpm, car {ic['vehicle_speed_m_s']:.1f} m/s"
            + (f", clutch {p:.2f} bar" if p is not None else "") + f": {ic['description']}")


def comparison_markdown(cases: list[ComfortCase], sc: Scenario) -> str:
    """``comparison.md``: the table with verdicts (numbers as in comparison.json), the initial conditions
    and the reasons of every infeasible case."""
    head = "| quantity | unit | " + " | ".join(c.label for c in cases) + " |"
    sep = "|---|---|" + "---:|" * len(cases)
    lines = [head, sep]
    for key, label, unit, fmt in TABLE_ROWS:
        lines.append(f"| {label} | {unit} | " + " | ".join(format_value(c.metrics.get(key), fmt) for c in cases)
                     + " |")
    lines.append("| feasible | | " + " | ".join("yes" if c.verdict["feasible"] else "**no**" for c in cases) + " |")
    lines.append("| comfort verdict | | " + " | ".join(
        "comfortable" if c.verdict["comfortable"] else
        ("infeasible" if not c.verdict["feasible"] else verdict_text(c.verdict)) for c in cases) + " |")
    out = "\n".join(lines) + "\n\nInitial conditions:\n\n"
    out += "".join(f"- {c.label}: {initial_conditions_text(c.initial_conditions)}.\n" for c in cases)
    bad = [c for c in cases if not c.verdict["feasible"]]
    if bad:
        out += "\nInfeasible cases (not a start-up the car can make; their comfort figures are not a verdict):\n\n"
        out += "".join(f"- {c.label}: " + "; ".join(c.verdict["reasons"]) + ".\n" for c in bad)
    window = cases[0].metrics.get("jerk_filter_window_s") if cases else None
    out += (f"\nComfort is judged on the passengers (the carbody), not on the drivetrain: the jerk is the derivative "
            f"of the carbody acceleration averaged over {window or sc.comfort.jerk_filter_window:g} s. Comfort limits "
            f"(assumptions, configurable in `[comfort]`): peak |jerk| ≤ {sc.comfort.jerk_limit:g} m/s³ (no standard "
            f"gives a launch jerk limit), peak |acceleration| ≤ {sc.comfort.accel_limit:g} m/s² (standing "
            "passengers, Krašna 2021).\n")
    return out
