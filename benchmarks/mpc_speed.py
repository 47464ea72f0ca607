"""Speed of the NMPC step: one closed-loop launch of the nominal car per QP solver.

Builds the NMPC of ``railcar_laden`` (the nominal pressure-only optimum as its
reference, the prediction model compiled to C and cached on disk), runs one
closed-loop launch against the event-exact simulator per QP solver and prints
the per-sample solve time (estimation not included: it is one RK4 step and a
Kalman update, a few tens of microseconds) as median and 99th percentile, with
the horizon and the number of intervals N, the fallbacks (failed QPs) and the
lock-up time.  Target on a 2-core machine: median <= 5 ms and p99 <= 10 ms
(100 Hz real time).  The first solver listed is the one the package uses.

Usage::

    python benchmarks/mpc_speed.py [--scenario NAME] [--solvers qpoases,osqp,daqp,qrqp] [--json]

``--json`` prints ``{"median_step_s", "p99_step_s", "horizon_s", "N", "solver"}`` of the first solver.
Timings on a shared machine are noisy: run it on an idle one.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dmu_control import load_scenario
from dmu_control.closedloop.nmpc import NmpcSettings, make_nmpc, nominal_reference, reference_t_max, run_nmpc

TARGET_MEDIAN_S, TARGET_P99_S = 5e-3, 10e-3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="railcar_laden")
    ap.add_argument("--solvers", default="qpoases,osqp,daqp,qrqp",
                    help="comma-separated CasADi conic plugins, the first the package's default")
    ap.add_argument("--json", action="store_true", help="print the first solver's figures as JSON")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    ref, _ = nominal_reference(sc, t_max=reference_t_max(sc, NmpcSettings()))
    rows = []
    for solver in [s.strip() for s in args.solvers.split(",") if s.strip()]:
        settings = dc.replace(NmpcSettings(), qp_solver=solver)
        t0 = time.perf_counter()
        ctrl = make_nmpc(sc, settings=settings, reference=ref)
        t_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        run = run_nmpc(sc, ctrl, ref.lockup_time + 1.0)
        t_run = time.perf_counter() - t0
        st = run.step_times()
        rows.append({"solver": solver, **st, "horizon_s": settings.horizon, "N": settings.intervals,
                     "fallbacks": run.fallbacks, "steps": len(run.steps), "lockup_time_s": run.result.lockup_time(),
                     "build_s": t_build, "launch_wall_s": t_run})
    if args.json:
        r = rows[0]
        print(json.dumps({k: r[k] for k in ("median_step_s", "p99_step_s", "horizon_s", "N", "solver")}))
        return 0
    print(f"NMPC step on {sc.name} (nominal car, reference lock-up {ref.lockup_time:.3f} s): horizon "
          f"{rows[0]['horizon_s']:g} s, N = {rows[0]['N']}")
    for r in rows:
        ok = r["median_step_s"] <= TARGET_MEDIAN_S and r["p99_step_s"] <= TARGET_P99_S
        lk = "never" if r["lockup_time_s"] is None else f"{r['lockup_time_s']:.3f} s"
        print(f"  {r['solver']:8s} median {1e3 * r['median_step_s']:6.2f} ms  p99 {1e3 * r['p99_step_s']:6.2f} ms  "
              f"({r['steps']} steps, {r['fallbacks']} fallbacks, lock-up {lk}; build {r['build_s']:.1f} s, "
              f"launch {r['launch_wall_s']:.1f} s)  {'PASS' if ok else 'FAIL'} (median <= 5 ms, p99 <= 10 ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
