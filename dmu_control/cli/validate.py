"""``dmu-control validate SCENARIO [--json]``."""

from __future__ import annotations

import argparse

from ..output import json_text
from ._common import add_scenario_arg, load_scenario

ORDER = 10


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("validate", help="check a scenario file; --json prints the resolved SI parameters")
    add_scenario_arg(p)
    p.add_argument("--json", action="store_true", help="print the resolved SI parameter set as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    sc = load_scenario(args)
    if args.json:
        print(json_text(sc.to_dict()), end="")
    else:
        print(f"{sc.source}: ok ({sc.name}, {len(sc.gearbox.ratios)} gears, hash {sc.hash()[:12]})")
    return 0
