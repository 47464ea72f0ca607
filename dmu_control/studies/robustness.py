"""Uncertainty studies: a pressure schedule (open loop) and the slip controller (closed loop) over a fleet.

Sampled parameters (one row of ``samples.csv`` each), uniform unless noted:

========================  ===========================================  ==========================
column                    what                                         default range
========================  ===========================================  ==========================
``mass_kg``               vehicle mass (Davis A and adhesion mass      0.833 .. 1.167 x nominal
                          scale with it)                               (40 .. 56 t for 48 t)
``mu_factor``             friction coefficient factor                  0.75 .. 1.25
``mu_slope_factor``       factor on the mu(slip) table's rise           0 .. 1.5
``engine_torque_factor``  factor on the full-load torque curve         0.9 .. 1.1
``lag_factor``            hydraulic time constant factor (log-uniform) 0.5 .. 2
``grade``                 track grade, rise/run (uphill positive)      0 .. 0.04 (branch lines
                                                                       reach 25..40 per mille)
``kiss_error_bar``        actual minus nominal kiss point, bar         -0.3 .. +0.3
                          (``clutch.kiss_pressure_error``: the control
                          unit's adaptation error)
``dead_time_s``           hydraulic dead time, s                       0 .. 0.03
========================  ===========================================  ==========================

Draws come from ``numpy.random.default_rng(seed)`` as one ``(N, 7)`` block of
uniforms, row by row, so sample ``i`` is the same whatever ``N`` is and the
same seed gives a byte-identical ``samples.csv``; the dead time comes from a
second stream, ``default_rng([seed, 1])``, so the first seven columns are those
of a study without it.

Each sample is simulated on the same compiled plant under each controller
(``--controllers``, default all three): *open* (the schedule, sampled and held
by the 10 ms ECU), *pi* (the slip controller
:class:`~dmu_control.closedloop.control_loop.SlipController`, whose feedforward
is learned once on the nominal scenario; its columns and summary keys keep the
name ``closed``, and ``summary.json`` lists it as ``loops.pi`` too) and *nmpc*
(:class:`~dmu_control.closedloop.nmpc.NmpcController`: model-predictive control
with an extended Kalman filter on noisy, quantised speed sensors, built from
the nominal car).  A fourth, opt-in loop, *oracle*, is the offline design
with perfect knowledge: the optimal schedule of *the sampled car itself*
(:func:`~dmu_control.design.ocp.optimize_schedule` on the sampled scenario,
pressure only, knowing mass, grade, friction, kiss point, lag and dead
time), played by the same ECU.  Where the optimiser finds no schedule within
its *design* limits (``InfeasibleDesign``: the stall margin, the governor's
torque reserve, ``t_max`` and the thermal limit), its failure is
``infeasible``.  Those limits are stricter than the failure criteria below
(a stall is judged at the stall speed itself, not at stall + margin), so
the oracle is not an upper bound on what a controller can reach: a
feedback loop may launch a car the offline design refuses.  Failure
criteria per run:

* ``no_lockup``: the clutch has not locked by ``t_max`` (default the
  design's longest engagement time ``optimization.t_max``, 6 s unless the
  scenario says otherwise);
* ``stall``: the engine stalled (:func:`~dmu_control.sim.metrics.stall_event`:
  its speed fell below ``engine.stall_speed``);
* ``jerk``: the passengers' filtered peak |jerk| during the engagement (t = 0
  to lock-up + ``window`` s, default 0.25 s, which covers the lock-up
  transient; the carbody acceleration averaged over
  ``comfort.jerk_filter_window``, differentiated) exceeds ``jerk_fail_factor``
  x ``comfort.jerk_limit`` (default 1: judged on the passenger, the comfort
  limit itself; the drivetrain's ringing no longer inflates it).  The
  unfiltered passenger peak over the limit is reported as
  ``comfort_jerk_exceeded``;
* ``adhesion``: the traction force exceeds the adhesion of the rail condition
  (``adhesion_utilisation`` > 1, the wheels would spin);
* ``thermal``: the plate temperature or its rise, the slip energy or the
  specific slip energy / power exceed the clutch's limits
  (:func:`~dmu_control.studies.compare.limit_reasons`);
* ``infeasible`` (oracle only): the optimiser finds no schedule within its design limits for this car.

A run is a ``success`` when it fails none of these and the passengers' peak
|acceleration| is within ``comfort.accel_limit`` too (every comfort limit).
"""

from __future__ import annotations

import dataclasses as dc
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dmu_control.closedloop.control_loop import (
    ControllerDesign,
    SchedulePlayer,
    closed_loop_simulator,
    learn_feedforward,
    make_controller,
    run_closed_loop,
)
from dmu_control.closedloop.nmpc import (
    EngagementReference,
    NmpcController,
    NmpcSettings,
    make_nmpc,
    nominal_reference,
    reference_t_max,
)
from dmu_control.config.provenance import portable_path
from dmu_control.config.scenario import Optimization, Scenario
from dmu_control.core.errors import InfeasibleDesign
from dmu_control.core.units import BAR, RPM
from dmu_control.model.powertrain import build_drive, default_schedule
from dmu_control.model.resistance import adhesion_limit
from dmu_control.model.schedule import PressureSchedule
from dmu_control.sim.metrics import compute_metrics, filtered_jerk
from dmu_control.sim.simulate import SimulationResult, Simulator
from dmu_control.studies.compare import limit_reasons

#: Columns of the sampled parameters in ``samples.csv`` (in order).
PARAM_COLUMNS: tuple[str, ...] = ("mass_kg", "mu_factor", "mu_slope_factor", "engine_torque_factor",
                                  "lag_factor", "grade", "kiss_error_bar", "dead_time_s")
#: Per-loop metric columns (prefixed ``open_`` / ``closed_`` in ``samples.csv``).
METRIC_COLUMNS: tuple[str, ...] = ("lockup_time_s", "passenger_filtered_peak_abs_jerk_m_s3",
                                   "passenger_peak_abs_accel_m_s2", "peak_abs_jerk_m_s3", "peak_abs_accel_m_s2",
                                   "min_engine_speed_rpm", "slip_energy_J", "clutch_temperature_rise_K",
                                   "adhesion_utilisation", "failed", "failure", "success")
#: Failure criteria, in the order they are listed in a ``failure`` cell.
FAILURES: tuple[str, ...] = ("no_lockup", "stall", "jerk", "adhesion", "thermal", "infeasible")
#: Loops compared by default: ``open`` (the schedule, sampled and held by the ECU), ``closed`` (the PI slip
#: controller) and ``nmpc``.  ``schedule`` (the continuous schedule, no ECU) is the cheapest evaluation, used
#: by the benchmark.
LOOPS: tuple[str, ...] = ("open", "closed", "nmpc")
#: Controller names (``--controllers``) and their loop keys (``oracle``: opt-in, see the module docstring).
CONTROLLERS: dict[str, str] = {"open": "open", "pi": "closed", "nmpc": "nmpc", "oracle": "oracle"}


def loops_of(controllers: Sequence[str]) -> tuple[str, ...]:
    """The loop keys of controller names (:data:`CONTROLLERS`), in the order given, without repeats."""
    out: list[str] = []
    for c in controllers:
        if c not in CONTROLLERS:
            raise ValueError(f"unknown controller {c!r} (use {', '.join(CONTROLLERS)})")
        if CONTROLLERS[c] not in out:
            out.append(CONTROLLERS[c])
    return tuple(out)


@dataclass(frozen=True)
class Uncertainty:
    """Ranges of the sampled parameters (see the module docstring)."""

    mass_factor: tuple[float, float] = (40.0 / 48.0, 56.0 / 48.0)
    mu_factor: tuple[float, float] = (0.75, 1.25)
    mu_slope_factor: tuple[float, float] = (0.0, 1.5)
    engine_torque_factor: tuple[float, float] = (0.9, 1.1)
    lag_factor: tuple[float, float] = (0.5, 2.0)
    grade: tuple[float, float] = (0.0, 0.04)
    kiss_error_bar: tuple[float, float] = (-0.3, 0.3)
    dead_time: tuple[float, float] = (0.0, 0.03)


@dataclass(frozen=True)
class Criteria:
    """Failure criteria; ``None`` fields take their scenario-derived defaults."""

    t_max: float | None = None
    window: float = 0.25
    jerk_fail_factor: float = 1.0

    def t_max_of(self, sc: Scenario) -> float:
        """T_max: given, else the design's longest engagement time ``optimization.t_max``."""
        if self.t_max is not None:
            return self.t_max
        return float((sc.optimization or Optimization()).t_max)


def draw_samples(sc: Scenario, n: int, seed: int, spec: Uncertainty = Uncertainty()) -> list[dict[str, float]]:
    """``n`` parameter samples (dicts keyed by :data:`PARAM_COLUMNS`), reproducible by ``seed``."""
    if n < 0:
        raise ValueError("the number of samples must be >= 0")
    u = np.random.default_rng(seed).random((n, 7))
    u_dead = np.random.default_rng([seed, 1]).random(n)
    m0 = sc.vehicle.mass

    def lin(x: float, r: tuple[float, float]) -> float:
        # plain floats: numpy scalars reaching CasADi expressions take numpy's slow ufunc dispatch
        return float(r[0] + (r[1] - r[0]) * float(x))

    out = []
    for row, u_d in zip(u, u_dead, strict=True):
        out.append({
            "mass_kg": m0 * lin(row[0], spec.mass_factor),
            "mu_factor": lin(row[1], spec.mu_factor),
            "mu_slope_factor": lin(row[2], spec.mu_slope_factor),
            "engine_torque_factor": lin(row[3], spec.engine_torque_factor),
            "lag_factor": float(math.exp(lin(row[4], (math.log(spec.lag_factor[0]),
                                                      math.log(spec.lag_factor[1]))))),
            "grade": lin(row[5], spec.grade),
            "kiss_error_bar": lin(row[6], spec.kiss_error_bar),
            "dead_time_s": lin(u_d, spec.dead_time),
        })
    return out


def apply_sample(sc: Scenario, s: dict[str, float]) -> Scenario:
    """The scenario of one sampled vehicle (the nominal one is not changed)."""
    v, cl, e, h = sc.vehicle, sc.clutch, sc.engine, sc.hydraulics
    k = s["mass_kg"] / v.mass
    v = dc.replace(v, mass=s["mass_kg"], davis_a=v.davis_a * k, adhesion_mass=v.adhesion_mass * k,
                   grade=s["grade"])
    if cl is not None:
        slope = s["mu_slope_factor"]
        cl = dc.replace(cl, friction_coefficient=cl.friction_coefficient * s["mu_factor"],
                        mu_factor=tuple(1.0 + (f - 1.0) * slope for f in cl.mu_factor),
                        kiss_pressure_error=cl.kiss_pressure_error + s.get("kiss_error_bar", 0.0) * BAR)
    e = dc.replace(e, full_load_torque=tuple(m * s["engine_torque_factor"] for m in e.full_load_torque))
    h = dc.replace(h, time_constant=h.time_constant * s["lag_factor"], dead_time=s.get("dead_time_s", h.dead_time))
    return dc.replace(sc, vehicle=v, clutch=cl, engine=e, hydraulics=h)


def engagement_metrics(res: SimulationResult, sc: Scenario, criteria: Criteria = Criteria()) -> dict[str, Any]:
    """Metrics of one run and its failures (keys :data:`METRIC_COLUMNS` + ``comfort_jerk_exceeded``).

    ``sc`` supplies the limits (the *sampled* scenario: stall speed and
    thermal data are the car's own).
    """
    m = compute_metrics(res)
    t_max = criteria.t_max_of(sc)
    lock = m["lockup_time_s"]
    if lock is not None and lock > t_max:
        lock_ok = False
    else:
        lock_ok = lock is not None
    t_win = (lock + criteria.window) if lock is not None else float(res.t[-1])
    w = res.t <= t_win + 1e-12
    jerk = float(np.max(np.abs(res.y["jerk"][w])))
    a_p = res.y["a_passenger"]
    jerk_f = float(np.max(np.abs(filtered_jerk(res.t, a_p, sc.comfort.jerk_filter_window)[w])))
    jerk_p = float(np.max(np.abs(res.y["jerk_passenger"][w])))
    n_min = float(np.min(res.y["n1"]))
    adh = adhesion_limit(sc.vehicle, res.y["v"])  # the sampled car's rail condition and adhesion mass
    m["adhesion_utilisation"] = float(np.max(np.abs(res.y["F_traction"]) / adh)) if np.all(np.isfinite(adh)) else 0.0
    w_stall = sc.engine.stall_speed
    if not m["stalled"] and n_min < w_stall:  # limits of ``sc`` stricter than the simulated plant's
        k = int(np.argmax(res.y["n1"] < w_stall))
        m.update(stalled=True, stall_time_s=float(res.t[k]), stall_level_rpm=w_stall / RPM)
    limits = limit_reasons(m, sc)
    fails = []
    if not lock_ok:
        fails.append("no_lockup")
    if limits["stall"]:
        fails.append("stall")
    if jerk_f > criteria.jerk_fail_factor * sc.comfort.jerk_limit:
        fails.append("jerk")
    if limits["adhesion"]:
        fails.append("adhesion")
    if limits["thermal"]:
        fails.append("thermal")
    return {
        "lockup_time_s": lock,
        "passenger_filtered_peak_abs_jerk_m_s3": jerk_f,
        "passenger_peak_abs_accel_m_s2": float(np.max(np.abs(a_p[w]))),
        "peak_abs_jerk_m_s3": jerk,
        "peak_abs_accel_m_s2": float(np.max(np.abs(res.y["a"][w]))),
        "min_engine_speed_rpm": n_min / RPM,
        "slip_energy_J": m["slip_energy_J"],
        "clutch_temperature_rise_K": m["clutch_temperature_rise_K"],
        "adhesion_utilisation": m["adhesion_utilisation"],
        "failed": bool(fails),
        "failure": ";".join(fails),
        "success": not fails and (sc.comfort is None or float(np.max(np.abs(a_p[w]))) <= sc.comfort.accel_limit),
        "comfort_jerk_exceeded": jerk_p > sc.comfort.jerk_limit,
    }


#: Integrator tolerance of study runs: lock-up times agree with 1e-10 runs to ~2e-5 s.
STUDY_RTOL = 1e-6
#: Output step of study runs, s (the peak jerk of the ~19 Hz lock-up ringing is resolved to < 1 %).
STUDY_OUTPUT_STEP = 0.002


@dataclass(frozen=True)
class StudySetup:
    """Everything a worker needs to evaluate samples (picklable, built once in the parent)."""

    scenario: Scenario
    schedule: PressureSchedule
    feedforward: PressureSchedule
    design: ControllerDesign = field(default_factory=ControllerDesign)
    criteria: Criteria = field(default_factory=Criteria)
    loops: tuple[str, ...] = LOOPS
    rtol: float = STUDY_RTOL
    output_step: float = STUDY_OUTPUT_STEP
    nmpc_reference: EngagementReference | None = None
    nmpc_settings: NmpcSettings = field(default_factory=NmpcSettings)

    def t_end(self, sc: Scenario) -> float:
        """Simulated time: up to ``t_max`` plus the jerk window (nothing later is judged)."""
        return self.criteria.t_max_of(sc) + self.criteria.window


def setup_study(sc: Scenario, schedule: PressureSchedule, *, design: ControllerDesign | None = None,
                criteria: Criteria | None = None, loops: Sequence[str] = LOOPS, rtol: float = STUDY_RTOL,
                output_step: float = STUDY_OUTPUT_STEP) -> StudySetup:
    """Learn the feedforward on the nominal scenario (only when the closed loop is evaluated)."""
    design = design or ControllerDesign()
    criteria = criteria or Criteria()
    ff = (learn_feedforward(sc, schedule, design, rtol=rtol, output_step=output_step)
          if "closed" in loops else schedule)
    nmpc = NmpcSettings()
    ref = (nominal_reference(sc, nmpc.s_end, reference_t_max(sc, nmpc), nmpc.coordinate_engine)[0]
           if "nmpc" in loops else None)
    return StudySetup(sc, schedule, ff, design, criteria, tuple(loops), rtol, output_step, ref)


_NMPC: dict[tuple[str, float], NmpcController] = {}


def _nmpc_of(setup: StudySetup, sample: int, car: Scenario) -> NmpcController:
    """The study's NMPC (built once per process from the nominal car; its sensor noise seeded by the sample,
    the sampled car's mass and grade known to it)."""
    assert setup.nmpc_reference is not None
    key = (setup.scenario.name, setup.nmpc_reference.lockup_time)
    ctrl = _NMPC.get(key)
    if ctrl is None:
        ctrl = _NMPC[key] = make_nmpc(setup.scenario, settings=setup.nmpc_settings, reference=setup.nmpc_reference)
    est = ctrl.estimator
    est.sensors = dc.replace(est.sensors, seed=sample)
    est.forget()  # every sampled car is a new one
    ctrl.know_car(car)
    return ctrl


def oracle_schedule(sc: Scenario) -> PressureSchedule:
    """The optimal pressure-only schedule of the car ``sc`` (perfect knowledge), not replay-validated: the
    study judges its run.

    Raises
    ------
    InfeasibleDesign
        When no schedule meets the limits on this car.
    """
    from dmu_control.design.ocp import optimize_schedule

    o = sc.optimization or Optimization()
    own = dc.replace(sc, optimization=dc.replace(o, coordinate_engine=False))  # the ECU plays the pressure only
    # compiled=False: each sampled car is new code, a compile would cost more than the VM's slower solve
    return optimize_schedule(own, compiled=False, advise=False, validate=False).schedule


def evaluate_sample(setup: StudySetup, sample: dict[str, float], index: int = 0) -> dict[str, Any]:
    """One row of ``samples.csv``: the parameters and each loop's metrics.

    Both loops run on the same compiled plant (built once per sample).  A run
    that raises is recorded as failed with the error text in ``failure``.
    """
    sc = apply_sample(setup.scenario, sample)
    row: dict[str, Any] = dict(sample)
    ecu = [loop for loop in setup.loops if loop != "schedule"]
    sim = (closed_loop_simulator(sc, rtol=setup.rtol, sample_time=setup.design.sample_time,
                                 output_step=setup.output_step) if ecu else None)
    t_end = setup.t_end(sc)
    ctrls: dict[str, Callable[[], Any]] = {
        "open": lambda: SchedulePlayer(setup.schedule, setup.design.sample_time, sc.hydraulics.dead_time),
        # the controller knows only the nominal car
        "closed": lambda: make_controller(setup.scenario, setup.schedule, setup.design, setup.feedforward),
        "nmpc": lambda: _nmpc_of(setup, index, sc),
        "oracle": lambda: SchedulePlayer(oracle_schedule(sc), setup.design.sample_time, sc.hydraulics.dead_time),
    }
    for loop in setup.loops:
        try:
            if loop == "schedule":  # the continuous schedule, no ECU: the cheapest evaluation
                res = Simulator(build_drive(sc, "lamellar", schedule=setup.schedule), rtol=setup.rtol,
                                output_step=setup.output_step, adaptive=False).run(t_end)
            else:
                res = run_closed_loop(sim, ctrls[loop](), t_end)
            m = engagement_metrics(res, sc, setup.criteria)
        except InfeasibleDesign:  # the oracle: no schedule within the optimiser's design limits for this car
            m = dict.fromkeys(METRIC_COLUMNS)
            m.update(failed=True, failure="infeasible", success=False, comfort_jerk_exceeded=None)
        except Exception as exc:  # noqa: BLE001 - recorded, not fatal: one sample must not end a study
            m = dict.fromkeys(METRIC_COLUMNS)
            m.update(failed=True, failure=f"error: {type(exc).__name__}: {exc}".replace("\n", " "),
                     comfort_jerk_exceeded=None)
        for k in (*METRIC_COLUMNS, "comfort_jerk_exceeded"):
            row[f"{loop}_{k}"] = m[k]
    return row


def _evaluate_indexed(args: tuple[StudySetup, dict[str, float], int]) -> dict[str, Any]:
    return evaluate_sample(*args)


def evaluate_samples(setup: StudySetup, samples: Sequence[dict[str, float]], *, workers: int = 1,
                     scheduler: str | None = None,
                     progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """Rows for ``samples`` (in order), on ``workers`` processes or a Dask cluster."""
    from dmu_control.studies.study import parallel_map

    rows = parallel_map(_evaluate_indexed, [(setup, s, i) for i, s in enumerate(samples)], workers=workers,
                        scheduler=scheduler, progress=progress)
    out = []
    for i, r in enumerate(rows):
        out.append({"sample": i, **r})
    return out


def sample_columns(loops: Sequence[str] = LOOPS) -> list[str]:
    """Column order of ``samples.csv``."""
    cols = ["sample", *PARAM_COLUMNS]
    for loop in loops:
        cols += [f"{loop}_{k}" for k in (*METRIC_COLUMNS, "comfort_jerk_exceeded")]
    return cols


def _stats(x: Sequence[float | None]) -> dict[str, Any]:
    v = np.array([float(a) for a in x if a is not None and math.isfinite(float(a))])
    if not v.size:
        return {"n": 0, "mean": None, "std": None, "min": None, "p05": None, "median": None, "p95": None,
                "max": None}
    return {"n": int(v.size), "mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
            "min": float(v.min()), "p05": float(np.percentile(v, 5)), "median": float(np.median(v)),
            "p95": float(np.percentile(v, 95)), "max": float(v.max())}


def summarize(rows: Sequence[dict[str, Any]], loops: Sequence[str] | None = None) -> dict[str, Any]:
    """Summary statistics, failure and success rates and the comparison of the loops (default: those the rows
    hold)."""
    n = len(rows)
    if loops is None:
        loops = [lp for lp in (*LOOPS, "oracle", "schedule") if not rows or f"{lp}_failed" in rows[0]]
    out: dict[str, Any] = {"n_samples": n, "loops": {}}
    for loop in loops:
        fails = [str(r[f"{loop}_failure"] or "") for r in rows]
        rates = {c: (sum(c in f.split(";") for f in fails) / n if n else None) for c in FAILURES}
        rates["error"] = sum(f.startswith("error") for f in fails) / n if n else None
        comfort = [r[f"{loop}_comfort_jerk_exceeded"] for r in rows]
        out["loops"][loop] = {
            "failure_rate": (sum(bool(r[f"{loop}_failed"]) for r in rows) / n) if n else None,
            "success_rate": (sum(bool(r.get(f"{loop}_success")) for r in rows) / n) if n else None,
            "failure_rates": rates,
            "comfort_jerk_exceeded_rate": (sum(bool(c) for c in comfort) / n) if n else None,
            "statistics": {k: _stats([r[f"{loop}_{k}"] for r in rows])
                           for k in METRIC_COLUMNS if k not in ("failed", "failure")},
        }
    if "open" in loops and "closed" in loops and n:
        o, c = out["loops"]["open"], out["loops"]["closed"]

        def spread(d: dict[str, Any], k: str) -> float | None:
            s = d["statistics"][k]
            return None if s["p95"] is None else s["p95"] - s["p05"]

        cmp: dict[str, Any] = {
            "failure_rate_open": o["failure_rate"], "failure_rate_closed": c["failure_rate"],
        }
        for k in ("lockup_time_s", "peak_abs_jerk_m_s3", "passenger_filtered_peak_abs_jerk_m_s3"):
            cmp[f"{k}_std_open"] = o["statistics"][k]["std"]
            cmp[f"{k}_std_closed"] = c["statistics"][k]["std"]
            cmp[f"{k}_p05_p95_open"] = spread(o, k)
            cmp[f"{k}_p05_p95_closed"] = spread(c, k)
        cmp["closed_loop_better"] = bool(
            c["failure_rate"] <= o["failure_rate"]
            and all((cmp[f"{k}_std_closed"] or 0.0) < (cmp[f"{k}_std_open"] or math.inf)
                    for k in ("lockup_time_s", "passenger_filtered_peak_abs_jerk_m_s3")))
        out["comparison"] = cmp
    if "closed" in out["loops"]:
        out["loops"]["pi"] = out["loops"]["closed"]  # the controller's name (``--controllers pi``)
    if n:
        cmp = out.setdefault("comparison", {})
        cmp.update({f"success_rate_{name}": out["loops"][loop]["success_rate"] for name, loop in CONTROLLERS.items()
                    if loop in out["loops"]})
        if "oracle" in out["loops"]:
            # the controllers on the cars the offline design with perfect knowledge launches within every limit
            ok = [r for r in rows if r.get("oracle_success")]
            cmp["oracle_feasible_rate"] = sum(r["oracle_failure"] != "infeasible" for r in rows) / n
            for name, loop in CONTROLLERS.items():
                if loop in out["loops"] and loop != "oracle":
                    cmp[f"success_rate_{name}_where_oracle_succeeds"] = (
                        sum(bool(r.get(f"{loop}_success")) for r in ok) / len(ok) if ok else None)
    return out


def resolve_schedule(sc: Scenario, path: str | None = None) -> tuple[PressureSchedule, str]:
    """The schedule to study and where it came from.

    ``path``: that CSV; else the scenario's optimum from
    :func:`dmu_control.design.ocp.optimize_schedule` when that module is available
    and solves; else the scenario's ``[pressure]`` schedule.
    """
    from dmu_control.model.schedule import read_csv

    if path:
        return read_csv(path, sc.clutch.max_pressure if sc.clutch else None), f"file:{portable_path(path)}"
    try:
        from dmu_control.design.ocp import optimize_schedule  # optional: the optimal-schedule module
    except ImportError:
        return default_schedule(sc), "scenario [pressure] (dmu_control.design.ocp not available)"
    try:
        return optimize_schedule(sc).schedule, "optimal (dmu_control.design.ocp.optimize_schedule)"
    except Exception as exc:  # noqa: BLE001 - fall back, and say so in summary.json
        return default_schedule(sc), f"scenario [pressure] (optimisation failed: {type(exc).__name__}: {exc})"
