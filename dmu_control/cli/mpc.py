"""``dmu-control mpc SCENARIO [--sample K --seed S] [--launches N] --out DIR``: a closed-loop NMPC launch (or a
sequence of launches of one car that learns its kiss-point offset)."""

from __future__ import annotations

import argparse

from dmu_control.cli._common import add_scenario_arg, bounded_int, check_out, load_scenario, progress
from dmu_control.core.limits import MAX_ROBUSTNESS_SAMPLES

ORDER = 72
#: Most launches of one adaptation sequence.
MAX_LAUNCHES = 100


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("mpc", help="one closed-loop NMPC launch (nominal car or a study's sample): "
                                   "timeseries.csv, mpc_steps.csv, metrics.json, figures")
    add_scenario_arg(p)
    p.add_argument("--sample", type=bounded_int("--sample", 0, MAX_ROBUSTNESS_SAMPLES - 1), default=None,
                   metavar="K", help="run on sample K of the robustness study (default: the nominal car)")
    p.add_argument("--seed", type=bounded_int("--seed", 0, 2**63 - 1), default=0,
                   help="the study's random seed (default 0, as robustness)")
    p.add_argument("--launches", type=bounded_int("--launches", 1, MAX_LAUNCHES), default=1, metavar="N",
                   help=f"launches of the same car, the kiss-point offset learnt from one to the next "
                        f"(launches.csv; the other files are the last launch's), 1..{MAX_LAUNCHES} (default 1)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_out(args)
    import dataclasses

    from dmu_control.closedloop.control_loop import make_controller
    from dmu_control.closedloop.nmpc import make_nmpc, run_nmpc
    from dmu_control.config.provenance import provenance
    from dmu_control.core.output import csv_text, staged_output
    from dmu_control.io.timeseries import timeseries_columns
    from dmu_control.report.mpc_figures import mpc_figure
    from dmu_control.studies.compare import verdict, warn
    from dmu_control.studies.robustness import Criteria, apply_sample, draw_samples, engagement_metrics

    sc = load_scenario(args)
    make_controller(sc)  # a closed loop's preconditions (a clutch behind a turning engine): one line, exit 2
    sample = None
    plant = sc
    if args.sample is not None:
        sample = draw_samples(sc, args.sample + 1, args.seed)[args.sample]
        plant = apply_sample(sc, sample)
    progress(args, f"NMPC launch of {sc.name}" + (f", sample {args.sample} (seed {args.seed})" if sample else
                                                  ", nominal car") + ": the nominal optimum as reference")
    ctrl = make_nmpc(sc)
    crit = Criteria()
    t_end = crit.t_max_of(sc) + crit.window
    seq = None
    if args.launches > 1:
        from dmu_control.studies.adaptation import adapt_launches

        seq = adapt_launches(plant, ctrl, args.launches, t_end)
        run_ = seq.last
    else:
        run_ = run_nmpc(plant, ctrl, t_end)
    res = run_.result
    from dmu_control.sim.metrics import compute_metrics

    metrics = compute_metrics(res)
    metrics["verdict"] = verdict(metrics, plant, None, lockup_expected=True)
    warn(metrics)
    judged = engagement_metrics(res, plant, crit)
    steps = run_.steps
    with staged_output(args.out, "mpc") as st:
        st.write_text("timeseries.csv", csv_text(timeseries_columns(res)))
        st.write_text("mpc_steps.csv", csv_text({
            "t_s": [s.t_s for s in steps], "solve_s": [s.solve_s for s in steps],
            "iterations": [s.iterations for s in steps], "status": [s.status for s in steps]}))
        st.write_json("metrics.json", {
            **metrics, "study": {k: judged[k] for k in ("failed", "failure", "success")},
            "sample": args.sample, "seed": args.seed if sample else None, "sample_parameters": sample,
            "nmpc": {**dataclasses.asdict(ctrl.nmpc.s), **run_.step_times(), "fallbacks": run_.fallbacks,
                     "reference_lockup_time_s": run_.reference.lockup_time},
            "estimates": run_.estimates, "provenance": provenance(sc)})
        mpc_figure(run_, st.path("mpc"), f"{sc.name}" + (f", sample {args.sample}: " if sample else ": "))
        if seq is not None:
            from dmu_control.studies.adaptation import Launch

            st.write_text("launches.csv", csv_text({f.name: [getattr(r, f.name) for r in seq.launches]
                                                    for f in dataclasses.fields(Launch)}))
    lk = metrics["lockup_time_s"]
    tt = run_.step_times()
    progress(args, f"wrote {args.out}/timeseries.csv, mpc_steps.csv, metrics.json, mpc.png"
             + (f"; lock-up at {lk:.3f} s" if lk is not None else "; no lock-up")
             + f"; step median {1e3 * tt['median_step_s']:.1f} ms, p99 {1e3 * tt['p99_step_s']:.1f} ms")
    return 0
