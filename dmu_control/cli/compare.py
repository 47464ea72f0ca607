"""``dmu-control compare SCENARIO [--gear G] [--no-optimal] [--no-counterpart] --out DIR``.

With a ``[comparison]`` counterpart (the other transmission of the same car) the friction cases run on
the scenario without a converter and the ``converter`` case on the one with it, whichever is given.
"""

from __future__ import annotations

import argparse

from dmu_control.cli._common import add_scenario_arg, check_out, check_t_end, load_scenario, positive_float, progress

ORDER = 60


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="comfort comparison: flexible vs lamellar (ramp, optimal schedule) vs the "
                       "converter of the same car ([comparison])")
    add_scenario_arg(p)
    p.add_argument("--gear", type=int, default=None, help="gear (1-based; default the scenario's)")
    p.add_argument("--t-end", type=positive_float("--t-end"), default=None, help="simulated time, s")
    p.add_argument("--no-optimal", action="store_true", help="leave out the optimal-schedule case")
    p.add_argument("--no-counterpart", action="store_true",
                   help="leave out the other transmission named in [comparison] (the scenario's own cases)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_out(args)
    from dmu_control.config.counterpart import load_counterpart
    from dmu_control.config.provenance import provenance
    from dmu_control.core.output import staged_output
    from dmu_control.report.build import comparison_schedules, converter_schedule
    from dmu_control.report.device_figures import devices_figure
    from dmu_control.report.figures import overlay_figure, save
    from dmu_control.studies.compare import BEST_RAMP_LABEL, compare, comparison_json, comparison_markdown

    sc = load_scenario(args)
    check_t_end(args, sc)
    other = None if args.no_counterpart else load_counterpart(sc)
    # the friction launch's schedules belong to the scenario without a converter, whichever was given
    mech = other if other is not None and sc.converter is not None else sc
    gear = (args.gear or sc.gearbox.gear) if mech is sc else mech.gearbox.gear
    ramp, optimal, _ = comparison_schedules(mech, gear, optimal=not args.no_optimal,
                                            log=lambda m: progress(args, m))
    conv = sc if sc.converter is not None else other
    bridge = converter_schedule(conv if other is not None else None, optimal=not args.no_optimal,
                                log=lambda m: progress(args, m))
    progress(args, "simulating the comparison cases")
    cases = compare(sc, gear, ramp=ramp, optimal=optimal, t_end=args.t_end, counterpart=other,
                    converter_schedule=bridge, ramp_label=BEST_RAMP_LABEL)
    head = {"scenario": sc.name, "gear": gear}
    if other is not None:
        head.update(counterpart=other.name, counterpart_scenario_hash=other.hash(),
                    demand_speed_m_s=cases[0].metrics.get("demand_speed_m_s"))
    with staged_output(args.out, "compare") as st:
        st.write_json("comparison.json", {**head, **comparison_json(cases), "provenance": provenance(sc)})
        st.write_text("comparison.md", f"# Comfort comparison: {sc.name}, gear {gear}\n\n"
                      + comparison_markdown(cases, sc))
        save(overlay_figure(cases), st.path("comparison"))
        if other is not None:
            save(devices_figure(cases), st.path("devices"))
    progress(args, f"wrote {args.out}/comparison.json, comparison.md, comparison.png"
             + (", devices.png" if other is not None else ""))
    return 0
