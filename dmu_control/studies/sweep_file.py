"""Sweep files: TOML with a ``[sweep]`` table -> a checked :class:`Sweep`.

Every key and value is checked as a scenario's would be, before any point is
computed: the keys of ``[sweep]`` (with the closest valid name for a typo),
their types and ranges, each parameter's name (``"section.key"``, "did you
mean" included) and each listed value through the scenario loader's own
converter (units, type, range; :func:`dmu_control.config.scenario.convert_parameter`).
A ``{min, max}`` range is only for a continuous parameter in random mode
(not for a gear, a cylinder count, a governor type or a list such as the
gear ratios).  The number of points the file implies is computed without
building them and refused above :data:`~dmu_control.core.limits.MAX_SWEEP_POINTS`.
Cross-checks between keys (a gear beyond the gearbox's) need the whole point
and are made when the point is built: such a point is recorded as failed.
"""

from __future__ import annotations

import difflib
import hashlib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dmu_control.core import limits
from dmu_control.core.errors import InputError
from dmu_control.core.inputs import read_text
from dmu_control.core.output import canonical_json
from dmu_control.core.units import SIValue

KINDS: tuple[str, ...] = ("simulation", "modal", "optimisation")
KIND_ALIASES = {"optimization": "optimisation", "simulate": "simulation", "modes": "modal"}
SWEEP_KEYS = ("name", "scenario", "kind", "kinds", "mode", "samples", "seed", "parameters")
MODES = ("grid", "random")
#: Field kinds a ``{min, max}`` range can be drawn for: continuous quantities (not counts, names, lists).
_NOT_CONTINUOUS = {"int": "an integer", "str": "a name", "bool": "a switch", "table": "a table"}
DEFAULT_BASE = "railcar_laden"


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file.

    Attributes
    ----------
    name : str
    base : dict
        The base scenario's raw TOML mapping.
    base_source : str
        Path of the base scenario.
    kinds : tuple of str
    parameters : dict
        ``"section.key"`` -> list of values (grid / choice) or ``{"min", "max"}``.
    mode : str
        ``grid`` or ``random``.
    samples, seed : int
        Random mode only.
    source : str
        The sweep file.
    """

    name: str
    base: dict[str, Any]
    base_source: str
    kinds: tuple[str, ...]
    parameters: dict[str, Any]
    mode: str = "grid"
    samples: int = 0
    seed: int = 0
    source: str = "<sweep>"


def _suggest(key: str, valid: list[str] | tuple[str, ...]) -> str:
    close = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else f" (valid: {', '.join(valid)})"


def resolve_sweep(name_or_path: str | Path) -> Path:
    """A sweep file's path: as given, else a shipped file of that name (``sweep_example``)."""
    from dmu_control.config.scenario import resolve

    return Path(resolve(name_or_path))


def shipped_sweeps() -> list[str]:
    """Names of the shipped sweep files."""
    from dmu_control.config.scenario import SCENARIO_DIR, shipped_scenarios

    scen = set(shipped_scenarios())
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml") if p not in scen)


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file (a path, or the name of a shipped one).

    Raises
    ------
    InputError
        One line naming the file, the key and the reason.
    """
    p = resolve_sweep(path)
    src = str(p)
    hint = f" (shipped sweep files: {', '.join(shipped_sweeps())})"
    text = read_text(p, max_bytes=limits.MAX_SCENARIO_BYTES, not_found_hint=hint)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(src, None, f"invalid TOML: {exc}") from None
    if isinstance(data, dict) and "sweep" not in data and "engine" in data:
        raise InputError(src, None, "is a scenario, not a sweep file (no [sweep] table)" + hint)
    return sweep_from_dict(data, src, p.parent, default_name=p.stem)


def sweep_from_dict(data: Any, source: str = "<sweep>", base_dir: str | Path = ".",
                    default_name: str = "sweep") -> Sweep:
    """A :class:`Sweep` from a parsed sweep file (``base_dir``: where a relative base scenario is found).

    Raises
    ------
    InputError
        One line naming ``source``, the key and the reason.
    """
    src = source
    sw = _sweep_table(src, data)
    name = _name(src, sw.get("name", default_name))
    base_path, base = _base_scenario(src, Path(base_dir), sw.get("scenario", DEFAULT_BASE))
    kinds = _kinds(src, sw)
    mode = sw.get("mode", "grid")
    if not isinstance(mode, str) or mode not in MODES:
        raise InputError(src, "sweep.mode", f"must be \"grid\" or \"random\", got {mode!r}")
    samples, seed = _random_settings(src, sw, mode)
    params = _parameters(src, sw.get("parameters"), mode)
    n = count_points(params, mode, samples)
    if n > limits.MAX_SWEEP_POINTS:
        key = "sweep.samples" if mode == "random" else "sweep.parameters"
        raise InputError(src, key, f"{n:.4g} points, more than the {limits.MAX_SWEEP_POINTS} a sweep may have")
    if n * len(kinds) > limits.MAX_SWEEP_TASKS:
        raise InputError(src, "sweep.kinds", f"{n} points x {len(kinds)} kinds are {n * len(kinds)} evaluations, "
                                             f"more than the {limits.MAX_SWEEP_TASKS} allowed")
    return Sweep(name, base, str(base_path), kinds, params, mode, samples, seed, src)


def _sweep_table(src: str, data: Any) -> dict[str, Any]:
    """The ``[sweep]`` table of a file, its keys checked."""
    if not isinstance(data, dict):
        raise InputError(src, None, "a sweep file must be a table")
    sw = data.get("sweep")
    if not isinstance(sw, dict):
        raise InputError(src, "sweep", "a sweep file needs a top-level [sweep] table")
    for k in data:
        if k != "sweep":
            raise InputError(src, k, "unknown table (everything goes under [sweep])")
    for k in sw:
        if k not in SWEEP_KEYS:
            raise InputError(src, f"sweep.{k}", "unknown key" + _suggest(k, SWEEP_KEYS))
    return sw


def _name(src: str, name: Any) -> str:
    if not isinstance(name, str) or not name.strip() or len(name) > 200 or not name.isprintable():
        raise InputError(src, "sweep.name", f"must be a short printable string, got {name!r}"[:240])
    return name


def _base_scenario(src: str, base_dir: Path, name: Any) -> tuple[Path, dict[str, Any]]:
    """Path and raw TOML of the base scenario (``NAME.toml`` beside the sweep file, a shipped name, or a path
    relative to the sweep file)."""
    from dmu_control.config.scenario import load, resolve, resolve_reference

    if not isinstance(name, str) or not name.strip():
        raise InputError(src, "sweep.scenario", f"must be a scenario file or a shipped name, got {name!r}"[:240])
    found = resolve_reference(name, base_dir)
    base_path = found if found is not None else Path(resolve(name))
    if not base_path.is_file():
        from dmu_control.config.scenario import shipped_hint

        raise InputError(src, "sweep.scenario", f"{name!r}: no such scenario file{shipped_hint()}"[:300])
    try:
        st = base_path.stat()
        stamp = (str(base_path.resolve()), st.st_mtime_ns, st.st_size)
    except OSError:
        stamp = None
    if stamp is not None and stamp in _BASES:
        return base_path, _BASES[stamp]
    load(base_path)  # validates the base scenario (ScenarioError names it)
    raw = tomllib.loads(base_path.read_text(encoding="utf-8"))
    if stamp is not None:
        _BASES.clear()  # one entry: a study reads one base scenario, often (validate, tests)
        _BASES[stamp] = raw
    return base_path, raw


#: The last base scenario read, by (path, mtime, size): shared, read-only (points deep-copy it).
_BASES: dict[tuple[str, int, int], dict[str, Any]] = {}


def _kinds(src: str, sw: dict[str, Any]) -> tuple[str, ...]:
    if "kind" in sw and "kinds" in sw:
        raise InputError(src, "sweep.kinds", "give either kind or kinds, not both")
    key = "sweep.kind" if "kind" in sw else "sweep.kinds"
    raw = sw.get("kind", sw.get("kinds", ["simulation"]))
    items = [raw] if isinstance(raw, str) else raw
    if not isinstance(items, list):
        raise InputError(src, key, f"expected a point kind or a list of them ({', '.join(KINDS)}), got {raw!r}"[:240])
    if not items:
        raise InputError(src, key, f"needs at least one point kind ({', '.join(KINDS)})")
    out: list[str] = []
    for i, k in enumerate(items):
        where = key if isinstance(raw, str) else f"{key}[{i}]"
        if not isinstance(k, str):
            raise InputError(src, where, f"expected a point kind name, got {k!r}"[:240])
        k2 = KIND_ALIASES.get(k, k)
        if k2 not in KINDS:
            raise InputError(src, where, f"unknown point kind {k!r}{_suggest(k, KINDS)}"[:240])
        if k2 in out:
            raise InputError(src, where, f"point kind {k2!r} given twice")
        out.append(k2)
    return tuple(out)


def _int(src: str, key: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(src, key, f"expected an integer, got {v!r}"[:240])
    if not lo <= v <= hi:
        raise InputError(src, key, f"must lie in {lo}..{hi:.4g}, got {v}")
    return v


def _random_settings(src: str, sw: dict[str, Any], mode: str) -> tuple[int, int]:
    """``samples`` and ``seed``: integers, for random mode only (a grid would ignore them silently)."""
    if mode != "random":
        for k in ("samples", "seed"):
            if k in sw:
                raise InputError(src, f"sweep.{k}", "only used with mode = \"random\"")
        return 0, 0
    if "samples" not in sw:
        raise InputError(src, "sweep.samples", "random mode needs samples (the number of points)")
    samples = _int(src, "sweep.samples", sw["samples"], 1, limits.MAX_SWEEP_POINTS)
    seed = _int(src, "sweep.seed", sw.get("seed", 0), 0, 2**64 - 1)
    return samples, seed


def _parameters(src: str, params: Any, mode: str) -> dict[str, Any]:
    """``[sweep.parameters]`` checked: scenario keys, lists of valid values (or ``{min, max}`` ranges)."""
    from dmu_control.config.scenario import parameter_field, suggest_parameter

    if not isinstance(params, dict) or not params:
        raise InputError(src, "sweep.parameters", "needs at least one \"section.key\" = [values]")
    out: dict[str, Any] = {}
    for key, vals in params.items():
        where = f"sweep.parameters.{key}"
        f = parameter_field(key)
        if f is None:
            raise InputError(src, where, "not a scenario parameter" + suggest_parameter(key))
        if isinstance(vals, dict):
            out[key] = _range(src, where, key, vals, f, mode)
        elif isinstance(vals, list):
            out[key] = _values(src, where, key, vals)
        else:
            raise InputError(src, where, f"needs a list of values, got {type(vals).__name__}")
    return out


def _values(src: str, where: str, key: str, vals: list[Any]) -> list[Any]:
    from dmu_control.config.scenario import convert_parameter

    if not vals:
        raise InputError(src, where, "needs a non-empty list of values")
    if len(vals) > limits.MAX_SWEEP_POINTS:
        raise InputError(src, where, f"{len(vals)} values, more than the {limits.MAX_SWEEP_POINTS} allowed")
    for i, v in enumerate(vals):
        convert_parameter(src, key, v, f"{where}[{i}]")  # units, type and range of each value
    return list(vals)


def _range(src: str, where: str, key: str, vals: dict[str, Any], f: Any, mode: str) -> dict[str, float]:
    from dmu_control.config.scenario import convert_parameter

    if mode != "random":
        raise InputError(src, where, "a range {min, max} needs mode = \"random\" (a grid takes a list)")
    if set(vals) != {"min", "max"}:
        raise InputError(src, where, f"a range has exactly the keys min and max, got {', '.join(map(str, vals))}")
    kind = f.metadata["kind"]
    what = "a list" if kind.startswith("list:") else _NOT_CONTINUOUS.get(kind)
    if what is not None:
        raise InputError(src, where, f"is {what}, not a continuous quantity: give a list of values to choose from")
    lo = convert_parameter(src, key, vals["min"], f"{where}.min")
    hi = convert_parameter(src, key, vals["max"], f"{where}.max")
    if not lo <= hi:
        raise InputError(src, where, f"min {vals['min']!r} is above max {vals['max']!r}")
    return {"min": vals["min"], "max": vals["max"], "min_si": float(lo), "max_si": float(hi)}


def count_points(params: dict[str, Any], mode: str, samples: int) -> int:
    """Points a sweep implies (a grid's product of list lengths), without building them."""
    if mode == "random":
        return samples
    return math.prod(len(v) for v in params.values())


def range_value(spec: dict[str, Any], u: float) -> SIValue:
    """The value at ``u`` in [0, 1) of a checked ``{min, max}`` range, in SI units."""
    lo, hi = spec["min_si"], spec["max_si"]
    return SIValue(lo + (hi - lo) * u)


def sweep_key(sw: Sweep) -> str:
    """A hash of what defines a sweep's results (base, kinds, parameters, mode, samples, seed)."""
    text = canonical_json([sw.base, list(sw.kinds), sw.parameters, sw.mode, sw.samples, sw.seed])
    return hashlib.sha256(text.encode()).hexdigest()[:16]
