"""Report sections of the optimal pressure schedule, its Pareto front and the solver statistics."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from dmu_control.config.scenario import Scenario
from dmu_control.core.errors import InfeasibleDesign
from dmu_control.core.output import ProgressBar, Staging, csv_text
from dmu_control.design.baselines import best_ramp
from dmu_control.design.ocp import SUMMARY_KEYS, optimize_schedule
from dmu_control.design.pareto import pareto_study
from dmu_control.io.ocp_documents import PARETO_COLUMNS, pareto_rows, schedule_document
from dmu_control.model.schedule import PressureSchedule, to_csv_text
from dmu_control.report.document import Figure, Para, Section, Table
from dmu_control.report.ocp_figures import front_figure, jerk_figure, pressure_figure, slip_power_figure, speeds_figure

FigSaver = Callable[[Staging, Any, str], str]

def _kj(v: float | None) -> float | None:
    return None if v is None else v / 1e3


_LABELS = {
    "engagement_time_s": ("engagement (lock-up) time", "s", "{:.3f}"),
    "slip_energy_J": ("slip energy", "J", "{:.0f}"),
    "peak_abs_jerk_m_s3": ("peak |jerk|", "m/s³", "{:.3f}"),
    "rms_jerk_m_s3": ("RMS jerk", "m/s³", "{:.3f}"),
    "accel_step_at_lockup_m_s2": ("acceleration step at lock-up", "m/s²", "{:.4f}"),
    "min_engine_speed_rpm": ("minimum engine speed", "rpm", "{:.0f}"),
    "adhesion_utilisation": ("adhesion utilisation", "1", "{:.3f}"),
    "clutch_temperature_rise_K": ("clutch temperature rise", "K", "{:.2f}"),
}


def _f(v: Any, fmt: str) -> str:
    return "—" if v is None else fmt.format(v)


def sections(st: Staging, sc: Scenario, gear: int, settings: Any, save: FigSaver, log: Callable[[str], None],
             *, show_bar: bool = True) -> tuple[list[Section], PressureSchedule | None, PressureSchedule]:
    """Optimal schedule (with replay check and baselines), Pareto front and solver statistics.

    Returns the sections, the best linear ramp (``None`` when no ramp of the
    grid meets the limits: the optimum is reported without it) and the
    optimal schedule (the comfort comparison replays both).
    """
    log("  best linear ramp (grid search)")
    try:
        ramp, no_ramp = best_ramp(sc, gear), None
    except InfeasibleDesign as exc:  # e.g. on a grade every ramp lugs the engine; the optimum may not
        ramp, no_ramp = None, str(exc)
        log(f"  no baseline: {exc}")
    base = ramp.metrics_summary if ramp is not None else {}
    log("  optimal-control problem")
    opt = optimize_schedule(sc, gear, N=settings.ocp_N, compiled=True)
    doc = schedule_document(opt, sc, ramp, baseline_note=no_ramp)
    st.write_text("schedule.csv", to_csv_text(opt.schedule))
    st.write_json("schedule.json", doc)

    sec = Section("Optimal pressure schedule", anchor="schedule")
    sec.add(Para("The slip phase is an optimal-control problem on the lamellar drive (the simulator's equations, "
                 "evaluated with CasADi symbols): control is the pressure-command rate; cost weighted ∫ jerk² dt "
                 "+ slip energy; limits 0 ≤ p ≤ p_max, |ṗ| ≤ ṗ_max, engine speed above the stall margin, slip ≥ 0, "
                 "traction within adhesion, slip energy limit, free engagement time ≤ T_max; it ends at lock-up "
                 "with equal accelerations on both clutch sides (no lurch), then the pressure rises to the static "
                 "safety margin. The exported schedule is replayed in the event-exact simulator; the replay must "
                 "agree on slip energy within 2 % and on the lock-up time within one interval."))
    rows = []
    for k in SUMMARY_KEYS:
        label, unit, fmt = _LABELS.get(k, (k, "", "{:.4g}"))
        rows.append([label, unit, _f(opt.metrics.get(k), fmt), _f(opt.replay.get(k), fmt),
                     _f(base.get(k), fmt)])
    sec.add(Table(["quantity", "unit", "OCP prediction", "replay (simulator)", "best linear ramp"], rows,
                  "Optimum predicted by the OCP, its event-exact replay, and the best linear ramp."))
    imp = doc.get("improvement_over_ramp") or {}
    against = (f"Replayed peak |jerk| is {_f(imp.get('peak_abs_jerk_ratio'), '{:.3f}')} × the best ramp's, slip "
               f"energy {_f(imp.get('slip_energy_ratio'), '{:.3f}')} ×." if ramp is not None
               else f"No baseline: {no_ramp}.")
    sec.add(Para(f"{against} Replay check: slip energy error "
                 f"{_f(opt.validation.get('slip_energy_rel_error'), '{:.2%}')}, lock-up time error "
                 f"{_f(opt.validation.get('lockup_time_error_s'), '{:.4f}')} s. Active constraints: "
                 f"{', '.join(opt.active_constraints) or 'none'}."))
    for name, fn, cap in (("schedule_pressure", pressure_figure, "Pressure command and actual pressure"),
                          ("schedule_speeds", speeds_figure, "Clutch input and output speeds"),
                          ("schedule_jerk", jerk_figure, "Vehicle jerk (from the model)"),
                          ("schedule_slip_power", slip_power_figure, "Clutch slip power")):
        path = save(st, fn(opt, ramp), name)
        sec.add(Figure(path, f"{cap}: optimal (replay, OCP nodes){' vs best linear ramp' if ramp else ''}.",
                       ["schedule.csv", "schedule.json"]))

    objs = ("jerk", "energy", "time")
    log(f"  Pareto front ({','.join(objs)}, about {settings.pareto_points} points)")
    # the same grid as the optimum; the bounds swept from the jerk optimum's values down to their least
    front = pareto_study(sc, objs, gear=gear, n_points=settings.pareto_points, N=opt.stats["N"],
                         progress=ProgressBar("Pareto points", quiet=not show_bar))
    pts = front.points
    prow = pareto_rows([p.schedule for p in pts], bounds=[p.bounds for p in pts])
    spans = {k: v.as_dict() for k, v in front.spans().items()}
    st.write_text("pareto.csv", csv_text({k: [r[k] for r in prow] for k in PARETO_COLUMNS}))
    st.write_json("pareto.json", {"objectives": list(objs), "method": "epsilon", "spans": spans,
                                  "anchors": front.anchors, "points": prow, "rejected": front.rejected,
                                  "dominated": pareto_rows([p.schedule for p in front.dominated],
                                                           bounds=[p.bounds for p in front.dominated]),
                                  "baseline_ramp": ramp.metrics_summary if ramp is not None else None,
                                  **({"baseline_ramp_note": no_ramp} if no_ramp else {})})
    par = Section("Pareto front: passenger jerk, slip energy and engagement time", anchor="pareto")
    path = save(st, front_figure(prow, objs, spans, ramp.metrics_summary if ramp is not None else None), "pareto")
    par.add(Figure(path, f"{len(prow)} efficient optima (N = {opt.stats['N']}; the passengers' RMS jerk minimised "
                   "with the engagement time and the slip energy bounded), each replay-validated, and the best "
                   "ramp; the axes start at zero.", ["pareto.csv", "pareto.json"]))
    par.add(Para("Span of each objective over the front: " + "; ".join(
        f"{k} {v['min']:.4g} .. {v['max']:.4g} {v['unit']} ({100 * v['span_rel']:.0f} %)" for k, v in spans.items())
        + "."))
    par.add(Table(["bound: engagement [s]", "bound: slip energy [kJ]", "replay engagement [s]",
                   "replay slip energy [kJ]", "replay passenger RMS jerk [m/s³]", "replay peak |jerk| [m/s³]"],
                  [[_f(r["bound_engagement_time_s"], "{:.3f}"), _f(_kj(r["bound_slip_energy_J"]), "{:.1f}"),
                    _f(r["replay_engagement_time_s"], "{:.3f}"), f"{r['replay_slip_energy_J'] / 1e3:.1f}",
                    f"{r['replay_passenger_rms_jerk_m_s3']:.3f}", f"{r['replay_passenger_peak_abs_jerk_m_s3']:.3f}"]
                   for r in prow]))
    if front.rejected:
        par.add(Para("Rejected points: " + "; ".join(f"{r['bounds']}: {r['reason']}" for r in front.rejected)))

    s = opt.stats
    stats = Section("Solver statistics", anchor="solver")
    stats.add(Table(["quantity", "value"], [
        ["solver", str(s["solver"])], ["status", str(s["status"])], ["intervals N (slip phase)", str(s["N"])],
        ["iterations", str(s["iterations"])], ["build time [s]", f"{s['build_time_s']:.3f}"],
        ["solve time [s]", f"{s['solve_time_s']:.3f}"], ["cost", f"{s['cost']:.6g}"],
        ["Pareto: total solve time [s]", f"{sum(r['solve_time_s'] for r in prow):.3f}"],
        ["Pareto: iterations per point", ", ".join(str(r["iterations"]) for r in prow)],
    ], "IPOPT (MUMPS) on the collocation NLP; Pareto points are warm-started from their neighbour."))
    return [sec, par, stats], (ramp.schedule if ramp is not None else None), opt.schedule
