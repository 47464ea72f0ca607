"""Do the simulator's two integrators agree over the fleet?  (A seeded study, not a test.)

For ``--samples`` vehicles drawn as the robustness study draws them (mass,
friction level and slope, engine torque, hydraulic lag and dead time, grade:
:func:`dmu_control.studies.robustness.draw_samples`) on each of the drives
``railcar_laden`` lamellar and flexible and ``railcar_dhmu`` converter, one
:class:`Simulator` is run twice: the first run integrates with CVODES in
CasADi's VM, the second with the compiled DOP853 (the default from the
second run on).  Printed per drive: the samples whose two runs agree (the
same sequence of events, event times within ``--t-tol`` s, speeds ``n1``,
``n2`` and ``v`` within ``--rel-tol`` of their range), the worst differences,
and how many DOP853 calls were handed to CVODES.  Exit 1 on any disagreement.

Usage::

    python benchmarks/sim_integrators.py [--samples 20] [--seed 0] [--t-end 8]
"""

from __future__ import annotations

import argparse
import shutil
import sys
from typing import Any

import numpy as np

from dmu_control.config.scenario import load, resolve
from dmu_control.model.powertrain import build_drive
from dmu_control.sim.simulate import Simulator
from dmu_control.studies.robustness import apply_sample, draw_samples

DRIVES = (("railcar_laden", "lamellar"), ("railcar_laden", "flexible"), ("railcar_dhmu", "converter"))


#: Mode visits shorter than this (s) count as none: a brake found stuck and released at one instant, by a
#: rounding-level knife edge (measured: 7e-17 s in one run, 0 s in the other).
VISIT_S = 1e-9


def _collapse(events: list[Any]) -> list[Any]:
    """The events without mode visits shorter than :data:`VISIT_S`: of an element's events within that time
    the last counts, and not even that when it is the mode the element had before."""
    out: list[Any] = []
    mode: dict[str, str] = {}
    i = 0
    while i < len(events):
        j = i
        last: dict[str, Any] = {}
        while j < len(events) and events[j].t - events[i].t <= VISIT_S:  # time-ordered
            last[events[j].element] = events[j]
            j += 1
        for el, e in last.items():
            if mode.get(el) != e.mode:
                out.append(e)
            mode[el] = e.mode
        i = j
    return out


def compare(first: Any, second: Any) -> tuple[float, float, bool]:
    """Worst relative speed difference (on the common grid), worst event-time difference, same events
    (as recorded, or once visits shorter than :data:`VISIT_S` are dropped from both)."""
    e1, e2 = first.events, second.events
    if [(e.element, e.mode) for e in e1] != [(e.element, e.mode) for e in e2]:
        e1, e2 = _collapse(e1), _collapse(e2)
    same = [(e.element, e.mode) for e in e1] == [(e.element, e.mode) for e in e2]
    dt = max((abs(a.t - b.t) for a, b in zip(e1, e2)), default=0.0)
    t1, t2 = np.round(first.t, 9), np.round(second.t, 9)
    grid = np.intersect1d(t1, t2)
    i1, i2 = np.searchsorted(t1, grid), np.searchsorted(t2, grid)
    rel = 0.0
    for k in ("n1", "n2", "v"):
        a, b = first.y[k][i1], second.y[k][i2]
        scale = max(float(np.max(np.abs(a))), 1e-9)
        rel = max(rel, float(np.max(np.abs(a - b))) / scale)
    return rel, dt, same


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--t-end", type=float, default=8.0)
    ap.add_argument("--rel-tol", type=float, default=1e-6)
    ap.add_argument("--t-tol", type=float, default=1e-6)
    a = ap.parse_args(argv)
    if shutil.which("cc") is None:
        print("no C compiler: the second run would integrate with CVODES too; nothing to compare")
        return 0
    bad = 0
    for name, variant in DRIVES:
        sc = load(resolve(name))
        worst_rel = worst_dt = 0.0
        agree = handed = 0
        for s in draw_samples(sc, a.samples, a.seed):
            sim = Simulator(build_drive(apply_sample(sc, s), variant))
            first, second = sim.run(a.t_end), sim.run(a.t_end)
            if second.stats["method"] == "cvodes":
                raise RuntimeError("the second run did not use DOP853")
            handed += second.stats["integrator_calls"].get("cvodes", 0)
            rel, dt, same = compare(first, second)
            worst_rel, worst_dt = max(worst_rel, rel), max(worst_dt, dt)
            ok = same and rel <= a.rel_tol and dt <= a.t_tol
            agree += ok
            if not ok:
                print(f"  DISAGREE {name} {variant} {s}: events same {same}, speeds {rel:.2e}, times {dt:.2e} s")
        bad += a.samples - agree
        print(f"{name} {variant}: {agree}/{a.samples} agree; worst speed difference {worst_rel:.2e} "
              f"(relative to the range), worst event-time difference {worst_dt:.2e} s; "
              f"DOP853 calls handed to CVODES: {handed}", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
