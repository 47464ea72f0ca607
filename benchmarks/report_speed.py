"""Wall time of the one-command report of the default scenario (target <= 60 s on 2 cores).

Runs ``dmu-control report`` on the shipped default scenario into a temporary
folder, the way a new user does after installing (a fresh process, nothing
cached), and prints the wall time of the whole command and of each stage as
the report records them.  ``--quick`` measures the reduced setting that the
test suite uses.

Usage::

    python benchmarks/report_speed.py [--scenario NAME] [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_S = 60.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="railcar_laden")
    ap.add_argument("--quick", action="store_true", help="the reduced setting of the test suite")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "report"
        cmd = [sys.executable, "-m", "dmu_control", "report", a.scenario, "--out", str(out), "--quiet"]
        if a.quick:
            cmd.append("--quick")
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            return proc.returncode
        md = (out / "report.md").read_text(encoding="utf-8")
        stages = {m.group(1).strip(): float(m.group(2))
                  for m in re.finditer(r"^\| ([^|]+) \| (\d+\.\d+) \|$", md[md.index("| stage |"):], re.M)}
        size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    row = {"scenario": a.scenario, "quick": a.quick, "wall_s": wall, "target_s": TARGET_S,
           "meets_target": wall <= TARGET_S, "stages_s": stages, "report_bytes": size}
    if a.json:
        print(json.dumps(row, indent=2))
    else:
        print(f"report of {a.scenario}{' (quick)' if a.quick else ''}: {wall:.1f} s wall "
              f"(target <= {TARGET_S:.0f} s: {'PASS' if wall <= TARGET_S else 'FAIL'}), {size / 1e6:.2f} MB")
        for k, v in stages.items():
            print(f"  {k:<60s} {v:7.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
