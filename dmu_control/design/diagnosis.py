"""Why a lamellar launch design is infeasible, from a grid of simulated linear ramps: the binding limit and by
how much (:func:`diagnose`, the first half of the one-line advice of an exit 3)."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from dmu_control.config.scenario import Scenario
from dmu_control.core.errors import InfeasibleDesign
from dmu_control.core.units import RPM
from dmu_control.design.baselines import ramp_grid
from dmu_control.design.limits import min_engine_speed, slip_energy_limit

_KJ = 1e3


class Diagnosis(NamedTuple):
    """What :func:`diagnose` found: the one line (None when a ramp within ``t_max`` meets every limit), the
    fastest admissible ramp's engagement time, s (None without one), and the binding-limit clause alone."""

    line: str | None
    t_ramp: float | None
    binding: str | None = None


def diagnose(sc: Scenario, gear: int, t_max: float) -> Diagnosis:
    """One line naming the binding limit(s) of an infeasible design and what would make it feasible.

    The evidence is a grid of linear ramps simulated with ``t_max`` relaxed
    (4x): the fastest ramp that keeps every other limit bounds the shortest
    feasible ``t_max`` from above.  ``None`` when such a ramp locks up within
    ``t_max`` (the design is feasible; the solver failure was numerical).  Also returns the fastest
    admissible ramp's engagement time, s (None without one): a feasible point the advice tries first.
    """
    t_big = 4.0 * t_max
    where = (f"{sc.name}, gear {gear}: cannot lock up within t_max = {t_max:g} s without stalling or exceeding "
             "the thermal limit")
    lower = f"; or use a lower gear (1..{gear - 1})" if gear > 1 else ""
    try:
        grid = ramp_grid(sc, gear, t_max=t_big)
    except InfeasibleDesign as exc:
        return Diagnosis(str(exc), None)
    ok = [r for r in grid if r["feasible"]]
    if ok:
        T = min(r["engagement_time_s"] for r in ok)
        if T <= t_max:
            return Diagnosis(None, T)
        binding = "binding: engagement time (with the stall margin and the slip-energy limit)"
        return Diagnosis(f"{where}; {binding}; a feasible t_max is {math.ceil(T * 10) / 10:g} s (the fastest "
                         f"admissible linear ramp locks up in {T:.2f} s; the optimum may need less){lower}", T, binding)
    binding = _binding(sc, grid, t_max, t_big)
    return Diagnosis(f"{where}; {binding}{lower}", None, binding)


def _binding(sc: Scenario, grid: list[dict[str, Any]], t_max: float, t_big: float) -> str:
    """Which single limit keeps every linear ramp of ``grid`` (none feasible) out, and by how much: the ramps
    that lock up within ``t_big`` and break that limit only (the change that makes the best of them a feasible
    schedule, with the ``t_max`` it needs); else that no ramp keeps all but one limit."""
    stall = sc.engine.stall_speed / RPM
    fixes = []
    for key in ("slip energy", "engine speed", "adhesion"):
        only = [r for r in grid if r["engagement_time_s"] is not None
                and [v for v in r["violations"] if v != "no lock-up within t_max"] == [key]
                # (no stall margin helps an engine pulled below its stall speed)
                and (key != "engine speed" or r["min_engine_speed_rpm"] > stall)]
        if not only:
            continue
        if key == "slip energy":
            r = min(only, key=lambda r: r["slip_energy_J"])
            need = r["slip_energy_J"] * 1.01 / _KJ
            fix = (f"slip energy / clutch temperature: the least of a ramp within the other limits is "
                   f"{r['slip_energy_J'] / _KJ:.0f} kJ against the {slip_energy_limit(sc) / _KJ:.0f} kJ the clutch "
                   f"allows (clutch.max_slip_energy >= {need:.0f} kJ"
                   + (f", clutch.max_temperature_rise >= {need * _KJ / sc.clutch.thermal_mass:.0f} K"
                      if sc.clutch is not None and sc.clutch.thermal_mass > 0 else "") + ")")
        elif key == "engine speed":
            r = max(only, key=lambda r: r["min_engine_speed_rpm"])
            margin = max(math.floor(r["min_engine_speed_rpm"] - stall), 0)
            fix = (f"the engine stall margin: a ramp within the other limits pulls the engine down to "
                   f"{r['min_engine_speed_rpm']:.0f} rpm against {min_engine_speed(sc) / RPM:.0f} rpm "
                   f"(optimization.stall_margin <= {margin} rpm)")
        else:
            r = min(only, key=lambda r: r["adhesion_utilisation"])
            fix = (f"adhesion: a ramp within the other limits needs {r['adhesion_utilisation']:.2f} times the "
                   "adhesion (more adhesion mass, another rail condition or a lower gear)")
        T = r["engagement_time_s"]
        if T > t_max:
            fix += f" with t_max >= {math.ceil(T * 10) / 10:g} s (that ramp locks up in {T:.2f} s)"
        fixes.append(fix)
    if fixes:
        return "binding: " + "; or ".join(fixes) + " -- or lower the load"
    seen = sorted({v for r in grid for v in r["violations"] if v != "no lock-up within t_max"})
    names = {"engine speed": f"the stall margin ({min_engine_speed(sc) / RPM:.0f} rpm)",
             "slip energy": f"the slip-energy limit ({slip_energy_limit(sc) / _KJ:.0f} kJ)",
             "adhesion": "adhesion", "clutch slips after lock-up": "the clutch capacity after lock-up"}
    return (f"no linear ramp locks up within {t_big:g} s keeping all but one of the limits ("
            + ", ".join(names.get(v, v) for v in seen) + "); lower the load or relax several of them")
