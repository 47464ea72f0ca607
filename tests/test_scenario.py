"""Scenario loading: shipped files, units, the paper's symbols, and bad input.

The hypothesis test throws >= 1000 malformed scenarios (mutations of the
shipped ones) at the loader: it may accept them (when the mutation is
harmless) or raise :class:`ScenarioError`, nothing else.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import pytest
from conftest import SHIPPED, raw_toml, shipped
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from dmu_control import build_drive
from dmu_control.config.scenario import SECTIONS, Scenario, from_dict, load, resolve
from dmu_control.core.errors import ScenarioError
from dmu_control.model.powertrain import VARIANTS

# ---------------------------------------------------------------------------
# Shipped scenarios
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_with_si_values(name):
    sc = shipped(name)
    assert isinstance(sc, Scenario)
    assert sc.name == name
    for sec in SECTIONS:
        obj = getattr(sc, sec)
        if obj is None:
            continue
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            for x in (v if isinstance(v, tuple) else (v,)):
                if isinstance(x, float):
                    assert math.isfinite(x), f"{sec}.{f.name}"


def test_units_are_resolved_at_load_time():
    sc = shipped("railcar_laden")
    assert sc.engine.idle_speed == pytest.approx(700 * 2 * math.pi / 60)
    assert sc.clutch.max_pressure == pytest.approx(16e5)
    assert sc.vehicle.mass == pytest.approx(48000.0)
    assert sc.hydraulics.time_constant == pytest.approx(0.04)
    assert sc.coupling.stiffness == pytest.approx(40000.0)
    assert sc.i_t(1) == pytest.approx(3.43 * 3.3)
    assert sc.i_t() == sc.i_t(sc.gearbox.gear)


def test_empty_railcar_is_lighter_than_laden():
    assert shipped("railcar_empty").vehicle.mass < shipped("railcar_laden").vehicle.mass


@pytest.mark.parametrize("name", SHIPPED)
def test_paper_symbols_in_si(name):
    sc = shipped(name)
    P = sc.to_dict()["paper"]
    assert set(P) == {"I1", "I2", "I3", "m_t", "R", "i_g", "i_dg", "k", "c", "b1", "b2", "S", "f", "n", "R_c",
                      "p_max"}
    assert P["I1"] == sc.engine.inertia
    assert P["I2"] == sc.gearbox.input_inertia
    assert P["I3"] == sc.vehicle.wheelset_inertia
    assert P["m_t"] == sc.vehicle.mass
    assert P["R"] == sc.vehicle.wheel_radius
    assert P["i_g"] == list(sc.gearbox.ratios)
    assert P["k"] == sc.coupling.stiffness
    assert P["S"] == sc.clutch.piston_area
    assert P["p_max"] == sc.clutch.max_pressure
    assert P["n"] == sc.clutch.surfaces


def test_paper_scenario_values_in_si():
    P = shipped("paper_dmmu").paper()
    assert P["m_t"] == pytest.approx(24000.0)
    assert P["p_max"] == pytest.approx(10e5)
    assert P["R"] == pytest.approx(0.40)
    assert P["c"] == 0.0  # reproduces the paper


def test_hash_is_independent_of_formatting_and_changes_with_values():
    d = raw_toml("railcar_laden")
    h0 = from_dict(d, "a.toml").hash()
    d2 = raw_toml("railcar_laden")
    d2["vehicle"]["mass"] = "48000 kg"  # "48 t" written in SI
    assert from_dict(d2, "b.toml").hash() == h0
    d2["vehicle"]["mass"] = "48001 kg"
    assert from_dict(d2, "b.toml").hash() != h0


def test_with_gear_and_check_gear():
    sc = shipped("railcar_laden")
    assert sc.with_gear(3).gearbox.gear == 3
    assert sc.with_gear(3).i_t() == pytest.approx(1.42 * 3.3)
    with pytest.raises(ScenarioError, match=r"gearbox\.gear"):
        sc.with_gear(7)
    with pytest.raises(ScenarioError, match=r"gearbox\.gear"):
        sc.with_gear(0)


def test_resolve_accepts_names_and_paths(tmp_path):
    assert resolve("paper_dmmu").name == "paper_dmmu.toml"
    p = tmp_path / "x.toml"
    assert resolve(p) == p


# ---------------------------------------------------------------------------
# Bad input: each message names the file, the key and the reason
# ---------------------------------------------------------------------------


def _mutated(edit, name="railcar_laden"):
    d = raw_toml(name)
    edit(d)
    return d


def _err(d) -> ScenarioError:
    with pytest.raises(ScenarioError) as ei:
        from_dict(d, "scen.toml")
    assert ei.value.source == "scen.toml"
    assert str(ei.value).startswith("scen.toml: ")
    assert "\n" not in str(ei.value)
    return ei.value


def test_unknown_key_names_the_closest_valid_one():
    e = _err(_mutated(lambda d: d["engine"].update(idle_sped="700 rpm")))
    assert e.key == "engine.idle_sped"
    assert "unknown key" in e.reason and "did you mean 'idle_speed'" in e.reason


def test_unknown_section_names_the_closest_valid_one():
    e = _err(_mutated(lambda d: d.update(vehicel={})))
    assert e.key == "vehicel" and "did you mean 'vehicle'" in e.reason


def test_missing_key_and_section():
    e = _err(_mutated(lambda d: d["vehicle"].pop("mass")))
    assert e.key == "vehicle.mass" and "missing" in e.reason
    e = _err(_mutated(lambda d: d.pop("gearbox")))
    assert e.key == "gearbox" and "missing" in e.reason


@pytest.mark.parametrize("section,key,value,reason", [
    ("engine", "inertia", "heavy", "cannot parse"),
    ("clutch", "surfaces", 10.5, "integer"),
    ("clutch", "surfaces", True, "integer"),
    ("engine", "governor", 3, "string"),
    ("engine", "governor", "turbo", "not one of"),
    ("gearbox", "ratios", 3.43, "list"),
    ("engine", "inertia", [3.0], "number"),
    ("engine", "inertia", float("nan"), "not finite"),
    ("vehicle", "mass", float("inf"), "not finite"),
    ("engine", "inertia", 0.0, "positive"),
    ("engine", "inertia", "-3 kg*m^2", "positive"),
    ("vehicle", "mass", "0 t", "positive"),
    ("vehicle", "mass", "-48000 kg", "positive"),
    ("vehicle", "mass", 48, "has no unit"),  # a bare number for a dimensioned key: its unit would be a guess
    ("vehicle", "mass", "48", "has no unit"),
    ("clutch", "max_temperature_rise", "40 degC", "absolute temperature"),
    ("coupling", "stiffness", "40 kN*m", "per radian"),
    ("engine", "idle_speed", "1/s", "ambiguous"),
    ("coupling", "stiffness", "0 N*m/rad", "positive"),
    ("coupling", "stiffness", "-1.0 N*m/rad", "positive"),
    ("gearbox", "input_inertia", 0, "positive"),
    ("clutch", "max_pressure", "0 bar", "positive"),
    ("clutch", "max_pressure", "-16 bar", "positive"),
    ("clutch", "max_pressure", "15 kg", "wrong dimension"),
    ("clutch", "piston_area", "0.02 m", "wrong dimension"),
    ("clutch", "max_pressure", "16 barz", "cannot parse"),
    ("engine", "damping", "-0.1 N*m*s/rad", "negative"),
    ("clutch", "static_factor", 0.9, "at least 1"),
    ("vehicle", "grade", 0.5, "0.2"),
    ("gearbox", "final_drive", 1e-300, "plausible"),
    ("vehicle", "mass", "1e300 kg", "plausible"),
    ("clutch", "surfaces", 2**80, "plausible"),
    ("optimization", "energy_reserve", 1.0, "share in [0, 1)"),
    ("optimization", "energy_reserve", -0.01, "share in [0, 1)"),
    ("vehicle", "hill_hold_margin", 0.8, "at least 1"),
    ("vehicle", "hill_hold", "yes", "true or false"),
    ("vehicle", "hill_hold_release_time", "0 s", "positive"),
    ("vehicle", "mass", "48 ton", "ambiguous"),  # pint's ton is the US short ton: not read silently
    ("vehicle", "mass", "48 short_ton", "ambiguous"),
])
def test_bad_values_name_key_and_reason(section, key, value, reason):
    e = _err(_mutated(lambda d: d[section].__setitem__(key, value)))
    assert e.key.startswith(f"{section}.{key}")
    assert reason in e.reason


@pytest.mark.parametrize("edit,key", [
    (lambda d: d["engine"].__setitem__("full_load_torque", ["900 N*m"]), "engine.full_load_torque"),
    (lambda d: d["engine"].__setitem__("full_load_speed", ["500 rpm", "500 rpm", "1000 rpm", "1300 rpm",
                                                           "1600 rpm", "1800 rpm", "2100 rpm"]),
     "engine.full_load_speed[1]"),
    (lambda d: d["engine"].__setitem__("rated_speed", "600 rpm"), "engine.rated_speed"),
    (lambda d: d["clutch"].__setitem__("kiss_pressure", "20 bar"), "clutch.kiss_pressure"),
    (lambda d: d["clutch"].__setitem__("mu_factor", [1.0, 1.1]), "clutch.mu_factor"),
    (lambda d: d["pressure"].__setitem__("t", ["0 s", "0.2 s", "0.1 s"]), "pressure.t[2]"),
    (lambda d: d["pressure"].__setitem__("p", ["1 bar", "30 bar", "10 bar"]), "pressure.p"),
    (lambda d: d["pressure"].__setitem__("p", ["1 bar"]), "pressure.p"),
    (lambda d: d["gearbox"].__setitem__("gear", 9), "gearbox.gear"),
    (lambda d: d["gearbox"].__setitem__("ratios", []), "gearbox.ratios"),
    (lambda d: d["gearbox"].__setitem__("ratios", [3.43, -2.0]), "gearbox.ratios[1]"),
    (lambda d: d["simulation"].__setitem__("output_step", "10 s"), "simulation.output_step"),
    (lambda d: d["optimization"].__setitem__("collocation_degree", 7), "optimization.collocation_degree"),
    (lambda d: d["engine"].__setitem__("stall_speed", "800 rpm"), "engine.stall_speed"),  # above idle_speed
    (lambda d: d["simulation"].__setitem__("output_step", "1e-7 s"), "simulation.output_step"),  # 5e7 samples
    (lambda d: d["simulation"].__setitem__("output_step", "1e-15 s"), "simulation.output_step"),
    (lambda d: d["simulation"].__setitem__("t_end", "1e4 s"), "simulation.t_end"),
    (lambda d: d["pressure"].update(t=[f"{i} ms" for i in range(100_001)], p=["1 bar"] * 100_001), "pressure.t"),
    (lambda d: d["engine"].update(full_load_speed=["1 rpm"] * 10_001), "engine.full_load_speed"),
    (lambda d: d["engine"].update(full_load_speed=[], full_load_torque=[]), "engine.full_load_speed"),
    (lambda d: d["vehicle"].__setitem__("adhesion_mass", "100 t"), "vehicle.adhesion_mass"),  # above the mass
    (lambda d: d["clutch"].__setitem__("friction_coefficient", 5), "clutch.friction_coefficient"),
    (lambda d: d["clutch"].__setitem__("max_plate_temperature", "300 K"), "clutch.max_plate_temperature"),
])
def test_cross_checks_name_the_key(edit, key):
    assert _err(_mutated(edit)).key == key


def test_tonnes_and_metric_units_still_read():
    d = _mutated(lambda d: d["vehicle"].__setitem__("mass", "48 tonne"))
    assert from_dict(d, "scen.toml").vehicle.mass == pytest.approx(48000.0)
    d = _mutated(lambda d: d["vehicle"].__setitem__("mass", "48 t"))
    assert from_dict(d, "scen.toml").vehicle.mass == pytest.approx(48000.0)


def test_a_counterpart_or_sweep_base_beside_the_file_comes_before_the_shipped_one(tmp_path):
    """Edited copies of railcar_laden and railcar_dhmu in one folder: the names they give each other are the
    copies, not the shipped files."""
    from dmu_control.config.counterpart import load_counterpart
    from dmu_control.studies.sweep_file import load_sweep

    for name in ("railcar_laden", "railcar_dhmu"):
        (tmp_path / f"{name}.toml").write_text(resolve(name).read_text(encoding="utf-8"), encoding="utf-8")
    other = load_counterpart(load(tmp_path / "railcar_laden.toml"))
    assert other is not None and Path(other.source) == tmp_path / "railcar_dhmu.toml"
    (tmp_path / "s.toml").write_text('[sweep]\nname = "s"\nscenario = "railcar_laden"\nkinds = ["simulation"]\n'
                                     '[sweep.parameters]\n"vehicle.mass" = ["40 t", "48 t"]\n', encoding="utf-8")
    assert Path(load_sweep(tmp_path / "s.toml").base_source) == tmp_path / "railcar_laden.toml"


def test_size_limits_are_the_documented_ones():
    from dmu_control.core import limits

    ok = _mutated(lambda d: d["simulation"].update(t_end="200 s", output_step="1 ms"))  # 2e5 samples: the limit
    assert from_dict(ok, "ok.toml").simulation.t_end == 200.0
    err = _err(_mutated(lambda d: d["simulation"].update(t_end="201 s", output_step="1 ms")))
    assert err.key == "simulation.output_step" and str(limits.MAX_OUTPUT_SAMPLES) in err.reason
    assert "CSV" in _err(_mutated(lambda d: d["pressure"].update(t=["1 s"] * 100_001, p=["1 bar"] * 100_001))).reason


def test_a_fifo_a_folder_and_a_huge_file_are_refused_without_reading(tmp_path):
    import os

    from dmu_control.core.limits import MAX_SCENARIO_BYTES

    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)  # reading it would block until a writer appears
    with pytest.raises(ScenarioError, match="not a regular file"):
        load(fifo)
    with pytest.raises(ScenarioError, match="is a folder"):
        load(tmp_path)
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:
        fh.truncate(MAX_SCENARIO_BYTES + 1)  # sparse: costs no disk
    with pytest.raises(ScenarioError, match="too large"):
        load(big)


def test_load_reports_file_errors_as_scenario_errors(tmp_path):
    with pytest.raises(ScenarioError, match="file not found") as ei:
        load(tmp_path / "nope.toml")
    assert "shipped scenarios: paper_dmmu, railcar_dhmu, railcar_empty, railcar_laden" in str(ei.value)
    bad = tmp_path / "bad.toml"
    bad.write_text("[engine\ninertia = 3\n")
    with pytest.raises(ScenarioError, match="invalid TOML") as ei:
        load(bad)
    assert str(bad) in str(ei.value)
    nan = tmp_path / "nan.toml"
    text = resolve("railcar_laden").read_text().replace('inertia = "3.0 kg*m^2"', "inertia = nan")
    assert "inertia = nan" in text
    nan.write_text(text)
    with pytest.raises(ScenarioError, match=r"engine\.inertia: .*not finite"):
        load(nan)


def test_control_characters_in_keys_stay_on_one_line():
    e = _err(_mutated(lambda d: d["engine"].update({"idle\nspeed": 1.0})))
    assert "idle\\nspeed" in str(e)


def test_meta_section_is_optional():
    d = raw_toml("railcar_laden")
    del d["meta"]
    sc = from_dict(d, "some/dir/my_car.toml")
    assert sc.name == "my_car"


def test_not_a_table():
    with pytest.raises(ScenarioError):
        from_dict([1, 2, 3])  # type: ignore[arg-type]
    with pytest.raises(ScenarioError, match="engine"):
        from_dict({**raw_toml("railcar_laden"), "engine": 5})


# ---------------------------------------------------------------------------
# Fuzzing: only ScenarioError, never another exception
# ---------------------------------------------------------------------------

_BASES = {n: raw_toml(n) for n in SHIPPED}
_LEAVES = sorted({(s, k) for d in _BASES.values() for s, sec in d.items() for k in sec})
_LISTS = sorted({(s, k) for d in _BASES.values() for s, sec in d.items() for k, v in sec.items()
                 if isinstance(v, list)})
_SECTIONS = sorted(SECTIONS)

_garbage_str = st.sampled_from([
    "15 kg", "nan bar", "-3 m", "1e999 Pa", "12 furlongs", "rpm", "3 m/0", "", " ", "(((", "0 kg*m^2",
    "-1 N*m/rad", "inf", "-inf", "1e-400 s", "9**9**9 m", "2^100000 Pa", "1 m)", "10 degC", "5 % bar",
    "0x10", "1_000 N", "true", "1,5 bar", "NaN", "1 / s", "kg", "-0", "3 rad/s/s",
])
_garbage = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.integers(-2**70, 2**70),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12), _garbage_str,
    st.lists(st.one_of(st.floats(allow_nan=True), _garbage_str, st.integers(-5, 5)), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)
_mutation = st.one_of(
    st.tuples(st.just("del_key"), st.sampled_from(_LEAVES)),
    st.tuples(st.just("del_section"), st.sampled_from(_SECTIONS)),
    st.tuples(st.just("set"), st.sampled_from(_LEAVES), _garbage),
    st.tuples(st.just("scale"), st.sampled_from(_LEAVES), st.sampled_from([-1.0, 0.0, 1e-300, 1e300, 0.5, 2.0])),
    st.tuples(st.just("unknown_key"), st.sampled_from(_SECTIONS), st.text(min_size=1, max_size=10)),
    st.tuples(st.just("unknown_section"), st.text(min_size=1, max_size=10)),
    st.tuples(st.just("list_len"), st.sampled_from(_LISTS), st.integers(0, 8)),
    st.tuples(st.just("set_section"), st.sampled_from(_SECTIONS), _garbage),
)


def _scale(v, f):
    """Multiply a number, or the number inside a quantity string, by f."""
    if isinstance(v, bool):
        return v
    if isinstance(v, (int, float)):
        return v * f
    if isinstance(v, str):
        head, _, unit = v.partition(" ")
        try:
            return f"{float(head) * f!r} {unit}".strip()
        except ValueError:
            return v
    if isinstance(v, list):
        return [_scale(x, f) for x in v]
    return v


def _apply(d, mut):
    op = mut[0]
    if op == "del_key":
        s, k = mut[1]
        if isinstance(d.get(s), dict):
            d[s].pop(k, None)
    elif op == "del_section":
        d.pop(mut[1], None)
    elif op == "set":
        (s, k), v = mut[1], mut[2]
        if isinstance(d.get(s), dict):
            d[s][k] = v
    elif op == "scale":
        (s, k), f = mut[1], mut[2]
        if isinstance(d.get(s), dict) and k in d[s]:
            d[s][k] = _scale(d[s][k], f)
    elif op == "unknown_key":
        if isinstance(d.get(mut[1]), dict):
            d[mut[1]][mut[2]] = 1.0
    elif op == "unknown_section":
        d[mut[1]] = {}
    elif op == "list_len":
        (s, k), n = mut[1], mut[2]
        if isinstance(d.get(s), dict) and isinstance(d[s].get(k), list):
            v = d[s][k]
            d[s][k] = (v * (n // max(len(v), 1) + 1))[:n] if v else [1.0] * n
    elif op == "set_section":
        d[mut[1]] = mut[2]


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(SHIPPED), st.lists(_mutation, min_size=1, max_size=4))
def test_fuzzed_scenarios_raise_only_scenario_errors(name, mutations):
    d = copy.deepcopy(_BASES[name])
    for m in mutations:
        _apply(d, m)
    try:
        sc, err = from_dict(d, "fuzz.toml"), None
    except ScenarioError as exc:
        sc, err = None, str(exc)
    if err is not None:
        assert err.startswith("fuzz.toml: ")
        assert "\n" not in err
        event("rejected")
        return
    event("accepted")
    # accepted: every drive it supports must build (what the loader lets through is usable)
    for v in VARIANTS:
        try:
            drive = build_drive(sc, v)
        except ScenarioError:
            continue
        assert drive.chain.n_clusters >= 2
