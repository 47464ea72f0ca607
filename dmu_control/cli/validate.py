"""``dmu-control validate SCENARIO [--json]`` (also checks a sweep file, its base and every point)."""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

from dmu_control.cli._common import add_scenario_arg, load_scenario

ORDER = 10


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("validate", help="check a scenario (or sweep) file; --json prints the resolved SI parameters")
    add_scenario_arg(p)
    p.add_argument("--json", action="store_true", help="print the resolved SI parameter set as JSON")
    p.set_defaults(func=run)


def _is_sweep(path: Path) -> bool:
    """A TOML file with a top-level ``[sweep]`` table (anything unreadable goes to the scenario loader)."""
    from dmu_control.core.errors import InputError
    from dmu_control.core.inputs import read_text
    from dmu_control.core.limits import MAX_SCENARIO_BYTES

    try:  # a regular file of bounded size only: a FIFO or a huge file is the loader's one-line error
        return isinstance(tomllib.loads(read_text(path, max_bytes=MAX_SCENARIO_BYTES)).get("sweep"), dict)
    except (InputError, tomllib.TOMLDecodeError):
        return False


def _validate_sweep(path: Path, as_json: bool) -> int:
    from dmu_control.core.output import json_text
    from dmu_control.studies.study import load_sweep, points_of, scenario_of

    sw = load_sweep(path)
    pts = points_of(sw)
    for i, pt in enumerate(pts):  # every point through the scenario loader: units, ranges, typos
        scenario_of(sw.base, pt, f"{sw.source} (point {i}: {pt})")
    if as_json:
        print(json_text({"sweep": sw.name, "scenario": sw.base_source, "kinds": list(sw.kinds), "mode": sw.mode,
                         "n_points": len(pts), "points": pts}), end="")
    else:
        print(f"{sw.source}: ok (sweep {sw.name}: {len(pts)} points, {', '.join(sw.kinds)}, "
              f"base {Path(sw.base_source).name})")
    return 0


def run(args: argparse.Namespace) -> int:
    from dmu_control.config.scenario import resolve
    from dmu_control.core.output import json_text

    path = Path(resolve(args.scenario))
    if _is_sweep(path):
        return _validate_sweep(path, args.json)
    sc = load_scenario(args)
    from dmu_control.config.counterpart import load_counterpart

    load_counterpart(sc)  # a [comparison] counterpart that compare and the report would refuse fails here too
    if args.json:
        print(json_text(sc.to_dict()), end="")
    else:
        print(f"{sc.source}: ok ({sc.name}, {len(sc.gearbox.ratios)} gears, hash {sc.hash()[:12]})")
    return 0
