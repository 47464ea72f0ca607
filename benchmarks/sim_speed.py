"""Speed of the event-exact start-up simulation, and its accuracy against RK4.

Builds the ``railcar_laden`` lamellar drive and its :class:`Simulator` once
(default integrator ``dop853``), runs it twice (the first run builds the
integrators and integrates with CVODES on CasADi's VM; the second compiles
the output and event functions and DOP853's integrator to C, cached on disk),
then times repeated 5 s start-ups (median wall time over ``--runs`` runs;
target <= 10 ms on a 2-core machine).  In the same run, for comparison:

* the baseline, CVODES compiled (``method="cvodes"``, the integrator before
  DOP853), timed the same way, and the ratio of the medians; its compiled and
  VM runs must give identical outputs;
* the same with ``compiled=False`` (CasADi's VM only, as without a C compiler);
* a fixed-step RK4 reference (``dt = 1e-5`` s): the maximum relative error of
  the speeds ``n1``, ``n2`` and ``v`` on the common 1 ms grid, of the timed
  (DOP853) runs and of the first (CVODES) run, with PASS/FAIL against 1e-6.

Usage::

    python benchmarks/sim_speed.py [--runs N] [--t-end S] [--dt S] [--json]
    python benchmarks/sim_speed.py --variant converter --scenario railcar_dhmu [--runs N]

With ``--variant`` other than ``lamellar`` the ``railcar_laden`` lamellar
start-up (``--reference-scenario``) is timed in the same run, with the same
number of runs, and the ratio of the two medians is printed (target for the
converter: <= 2).

Timings on a shared machine are noisy; the median and the spread are printed
as measured.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time

import numpy as np

from dmu_control.config.scenario import load, resolve
from dmu_control.model.powertrain import build_drive
from dmu_control.sim.simulate import Simulator

TARGET_S = 10e-3
TOL = 1e-6


def on_grid(res, key: str, grid: np.ndarray) -> np.ndarray:
    """Samples at the grid times (the first of the two samples at an event time)."""
    t = np.round(res.t, 9)
    idx = np.searchsorted(t, grid)
    if np.any(idx >= len(t)) or np.any(t[np.minimum(idx, len(t) - 1)] != grid):
        raise RuntimeError("result does not contain the whole output grid")
    return res.y[key][idx]


def sim_rtol(sim: Simulator) -> float:
    """The tolerance the timed simulator uses (its settings: the scenario's unless ``--rtol``)."""
    return sim.settings.rtol


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="railcar_laden")
    ap.add_argument("--runs", type=int, default=25, help="timed runs (>= 20)")
    ap.add_argument("--t-end", type=float, default=5.0)
    ap.add_argument("--dt", type=float, default=1e-5, help="RK4 reference step, s")
    ap.add_argument("--rtol", type=float, default=None, help="integrator tolerance (default the scenario's)")
    ap.add_argument("--variant", default="lamellar", help="drive variant (build_drive); e.g. converter")
    ap.add_argument("--reference-scenario", default="railcar_laden",
                    help="scenario of the lamellar reference timed beside another --variant")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args(argv)

    sc = load(resolve(args.scenario))
    t0 = time.perf_counter()
    drive = build_drive(sc, args.variant)
    sim = Simulator(drive, rtol=args.rtol)
    t_build = time.perf_counter() - t0
    # first run: builds the integrators of every visited mode (lazily); CVODES on CasADi's VM
    t0 = time.perf_counter()
    first = sim.run(args.t_end)
    t_first = time.perf_counter() - t0
    # second run: compiles the output and event functions and the DOP853 integrators (C, cached on disk)
    t0 = time.perf_counter()
    second = sim.run(args.t_end)
    t_second = time.perf_counter() - t0
    compiled = bool(second.stats["compiled_outputs"])

    def timed(s: Simulator) -> list[float]:
        out = []
        for _ in range(max(args.runs, 1)):
            t0 = time.perf_counter()
            s.run(args.t_end)
            out.append(time.perf_counter() - t0)
        return out

    times = timed(sim)
    med = statistics.median(times)
    med_ref = None
    if args.variant != "lamellar":  # the lamellar reference, timed the same way in the same process
        ref_sim = Simulator(build_drive(load(resolve(args.reference_scenario)), "lamellar"), rtol=args.rtol)
        ref_sim.run(args.t_end)
        ref_sim.run(args.t_end)
        med_ref = statistics.median(timed(ref_sim))
    # the baseline: CVODES throughout, compiled from the second run (its compiled and VM runs: identical)
    cv = Simulator(drive, rtol=args.rtol, method="cvodes")
    cv_first, cv_second = cv.run(args.t_end), cv.run(args.t_end)
    same = all(np.array_equal(cv_first.y[k], cv_second.y[k]) for k in cv_first.y)
    med_cv = statistics.median(timed(cv))
    # the same without a C compiler (CasADi's VM only)
    vm = Simulator(drive, rtol=args.rtol, compiled=False)
    vm.run(args.t_end)
    med_vm = statistics.median(timed(vm))

    t0 = time.perf_counter()
    rk_sim = Simulator(drive, method="rk4", dt=args.dt)
    ref = rk_sim.run(args.t_end)
    t_rk4 = time.perf_counter() - t0

    h = sim.h
    grid = np.round(np.arange(0.0, args.t_end + h / 2, h), 9)

    def rel_errors(res: object, base: object) -> dict[str, float]:
        out = {}
        for k in ("n1", "n2", "v"):
            ye, yr = on_grid(res, k, grid), on_grid(base, k, grid)
            out[k] = float(np.max(np.abs(ye - yr)) / max(float(np.max(np.abs(yr))), 1e-300))
        return out

    errors, errors_first = rel_errors(second, ref), rel_errors(first, ref)
    between = max(rel_errors(second, first).values())
    worst = max(*errors.values(), *errors_first.values())
    ok = worst <= TOL
    lock_e, lock_r = second.lockup_time(), ref.lockup_time()

    out = {
        "scenario": args.scenario,
        "variant": args.variant,
        "reference_median_run_s": med_ref,
        "ratio_to_lamellar": None if med_ref is None else med / med_ref,
        "rtol": sim_rtol(sim),
        "t_end_s": args.t_end,
        "runs": len(times),
        "build_s": t_build,
        "first_run_s": t_first,
        "second_run_s": t_second,
        "compiled_outputs": compiled,
        "method": second.stats["method"],
        "first_run_method": first.stats["method"],
        "cvodes_compiled_equals_vm": same,
        "median_run_s": med,
        "median_run_cvodes_s": med_cv,
        "ratio_to_cvodes": med / med_cv,
        "median_run_vm_only_s": med_vm,
        "min_run_s": min(times),
        "max_run_s": max(times),
        "target_s": TARGET_S,
        "meets_target": med <= TARGET_S,
        "n_samples": len(second.t),
        "events_between_samples": second.stats["events_between_samples"],
        "events": [(e.t, e.element, e.mode) for e in second.events],
        "rk4_dt_s": args.dt,
        "rk4_s": t_rk4,
        "rk4_rel_error": errors,
        "rk4_rel_error_first_run": errors_first,
        "first_vs_timed_rel_diff": between,
        "rk4_lockup_diff_s": (None if lock_e is None or lock_r is None else abs(lock_e - lock_r)),
        "tolerance": TOL,
        "pass": ok,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"scenario {args.scenario}, {args.variant}, {args.t_end:g} s start-up, rtol {out['rtol']:g}, "
              f"{len(second.t)} samples, "
              f"events {[(round(e.t, 4), e.element, e.mode) for e in second.events]}")
        print(f"build (drive + Simulator): {1e3 * t_build:.1f} ms; first run ({first.stats['method']}, builds the "
              f"integrators): {1e3 * t_first:.1f} ms; second run ({second.stats['method']}, compiles"
              f"{'' if compiled else ': no C compiler, VM kept'}): {1e3 * t_second:.1f} ms; the two runs agree to "
              f"{between:.1e} (relative)")
        print(f"median wall time over {len(times)} runs ({second.stats['method']}): {1e3 * med:.2f} ms "
              f"(min {1e3 * min(times):.2f}, max {1e3 * max(times):.2f}; target <= {1e3 * TARGET_S:.0f} ms: "
              f"{'met' if med <= TARGET_S else 'NOT met'})")
        print(f"baseline, CVODES compiled (method='cvodes'), same runs: median {1e3 * med_cv:.2f} ms; "
              f"ratio {med / med_cv:.2f}; its compiled and VM outputs {'identical' if same else 'DIFFER'}")
        print(f"without compiling (CasADi VM only, CVODES): {1e3 * med_vm:.2f} ms")
        if med_ref is not None:
            print(f"lamellar reference ({args.reference_scenario}), same runs: median {1e3 * med_ref:.2f} ms; "
                  f"{args.variant} / lamellar = {med / med_ref:.2f}")
        print(f"RK4 reference dt = {args.dt:g} s: {t_rk4:.2f} s (build + run)")
        print("max relative error vs RK4 on the 1 ms grid, timed runs: "
              + ", ".join(f"{k} {v:.2e}" for k, v in errors.items())
              + (f"; lock-up time difference {out['rk4_lockup_diff_s']:.2e} s" if out["rk4_lockup_diff_s"]
                 is not None else "")
              + "; first run: " + ", ".join(f"{k} {v:.2e}" for k, v in errors_first.items()))
        print(f"{'PASS' if ok else 'FAIL'}: worst {worst:.2e} {'<=' if ok else '>'} {TOL:g}")
    return 0 if ok and same else 1


if __name__ == "__main__":
    sys.exit(main())
