"""Engagement limits: one reading of "no rate limit", the stall margin, the continuation after lock-up."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dmu_control import build_drive
from dmu_control.config.scenario import load, resolve
from dmu_control.core.errors import ModelError
from dmu_control.core.units import BAR
from dmu_control.design.baselines import ramp_grid
from dmu_control.design.limits import (
    FULL_STROKE_TIME,
    command_rate,
    engagement_limits,
    min_engine_speed,
    pressure_rate_limit,
    role,
)
from dmu_control.design.ocp import PressureOCP


@pytest.fixture(scope="module")
def laden():
    return load(resolve("railcar_laden"))


def _no_rate_limit(sc):
    return dataclasses.replace(sc, clutch=dataclasses.replace(sc.clutch, max_pressure_rate=0.0))


def test_rate_limit_zero_means_none_and_one_finite_rate_everywhere(laden):
    assert pressure_rate_limit(laden) == command_rate(laden) == laden.clutch.max_pressure_rate
    free = _no_rate_limit(laden)
    cl = free.clutch
    stroke = (cl.max_pressure - cl.kiss_pressure) / FULL_STROKE_TIME
    assert math.isinf(pressure_rate_limit(free)) and command_rate(free) == pytest.approx(stroke)
    lim = engagement_limits(build_drive(free, "lamellar"))
    assert math.isinf(lim.pressure_rate) and lim.command_rate == pytest.approx(stroke)
    # the continuation after lock-up rises at that rate ...
    s = lim.continued([0.0, 1.0], [lim.breakaway_pressure, 2 * BAR])
    assert s.p_pa[-1] == lim.hold_pressure
    assert (s.p_pa[-1] - s.p_pa[-2]) / (s.t_s[-1] - s.t_s[-2]) == pytest.approx(stroke)
    # ... the OCP scales its rate control by it, and the ramp grid's fastest ramp is it
    P = PressureOCP(free, N=12)
    assert P.problem.commands[0].rate == pytest.approx(stroke)  # the pressure command (then the speed request)
    grid = ramp_grid(free, rates=2, offsets=(0.0,))
    assert max(r["rate_bar_s"] for r in grid) == pytest.approx(stroke / BAR)


def test_limits_of_the_shipped_scenario(laden):
    d = build_drive(laden, "lamellar")
    lim = engagement_limits(d, t_max=5.0, energy_limit=1e5)
    assert lim.t_max == 5.0 and lim.slip_energy == 1e5
    assert lim.min_engine_speed == pytest.approx(laden.engine.stall_speed + laden.optimization.stall_margin)
    assert lim.min_engine_speed == min_engine_speed(laden)
    assert laden.clutch.kiss_pressure < lim.breakaway_pressure < lim.hold_pressure <= laden.clutch.max_pressure
    assert 0.0 < lim.lockup_time_bound < lim.t_max
    # a schedule already at the hold pressure is not continued
    s = lim.continued([0.0, 1.0], [lim.breakaway_pressure, lim.hold_pressure])
    assert s.t_s == (0.0, 1.0) and np.isclose(s.p_pa[-1], lim.hold_pressure)


def test_roles_come_from_the_drive(laden):
    d = build_drive(laden, "lamellar")
    assert role(d, "clutch") == d.names["clutch"] and role(d, "pressure_command") == d.names["pressure_command"]
    with pytest.raises(ModelError, match="friction clutch"):
        role(build_drive(laden, "flexible"), "clutch")


def test_an_undersized_clutch_is_infeasible_with_remedies_that_hold():
    """Static capacity at p_max below the engine's peak torque: exit 3 before any solve, with the p_max and the
    friction coefficient that hold (1 + lockup_margin) x the peak -- each meets it on the changed design."""
    from dmu_control.core.errors import UndersizedClutch
    from dmu_control.design.limits import evaluate_at_rest, hold_pressure

    sc = load(resolve("railcar_laden"))
    small = dataclasses.replace(sc, clutch=dataclasses.replace(sc.clutch, friction_coefficient=0.03))
    with pytest.raises(UndersizedClutch) as err:
        hold_pressure(build_drive(small, "lamellar", 1))
    msg = str(err.value)
    assert "below the engine's peak full-load torque of 2400 N m" in msg
    p_bar = float(msg.split("clutch.max_pressure >= ")[1].split(" bar")[0])
    f = float(msg.split("clutch.friction_coefficient >= ")[1].split()[0])
    need = 1.3 * 2400.0
    for changed in ({"max_pressure": (p_bar + 0.05) * BAR}, {"friction_coefficient": f + 0.0005}):
        sc2 = dataclasses.replace(small, clutch=dataclasses.replace(small.clutch, **changed))
        d2 = build_drive(sc2, "lamellar", 1)
        p_hold = hold_pressure(d2)  # no error now, and the held capacity is the margin's
        assert float(evaluate_at_rest(d2, p_hold)["cap"]["clutch"]) == pytest.approx(need, rel=1e-6)
    # just below the advised friction coefficient the capacity at p_max misses the margin (the advice is tight)
    sc3 = dataclasses.replace(small, clutch=dataclasses.replace(small.clutch, friction_coefficient=0.99 * f))
    d3 = build_drive(sc3, "lamellar", 1)
    assert hold_pressure(d3) == pytest.approx(sc3.clutch.max_pressure)


def test_cli_optimize_on_an_undersized_clutch_exits_3_before_solving(tmp_path, capsys):
    from dmu_control.cli import main

    src = (resolve("railcar_laden")).read_text(encoding="utf-8")
    f = tmp_path / "small.toml"
    f.write_text(src.replace("friction_coefficient = 0.10", "friction_coefficient = 0.03"), encoding="utf-8")
    assert main(["optimize", str(f), "--out", str(tmp_path / "o"), "--quiet"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "would slip again after lock-up" in err[0] and "clutch.max_pressure >=" in err[0]
    assert not (tmp_path / "o").exists()
