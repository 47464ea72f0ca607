"""``dmu-control optimize SCENARIO [--device {lamellar,converter}] [--gear G] [--N N] [--w-jerk W] [--w-energy W]
[--t-max S] --out DIR``."""

from __future__ import annotations

import argparse

from dmu_control.cli._common import (
    add_scenario_arg,
    bad_cli,
    bounded_int,
    check_out,
    load_scenario,
    nonneg_float,
    positive_float,
    progress,
)
from dmu_control.core.limits import MAX_ENGAGEMENT_TIME_S, MAX_OCP_INTERVALS

ORDER = 40


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("optimize", help="optimal clutch-pressure schedule (CasADi OCP), replay-validated: "
                                        "schedule.csv, schedule.json, figures")
    add_scenario_arg(p)
    p.add_argument("--gear", type=int, default=None, help="gear (1-based; default the scenario's)")
    p.add_argument("--N", type=bounded_int("--N", 6, MAX_OCP_INTERVALS), default=None, metavar="N",
                   help="control intervals of the slip phase (default optimization.intervals)")
    p.add_argument("--w-jerk", type=nonneg_float("--w-jerk"), default=None,
                   help="weight of the jerk^2 integral, per m^2/s^5 (default optimization.w_jerk)")
    p.add_argument("--w-energy", type=nonneg_float("--w-energy"), default=None,
                   help="weight of the slip energy, per kJ (default optimization.w_energy)")
    p.add_argument("--w-time", type=nonneg_float("--w-time"), default=None,
                   help="weight of the engagement time, per s (default optimization.w_time)")
    p.add_argument("--t-max", type=positive_float("--t-max", MAX_ENGAGEMENT_TIME_S), default=None,
                   help="longest engagement time T_max, s (default optimization.t_max)")
    p.add_argument("--solver", choices=("ipopt", "fatrop"), default=None,
                   help="NLP solver (default optimization.solver)")
    p.add_argument("--device", choices=("lamellar", "converter"), default=None,
                   help="the clutch engaged: the lamellar launch clutch or the bridge clutch of a "
                        "torque-converter drive (needs a [converter] section; --t-max then counts from the "
                        "bridge start); default: converter for a scenario with a [converter], else lamellar")
    p.add_argument("--bridge-start", type=positive_float("--bridge-start", MAX_ENGAGEMENT_TIME_S), default=None,
                   metavar="S", help="converter: start of the bridge engagement on the command clock, s (default "
                                     "where the [pressure] schedule leaves its initial value)")
    p.add_argument("--no-baseline", action="store_true", help="skip the best-linear-ramp grid search")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_out(args)
    from dmu_control.core.errors import InfeasibleDesign
    from dmu_control.core.output import csv_text, staged_output
    from dmu_control.design.baselines import best_ramp
    from dmu_control.design.ocp import optimize_schedule, weights_of
    from dmu_control.io.ocp_documents import schedule_document, trajectory_columns
    from dmu_control.model.schedule import to_csv_text
    from dmu_control.report.figures import save
    from dmu_control.report.ocp_figures import jerk_figure, pressure_figure, slip_power_figure, speeds_figure

    sc = load_scenario(args)
    if args.device is None:
        args.device = "converter" if sc.converter is not None else "lamellar"
    from dmu_control.design.converter_ocp import check_device

    check_device(sc, args.device)  # before any solve: one line, exit 2
    if args.device != "converter" and args.bridge_start is not None:
        raise bad_cli("--bridge-start", "only with --device converter")
    w = weights_of(sc, args.w_jerk, args.w_energy, args.w_time)
    progress(args, f"optimising {sc.name} ({args.device}), gear {args.gear or sc.gearbox.gear} ({w.as_dict()})")
    opt = optimize_schedule(sc, args.gear, N=args.N, weights=w, t_max=args.t_max, solver=args.solver,
                            device=args.device, bridge_start=args.bridge_start)
    st = opt.stats
    progress(args, f"{st['solver']}: {st['status']}, {st['iterations']} iterations, "
             f"{st['solve_time_s']:.2f} s; replay confirms (slip energy within "
             f"{100 * opt.validation['slip_energy_rel_error']:.3f} %, lock-up within "
             f"{1e3 * abs(opt.validation['lockup_time_error_s']):.1f} ms)")
    ramp, ramp_note = None, None
    if not args.no_baseline and args.device == "lamellar":  # the ramp grid designs the lamellar launch
        progress(args, "grid search for the best linear ramp")
        try:
            ramp = best_ramp(sc, args.gear, t_max=args.t_max)
        except InfeasibleDesign as exc:  # the optimum stands; only its reference is missing
            ramp_note = str(exc)
            progress(args, f"no baseline: {exc}")
    doc = schedule_document(opt, sc, ramp, baseline_note=ramp_note)
    with staged_output(args.out, "optimize") as out:
        out.write_text("schedule.csv", to_csv_text(opt.schedule))
        out.write_json("schedule.json", doc)
        out.write_text("trajectory.csv", csv_text(trajectory_columns(opt)))
        save(pressure_figure(opt, ramp), out.path("pressure"))
        save(speeds_figure(opt, ramp), out.path("speeds"))
        save(jerk_figure(opt, ramp), out.path("jerk"))
        save(slip_power_figure(opt, ramp), out.path("slip_power"))
    # the converter's replay runs the whole launch from t = 0: its jerk is judged over the bridge engagement
    jerk = (doc["bridge"]["optimum"]["peak_abs_jerk_m_s3"] if args.device == "converter"
            else opt.replay["peak_abs_jerk_m_s3"])
    what = "peak passenger |jerk| of the bridge engagement" if args.device == "converter" else "peak |jerk|"
    msg = (f"wrote {args.out}/schedule.csv, schedule.json, trajectory.csv and figures; lock-up at "
           f"{opt.replay['engagement_time_s']:.3f} s, {what} {jerk:.3f} m/s^3, "
           f"slip energy {opt.replay['slip_energy_J'] / 1e3:.1f} kJ")
    if args.device == "converter":
        b = doc["bridge"]["scenario_schedule"]
        msg += (f" (the scenario's bridge schedule: lock-up at {b['lockup_time_s']:.3f} s, "
                f"{b['peak_abs_jerk_m_s3']:.3f} m/s^3 passenger jerk, {b['slip_energy_J'] / 1e3:.1f} kJ; "
                f"cost ratio {doc['bridge']['cost_ratio']:.3f})")
    if ramp is not None:
        msg += (f" (best ramp: {ramp.metrics_summary['peak_abs_jerk_m_s3']:.3f} m/s^3, "
                f"{ramp.metrics_summary['slip_energy_J'] / 1e3:.1f} kJ)")
    elif ramp_note is not None:
        msg += " (no linear ramp of the grid meets the limits: no baseline)"
    progress(args, msg)
    return 0
