"""Start-up metrics: lock-up, equilibrium, jerk, acceleration step, slip energy, energy balance, the
passengers' comfort, stall, clutch heating and specific loads.

The quantities are found through the plant's ``roles`` (output and element
names, :data:`~dmu_control.sim.plant.ROLES`), not through what kind of plant
it is: a metric whose role the plant does not name is ``None`` (a bare chain
has the energy balance, the slip energy and the events).  The metrics that
need vehicle data (adhesion, clutch heating, specific loads, the comfort
filter) read the plant's ``scenario`` when it has one, the stall check its
``stall_speed``.

Passenger comfort is judged on the carbody (``passenger_*`` keys, role
``passenger_acceleration``), not on the drivetrain, whose acceleration
carries the coupling's ringing that the traction link filters out before it
reaches anyone.  ``passenger_filtered_peak_abs_jerk_m_s3`` is the peak of the
time derivative of the passenger acceleration averaged over a moving window
of ``comfort.jerk_filter_window`` (1 s): ``(a(t) - a(t - T)) / T``, the change
of acceleration a standing passenger has to follow over about the time he
needs to shift his weight (the practice of judging carbody accelerations over
1 s windows, docs/parameters.md).

The jerk metrics of an engagement (``peak_abs_jerk_m_s3``, ``rms_jerk_m_s3``
and their ``passenger_*`` counterparts) have one window, wherever they are
computed: from the start to the lock-up plus ``optimization.settle_time``
(0.5 s by default; the window the optimiser's cost and its replay cover),
the whole run when the clutch does not lock up or the run ends earlier
(``jerk_window_end_s``).  So a schedule's ``schedule.json``, its
``comparison.json`` case and ``simulate --pressure`` agree however long
each run is.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dmu_control.core.units import RPM
from dmu_control.model.clutch import MM2, mu_slope, total_friction_area
from dmu_control.model.resistance import adhesion_limit
from dmu_control.model.thermal import ThermalModel
from dmu_control.sim.plant import plant_roles
from dmu_control.sim.results import Event
from dmu_control.sim.simulate import SimulationResult

#: Keys of ``metrics.json`` (a public contract; add, never rename).
METRIC_KEYS: tuple[str, ...] = (
    "lockup_time_s", "equilibrium_time_s", "peak_abs_jerk_m_s3", "rms_jerk_m_s3", "peak_abs_accel_m_s2",
    "accel_step_at_lockup_m_s2", "slip_energy_J", "max_abs_dphi_rad", "min_engine_speed_rpm",
    "energy_balance_rel_error", "passenger_peak_abs_jerk_m_s3", "passenger_peak_abs_accel_m_s2",
    "passenger_filtered_peak_abs_jerk_m_s3", "stall_time_s", "specific_energy_J_mm2",
    "peak_specific_power_W_mm2", "converter_heat_J", "time_to_speed_s", "reslip_time_s",
)
#: Default moving-average window of the filtered passenger jerk, s (``comfort.jerk_filter_window``).
JERK_FILTER_WINDOW = 1.0
#: Window after lock-up of the jerk metrics, s, when the scenario has no ``optimization.settle_time``.
JERK_WINDOW_AFTER_LOCKUP = 0.5
#: Speed below which an engine counts as turning backwards, rad/s (integrator noise at a start from rest
#: stays many orders of magnitude below it).
BACKWARDS = -1.0e-6

#: Roles whose series must all settle for ``equilibrium_time_s``.
EQUILIBRIUM_ROLES: tuple[str, ...] = ("engine_torque", "load_torque", "engine_speed", "clutch_output_speed")


def settle_time(t: np.ndarray, y: np.ndarray, frac: float = 0.02) -> float | None:
    """Last time ``y`` is outside a band of ``frac`` x its range around its final value.

    Returns None when the signal is still outside the band in the last 10 %
    of the record (it has not settled within the simulated time).
    """
    if len(y) < 2:
        return None
    band = frac * max(float(np.ptp(y)), 1e-12)
    out = np.nonzero(np.abs(y - y[-1]) > band)[0]
    if not out.size:
        return float(t[0])
    ts = float(t[out[-1]])
    return None if ts > t[0] + 0.9 * (t[-1] - t[0]) else ts


def energy_balance(res: SimulationResult, index: int = -1) -> dict[str, float]:
    """Energy terms of the run up to the sample ``index`` (default the end), J, and the relative error of
    the balance.

    ``engine work (+ inputs) + coupling work = dKE + dPE + viscous losses + slip energy +
    converter heat + resistance work``, every term integrated along the trajectory.  Torque sources with the role
    ``"loss"`` (an engine's drag-torque map) count as viscous losses; ``coupling_work_J`` is the work
    a signless torque coupling (the paper's printed clutch) does on the chain when it acts with the
    relative motion (zero for every physical element), so that ``slip_energy_J`` is never negative;
    ``converter_heat_J`` is the heat of the chain's torque converters (pump power in minus turbine power
    out, integrated; 0 without one).
    """
    ch = res.plant.chain
    E = {k: float(v[index]) for k, v in res.energy.items()}
    roles = {f"W:{s.name}": s.role for s in ch.sources}
    roles.update({f"D:{s.name}": "viscous" for s in ch.springs if s.d > 0})
    roles.update({f"D:{c.name}": ("resistance" if c.role == "resistance" else "slip") for c in ch.clutches})
    roles.update({f"D:{c.name}": "slip" for c in ch.couplings})
    roles.update({f"W:{c.name}": "coupling" for c in ch.couplings})
    roles.update({f"D:{c.name}": "converter" for c in ch.converters})

    def total(prefix: str, *which: str) -> float:
        return sum(v for k, v in E.items() if k.startswith(prefix) and roles[k] in which)

    engine = total("W:", "engine", "input")
    coupling = total("W:", "coupling")
    res_w = total("D:", "resistance") - total("W:", "resistance")
    visc = total("D:", "viscous") - total("W:", "loss")
    slip = total("D:", "slip")
    heat = total("D:", "converter")
    x0, x1 = res.x[:, 0], res.x[:, index]
    dke = float(ch.kinetic_energy(x1) - ch.kinetic_energy(x0))
    dpe = float(ch.potential_energy(x1) - ch.potential_energy(x0))
    resid = engine + coupling - (dke + dpe + visc + slip + heat + res_w)
    scale = max(abs(engine), abs(dke), abs(slip), abs(res_w), abs(coupling), abs(heat), 1.0)
    return {"engine_work_J": engine, "coupling_work_J": coupling, "delta_kinetic_J": dke, "delta_potential_J": dpe,
            "viscous_loss_J": visc, "slip_energy_J": slip, "converter_heat_J": heat, "resistance_work_J": res_w,
            "residual_J": resid,
            "rel_error": abs(resid) / scale}


def time_to_speed(res: SimulationResult, roles: dict[str, str]) -> float | None:
    """When the vehicle first reaches the scenario's ``simulation.target_speed``, s (linear between the
    samples); None without a target, a vehicle speed, or when the run ends before it is reached."""
    sim = getattr(getattr(res.plant, "scenario", None), "simulation", None)
    target = float(getattr(sim, "target_speed", 0.0) or 0.0)
    v = _series(res, roles, "vehicle_speed")
    if target <= 0.0 or v is None:
        return None
    hit = np.nonzero(v >= target)[0]
    if not hit.size:
        return None
    k = int(hit[0])
    if k == 0:
        return float(res.t[0])
    t0, t1, v0, v1 = float(res.t[k - 1]), float(res.t[k]), float(v[k - 1]), float(v[k])
    return t1 if v1 == v0 else t0 + (t1 - t0) * (target - v0) / (v1 - v0)


def accel_step_at(res: SimulationResult, t_event: float | None, key: str = "a") -> float:
    """Jump of output ``key`` (the acceleration) across an event time (after minus before)."""
    if t_event is None:
        return 0.0
    idx = np.nonzero(np.abs(res.t - t_event) <= 1e-12 * max(1.0, t_event))[0]
    if idx.size < 2:
        return 0.0
    return float(res.y[key][idx[-1]] - res.y[key][idx[0]])


def _series(res: SimulationResult, roles: dict[str, str], role: str) -> np.ndarray | None:
    name = roles.get(role)
    if name is None:
        return None
    if name not in res.y:
        raise KeyError(f"the plant's role {role!r} names {name!r}, which is not one of its outputs")
    return res.y[name]


def _peak(y: np.ndarray | None) -> float | None:
    return None if y is None else float(np.max(np.abs(y)))


def jerk_window_end(res: SimulationResult, lockup: float | None) -> float:
    """End of the jerk metrics' window, s: lock-up plus the settle window, at most the run's end."""
    opt = getattr(getattr(res.plant, "scenario", None), "optimization", None)
    after = float(getattr(opt, "settle_time", JERK_WINDOW_AFTER_LOCKUP))
    end = float(res.t[-1])
    return end if lockup is None else min(end, lockup + after)


def _window(t: np.ndarray, y: np.ndarray | None, t1: float) -> tuple[np.ndarray, np.ndarray | None]:
    """The samples up to ``t1``, with one interpolated at ``t1`` when it falls between two."""
    if y is None or t1 >= t[-1]:
        return t, y
    k = int(np.searchsorted(t, t1, side="right"))
    if t[k - 1] == t1:
        return t[:k], y[:k]
    return np.append(t[:k], t1), np.append(y[:k], np.interp(t1, t[k - 1:k + 1], y[k - 1:k + 1]))


def _rms(t: np.ndarray, y: np.ndarray | None) -> float | None:
    """Trapezoidal RMS over time (event duplicates have dt = 0 and drop out)."""
    if y is None:
        return None
    y2 = 0.5 * (y[1:] ** 2 + y[:-1] ** 2)
    dur = float(t[-1] - t[0])
    return math.sqrt(float(np.sum(y2 * np.diff(t))) / dur) if dur > 0 else 0.0


def _equilibrium(res: SimulationResult, roles: dict[str, str]) -> float | None:
    series = [_series(res, roles, r) for r in EQUILIBRIUM_ROLES]
    if any(s is None for s in series):
        return None
    eqs = [settle_time(res.t, s) for s in series if s is not None]
    return None if any(e is None for e in eqs) else max(e for e in eqs if e is not None)


def filtered_jerk(t: np.ndarray, a: np.ndarray, window: float) -> np.ndarray:
    """Time derivative of the acceleration averaged over the last ``window`` s, m/s^3, at the samples:
    ``(a(t) - a(t - window)) / window`` (before the record the acceleration is held at its first value)."""
    t = np.asarray(t, float)
    a = np.asarray(a, float)
    past = np.interp(t - window, t, a, left=a[0])
    return (a - past) / window


def _hermite_root(t0: float, t1: float, y0: float, y1: float, d0: float, d1: float, level: float) -> float:
    """Where the cubic Hermite interpolant of ``y`` (values and slopes at both ends) first crosses
    ``level`` in ``[t0, t1]`` (bisection on a bracket; the crossing of the samples is bracketed)."""
    h = t1 - t0
    if h <= 0.0:
        return t1

    def f(s: float) -> float:
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        return h00 * y0 + h10 * h * d0 + h01 * y1 + h11 * h * d1 - level

    lo, hi = 0.0, 1.0
    if f(lo) * f(hi) > 0.0:
        return t1
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if f(lo) * f(mid) <= 0.0:
            hi = mid
        else:
            lo = mid
    return t0 + hi * h


def stall_event(res: SimulationResult) -> tuple[Event, float] | None:
    """The engine's stall as an event (element ``engine``, mode ``stalled``) and the speed it fell
    below, rad/s; None when it does not stall.

    An engine stalls when its speed falls below the plant's ``stall_speed``;
    an engine that starts below it (a start from rest) is judged once it has
    reached it.  An engine turning backwards has stalled in any case.  The
    crossing is located between the samples on the cubic through the
    samples' speeds and their exact derivatives (role
    ``engine_acceleration``), to well below the output step.
    """
    roles = plant_roles(res.plant)
    w = _series(res, roles, "engine_speed")
    stall = getattr(res.plant, "stall_speed", None)
    if w is None or stall is None:
        return None
    dw = _series(res, roles, "engine_acceleration")
    reached = np.maximum.accumulate(w >= stall) if stall > 0 else np.ones(len(w), bool)
    below = (reached & (w < stall)) if stall > 0 else np.zeros(len(w), bool)
    back = w < BACKWARDS
    hits = np.nonzero(below | back)[0]
    if not hits.size:
        return None
    k = int(hits[0])
    level = stall if below[k] else BACKWARDS
    if k == 0:
        return Event(float(res.t[0]), "engine", "stalled"), level
    t0, t1 = float(res.t[k - 1]), float(res.t[k])
    d0, d1 = (0.0, 0.0) if dw is None else (float(dw[k - 1]), float(dw[k]))
    if dw is None:  # linear between the samples
        te = t0 + (t1 - t0) * (float(w[k - 1]) - level) / max(float(w[k - 1] - w[k]), 1e-300)
    else:
        te = _hermite_root(t0, t1, float(w[k - 1]), float(w[k]), d0, d1, level)
    return Event(te, "engine", "stalled"), level


def _thermal(res: SimulationResult, roles: dict[str, str], slip_energy: float) -> dict[str, Any]:
    """Plate and oil temperatures (two-node model, or the lumped adiabatic pack), specific loads."""
    sc = getattr(res.plant, "scenario", None)
    cl = getattr(sc, "clutch", None)
    out: dict[str, Any] = dict.fromkeys(("clutch_temperature_rise_K", "peak_plate_temperature_K",
                                         "peak_oil_temperature_K", "specific_energy_J_mm2",
                                         "peak_specific_power_W_mm2"))
    P = _series(res, roles, "slip_power")
    model = ThermalModel.of_clutch(cl)
    if model is not None:
        if P is not None and model.two_node:
            Tp, To = model.response(res.t, np.maximum(P, 0.0))
            out.update(peak_plate_temperature_K=float(np.max(Tp)), peak_oil_temperature_K=float(np.max(To)))
        else:  # one adiabatic node: the whole slip energy in the plates
            out.update(peak_plate_temperature_K=model.T_ref + slip_energy / model.C_plate,
                       peak_oil_temperature_K=model.T_ref)
        out["clutch_temperature_rise_K"] = out["peak_plate_temperature_K"] - model.T_ref
    area = total_friction_area(cl)
    if area is not None:
        out["specific_energy_J_mm2"] = slip_energy / area / MM2
        if P is not None:
            out["peak_specific_power_W_mm2"] = float(np.max(np.abs(P))) / area / MM2
    return out


def _passenger(res: SimulationResult, roles: dict[str, str], t1: float) -> dict[str, Any]:
    a, j = _series(res, roles, "passenger_acceleration"), _series(res, roles, "passenger_jerk")
    comfort = getattr(getattr(res.plant, "scenario", None), "comfort", None)
    window = comfort.jerk_filter_window if comfort is not None else JERK_FILTER_WINDOW
    tw, jw = _window(res.t, j, t1)
    return {
        "passenger_peak_abs_jerk_m_s3": _peak(jw),
        "passenger_rms_jerk_m_s3": _rms(tw, jw),
        "passenger_peak_abs_accel_m_s2": _peak(a),
        "passenger_filtered_peak_abs_jerk_m_s3": None if a is None else _peak(filtered_jerk(res.t, a, window)),
        "jerk_filter_window_s": None if a is None else window,
    }


def _vehicle_extras(res: SimulationResult, roles: dict[str, str]) -> dict[str, Any]:
    """Adhesion, stall, the mu-slope check: from the plant's scenario and stall speed, when it has them."""
    sc = getattr(res.plant, "scenario", None)
    v, F = _series(res, roles, "vehicle_speed"), _series(res, roles, "traction_force")
    util = None
    if sc is not None and v is not None and F is not None:
        adh = adhesion_limit(sc.vehicle, v)
        util = float(np.max(np.abs(F) / adh)) if np.all(np.isfinite(adh)) else 0.0
    st = stall_event(res)
    cl = getattr(sc, "clutch", None)
    slope = mu_slope(cl) if cl is not None and "lockup_clutch" in roles else None
    return {
        "adhesion_utilisation": util,
        "adhesion_condition": getattr(getattr(sc, "vehicle", None), "adhesion_condition", None),
        "stalled": st is not None,
        "stall_time_s": None if st is None else st[0].t,
        "stall_event": None if st is None else st[0],
        "stall_level_rpm": None if st is None else st[1] / RPM,
        "mu_slope_min_per_rad_s": None if slope is None else slope.min_slope_per_rad_s,
        "warnings": [] if slope is None else list(slope.warnings),
    }


def reslip_time(res: SimulationResult, clutch: str | None, lock: float | None) -> float | None:
    """Time the lock-up clutch breaks away again after its first lock-up, s (None when it holds)."""
    if clutch is None or lock is None:
        return None
    later = [e.t for e in res.events if e.element == clutch and e.mode != "stuck" and e.t > lock + 1e-9]
    return float(later[0]) if later else None


def compute_metrics(res: SimulationResult) -> dict[str, Any]:
    """The metrics of ``metrics.json`` (SI, units in key names), plus extras.

    ``equilibrium_time_s`` is the time after which the engine torque, the total
    load moment and both clutch speeds stay within 2 % of their range around
    their final values (None when they have not settled within the run).
    Metrics of quantities the plant's roles do not name are None.  A stall is
    listed in ``events`` (element ``engine``, mode ``stalled``) with the
    clutch events, in time order.
    """
    roles = plant_roles(res.plant)
    t = res.t
    lock = res.lockup_time(roles["lockup_clutch"]) if "lockup_clutch" in roles else None
    a, jerk = _series(res, roles, "acceleration"), _series(res, roles, "jerk")
    w1, v = _series(res, roles, "engine_speed"), _series(res, roles, "vehicle_speed")
    eb = energy_balance(res)
    slip_energy = float(eb["slip_energy_J"])
    t1 = jerk_window_end(res, lock)
    tw, jw = _window(t, jerk, t1)
    out: dict[str, Any] = {
        "lockup_time_s": lock,
        "reslip_time_s": reslip_time(res, roles.get("lockup_clutch"), lock),
        "equilibrium_time_s": _equilibrium(res, roles),
        "peak_abs_jerk_m_s3": _peak(jw),
        "rms_jerk_m_s3": _rms(tw, jw),
        "jerk_window_end_s": t1,
        "peak_abs_accel_m_s2": _peak(a),
        "accel_step_at_lockup_m_s2": None if a is None else abs(accel_step_at(res, lock, roles["acceleration"])),
        "slip_energy_J": slip_energy,
        "max_abs_dphi_rad": _peak(_series(res, roles, "twist")),
        "min_engine_speed_rpm": None if w1 is None else float(np.min(w1) / RPM),
        "energy_balance_rel_error": eb["rel_error"],
        # null for a plant without a torque converter: no converter, no converter heat (not 0 J of it)
        "converter_heat_J": float(eb["converter_heat_J"]) if res.plant.chain.converters else None,
        "time_to_speed_s": time_to_speed(res, roles),
        "peak_abs_clutch_torque_Nm": _peak(_series(res, roles, "clutch_torque")),
        "peak_traction_N": _peak(_series(res, roles, "traction_force")),
    }
    out.update(_passenger(res, roles, t1))
    extras = _vehicle_extras(res, roles)
    stall = extras.pop("stall_event")
    out.update(extras)
    out.update(_thermal(res, roles, slip_energy))
    events = sorted([*res.events, *([stall] if stall is not None else [])], key=lambda e: e.t)
    out.update({
        "final_speed_m_s": None if v is None else float(v[-1]),
        "min_vehicle_speed_m_s": None if v is None else float(np.min(v)),
        "events": [{"t_s": e.t, "element": e.element, "mode": e.mode} for e in events],
        "energy_balance_J": {k: val for k, val in eb.items() if k != "rel_error"},
    })
    return out
