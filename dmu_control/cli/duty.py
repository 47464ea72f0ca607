"""``dmu-control duty SCENARIO --launches N --interval S --out DIR``: the clutch's temperatures over repeated
launches (:mod:`dmu_control.studies.duty`)."""

from __future__ import annotations

import argparse
import sys

from dmu_control.cli._common import (
    add_scenario_arg,
    bad_cli,
    check_out_dir,
    load_scenario,
    positive_float,
    progress,
)

ORDER = 65
#: Most launches of one duty cycle (each adds a few hundred samples to the figure's history).
MAX_LAUNCHES = 10_000


def _launches(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--launches must be an integer, got {text!r}") from None
    if not 1 <= n <= MAX_LAUNCHES:
        raise argparse.ArgumentTypeError(f"--launches must lie in 1..{MAX_LAUNCHES}, got {n}")
    return n


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("duty", help="repeated launches: plate and oil temperatures with cooling (duty.csv, duty.json)")
    add_scenario_arg(p)
    p.add_argument("--launches", type=_launches, required=True, metavar="N", help="number of launches")
    p.add_argument("--interval", type=positive_float("--interval"), required=True, metavar="S",
                   help="time from one launch's start to the next's, s (at least the slip phase)")
    p.add_argument("--gear", type=int, default=None, help="gear (1-based; default the scenario's)")
    p.add_argument("--pressure", metavar="FILE.csv", default=None,
                   help="commanded pressure schedule, columns t_s,p_bar (default the scenario's)")
    p.add_argument("--t-end", type=positive_float("--t-end"), default=None, help="simulated time of the launch, s")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dmu_control.config.provenance import provenance
    from dmu_control.core.output import csv_text, staged_output
    from dmu_control.model.schedule import read_csv
    from dmu_control.report.duty_figures import duty_figure
    from dmu_control.report.figures import save
    from dmu_control.studies.duty import duty_columns, duty_cycle

    check_out_dir(args.out)
    sc = load_scenario(args)
    if sc.clutch is None:
        raise bad_cli("SCENARIO", f"{sc.name} has no [clutch]: the duty cycle heats the lamellar clutch")
    schedule = read_csv(args.pressure, sc.clutch.max_pressure) if args.pressure else None
    progress(args, f"simulating one launch of {sc.name} and {args.launches} launches every {args.interval:g} s")
    dc = duty_cycle(sc, args.launches, args.interval, schedule=schedule, t_end=args.t_end)
    doc = {"scenario": sc.name, "gear": dc.launch.drive.gear, **dc.to_json(), "provenance": provenance(sc)}
    with staged_output(args.out) as st:
        st.write_text("duty.csv", csv_text(duty_columns(dc)))
        st.write_json("duty.json", doc)
        save(duty_figure(dc), st.path("duty"))
    if dc.limit_exceeded:  # a warning whatever --quiet says, as for a launch over its limits
        print(f"dmu-control: warning: plate temperature {dc.peak_plate_temperature_K:.1f} K above the clutch's "
              f"limit {dc.limit_K:.1f} K (first in launch {doc['first_launch_over_limit']})", file=sys.stderr)
    progress(args, f"wrote {args.out}/duty.csv, duty.json, duty.png; peak plate temperature "
             f"{dc.peak_plate_temperature_K:.1f} K" + (" (above the limit)" if dc.limit_exceeded else ""))
    return 0
