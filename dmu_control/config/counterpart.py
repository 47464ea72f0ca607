"""The other transmission of the same car: a scenario's ``[comparison]`` counterpart.

A friction-launch scenario names its converter counterpart (``comparison.converter``), a converter
scenario its friction-launch one (``comparison.mechanical``): a shipped scenario name or a path
relative to the naming file.  :func:`load_counterpart` loads it and checks that both describe the same
car (:data:`SAME_CAR_KEYS`) and the same launch demand, so that the launch devices are compared on one
car and one demand, not on two cars.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from dmu_control.config.scenario import Scenario, load, resolve_reference
from dmu_control.core.errors import ScenarioError

#: What makes two scenarios the same car: the parameters the launch devices must not differ in (the
#: transmission, the governor's launch speed and the device's own sections may and do differ).
SAME_CAR_KEYS: tuple[str, ...] = (
    "vehicle.mass", "vehicle.wheel_radius", "vehicle.davis_a", "vehicle.davis_b", "vehicle.davis_c",
    "vehicle.grade", "engine.inertia", "engine.full_load_speed", "engine.full_load_torque",
    "comfort.jerk_limit", "comfort.accel_limit", "comfort.jerk_filter_window",
)
#: Relative tolerance of the same-car check (the values pass through unit parsing, nothing else).
SAME_CAR_RTOL = 1e-9


def counterpart_key(sc: Scenario) -> str | None:
    """``comparison.converter`` or ``comparison.mechanical``: the key naming the other transmission
    (None when the scenario names none)."""
    cmp = sc.comparison
    if cmp is None:
        return None
    if cmp.converter:
        return "comparison.converter"
    if cmp.mechanical:
        return "comparison.mechanical"
    return None


def demand_speed(sc: Scenario) -> float:
    """The launch demand of the device comparison, m/s: ``comparison.demand_speed``, else
    ``simulation.target_speed`` (0: no demand)."""
    d = sc.comparison.demand_speed if sc.comparison is not None else 0.0
    return d if d > 0 else sc.simulation.target_speed


def _resolve(sc: Scenario, key: str, ref: str) -> Path:
    """``NAME.toml`` beside the naming file, else a shipped name, else a path relative to the naming file
    (:func:`~dmu_control.config.scenario.resolve_reference`)."""
    found = resolve_reference(ref, Path(sc.source).parent)
    if found is None:
        raise ScenarioError(sc.source, key, f"no scenario {ref!r}: neither a file beside this one, a shipped "
                            "scenario nor a path relative to this one")
    return found


def _value(sc: Scenario, key: str) -> Any:
    sec, _, name = key.partition(".")
    return getattr(getattr(sc, sec), name)


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, tuple) or isinstance(b, tuple):
        return (isinstance(a, tuple) and isinstance(b, tuple) and len(a) == len(b)
                and all(_equal(x, y) for x, y in zip(a, b)))
    return abs(float(a) - float(b)) <= SAME_CAR_RTOL * max(abs(float(a)), abs(float(b)), 1e-300)


def _show(v: Any) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in v) + "]" if isinstance(v, tuple) else f"{float(v):.6g}"


def same_car_differences(a: Scenario, b: Scenario) -> list[tuple[str, Any, Any]]:
    """The :data:`SAME_CAR_KEYS` (SI values) and the launch demand in which ``a`` and ``b`` differ:
    ``(key, value in a, value in b)``; empty for the same car and demand."""
    out = [(k, _value(a, k), _value(b, k)) for k in SAME_CAR_KEYS if not _equal(_value(a, k), _value(b, k))]
    if not _equal(demand_speed(a), demand_speed(b)):
        out.append(("comparison.demand_speed", demand_speed(a), demand_speed(b)))
    return out


def check_same_car(sc: Scenario, other: Scenario, key: str) -> None:
    """Raise a one-line :class:`ScenarioError` on ``sc``'s ``key`` when ``other`` is not the same car.

    The message names the first differing parameter (SI values, both files) and how many differ.
    """
    diff = same_car_differences(sc, other)
    if not diff:
        return
    k, here, there = diff[0]
    more = f" (and {len(diff) - 1} more)" if len(diff) > 1 else ""
    raise ScenarioError(sc.source, key, f"{other.source} is not the same car: {k} = {_show(there)} there, "
                        f"{_show(here)} here (SI units){more}")


def load_counterpart(sc: Scenario) -> Scenario | None:
    """The scenario's counterpart, loaded and checked to be the same car (None when it names none).

    Raises
    ------
    ScenarioError
        One line: the counterpart cannot be found or loaded, has (or lacks) the converter the key
        says, or differs in a :data:`SAME_CAR_KEYS` parameter or the launch demand.
    """
    key = counterpart_key(sc)
    if key is None:
        return None
    assert sc.comparison is not None
    ref = sc.comparison.converter or sc.comparison.mechanical
    other = load(_resolve(sc, key, ref))
    wants_converter = key == "comparison.converter"
    if (other.converter is not None) != wants_converter:
        raise ScenarioError(sc.source, key, f"{other.source} " + ("has no [converter]" if wants_converter else
                                                                  "has a [converter]: not a friction launch"))
    check_same_car(sc, other, key)
    return other


__all__ = ["SAME_CAR_KEYS", "check_same_car", "counterpart_key", "demand_speed", "load_counterpart",
           "same_car_differences"]
