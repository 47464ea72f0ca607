"""Why a lamellar launch design is infeasible, from a grid of simulated linear ramps: the binding limit and by
how much (:func:`diagnose`, the first half of the one-line advice of an exit 3)."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from dmu_control.config.scenario import Scenario
from dmu_control.core.errors import InfeasibleDesign
from dmu_control.core.units import RPM
from dmu_control.design.baselines import ramp_grid
from dmu_control.design.limits import min_engine_speed, settings, slip_energy_limit

_KJ = 1e3


class Remedy(NamedTuple):
    """A change of the scenario that makes a linear ramp of the grid a feasible schedule (with some margin):
    ``changes`` section -> {key: SI value}, the ``t_max`` it needs (None: the user's), and how it reads."""

    changes: dict[str, dict[str, float]]
    t_max: float | None
    text: str


class Diagnosis(NamedTuple):
    """What :func:`diagnose` found: the one line (None when a ramp within ``t_max`` meets every limit), the
    fastest admissible ramp's engagement time, s (None without one), the binding-limit clause alone, and the
    scenario changes that would admit a ramp (for the advice to verify)."""

    line: str | None
    t_ramp: float | None
    binding: str | None = None
    remedies: tuple[Remedy, ...] = ()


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
    binding, remedies = _binding(sc, grid, t_max, t_big)
    return Diagnosis(f"{where}; {binding}{lower}", None, binding, tuple(remedies))


#: Margins of a remedy over the ramp that motivates it: slip energy (beyond the OCP's energy reserve) and time.
REMEDY_ENERGY_MARGIN = 1.1
REMEDY_TIME_MARGIN = 1.05


def _binding(sc: Scenario, grid: list[dict[str, Any]], t_max: float, t_big: float) -> tuple[str, list[Remedy]]:
    """Which single limit keeps every linear ramp of ``grid`` (none feasible) out, and by how much: the ramps
    that lock up within ``t_big`` and break that limit only, and the change of the scenario (with the ``t_max``
    it needs) that would admit the best of them; else that no ramp keeps all but one limit."""
    stall = sc.engine.stall_speed / RPM
    fixes, remedies = [], []
    for key in ("slip energy", "engine speed", "adhesion"):
        only = [r for r in grid if r["engagement_time_s"] is not None
                and [v for v in r["violations"] if v != "no lock-up within t_max"] == [key]
                # (no stall margin helps an engine pulled below its stall speed)
                and (key != "engine speed" or r["min_engine_speed_rpm"] > stall)]
        if not only:
            continue
        changes: dict[str, dict[str, float]] = {}
        if key == "slip energy":
            r = min(only, key=lambda r: r["slip_energy_J"])
            need = REMEDY_ENERGY_MARGIN * r["slip_energy_J"] / (1.0 - settings(sc).energy_reserve)
            fix = (f"slip energy / clutch temperature: the least of a ramp within the other limits is "
                   f"{r['slip_energy_J'] / _KJ:.0f} kJ against the {slip_energy_limit(sc) / _KJ:.0f} kJ the clutch "
                   "allows")
            changes["clutch"] = {"max_slip_energy": math.ceil(need / _KJ) * _KJ}
            text = f"clutch.max_slip_energy = {math.ceil(need / _KJ):.0f} kJ"
            cl = sc.clutch
            if cl is not None and cl.thermal_mass > 0 and cl.max_temperature_rise > 0:
                rise = float(math.ceil(need / cl.thermal_mass))
                changes["clutch"]["max_temperature_rise"] = rise
                text += f", clutch.max_temperature_rise = {rise:.0f} K"
        elif key == "engine speed":
            r = max(only, key=lambda r: r["min_engine_speed_rpm"])
            margin = max(math.floor(r["min_engine_speed_rpm"] - stall) - 10, 0)
            fix = (f"the engine stall margin: a ramp within the other limits pulls the engine down to "
                   f"{r['min_engine_speed_rpm']:.0f} rpm against {min_engine_speed(sc) / RPM:.0f} rpm")
            changes["optimization"] = {"stall_margin": margin * RPM}
            text = f"optimization.stall_margin = {margin} rpm"
        else:
            r = min(only, key=lambda r: r["adhesion_utilisation"])
            fix = (f"adhesion: a ramp within the other limits needs {r['adhesion_utilisation']:.2f} times the "
                   "adhesion (more adhesion mass, another rail condition or a lower gear)")
            text = ""
        T = r["engagement_time_s"]
        t_need = math.ceil(REMEDY_TIME_MARGIN * T * 10) / 10 if T > t_max else None
        if t_need is not None:
            fix += f" and locks up in {T:.2f} s"
            text += f" with t_max = {t_need:g} s" if text else ""
        fixes.append(fix)
        if changes:
            remedies.append(Remedy(changes, t_need, text))
    if fixes:
        return "binding: " + "; or ".join(fixes), remedies
    seen = sorted({v for r in grid for v in r["violations"] if v != "no lock-up within t_max"})
    names = {"engine speed": f"the stall margin ({min_engine_speed(sc) / RPM:.0f} rpm)",
             "slip energy": f"the slip-energy limit ({slip_energy_limit(sc) / _KJ:.0f} kJ)",
             "adhesion": "adhesion", "clutch slips after lock-up": "the clutch capacity after lock-up"}
    return (f"no linear ramp locks up within {t_big:g} s keeping all but one of the limits ("
            + ", ".join(names.get(v, v) for v in seen) + "); lower the load or relax several of them"), []
