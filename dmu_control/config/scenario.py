"""Scenario files: TOML -> frozen, validated SI parameter objects.

Every value may be a plain SI number or a quantity string ("800 rpm",
"15 bar", "42 t"); strings are parsed once by the pint registry in
:mod:`dmu_control.core.units`.  Unknown keys are rejected with the closest valid
name, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dmu_control.config.cross_checks import check_gear, cross_checks
from dmu_control.core import limits
from dmu_control.core.errors import ScenarioError
from dmu_control.core.inputs import read_text
from dmu_control.core.output import canonical_json
from dmu_control.core.units import UnitParseError, to_si


def _f(kind: str, doc: str, *, default: Any = dataclasses.MISSING, check: str = "",
       choices: tuple[str, ...] = ()) -> Any:
    """A scenario field: ``kind`` is a units kind, ``"int"``, ``"str"``,
    ``"bool"``, ``"list:<kind>"`` or ``"table"`` (str -> number/str/bool, default
    empty); ``check`` one of ``gt0``, ``ge0``, ``ge1``, ``frac``."""
    meta = {"kind": kind, "doc": doc, "check": check, "choices": choices}
    if kind == "table":
        return field(default_factory=dict, metadata=meta)
    if default is dataclasses.MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True, kw_only=True)
class Meta:
    name: str = _f("str", "short scenario name", default="")
    description: str = _f("str", "what the scenario represents", default="")
    clutch_case: str = _f("str", "what the lamellar clutch represents (friction-launch, lock-up, ...)",
                          default="friction-launch")


@dataclass(frozen=True, kw_only=True)
class Engine:
    inertia: float = _f("inertia", "I1: engine, flywheel and clutch input side, kg m^2", check="gt0")
    damping: float = _f("rot_damping", "b1: viscous passive resistance of the engine side", default=0.0, check="ge0")
    idle_speed: float = _f("angular_speed", "idle speed", check="gt0")
    rated_speed: float = _f("angular_speed", "rated speed", check="gt0")
    stall_speed: float = _f("angular_speed", "speed below which the engine stalls", default=0.0, check="ge0")
    initial_speed: float = _f("angular_speed", "engine speed at t = 0 (paper eq. 11: 0)", default=0.0, check="ge0")
    full_load_speed: tuple[float, ...] = _f("list:angular_speed", "full-load curve: speeds")
    full_load_torque: tuple[float, ...] = _f("list:torque", "full-load curve: maximum torque")
    governor: str = _f("str", "governor type", default="droop", choices=("droop", "pi", "none"))
    speed_setpoint: float = _f("angular_speed", "governor speed set point during start-up", default=0.0, check="ge0")
    governor_gain: float = _f("rot_damping", "proportional gain dMk/d(speed error)", default=0.0, check="ge0")
    governor_integral_gain: float = _f("stiffness", "integral gain (PI governor)", default=0.0, check="ge0")
    cylinders: int = _f("int", "number of cylinders (four-stroke), for the Campbell diagram", default=6, check="gt0")
    stall_band: float = _f("angular_speed", "speed band below stall_speed over which the full-load torque falls "
                           "to zero (no combustion below it)", default=10.47, check="gt0")
    drag_speed: tuple[float, ...] = _f("list:angular_speed", "drag-torque map (friction and pumping): speeds; "
                                       "replaces the linear b1", default=())
    drag_torque: tuple[float, ...] = _f("list:torque", "drag-torque map: drag torque at those speeds", default=())
    torque_lag: float = _f("time", "first-order lag of the torque build-up (turbocharger boost; 0 = none)",
                           default=0.0, check="ge0")


@dataclass(frozen=True, kw_only=True)
class Coupling:
    stiffness: float = _f("stiffness", "k: torsional stiffness of the flexible clutch/coupling", check="gt0")
    damping: float = _f("rot_damping", "c: viscous damping of the coupling's relative motion (0 = paper)",
                        default=0.0, check="ge0")
    drum_inertia: float = _f("inertia", "clutch drum between coupling and friction clutch (lamellar case); "
                             "0 = no coupling in the lamellar drive", default=0.0, check="ge0")


@dataclass(frozen=True, kw_only=True)
class Clutch:
    piston_area: float = _f("area", "S: clutch piston area", check="gt0")
    friction_coefficient: float = _f("dimensionless", "f: friction coefficient (kinetic, at zero slip)", check="gt0")
    surfaces: int = _f("int", "n: number of friction surfaces", check="gt0")
    mean_radius: float = _f("length", "R_c: mean (effective) friction radius", check="gt0")
    max_pressure: float = _f("pressure", "p_max: maximum oil pressure", check="gt0")
    kiss_pressure: float = _f("pressure", "kiss-point pressure (return spring), no torque below it",
                              default=0.0, check="ge0")
    static_factor: float = _f("dimensionless", "mu_s / mu_k(0) (Modelica 'peak')", default=1.0, check="ge1")
    mu_slip_speed: tuple[float, ...] = _f("list:angular_speed", "mu table: slip speeds", default=())
    mu_factor: tuple[float, ...] = _f("list:dimensionless", "mu table: mu / f at those slip speeds", default=())
    max_pressure_rate: float = _f("pressure_rate", "|dp/dt| limit of the valve", default=0.0, check="ge0")
    thermal_mass: float = _f("heat_capacity", "heat capacity of the plate pack (thermal node 1; without "
                             "oil_heat_capacity a lumped, adiabatic pack)", default=0.0, check="ge0")
    oil_heat_capacity: float = _f("heat_capacity", "heat capacity of the oil and housing (thermal node 2; "
                                  "0 = one adiabatic node)", default=0.0, check="ge0")
    plate_oil_conductance: float = _f("thermal_conductance", "heat conductance plates -> oil (cooling oil flow "
                                      "through the pack)", default=0.0, check="ge0")
    cooling_conductance: float = _f("thermal_conductance", "heat conductance oil/housing -> oil cooler and "
                                    "surroundings", default=0.0, check="ge0")
    oil_temperature: float = _f("temperature", "temperature of the cooled oil supply; plates and oil start at it",
                                default=353.15, check="gt0")
    max_plate_temperature: float = _f("temperature", "allowed plate temperature (0 = no limit)", default=0.0,
                                      check="ge0")
    friction_area: float = _f("area", "friction area of one surface (the lining annulus; 0 = no specific-load "
                              "check)", default=0.0, check="ge0")
    max_specific_energy: float = _f("specific_energy", "allowed slip energy per friction area and launch "
                                    "(0 = none)", default=0.0, check="ge0")
    max_specific_power: float = _f("specific_power", "allowed slip power per friction area (0 = none)",
                                   default=0.0, check="ge0")
    kiss_pressure_error: float = _f("pressure", "actual minus nominal kiss-point pressure (the control unit's "
                                    "adaptation error; the schedule uses the nominal one)", default=0.0)
    max_temperature_rise: float = _f("temperature_diff", "allowed temperature rise per start", default=0.0,
                                     check="ge0")
    max_slip_energy: float = _f("energy", "allowed slip energy per start (0 = none)", default=0.0, check="ge0")


@dataclass(frozen=True, kw_only=True)
class Hydraulics:
    time_constant: float = _f("time", "first-order lag of actual vs commanded pressure (0 = none)",
                              default=0.0, check="ge0")
    dead_time: float = _f("time", "pure delay of the pressure command", default=0.0, check="ge0")
    fill_time: float = _f("time", "duration of the fill pulse that strokes the empty piston to the kiss point "
                          "(0 = piston filled at the start)", default=0.0, check="ge0")
    fill_pressure: float = _f("pressure", "command of the fill pulse", default=0.0, check="ge0")


@dataclass(frozen=True, kw_only=True)
class Converter:
    """A hydrodynamic torque converter (pump, turbine, stator to the housing) with its maps over the
    speed ratio nu = turbine / pump speed (:mod:`dmu_control.model.converter`); the bridge (lock-up)
    clutch is the [clutch] section, its command the [pressure] schedule."""

    pump_inertia: float = _f("inertia", "pump (impeller) with the converter housing and input shaft", check="gt0")
    turbine_inertia: float = _f("inertia", "turbine with the turbine shaft", check="gt0")
    diameter: float = _f("length", "D: profile (circuit) diameter", check="gt0")
    oil_density: float = _f("density", "rho: density of the converter oil", check="gt0")
    speed_ratio: tuple[float, ...] = _f("list:dimensionless", "map: speed ratios nu, strictly increasing "
                                        "from 0 to 1")
    torque_ratio: tuple[float, ...] = _f("list:dimensionless", "map: torque ratio mu = T_turbine / T_pump at "
                                         "those nu (>= 0)")
    capacity: tuple[float, ...] = _f("list:dimensionless", "map: pump capacity lambda, T_pump = lambda rho "
                                     "D^5 w_pump^2 with w in rad/s (>= 0, 0 at nu = 1)")
    stator_freewheel: bool = _f("bool", "the stator runs on a one-way clutch: mu = max(map, 1), a fluid "
                                "coupling above the coupling point", default=True)


@dataclass(frozen=True, kw_only=True)
class Pressure:
    t: tuple[float, ...] = _f("list:time", "commanded pressure schedule: times")
    p: tuple[float, ...] = _f("list:pressure", "commanded pressure schedule: pressures")


@dataclass(frozen=True, kw_only=True)
class Gearbox:
    ratios: tuple[float, ...] = _f("list:dimensionless", "i_g per gear (1 = first)")
    final_drive: float = _f("dimensionless", "i_dg: distribution / axle gearbox ratio", check="gt0")
    gear: int = _f("int", "gear used for the start-up (1-based)", default=1, check="gt0")
    input_inertia: float = _f("inertia", "I2: clutch output side and gearbox input", check="gt0")
    damping: float = _f("rot_damping", "b2: viscous passive resistance on the clutch output side",
                        default=0.0, check="ge0")


@dataclass(frozen=True, kw_only=True)
class Vehicle:
    mass: float = _f("mass", "m_t: total vehicle mass", check="gt0")
    wheel_radius: float = _f("length", "R: wheel radius (the paper says diameter: a misprint)", check="gt0")
    wheelset_inertia: float = _f("inertia", "I3: driven wheelsets and gearbox output", default=0.0, check="ge0")
    davis_a: float = _f("force", "running resistance A (rolling, acts as static friction at rest)",
                        default=0.0, check="ge0")
    davis_b: float = _f("lin_damping", "running resistance B (per m/s)", default=0.0, check="ge0")
    davis_c: float = _f("quad_drag", "running resistance C (per (m/s)^2)", default=0.0, check="ge0")
    grade: float = _f("dimensionless", "track grade, rise / run (0.01 = 10 per mille uphill)", default=0.0)
    adhesion_mass: float = _f("mass", "mass on driven axles (0 = no adhesion check)", default=0.0, check="ge0")
    adhesion_condition: str = _f("str", "rail condition of the adhesion curve", default="dry",
                                 choices=("dry", "wet", "leaf-fall"))
    bogie_mass: float = _f("mass", "mass below the traction link: bogie frames, wheelsets, drive units "
                           "(0 = carbody rigid on the bogies)", default=0.0, check="ge0")
    traction_link_stiffness: float = _f("lin_stiffness", "longitudinal stiffness bogies -> carbody (traction "
                                        "rods / secondary suspension, all bogies together)", default=0.0,
                                        check="ge0")
    traction_link_damping: float = _f("lin_damping", "longitudinal damping bogies -> carbody", default=0.0,
                                      check="ge0")
    hill_hold: bool = _f("bool", "hill-start aid: on an uphill grade a brake holds the car at rest and is "
                         "released as the engine's torque signal builds up the drive force", default=False)
    hill_hold_margin: float = _f("dimensionless", "the hill-start brake's capacity at rest, as a multiple of the "
                                 "grade force", default=1.2, check="ge1")
    hill_hold_release_time: float = _f("time", "time constant of the hill-start brake's release (brake cylinder)",
                                       default=0.3, check="gt0")


@dataclass(frozen=True, kw_only=True)
class Simulation:
    t_end: float = _f("time", "simulated time", default=5.0, check="gt0")
    output_step: float = _f("time", "output sample step", default=1.0e-3, check="gt0")
    rtol: float = _f("dimensionless", "integrator relative tolerance", default=1.0e-10, check="gt0")
    target_speed: float = _f("speed", "vehicle speed whose first reaching metrics.json reports as "
                             "time_to_speed_s (0 = none)", default=0.0, check="ge0")


@dataclass(frozen=True, kw_only=True)
class Comfort:
    jerk_limit: float = _f("jerk", "comfort limit on |jerk| (assumption, no standard gives one)", default=1.0,
                           check="gt0")
    accel_limit: float = _f("acceleration", "comfort limit on |acceleration| (Krasna 2021, standing passengers)",
                            default=1.0, check="gt0")
    jerk_filter_window: float = _f("time", "moving-average window of the passenger acceleration whose derivative "
                                   "is the filtered passenger jerk", default=1.0, check="gt0")


@dataclass(frozen=True, kw_only=True)
class Optimization:
    """Settings of the optimal pressure schedule (:mod:`dmu_control.design.ocp`)."""

    w_jerk: float = _f("dimensionless", "cost weight of the integrated squared jerk, relative to its reference "
                       "(docs/ocp.md: normalised cost)", default=1.0, check="ge0")
    w_energy: float = _f("dimensionless", "cost weight of the clutch slip energy, relative to its reference",
                         default=1.0, check="ge0")
    w_time: float = _f("dimensionless", "cost weight of the engagement time, relative to its reference",
                       default=0.5, check="ge0")
    coordinate_engine: bool = _f("bool", "optimise the engine-speed request together with the clutch pressure",
                                 default=True)
    speed_request_rate: float = _f("angular_acceleration", "rate limit of the engine-speed request",
                                   default=31.4159, check="gt0")
    torque_reserve: float = _f("dimensionless", "share of the full-load torque the governor keeps in reserve "
                               "during the slip phase (0.05 = 5 %)", default=0.05, check="ge0")
    capacity_reserve: float = _f("dimensionless", "share of the clutch's static capacity kept in reserve over the "
                                 "stuck torque after lock-up (0.01 = 1 %)", default=0.01, check="ge0")
    energy_reserve: float = _f("dimensionless", "share of the slip-energy (thermal) limit the optimum keeps in "
                               "reserve for the replay's difference (0.01 = 1 %)", default=0.01, check="share")
    t_max: float = _f("time", "longest allowed engagement time (slip phase) T_max", default=6.0, check="gt0")
    settle_time: float = _f("time", "window after lock-up included in the cost and the replay", default=0.5,
                            check="gt0")
    stall_margin: float = _f("angular_speed", "engine speed kept above engine.stall_speed", default=10.47,
                             check="ge0")
    lockup_margin: float = _f("dimensionless", "static capacity held after lock-up over the peak full-load "
                              "torque (0.3 = 30 %)", default=0.3, check="ge0")
    intervals: int = _f("int", "N: control intervals of the slip phase", default=100, check="gt0")
    settle_intervals: int = _f("int", "intervals of the post-lock-up window (0 = one per 20 ms)", default=0,
                               check="ge0")
    solver: str = _f("str", "NLP solver", default="ipopt", choices=("ipopt", "fatrop"))
    collocation_degree: int = _f("int", "Radau IIA collocation points per interval (1..5)", default=2,
                                 check="gt0")
    # (_f returns a dataclasses.field with default_factory=dict: no shared mutable default)
    solver_options: dict[str, float | int | str | bool] = _f(  # noqa: RUF009
        "table", "options of the NLP solver merged over the tuned ones (e.g. {max_iter = 500})")


@dataclass(frozen=True, kw_only=True)
class Comparison:
    """The other transmission of the same car, for the launch-device comparison
    (:mod:`dmu_control.config.counterpart`): a shipped scenario name or a path relative to this file."""

    converter: str = _f("str", "the same car with a torque-converter transmission (a scenario with [converter]); "
                        "only in a scenario without one", default="")
    mechanical: str = _f("str", "the same car with the friction-launch transmission (no [converter]); only in a "
                         "scenario with a converter", default="")
    demand_speed: float = _f("speed", "launch demand of the device comparison: every device's run lasts until "
                             "the car reaches it (0 = simulation.target_speed)", default=0.0, check="ge0")


SECTIONS: dict[str, tuple[type, bool]] = {
    "meta": (Meta, False),
    "engine": (Engine, True),
    "coupling": (Coupling, False),
    "clutch": (Clutch, False),
    "hydraulics": (Hydraulics, False),
    "converter": (Converter, False),
    "pressure": (Pressure, False),
    "gearbox": (Gearbox, True),
    "vehicle": (Vehicle, True),
    "simulation": (Simulation, False),
    "comfort": (Comfort, False),
    "optimization": (Optimization, False),
    "comparison": (Comparison, False),
}


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A validated scenario; every number in SI units."""

    source: str
    meta: Meta
    engine: Engine
    gearbox: Gearbox
    vehicle: Vehicle
    coupling: Coupling | None = None
    clutch: Clutch | None = None
    hydraulics: Hydraulics = field(default_factory=Hydraulics)
    converter: Converter | None = None
    pressure: Pressure | None = None
    simulation: Simulation = field(default_factory=Simulation)
    comfort: Comfort = field(default_factory=Comfort)
    optimization: Optimization | None = None
    comparison: Comparison | None = None

    @property
    def name(self) -> str:
        return self.meta.name or Path(self.source).stem

    def i_t(self, gear: int | None = None) -> float:
        """Total ratio ``i_t = i_g * i_dg`` of a gear (default: the start-up gear)."""
        g = self.gearbox.gear if gear is None else gear
        return self.gearbox.ratios[g - 1] * self.gearbox.final_drive

    def with_gear(self, gear: int) -> Scenario:
        """A copy using another start-up gear (1-based)."""
        check_gear(self, gear)
        return dataclasses.replace(self, gearbox=dataclasses.replace(self.gearbox, gear=gear))

    def paper(self) -> dict[str, Any]:
        """The parameter set under the paper's symbols (SI units)."""
        c = self.coupling
        cl = self.clutch
        return {
            "I1": self.engine.inertia,
            "I2": self.gearbox.input_inertia,
            "I3": self.vehicle.wheelset_inertia,
            "m_t": self.vehicle.mass,
            "R": self.vehicle.wheel_radius,
            "i_g": list(self.gearbox.ratios),
            "i_dg": self.gearbox.final_drive,
            "k": c.stiffness if c else None,
            "c": c.damping if c else None,
            "b1": self.engine.damping,
            "b2": self.gearbox.damping,
            "S": cl.piston_area if cl else None,
            "f": cl.friction_coefficient if cl else None,
            "n": cl.surfaces if cl else None,
            "R_c": cl.mean_radius if cl else None,
            "p_max": cl.max_pressure if cl else None,
        }

    def to_dict(self) -> dict[str, Any]:
        """Resolved SI parameter set (JSON-ready), with a ``"paper"`` object."""
        out: dict[str, Any] = {"source": self.source}
        for sec in SECTIONS:
            obj = getattr(self, sec)
            out[sec] = None if obj is None else {k: (list(v) if isinstance(v, tuple) else v)
                                                  for k, v in dataclasses.asdict(obj).items()}
        out["paper"] = self.paper()
        out["units"] = units_of_fields()
        return out

    def hash(self) -> str:
        """SHA-256 of the resolved parameter set (independent of formatting)."""
        d = self.to_dict()
        d.pop("source")
        return hashlib.sha256(canonical_json(d).encode()).hexdigest()


def units_of_fields() -> dict[str, str]:
    """SI unit of every ``section.key`` (for reports and ``validate --json``)."""
    from dmu_control.core.units import SI_UNITS

    out = {}
    for sec, (cls, _) in SECTIONS.items():
        for f in dataclasses.fields(cls):
            kind = f.metadata["kind"].removeprefix("list:")
            out[f"{sec}.{f.name}"] = SI_UNITS.get(kind, "") or ("1" if kind in SI_UNITS else kind)
    return out


def _suggest(key: str, valid: list[str]) -> str:
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else f" (valid: {', '.join(valid)})"


_MIN_MAGNITUDE, _MAX_MAGNITUDE = 1e-15, 1e12


def _convert(src: str, key: str, raw: Any, f: dataclasses.Field) -> Any:
    kind: str = f.metadata["kind"]
    check: str = f.metadata["check"]
    choices: tuple[str, ...] = f.metadata["choices"]
    if kind == "table":
        return _table(src, key, raw)
    if kind == "bool":
        if not isinstance(raw, bool):
            raise ScenarioError(src, key, f"expected true or false, got {raw!r}")
        return raw
    if kind.startswith("list:"):
        if not isinstance(raw, list):
            raise ScenarioError(src, key, f"expected a list, got {type(raw).__name__}")
        _check_length(src, key, raw)
        return tuple(_convert_one(src, f"{key}[{i}]", v, kind[5:], check, choices) for i, v in enumerate(raw))
    return _convert_one(src, key, raw, kind, check, choices)


def _convert_one(src: str, k: str, v: Any, kd: str, check: str, choices: tuple[str, ...]) -> Any:
    """One scalar value of kind ``kd`` (``str``, ``int`` or a dimension of :data:`SI_UNITS`), checked."""
    if kd == "str":
        if not isinstance(v, str):
            raise ScenarioError(src, k, f"expected a string, got {type(v).__name__}")
        if choices and v not in choices:
            raise ScenarioError(src, k, f"{v!r} is not one of {', '.join(choices)}")
        return v
    if kd == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise ScenarioError(src, k, f"expected an integer, got {v!r}")
        out: Any = v
    else:
        try:
            out = to_si(v, kd)
        except UnitParseError as exc:
            raise ScenarioError(src, k, str(exc)) from None
    # Values far outside any physical scale overflow the reduced inertias
    # (J / i_t**2) and the integrator; reject them here, with the key.
    if out != 0 and not _MIN_MAGNITUDE <= abs(out) <= _MAX_MAGNITUDE:
        raise ScenarioError(src, k, f"{v!r} is not a plausible value (magnitude outside "
                            f"{_MIN_MAGNITUDE:g}..{_MAX_MAGNITUDE:g} in SI units)")
    if check == "gt0" and not out > 0:
        raise ScenarioError(src, k, f"must be positive, got {v!r}")
    if check == "ge0" and not out >= 0:
        raise ScenarioError(src, k, f"must not be negative, got {v!r}")
    if check == "ge1" and not out >= 1:
        raise ScenarioError(src, k, f"must be at least 1, got {v!r}")
    if check == "share" and not 0 <= out < 1:
        raise ScenarioError(src, k, f"must be a share in [0, 1), got {v!r}")
    return out


def _check_length(src: str, key: str, raw: list[Any]) -> None:
    """A list within the size limits (a pressure schedule may be long, any other table is short)."""
    most = limits.MAX_TOML_TABLE_ROWS if key.startswith("pressure.") else limits.MAX_LIST_LENGTH
    if len(raw) > most:
        hint = " (a longer schedule goes in a CSV file: simulate --pressure FILE.csv)" if key.startswith("pressure.") \
            else ""
        raise ScenarioError(src, key, f"{len(raw)} values, more than the {most} allowed{hint}")


def _table(src: str, key: str, raw: Any) -> dict[str, float | int | str | bool]:
    """A TOML table of options: names to numbers, strings or booleans (passed on as they are)."""
    if not isinstance(raw, dict):
        raise ScenarioError(src, key, f"expected a table {{name = value, ...}}, got {type(raw).__name__}")
    out: dict[str, float | int | str | bool] = {}
    for k, v in raw.items():
        if not isinstance(v, (bool, int, float, str)) or (isinstance(v, float) and not math.isfinite(v)):
            raise ScenarioError(src, f"{key}.{k}", f"expected a finite number, a string or a boolean, got {v!r}")
        out[str(k)] = v
    return out


def _section(src: str, name: str, cls: type, raw: Any) -> Any:
    if not isinstance(raw, dict):
        raise ScenarioError(src, name, f"expected a table [{name}], got {type(raw).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in raw:
        if k not in fields:
            raise ScenarioError(src, f"{name}.{k}", "unknown key" + _suggest(k, list(fields)))
    kw = {}
    for fname, f in fields.items():
        key = f"{name}.{fname}"
        if fname in raw:
            kw[fname] = _convert(src, key, raw[fname], f)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ScenarioError(src, key, "missing required key")
    return cls(**kw)


def _no_default(section: str) -> bool:
    f = {f.name: f for f in dataclasses.fields(Scenario)}.get(section)
    return f is not None and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def from_dict(data: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML mapping.

    Raises
    ------
    ScenarioError
        Naming the source, the key and the reason.
    """
    src = str(source)
    if not isinstance(data, dict):
        raise ScenarioError(src, None, "a scenario must be a table of sections")
    for k in data:
        if k not in SECTIONS:
            raise ScenarioError(src, k, "unknown section" + _suggest(k, list(SECTIONS)))
    kw: dict[str, Any] = {}
    for name, (cls, required) in SECTIONS.items():
        if name in data:
            kw[name] = _section(src, name, cls, data[name])
        elif required:
            raise ScenarioError(src, name, f"missing required section [{name}]")
        elif _no_default(name):  # optional in the file, always present in the Scenario ([meta])
            kw[name] = cls()
    sc = Scenario(source=src, **kw)
    cross_checks(sc)
    return sc


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file.

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        One line naming the file, the key and the reason.
    """
    p = Path(path)
    text = read_text(p, max_bytes=limits.MAX_SCENARIO_BYTES, error=ScenarioError, not_found_hint=shipped_hint())
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(p), None, f"invalid TOML: {exc}") from None
    return from_dict(data, str(p))


def _scenario_dir() -> Path:
    """Shipped scenarios: package data when installed, else the repository's folder."""
    here = Path(__file__).resolve().parent.parent  # the dmu_control package
    for cand in (here / "scenarios", here.parent / "scenarios"):
        if cand.is_dir() and any(cand.glob("*.toml")):
            return cand
    return here.parent / "scenarios"


SCENARIO_DIR = _scenario_dir()


def shipped_scenarios() -> list[Path]:
    """The shipped scenario files (sweep definitions, which have a ``[sweep]`` table, excluded)."""
    out = []
    for p in sorted(SCENARIO_DIR.glob("*.toml")):
        try:
            if "sweep" in tomllib.loads(p.read_text(encoding="utf-8")):
                continue
        except (OSError, tomllib.TOMLDecodeError):
            pass
        out.append(p)
    return out


def shipped_hint() -> str:
    """`` (shipped scenarios: a, b, c)``: what a "file not found" may have meant."""
    names = ", ".join(p.stem for p in shipped_scenarios())
    return f" (shipped scenarios: {names})" if names else ""


def resolve(name_or_path: str | Path) -> Path:
    """Accept a path, or the name of a shipped scenario (``railcar_laden``)."""
    p = Path(name_or_path)
    if p.exists() or p.suffix == ".toml" or p.parent != Path("."):
        return p
    cand = SCENARIO_DIR / f"{name_or_path}.toml"
    return cand if cand.exists() else p


def resolve_reference(ref: str, folder: Path) -> Path | None:
    """A scenario named inside another file (a ``[comparison]`` counterpart, a sweep's base): a bare name
    ``NAME`` is ``NAME.toml`` beside that file when there is one (a user's edited copy is not passed over),
    else the shipped scenario of that name; anything else is a path relative to the file.  None: no such
    file."""
    p = Path(ref)
    if p.suffix != ".toml" and p.parent == Path("."):
        for cand in (folder / f"{ref}.toml", SCENARIO_DIR / f"{ref}.toml"):
            if cand.is_file():
                return cand
    rel = folder / p
    return rel if rel.is_file() else None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by file path or by the name of a shipped scenario.

    Parameters
    ----------
    name_or_path
        A TOML file, or a shipped name such as ``"railcar_laden"``.

    Returns
    -------
    Scenario
        The validated parameters in SI units.
    """
    return load(resolve(name_or_path))


def parameter_field(key: str) -> dataclasses.Field | None:
    """The field of a ``"section.key"`` scenario parameter, or ``None`` when there is none."""
    sec, _, name = key.partition(".")
    cls = SECTIONS.get(sec, (None, False))[0]
    if cls is None:
        return None
    return next((f for f in dataclasses.fields(cls) if f.name == name), None)


def parameter_names() -> list[str]:
    """Every ``"section.key"`` a scenario file may hold."""
    return [f"{sec}.{f.name}" for sec, (cls, _) in SECTIONS.items() for f in dataclasses.fields(cls)]


def suggest_parameter(key: str) -> str:
    """`` (did you mean 'section.key'?)`` for a misspelt parameter (or the valid sections)."""
    return _suggest(key, parameter_names())


def convert_parameter(source: str, key: str, raw: Any, label: str | None = None) -> Any:
    """One value of parameter ``key`` checked and converted as the loader does (units, type, range).

    Cross-checks between keys are not made here (they need the whole
    scenario).  Raises :class:`ScenarioError` naming ``label`` (default ``key``).
    """
    f = parameter_field(key)
    if f is None:
        raise ScenarioError(source, label or key, "not a scenario parameter" + suggest_parameter(key))
    return _convert(source, label or key, raw, f)
