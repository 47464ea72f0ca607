"""One pint registry; quantity strings are turned into SI floats at load time.

No pint ``Quantity`` leaves this module: everything downstream (CasADi,
python-control) sees plain floats in SI units.  The registry is built on the
first quantity string (importing pint and building it costs about a second),
so modules that only need :data:`RPM` or :data:`BAR`, and a plain-number
scenario, never pay for it.
"""

from __future__ import annotations

import math
import re
from functools import cache, lru_cache
from typing import Any

#: The physical dimension of each kind of quantity used in scenarios, given as
#: the SI unit string the value is converted to.
SI_UNITS: dict[str, str] = {
    "dimensionless": "",
    "time": "s",
    "length": "m",
    "area": "m**2",
    "mass": "kg",
    "density": "kg/m**3",
    "inertia": "kg*m**2",
    "angle": "rad",
    "angular_speed": "rad/s",
    "angular_acceleration": "rad/s**2",
    "torque": "N*m",
    "stiffness": "N*m/rad",
    "rot_damping": "N*m*s/rad",
    "pressure": "Pa",
    "pressure_rate": "Pa/s",
    "force": "N",
    "lin_damping": "N*s/m",
    "quad_drag": "N*s**2/m**2",
    "speed": "m/s",
    "acceleration": "m/s**2",
    "jerk": "m/s**3",
    "energy": "J",
    "power": "W",
    "heat_capacity": "J/K",
    "temperature_diff": "K",
    "temperature": "K",
    "lin_stiffness": "N/m",
    "thermal_conductance": "W/K",
    "specific_energy": "J/m**2",
    "specific_power": "W/m**2",
}


class UnitParseError(ValueError):
    """A quantity string that is not a number with a unit of the right dimension."""


class SIValue(float):
    """A number already in SI units, handed over by code, not read from a file.

    :func:`to_si` takes it as it is, where a bare number in a scenario file
    is refused for a dimensioned key: a sweep's value drawn from a
    ``{min, max}`` range is one (it was converted from the range's unit
    strings), so the scenario loader can check it like any other value.
    """


#: The unit a bare number would silently be read in, as shown in messages (``kg*m**2`` -> ``kg*m^2``).
def _shown(si: str) -> str:
    return si.replace("**", "^")


#: Angle units are dimensionless in pint, so N*m and N*m/rad, or Hz and rad/s, convert into each other
#: without a word; the exponent of ``radian`` in the base units tells them apart.  A frequency unit
#: (``hertz``) counts as cycles per second: one cycle is 2 pi radians.
_ANGLE = "radian"
_CYCLE_SUFFIX = "hertz"

#: Units whose everyday meaning differs from pint's: refused rather than read silently one way (pint's
#: canonical name -> why, and what to write).
_AMBIGUOUS = {
    "ton": "'ton' is ambiguous (pint reads it as the US short ton, 907.2 kg): write t or tonne for 1000 kg, "
           "long_ton for 1016 kg, or lb",
    "horsepower": "'hp' is ambiguous (745.7 W mechanical, 735.5 W metric): write kW, or metric_horsepower",
}

_OFFSET_HINT = ("an absolute temperature (degC and degF have an offset); a temperature difference "
                "takes K or delta_degC")


@cache
def _registry() -> Any:
    """The one pint registry (built on first use).

    Offset units are not converted silently (``autoconvert_offset_to_baseunit``
    off): with it, ``"25 kJ/degC"`` reads degC as the absolute 274.15 K.
    """
    import pint

    ureg = pint.UnitRegistry(autoconvert_offset_to_baseunit=False)
    ureg.define("rpm_ = revolution / minute")  # alias; pint already knows rpm
    return ureg


@cache
def _unit(si: str) -> Any:
    ureg = _registry()
    return ureg.Unit(si) if si else ureg.dimensionless


@cache
def _angle_power(si: str) -> float:
    """Exponent of radian in the SI unit of a kind (``rad/s``: 1, ``N*m/rad``: -1, ``N*m``: 0)."""
    return float(dict(_registry().Quantity(1.0, _unit(si)).to_base_units()._units).get(_ANGLE, 0))


def to_si(value: object, kind: str) -> float:
    """Convert a scenario value (quantity string or, where allowed, a bare number) to an SI float.

    Parameters
    ----------
    value : str, float or int
        A string such as ``"800 rpm"``, ``"15 bar"``, ``"42 t"``.  A bare
        number (or a string without a unit) is accepted only for
        dimensionless kinds, as zero of a kind that is not an absolute
        temperature (zero has no unit) and as an :class:`SIValue`; anywhere
        else its unit would be a guess.
    kind : str
        A key of :data:`SI_UNITS` naming the expected dimension.

    Returns
    -------
    float
        The value in SI units.

    Raises
    ------
    UnitParseError
        If the value is not numeric, not finite, has an unknown unit or the
        wrong dimension, needs a unit it does not have, or is an absolute
        temperature where a temperature difference is meant.

    Notes
    -----
    Dimensions are compared strictly: angles count (a stiffness is N*m/rad,
    a torque N*m, and one is not accepted for the other), a frequency in Hz
    is an angular speed of 2 pi f rad/s, and a bare ``1/s`` for an angular
    speed is refused as ambiguous.  Offset temperature units (degC, degF)
    are accepted only for an absolute temperature (kind ``temperature``).
    """
    if isinstance(value, bool):
        raise UnitParseError(f"expected a number or a quantity string, got {value!r}")
    if isinstance(value, SIValue):
        out = float(value)
    elif isinstance(value, (int, float)):
        out = float(value)
        if math.isfinite(out):
            _check_bare(out, kind, repr(value))
    elif isinstance(value, str):
        out = _parse(value, kind)
    else:
        raise UnitParseError(f"expected a number or a quantity string, got {type(value).__name__}")
    if not math.isfinite(out):
        raise UnitParseError(f"value {value!r} is not finite")
    return out


def _check_bare(number: float, kind: str, text: str) -> None:
    """Refuse a number without a unit for a dimensioned kind (zero excepted, but not as a temperature)."""
    si = SI_UNITS[kind]
    if si and (number != 0.0 or kind == "temperature"):
        shown = _shown(si)
        raise UnitParseError(f"{text} has no unit: give one (expected {shown}, e.g. \"{text.strip(chr(39))} {shown}\")")


class _Bad(Exception):
    """A unit problem found once per unit text; ``{v}`` in the reason is replaced by the value."""


# An exponent in a quantity string must be a short literal (m^2, s**-1): pint
# evaluates numeric powers exactly, so "9**9**9 m" would hang the loader.
_POWER = re.compile(r"(\*\*|\^)\s*(\(\s*)?([-+]?[\d.]*)(\s*\))?")
# "<number> <unit>": the unit text holds no digit except an integer exponent, so it means the same
# alone as after the number (the number multiplies the whole unit, as in pint's own reading).
_NUMBER = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_DIGIT_GROUPS = re.compile(r"\d_|_\d")
_LETTERS = r"[A-Za-z_%\u00b0\u00b5\u03bc\u03a9]"
_SIMPLE = re.compile(rf"\s*({_NUMBER})\s*({_LETTERS}(?:{_LETTERS}|[ */]|(?:\*\*|\^)\s*-?\d+)*)?\s*")


def _check_exponents(text: str) -> None:
    for m in _POWER.finditer(text):
        rest = text[m.end():].lstrip()
        num, opened, closed = m.group(3), m.group(2), m.group(4)
        try:
            small = abs(float(num)) <= 100.0
        except ValueError:
            small = False
        if not small or bool(opened) != bool(closed) or rest.startswith(("**", "^")):
            raise _Bad("cannot parse quantity {v} (exponents must be plain numbers up to 100)")


def _parse(value: str, kind: str) -> float:
    """Quantity string -> SI float.

    The common ``"<number> <unit>"`` form costs a regular expression and a
    factor cached per unit text, so tables of a million values load in about
    a second; anything else (and an absolute temperature, whose conversion
    has an offset) goes through pint's full parser.
    """
    text = value.strip()
    if not text:
        raise UnitParseError("empty quantity string")
    if len(text) > 200:
        raise UnitParseError(f"quantity string too long ({len(text)} characters)")
    if "_" in text and _DIGIT_GROUPS.search(text):  # Python's float() and pint read "1_0" as 10: not a number in a file
        raise UnitParseError(f"cannot parse quantity {value!r} (digit separators are not allowed)")
    try:
        m = _SIMPLE.fullmatch(text)
        if m is None:
            return _parse_full(text, kind)
        number, unit_text = float(m.group(1)), (m.group(2) or "").strip()
        if not unit_text:
            _check_bare(number, kind, repr(value))
            return number
        if kind == "temperature":
            return _absolute_temperature(number, unit_text)
        return number * _factor(unit_text, kind)
    except _Bad as bad:
        raise UnitParseError(bad.args[0].format(v=repr(value))) from None


@lru_cache(maxsize=4096)
def _parse_full(text: str, kind: str) -> float:
    import pint

    _check_exponents(text)
    try:
        q = _registry().Quantity(text)
    except pint.OffsetUnitCalculusError:
        raise _Bad("{v} holds " + _OFFSET_HINT) from None
    except Exception as exc:  # noqa: BLE001 - pint raises several unrelated types
        raise _Bad(f"cannot parse quantity {{v}} ({type(exc).__name__})") from None
    if not isinstance(q, pint.Quantity):  # a bare number inside a string
        try:
            number = float(q)
        except Exception as exc:  # noqa: BLE001 - as above: whatever pint raises is a bad value
            raise _Bad(f"cannot convert {{v}} ({type(exc).__name__})") from None
        if math.isfinite(number):
            _check_bare(number, kind, repr(text))
        return number
    if kind == "temperature":
        raise _Bad("cannot parse {v} as a temperature (write a number and a unit: \"20 degC\", \"293.15 K\")")
    try:
        magnitude = float(q.magnitude)
    except Exception as exc:  # noqa: BLE001 - as above
        raise _Bad(f"cannot convert {{v}} ({type(exc).__name__})") from None
    return magnitude * _units_factor(q.units, kind)


def _absolute_temperature(number: float, unit_text: str) -> float:
    """An absolute temperature in K: offset units (degC, degF) convert with their offset here only."""
    try:
        q = _registry().Quantity(number, unit_text)
        return float(q.to(_unit(SI_UNITS["temperature"])).magnitude)
    except Exception as exc:  # noqa: BLE001 - pint raises several unrelated types
        raise _Bad(f"{{v}} is not a temperature ({type(exc).__name__})") from None


@lru_cache(maxsize=1024)
def _factor(unit_text: str, kind: str) -> float:
    """SI factor of a unit text such as ``"kN*m/rad"`` for ``kind`` (cached per unit text)."""
    import pint

    _check_exponents(unit_text)
    try:
        q = _registry().Quantity(unit_text)
    except pint.OffsetUnitCalculusError:
        raise _Bad("{v} holds " + _OFFSET_HINT) from None
    except Exception as exc:  # noqa: BLE001 - pint raises several unrelated types
        raise _Bad(f"cannot parse quantity {{v}} ({type(exc).__name__})") from None
    if not isinstance(q, pint.Quantity):
        raise _Bad("cannot parse quantity {v}")
    return float(q.magnitude) * _units_factor(q.units, kind)


def _units_factor(units: Any, kind: str) -> float:
    """Factor converting a magnitude in ``units`` to the SI unit of ``kind``, dimensions checked strictly."""
    import pint

    si = SI_UNITS[kind]
    for name in dict(units._units):
        if name in _AMBIGUOUS:
            raise _Bad("{v}: " + _AMBIGUOUS[name])
    one = _registry().Quantity(1.0, units)
    if not one._is_multiplicative:
        example = " (e.g. \"40 K\" or \"40 delta_degC\")" if kind == "temperature_diff" else ""
        raise _Bad("{v} is " + _OFFSET_HINT + example)
    want = _shown(si) or "dimensionless"
    cycles = sum(p for name, p in dict(units._units).items() if name.endswith(_CYCLE_SUFFIX))
    try:
        angle = dict(one.to_base_units()._units).get(_ANGLE, 0)
        factor = float(one.to(_unit(si)).magnitude)
    except pint.DimensionalityError:
        raise _Bad(f"{{v}} has the wrong dimension: expected something convertible to {want}") from None
    except Exception as exc:  # noqa: BLE001 - as above
        raise _Bad(f"cannot convert {{v}} ({type(exc).__name__})") from None
    expected = _angle_power(si)
    if angle + cycles != expected:
        if kind == "angular_speed" and angle + cycles == 0:
            raise _Bad("{v} is ambiguous for an angular speed: give rad/s, rpm or Hz")
        per = {1.0: " (an angle: rad, deg, rev)", -1.0: " (per radian)"}.get(expected, " (without an angle)")
        raise _Bad(f"{{v}} has the wrong dimension: expected {want}{per}")
    return factor * (2.0 * math.pi) ** cycles


RPM = 2.0 * math.pi / 60.0  #: rad/s per rpm
BAR = 1.0e5  #: Pa per bar
KMH = 1.0 / 3.6  #: m/s per km/h
