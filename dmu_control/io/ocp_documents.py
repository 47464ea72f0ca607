"""What an optimal schedule exports: ``schedule.json``, ``trajectory.csv`` and ``pareto.csv`` content.

Library functions (the ``optimize`` / ``pareto`` commands and the report both
write these files), so the report does not depend on the CLI modules.
"""

from __future__ import annotations

import math
from typing import Any

from dmu_control.config.provenance import provenance
from dmu_control.core.units import BAR, RPM
from dmu_control.design.converter_ocp import bridge_comparison
from dmu_control.design.results import SUMMARY_KEYS


def schedule_document(opt: Any, sc: Any, ramp: Any = None, baseline_note: str | None = None) -> dict[str, Any]:
    """The ``schedule.json`` object (see docs/ocp.md); ``baseline_note``: why there is no baseline ramp."""
    st = opt.stats
    doc: dict[str, Any] = {
        "status": st["status"], "success": st["success"], "solver": st["solver"], "N": st["N"],
        "N_settle": st["N_settle"], "iterations": st["iterations"], "solve_time_s": st["solve_time_s"],
        "build_time_s": st["build_time_s"], "gear": opt.result.drive.gear,
    }
    for k in SUMMARY_KEYS:
        doc[k] = opt.metrics.get(k)
    doc["replay"] = dict(opt.replay)
    doc["validation"] = dict(opt.validation)
    if ramp is not None:
        doc["baseline_ramp"] = {**ramp.metrics_summary, "rate_bar_s": ramp.rate_Pa_s / BAR,
                                "offset_bar": ramp.offset_Pa / BAR}
        rp, re = ramp.metrics_summary["peak_abs_jerk_m_s3"], ramp.metrics_summary["slip_energy_J"]
        doc["improvement_over_ramp"] = {
            "peak_abs_jerk_ratio": opt.replay["peak_abs_jerk_m_s3"] / rp if rp else None,
            "rms_jerk_ratio": (opt.replay["rms_jerk_m_s3"] / ramp.metrics_summary["rms_jerk_m_s3"]
                               if ramp.metrics_summary["rms_jerk_m_s3"] else None),
            "slip_energy_ratio": opt.replay["slip_energy_J"] / re if re else None,
        }
    else:
        doc["baseline_ramp"] = None
        if baseline_note is not None:
            doc["baseline_ramp_note"] = baseline_note
    doc["device"] = st.get("device", "lamellar")
    if doc["device"] == "converter":
        doc["bridge"] = bridge_section(opt)
    doc["weights"] = opt.weights.as_dict()
    doc["cost"] = st["cost"]
    doc["cost_terms"] = st["cost_terms"]
    doc["solver_options"] = dict(st.get("solver_options", {}))
    doc["active_constraints"] = list(opt.active_constraints)
    lim = opt.limits
    doc["limits"] = {"t_max_s": lim.t_max, "settle_time_s": lim.settle_time,
                     "min_engine_speed_rpm": lim.min_engine_speed / RPM,
                     # null: no valve limit (the OCP then scales its rate by a full stroke in 50 ms)
                     "max_pressure_rate_bar_s": lim.pressure_rate / BAR if math.isfinite(lim.pressure_rate) else None,
                     "max_pressure_bar": lim.max_pressure / BAR,
                     "breakaway_pressure_bar": lim.breakaway_pressure / BAR,
                     "hold_pressure_bar": lim.hold_pressure / BAR}
    prov = provenance(sc)
    doc["scenario_hash"] = prov["scenario_hash"]
    doc["versions"] = prov["versions"]
    doc["provenance"] = prov
    return doc


def bridge_section(opt: Any) -> dict[str, Any]:
    """The converter device's ``schedule.json["bridge"]``: the bridge start, and the cost terms of the
    optimum and of the scenario's own ``[pressure]`` schedule measured alike on their event-exact
    replays over the bridge engagement (:func:`dmu_control.design.converter_ocp.replay_cost`)."""
    return bridge_comparison(opt)


def trajectory_columns(opt: Any) -> dict[str, Any]:
    """OCP node values as ``trajectory.csv`` columns."""
    tr = opt.trajectory
    return {"t_s": tr["t"], "phase": [int(v) for v in tr["phase"]], "p_cmd_bar": tr["p_cmd"] / BAR,
            "p_bar": tr["p"] / BAR, "n1_rpm": tr["w_engine"] / RPM, "slip_rad_s": tr["slip"],
            "v_m_s": tr["v"], "a_m_s2": tr["a"], "jerk_m_s3": tr["jerk"], "P_slip_W": tr["P_slip"],
            "Mc_Nm": tr["Mc"], "F_traction_N": tr["F_traction"]}


#: ``pareto.csv`` columns (see docs/ocp.md).
PARETO_COLUMNS: tuple[str, ...] = (
    "point", "w_jerk", "w_energy", "status", "iterations", "solve_time_s", "cost", "engagement_time_s",
    "ocp_slip_energy_J", "ocp_peak_abs_jerk_m_s3", "ocp_rms_jerk_m_s3", "replay_slip_energy_J",
    "replay_peak_abs_jerk_m_s3", "replay_rms_jerk_m_s3", "replay_accel_step_at_lockup_m_s2",
    "replay_min_engine_speed_rpm", "slip_energy_rel_error", "lockup_time_error_s",
    # the passengers' jerk (the OCP's jerk objective), the third weight and an epsilon front's bounds
    "replay_passenger_rms_jerk_m_s3", "replay_passenger_peak_abs_jerk_m_s3", "replay_engagement_time_s", "w_time",
    "bound_slip_energy_J", "bound_engagement_time_s",
)


def pareto_rows(front: list, weights: list[float] | None = None,
                bounds: list[dict[str, float]] | None = None) -> list[dict[str, Any]]:
    """One ``pareto.csv`` row per point: the schedules of a weight sweep
    (:func:`dmu_control.design.pareto.pareto_front`, with its ``w_energy`` values) or of an epsilon front
    (:func:`~dmu_control.design.pareto.pareto_study`, with each point's bounds ``{"energy": J, "time": s}``)."""
    rows = []
    weights = weights if weights is not None else [opt.weights.w_energy for opt in front]
    bounds = bounds if bounds is not None else [{} for _ in front]
    for i, (opt, we, b) in enumerate(zip(front, weights, bounds)):
        st, m, r, v = opt.stats, opt.metrics, opt.replay, opt.validation
        rows.append({
            "point": i, "w_jerk": opt.weights.w_jerk, "w_energy": we, "status": st["status"],
            "iterations": st["iterations"], "solve_time_s": st["solve_time_s"], "cost": st["cost"],
            "engagement_time_s": m["engagement_time_s"], "ocp_slip_energy_J": m["slip_energy_J"],
            "ocp_peak_abs_jerk_m_s3": m["peak_abs_jerk_m_s3"], "ocp_rms_jerk_m_s3": m["rms_jerk_m_s3"],
            "replay_slip_energy_J": r["slip_energy_J"], "replay_peak_abs_jerk_m_s3": r["peak_abs_jerk_m_s3"],
            "replay_rms_jerk_m_s3": r["rms_jerk_m_s3"],
            "replay_accel_step_at_lockup_m_s2": r["accel_step_at_lockup_m_s2"],
            "replay_min_engine_speed_rpm": r["min_engine_speed_rpm"],
            "slip_energy_rel_error": v["slip_energy_rel_error"], "lockup_time_error_s": v["lockup_time_error_s"],
            "replay_passenger_rms_jerk_m_s3": r["passenger_rms_jerk_m_s3"],
            "replay_passenger_peak_abs_jerk_m_s3": r["passenger_peak_abs_jerk_m_s3"],
            "replay_engagement_time_s": r["engagement_time_s"], "w_time": opt.weights.w_time,
            "bound_slip_energy_J": b.get("energy"), "bound_engagement_time_s": b.get("time"),
        })
    return rows
