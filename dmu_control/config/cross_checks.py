"""Checks of a loaded scenario across its keys: table lengths and orderings, one value against another,
values that each pass alone but not together (run by :func:`dmu_control.config.scenario.from_dict`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from dmu_control.core import limits
from dmu_control.core.errors import ScenarioError

if TYPE_CHECKING:
    from dmu_control.config.scenario import Clutch, Converter, Engine, Pressure, Scenario


def check_gear(sc: Scenario, gear: int) -> None:
    """Raise :class:`ScenarioError` when ``gear`` is not a gear of the scenario."""
    n = len(sc.gearbox.ratios)
    if not isinstance(gear, int) or not 1 <= gear <= n:
        raise ScenarioError(sc.source, "gearbox.gear", f"gear {gear} out of range 1..{n}")


def _increasing(src: str, key: str, xs: tuple[float, ...], strict: bool = True) -> None:
    for i in range(1, len(xs)):
        if (xs[i] <= xs[i - 1]) if strict else (xs[i] < xs[i - 1]):
            raise ScenarioError(src, f"{key}[{i}]", "values must be strictly increasing")


def cross_checks(sc: Scenario) -> None:
    """Checks across keys (table lengths, orderings, one value against another)."""
    _check_engine(sc.source, sc.engine)
    _check_gearbox(sc)
    if sc.clutch is not None:
        _check_clutch(sc.source, sc.clutch)
    if sc.converter is not None:
        _check_converter(sc.source, sc.converter)
    if sc.pressure is not None:
        _check_pressure(sc.source, sc.pressure, sc.clutch)
    _check_settings(sc)
    _check_physics(sc)
    _check_plausible(sc)
    if sc.comparison is not None:
        _check_comparison(sc)


def _check_engine(src: str, e: Engine) -> None:
    if not e.full_load_speed:
        raise ScenarioError(src, "engine.full_load_speed", "the full-load curve needs at least one speed")
    if len(e.full_load_speed) != len(e.full_load_torque):
        raise ScenarioError(src, "engine.full_load_torque", "needs as many values as engine.full_load_speed")
    _increasing(src, "engine.full_load_speed", e.full_load_speed)
    if any(m < 0 for m in e.full_load_torque):
        raise ScenarioError(src, "engine.full_load_torque", "torques must not be negative")
    if e.rated_speed <= e.idle_speed:
        raise ScenarioError(src, "engine.rated_speed", "must be above engine.idle_speed")
    if e.stall_speed >= e.idle_speed:
        raise ScenarioError(src, "engine.stall_speed", "must be below engine.idle_speed")
    if e.governor != "none" and e.governor_gain <= 0:
        raise ScenarioError(src, "engine.governor_gain", f"a {e.governor} governor needs a positive gain")


def _check_gearbox(sc: Scenario) -> None:
    g = sc.gearbox
    if not g.ratios:
        raise ScenarioError(sc.source, "gearbox.ratios", "needs at least one gear")
    for i, r in enumerate(g.ratios):
        if not r > 0:
            raise ScenarioError(sc.source, f"gearbox.ratios[{i}]", f"must be positive, got {r}")
    check_gear(sc, g.gear)


def _check_clutch(src: str, cl: Clutch) -> None:
    if len(cl.mu_slip_speed) != len(cl.mu_factor):
        raise ScenarioError(src, "clutch.mu_factor", "needs as many values as clutch.mu_slip_speed")
    if cl.mu_slip_speed:
        _increasing(src, "clutch.mu_slip_speed", cl.mu_slip_speed)
        if cl.mu_slip_speed[0] != 0.0:
            raise ScenarioError(src, "clutch.mu_slip_speed[0]", "the mu table must start at zero slip")
        if any(not m > 0 for m in cl.mu_factor):
            raise ScenarioError(src, "clutch.mu_factor", "mu factors must be positive")
    if cl.kiss_pressure >= cl.max_pressure:
        raise ScenarioError(src, "clutch.kiss_pressure", "must be below clutch.max_pressure")


def _check_converter(src: str, cv: Converter) -> None:
    """The converter's maps: one speed-ratio grid from 0 to 1, signs, no energy created."""
    nu = cv.speed_ratio
    for key in ("torque_ratio", "capacity"):
        if len(getattr(cv, key)) != len(nu):
            raise ScenarioError(src, f"converter.{key}", f"needs as many values as converter.speed_ratio "
                                f"({len(getattr(cv, key))} for {len(nu)})")
    if len(nu) < 2:
        raise ScenarioError(src, "converter.speed_ratio", "the maps need at least two speed ratios")
    _increasing(src, "converter.speed_ratio", nu)
    if nu[0] != 0.0 or nu[-1] != 1.0:
        raise ScenarioError(src, "converter.speed_ratio", "the maps must span the speed ratios 0 (stall) to 1")
    for key, what in (("torque_ratio", "torque ratios"), ("capacity", "capacities")):
        for i, v in enumerate(getattr(cv, key)):
            if not v >= 0:
                raise ScenarioError(src, f"converter.{key}[{i}]", f"{what} must not be negative, got {v!r}")
    if cv.capacity[-1] != 0.0:
        raise ScenarioError(src, f"converter.capacity[{len(nu) - 1}]", "must be 0 at speed ratio 1 (no slip, "
                            "no circulating flow, no torque)")
    if cv.capacity[0] <= 0.0:
        raise ScenarioError(src, "converter.capacity[0]", "the stall capacity must be positive")
    # efficiency nu mu(nu) <= 1 everywhere, also between the breakpoints (a product of two linear pieces)
    for i in range(len(nu) - 1):
        for s in (j / 8.0 for j in range(9)):
            x = nu[i] + s * (nu[i + 1] - nu[i])
            mu = cv.torque_ratio[i] + s * (cv.torque_ratio[i + 1] - cv.torque_ratio[i])
            if cv.stator_freewheel:
                mu = max(mu, 1.0)
            if x * mu > 1.0 + 1e-12:
                raise ScenarioError(src, f"converter.torque_ratio[{i + 1}]", f"efficiency nu * mu = {x * mu:.3f} "
                                    f"above 1 at nu = {x:.3f} (the converter would create energy)")


def _check_comparison(sc: Scenario) -> None:
    """A scenario names the transmission it does not have (the same-car check needs the other file:
    :func:`dmu_control.config.counterpart.load_counterpart`)."""
    cmp = sc.comparison
    assert cmp is not None
    if cmp.converter and cmp.mechanical:
        raise ScenarioError(sc.source, "comparison.mechanical", "name one counterpart: comparison.converter or "
                            "comparison.mechanical, not both")
    if cmp.converter and sc.converter is not None:
        raise ScenarioError(sc.source, "comparison.converter", "this scenario has a [converter] itself: name its "
                            "friction-launch counterpart as comparison.mechanical")
    if cmp.mechanical and sc.converter is None:
        raise ScenarioError(sc.source, "comparison.mechanical", "this scenario has no [converter]: name its "
                            "converter counterpart as comparison.converter")


def _check_pressure(src: str, p: Pressure, cl: Clutch | None) -> None:
    if len(p.t) != len(p.p) or not p.t:
        raise ScenarioError(src, "pressure.p", "needs as many values as pressure.t (at least one)")
    _increasing(src, "pressure.t", p.t)
    if any(v < 0 for v in p.p):
        raise ScenarioError(src, "pressure.p", "pressures must not be negative")
    if cl is not None and max(p.p) > cl.max_pressure * (1 + 1e-12):
        raise ScenarioError(src, "pressure.p", "exceeds clutch.max_pressure")


def _check_settings(sc: Scenario) -> None:
    """Track grade, simulation and optimisation settings within their working ranges."""
    src = sc.source
    if not math.isfinite(sc.vehicle.grade) or abs(sc.vehicle.grade) > 0.2:
        raise ScenarioError(src, "vehicle.grade", "must be a rise/run fraction within +-0.2")
    if sc.simulation.output_step > sc.simulation.t_end:
        raise ScenarioError(src, "simulation.output_step", "must not exceed simulation.t_end")
    problem = limits.simulation_size_problem(sc.simulation.t_end, sc.simulation.output_step)
    if problem:
        key = "simulation.t_end" if sc.simulation.t_end > limits.MAX_T_END_S else "simulation.output_step"
        raise ScenarioError(src, key, problem)
    if not 1e-14 <= sc.simulation.rtol <= 1e-3:
        raise ScenarioError(src, "simulation.rtol", "must lie in 1e-14 .. 1e-3")
    if sc.optimization is not None:
        o = sc.optimization
        if not 1 <= o.collocation_degree <= 5:
            raise ScenarioError(src, "optimization.collocation_degree", "must lie in 1 .. 5")
        for key in ("t_max", "settle_time"):
            if getattr(o, key) > limits.MAX_ENGAGEMENT_TIME_S:
                raise ScenarioError(src, f"optimization.{key}", f"{getattr(o, key):g} s is longer than the "
                                    f"{limits.MAX_ENGAGEMENT_TIME_S:g} s an engagement may take")
        for key in ("intervals", "settle_intervals"):
            if getattr(o, key) > limits.MAX_OCP_INTERVALS:
                raise ScenarioError(src, f"optimization.{key}", f"{getattr(o, key)} is more than the "
                                    f"{limits.MAX_OCP_INTERVALS} intervals an optimisation may use")


def _check_plausible(sc: Scenario) -> None:
    """Values that each pass their own check but not together, or not as the quantity they name."""
    src, v, cl = sc.source, sc.vehicle, sc.clutch
    if v.adhesion_mass > v.mass:
        raise ScenarioError(src, "vehicle.adhesion_mass", "the mass on the driven axles cannot exceed vehicle.mass")
    if cl is not None and cl.friction_coefficient > 1.0:
        raise ScenarioError(src, "clutch.friction_coefficient", f"{cl.friction_coefficient:g} is not a clutch "
                            "lining's friction coefficient (wet 0.05..0.15, dry up to about 0.5; at most 1)")
    if cl is not None and 0 < cl.max_plate_temperature <= cl.oil_temperature:
        raise ScenarioError(src, "clutch.max_plate_temperature", "must be above clutch.oil_temperature (the plates "
                            "start at the oil's temperature)")


def _check_physics(sc: Scenario) -> None:
    """The engine's drag map and stall band, the carbody, the thermal model, the fill phase."""
    src, e, v, h, cl = sc.source, sc.engine, sc.vehicle, sc.hydraulics, sc.clutch
    if len(e.drag_speed) != len(e.drag_torque):
        raise ScenarioError(src, "engine.drag_torque", "needs as many values as engine.drag_speed")
    if e.drag_speed:
        _increasing(src, "engine.drag_speed", e.drag_speed)
        if any(m < 0 for m in e.drag_torque):
            raise ScenarioError(src, "engine.drag_torque", "drag torques must not be negative")
        if e.damping > 0:
            raise ScenarioError(src, "engine.damping", "give either the drag map (engine.drag_speed/drag_torque) "
                                "or the linear b1, not both")
    if e.stall_band > e.stall_speed > 0:
        raise ScenarioError(src, "engine.stall_band", "must not exceed engine.stall_speed")
    if v.bogie_mass >= v.mass:
        raise ScenarioError(src, "vehicle.bogie_mass", "must be below vehicle.mass (the carbody has the rest)")
    if (v.bogie_mass > 0) != (v.traction_link_stiffness > 0):
        raise ScenarioError(src, "vehicle.traction_link_stiffness", "a carbody needs both vehicle.bogie_mass and "
                            "vehicle.traction_link_stiffness (or neither: a rigid carbody)")
    if cl is not None and cl.oil_heat_capacity > 0 and not (cl.thermal_mass > 0 and cl.plate_oil_conductance > 0):
        raise ScenarioError(src, "clutch.plate_oil_conductance", "the two-node thermal model needs "
                            "clutch.thermal_mass and clutch.plate_oil_conductance")
    if cl is not None and cl.kiss_pressure + cl.kiss_pressure_error < 0:
        raise ScenarioError(src, "clutch.kiss_pressure_error", "the actual kiss point must not be negative")
    if h.fill_time > 0:
        if h.time_constant <= 0:
            raise ScenarioError(src, "hydraulics.fill_time", "a fill phase needs hydraulics.time_constant > 0")
        kiss = cl.kiss_pressure if cl is not None else 0.0
        if h.fill_pressure <= kiss:
            raise ScenarioError(src, "hydraulics.fill_pressure", "the fill pulse must be above clutch.kiss_pressure")
