"""``dmu-control bode SCENARIO --out DIR``: frequency responses, resonance peaks and Bode figures."""

from __future__ import annotations

import argparse

from dmu_control.cli._common import (
    add_scenario_arg,
    bad_cli,
    bounded_int,
    check_out,
    load_scenario,
    positive_float,
    progress,
)
from dmu_control.cli._linear_args import add_linear_args, linear_kwargs
from dmu_control.core.limits import MAX_FREQUENCY_POINTS

ORDER = 41


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bode", help="Bode data and figures: Mk->dphi, Mk->n2, Mk->a, Mr->dphi; resonance peaks")
    add_scenario_arg(p)
    p.add_argument("--gear", type=int, default=None, help="gear (1-based; default the scenario's)")
    add_linear_args(p)
    p.add_argument("--points", type=bounded_int("--points", 10, MAX_FREQUENCY_POINTS), default=2000,
                   help=f"frequency points, 10..{MAX_FREQUENCY_POINTS} (default 2000)")
    p.add_argument("--f-min", type=positive_float("--f-min"), default=None, metavar="HZ",
                   help="lowest frequency, Hz (default 1/100 of the first mode)")
    p.add_argument("--f-max", type=positive_float("--f-max"), default=None, metavar="HZ",
                   help="highest frequency, Hz (default 10 x the highest mode)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_out(args)
    import numpy as np

    from dmu_control.config.provenance import provenance
    from dmu_control.core.output import csv_text, staged_output
    from dmu_control.linear.frequency import (
        BODE_PAIRS,
        frequency_grid,
        frequency_response_columns,
        frequency_response_data,
        resonance_peaks,
    )
    from dmu_control.linear.modal import modal_analysis
    from dmu_control.linear.statespace import linear_model
    from dmu_control.report.figures import save
    from dmu_control.report.linear_figures import bode_figure

    if args.f_min is not None and args.f_max is not None and args.f_min >= args.f_max:
        raise bad_cli("--f-min", f"{args.f_min:g} Hz must be below --f-max ({args.f_max:g} Hz)")
    sc = load_scenario(args)
    lm = linear_model(sc, args.gear, **linear_kwargs(args, sc))
    progress(args, f"frequency response of {sc.name}, {args.clutch} drive, gear {lm.gear}")
    modes = modal_analysis(lm)
    el = [m for m in modes if not m["rigid_body"]]
    omega = frequency_grid([m["freq_hz"] for m in el], [m["damping_ratio"] for m in el], args.points,
                           args.f_min, args.f_max)
    data = frequency_response_data(lm, omega, BODE_PAIRS)
    # A locked drive without coupling has no twist: drop transfers that are identically zero.
    zero = [pr for pr in BODE_PAIRS if not np.any(data["H"][pr])]
    for pr in zero:
        progress(args, f"{pr[0]} -> {pr[1]} is identically zero for this drive: not written")
    data["pairs"] = [pr for pr in BODE_PAIRS if pr not in zero]
    peaks = resonance_peaks(lm, data, modes)
    with staged_output(args.out, "bode") as st:
        st.write_text("frequency_response.csv", csv_text(frequency_response_columns(data)))
        keys = ("input", "output", "f_hz", "gain", "mag_db", "mode")
        st.write_text("resonance_peaks.csv", csv_text({k: [p[k] if p[k] is not None else "" for p in peaks]
                                                       for k in keys}))
        st.write_json("resonance_peaks.json", {"gear": lm.gear, "i_t": sc.i_t(lm.gear), "peaks": peaks,
                                               "modes": modes, "operating_point": lm.op.to_dict(),
                                               "provenance": provenance(sc)})
        for pr in data["pairs"]:
            save(bode_figure([lm], pr, omega, peaks=peaks,
                             title=f"{sc.name}, gear {lm.gear}: {pr[0]} -> {pr[1]}"),
                 st.path(f"bode_{pr[0]}_{pr[1]}"))
    for p in peaks:
        progress(args, f"peak {p['input']} -> {p['output']}: {p['f_hz']:.3f} Hz, {p['mag_db']:.2f} dB")
    progress(args, f"wrote {args.out}/frequency_response.csv, resonance_peaks.csv/json, bode_*.png")
    return 0
