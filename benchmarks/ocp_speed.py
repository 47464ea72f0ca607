"""Speed of the optimal-pressure-schedule OCP (a benchmark script, not a test).

For N = 50, 100, 200, 400, 800: build time (stage functions, their compiled
library -- compiled once per scenario, then loaded from the cache -- NLP and
IPOPT set-up), cold solve
(from the simulated-ramp guess), iterations, warm re-solve after a 5 % change
of the vehicle mass (primal and dual start from the previous optimum; the
re-built problem's build time is not counted in it) and the optimal cost.  In
the same run: the scipy SLSQP single-shooting baseline (20 knots) time and cost.

Usage::

    python benchmarks/ocp_speed.py [--N 50 100 ...] [--scenario railcar_laden] [--scipy-maxiter 15]
        [--solver ipopt|fatrop] [--solver-option NAME=VALUE ...] [--no-scipy] [--json]

``--solver-option`` (repeatable) overrides one of the tuned solver options
(``PressureOCP(..., solver_options=...)``); ``--no-scipy`` skips the baseline
(about 8 minutes).

Rows are printed for the pressure-only problem (``coordinate_engine = false``)
and for the coordinated one (the engine-speed request optimised too), with the
coordinated/pressure-only ratios (target <= 2x).

A second line per N gives the solver's time per cold iteration and the time of
a re-solve of the unchanged problem from its own optimum (primal and dual): the
cost of one solver call that moves nothing -- for IPOPT through CasADi the
KKT system's symbolic analysis (MUMPS, once per call) and one factorisation --
which bounds every warm re-solve from below.

``--json`` prints ``{"rows": [{"N", "build_s", "cold_solve_s", "iterations",
"warm_solve_s", "cost", "guess_s", "solver_s", "warm_iterations",
"floor_solve_s", "floor_iterations"}], "coordinated_rows": [the same],
"scipy_baseline": {"solve_s", "cost"}}`` (``rows``: the pressure-only problem;
``guess_s`` and ``solver_s`` are the parts of ``cold_solve_s``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from typing import Any

from dmu_control.config.scenario import load, resolve
from dmu_control.design import baselines as B
from dmu_control.design import ocp as O


def _option(text: str) -> tuple[str, float | int | str]:
    """``NAME=VALUE`` -> (name, int, float or string value)."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    for conv in (int, float):
        try:
            return name, conv(value)
        except ValueError:
            pass
    return name, value


def _rows(sc: Any, a: argparse.Namespace, opts: dict[str, Any], label: str) -> list[dict[str, Any]]:
    """Build, cold solve and warm re-solve after +5 % mass for each N (compiled stage functions: the
    first run of a design compiles and caches them, the build time of that run includes the compiler)."""
    heavier = dataclasses.replace(sc, vehicle=dataclasses.replace(sc.vehicle, mass=1.05 * sc.vehicle.mass))
    w = O.weights_of(sc)
    rows = []
    for N in a.N:
        t0 = time.perf_counter()
        P = O.PressureOCP(sc, N=N, solver=a.solver, solver_options=opts, compiled=True)
        build = time.perf_counter() - t0
        cold = P.solve(w)  # the default cold start from the simulated-ramp guess
        P2 = O.PressureOCP(heavier, N=N, solver=a.solver, solver_options=opts, compiled=True)
        warm = P2.solve(w, cold.w, cold.lam_x, cold.lam_g)
        # the unchanged problem re-solved from its own optimum (primal and dual): what one call of the
        # solver costs before any iteration that moves the point -- the floor under every warm re-solve
        floor = P.solve(w, cold.w, cold.lam_x, cold.lam_g)
        rows.append({"N": N, "build_s": build, "cold_solve_s": cold.solve_time_s, "iterations": cold.iterations,
                     "warm_solve_s": warm.solve_time_s, "cost": cold.f,
                     "guess_s": cold.guess_time_s, "solver_s": cold.t_wall_solver_s,
                     "warm_iterations": warm.iterations, "floor_solve_s": floor.solve_time_s,
                     "floor_iterations": floor.iterations})
        if not a.json:
            r = rows[-1]
            print(f"{label:13s} N={N:4d}  vars={P.layout.n:6d}  build {r['build_s']:7.3f} s  "
                  f"guess {cold.guess_time_s:.3f} s (in cold)  "
                  f"cold {r['cold_solve_s']:7.3f} s ({r['iterations']:3d} it, {cold.status})  "
                  f"warm(+5 % mass) {r['warm_solve_s']:7.3f} s ({warm.iterations} it, {warm.status})  "
                  f"cost {r['cost']:.6f}", flush=True)
            print(f"{'':13s}         solver {1e3 * r['solver_s'] / max(r['iterations'], 1):5.1f} ms/it (cold)  "
                  f"re-solve from its own optimum {1e3 * r['floor_solve_s']:6.1f} ms ({r['floor_iterations']} it: "
                  f"the solver's cost per call)", flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="railcar_laden")
    ap.add_argument("--N", type=int, nargs="+", default=[50, 100, 200, 400, 800])
    ap.add_argument("--scipy-knots", type=int, default=20)
    ap.add_argument("--scipy-maxiter", type=int, default=15)
    ap.add_argument("--no-scipy", action="store_true")
    ap.add_argument("--solver", choices=O.SOLVERS, default="ipopt",
                    help="NLP solver (fatrop: the same OCP ordered stage by stage)")
    ap.add_argument("--solver-option", type=_option, action="append", default=[], metavar="NAME=VALUE",
                    help="override a tuned solver option (repeatable)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON only")
    a = ap.parse_args(argv)
    opts = dict(a.solver_option)
    sc = load(resolve(a.scenario))
    # the pressure-only problem (the engine-speed request fixed) and the coordinated one (the request a
    # second decision trajectory, the scenario's default)
    pressure_only = dataclasses.replace(sc, optimization=dataclasses.replace(sc.optimization, coordinate_engine=False))
    coordinated = dataclasses.replace(sc, optimization=dataclasses.replace(sc.optimization, coordinate_engine=True))
    rows = _rows(pressure_only, a, opts, "pressure-only")
    rows_c = _rows(coordinated, a, opts, "coordinated")
    if not a.json:
        for r, c in zip(rows, rows_c):
            print(f"N={r['N']:4d}: coordinated / pressure-only  cold {c['cold_solve_s'] / r['cold_solve_s']:.2f}x  "
                  f"warm {c['warm_solve_s'] / r['warm_solve_s']:.2f}x  (target <= 2x)")
    out = {"rows": rows, "coordinated_rows": rows_c, "scipy_baseline": None}
    if not a.no_scipy:
        r = B.scipy_baseline(pressure_only, n_knots=a.scipy_knots, maxiter=a.scipy_maxiter)
        out["scipy_baseline"] = {"solve_s": r.solve_time_s, "cost": r.cost}
        if not a.json:
            print(f"scipy SLSQP, {a.scipy_knots} knots, single shooting: {r.solve_time_s:.1f} s, cost {r.cost:.6f}, "
                  f"{r.n_fev} cost evaluations, {r.message!r}, final point feasible: {r.feasible}")
            ref = next((x for x in rows if x["N"] == 200), rows[0])
            print(f"OCP at N={ref['N']}: {r.solve_time_s / ref['cold_solve_s']:.0f}x faster than scipy, cost "
                  f"{'<=' if ref['cost'] <= r.cost else '>'} scipy's")
    if a.json:
        json.dump(out, sys.stdout, indent=2)
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
