"""``dmu-control pareto SCENARIO [--objectives jerk,energy,time] [--points K] [--t-max S] --out DIR``."""

from __future__ import annotations

import argparse
from typing import Any

from dmu_control.cli._common import add_scenario_arg, bounded_int, check_out, load_scenario, positive_float, progress
from dmu_control.core.limits import MAX_ENGAGEMENT_TIME_S, MAX_OCP_INTERVALS, MAX_PARETO_POINTS

ORDER = 41


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pareto", help="Pareto front of passenger jerk, slip energy and engagement time "
                                      "(epsilon-constraint, every point replay-validated): pareto.csv, "
                                      "pareto.json, figure")
    add_scenario_arg(p)
    p.add_argument("--objectives", default="jerk,energy", metavar="LIST",
                   help="two or three of jerk,energy,time (default jerk,energy); the first in that order is "
                        "minimised, the others are bounded and swept")
    p.add_argument("--method", choices=("epsilon", "weights"), default="epsilon",
                   help="epsilon: bounds swept evenly between their anchors (default); weights: the sweep of "
                        "w_energy at w_jerk = 1 (objectives jerk,energy only)")
    p.add_argument("--gear", type=int, default=None, help="gear (1-based; default the scenario's)")
    p.add_argument("--N", type=bounded_int("--N", 6, MAX_OCP_INTERVALS), default=None, metavar="N",
                   help="control intervals (default optimization.intervals)")
    p.add_argument("--points", type=bounded_int("--points", 2, MAX_PARETO_POINTS), default=12,
                   help="number of points (>= 10 recommended; three objectives: a grid of ceil(sqrt(K))^2; "
                        "default 12)")
    p.add_argument("--w-energy-min", type=positive_float("--w-energy-min"), default=1e-3,
                   help="--method weights: smallest slip-energy weight (w_jerk = 1; default 1e-3)")
    p.add_argument("--w-energy-max", type=positive_float("--w-energy-max"), default=0.1,
                   help="--method weights: largest slip-energy weight (default 0.1)")
    p.add_argument("--t-max", type=positive_float("--t-max", MAX_ENGAGEMENT_TIME_S), default=None,
                   help="longest engagement time, s (the upper end of a time sweep)")
    p.add_argument("--no-baseline", action="store_true", help="skip the best-linear-ramp reference point")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar or messages")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_out(args)
    from dmu_control.core.errors import InputError
    from dmu_control.design.pareto import parse_objectives

    objectives = parse_objectives(args.objectives)
    if args.method == "weights":
        if objectives != ("jerk", "energy"):
            raise InputError("command line", "--method", "weights sweeps jerk against slip energy only "
                                                         "(use --objectives jerk,energy or --method epsilon)")
        if args.w_energy_max <= args.w_energy_min:
            raise InputError("command line", "--w-energy-max", "must exceed --w-energy-min")
    sc = load_scenario(args)
    return _run(args, sc, objectives)


def _run(args: argparse.Namespace, sc: Any, objectives: tuple[str, ...]) -> int:
    import numpy as np

    from dmu_control.config.provenance import provenance
    from dmu_control.core.errors import InfeasibleDesign
    from dmu_control.core.output import ProgressBar, csv_text, staged_output
    from dmu_control.design.baselines import best_ramp
    from dmu_control.design.ocp import ReplayMismatch
    from dmu_control.design.pareto import ParetoFront, pareto_front, pareto_study
    from dmu_control.io.ocp_documents import PARETO_COLUMNS, pareto_rows
    from dmu_control.report.figures import save
    from dmu_control.report.ocp_figures import front_figure, pareto_figure

    rejected: list[dict[str, Any]] = []
    front: ParetoFront | None = None
    if args.method == "weights":
        weights = [float(v) for v in np.geomspace(args.w_energy_min, args.w_energy_max, args.points)]
        progress(args, f"Pareto sweep of {sc.name}: {args.points} points, w_energy {weights[0]:g}..{weights[-1]:g}")
        pts = pareto_front(sc, args.gear, N=args.N, w_energy=weights, t_max=args.t_max,
                           progress=ProgressBar("Pareto points", len(weights), quiet=args.quiet), rejected=rejected)
        rows = pareto_rows(pts)
        n_asked = args.points
    else:
        progress(args, f"Pareto front of {sc.name}: {','.join(objectives)}, epsilon-constraint, about "
                       f"{args.points} points")
        front = pareto_study(sc, objectives, gear=args.gear, n_points=args.points, N=args.N, t_max=args.t_max,
                             progress=ProgressBar("Pareto points", quiet=args.quiet))
        rejected = front.rejected
        rows = pareto_rows([p.schedule for p in front.points], bounds=[p.bounds for p in front.points])
        n_asked = len(front.points) + len(front.dominated) + len([r for r in rejected if "point" in r])
    for r in rejected:
        progress(args, f"point rejected: {r['reason']}")
    need = min(10, n_asked)
    if len(rows) + (len(front.dominated) if front is not None else 0) < need:
        raise ReplayMismatch(f"{sc.name}: only {len(rows)} of {n_asked} Pareto points are replay-validated "
                             f"(need {need}); nothing exported")
    ramp, ramp_note = None, None
    if not args.no_baseline:
        progress(args, "best linear ramp (reference point)")
        try:
            ramp = best_ramp(sc, args.gear, t_max=args.t_max)
        except InfeasibleDesign as exc:  # the front stands; only its reference point is missing
            ramp_note = str(exc)
            progress(args, f"no reference point: {exc}")
    ramp_summary = ramp.metrics_summary if ramp is not None else None
    spans = _spans(rows, front)
    with staged_output(args.out, "pareto") as out:
        out.write_text("pareto.csv", csv_text({k: [r[k] for r in rows] for k in PARETO_COLUMNS}))
        out.write_json("pareto.json", {"objectives": list(objectives), "method": args.method, "spans": spans,
                                       "anchors": front.anchors if front is not None else None,
                                       "points": rows, "rejected": rejected,
                                       "dominated": (pareto_rows([p.schedule for p in front.dominated],
                                                                 bounds=[p.bounds for p in front.dominated])
                                                     if front is not None else []),
                                       "baseline_ramp": ramp_summary,
                                       **({"baseline_ramp_note": ramp_note} if ramp_note else {}),
                                       "provenance": provenance(sc)})
        fig = (front_figure(rows, objectives, spans, ramp_summary) if front is not None
               else pareto_figure(rows, ramp_summary))
        save(fig, out.path("pareto"))
    for name, sp in spans.items():
        progress(args, f"{name}: {sp['min']:.4g} .. {sp['max']:.4g} {sp['unit']} (spans {100 * sp['span_rel']:.1f} %)")
    progress(args, f"wrote {args.out}/pareto.csv, pareto.json, pareto.png")
    return 0


def _spans(rows: list[dict[str, Any]], front: Any) -> dict[str, dict[str, Any]]:
    """Each objective's replayed range over the points (``pareto.json`` ``spans``)."""
    if front is not None:
        return {k: v.as_dict() for k, v in front.spans().items()}
    from dmu_control.design.pareto import MEASURES

    out = {}
    for name, (key, unit) in MEASURES.items():
        vals = [r["replay_" + key] for r in rows]
        lo, hi = min(vals), max(vals)
        out[name] = {"key": key, "unit": unit, "min": lo, "max": hi, "span_rel": (hi - lo) / hi if hi > 0 else 0.0}
    return out
